//! What a particle run measures while it runs: the mixing accumulator, the
//! lateral MSD since entry, the time series, the box counts and the
//! snapshots. Serialisable (they are part of a checkpoint); each says at
//! which step it next needs the state, so the world can run freely between.

use ductmix_analysis::{MixingAccumulator, MsdAccumulator, SliceGeometry};
use ductmix_core::output::CsvTable;
use ductmix_dem::World;
use ductmix_dem::world::RowStatistics;
use ductmix_scene::Resolved;
use serde::{Deserialize, Serialize};

/// When the observers need the state, from the scene (not serialised: it is
/// derived again from the scene on resume).
#[derive(Debug, Clone, Copy)]
pub struct Schedule {
    /// Steps of warm-up before the analysis samples.
    pub warm_steps: u64,
    /// Steps measured after the warm-up (at least 1).
    pub measured: u64,
    /// A time-series row every this many steps.
    pub row_every: u64,
    /// A snapshot every this many steps (`u64::MAX`: none).
    pub snap_every: u64,
    /// An analysis sample every this many steps.
    pub sample_every: u64,
    /// Analysis batches (batch means).
    pub batches: usize,
    /// Steps of the whole run.
    pub steps: u64,
}

impl Schedule {
    /// The schedule of a resolved scene.
    pub fn of(r: &Resolved) -> Self {
        let s = &r.scene;
        let an = &s.analysis;
        let warm = an.warmup_transits * r.transit_time;
        let warm_steps = if warm.is_finite() {
            (warm / r.dt).ceil() as u64
        } else {
            0
        };
        let rows = s.output.time_series_rows.max(1) as u64;
        Schedule {
            warm_steps,
            measured: r.steps.saturating_sub(warm_steps).max(1),
            row_every: (r.steps / rows).max(1),
            snap_every: if s.output.snapshots > 0 {
                (r.steps / s.output.snapshots as u64).max(1)
            } else {
                u64::MAX
            },
            sample_every: r.sample_every,
            batches: an.batches,
            steps: r.steps,
        }
    }

    /// The next step after `step` at which some observer needs the state
    /// (at most 1000 steps ahead, so that progress and stop requests are
    /// seen), never beyond the end.
    /// What is due at `step`: an analysis sample, a time-series row, a
    /// snapshot.
    pub fn due(&self, step: u64) -> Due {
        Due {
            sample: step > self.warm_steps && step % self.sample_every == 0,
            row: step % self.row_every == 0 || step == self.steps,
            snapshot: step % self.snap_every == 0 && step != self.steps,
        }
    }

    pub fn next_need(&self, step: u64) -> u64 {
        let next_multiple = |s: u64, every: u64| {
            if every == u64::MAX {
                u64::MAX
            } else {
                (s / every + 1) * every
            }
        };
        // Stretches of at most 1000 steps that end at multiples of 1000
        // (not 1000 after wherever a stretch began), so that where a run
        // stops does not move the later stretches.
        next_multiple(step, 1000)
            .min(self.steps)
            .min(next_multiple(step, self.row_every))
            .min(next_multiple(step, self.snap_every))
            .min(next_multiple(step.max(self.warm_steps), self.sample_every))
    }
}

/// What an observation step holds (`Schedule::due`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Due {
    pub sample: bool,
    pub row: bool,
    pub snapshot: bool,
}

/// A snapshot taken during the run, for the caller to write.
#[derive(Debug, Clone)]
pub struct Snapshot {
    /// Its number (1, 2, ...), in the file stem `snapshot_NNN`.
    pub number: usize,
    /// Simulated time [s].
    pub time: f64,
    /// x, y, z, species of the box particles.
    pub table: CsvTable,
    /// Everything the particle files hold (with `output.vtk` or
    /// `output.lammps_dump`).
    pub particles: Option<crate::particle_files::ParticleRows>,
}

/// The particle flux through the outflow face per y-bin, counted after the
/// warm-up from the exits the world records (duct scenes).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct OutflowFlux {
    /// Particles per equal bin of y across the box [-].
    pub counts: Vec<u64>,
    /// Exits after this time are counted [s].
    pub since: f64,
    /// Box width Ly [m].
    pub width: f64,
}

impl OutflowFlux {
    /// Count the exits the world recorded since the last drain.
    pub fn drain<const D: usize>(&mut self, w: &mut World<D>) {
        let Some(exits) = &mut w.exits else { return };
        let nb = self.counts.len();
        for (t, y) in exits.drain(..) {
            if nb > 0 && t > self.since {
                let b = ((y / self.width * nb as f64) as usize).min(nb - 1);
                self.counts[b] += 1;
            }
        }
    }
}

/// The observers of a particle run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Observers {
    pub mixing: MixingAccumulator,
    pub msd: MsdAccumulator,
    /// t, particles, volume fraction, kinetic energy, contacts per particle,
    /// largest overlap ratio.
    pub series: CsvTable,
    /// Sum and number of the box counts sampled (mean particle count).
    pub count_sum: f64,
    pub count_n: f64,
    /// Snapshots taken so far.
    pub snap_no: usize,
    /// The outflow flux profile (duct scenes with an outflow face).
    pub flux: Option<OutflowFlux>,
    /// The world's contact onsets and its time at the first analysis
    /// sample: the collision rate is measured from there (after the
    /// warm-up).
    pub collisions_since: Option<(ductmix_dem::world::Onsets, f64)>,
    /// g(σ) and ψ6 along x, every `STRUCTURE_EVERY`-th analysis sample.
    pub structure: ductmix_analysis::StructureAccumulator,
}

/// Every how many analysis samples the structure (g(σ), ψ6) is sampled: a
/// pass over the neighbours of every particle, so about a hundred times per
/// measured transit rather than two thousand (its statistics come from many
/// particles per sample).
pub const STRUCTURE_EVERY: u64 = 20;

impl Observers {
    /// Fresh observers for a scene measured on `geometry`.
    pub fn new(r: &Resolved, geometry: SliceGeometry) -> Self {
        let slices = geometry.positions.len();
        Observers {
            mixing: MixingAccumulator::new(geometry, r.scene.analysis.batches),
            msd: MsdAccumulator::new(r.transit_time.min(r.duration), 40),
            series: CsvTable::new(&[
                "t",
                "particles",
                "volume_fraction",
                "kinetic_energy",
                "contacts_per_particle",
                "max_overlap_ratio",
            ]),
            count_sum: 0.0,
            count_n: 0.0,
            snap_no: 0,
            flux: None,
            collisions_since: None,
            structure: {
                let s = &r.scene;
                let l = &s.domain.length;
                let faces = s.domain.faces.per_axis(s.dimension);
                let periodic = |k: usize| {
                    faces
                        .get(k)
                        .is_some_and(|f| f[0] == ductmix_scene::Face::Periodic)
                };
                ductmix_analysis::StructureAccumulator::new(
                    s.dimension,
                    s.particles.radius,
                    [l[0], l[1], if s.dimension == 3 { l[2] } else { 1.0 }],
                    [periodic(0), periodic(1), s.dimension == 3 && periodic(2)],
                    slices,
                )
            },
        }
    }

    /// Observe the world at `step` (the steps [`Schedule::next_need`] asked
    /// for); returns a snapshot when one is due.
    /// One time-series row at time `t` [s].
    pub fn push_row(&mut self, t: f64, s: &RowStatistics, r: &Resolved) {
        let n = s.box_particles as f64;
        self.series.push(vec![
            t,
            n,
            n * r.particle_volume / r.box_volume,
            s.kinetic_energy,
            s.contacts_per_particle,
            s.max_overlap_ratio,
        ]);
    }

    /// Whether the next analysis sample also samples the structure.
    pub fn structure_due(&self) -> bool {
        self.mixing.samples % STRUCTURE_EVERY == 0
    }

    /// Add one analysis sample at `step` of the box particles of `w` (all
    /// of them, or a rank's share: the slices' counts, the MSD and the box
    /// count then accumulate per rank, [`Self::reduce`] adds them up), the
    /// structure's sums of this sample (of the whole, or summed over the
    /// ranks; `None` when it is not due), the contact onsets so far (of the
    /// whole) and the time [s].
    pub fn sample<const D: usize>(
        &mut self,
        step: u64,
        sch: &Schedule,
        w: &World<D>,
        structure: Option<&ductmix_analysis::StructureSums>,
        onsets: ductmix_dem::world::Onsets,
    ) {
        let batch = (((step - sch.warm_steps - 1) * sch.batches as u64) / sch.measured)
            .min(sch.batches as u64 - 1) as usize;
        let structure_due = self.structure_due();
        let boxed = || (0..w.p.len()).filter(|&i| w.p.alive[i] && w.p.species[i] != 0);
        self.mixing
            .sample(batch, boxed().map(|i| (three(w.p.x[i]), w.p.species[i])));
        for i in boxed() {
            self.msd
                .add(w.time - w.p.entry_time[i], w.p.x[i][1] - w.p.entry_y[i]);
        }
        if self.collisions_since.is_none() {
            self.collisions_since = Some((onsets, w.time));
        }
        if let (true, Some(s)) = (structure_due, structure) {
            self.structure.add_sums(s);
        }
        self.count_sum += w.box_count() as f64;
        self.count_n += 1.0;
    }

    /// The observers of a split run after every rank sampled its own
    /// particles: the slices' counts, the MSD sums, the box counts and the
    /// outflow flux (each rank counts the exits through its own part) added
    /// up over the ranks (exactly: counts and exact sums), kept by rank 0,
    /// forgotten by the others (so that the sum over the ranks stays the
    /// whole). Every rank must call it; rank 0 then holds what one process
    /// holds.
    pub fn reduce(&mut self, comm: &dyn ductmix_core::comm::Communicator) {
        let mut v = vec![self.count_sum as i64];
        self.mixing.count_parts(&mut v);
        self.msd.parts(&mut v);
        if let Some(f) = &self.flux {
            v.extend(f.counts.iter().map(|&c| c as i64));
        }
        comm.allreduce_sum_i64(&mut v);
        if comm.rank() == 0 {
            self.count_sum = v[0] as f64;
            let mut rest = &v[1..];
            self.mixing.set_count_parts(&mut rest);
            self.msd.set_parts(&mut rest);
            if let Some(f) = &mut self.flux {
                for (c, &x) in f.counts.iter_mut().zip(rest) {
                    *c = x as u64;
                }
            }
        } else {
            self.forget_own();
        }
    }

    /// Forget what this rank accumulated for [`Self::reduce`]: a rank other
    /// than 0 of a run resumed from a checkpoint (which holds the whole).
    pub fn forget_own(&mut self) {
        self.count_sum = 0.0;
        self.mixing.clear_counts();
        self.msd.clear();
        if let Some(f) = &mut self.flux {
            f.counts.fill(0);
        }
    }

    pub fn observe<const D: usize>(
        &mut self,
        step: u64,
        w: &mut World<D>,
        sch: &Schedule,
        r: &Resolved,
    ) -> Option<Snapshot> {
        if let Some(f) = &mut self.flux {
            f.drain(w);
        }
        let due = sch.due(step);
        if due.sample {
            // The sums come before the overlaps are sampled: that may build
            // the list and reorder the particles.
            let structure = self.structure_due().then(|| {
                let pts = box_points(w);
                self.structure.sample_sums(&pts, 0..pts.len())
            });
            self.sample(step, sch, w, structure.as_ref(), w.contacts.onsets);
            w.sample_overlaps();
        }
        if due.row {
            self.push_row(w.time, &w.row_statistics(), r);
        }
        if due.snapshot {
            self.snap_no += 1;
            let o = &r.scene.output;
            return Some(Snapshot {
                number: self.snap_no,
                time: w.time,
                table: snapshot_table(w),
                particles: (o.vtk || o.lammps_dump || o.lammps_data).then(|| {
                    crate::particle_files::ParticleRows::of_world(w, r.scene.particles.density)
                }),
            });
        }
        None
    }
}

fn three<const D: usize>(x: ductmix_core::space::Vect<D>) -> [f64; 3] {
    [x[0], x[1], if D == 3 { x[2] } else { 0.0 }]
}

/// The centres of the box particles of `w` (z = 0 in 2D), in storage order.
pub fn box_points<const D: usize>(w: &World<D>) -> Vec<[f64; 3]> {
    (0..w.p.len())
        .filter(|&i| w.p.alive[i] && w.p.species[i] != 0)
        .map(|i| three(w.p.x[i]))
        .collect()
}

/// x, y, z and species of the box particles (the reservoir excluded).
pub fn snapshot_table<const D: usize>(w: &World<D>) -> CsvTable {
    let mut t = CsvTable::new(&["x", "y", "z", "species"]);
    for i in 0..w.p.len() {
        if w.p.alive[i] && w.p.species[i] != 0 {
            let x = w.p.x[i];
            t.push(vec![
                x[0],
                x[1],
                if D == 3 { x[2] } else { 0.0 },
                w.p.species[i] as f64,
            ]);
        }
    }
    t
}

/// A rank's points for a structure sample: its own box particles and, from
/// the other ranks, every box particle in the x-layers its own read
/// ([`StructureAccumulator::layer_is_read`]), all in the global order
/// (rank by rank, each in storage order); and the range of its own. Every
/// rank must call this.
pub fn structure_share<const D: usize>(
    comm: &dyn ductmix_core::comm::Communicator,
    w: &World<D>,
    acc: &ductmix_analysis::StructureAccumulator,
) -> (Vec<[f64; 3]>, std::ops::Range<usize>) {
    use ductmix_core::comm::from_bytes;
    let mine = box_points(w);
    let layers: Vec<usize> = mine.iter().map(|p| acc.x_layer(p[0])).collect();
    let (lo, hi) = layers.iter().fold((u64::MAX, 0u64), |(lo, hi), &l| {
        (lo.min(l as u64), hi.max(l as u64))
    });
    let ranges = comm.allgather_fixed(bytemuck::cast_slice(&[lo, hi]));
    let me = comm.rank();
    let send: Vec<Vec<u8>> = ranges
        .iter()
        .enumerate()
        .map(|(q, m)| {
            let r: Vec<u64> = from_bytes(m);
            if q == me || r[0] > r[1] {
                return Vec::new();
            }
            let (qlo, qhi) = (r[0] as usize, r[1] as usize);
            let pts: Vec<f64> = mine
                .iter()
                .zip(&layers)
                .filter(|&(_, &l)| acc.layer_is_read(l, qlo, qhi))
                .flat_map(|(p, _)| p.iter().copied())
                .collect();
            bytemuck::cast_slice(&pts).to_vec()
        })
        .collect();
    let got = comm.exchange(send);
    let mut pts = Vec::new();
    let mut own = 0..0;
    for (q, m) in got.iter().enumerate() {
        if q == me {
            own = pts.len()..pts.len() + mine.len();
            pts.extend_from_slice(&mine);
        } else {
            let v: Vec<f64> = from_bytes(m);
            pts.extend(v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]));
        }
    }
    (pts, own)
}
