//! The particle world: storage (structure of arrays), the neighbour list, the
//! contact law, boundaries, insertion, drag and the tracer coupling, stepped by
//! velocity Verlet in LAMMPS's order (MODEL.md §1):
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
use crate::pack::{Region, pack};
use ductmix_core::NumericalFailure;
use ductmix_core::rng::{CounterRng, StreamKind};
use ductmix_core::space::Vect;
use ductmix_turbulence::inhomogeneous::{
    InhomogeneousModel, Scheme, TurbulenceField, advance_state,
};
use ductmix_turbulence::{Integrator, ModelParams, TracerPool};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};

mod blocks;
use blocks::BLOCK;

/// What a face does (mirrors the scene's `Face`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum FaceKind {
    Inflow,
    Outflow,
    Periodic,
    Reflecting,
    Wall,
}

/// Linear spring-dashpot normal contact, F = (k δ + γ0 v_n) n (eq. 4), not clipped.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ContactLaw {
    /// Stiffness k [N/m].
    pub stiffness: f64,
    /// Damping γ0 [kg/s] (the same absolute value against walls, m_eff = m).
    pub damping: f64,
    /// Neighbour-list skin [m].
    pub skin: f64,
}

impl ContactLaw {
    /// The paper's contact: k = 1 N/m, γ0 = 1e-6 kg/s, skin 0.25 r.
    pub fn paper(radius: f64) -> Self {
        Self {
            stiffness: 1.0,
            damping: 1e-6,
            skin: 0.25 * radius,
        }
    }
}

/// The turbulence coupling: a pool of tracers, each particle bound to one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TurbulenceConfig {
    pub model: ModelParams,
    pub integrator: Integrator,
    pub pool_size: usize,
    /// Tracer step [s].
    pub step: f64,
}

/// A solved duct mean flow feeding the particles: the fluid velocity at a
/// particle is u(y,z) of the field and, with turbulence, σ_u w of the
/// particle's own tracer state, advanced every `tracer_step` with the local
/// σ_u, ∇σ_u, ε and Rλ at the particle (the second-order well-mixed form).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DuctCoupling {
    pub turbulence: bool,
    /// Step of the particle-bound tracers [s].
    pub tracer_step: f64,
    pub c0: f64,
    pub a0: f64,
    /// Floor on the local Rλ in σ_χ² and t_η (the model's range).
    pub r_lambda_floor: f64,
    /// Particles entering through x = 0 per second: ρv ∫ u dA / V_p [1/s].
    pub inflow_rate: f64,
    /// Largest u on the inflow face [m/s] (rejection sampling of entries).
    pub inflow_u_max: f64,
}

/// The field a duct scene samples (not serialised: re-attached on resume).
#[derive(Clone, Default)]
pub struct FieldHandle(pub Option<Arc<dyn TurbulenceField + Send + Sync>>);

impl std::fmt::Debug for FieldHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(if self.0.is_some() {
            "FieldHandle(attached)"
        } else {
            "FieldHandle(none)"
        })
    }
}

/// Everything the world needs, resolved from a scene.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct WorldConfig<const D: usize> {
    #[serde(with = "arr")]
    pub lengths: [f64; D],
    /// Faces [min, max] per axis.
    pub faces: Vec<[FaceKind; 2]>,
    pub radius: f64,
    pub mass: f64,
    /// DEM step [s].
    pub dt: f64,
    pub contact: Option<ContactLaw>,
    pub drag: Option<DragLaw>,
    pub turbulence: Option<TurbulenceConfig>,
    /// Uniform mean fluid velocity along x [m/s] (used with drag).
    pub mean_velocity: f64,
    /// A solved duct mean flow instead of the uniform one.
    #[serde(default)]
    pub duct: Option<DuctCoupling>,
    /// Gravity [m/s²].
    pub gravity: Option<Vec<f64>>,
    /// Velocity of inserted particles along x [m/s].
    pub inflow_velocity: f64,
    /// Target volume fraction ρv of the inflow.
    pub volume_fraction: f64,
    pub seed: u64,
}

impl<const D: usize> WorldConfig<D> {
    /// A box with the given faces and contact law and no other effect: no
    /// drag, turbulence, gravity or inflow (override fields as needed).
    pub fn collisions_only(
        lengths: [f64; D],
        faces: Vec<[FaceKind; 2]>,
        radius: f64,
        mass: f64,
        dt: f64,
        contact: Option<ContactLaw>,
    ) -> Self {
        Self {
            lengths,
            faces,
            radius,
            mass,
            dt,
            contact,
            drag: None,
            turbulence: None,
            mean_velocity: 0.0,
            duct: None,
            gravity: None,
            inflow_velocity: 0.0,
            volume_fraction: 0.0,
            seed: 1,
        }
    }
}

mod arr {
    use serde::{Deserialize, Deserializer, Serializer};
    pub fn serialize<S: Serializer, const D: usize>(a: &[f64; D], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(a.iter())
    }
    pub fn deserialize<'de, De: Deserializer<'de>, const D: usize>(
        d: De,
    ) -> Result<[f64; D], De::Error> {
        let v = Vec::<f64>::deserialize(d)?;
        v.try_into()
            .map_err(|_| serde::de::Error::custom("wrong length"))
    }
}

/// Species tag of reservoir particles (not yet inside the box).
pub const RESERVOIR: u8 = 0;

/// Particle storage, structure of arrays. Species 1 and 2 are in the box;
/// species 0 are reservoir particles upstream of the inflow face.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Particles<const D: usize> {
    pub id: Vec<u64>,
    pub species: Vec<u8>,
    pub x: Vec<Vect<D>>,
    pub v: Vec<Vect<D>>,
    pub f: Vec<Vect<D>>,
    pub tracer: Vec<u32>,
    /// Number of tracer bindings so far (position of the binding stream).
    pub binds: Vec<u32>,
    /// Time of entry into the box [s].
    pub entry_time: Vec<f64>,
    /// Lateral coordinate y at entry [m].
    pub entry_y: Vec<f64>,
    pub alive: Vec<bool>,
    /// Particle-bound tracer states (duct scenes with turbulence; empty
    /// otherwise): normalised velocity w, acceleration β, ζ, the stream, and
    /// the seen fluctuation σ_u w at the previous and latest tracer time.
    pub local: bool,
    pub lw: Vec<Vect<D>>,
    pub lb: Vec<Vect<D>>,
    pub lz: Vec<f64>,
    pub lrng: Vec<CounterRng>,
    pub lu_prev: Vec<Vect<D>>,
    pub lu_now: Vec<Vect<D>>,
}

impl<const D: usize> Particles<D> {
    pub fn len(&self) -> usize {
        self.id.len()
    }
    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }
    fn push(&mut self, id: u64, species: u8, x: Vect<D>, v: Vect<D>, t: f64) {
        self.id.push(id);
        self.species.push(species);
        self.x.push(x);
        self.v.push(v);
        self.f.push(Vect::zeros());
        self.tracer.push(0);
        self.binds.push(0);
        self.entry_time.push(t);
        self.entry_y.push(x[1]);
        self.alive.push(true);
        if self.local {
            self.lw.push(Vect::zeros());
            self.lb.push(Vect::zeros());
            self.lz.push(0.0);
            self.lrng
                .push(CounterRng::new(0, StreamKind::ParticleTracer, id));
            self.lu_prev.push(Vect::zeros());
            self.lu_now.push(Vect::zeros());
        }
    }
    fn permute(&mut self, order: &[usize]) {
        fn p<T: Clone + Send + Sync>(v: &mut Vec<T>, o: &[usize]) {
            *v = o.par_iter().map(|&i| v[i].clone()).collect();
        }
        p(&mut self.id, order);
        p(&mut self.species, order);
        p(&mut self.x, order);
        p(&mut self.v, order);
        p(&mut self.f, order);
        p(&mut self.tracer, order);
        p(&mut self.binds, order);
        p(&mut self.entry_time, order);
        p(&mut self.entry_y, order);
        p(&mut self.alive, order);
        if self.local {
            p(&mut self.lw, order);
            p(&mut self.lb, order);
            p(&mut self.lz, order);
            p(&mut self.lrng, order);
            p(&mut self.lu_prev, order);
            p(&mut self.lu_now, order);
        }
    }
}

/// A half Verlet neighbour list (j > i) in CSR form, in cell order; forces
/// are summed in a fixed order (see the `blocks` module), so results do not
/// depend on the thread count.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct NeighborList {
    pub start: Vec<u32>,
    pub index: Vec<u32>,
    /// The particle i owning each entry of `index` (i of the pair (i, j)).
    #[serde(default)]
    pub owner: Vec<u32>,
    /// Per block of `BLOCK` particles, the lowest block owning an entry
    /// that reaches into it (see the `blocks` module).
    #[serde(default)]
    pub first_reader: Vec<u32>,
    pub builds: u64,
}

impl NeighborList {
    /// Set `owner` from `start` (after a build, or after reading a
    /// checkpoint written before `owner` existed).
    pub fn fill_owner(&mut self) {
        self.owner.clear();
        self.owner.reserve(self.index.len());
        for (i, w) in self.start.windows(2).enumerate() {
            self.owner
                .extend(std::iter::repeat_n(i as u32, (w[1] - w[0]) as usize));
        }
    }
}

/// The reservoir feeding the inflow: a pre-packed periodic slab of length
/// `length` replayed upstream of x = 0 and moving rigidly at the inflow
/// velocity. Reservoir particles become box particles when they cross x = 0,
/// so insertion never overlaps and holds ρv beyond what RSA can reach.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Reservoir<const D: usize> {
    pub pattern: Vec<Vect<D>>,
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
    /// The duct field (duct scenes).
    #[serde(skip)]
    pub field: FieldHandle,
    /// Time of the particle-bound tracer states `p.lu_now` [s].
    #[serde(default)]
    pub local_time: f64,
    /// Entries at the duct inflow that found no free place (dense inflow).
    #[serde(default)]
    pub insertions_skipped: u64,
    /// Particles leaving through the outflow face, counted in equal bins of
    /// y after `since` [s] (set by the caller; empty = not counted).
    #[serde(default)]
    pub outflow_counts: Vec<u64>,
    #[serde(default)]
    pub outflow_since: f64,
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
    /// Fastest approach of a neighbour pair at the last build: (speed [m/s],
    /// ids); a pair closing more than r/2 in one step can pass through.
    pub fastest_approach: Option<(f64, u64, u64)>,
    /// Per block, the force contributions from pairs owned by other blocks
    /// (scratch of the force pass, kept for its capacity).
    #[serde(skip)]
    inbox: Vec<Vec<(u32, Vect<D>)>>,
}

/// What happened to a particle in the drift pass (bit flags).
const EV_REBIND: u8 = 1;
const EV_ENTERED: u8 = 2;
const EV_REMOVED: u8 = 4;
const EV_ESCAPE: u8 = 8;

/// Per-chunk result of the drift pass.
struct DriftChunk<const D: usize> {
    velocity_sum: Vect<D>,
    /// Largest |v_i − v̄| of the pass (|v_i| + |v̄| for a reflected particle).
    max_deviation: f64,
    /// (particle index, event flags, axis of an escape).
    events: Vec<(u32, u8, u8)>,
    /// First particle whose state was non-finite at the end of the previous step.
    nonfinite: Option<usize>,
}

/// The fluid seen by the particles at one time: what the closing half of a
/// step needs for the drag. Which mean flow and which turbulence apply is
/// decided here, once per pass, not per particle.
#[derive(Clone, Copy)]
struct FluidAt<'a, const D: usize> {
    drag: Option<DragLaw>,
    u_mean: f64,
    pool: Option<&'a TracerPool<D>>,
    prev: &'a [f64],
    frac: f64,
    field: Option<&'a (dyn TurbulenceField + Send + Sync)>,
    /// Particle-bound fluctuations at the previous and latest tracer time.
    local: Option<(&'a [Vect<D>], &'a [Vect<D>])>,
    local_frac: f64,
}

impl<'a, const D: usize> FluidAt<'a, D> {
    #[allow(clippy::too_many_arguments)]
    fn new(
        cfg: &WorldConfig<D>,
        pool: Option<&'a TracerPool<D>>,
        prev: &'a [f64],
        pool_time: f64,
        time: f64,
        field: Option<&'a (dyn TurbulenceField + Send + Sync)>,
        local: Option<(&'a [Vect<D>], &'a [Vect<D>])>,
        local_time: f64,
    ) -> Self {
        Self {
            drag: cfg.drag,
            u_mean: cfg.mean_velocity,
            pool,
            prev,
            frac: match pool {
                Some(p) => 1.0 - (pool_time - time) / p.step,
                None => 0.0,
            },
            field,
            local,
            local_frac: match cfg.duct {
                Some(d) if d.tracer_step > 0.0 => 1.0 - (local_time - time) / d.tracer_step,
                _ => 0.0,
            },
        }
    }

    /// Second half kick, then the exact drag update (box particles only).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn close_step(
        &self,
        v: &mut Vect<D>,
        f: &Vect<D>,
        x: &Vect<D>,
        i: usize,
        species: u8,
        tracer: u32,
        alive: bool,
        half_dt_over_m: f64,
        dt: f64,
    ) {
        if species == RESERVOIR {
            return;
        }
        *v += half_dt_over_m * f;
        if let (Some(law), true) = (self.drag, alive) {
            let mut us = Vect::<D>::zeros();
            us[0] = match self.field {
                Some(fl) => fl.mean_velocity(x.as_slice()),
                None => self.u_mean,
            };
            if let Some(pool) = self.pool {
                us += World::<D>::tracer_velocity(pool, self.prev, self.frac, tracer);
            }
            if let Some((a, b)) = self.local {
                us += a[i] + self.local_frac * (b[i] - a[i]);
            }
            let slip = us - *v;
            let k = law.slip_factor(slip.norm(), dt);
            *v = us - k * slip;
        }
    }
}

/// `f(i, item)` for every item, in parallel, with a stable mapping of items
/// to threads: thread t of the current pool always takes the t-th contiguous
/// share. The particle passes use it so that each core keeps its share of
/// the particle arrays in its own cache from one pass to the next (with work
/// stealing the shares wander between cores, and the data with them). The
/// results are in item order, and items are fixed-size chunks, so nothing
/// computed depends on the thread count. The workers wait for each other
/// and for the next region spinning (`KEEP_AWAKE_MICROS`), as MPI ranks do.
/// Counts the parallel regions of `stable_chunk_map` (the keep-awake
/// spinners of one region stop when the next begins).
static REGION_EPOCH: AtomicU64 = AtomicU64::new(0);

/// How long an idle worker spins after a region, waiting for the next
/// [µs]. A rayon worker idle for more than about 10 µs goes to sleep, and
/// waking it costs 10-50 µs (measured on the 2-core CI machine): at the
/// reference workloads' 30,000 particles a step's two regions take about
/// 30 and 80 µs, so without this the second core would sleep through a
/// third of every step. The gap between regions is a few µs; 200 µs bounds
/// the spin if a run stops.
const KEEP_AWAKE_MICROS: u64 = 200;

/// Spins while `cond` holds, at most `KEEP_AWAKE_MICROS`; the clock is
/// read once per 64 spins (a read costs more than the spin it bounds).
fn spin_while(cond: impl Fn() -> bool) {
    let t = std::time::Instant::now();
    let limit = std::time::Duration::from_micros(KEEP_AWAKE_MICROS);
    loop {
        for _ in 0..64 {
            if !cond() {
                return;
            }
            std::hint::spin_loop();
        }
        if t.elapsed() >= limit {
            return;
        }
    }
}

fn stable_chunk_map<T: Send, R: Send>(items: Vec<T>, f: impl Fn(usize, T) -> R + Sync) -> Vec<R> {
    let n = items.len();
    if rayon::current_num_threads() <= 1 || n <= 1 {
        return items
            .into_iter()
            .enumerate()
            .map(|(i, t)| f(i, t))
            .collect();
    }
    let slots: Vec<std::sync::Mutex<Option<T>>> = items
        .into_iter()
        .map(|t| std::sync::Mutex::new(Some(t)))
        .collect();
    let take = |i: usize| {
        slots[i]
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .take()
            .expect("each item is taken once")
    };
    REGION_EPOCH.fetch_add(1, Ordering::AcqRel);
    let done = AtomicUsize::new(0);
    let shares: Vec<Vec<R>> = rayon::broadcast(|ctx| {
        let (t, nt) = (ctx.index(), ctx.num_threads());
        let r: Vec<R> = (t * n / nt..(t + 1) * n / nt)
            .map(|i| f(i, take(i)))
            .collect();
        // Wait for the others spinning, not sleeping (see above), but not
        // for long: with several worlds on one pool (tests run in parallel)
        // a worker may be in another world's region, and rayon's own wait
        // (which runs other jobs meanwhile) must take over.
        done.fetch_add(1, Ordering::AcqRel);
        spin_while(|| done.load(Ordering::Acquire) < nt);
        r
    });
    let epoch = REGION_EPOCH.load(Ordering::Acquire);
    for _ in 1..rayon::current_num_threads() {
        rayon::spawn(move || {
            // A job that spins keeps its worker awake; it ends as soon as the
            // next region is posted, and the worker takes that at once.
            spin_while(|| REGION_EPOCH.load(Ordering::Acquire) == epoch);
        });
    }
    shares.into_iter().flatten().collect()
}

/// Adds a particle's velocity v to the sum and raises the largest squared
/// deviation |v − v̄|² of the pass. A mirrored particle moved at most |v| dt,
/// so its bound is |v| + |v̄| ≤ √(2(|v|² + |v̄|²)) (its velocity was
/// reversed). Squares here, one root per chunk.
#[inline(always)]
fn deviation<const D: usize>(
    v: &[f64],
    vbar: &[f64; D],
    vbar2: f64,
    mirrored: bool,
    velocity_sum: &mut [f64; D],
    max_dev2: &mut f64,
) {
    let mut dev2 = 0.0;
    let mut vi2 = 0.0;
    for k in 0..D {
        velocity_sum[k] += v[k];
        dev2 += (v[k] - vbar[k]) * (v[k] - vbar[k]);
        vi2 += v[k] * v[k];
    }
    if mirrored {
        dev2 = 2.0 * (vi2 + vbar2);
    }
    if dev2 > *max_dev2 {
        *max_dev2 = dev2;
    }
}

/// A slice of vectors as the flat slice of their components (nalgebra's
/// vectors are plain old data: bytemuck checks size and alignment).
fn flat<const D: usize>(s: &[Vect<D>]) -> &[f64] {
    bytemuck::cast_slice(s)
}

fn flat_mut<const D: usize>(s: &mut [Vect<D>]) -> &mut [f64] {
    bytemuck::cast_slice_mut(s)
}

/// The rows of one chunk of the drift pass.
struct DriftRows<'c, const D: usize> {
    xs: &'c mut [Vect<D>],
    vs: &'c mut [Vect<D>],
    fs: &'c [Vect<D>],
    ss: &'c [u8],
    al: &'c [bool],
    ts: &'c [u32],
}

/// What the drift pass reads, gathered once per pass (plain values, so the
/// loop keeps them in registers).
struct DriftKernel<'a, const D: usize> {
    dt: f64,
    /// Half kick factor dt / (2m) [s/kg].
    h: f64,
    uin: f64,
    r: f64,
    lengths: [f64; D],
    faces: [[FaceKind; 2]; D],
    track: bool,
    vbar: Vect<D>,
    v_res: Vect<D>,
    fluid: FluidAt<'a, D>,
    close_previous: bool,
    /// Per axis, the interval inside which a particle needs no face action
    /// (conservative: `faces` decides exactly) [m].
    inside_lo: [f64; D],
    inside_hi: [f64; D],
}

impl<const D: usize> DriftKernel<'_, D> {
    /// The faces for a particle that left the interior `inside_lo..inside_hi`
    /// on some axis: periodic wrap, reflection, outflow, wall escape.
    /// Returns the event flags, the axis of an escape and whether the
    /// particle was mirrored.
    #[cold]
    #[inline(never)]
    fn faces(&self, x: &mut [f64; D], v: &mut [f64; D]) -> (u8, u8, bool) {
        let (r, lengths, faces) = (self.r, self.lengths, self.faces);
        let mut ev = 0u8;
        let mut axis = 0u8;
        let mut mirrored = false;
        for k in 0..D {
            let [fmin, fmax] = faces[k];
            let l = lengths[k];
            if fmin == FaceKind::Periodic {
                if x[k] < 0.0 {
                    x[k] += l;
                } else if x[k] >= l {
                    x[k] -= l;
                }
                continue;
            }
            let (lo, hi) = if k == 0 { (0.0, l) } else { (r, l - r) };
            if x[k] < lo {
                match fmin {
                    FaceKind::Reflecting | FaceKind::Inflow => {
                        x[k] = 2.0 * lo - x[k];
                        v[k] = -v[k];
                        mirrored = true;
                        if fmin == FaceKind::Reflecting {
                            ev |= EV_REBIND;
                        }
                    }
                    FaceKind::Wall if x[k] < 0.0 => {
                        ev |= EV_ESCAPE;
                        axis = k as u8;
                    }
                    _ => {}
                }
            }
            if x[k] > hi {
                match fmax {
                    FaceKind::Outflow => ev |= EV_REMOVED,
                    FaceKind::Reflecting => {
                        x[k] = 2.0 * hi - x[k];
                        v[k] = -v[k];
                        mirrored = true;
                        ev |= EV_REBIND;
                    }
                    FaceKind::Wall if x[k] > l => {
                        ev |= EV_ESCAPE;
                        axis = k as u8;
                    }
                    _ => {}
                }
            }
        }
        (ev, axis, mirrored)
    }
    /// Closing half of the previous step (with the drag when `DRAG`), the
    /// opening half kick and drift, the faces and the deviation bound of the
    /// particles `base..base + rows.xs.len()`.
    #[inline(always)]
    fn chunk<const DRAG: bool, const FLAT: bool>(
        &self,
        base: usize,
        rows: DriftRows<'_, D>,
    ) -> DriftChunk<D> {
        let DriftRows {
            xs,
            vs,
            fs,
            ss,
            al,
            ts,
        } = rows;
        let (dt, h, uin) = (self.dt, self.h, self.uin);
        let track = self.track;
        let vbar: [f64; D] = self.vbar.into();
        let v_res: [f64; D] = self.v_res.into();
        let vbar2: f64 = vbar.iter().map(|c| c * c).sum();
        let close = self.close_previous;
        let mut velocity_sum = [0.0f64; D];
        let mut events = Vec::new();
        let mut max_dev2: f64 = 0.0;
        // 0 while every state is finite: 0 × (inf or NaN) is NaN.
        let mut poison = 0.0f64;
        let n = xs.len();
        let (vs, fs, ss, al, ts) = (&mut vs[..n], &fs[..n], &ss[..n], &al[..n], &ts[..n]);
        if FLAT {
            // Every row is a live box particle without drag: the kicks and
            // the drift are the same on every component, one flat loop that
            // the compiler vectorises (the same operations in the same order
            // as the row loop below).
            let xf = flat_mut(xs);
            let vf = flat_mut(vs);
            let ff = flat(fs);
            if close && track {
                // Non-finite states are found below: a velocity by the sum
                // of the velocities, a position by the interior test.
                for (v, f) in vf.iter_mut().zip(ff) {
                    *v += h * f;
                }
            } else if close {
                // An OR of flags (not a sum, which would chain the loop).
                let mut bad = false;
                for ((v, x), f) in vf.iter_mut().zip(xf.iter()).zip(ff) {
                    *v += h * f;
                    bad |= !(v.is_finite() & x.is_finite());
                }
                if bad {
                    poison = f64::NAN;
                }
            }
            for ((v, x), f) in vf.iter_mut().zip(xf.iter_mut()).zip(ff) {
                *v += h * f;
                *x += dt * *v;
            }
            // The faces and the deviation bound, reading the components in
            // place (copies of a 3-vector to the stack and back stall store
            // forwarding).
            for (li, (xc, vc)) in xf
                .chunks_exact_mut(D)
                .zip(vf.chunks_exact_mut(D))
                .enumerate()
            {
                // Not inside (NaN is never inside).
                let mut inside = true;
                for k in 0..D {
                    inside &= (xc[k] >= self.inside_lo[k]) & (xc[k] < self.inside_hi[k]);
                }
                let (mut ev, mut axis, mut mirrored) = (0u8, 0u8, false);
                if !inside {
                    if !xc.iter().all(|c| c.is_finite()) {
                        poison = f64::NAN;
                        continue;
                    }
                    let mut x = [0.0; D];
                    let mut v = [0.0; D];
                    x.copy_from_slice(xc);
                    v.copy_from_slice(vc);
                    (ev, axis, mirrored) = self.faces(&mut x, &mut v);
                    xc.copy_from_slice(&x);
                    vc.copy_from_slice(&v);
                }
                if track {
                    deviation(vc, &vbar, vbar2, mirrored, &mut velocity_sum, &mut max_dev2);
                }
                if ev != 0 {
                    events.push(((base + li) as u32, ev, axis));
                }
            }
            if track && !velocity_sum.iter().all(|c| c.is_finite()) {
                poison = f64::NAN;
            }
        }
        // The general row loop (the flat path above has done every row).
        let rows = if FLAT { 0 } else { n };
        for li in 0..rows {
            // Component by component on copies, each vector written once: a
            // store and a reload of differently split halves of one vector
            // stall store forwarding, which cost more than the arithmetic.
            let mut x: [f64; D] = xs[li].into();
            let mut v: [f64; D] = vs[li].into();
            let sp = ss[li];
            let alive = al[li];
            let f: [f64; D] = fs[li].into();
            if close {
                if DRAG {
                    let mut vv = Vect::<D>::from(v);
                    self.fluid.close_step(
                        &mut vv,
                        &fs[li],
                        &xs[li],
                        base + li,
                        sp,
                        ts[li],
                        alive,
                        h,
                        dt,
                    );
                    v = vv.into();
                } else if sp != RESERVOIR {
                    for k in 0..D {
                        v[k] += h * f[k];
                    }
                }
                for k in 0..D {
                    poison += 0.0 * (v[k] + x[k]);
                }
            }
            let mut ev = 0u8;
            let mut axis = 0u8;
            let mut mirrored = false;
            if sp == RESERVOIR {
                x[0] += dt * uin;
                if x[0] >= 0.0 {
                    ev |= EV_ENTERED;
                }
            } else if alive {
                for k in 0..D {
                    v[k] += h * f[k];
                    x[k] += dt * v[k];
                }
                // Most particles touch no face: one conservative test here,
                // the face logic out of line (so x and v stay in registers).
                let mut outside = false;
                for k in 0..D {
                    outside |= x[k] < self.inside_lo[k] || x[k] >= self.inside_hi[k];
                }
                if outside {
                    (ev, axis, mirrored) = self.faces(&mut x, &mut v);
                }
            }
            if track {
                let vi = if sp == RESERVOIR { v_res } else { v };
                deviation(
                    &vi,
                    &vbar,
                    vbar2,
                    mirrored,
                    &mut velocity_sum,
                    &mut max_dev2,
                );
            }
            xs[li] = x.into();
            vs[li] = v.into();
            if ev != 0 {
                events.push(((base + li) as u32, ev, axis));
            }
        }
        // The first non-finite state of the chunk, found only when there is one.
        let nonfinite = if poison == 0.0 {
            None
        } else {
            (0..n)
                .find(|&li| {
                    !(vs[li].iter().all(|c| c.is_finite()) && xs[li].iter().all(|c| c.is_finite()))
                })
                .map(|li| base + li)
                .or(Some(base))
        };
        DriftChunk {
            velocity_sum: velocity_sum.into(),
            max_deviation: max_dev2.sqrt(),
            events,
            nonfinite,
        }
    }
}

/// The minimum image on the periodic axes, as selects rather than branches
/// (a pair straddling a periodic face of a thin box is common enough for
/// a branch to miss): the half-lengths are +∞ on the other axes.
#[derive(Clone, Copy)]
struct Images<const D: usize> {
    lengths: [f64; D],
    half: [f64; D],
}

impl<const D: usize> Images<D> {
    fn new(lengths: [f64; D], periodic: [bool; D]) -> Self {
        let mut half = [f64::INFINITY; D];
        for k in 0..D {
            if periodic[k] {
                half[k] = 0.5 * lengths[k];
            }
        }
        Self { lengths, half }
    }
    #[inline(always)]
    fn apply(&self, d: &mut Vect<D>) {
        for k in 0..D {
            let l = self.lengths[k];
            let up = if d[k] > self.half[k] { l } else { 0.0 };
            let down = if d[k] < -self.half[k] { l } else { 0.0 };
            d[k] = d[k] - up + down;
        }
    }
}

impl<const D: usize> World<D> {
    /// An empty world (no particles yet).
    pub fn new(cfg: WorldConfig<D>) -> Result<Self, String> {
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
            pool_time: 0.0,
            field: FieldHandle::default(),
            local_time: 0.0,
            insertions_skipped: 0,
            outflow_counts: Vec::new(),
            outflow_since: 0.0,
            reservoir: None,
            next_id: 0,
            contacts: ContactStats {
                overlap_hist: vec![0; 1000],
                ..Default::default()
            },
            inserted: 0,
            removed: 0,
            need_rebuild: true,
            dead: 0,
            mean_velocity: Vect::zeros(),
            drift_bound: 0.0,
            fastest_approach: None,
            inbox: Vec::new(),
        };
        w.p.local = w.cfg.duct.is_some_and(|d| d.turbulence);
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
        2.0 * self.cfg.radius + self.cfg.contact.map(|c| c.skin).unwrap_or(0.0)
    }

    fn setup_reservoir(&mut self) -> Result<(), String> {
        let r = self.cfg.radius;
        let lx = self.cfg.lengths[0];
        let length = (40.0 * r).max(4.0 * self.cutoff()).min(lx.max(4.0 * r));
        let mut lo = [0.0; D];
        let mut hi = self.cfg.lengths;
        hi[0] = length;
        lo[0] = 0.0;
        let mut periodic = self.periodic();
        periodic[0] = true;
        let region = Region { lo, hi, periodic };
        let vol: f64 = (0..D).map(|k| hi[k] - lo[k]).product();
        let pv = ductmix_core::space::ball_volume(D, r);
        let n = (self.cfg.volume_fraction * vol / pv).round() as usize;
        let mut rng = CounterRng::new(self.cfg.seed, StreamKind::Insertion, 0);
        let mut pattern = pack(&region, r, n, self.cfg.volume_fraction, &mut rng)?;
        // Enter in order of decreasing x within a copy.
        pattern.sort_by(|a, b| b[0].total_cmp(&a[0]));
        self.reservoir = Some(Reservoir {
            pattern,
            length,
            upstream_edge: 0.0,
        });
        self.refill_reservoir();
        Ok(())
    }

    /// Keep at least one and a half reservoir copies upstream of x = 0.
    fn refill_reservoir(&mut self) {
        let u = self.cfg.inflow_velocity;
        let Some(res) = self.reservoir.as_mut() else {
            return;
        };
        while res.upstream_edge > -1.5 * res.length {
            let origin = res.upstream_edge - res.length;
            for q in &res.pattern {
                let mut x = *q;
                x[0] += origin;
                let mut v = Vect::<D>::zeros();
                v[0] = u;
                self.p.push(self.next_id, RESERVOIR, x, v, f64::NAN);
                self.next_id += 1;
            }
            res.upstream_edge = origin;
            self.need_rebuild = true;
        }
    }

    /// Fill the box with particles at the target ρv (random packing),
    /// velocity `inflow_velocity` along x, species by the half of y.
    pub fn fill_random(&mut self) -> Result<(), String> {
        let r = self.cfg.radius;
        let mut lo = [0.0; D];
        let hi = self.cfg.lengths;
        let mut periodic = self.periodic();
        if self.cfg.faces[0][0] == FaceKind::Inflow {
            periodic[0] = false;
            // The reservoir's centres reach up to x = 0: keep the fill's
            // centres at x ≥ 2r so the two packings do not overlap.
            lo[0] = self.cfg.radius;
        }
        let region = Region { lo, hi, periodic };
        let vol: f64 = self.cfg.lengths.iter().product();
        let n = (self.cfg.volume_fraction * vol / ductmix_core::space::ball_volume(D, r)).round()
            as usize;
        let mut rng = CounterRng::new(self.cfg.seed, StreamKind::InitialFill, 0);
        let pts = pack(&region, r, n, self.cfg.volume_fraction, &mut rng)?;
        for x in pts {
            let mut v = Vect::<D>::zeros();
            v[0] = if self.field.0.is_some() {
                self.mean_fluid_velocity(&x)
            } else {
                self.cfg.inflow_velocity
            };
            self.add_particle(x, v, None);
        }
        Ok(())
    }

    /// Add one box particle (species from y unless given) and bind it.
    pub fn add_particle(&mut self, x: Vect<D>, v: Vect<D>, species: Option<u8>) -> usize {
        let sp = species.unwrap_or(if x[1] < 0.5 * self.cfg.lengths[1] {
            1
        } else {
            2
        });
        let id = self.next_id;
        self.next_id += 1;
        self.p.push(id, sp, x, v, self.time);
        let i = self.p.len() - 1;
        self.bind_tracer(i);
        self.need_rebuild = true;
        i
    }

    fn bind_tracer(&mut self, i: usize) {
        if self.p.local {
            // Draw the state from its stationary law: w, β, ζ ~ N(0, 1).
            if self.p.binds[i] == 0 {
                self.p.lrng[i] =
                    CounterRng::new(self.cfg.seed, StreamKind::ParticleTracer, self.p.id[i]);
            }
            self.p.binds[i] += 1;
            let r = &mut self.p.lrng[i];
            for k in 0..D {
                let z = r.normal_pair();
                self.p.lw[i][k] = z[0];
                self.p.lb[i][k] = z[1];
            }
            self.p.lz[i] = r.normal();
            let sigma = self
                .field
                .0
                .as_ref()
                .map(|f| f.sample(self.p.x[i].as_slice()).sigma)
                .unwrap_or(0.0);
            self.p.lu_now[i] = sigma * self.p.lw[i];
            self.p.lu_prev[i] = self.p.lu_now[i];
            return;
        }
        if let Some(pool) = &self.pool {
            let mut rng = CounterRng::new(self.cfg.seed, StreamKind::TracerBinding, self.p.id[i]);
            rng.set_position(self.p.binds[i] as u64);
            self.p.tracer[i] = rng.below(pool.len() as u64) as u32;
            self.p.binds[i] += 1;
        }
    }

    /// Number of particles in the box (species 1 and 2, alive).
    pub fn box_count(&self) -> usize {
        self.p
            .species
            .iter()
            .zip(&self.p.alive)
            .filter(|(s, a)| **a && **s != RESERVOIR)
            .count()
    }

    /// Fluid velocity fluctuation seen by particle i at the current time.
    #[inline]
    fn tracer_velocity(pool: &TracerPool<D>, prev: &[f64], frac: f64, t: u32) -> Vect<D> {
        let t = t as usize;
        let mut u = Vect::<D>::zeros();
        for k in 0..D {
            let a = prev[t * D + k];
            let b = pool.u[t * D + k];
            u[k] = a + frac * (b - a);
        }
        u
    }

    /// Advance the tracer pool so that its latest time is ≥ the world time.
    fn advance_pool(&mut self) -> Result<(), NumericalFailure> {
        let t_now = self.time;
        if let Some(pool) = self.pool.as_mut() {
            while self.pool_time < t_now {
                self.pool_prev.clone_from(&pool.u);
                pool.advance()?;
                self.pool_time += pool.step;
            }
        }
        Ok(())
    }

    /// Advance the particle-bound tracer states so that their latest time is
    /// ≥ the world time, each with the local statistics at its particle.
    fn advance_local(&mut self) -> Result<(), NumericalFailure> {
        let (Some(duct), Some(field)) = (self.cfg.duct, self.field.0.clone()) else {
            return Ok(());
        };
        if !self.p.local {
            return Ok(());
        }
        let h = duct.tracer_step;
        let model = InhomogeneousModel {
            c0: duct.c0,
            a0: duct.a0,
            r_lambda_floor: duct.r_lambda_floor,
        };
        while self.local_time < self.time {
            const CH: usize = 1024;
            let bad = self
                .p
                .lw
                .par_chunks_mut(CH)
                .zip(self.p.lb.par_chunks_mut(CH))
                .zip(self.p.lz.par_chunks_mut(CH))
                .zip(self.p.lrng.par_chunks_mut(CH))
                .zip(self.p.lu_prev.par_chunks_mut(CH))
                .zip(self.p.lu_now.par_chunks_mut(CH))
                .zip(self.p.x.par_chunks(CH))
                .zip(self.p.species.par_chunks(CH))
                .zip(self.p.alive.par_chunks(CH))
                .enumerate()
                .map(|(ci, ((((((((w, b), z), r), up), un), xs), sp), al))| {
                    let mut bad = None;
                    for li in 0..w.len() {
                        if sp[li] == RESERVOIR || !al[li] {
                            continue;
                        }
                        let lt = field.sample(xs[li].as_slice());
                        advance_state(
                            &model,
                            Scheme::SecondOrder,
                            h,
                            &lt,
                            w[li].as_mut_slice(),
                            b[li].as_mut_slice(),
                            &mut z[li],
                            &mut r[li],
                        );
                        up[li] = un[li];
                        un[li] = lt.sigma * w[li];
                        if bad.is_none() && !un[li].iter().all(|c| c.is_finite()) {
                            bad = Some(ci * CH + li);
                        }
                    }
                    bad
                })
                .find_first(|b| b.is_some())
                .flatten();
            if let Some(i) = bad {
                let lt = field.sample(self.p.x[i].as_slice());
                return Err(NumericalFailure {
                    step: self.step,
                    time: self.time,
                    entity: format!("particle {}", self.p.id[i]),
                    quantity: format!(
                        "non-finite tracer velocity at x = {:?} (σ_u = {:e}, ε = {:e}, Rλ = {:e})",
                        self.p.x[i].as_slice(),
                        lt.sigma,
                        lt.dissipation,
                        lt.r_lambda
                    ),
                    cause: "the duct turbulence field is degenerate there (σ_u or ε zero): check the mean-flow solution and effects.mean_flow.wall_clamp_y_plus".into(),
                });
            }
            self.local_time += h;
        }
        Ok(())
    }

    /// Duct scenes: particles enter through x = 0 at the local rate
    /// ρv u(y,z)/V_p per unit area, at random places (rejection on u), moved
    /// in by the distance u covers in a random part of the step, without
    /// overlapping the particles near the inflow face.
    fn insert_duct(&mut self) {
        let Some(duct) = self.cfg.duct else {
            return;
        };
        if self.cfg.faces[0][0] != FaceKind::Inflow || duct.inflow_rate <= 0.0 {
            return;
        }
        let Some(field) = self.field.0.clone() else {
            return;
        };
        let dt = self.cfg.dt;
        let r = self.cfg.radius;
        let mut rng = CounterRng::new(self.cfg.seed, StreamKind::DuctInsertion, self.step);
        // Poisson count with mean rate·dt (inversion; the mean is small).
        let lambda = duct.inflow_rate * dt;
        let n = if lambda > 50.0 {
            (lambda + lambda.sqrt() * rng.normal()).round().max(0.0) as usize
        } else {
            let mut k = 0;
            let mut p = (-lambda).exp();
            let mut cdf = p;
            let u = rng.uniform();
            while u > cdf && k < 1000 {
                k += 1;
                p *= lambda / k as f64;
                cdf += p;
            }
            k
        };
        if n == 0 {
            return;
        }
        // With collisions, a new particle keeps a clearance of one skin from
        // every other: it cannot touch one before the next regular rebuild
        // (relative displacement since its insertion ≤ 2 × skin/2), so it
        // joins the list then, with an empty neighbour range until then.
        let skin = self.cfg.contact.map(|c| c.skin).unwrap_or(0.0);
        let clear2 = (2.0 * r + skin).powi(2);
        let listed = !self.need_rebuild && self.cfg.contact.is_some();
        let need_rebuild = self.need_rebuild;
        let reach = 2.0 * r + skin + duct.inflow_u_max * dt;
        let mut near: Vec<Vect<D>> = (0..self.p.len())
            .filter(|&i| self.p.alive[i] && self.p.x[i][0] < reach + 2.0 * r)
            .map(|i| self.p.x[i])
            .collect();
        let lengths = self.cfg.lengths;
        let periodic = self.periodic();
        let images = Images::new(lengths, periodic);
        for _ in 0..n {
            let mut placed = false;
            'tries: for _ in 0..50 {
                let mut x = Vect::<D>::zeros();
                for k in 1..D {
                    x[k] = if periodic[k] {
                        lengths[k] * rng.uniform()
                    } else {
                        r + (lengths[k] - 2.0 * r) * rng.uniform()
                    };
                }
                let u = field.mean_velocity(x.as_slice());
                if u <= 0.0 || rng.uniform() * duct.inflow_u_max > u {
                    continue;
                }
                x[0] = u * dt * rng.uniform();
                for q in &near {
                    let mut d = x - q;
                    images.apply(&mut d);
                    if d.norm_squared() < clear2 {
                        continue 'tries;
                    }
                }
                let mut v = Vect::<D>::zeros();
                v[0] = u;
                let i = self.add_particle(x, v, None);
                self.need_rebuild = need_rebuild;
                if listed {
                    let last = *self.nbr.start.last().unwrap_or(&0);
                    self.nbr.start.push(last);
                }
                self.p.entry_time[i] = self.time - x[0] / u;
                self.inserted += 1;
                near.push(x);
                placed = true;
                break;
            }
            if !placed {
                self.insertions_skipped += 1;
            }
        }
    }

    /// Rebuild the neighbour list (cell list, then per-particle neighbours in
    /// cell order); also compacts removed particles and reorders storage by
    /// cell for locality.
    pub fn rebuild(&mut self) {
        // Compact.
        let keep: Vec<usize> = (0..self.p.len()).filter(|&i| self.p.alive[i]).collect();
        if keep.len() != self.p.len() {
            self.p.permute(&keep);
        }
        self.dead = 0;
        if self.cfg.contact.is_none() {
            self.drift_bound = 0.0;
            self.need_rebuild = false;
            return;
        }
        let rc = self.cutoff();
        let periodic = self.periodic();
        let res_len = self
            .reservoir
            .as_ref()
            .map(|r| r.length * 3.0)
            .unwrap_or(0.0);
        let mut lo = [0.0; D];
        let mut hi = self.cfg.lengths;
        for k in 0..D {
            if !periodic[k] {
                lo[k] -= 2.0 * rc;
                hi[k] += 2.0 * rc;
            }
        }
        lo[0] -= res_len;
        let mut nc = [1usize; D];
        let mut cs = [0.0; D];
        for k in 0..D {
            let l = hi[k] - lo[k];
            nc[k] = ((l / rc).floor() as usize).clamp(1, 1 << 20);
            if periodic[k] && nc[k] < 3 {
                nc[k] = 1;
            }
            cs[k] = l / nc[k] as f64;
        }
        let n = self.p.len();
        // Cells are numbered with x (the streamwise axis, along which runs
        // are to be split into slabs) slowest: the neighbours of a particle
        // are then within a few y-z layers in storage, which keeps them in
        // the fastest cache.
        let cell_of = |x: &Vect<D>| -> usize {
            let mut f = 0usize;
            for k in 0..D {
                // floor, without the libm call of a baseline x86-64 build
                // (the argument is almost always non-negative).
                let a = (x[k] - lo[k]) / cs[k];
                let mut c = if a >= 0.0 { a as i64 } else { a.floor() as i64 };
                if periodic[k] {
                    c = c.rem_euclid(nc[k] as i64);
                } else {
                    c = c.clamp(0, nc[k] as i64 - 1);
                }
                f = f * nc[k] + c as usize;
            }
            f
        };
        let cells: Vec<usize> = self.p.x.par_iter().map(cell_of).collect();
        // Counting sort by cell (stable: ties keep their index order).
        let total: usize = nc.iter().product();
        let mut cstart = vec![0u32; total + 1];
        for &c in &cells {
            cstart[c + 1] += 1;
        }
        for c in 0..total {
            cstart[c + 1] += cstart[c];
        }
        let mut fill = cstart.clone();
        let mut order = vec![0usize; n];
        for (i, &c) in cells.iter().enumerate() {
            order[fill[c] as usize] = i;
            fill[c] += 1;
        }
        self.p.permute(&order);
        let lengths = self.cfg.lengths;
        let x = &self.p.x;
        let rc2 = rc * rc;
        let combos = 3usize.pow(D as u32);
        // A periodic axis with fewer than 3 cells maps several offsets onto
        // one cell: only then must visited cells be de-duplicated.
        let dedupe = (0..D).any(|k| periodic[k] && nc[k] < 3);
        // Parallel over blocks of cells; particles are in cell order, so the
        // concatenated lists are in particle order. The neighbour cells are
        // found once per cell, not once per particle.
        const CELLS_PER_BLOCK: usize = 1024;
        let images = Images::new(lengths, periodic);
        let vel = &self.p.v;
        // The stencil rows (offsets along the slow axes, the fastest axis
        // last) that can hold j > i: the own row and those after it.
        let mut rows: Vec<[isize; 3]> = Vec::new();
        for m in 0..3usize.pow(D as u32 - 1) {
            let mut row = [0isize; 3];
            let mut mm = m;
            for k in (0..D - 1).rev() {
                row[k] = (mm % 3) as isize - 1;
                mm /= 3;
            }
            if row[..D - 1] >= [0isize; 3][..D - 1] {
                rows.push(row);
            }
        }
        #[allow(clippy::type_complexity)]
        let parts: Vec<(Vec<u32>, Vec<u32>, (f64, usize, usize))> = (0..total
            .div_ceil(CELLS_PER_BLOCK))
            .into_par_iter()
            .map(|block| {
                let c_lo = block * CELLS_PER_BLOCK;
                let c_hi = (c_lo + CELLS_PER_BLOCK).min(total);
                let np = (cstart[c_hi] - cstart[c_lo]) as usize;
                let mut counts = Vec::with_capacity(np);
                let mut index = Vec::with_capacity(4 * np);
                let mut near = [(0usize, 0usize); 27];
                // Fastest approach of a neighbour pair (speed, i, j).
                let mut fastest = (0.0f64, 0usize, 0usize);
                // The cell's coordinates, counted along (no divisions).
                let mut ci = [0usize; D];
                let mut rem = c_lo;
                for k in (0..D).rev() {
                    ci[k] = rem % nc[k];
                    rem /= nc[k];
                }
                for c in c_lo..c_hi {
                    if c > c_lo {
                        for k in (0..D).rev() {
                            ci[k] += 1;
                            if ci[k] < nc[k] {
                                break;
                            }
                            ci[k] = 0;
                        }
                    }
                    let (p_lo, p_hi) = (cstart[c] as usize, cstart[c + 1] as usize);
                    if p_lo == p_hi {
                        continue;
                    }
                    // The candidate particles as ranges of storage. Where
                    // the slow axes are interior, the cells of a stencil row
                    // along the fastest axis are adjacent in the numbering:
                    // one range per row (two where the row wraps round a
                    // periodic face), and only the own row and the rows
                    // after it can hold j > i (5 rows of 9 in 3D, 2 of 3 in
                    // 2D). Ranges come in ascending order, so each list comes
                    // out sorted.
                    let mut nn = 0;
                    let slow_interior = (0..D - 1).all(|k| ci[k] >= 1 && ci[k] + 2 <= nc[k]);
                    let mut wraps = false;
                    if slow_interior {
                        let kf = D - 1;
                        let (z, nz) = (ci[kf], nc[kf]);
                        for row in &rows {
                            let mut base = 0usize;
                            for k in 0..D - 1 {
                                base = base * nc[k] + (ci[k] as isize + row[k]) as usize;
                            }
                            base *= nz;
                            let mut push = |a: usize, b: usize| {
                                near[nn] = (cstart[base + a] as usize, cstart[base + b] as usize);
                                nn += 1;
                            };
                            if !periodic[kf] {
                                push(z.saturating_sub(1), (z + 2).min(nz));
                            } else if nz == 1 {
                                push(0, 1);
                                wraps = true;
                            } else if z == 0 {
                                push(0, 2);
                                push(nz - 1, nz);
                                wraps = true;
                            } else if z == nz - 1 {
                                push(0, 1);
                                push(nz - 2, nz);
                                wraps = true;
                            } else {
                                push(z - 1, z + 2);
                            }
                        }
                    } else {
                        let mut cells = [0usize; 27];
                        let mut nf = 0;
                        'm: for m in 0..combos {
                            let mut mm = m;
                            let mut f = 0usize;
                            for k in 0..D {
                                let off = (mm % 3) as i64 - 1;
                                mm /= 3;
                                let mut cc = ci[k] as i64 + off;
                                if periodic[k] {
                                    cc = cc.rem_euclid(nc[k] as i64);
                                } else if cc < 0 || cc >= nc[k] as i64 {
                                    continue 'm;
                                }
                                f = f * nc[k] + cc as usize;
                            }
                            // A periodic axis with fewer than 3 cells maps several
                            // offsets onto one cell: visit each cell once.
                            if dedupe && cells[..nf].contains(&f) {
                                continue;
                            }
                            cells[nf] = f;
                            nf += 1;
                        }
                        for &f in &cells[..nf] {
                            near[nn] = (cstart[f] as usize, cstart[f + 1] as usize);
                            nn += 1;
                        }
                        wraps = true;
                    }
                    for i in p_lo..p_hi {
                        let before = index.len();
                        let xi = x[i];
                        for &(a, b) in &near[..nn] {
                            // Half list: only j > i is kept, so start there.
                            for j in a.max(i + 1)..b {
                                let mut d = xi - x[j];
                                if wraps {
                                    images.apply(&mut d);
                                }
                                let rr = d.norm_squared();
                                if rr < rc2 {
                                    index.push(j as u32);
                                    // Approach speed s/|d| > fastest, without a
                                    // root or a division unless it is.
                                    let s = -(vel[i] - vel[j]).dot(&d);
                                    if s > 0.0 && s * s > fastest.0 * fastest.0 * rr {
                                        fastest = (s / rr.sqrt().max(1e-300), i, j);
                                    }
                                }
                            }
                        }
                        if !slow_interior {
                            index[before..].sort_unstable();
                        }
                        counts.push((index.len() - before) as u32);
                    }
                }
                (counts, index, fastest)
            })
            .collect();
        // The parts into one list, in parallel: each part writes its own
        // ranges of `start`, `index` and `owner`.
        let mut fastest = (0.0f64, 0usize, 0usize);
        for (_, _, f) in &parts {
            if f.0 > fastest.0 {
                fastest = *f;
            }
        }
        let entries: usize = parts.iter().map(|p| p.1.len()).sum();
        let nbr = &mut self.nbr;
        nbr.start.clear();
        nbr.start.resize(n + 1, 0);
        nbr.index.clear();
        nbr.index.resize(entries, 0);
        nbr.owner.clear();
        nbr.owner.resize(entries, 0);
        {
            let mut jobs = Vec::with_capacity(parts.len());
            let (mut sr, mut ir, mut or) =
                (&mut nbr.start[1..], &mut nbr.index[..], &mut nbr.owner[..]);
            let (mut p0, mut e0) = (0usize, 0usize);
            for part in &parts {
                let (np, ne) = (part.0.len(), part.1.len());
                let (s, st) = std::mem::take(&mut sr).split_at_mut(np);
                let (ix, it) = std::mem::take(&mut ir).split_at_mut(ne);
                let (ow, ot) = std::mem::take(&mut or).split_at_mut(ne);
                (sr, ir, or) = (st, it, ot);
                jobs.push((s, ix, ow, p0, e0, part));
                p0 += np;
                e0 += ne;
            }
            jobs.into_par_iter()
                .for_each(|(s, ix, ow, p0, e0, (counts, index, _))| {
                    ix.copy_from_slice(index);
                    let mut acc = 0usize;
                    for (k, &c) in counts.iter().enumerate() {
                        ow[acc..acc + c as usize].fill((p0 + k) as u32);
                        acc += c as usize;
                        s[k] = (e0 + acc) as u32;
                    }
                });
        }
        self.nbr.fill_readers(n);
        self.fastest_approach =
            (fastest.0 > 0.0).then(|| (fastest.0, self.p.id[fastest.1], self.p.id[fastest.2]));
        self.nbr.builds += 1;
        self.drift_bound = 0.0;
        self.need_rebuild = false;
    }

    /// One DEM step.
    pub fn step_once(&mut self) -> Result<(), NumericalFailure> {
        self.advance(1)
    }

    /// `n` DEM steps. Within the run the closing half kick and drag of one
    /// step are done in the same pass over the particles as the opening half
    /// kick and drift of the next (the same operations in the same order, so
    /// the results are those of `n` separate steps, with one pass fewer each).
    pub fn advance(&mut self, n: u64) -> Result<(), NumericalFailure> {
        if n == 0 {
            return Ok(());
        }
        if self.need_rebuild {
            self.rebuild();
            self.check_approach()?;
            self.compute_forces()?;
        }
        let half_skin = 0.5 * self.cfg.contact.map(|c| c.skin).unwrap_or(f64::INFINITY);
        // DUCTMIX_PROFILE=1 prints the time per particle-step of each phase.
        let prof = std::env::var_os("DUCTMIX_PROFILE").is_some();
        let now = || prof.then(std::time::Instant::now);
        let mut tt = [0.0f64; 2];
        for s in 0..n {
            let t0 = now();
            // The forces of the previous step (s > 0), its closing half
            // kick, the opening half kick and drift of this one, faces and
            // the displacement check: in one sweep over the blocks where
            // every row is a live box particle without drag.
            let fused = self.cfg.contact.is_some()
                && self.cfg.drag.is_none()
                && self.reservoir.is_none()
                && self.dead == 0;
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
            if self.need_rebuild || self.dead * 8 > self.p.len() || self.drift_bound > half_skin {
                self.rebuild();
                self.check_approach()?;
            }
            if let (Some(t0), Some(t1)) = (t0, t1) {
                tt[0] += (t1 - t0).as_secs_f64();
                tt[1] += t1.elapsed().as_secs_f64();
            }
        }
        if prof {
            let ps = (n as f64) * self.p.len() as f64 * 1e-9;
            eprintln!(
                "ns/particle-step: forces+drift {:.1}, pool+rebuild {:.1}",
                tt[0] / ps,
                tt[1] / ps,
            );
        }
        self.compute_forces()?;
        self.kick_and_drag()
    }

    /// A neighbour pair that closes more than half a radius in one step can
    /// jump through each other between two force evaluations (the overlap
    /// check would never see it): stop with the pair and the advice.
    fn check_approach(&self) -> Result<(), NumericalFailure> {
        let (Some((speed, a, b)), Some(c)) = (self.fastest_approach, self.cfg.contact) else {
            return Ok(());
        };
        let r = self.cfg.radius;
        if speed * self.cfg.dt > 0.5 * r {
            let m_eff = 0.5 * self.cfg.mass;
            return Err(NumericalFailure {
                step: self.step,
                time: self.time,
                entity: format!("particles {a} and {b}"),
                quantity: format!(
                    "approach speed {speed:.4e} m/s closes {:.3} r in one step",
                    speed * self.cfg.dt / r
                ),
                cause: format!(
                    "the particles would pass through each other: the head-on overlap δ_max = v_n √(m_eff/k) = {:.3} r; raise effects.collisions.stiffness above {:.3e} N/m (δ_max < 0.1 r) and let the step follow t_c/20",
                    speed * (m_eff / c.stiffness).sqrt() / r,
                    m_eff * (speed / (0.1 * r)).powi(2)
                ),
            });
        }
        Ok(())
    }

    fn nonfinite(&self, i: usize) -> NumericalFailure {
        NumericalFailure {
            step: self.step,
            time: self.time,
            entity: format!("particle {}", self.p.id[i]),
            quantity: format!("non-finite state x = {:?}, v = {:?}", self.p.x[i].as_slice(), self.p.v[i].as_slice()),
            cause: "a force or velocity overflowed: the time step is too large for the contact law or the drag (see `ductmix check`)".into(),
        }
    }

    /// Half kick and drift of every particle, the faces (periodic wrap,
    /// reflection, outflow, wall escape, entry from the reservoir), and the
    /// largest squared deviation of a displacement since the last build from
    /// the common (mean) displacement. Per-particle work runs in parallel;
    /// the rare events are then applied in index order.
    fn drift(&mut self, close_previous: bool) -> Result<(), NumericalFailure> {
        // The rows are taken out of the world for the pass (a move, not a
        // copy), so that the kernel can borrow the rest of it.
        let mut xs = std::mem::take(&mut self.p.x);
        let mut vs = std::mem::take(&mut self.p.v);
        let chunks = {
            let kernel = self.drift_kernel(close_previous);
            let drag = kernel.fluid.drag.is_some();
            // No reservoir and no removed particle: every row is a live box
            // particle (the flat kick and drift apply).
            let all_live = self.reservoir.is_none() && self.dead == 0;
            let rows: Vec<DriftRows<D>> = xs
                .chunks_mut(BLOCK)
                .zip(vs.chunks_mut(BLOCK))
                .zip(self.p.f.chunks(BLOCK))
                .zip(self.p.species.chunks(BLOCK))
                .zip(self.p.alive.chunks(BLOCK))
                .zip(self.p.tracer.chunks(BLOCK))
                .map(|(((((xs, vs), fs), ss), al), ts)| DriftRows {
                    xs,
                    vs,
                    fs,
                    ss,
                    al,
                    ts,
                })
                .collect();
            stable_chunk_map(rows, |ci, rows| match (drag, all_live) {
                (true, _) => kernel.chunk::<true, false>(ci * BLOCK, rows),
                (false, true) => kernel.chunk::<false, true>(ci * BLOCK, rows),
                (false, false) => kernel.chunk::<false, false>(ci * BLOCK, rows),
            })
        };
        self.p.x = xs;
        self.p.v = vs;
        self.finish_drift(chunks)
    }

    /// What the drift pass reads: the step, the faces, the fluid for the
    /// drag, the common velocity of the previous pass.
    fn drift_kernel(&self, close_previous: bool) -> DriftKernel<'_, D> {
        let dt = self.cfg.dt;
        let m = self.cfg.mass;
        let uin = self.cfg.inflow_velocity;
        let r = self.cfg.radius;
        let lengths = self.cfg.lengths;
        let mut faces = [[FaceKind::Periodic; 2]; D];
        for k in 0..D {
            faces[k] = self.cfg.faces[k];
        }
        let track = self.cfg.contact.is_some();
        let vbar = self.mean_velocity;
        let mut v_res = Vect::<D>::zeros();
        v_res[0] = uin;
        let fluid = FluidAt::new(
            &self.cfg,
            self.pool.as_ref(),
            &self.pool_prev,
            self.pool_time,
            self.time,
            self.field.0.as_deref(),
            self.p
                .local
                .then_some((&self.p.lu_prev[..], &self.p.lu_now[..])),
            self.local_time,
        );
        // What needs a face action (see `DriftKernel::faces`): leaving a
        // periodic axis, passing a reflecting or inflow face by r (by 0 on
        // x), the outflow face, or going through a contact wall.
        let mut inside_lo = [f64::NEG_INFINITY; D];
        let mut inside_hi = [f64::INFINITY; D];
        for k in 0..D {
            let l = lengths[k];
            let (lo, hi) = if k == 0 { (0.0, l) } else { (r, l - r) };
            let [fmin, fmax] = faces[k];
            if fmin == FaceKind::Periodic {
                inside_lo[k] = 0.0;
                inside_hi[k] = l;
                continue;
            }
            inside_lo[k] = match fmin {
                FaceKind::Reflecting | FaceKind::Inflow => lo,
                FaceKind::Wall => 0.0,
                _ => f64::NEG_INFINITY,
            };
            inside_hi[k] = match fmax {
                FaceKind::Outflow | FaceKind::Reflecting => hi,
                FaceKind::Wall => l,
                _ => f64::INFINITY,
            };
        }
        DriftKernel {
            dt,
            h: 0.5 * dt / m,
            uin,
            r,
            lengths,
            faces,
            track,
            vbar,
            v_res,
            fluid,
            close_previous,
            inside_lo,
            inside_hi,
        }
    }

    /// After the drift pass (its chunks in particle order): the first
    /// non-finite state, the clock, the common velocity and the deviation
    /// bound, then the rare events in particle order.
    fn finish_drift(&mut self, chunks: Vec<DriftChunk<D>>) -> Result<(), NumericalFailure> {
        let dt = self.cfg.dt;
        let uin = self.cfg.inflow_velocity;
        let lengths = self.cfg.lengths;
        if let Some(i) = chunks.iter().find_map(|c| c.nonfinite) {
            return Err(self.nonfinite(i));
        }
        self.time += dt;
        self.step += 1;
        if let Some(res) = self.reservoir.as_mut() {
            res.upstream_edge += dt * uin;
        }
        let mut sum = Vect::<D>::zeros();
        let mut dev: f64 = 0.0;
        for c in &chunks {
            sum += c.velocity_sum;
            dev = dev.max(c.max_deviation);
        }
        if !self.p.is_empty() {
            self.mean_velocity = sum / self.p.len() as f64;
        }
        self.drift_bound += dev * dt;
        let t = self.time;
        for c in chunks {
            for (i, ev, axis) in c.events {
                let i = i as usize;
                if ev & EV_ESCAPE != 0 {
                    let side = if self.p.x[i][axis as usize] < 0.0 {
                        "min"
                    } else {
                        "max"
                    };
                    return Err(self.escape(i, axis as usize, side));
                }
                if ev & EV_REMOVED != 0 {
                    let nb = self.outflow_counts.len();
                    if nb > 0 && t > self.outflow_since {
                        let b = ((self.p.x[i][1] / lengths[1] * nb as f64) as usize).min(nb - 1);
                        self.outflow_counts[b] += 1;
                    }
                    self.p.alive[i] = false;
                    self.removed += 1;
                    self.dead += 1;
                }
                if ev & EV_REBIND != 0 {
                    self.bind_tracer(i);
                }
                if ev & EV_ENTERED != 0 {
                    let y = self.p.x[i][1];
                    self.p.species[i] = if y < 0.5 * lengths[1] { 1 } else { 2 };
                    self.p.entry_time[i] = t - self.p.x[i][0] / uin;
                    self.p.entry_y[i] = y;
                    self.bind_tracer(i);
                    self.inserted += 1;
                }
            }
        }
        Ok(())
    }

    /// Closing half of the last step: second half kick, the drag update
    /// towards the fluid velocity seen at the new time, the finite check.
    fn kick_and_drag(&mut self) -> Result<(), NumericalFailure> {
        let dt = self.cfg.dt;
        let m = self.cfg.mass;
        let fluid = FluidAt::new(
            &self.cfg,
            self.pool.as_ref(),
            &self.pool_prev,
            self.pool_time,
            self.time,
            self.field.0.as_deref(),
            self.p
                .local
                .then_some((&self.p.lu_prev[..], &self.p.lu_now[..])),
            self.local_time,
        );
        const CH: usize = 4096;
        let bad = self
            .p
            .v
            .par_chunks_mut(CH)
            .zip(self.p.f.par_chunks(CH))
            .zip(self.p.x.par_chunks(CH))
            .zip(self.p.species.par_chunks(CH))
            .zip(self.p.tracer.par_chunks(CH))
            .zip(self.p.alive.par_chunks(CH))
            .enumerate()
            .map(|(ci, (((((vs, fs), xs), ss), ts), al))| {
                let mut bad = None;
                for li in 0..vs.len() {
                    let v = &mut vs[li];
                    fluid.close_step(
                        v,
                        &fs[li],
                        &xs[li],
                        ci * CH + li,
                        ss[li],
                        ts[li],
                        al[li],
                        0.5 * dt / m,
                        dt,
                    );
                    if bad.is_none()
                        && !(v.iter().all(|c| c.is_finite())
                            && xs[li].iter().all(|c| c.is_finite()))
                    {
                        bad = Some(ci * CH + li);
                    }
                }
                bad
            })
            .find_first(|b| b.is_some())
            .flatten();
        match bad {
            Some(i) => Err(self.nonfinite(i)),
            None => Ok(()),
        }
    }

    fn escape(&self, i: usize, k: usize, side: &str) -> NumericalFailure {
        NumericalFailure {
            step: self.step,
            time: self.time,
            entity: format!("particle {}", self.p.id[i]),
            quantity: format!("position component {k} = {:e} m is outside the wall at {side}", self.p.x[i][k]),
            cause: "the particle went through a contact wall: the wall stiffness is too low for its speed (raise effects.collisions.stiffness) or the step too large".into(),
        }
    }

    /// Contact forces (and gravity) at the current positions and velocities.
    /// The forces at the current positions (see the `blocks` module).
    fn compute_forces(&mut self) -> Result<(), NumericalFailure> {
        self.block_pass(false)
    }

    /// Record the overlap distribution of the current contacts (for the summary).
    pub fn sample_overlaps(&mut self) {
        let Some(_) = self.cfg.contact else { return };
        if self.need_rebuild || self.nbr.start.len() < self.p.len() + 1 {
            self.rebuild();
        }
        let r = self.cfg.radius;
        let images = Images::new(self.cfg.lengths, self.periodic());
        for i in 0..self.p.len() {
            if !self.p.alive[i] || self.p.species[i] == RESERVOIR {
                continue;
            }
            for &j in &self.nbr.index[self.nbr.start[i] as usize..self.nbr.start[i + 1] as usize] {
                let j = j as usize;
                if j < i || !self.p.alive[j] {
                    continue;
                }
                let mut d = self.p.x[i] - self.p.x[j];
                images.apply(&mut d);
                let dist = d.norm();
                if dist < 2.0 * r {
                    let o = ((2.0 * r - dist) / r).min(0.9999);
                    self.contacts.overlap_hist[(o * 1000.0) as usize] += 1;
                }
            }
        }
    }

    /// Kinetic energy of the box particles [J].
    pub fn kinetic_energy(&self) -> f64 {
        let m = self.cfg.mass;
        let parts: Vec<f64> = self
            .p
            .v
            .par_chunks(4096)
            .zip(self.p.species.par_chunks(4096))
            .zip(self.p.alive.par_chunks(4096))
            .map(|((v, s), a)| {
                v.iter()
                    .zip(s)
                    .zip(a)
                    .filter(|((_, s), a)| **a && **s != RESERVOIR)
                    .map(|((v, _), _)| 0.5 * m * v.norm_squared())
                    .sum::<f64>()
            })
            .collect();
        parts.iter().sum()
    }

    /// Elastic energy stored in the contacts and walls, Σ ½ k δ² [J].
    pub fn potential_energy(&self) -> f64 {
        let Some(c) = self.cfg.contact else {
            return 0.0;
        };
        let r = self.cfg.radius;
        let lengths = self.cfg.lengths;
        let images = Images::new(lengths, self.periodic());
        let mut e = 0.0;
        for i in 0..self.p.len() {
            if !self.p.alive[i] || self.p.species[i] == RESERVOIR {
                continue;
            }
            for &j in &self.nbr.index[self.nbr.start[i] as usize..self.nbr.start[i + 1] as usize] {
                let j = j as usize;
                if j <= i || !self.p.alive[j] {
                    continue;
                }
                let mut d = self.p.x[i] - self.p.x[j];
                images.apply(&mut d);
                let delta = 2.0 * r - d.norm();
                if delta > 0.0 {
                    e += 0.5 * c.stiffness * delta * delta;
                }
            }
            for k in 0..D {
                if self.cfg.faces[k][0] == FaceKind::Wall && self.p.x[i][k] < r {
                    e += 0.5 * c.stiffness * (r - self.p.x[i][k]).powi(2);
                }
                if self.cfg.faces[k][1] == FaceKind::Wall && self.p.x[i][k] > lengths[k] - r {
                    e += 0.5 * c.stiffness * (self.p.x[i][k] - lengths[k] + r).powi(2);
                }
            }
        }
        e
    }

    /// Mean number of contacts per particle over all force evaluations.
    pub fn contacts_per_particle(&self) -> f64 {
        if self.contacts.particle_sum > 0.0 {
            2.0 * self.contacts.contact_sum / self.contacts.particle_sum
        } else {
            0.0
        }
    }
}
