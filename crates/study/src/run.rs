//! A particle run: scene → [`ParticleRun::new`] (the duct flow solved, the
//! world built, the observers set) → [`ParticleRun::advance`] until
//! [`ParticleRun::is_done`] → [`ParticleRun::finish`] (the analysis, the
//! free-tracer reference, the outflow statistics, the PDE beside it) →
//! a [`RunReport`] → [`crate::outputs::write_run`]. [`run_scene`] is the
//! whole pipeline with an output directory, checkpoints and resume, as
//! `ductmix run` does it.

use crate::build::{DuctProblem, duct_problem, slice_geometry, world_with_duct};
use crate::checkpoint::{self, CHECKPOINT_FILE, CheckpointKind};
use crate::control::RunControl;
use crate::error::{StudyError, StudyResult};
use crate::observers::{Observers, Schedule, Snapshot};
use crate::outdir::{OutDir, load_resolved};
use crate::outputs;
use crate::ranks::Ranks;
use ductmix_analysis::MixingResult;
use ductmix_core::NumericalFailure;
use ductmix_core::output::CsvTable;
use ductmix_dem::World;
use ductmix_scene::{Resolved, Scene, load_scene_file};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

/// Everything a run needs to continue exactly: the scene, the step reached,
/// the world (particles, tracers and their random streams, neighbour list)
/// and the observers. The payload of a particle-run checkpoint.
#[derive(Serialize, Deserialize)]
pub struct RunState<const D: usize> {
    /// The scene as JSON (the scene's optional fields are skipped when
    /// absent, which a non-self-describing format cannot read back).
    pub scene: String,
    pub base_dir: Option<PathBuf>,
    pub step: u64,
    pub world: World<D>,
    pub observers: Observers,
}

/// The same, borrowed: what is written (postcard writes a borrowed and an
/// owned struct of the same fields identically).
#[derive(Serialize)]
struct RunStateRef<'a, const D: usize> {
    scene: &'a str,
    base_dir: &'a Option<PathBuf>,
    step: u64,
    world: &'a World<D>,
    observers: &'a Observers,
}

/// A particle run in memory.
pub struct ParticleRun<const D: usize> {
    resolved: Resolved,
    scene_json: String,
    base_dir: Option<PathBuf>,
    step: u64,
    world: World<D>,
    observers: Observers,
    schedule: Schedule,
    duct: Option<DuctProblem>,
    failure: Option<NumericalFailure>,
    /// Wall seconds spent advancing.
    wall: f64,
    /// The ranks the world is split over (one process: none).
    ranks: Ranks,
}

impl<const D: usize> ParticleRun<D> {
    /// A new run of a resolved scene (`base_dir`: the scene file's folder,
    /// for relative paths). A duct scene's mean flow is solved here (a stop
    /// request of `ctl` ends the solve).
    pub fn new(r: &Resolved, base_dir: Option<PathBuf>, ctl: &RunControl) -> StudyResult<Self> {
        Self::check_dimension(r)?;
        let duct = Self::duct_of(r, ctl)?;
        log::info!(
            "phase: the initial state ({}: about {:.0} particles in the box{})",
            match r.scene.particles.initial {
                ductmix_scene::InitialState::Empty => "empty, filled by the inflow",
                ductmix_scene::InitialState::Random => "a random packing",
                ductmix_scene::InitialState::LammpsData => "a LAMMPS data file",
            },
            r.mean_particles,
            if r.pool_size > 0 {
                format!(", {} tracers", r.pool_size)
            } else {
                String::new()
            }
        );
        let world =
            world_with_duct(r, duct.as_ref().map(|d| &d.input)).map_err(StudyError::Input)?;
        log::info!(
            "phase: the run ({} steps of {:.3e} s, {} stepping)",
            r.steps,
            r.dt,
            if r.stepping.scheme == ductmix_scene::SteppingScheme::MultiRate {
                "multi-rate"
            } else {
                "fixed"
            }
        );
        let scene = serde_json::to_string(&r.scene).map_err(|e| StudyError::Io(e.to_string()))?;
        let state = RunState {
            scene,
            base_dir,
            step: 0,
            world,
            observers: Observers::new(r, slice_geometry(r)),
        };
        Self::assemble(state, r, duct, ctl)
    }

    /// Continue a run from its checkpoint state; `r` is its scene resolved.
    pub fn from_state(state: RunState<D>, r: &Resolved, ctl: &RunControl) -> StudyResult<Self> {
        Self::check_dimension(r)?;
        let duct = Self::duct_of(r, ctl)?;
        Self::assemble(state, r, duct, ctl)
    }

    /// A run from its state: the duct field (re-)attached, the world split
    /// over the ranks of `ctl` (if any), the schedule derived from the
    /// scene, the outflow counting set up.
    fn assemble(
        state: RunState<D>,
        r: &Resolved,
        duct: Option<DuctProblem>,
        ctl: &RunControl,
    ) -> StudyResult<Self> {
        let mut world = state.world;
        if let Some(d) = &duct {
            // The mean flow is deterministic: the same field re-attached.
            world.attach_field(d.input.field.clone());
        }
        let ranks = Ranks::of(ctl);
        let mut observers = state.observers;
        if let Some(c) = &ranks.comm {
            world = world.split(c.clone()).map_err(StudyError::Input)?;
            // The state's accumulations are the whole run's: rank 0 keeps
            // them, the others accumulate their own from zero.
            if c.rank() != 0 {
                observers.forget_own();
            }
        }
        let mut me = ParticleRun {
            resolved: r.clone(),
            scene_json: state.scene,
            base_dir: state.base_dir,
            step: state.step,
            world,
            observers,
            schedule: Schedule::of(r),
            duct,
            failure: None,
            wall: 0.0,
            ranks,
        };
        me.count_outflow();
        Ok(me)
    }

    /// The solved mean flow of a duct scene (deterministic: a resumed run
    /// solves the same field again).
    fn duct_of(r: &Resolved, ctl: &RunControl) -> StudyResult<Option<DuctProblem>> {
        Ok(match r.duct_flow {
            Some(_) => {
                log::info!("phase: the duct's mean flow (solved before the particles start)");
                Some(duct_problem::<D>(r, ctl)?)
            }
            None => None,
        })
    }

    fn check_dimension(r: &Resolved) -> StudyResult<()> {
        if r.scene.dimension != D {
            return Err(StudyError::Input(format!(
                "invalid value for `dimension` = {}: this run is {D}D",
                r.scene.dimension
            )));
        }
        Ok(())
    }

    /// Duct scenes with an outflow face count the particles leaving per
    /// y-bin after the warm-up (the flux profile): the world records its
    /// exits, the observer drains them.
    fn count_outflow(&mut self) {
        let s = &self.resolved.scene;
        if self.duct.is_some() && s.domain.faces.x_max == ductmix_scene::Face::Outflow {
            if self.world.exits.is_none() {
                self.world.exits = Some(Vec::new());
            }
            if self.observers.flux.is_none() {
                self.observers.flux = Some(crate::observers::OutflowFlux {
                    counts: vec![0; s.analysis.boxes],
                    since: s.analysis.warmup_transits * self.resolved.transit_time,
                    width: s.domain.length[1],
                });
            }
        }
    }

    /// The resolved scene.
    pub fn resolved(&self) -> &Resolved {
        &self.resolved
    }
    /// The time series so far (t, particles, ρv, kinetic energy, contacts
    /// per particle, largest overlap).
    pub fn series(&self) -> &CsvTable {
        &self.observers.series
    }
    /// The world as it stands.
    pub fn world(&self) -> &World<D> {
        &self.world
    }
    /// The solved duct flow of a duct scene.
    pub fn duct(&self) -> Option<&DuctProblem> {
        self.duct.as_ref()
    }
    /// Steps done and steps in all.
    pub fn progress(&self) -> (u64, u64) {
        (self.step, self.resolved.steps)
    }
    /// Whether the run reached its end or stopped on a numerical failure.
    pub fn is_done(&self) -> bool {
        self.step >= self.resolved.steps || self.failure.is_some()
    }
    /// The numerical failure that stopped the run, if any.
    pub fn failure(&self) -> Option<&NumericalFailure> {
        self.failure.as_ref()
    }

    /// Advance to the next step at which an observer needs the state (at
    /// most 1000 steps), observe, and return the snapshot taken there, if
    /// one is due. A numerical failure ends the run (see [`Self::failure`]);
    /// what was computed up to it stays.
    pub fn advance(&mut self) -> Option<Snapshot> {
        self.advance_polled(None)
    }

    /// [`advance`](Self::advance), ending early between two steps when
    /// `stop` is raised (a stop is then honoured within a step, not a
    /// stretch of up to 1000). The stretches end at fixed steps (the
    /// observers' needs, multiples of 1000), so a run stopped inside one
    /// and resumed takes the same stretches as the uninterrupted run.
    pub fn advance_polled(&mut self, stop: Option<&AtomicBool>) -> Option<Snapshot> {
        if self.is_done() {
            return None;
        }
        let t0 = Instant::now();
        let next = self.schedule.next_need(self.step);
        let r = self.world.advance_polled(next - self.step, stop);
        self.wall += t0.elapsed().as_secs_f64();
        let done = match r {
            Ok(done) => done,
            Err(f) => {
                self.failure = Some(f);
                return None;
            }
        };
        if self.step + done < next {
            self.step += done;
            return None;
        }
        self.step = next;
        if self.ranks.comm.is_some() {
            return self.observe_split();
        }
        let rows = self.observers.series.rows.len();
        let snap =
            self.observers
                .observe(self.step, &mut self.world, &self.schedule, &self.resolved);
        if self.observers.series.rows.len() > rows {
            self.failure = self.impossible_state(&self.world);
        }
        snap
    }

    /// Count the exits this rank's world recorded into the outflow flux (a
    /// split world: each rank its own, added up by `Observers::reduce`).
    fn drain_exits(&mut self) {
        if let Some(f) = &mut self.observers.flux {
            f.drain(&mut self.world);
        }
    }

    /// The observers of a split world. Every rank holds the same observers:
    /// an analysis sample's counts and exact sums are taken by each rank
    /// over its own particles and added over the ranks (what one process
    /// sums, bit for bit), a time-series row comes from reductions, and only
    /// a snapshot gathers the particles on rank 0, which writes it. A
    /// failure they find is every rank's.
    fn observe_split(&mut self) -> Option<Snapshot> {
        let due = self.schedule.due(self.step);
        if !(due.sample || due.row || due.snapshot) {
            return None;
        }
        let comm = self.ranks.comm.clone()?;
        self.drain_exits();
        if due.sample {
            // The structure needs each particle's neighbours: a halo of the
            // layers a rank's particles read, and its sums of this sample
            // added over the ranks. The rest accumulates per rank.
            let structure = self.observers.structure_due().then(|| {
                let acc = &self.observers.structure;
                let (pts, own) = crate::observers::structure_share(&*comm, &self.world, acc);
                let psi6 = acc.dimension == 2;
                let mut v = Vec::new();
                acc.sample_sums(&pts, own).encode(psi6, &mut v);
                comm.allreduce_sum_i64(&mut v);
                ductmix_analysis::StructureSums::decode(acc.bins, psi6, &mut v.as_slice())
            });
            // The same on every rank, so is this collective.
            let onsets = if self.observers.collisions_since.is_none() {
                self.world.total_onsets()
            } else {
                Default::default()
            };
            self.observers.sample(
                self.step,
                &self.schedule,
                &self.world,
                structure.as_ref(),
                onsets,
            );
            self.world.sample_overlaps();
        }
        if due.row {
            let stats = self.world.row_statistics();
            self.observers
                .push_row(self.world.time, &stats, &self.resolved);
            // The row is the same on every rank, and so is this verdict.
            if let Some(f) = self.impossible_state(&self.world) {
                self.failure = Some(f);
            }
        }
        if !due.snapshot {
            return None;
        }
        self.observers.snap_no += 1;
        let o = &self.resolved.scene.output;
        let files = o.vtk || o.lammps_dump || o.lammps_data;
        let density = self.resolved.scene.particles.density;
        let g = self.world.gather_for_observers(files)?;
        Some(Snapshot {
            number: self.observers.snap_no,
            time: g.time,
            table: crate::observers::snapshot_table(&g),
            particles: files.then(|| crate::particle_files::ParticleRows::of_world(&g, density)),
        })
    }

    /// The largest speed a box particle can have from the flow [m/s]: the
    /// mean and inflow velocities, ten σ_u, twice a duct's bulk velocity and
    /// twice the settling velocity. Faster particles were not driven by the
    /// flow: the contacts gave them the energy.
    pub fn speed_bound(&self) -> f64 {
        let r = &self.resolved;
        let mut u = r.mean_velocity.abs()
            + r.inflow_velocity.abs()
            + 10.0 * r.params.velocity_variance.sqrt();
        if let Some(d) = &r.duct_flow {
            u += 2.0 * d.bulk_velocity;
        }
        if let Some(g) = &r.scene.effects.gravity {
            u += 2.0 * g.acceleration.iter().map(|a| a * a).sum::<f64>().sqrt() * r.stokes_time;
        }
        u
    }

    /// A state that no flow can produce ends the run (exit 3): the kinetic
    /// energy of the latest time-series row above ½ m U² per box particle,
    /// U = [`Self::speed_bound`].
    fn impossible_state(&self, world: &World<D>) -> Option<NumericalFailure> {
        let row = self.observers.series.rows.last()?;
        let (n, ke) = (row[1], row[3]);
        let u = self.speed_bound();
        let bound = 0.5 * self.resolved.mass * u * u * n.max(1.0);
        (ke > bound).then(|| NumericalFailure {
            step: self.step,
            time: world.time,
            entity: format!("the {n:.0} box particles"),
            quantity: format!(
                "kinetic energy {ke:.4e} J, {:.3e}× the most the flow can give them (½ m U² per particle, U = |⟨u_s⟩| + |u_in| + 10 σ_u = {u:.4e} m/s)",
                ke / bound
            ),
            cause: "the contacts gained energy: the step is too long for the contact law (time.step, effects.collisions.stiffness and damping) or Rλ is beyond what the contact law resolves".into(),
        })
    }

    /// The checkpoint of the run as it stands. A split world is gathered:
    /// every rank must call this, rank 0 gets the checkpoint of the whole
    /// run (as one process writes it, so that it resumes at any rank
    /// count), the others an empty one.
    pub fn checkpoint_bytes(&mut self) -> StudyResult<Vec<u8>> {
        if let Some(c) = self.ranks.comm.clone() {
            self.drain_exits();
            self.observers.reduce(&*c);
        }
        let gathered;
        let world = if self.ranks.comm.is_some() {
            match self.world.gather() {
                Some(g) => {
                    gathered = g;
                    &gathered
                }
                None => return Ok(Vec::new()),
            }
        } else {
            &self.world
        };
        checkpoint::encode(
            CheckpointKind::ParticleRun,
            D,
            &RunStateRef {
                scene: &self.scene_json,
                base_dir: &self.base_dir,
                step: self.step,
                world,
                observers: &self.observers,
            },
        )
    }

    /// Write the run's checkpoint into `dir` (rank 0's output directory;
    /// the other ranks pass `None` and get it from rank 0). One process
    /// writes `checkpoint.bin` atomically. A split run writes one part per
    /// rank, each atomically under a name that carries the step; once every
    /// rank's part is complete, rank 0 writes the index (the run without its
    /// particles, and each part's name, length and checksum) as
    /// `checkpoint.bin`, atomically, and only then removes the older
    /// parts: until the new index is in place the previous checkpoint, with
    /// all its parts, is the complete one. The ranks need a shared
    /// directory. The outcome is the same on every rank (every rank must
    /// call this).
    pub fn write_checkpoint(&mut self, dir: Option<&Path>) -> Result<(), String> {
        use ductmix_core::output::write_atomic;
        let Some(comm) = self.ranks.comm.clone() else {
            let Some(dir) = dir else { return Ok(()) };
            let bytes = self.checkpoint_bytes().map_err(|e| e.to_string())?;
            write_atomic(&dir.join(CHECKPOINT_FILE), &bytes).map_err(|e| e.to_string())?;
            checkpoint::remove_parts(dir, &[]);
            return Ok(());
        };
        let (me, size) = (comm.rank(), comm.size());
        let root_dir = dir
            .map(|d| d.to_string_lossy().into_owned())
            .unwrap_or_default();
        let dir = PathBuf::from(
            String::from_utf8_lossy(&self.ranks.from_root(root_dir.as_bytes())).into_owned(),
        );
        self.drain_exits();
        self.observers.reduce(&*comm);
        let head = self.world.head();
        let file = checkpoint::part_name(self.step, me, size);
        let written = checkpoint::encode(
            CheckpointKind::RankPart,
            D,
            &self.world.share_bytes(true, true),
        )
        .map_err(|e| e.to_string())
        .and_then(|bytes| {
            write_atomic(&dir.join(&file), &bytes)
                .map(|()| checkpoint::PartEntry {
                    file: file.clone(),
                    len: bytes.len() as u64,
                    checksum: checkpoint::stored_checksum(&bytes),
                })
                .map_err(|e| e.to_string())
        });
        let mine: Result<checkpoint::PartEntry, String> = written;
        let all = comm.allgather(&serde_json::to_vec(&mine).unwrap_or_default());
        let mut parts = Vec::with_capacity(size);
        for (q, m) in all.iter().enumerate() {
            match serde_json::from_slice::<Result<checkpoint::PartEntry, String>>(m) {
                Ok(Ok(p)) => parts.push(p),
                Ok(Err(e)) => {
                    return Err(format!(
                        "rank {q} could not write its part of the checkpoint: {e}"
                    ));
                }
                Err(e) => {
                    return Err(format!(
                        "rank {q}'s report on its checkpoint part is unreadable: {e}"
                    ));
                }
            }
        }
        let indexed = match &head {
            Some(head) => checkpoint::encode(
                CheckpointKind::ParticleRunIndex,
                D,
                &(
                    RunStateRef {
                        scene: &self.scene_json,
                        base_dir: &self.base_dir,
                        step: self.step,
                        world: head,
                        observers: &self.observers,
                    },
                    &parts,
                ),
            )
            .map_err(|e| e.to_string())
            .and_then(|bytes| {
                write_atomic(&dir.join(CHECKPOINT_FILE), &bytes).map_err(|e| e.to_string())
            })
            .map(|()| {
                let keep: Vec<String> = parts.iter().map(|p| p.file.clone()).collect();
                checkpoint::remove_parts(&dir, &keep);
            }),
            None => Ok(()),
        };
        let failed = self.ranks.from_root(match &indexed {
            Err(e) => e.as_bytes(),
            Ok(()) => &[],
        });
        if failed.is_empty() {
            Ok(())
        } else {
            Err(format!(
                "the checkpoint's index could not be written: {}",
                String::from_utf8_lossy(&failed)
            ))
        }
    }

    /// For a run split over ranks, on rank 0: per rank, the particles it
    /// holds, its ghosts, its collective calls, the bytes it sent, the
    /// seconds inside the calls and the seconds of the steps (for the
    /// manifest); `None` on the other ranks and for one process. Every rank
    /// must call it.
    pub fn rank_report(&self) -> Option<Value> {
        let (Some(c), Some(t)) = (&self.ranks.comm, self.world.traffic()) else {
            return None;
        };
        let (owned, ghosts) = self.world.slab_counts().unwrap_or((0, 0));
        let mine = [
            owned as f64,
            ghosts as f64,
            t.calls as f64,
            t.bytes_sent as f64,
            t.seconds,
            self.wall,
        ];
        let all = c.allgather_fixed(bytemuck::cast_slice(&mine));
        if c.rank() != 0 {
            return None;
        }
        let steps = self.step.max(1) as f64;
        let per: Vec<Value> = all
            .iter()
            .map(|m| {
                let v = ductmix_core::comm::from_bytes::<f64>(m);
                json!({
                    "particles": v[0], "ghosts": v[1], "collective_calls": v[2],
                    "bytes_sent": v[3], "bytes_sent_per_step": v[3] / steps,
                    "seconds_in_collectives": v[4], "seconds_stepping": v[5],
                })
            })
            .collect();
        Some(json!({ "ranks": all.len(), "per_rank": per }))
    }

    /// Whether this rank writes the run's files (rank 0, or one process).
    pub fn is_root(&self) -> bool {
        self.ranks.is_root()
    }

    /// The run as one process holds it: a split world gathered on rank 0
    /// (every rank must call this; `None` on the others).
    pub fn gathered(mut self) -> Option<Self> {
        let Some(c) = self.ranks.comm.clone() else {
            return Some(self);
        };
        self.drain_exits();
        self.observers.reduce(&*c);
        let world = self.world.gather()?;
        Some(Self {
            world,
            ranks: Ranks { comm: None },
            ..self
        })
    }

    /// The caption of the run's figures.
    pub fn caption(&self) -> String {
        let (r, s) = (&self.resolved, &self.resolved.scene);
        format!(
            "{} — seed {}, {}D, Rλ = {}, ρv = {} — ductmix {}",
            s.name,
            s.seed,
            D,
            r.params.r_lambda,
            s.particles.volume_fraction,
            ductmix_core::VERSION
        )
    }

    /// The analysis of the run: Λ(x) and its fit, D(x), the MSD against the
    /// free tracers of the same model, overlaps, outflow statistics, and
    /// (with a `[pde]` section and no failure) eq. 29 beside the particles.
    pub fn finish(self, ctl: &RunControl) -> StudyResult<RunReport<D>> {
        crate::report::report(self, ctl)
    }

    pub(crate) fn into_parts(self) -> RunParts<D> {
        RunParts {
            resolved: self.resolved,
            world: self.world,
            observers: self.observers,
            duct: self.duct,
            failure: self.failure,
            wall: self.wall,
        }
    }
}

/// A finished run taken apart for its report.
pub(crate) struct RunParts<const D: usize> {
    pub resolved: Resolved,
    pub world: World<D>,
    pub observers: Observers,
    pub duct: Option<DuctProblem>,
    pub failure: Option<NumericalFailure>,
    pub wall: f64,
}

/// The report of a particle run: the summary, the tables behind every
/// figure, and the final world.
pub struct RunReport<const D: usize> {
    /// The fields of `summary.json` (units in the README).
    pub summary: Value,
    /// Λ(x), µ_i, ρ_i,k, the fit and D(x) per slice.
    pub mixing: MixingResult,
    /// The time series (t, particles, ...).
    pub series: CsvTable,
    /// t, particles' MSD, σ_u² t², free tracers' MSD.
    pub msd: CsvTable,
    /// Per bin along x: particles, g(σ), ψ6 local and global
    /// (`ductmix_analysis::structure`).
    pub structure: CsvTable,
    /// The outflow flux per y-bin (duct scenes with an outflow face).
    pub flux: Option<CsvTable>,
    /// Λ(x) and ρ_i,1 of the particles beside the PDE (with `[pde]`).
    pub pde: Option<crate::report::PdeComparison>,
    /// The world at the end.
    pub world: World<D>,
    /// The caption of the figures.
    pub caption: String,
    /// The numerical failure that stopped the run early, if any.
    pub failure: Option<NumericalFailure>,
    /// A failure after a finished particle run (the PDE beside it), whose
    /// particle results stand; the summary's `failure` names its phase.
    pub late_failure: Option<String>,
    pub(crate) resolved: Resolved,
}

impl<const D: usize> RunReport<D> {
    /// A number of the summary (NaN when absent or null).
    pub fn number(&self, key: &str) -> f64 {
        self.summary[key].as_f64().unwrap_or(f64::NAN)
    }
    /// The scene's resolved form.
    pub fn resolved(&self) -> &Resolved {
        &self.resolved
    }
    /// The one-line headline of the run ("no data" for a statistic that
    /// has none, never 0 ± 0).
    pub fn headline(&self) -> String {
        let m = &self.mixing;
        let slope = if m.mixing_slope.is_finite() {
            format!(
                "dΛ/dx = {:.4e} ± {:.1e} 1/m (R² {:.3}, {} slices)",
                m.mixing_slope, m.mixing_slope_stderr, m.mixing_fit_r2, m.mixing_fit_points
            )
        } else {
            format!(
                "dΛ/dx: no data ({} samples, {} slices below 0.9 n_s)",
                m.samples, m.mixing_fit_points
            )
        };
        let x90 = if m.mixing_length_90.is_finite() {
            format!("{:.4e} m", m.mixing_length_90)
        } else {
            match m.slices.iter().rev().find(|s| s.lambda.is_finite()) {
                Some(last) => {
                    let ext = m.mixing_length_90_extrapolated();
                    format!(
                        "beyond the box (Λ reaches {:.2} of 0.9 n_s = {}{})",
                        last.lambda,
                        m.lambda_limit,
                        if ext.is_finite() {
                            format!("; the fit reaches it at {ext:.3e} m")
                        } else {
                            String::new()
                        }
                    )
                }
                None => "no data".to_string(),
            }
        };
        let x_ref = 0.8 * self.resolved.scene.domain.length[0];
        let d = m.dispersion_at(x_ref);
        let d = if d.is_finite() {
            format!("{d:.4e} m²/s")
        } else {
            format!(
                "none ({})",
                m.dispersion_reason(x_ref)
                    .unwrap_or_else(|| "no data".into())
            )
        };
        format!(
            "run `{}`: {} steps, {:.0} particles, {slope}, x_90 = {x90}, D(0.8 Lx) = {d}, {:.3e} particle-steps/s",
            self.resolved.scene.name,
            self.world.step,
            self.summary["particles_mean"].as_f64().unwrap_or(0.0),
            self.number("particle_steps_per_second")
        )
    }
}

/// What `ductmix run` is asked for.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// The scene (with `resume`: optional, and checked against the
    /// checkpoint's).
    pub scene: Option<PathBuf>,
    /// The output directory (not with `resume`, which writes into its own).
    pub out: Option<PathBuf>,
    /// `--set key=value` overrides.
    pub set: Vec<String>,
    /// Overwrite a directory holding another configuration's results.
    pub force: bool,
    /// Continue the run in this directory from its checkpoint.
    pub resume: Option<PathBuf>,
}

/// What a finished `run_scene` hands back.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    /// The output directory.
    pub dir: PathBuf,
    /// The summary written to `summary.json`.
    pub summary: Value,
    /// The one-line headline.
    pub headline: String,
}

/// Keys whose values differ between two scenes (output settings excepted).
fn differing_keys(a: &Value, b: &Value, prefix: &str, out: &mut Vec<String>) {
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                if p == "output" {
                    continue;
                }
                differing_keys(
                    x.get(k).unwrap_or(&Value::Null),
                    y.get(k).unwrap_or(&Value::Null),
                    &p,
                    out,
                );
            }
        }
        _ if a != b => out.push(format!("{prefix} ({a} in the checkpoint, {b} now)")),
        _ => {}
    }
}

/// The whole `ductmix run`: a scene (or a checkpoint) into an output
/// directory, with periodic checkpoints and stop requests honoured.
pub fn run_scene(o: &RunOptions, ctl: &RunControl) -> StudyResult<RunOutcome> {
    if let Some(dir) = o.resume.clone() {
        return resume(o, &dir, ctl);
    }
    let scene_path = o
        .scene
        .clone()
        .ok_or_else(|| StudyError::Input("`ductmix run` needs a SCENE (or --resume DIR)".into()))?;
    let out_dir = o
        .out
        .clone()
        .ok_or_else(|| StudyError::Input("`ductmix run` needs --out DIR".into()))?;
    let r = load_resolved(&scene_path, &o.set)?;
    let out = prepare_root(&r, &out_dir, o.force, true, ctl)?;
    let base = scene_path.parent().map(|p| p.to_path_buf());
    match r.scene.dimension {
        2 => drive(ParticleRun::<2>::new(&r, base, ctl), out, ctl),
        _ => drive(ParticleRun::<3>::new(&r, base, ctl), out, ctl),
    }
}

fn resume(o: &RunOptions, dir: &Path, ctl: &RunControl) -> StudyResult<RunOutcome> {
    let what = format!("`--resume` = {}", dir.display());
    let path = dir.join(CHECKPOINT_FILE);
    let bytes = std::fs::read(&path).map_err(|e| {
        StudyError::Input(format!(
            "invalid value for {what}: no checkpoint ({e}); a finished run keeps none"
        ))
    })?;
    let v = checkpoint::verify(&bytes, &what)?;
    match v.dimension {
        2 => resume_d::<2>(o, dir, load_state(&v, dir, &what)?, ctl),
        _ => resume_d::<3>(o, dir, load_state(&v, dir, &what)?, ctl),
    }
}

/// The run state of a verified checkpoint: a one-process checkpoint as it
/// is, or a split run's index with the parts it names, each checked against
/// its entry and assembled into one process's world (the resumed run
/// slices it again for its own ranks).
fn load_state<const D: usize>(
    v: &checkpoint::Verified<'_>,
    dir: &Path,
    what: &str,
) -> StudyResult<RunState<D>> {
    if v.kind != CheckpointKind::ParticleRunIndex {
        return checkpoint::decode(v, CheckpointKind::ParticleRun, what);
    }
    let (mut st, parts): (RunState<D>, Vec<checkpoint::PartEntry>) =
        checkpoint::decode(v, CheckpointKind::ParticleRunIndex, what)?;
    let mut shares = Vec::with_capacity(parts.len());
    for (q, p) in parts.iter().enumerate() {
        let path = dir.join(&p.file);
        let bad = |why: String| {
            StudyError::Input(format!(
                "invalid value for {what}: part {q} of the checkpoint ({}) {why}; the checkpoint is incomplete and cannot be resumed",
                path.display()
            ))
        };
        let bytes = std::fs::read(&path).map_err(|e| bad(format!("cannot be read ({e})")))?;
        if bytes.len() as u64 != p.len || checkpoint::stored_checksum(&bytes) != p.checksum {
            return Err(bad(format!(
                "is not the one the index names ({} bytes, checksum {:016x}; the index says {} bytes, {:016x})",
                bytes.len(),
                checkpoint::stored_checksum(&bytes),
                p.len,
                p.checksum
            )));
        }
        let pv =
            checkpoint::verify(&bytes, &p.file).map_err(|e| bad(format!("is damaged ({e})")))?;
        shares.push(
            checkpoint::decode::<Vec<u8>>(&pv, CheckpointKind::RankPart, &p.file)
                .map_err(|e| bad(format!("is unreadable ({e})")))?,
        );
    }
    st.world = World::assemble(st.world, &shares, true);
    Ok(st)
}

fn resume_d<const D: usize>(
    o: &RunOptions,
    dir: &Path,
    mut st: RunState<D>,
    ctl: &RunControl,
) -> StudyResult<RunOutcome> {
    if let Some(out) = o.out.as_ref().filter(|out| *out != dir) {
        return Err(StudyError::Input(format!(
            "invalid value for `--out` = {} beside `--resume` = {}: a resumed run continues in its own directory; leave out --out (or copy the directory first)",
            out.display(),
            dir.display()
        )));
    }
    let mut scene: Scene = serde_json::from_str(&st.scene).map_err(|e| {
        StudyError::Input(format!(
            "invalid value for `--resume` = {}: checkpoint scene: {e}",
            dir.display()
        ))
    })?;
    // The scene given now: the file with its --set, or the checkpoint's own
    // scene with the --set applied. Only [output] may differ, and what it
    // says is applied (snapshots, time-series rows, VTK, checkpoints).
    let given = match (&o.scene, o.set.is_empty()) {
        (Some(path), _) => Some(load_scene_file(path, &o.set)?),
        (None, false) => {
            let text = toml::to_string(&scene).map_err(|e| StudyError::Io(e.to_string()))?;
            Some(ductmix_scene::parse_scene(
                &text,
                "the checkpoint's scene",
                &o.set,
            )?)
        }
        (None, true) => None,
    };
    if let Some(given) = given {
        let (x, y) = (
            serde_json::to_value(&scene).unwrap_or_default(),
            serde_json::to_value(&given).unwrap_or_default(),
        );
        let mut diff = Vec::new();
        differing_keys(&x, &y, "", &mut diff);
        // [output] and [pde] do not enter the particle state.
        diff.retain(|d| {
            let k = d.split(' ').next().unwrap_or_default();
            !(k == "pde" || k.starts_with("pde."))
        });
        if !diff.is_empty() {
            return Err(StudyError::Input(format!(
                "invalid value for `--resume` = {}: the scene differs from the checkpoint's in {}; only the [output] and [pde] settings may change",
                dir.display(),
                diff.join(", ")
            )));
        }
        if given.output != scene.output {
            log::info!("resume: the [output] settings given now apply from here on");
            scene.output = given.output;
        }
        if serde_json::to_value(&given.pde).ok() != serde_json::to_value(&scene.pde).ok() {
            log::info!("resume: the [pde] settings given now apply to the analysis");
            scene.pde = given.pde;
        }
        st.scene = serde_json::to_string(&scene).map_err(|e| StudyError::Io(e.to_string()))?;
    }
    let r = ductmix_scene::resolve(&scene, st.base_dir.as_deref())?;
    // The manifest's configuration follows the [output] change: this is the
    // same run, so its directory is not "another configuration's".
    let out = prepare_root(&r, dir, true, false, ctl)?;
    drive(ParticleRun::<D>::from_state(st, &r, ctl), out, ctl)
}

fn prepare_out(r: &Resolved, dir: &Path, force: bool, clear: bool) -> StudyResult<OutDir> {
    let config = serde_json::to_value(&r.scene).map_err(|e| StudyError::Io(e.to_string()))?;
    let mut out = OutDir::prepare(
        dir,
        "run",
        &r.scene.name,
        &config,
        &r.effects_on,
        force,
        clear,
    )?;
    // What `check` would have said about the scene's numbers, said again.
    for w in &r.warnings {
        log::warn!("{w}");
    }
    out.annotate("resolved", json!({
        "dt": r.dt, "steps": r.steps, "duration": r.duration, "mass": r.mass,
        "stepping_scheme": r.stepping.scheme.name(),
        "stepping_reason": r.stepping.reason,
        "stepping_estimated_ratio": r.stepping.estimated_ratio,
        "max_step_ratio": r.scene.time.max_step_ratio,
        "mass_2d_convention": format!("{:?}", r.scene.particles.mass_2d),
        "mean_particles": r.mean_particles, "pool_size": r.pool_size, "tracer_step": r.tracer_step,
        "flow_parameters": r.params, "warnings": r.warnings,
    }));
    Ok(out)
}

/// The output directory of a run, prepared by rank 0 only (the other ranks
/// of a split run write nothing); an error there is every rank's.
fn prepare_root(
    r: &Resolved,
    dir: &Path,
    force: bool,
    clear: bool,
    ctl: &RunControl,
) -> StudyResult<Option<OutDir>> {
    let ranks = Ranks::of(ctl);
    let mut out = None;
    let outcome = if ranks.is_root() {
        prepare_out(r, dir, force, clear).map(|o| out = Some(o))
    } else {
        Ok(())
    };
    ranks.root_outcome(outcome)?;
    Ok(out)
}

/// Run to the end in `out`: the duct flow's outputs first, then steps with
/// snapshots and checkpoints, then the report and its outputs. In a run
/// split over ranks every rank drives its share; rank 0 (`out` is `Some`)
/// writes every file, and the decisions taken from one process's view (a
/// stop, the checkpoint clock, a file that cannot be written) are shared.
fn drive<const D: usize>(
    run: StudyResult<ParticleRun<D>>,
    mut out: Option<OutDir>,
    ctl: &RunControl,
) -> StudyResult<RunOutcome> {
    let ranks = Ranks::of(ctl);
    let mut run = match run {
        Ok(r) => r,
        Err(e @ StudyError::Interrupted(_)) => {
            if let Some(out) = &mut out {
                out.mark("interrupted")?;
            }
            return Err(e);
        }
        Err(e) => return Err(e),
    };
    if let (Some(d), Some(out)) = (run.duct(), &mut out) {
        let s = &run.resolved().scene;
        let fdir = out.dir.join("flow");
        std::fs::create_dir_all(&fdir).map_err(|e| ductmix_core::output::named(&fdir, e))?;
        let cap = format!("{} — mean flow — ductmix {}", s.name, ductmix_core::VERSION);
        // `output.vtk` also asks for the flow's fields as VTK (fields.vtk).
        crate::flow::write_flow_outputs(&fdir, &d.solution, &cap, s.output.vtk)?;
        out.annotate("mean_flow", crate::flow::flow_summary(&d.solution));
        out.annotate(
            "duct_coupling",
            json!({
                "inflow_rate_per_s": d.input.inflow_rate,
                "inflow_u_max": d.input.inflow_u_max,
                "tracer_step": d.input.tracer_step,
            }),
        );
    }
    let caption = run.caption();
    let (lx, ly) = {
        let l = &run.resolved().scene.domain.length;
        (l[0], l[1])
    };
    let interval = ctl
        .checkpoint_every
        .unwrap_or(run.resolved().scene.output.checkpoint_interval);
    let mut last_ckpt = Instant::now();
    let mut ckpt_failures = 0u64;
    let stream = match &out {
        Some(out) => Some(outputs::TimeSeriesStream::open(
            &out.dir,
            run.series(),
            run.resolved(),
            run.progress().0,
        )),
        None => None,
    }
    .transpose();
    ranks.root_outcome(stream.as_ref().map(|_| ()).map_err(|e| e.clone()))?;
    let mut stream = stream?;
    while !run.is_done() {
        let interrupted = ranks.any(ctl.stop_requested());
        let due = ranks.root_says(last_ckpt.elapsed().as_secs_f64() >= interval);
        if interrupted || due {
            let written = run.write_checkpoint(out.as_ref().map(|o| o.dir.as_path()));
            last_ckpt = Instant::now();
            match written {
                Err(e) if interrupted => {
                    if let Some(out) = &mut out {
                        out.mark("interrupted")?;
                    }
                    return Err(StudyError::Io(format!(
                        "interrupted, but the checkpoint could not be written: {e}; the previous checkpoint (if any) is intact"
                    )));
                }
                // A periodic checkpoint that cannot be written (a full disk)
                // does not end the run: the previous one is intact.
                Err(e) => {
                    if ckpt_failures == 0 && ranks.is_root() {
                        log::warn!(
                            "the periodic checkpoint could not be written ({e}); the previous one is intact, the run goes on (further failures are counted, not printed)"
                        );
                    }
                    ckpt_failures += 1;
                }
                Ok(()) => {
                    if ckpt_failures > 0 && ranks.is_root() {
                        log::info!(
                            "a periodic checkpoint was written again after {ckpt_failures} failed"
                        );
                    }
                    ckpt_failures = 0;
                }
            }
            if interrupted {
                let (step, steps) = run.progress();
                let dir = match &mut out {
                    Some(out) => {
                        out.mark("interrupted")?;
                        out.dir.display().to_string()
                    }
                    None => String::from_utf8_lossy(&ranks.from_root(&[])).into_owned(),
                };
                if out.is_some() {
                    ranks.from_root(dir.as_bytes());
                }
                return Err(StudyError::Interrupted(format!(
                    "interrupted at step {step} of {steps}: checkpoint written; continue with `ductmix run --resume {dir}`"
                )));
            }
        }
        let snap = run.advance_polled(Some(ctl.stop));
        let mut written = Ok(());
        if let (Some(out), Some(stream)) = (&out, &mut stream) {
            if let Some(snap) = snap {
                written = outputs::write_snapshot(
                    &out.dir,
                    &format!("snapshot_{:03}", snap.number),
                    &snap,
                    &caption,
                    (lx, ly),
                    &run.resolved().scene.output,
                );
            }
            let (step, steps) = run.progress();
            let particles = run.series().rows.last().map_or(0.0, |r| r[1]);
            if written.is_ok() {
                written = stream.update(run.series(), run.resolved(), step, particles);
            }
            ctl.progress.tick("run", step, steps);
        }
        ranks.root_outcome(written)?;
    }
    // A split run: what each rank held and exchanged, in the manifest.
    if let Some(report) = run.rank_report()
        && let Some(out) = &mut out
    {
        log::info!(
            "ranks: {}",
            report["per_rank"]
                .as_array()
                .map(|v| v
                    .iter()
                    .map(|r| format!(
                        "{:.0} particles, {:.0} ghosts, {:.3e} B/step sent, {:.2} of {:.2} s in collectives",
                        r["particles"].as_f64().unwrap_or(0.0),
                        r["ghosts"].as_f64().unwrap_or(0.0),
                        r["bytes_sent_per_step"].as_f64().unwrap_or(0.0),
                        r["seconds_in_collectives"].as_f64().unwrap_or(0.0),
                        r["seconds_stepping"].as_f64().unwrap_or(0.0)
                    ))
                    .collect::<Vec<_>>()
                    .join("; "))
                .unwrap_or_default()
        );
        out.annotate("ranks", report);
    }
    // The finished particle run, kept in memory through the analysis: a
    // stop or a failure there writes it, so that a resume redoes only the
    // analysis (with [output] and [pde] settings it may change).
    let finished = if run.failure().is_none() {
        Some(run.checkpoint_bytes()?)
    } else {
        None
    };
    // The analysis runs on rank 0, on the whole run; the other ranks wait
    // for its outcome.
    let Some(run) = run.gathered() else {
        let m = ranks.from_root(&[]);
        return follower_outcome(&m);
    };
    let outcome = finish_root(run, out, finished, ctl);
    let m = match &outcome {
        Ok(o) => serde_json::to_vec(&json!({"ok": {
            "dir": o.dir, "summary": o.summary, "headline": o.headline}}))
        .unwrap_or_default(),
        Err(e) => serde_json::to_vec(&json!({"err": e.to_string()})).unwrap_or_default(),
    };
    ranks.from_root(&m);
    outcome
}

/// What a rank other than 0 returns: rank 0's outcome.
fn follower_outcome(m: &[u8]) -> StudyResult<RunOutcome> {
    let v: Value = serde_json::from_slice(m).unwrap_or(Value::Null);
    if let Some(o) = v.get("ok") {
        return Ok(RunOutcome {
            dir: PathBuf::from(o["dir"].as_str().unwrap_or_default()),
            summary: o["summary"].clone(),
            headline: o["headline"].as_str().unwrap_or_default().to_string(),
        });
    }
    Err(StudyError::Numerical(format!(
        "rank 0 failed: {}",
        v["err"].as_str().unwrap_or("its outcome could not be read")
    )))
}

/// The report of a finished (or failed) run and its outputs, on rank 0.
fn finish_root<const D: usize>(
    run: ParticleRun<D>,
    out: Option<OutDir>,
    finished: Option<Vec<u8>>,
    ctl: &RunControl,
) -> StudyResult<RunOutcome> {
    let mut out = out.ok_or_else(|| StudyError::Io("rank 0 has no output directory".into()))?;
    let keep = |out: &OutDir| -> StudyResult<()> {
        match &finished {
            Some(b) => ductmix_core::output::write_atomic(&out.dir.join(CHECKPOINT_FILE), b)
                .map(|()| checkpoint::remove_parts(&out.dir, &[]))
                .map_err(StudyError::from),
            None => Ok(()),
        }
    };
    let stopped = |out: &mut OutDir, phase: &str| -> StudyResult<RunOutcome> {
        keep(out)?;
        out.mark("interrupted")?;
        Err(StudyError::Interrupted(format!(
            "interrupted {phase}: the particle run is finished and checkpointed; `ductmix run --resume {}` redoes only the analysis",
            out.dir.display()
        )))
    };
    if ctl.stop_requested() && run.failure().is_none() {
        return stopped(&mut out, "after the last step");
    }
    let report = match run.finish(ctl) {
        Ok(r) => r,
        Err(StudyError::Interrupted(_)) => return stopped(&mut out, "during the analysis"),
        Err(e) => return Err(e),
    };
    if ctl.stop_requested() {
        return stopped(&mut out, "after the analysis");
    }
    outputs::write_run(&report, &out.dir)?;
    let status = if report.failure.is_some() || report.late_failure.is_some() {
        "failed"
    } else {
        "ok"
    };
    if report.failure.is_none() && report.late_failure.is_none() {
        // A finished run needs no checkpoint; a failed one keeps its last good one.
        let _ = std::fs::remove_file(out.dir.join(CHECKPOINT_FILE));
        checkpoint::remove_parts(&out.dir, &[]);
    } else if report.late_failure.is_some() {
        keep(&out)?;
    }
    let dir = out.dir.clone();
    out.finish(&report.summary, status)?;
    if let Some(f) = &report.failure {
        return Err(StudyError::Numerical(format!(
            "{f}; what was computed up to the failure is in {}",
            dir.display()
        )));
    }
    if let Some(f) = &report.late_failure {
        return Err(StudyError::Numerical(format!(
            "{f}; the particle results are in {} (summary.json, figures); correct the [pde] settings and `ductmix run --resume {} --set pde.KEY=VALUE` redoes only the analysis",
            dir.display(),
            dir.display()
        )));
    }
    Ok(RunOutcome {
        dir,
        summary: report.summary.clone(),
        headline: report.headline(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A state no flow can produce (every particle at 3× the fastest speed
    /// the flow can give, all in one direction so that no pair approaches)
    /// ends the run at the next time-series row, naming the kinetic energy
    /// and the bound; the flow's own state never trips it.
    #[test]
    fn an_impossible_kinetic_energy_ends_the_run() {
        use ductmix_core::space::Vect;
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/quickstart.toml");
        let set = vec![
            "domain.length=[0.002, 0.0005]".to_string(),
            "time.transits=0.5".to_string(),
            "output.time_series_rows=50".to_string(),
        ];
        let r = crate::outdir::load_resolved(&path, &set).unwrap();
        let ctl = RunControl::unattended();
        let mut run = ParticleRun::<2>::new(&r, None, &ctl).unwrap();
        while !run.is_done() {
            run.advance();
        }
        assert!(run.failure.is_none(), "{:?}", run.failure);
        let mut run = ParticleRun::<2>::new(&r, None, &ctl).unwrap();
        for _ in 0..3 {
            run.advance();
        }
        assert!(run.failure.is_none());
        let kick = 3.0 * run.speed_bound();
        for v in run.world.p.v.iter_mut() {
            *v = Vect::<2>::from([kick, 0.0]);
        }
        let rows = run.observers.series.rows.len();
        while run.observers.series.rows.len() == rows && !run.is_done() {
            run.advance();
        }
        let f = run.failure.as_ref().expect("the bound must fire");
        assert!(f.quantity.contains("kinetic energy"), "{f}");
        assert!(f.cause.contains("contacts gained energy"), "{f}");
    }

    /// A stop honoured after every single step (the fixed step) or every
    /// plan (multi-rate, inside its fixed-step stretches too), with a
    /// checkpoint round trip every few hundred stops, ends in the state of
    /// the run that never stopped, bit for bit.
    #[test]
    fn stopping_anywhere_and_going_on_changes_nothing() {
        const ROUNDTRIP: u64 = 300;
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/quickstart.toml");
        for scheme in ["fixed", "multi-rate"] {
            let set = vec![
                "domain.length=[0.004, 0.001]".to_string(),
                "flow.r_lambda=150".to_string(),
                "time.transits=0.12".to_string(),
                "analysis.warmup_transits=0.02".to_string(),
                format!("time.scheme=\"{scheme}\""),
            ];
            let r = crate::outdir::load_resolved(&path, &set).unwrap();
            let ctl = RunControl::unattended();
            let mut a = ParticleRun::<2>::new(&r, None, &ctl).unwrap();
            while !a.is_done() {
                a.advance();
            }
            let raised = AtomicBool::new(true);
            let mut b = ParticleRun::<2>::new(&r, None, &ctl).unwrap();
            let mut calls = 0u64;
            while !b.is_done() {
                b.advance_polled(Some(&raised));
                calls += 1;
                if calls % ROUNDTRIP == 0 {
                    let bytes = b.checkpoint_bytes().unwrap();
                    let v = checkpoint::verify(&bytes, "test").unwrap();
                    let st: RunState<2> =
                        checkpoint::decode(&v, CheckpointKind::ParticleRun, "test").unwrap();
                    b = ParticleRun::<2>::from_state(st, &r, &ctl).unwrap();
                }
            }
            assert!(a.failure.is_none() && b.failure.is_none());
            let chunks = a.schedule.steps.div_ceil(1000);
            assert!(
                calls > 10 * chunks,
                "{scheme}: {calls} stops for {chunks} stretches"
            );
            if scheme == "multi-rate" {
                assert!(
                    a.world.multirate.macro_steps > 20,
                    "{:?}",
                    a.world.multirate
                );
                assert!(a.world.multirate.fixed_steps > 0, "{:?}", a.world.multirate);
            }
            assert!(
                a.checkpoint_bytes().unwrap() == b.checkpoint_bytes().unwrap(),
                "{scheme}: the state after {calls} stops differs from the uninterrupted run's"
            );
        }
    }
}
