//! The particle world: storage (structure of arrays), the neighbour list, the
//! contact law, boundaries, insertion, drag and the tracer coupling, stepped by
//! velocity Verlet in LAMMPS's order (docs/MODEL.md §1):
//!
//! 1. v += dt/2 F/m; x += dt v;
//! 2. boundaries (outflow, periodic, reflecting faces), inflow conversion;
//! 3. neighbour list rebuilt when some particle moved more than skin/2
//!    relative to the mean displacement (uniform streaming never triggers it);
//! 4. forces at the new positions with the half-step velocities;
//! 5. v += dt/2 F/m;
//! 6. drag: exact update towards the fluid velocity seen at the new time.
//!
//! Steps 4-5 of one step and 1-2 of the next run as one sweep over fixed
//! blocks of particles where every particle is a live box particle without
//! drag (the `blocks` module); elsewhere as separate passes, with the same
//! operations in the same order, so the results are bit for bit the same.
//!
//! Each effect is selected once from the configuration (an `Option`), outside
//! the loops; an effect that is off builds nothing (no neighbour list without
//! collisions, no tracers without turbulence, no fluid without drag).
//!
//! Scale-out: particles live in flat arrays with a stable `id`; faces are
//! handled per axis; the neighbour list is a cell list over the box extended
//! by a margin, so an x-slab with ghost layers maps onto it without a rewrite.

use crate::drag::DragLaw;
use crate::pack::{Region, describe_packing, pack, pack_sized};
use ductmix_core::NumericalFailure;
use ductmix_core::exact::ExactSum;
use ductmix_core::rng::{CounterRng, StreamKind};
use ductmix_core::space::Vect;
use ductmix_turbulence::inhomogeneous::{BoundTracers, InhomogeneousModel, TurbulenceField};
use ductmix_turbulence::{Integrator, ModelParams, TracerPool};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

mod blocks;
mod config;
mod contact;
mod diagnostics;
mod drift;
mod fluid;
mod images;
mod inflow;
mod multirate;
mod neighbors;
mod particles;
mod slab;
mod threads;

pub use config::*;
pub use contact::ContactLaw;
pub use diagnostics::{ParticleRecord, RowStatistics};
use drift::*;
use fluid::*;
use images::*;
pub use multirate::MultiRateStats;
pub use neighbors::NeighborList;
pub use particles::*;
pub(crate) use slab::StepAgreement;
pub use slab::{BalanceStats, Slab};
use threads::*;

/// The reservoir feeding the inflow: a pre-packed periodic slab of length
/// `length` replayed upstream of x = 0 and moving rigidly at the inflow
/// velocity. Reservoir particles become box particles when they cross x = 0,
/// so insertion never overlaps and holds ρv beyond what RSA can reach.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Reservoir<const D: usize> {
    pub pattern: Vec<Vect<D>>,
    /// The radius of each pattern site with a size spread [m]; empty for
    /// equal particles.
    #[serde(default)]
    pub radii: Vec<f64>,
    pub length: f64,
    /// x of the upstream edge of the upstream-most copy.
    pub upstream_edge: f64,
}

/// Running statistics of the contacts.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct ContactStats {
    /// Σ over force evaluations of contacts (pairs).
    pub contact_sum: f64,
    pub particle_sum: f64,
    pub max_overlap_ratio: f64,
    /// Histogram of δ/r in 1000 bins over [0, 1].
    pub overlap_hist: Vec<u64>,
    /// Pair contacts begun (collisions), with their speeds.
    pub onsets: Onsets,
    /// The exact sums behind `onsets`' two speed sums (so that they do not
    /// depend on how the blocks are shared among threads and ranks).
    #[serde(default)]
    pub onset_sums: [ExactSum; 2],
}

/// Contact onsets: a pair found in contact at a force evaluation whose
/// centres were 2r or more apart one step before. With velocity Verlet the
/// positions of the previous step are exactly x − dt v with the half-step
/// velocities the force pass reads, so the test needs no stored pair state
/// (a face crossing in that step is not undone: a reflected or wrapped
/// particle's onset may be missed, rarely). Sums are per block in a fixed
/// order, hence thread-independent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Onsets {
    /// Collisions (pairs) [-].
    pub count: f64,
    /// Σ over collisions of the normal approach speed −(v_i − v_j)·n [m/s].
    pub normal_speed_sum: f64,
    /// Σ over collisions of the relative speed |v_i − v_j| [m/s].
    pub speed_sum: f64,
}

impl Onsets {
    /// Count the pair at separation `d` (from j to i, images applied,
    /// |d| < 2r), relative velocity `v_rel` = v_i − v_j and unit normal `n`
    /// if it was not in contact one step `dt` before; `d2` = (2r)².
    #[inline(always)]
    pub fn observe<const D: usize>(
        &mut self,
        d: Vect<D>,
        v_rel: Vect<D>,
        n: Vect<D>,
        dt: f64,
        d2: f64,
    ) {
        if (d - dt * v_rel).norm_squared() >= d2 {
            self.count += 1.0;
            self.normal_speed_sum += -v_rel.dot(&n);
            self.speed_sum += v_rel.norm();
        }
    }
}

impl ContactStats {
    /// Add one block's or group's onsets (in the fixed block order).
    pub(crate) fn add_onsets(&mut self, o: &Onsets) {
        self.onsets.count += o.count;
        self.onset_sums[0].add(o.normal_speed_sum);
        self.onset_sums[1].add(o.speed_sum);
    }

    /// Bring `onsets`' speed sums up to date with the exact sums (once per
    /// pass, after the blocks' or groups' `add_onsets`).
    pub(crate) fn sync_onsets(&mut self) {
        self.onsets.normal_speed_sum = self.onset_sums[0].value();
        self.onsets.speed_sum = self.onset_sums[1].value();
    }
}

/// Wall time spent in the phases of [`World::advance`] (profiling).
#[derive(Debug, Clone, Copy, Default)]
pub struct PhaseTimes {
    /// Forces, kicks, drift and faces [s].
    pub forces_drift_s: f64,
    /// Tracer updates, reservoir, insertion and neighbour-list builds [s].
    pub pool_rebuild_s: f64,
    /// ... of which the neighbour-list builds (with the sort by cell) [s].
    pub rebuild_s: f64,
    /// Particle-steps timed [-].
    pub particle_steps: f64,
}

/// The whole state of a particle simulation.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct World<const D: usize> {
    pub cfg: WorldConfig<D>,
    pub time: f64,
    pub step: u64,
    pub p: Particles<D>,
    pub nbr: NeighborList,
    pub pool: Option<TracerPool<D>>,
    /// Tracer velocities at the previous pool time (for interpolation).
    pub pool_prev: Vec<f64>,
    /// Pool time of `pool.u` [s].
    pub pool_time: f64,
    /// The pool fluctuations per particle (`fluid::SeenCache`): derived
    /// state, gathered again at the next pool step after a restore.
    #[serde(skip)]
    pub(crate) seen: fluid::SeenCache<D>,
    /// The duct field (duct scenes).
    #[serde(skip)]
    pub field: FieldHandle,
    /// Time of the particle-bound tracer states' latest step [s].
    pub local_time: f64,
    /// Entries at the duct inflow that found no free place (dense inflow).
    pub insertions_skipped: u64,
    /// Times [s] and lateral positions y [m] of the particles that left
    /// through the outflow face since an observer last drained them; `None`:
    /// not recorded (the default, so that nothing grows unobserved).
    pub exits: Option<Vec<(f64, f64)>>,
    pub reservoir: Option<Reservoir<D>>,
    pub next_id: u64,
    pub contacts: ContactStats,
    pub inserted: u64,
    pub removed: u64,
    need_rebuild: bool,
    /// Removed particles still in storage (compacted at the next rebuild).
    dead: usize,
    /// Mean velocity of all particles in the previous drift pass [m/s]:
    /// the common motion that the rebuild criterion discounts.
    mean_velocity: Vect<D>,
    /// Bound on how far any particle has moved since the last build relative
    /// to the common displacement c = Σ v̄ dt: S = Σ_steps max_i |v_i − v̄| dt
    /// (|d_i − c| ≤ S by the triangle inequality, so the list is safe while
    /// S ≤ skin/2; uniform streaming adds nothing to S).
    drift_bound: f64,
    /// Largest |v_i − v̄| of the latest pass [m/s] (the multi-rate plan's
    /// first estimate of how far the skin lets H reach).
    last_deviation: f64,
    /// Fastest approach of a neighbour pair at the last build: (speed [m/s],
    /// ids); a pair closing more than r/2 in one step can pass through.
    pub fastest_approach: Option<(f64, u64, u64)>,
    /// Counters of the multi-rate scheme.
    pub multirate: MultiRateStats,
    /// Fine steps still to take of a multi-rate plan's fixed-step stretch
    /// that a stop request cut short: a resumed run finishes the stretch
    /// before it plans again, as the uninterrupted run did.
    fixed_left: u64,
    /// The largest H/dt the next multi-rate plan tries (0: no cap): where
    /// the groups of the latest plans closed, after a longer trial made too
    /// many members (multi-rate module).
    ratio_hint: u64,
    /// Wall time per phase, when profiling is on (`Some`); not serialised.
    #[serde(skip)]
    pub profile: Option<PhaseTimes>,
    /// Per block, the force contributions from pairs owned by other blocks
    /// (scratch of the force pass, kept for its capacity).
    #[serde(skip)]
    inbox: Vec<Vec<(u32, Vect<D>)>>,
    /// This rank's share of a run split into slabs along x (`slab`
    /// module); `None`: the whole run is here.
    #[serde(skip)]
    pub(crate) slab: Option<Box<Slab<D>>>,
    /// A world gathered for the observers (`World::gather_for_observers`):
    /// its ranks sampled the overlaps, it has no list to sample them.
    #[serde(skip)]
    pub(crate) sampled_by_ranks: bool,
    /// What the ranks of a split world agreed on with the common velocity
    /// of the latest drift (`World::across_ranks`), for the failure check
    /// and the rebuild decision of the same step (no further collective
    /// when nothing failed).
    #[serde(skip)]
    pub(crate) agreed: Option<StepAgreement>,
    /// A failure found in this step's force pass before its drift (the
    /// first pair closer than one radius), for `across_ranks`.
    #[serde(skip)]
    pub(crate) failing: bool,
    /// A stop asked for at the start of this step (agreed with the drift).
    #[serde(skip)]
    pub(crate) stop_asked: bool,
    /// Removed particles still in storage on all ranks together (a split
    /// world: agreed with each drift), so that every rank takes the same
    /// path through the step.
    #[serde(skip)]
    pub(crate) dead_everywhere: usize,
}

impl<const D: usize> World<D> {
    /// An empty world (no particles yet).
    pub fn new(cfg: WorldConfig<D>) -> Result<Self, String> {
        if let Some(s) = cfg.sizes {
            if !(s.half_width > 0.0 && s.half_width <= 0.5) {
                return Err(format!(
                    "a size spread's half-width must be in (0, 0.5], not {}",
                    s.half_width
                ));
            }
            if cfg.multirate.is_some_and(|m| m.max_ratio > 1) && cfg.contact.is_some() {
                return Err("multi-rate stepping does not handle a size spread yet (its contact bounds assume equal radii): set time.scheme = \"fixed\"".into());
            }
        }
        let pool = cfg
            .turbulence
            .map(|t| TracerPool::<D>::new(t.model, t.integrator, t.step, t.pool_size, cfg.seed));
        let pool_prev = pool.as_ref().map(|p| p.u.clone()).unwrap_or_default();
        let mut w = Self {
            cfg,
            time: 0.0,
            step: 0,
            p: Particles::default(),
            nbr: NeighborList::default(),
            pool,
            pool_prev,
            seen: Default::default(),
            pool_time: 0.0,
            field: FieldHandle::default(),
            local_time: 0.0,
            insertions_skipped: 0,
            exits: None,
            reservoir: None,
            next_id: 0,
            contacts: ContactStats {
                overlap_hist: vec![0; 1000],
                ..Default::default()
            },
            inserted: 0,
            removed: 0,
            need_rebuild: true,
            fixed_left: 0,
            ratio_hint: 0,
            dead: 0,
            mean_velocity: Vect::zeros(),
            drift_bound: 0.0,
            last_deviation: 0.0,
            fastest_approach: None,
            multirate: MultiRateStats::default(),
            profile: None,
            inbox: Vec::new(),
            slab: None,
            sampled_by_ranks: false,
            agreed: None,
            failing: false,
            stop_asked: false,
            dead_everywhere: 0,
        };
        if w.cfg.duct.is_some_and(|d| d.turbulence) {
            w.p.bound = Some(BoundTracers::default());
        }
        if w.cfg.faces[0][0] == FaceKind::Inflow && w.cfg.duct.is_none() {
            w.setup_reservoir()?;
        }
        Ok(w)
    }

    /// Attach the duct field (after `new` or after loading a checkpoint).
    pub fn attach_field(&mut self, field: Arc<dyn TurbulenceField + Send + Sync>) {
        self.field = FieldHandle(Some(field));
    }

    /// Mean fluid velocity along x at `x` [m/s].
    #[inline]
    pub fn mean_fluid_velocity(&self, x: &Vect<D>) -> f64 {
        match &self.field.0 {
            Some(f) => f.mean_velocity(x.as_slice()),
            None => self.cfg.mean_velocity,
        }
    }

    fn periodic(&self) -> [bool; D] {
        let mut p = [false; D];
        for k in 0..D {
            p[k] = self.cfg.faces[k][0] == FaceKind::Periodic;
        }
        p
    }

    /// Cutoff of the neighbour list: contact distance plus skin.
    fn cutoff(&self) -> f64 {
        2.0 * self.cfg.max_radius() + self.cfg.contact.map(|c| c.skin).unwrap_or(0.0)
    }

    /// One DEM step.
    pub fn step_once(&mut self) -> Result<(), NumericalFailure> {
        self.advance(1)
    }

    /// `n` DEM steps, with the scheme the configuration selects: the fixed
    /// step, or multi-rate stepping (the `multirate` module) where there
    /// are contacts to resolve.
    pub fn advance(&mut self, n: u64) -> Result<(), NumericalFailure> {
        self.advance_polled(n, None).map(|_| ())
    }

    /// Up to `n` DEM steps, stopping early between two steps when `stop` is
    /// raised; returns the steps taken. A run stopped after `k` steps is in
    /// the state of `advance(k)` (the fixed step), or between two plans of
    /// the multi-rate scheme with what is left of a fixed-step stretch
    /// recorded, so that stopping, checkpointing and going on gives the
    /// uninterrupted run's numbers bit for bit.
    pub fn advance_polled(
        &mut self,
        n: u64,
        stop: Option<&AtomicBool>,
    ) -> Result<u64, NumericalFailure> {
        match self.cfg.multirate {
            Some(mr) if self.cfg.contact.is_some() && mr.max_ratio > 1 => {
                // The many short passes of a macro step run on the pool's
                // own threads: called from outside the pool, each parallel
                // pass would be a round trip through the pool's queue.
                if rayon::current_thread_index().is_none() {
                    rayon::scope(|_| self.advance_multirate(n, mr, stop))
                } else {
                    self.advance_multirate(n, mr, stop)
                }
            }
            // The fixed step's passes, too, run on the pool's threads: the
            // thread that steps takes the first share of every pass itself,
            // and on one thread the tracers' and the kicks' parallel
            // iterators run inline instead of handing each pass to the
            // pool's one worker and back.
            _ if rayon::current_thread_index().is_none() => {
                rayon::scope(|_| self.advance_fixed_polled(n, stop))
            }
            _ => self.advance_fixed_polled(n, stop),
        }
    }

    /// `n` fixed DEM steps. Within the run the closing half kick and drag of one
    /// step are done in the same pass over the particles as the opening half
    /// kick and drift of the next (the same operations in the same order, so
    /// the results are those of `n` separate steps, with one pass fewer each).
    pub fn advance_fixed(&mut self, n: u64) -> Result<(), NumericalFailure> {
        self.advance_fixed_polled(n, None).map(|_| ())
    }

    /// Up to `n` fixed DEM steps, ending early (after a whole step, closed
    /// by its half kick) when `stop` is raised; returns the steps taken.
    pub(crate) fn advance_fixed_polled(
        &mut self,
        n: u64,
        stop: Option<&AtomicBool>,
    ) -> Result<u64, NumericalFailure> {
        self.advance_fixed_counted(n, stop).map(|(done, _)| done)
    }

    /// The same, also returning the particle-steps taken (the particle
    /// count summed over the steps, as the count changes with inflow).
    pub(crate) fn advance_fixed_counted(
        &mut self,
        n: u64,
        stop: Option<&AtomicBool>,
    ) -> Result<(u64, u64), NumericalFailure> {
        if n == 0 {
            return Ok((0, 0));
        }
        let mut particle_steps = 0u64;
        if self.need_rebuild {
            self.rebuild();
            self.check_approach()?;
            self.compute_forces()?;
        }
        let half_skin = 0.5 * self.cfg.contact.map(|c| c.skin).unwrap_or(f64::INFINITY);
        // With profiling on, the wall time of each phase is accumulated.
        let prof = self.profile.is_some();
        let now = || prof.then(std::time::Instant::now);
        let mut tt = [0.0f64; 3];
        let mut done = n;
        // A stop asked for during step s − 1, as all ranks agree on it.
        let mut stop_now = false;
        for s in 0..n {
            if s > 0 && stop_now {
                done = s;
                break;
            }
            self.stop_asked = stop.is_some_and(|f| f.load(Ordering::Relaxed));
            particle_steps += self.p.len() as u64;
            let t0 = now();
            // The forces of the previous step (s > 0), its closing half
            // kick, the opening half kick and drift of this one, faces and
            // the displacement check: in one sweep over the blocks where
            // every row is a live box particle (with or without drag).
            let dead = if self.slab.is_some() {
                self.dead_everywhere
            } else {
                self.dead
            };
            let fused = self.cfg.contact.is_some() && self.reservoir.is_none() && dead == 0;
            if s == 0 {
                self.drift(false)?;
            } else if fused {
                self.block_pass(true)?;
            } else {
                self.compute_forces()?;
                self.drift(true)?;
            }
            let t1 = now();
            self.advance_pool()?;
            self.advance_local()?;
            self.refill_reservoir();
            self.insert_duct();
            let t2 = now();
            let asked = self.stop_asked;
            let (rebuild, stop_agreed) = self.agree_rebuild(half_skin, asked);
            stop_now = stop_agreed;
            if rebuild {
                self.rebuild();
                self.check_approach()?;
            }
            if let (Some(t0), Some(t1), Some(t2)) = (t0, t1, t2) {
                tt[0] += (t1 - t0).as_secs_f64();
                tt[1] += t1.elapsed().as_secs_f64();
                tt[2] += t2.elapsed().as_secs_f64();
            }
        }
        if let Some(p) = &mut self.profile {
            p.forces_drift_s += tt[0];
            p.pool_rebuild_s += tt[1];
            p.rebuild_s += tt[2];
            p.particle_steps += done as f64 * self.p.len() as f64;
        }
        self.compute_forces()?;
        self.kick_and_drag()?;
        Ok((done, particle_steps))
    }

    /// Contact forces (and gravity) at the current positions and velocities.
    /// The forces at the current positions (see the `blocks` module).
    fn compute_forces(&mut self) -> Result<(), NumericalFailure> {
        self.block_pass(false)
    }
}
