//! The fluid seen by the particles: the mean flow, the tracer pool and its
//! interpolation, the particle-bound tracers of duct scenes, the drag.

use super::*;

/// The fluid seen by the particles at one time: what the closing half of a
/// step needs for the drag. Which mean flow and which turbulence apply is
/// decided here, once per pass, not per particle.
#[derive(Clone, Copy)]
pub(crate) struct FluidAt<'a, const D: usize> {
    pub(crate) drag: Option<DragLaw>,
    pub(crate) u_mean: f64,
    pub(crate) pool: Option<&'a TracerPool<D>>,
    pub(crate) prev: &'a [f64],
    pub(crate) frac: f64,
    pub(crate) field: Option<&'a (dyn TurbulenceField + Send + Sync)>,
    /// Particle-bound fluctuations at the previous and latest tracer time.
    pub(crate) local: Option<&'a BoundTracers<D>>,
    pub(crate) local_frac: f64,
    /// The pool tracers' fluctuations gathered per particle (`SeenCache`),
    /// where it is current.
    pub(crate) seen: Option<&'a SeenCache<D>>,
    /// The number of the pool's first tracer: a split world holds a share
    /// of the pool, and its particles read their tracers from the cache,
    /// which the ranks fill for each other.
    pub(crate) pool_first: usize,
    /// With a size spread: each particle's radius [m] and the radius r of
    /// the drag law's constants [m].
    pub(crate) sizes: Option<(&'a [f64], f64)>,
}

impl<const D: usize> FluidAt<'_, D> {
    /// The drag's slip factor of particle `i` at slip `s` [m/s] over `h`
    /// [s]. With a size spread the law of radius r_i = ρ r is the law of r
    /// at slip ρ s over h/ρ² (every law here: Stokes τ ∝ r², quadratic
    /// K ∝ 1/r, and Schiller–Naumann's Bernoulli equation in u = ρ s and
    /// t/ρ²; docs/MODEL.md §3).
    #[inline(always)]
    pub(crate) fn slip_factor_of(&self, law: &DragLaw, i: usize, s: f64, h: f64) -> f64 {
        match self.sizes {
            Some((radius, r)) => {
                let rho = radius[i] / r;
                law.slip_factor(rho * s, h / (rho * rho))
            }
            None => law.slip_factor(s, h),
        }
    }
}

/// The pool fluctuation seen by each particle at the two tracer times of
/// the current interval, gathered in particle order when the pool advances
/// (and carried along when the particles are reordered): the drift pass
/// then reads them in sequence instead of two random places of the pool per
/// particle and step (the pool is larger than the caches: on the paper's 2D
/// scene at Rλ = 1000 those reads were a third of the step's time, for a
/// pool that moves once per 126 steps). An entry holds the tracer it was
/// gathered for: a particle bound anew, inserted or otherwise not matching
/// reads the pool itself, so the numbers are the same either way
/// (`base + frac·delta` is the interpolation's own arithmetic). The three
/// parts of an entry are stored together (`SeenRow`): the drift pass then
/// reads one stream instead of three (separate arrays of the tracer, base
/// and delta cost 1.9 ns more per particle-step on the paper's 2D scene at
/// Rλ = 1000, `ductmix bench effects --profile`, than the base alone).
#[derive(Debug, Clone, Default)]
pub struct SeenCache<const D: usize> {
    /// The pool's `steps_done` when gathered (valid only while equal).
    pub(crate) pool_step: Option<u64>,
    pub(crate) rows: Vec<SeenRow<D>>,
}

/// One particle's entry of the `SeenCache`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SeenRow<const D: usize> {
    /// The fluctuation at the previous tracer time [m/s].
    pub(crate) base: Vect<D>,
    /// Latest minus previous [m/s].
    pub(crate) delta: Vect<D>,
    /// The pool tracer it was gathered for.
    pub(crate) tracer: u32,
}

impl<const D: usize> SeenRow<D> {
    /// An entry that matches no tracer.
    pub(crate) const NONE: Self = Self {
        base: Vect::<D>::from_array_storage(nalgebra::ArrayStorage([[0.0; D]])),
        delta: Vect::<D>::from_array_storage(nalgebra::ArrayStorage([[0.0; D]])),
        tracer: u32::MAX,
    };

    /// The entry of tracer `t` from its fluctuations at the previous and
    /// latest tracer times (`prev`, `latest`) [m/s].
    #[inline]
    pub(crate) fn new(t: u32, prev: &[f64], latest: &[f64]) -> Self {
        Self {
            base: Vect::<D>::from_fn(|k, _| prev[k]),
            delta: Vect::<D>::from_fn(|k, _| latest[k] - prev[k]),
            tracer: t,
        }
    }
}

impl<const D: usize> SeenCache<D> {
    /// Reorder with the particles (`order[k]` = the old index of the new k;
    /// the indices left out are dropped) of which there are `n`: particles
    /// inserted since the gather get entries that match no tracer (they read
    /// the pool until the next). Where no row is dropped, in place, cycle by
    /// cycle: a second array of rows for the new order would be the run's
    /// peak memory (56 bytes per sphere: 529 against 475 bytes per particle
    /// in `ductmix bench memory`), the cycles need one byte per particle.
    /// Where rows are dropped (outflow), gathered into a new array as
    /// before: the order is then not a permutation of the rows (completing
    /// it for the cycles needs an index per row, and was not measured to
    /// pay).
    pub(crate) fn permute(&mut self, order: &[usize], n: usize) {
        if self.pool_step.is_none() {
            return;
        }
        let rows = &mut self.rows;
        if order.len() != n.max(rows.len()) {
            let old = &*rows;
            *rows = order
                .par_iter()
                .map(|&i| old.get(i).copied().unwrap_or(SeenRow::NONE))
                .collect();
            return;
        }
        if rows.len() < n {
            rows.reserve_exact(n - rows.len());
            rows.resize(n, SeenRow::NONE);
        }
        let mut done = vec![false; n];
        for start in 0..n {
            if done[start] {
                continue;
            }
            let first = rows[start];
            let mut j = start;
            loop {
                done[j] = true;
                let from = order[j];
                if from == start {
                    rows[j] = first;
                    break;
                }
                rows[j] = rows[from];
                j = from;
            }
        }
    }

    /// The tracer entry `i` was gathered for (none past the end).
    pub(crate) fn tracer(&self, i: usize) -> Option<u32> {
        self.rows.get(i).map(|r| r.tracer)
    }
}

impl<'a, const D: usize> FluidAt<'a, D> {
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn new(
        cfg: &WorldConfig<D>,
        pool: Option<&'a TracerPool<D>>,
        prev: &'a [f64],
        pool_time: f64,
        time: f64,
        field: Option<&'a (dyn TurbulenceField + Send + Sync)>,
        local: Option<&'a BoundTracers<D>>,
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
            seen: None,
            pool_first: 0,
            sizes: None,
        }
    }

    /// The fluid velocity seen by particle `i` at `x` bound to pool tracer
    /// `tracer`: the mean flow plus its tracer's fluctuation [m/s].
    #[inline(always)]
    pub(crate) fn seen_velocity(&self, x: &Vect<D>, i: usize, tracer: u32) -> Vect<D> {
        let mut us = Vect::<D>::zeros();
        us[0] = match self.field {
            Some(fl) => fl.mean_velocity(x.as_slice()),
            None => self.u_mean,
        };
        if let Some(pool) = self.pool {
            let row = self
                .seen
                .and_then(|c| c.rows.get(i))
                .filter(|r| r.tracer == tracer);
            us += match row {
                Some(r) => r.base + self.frac * r.delta,
                None => {
                    let t = (tracer as usize)
                        .checked_sub(self.pool_first)
                        .filter(|&t| t < pool.len())
                        .expect(
                            "a particle of a split world reads a tracer its cache does not hold",
                        );
                    World::<D>::tracer_velocity(pool, self.prev, self.frac, t as u32)
                }
            };
        }
        if let Some(b) = self.local {
            us += b.seen(i, self.local_frac);
        }
        us
    }

    /// Second half kick, then the exact drag update (box particles only).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn close_step(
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
        if let Some((law, us, slip)) =
            self.closing_kick(v, f, x, i, species, tracer, alive, half_dt_over_m)
        {
            let k = self.slip_factor_of(&law, i, slip.norm(), dt);
            *v = us - k * slip;
        }
    }

    /// The first part of `close_step`: the second half kick (box particles
    /// only), then, where the drag acts (a live box particle), its law, the
    /// seen velocity and the slip after the kick; the drag's update is then
    /// v = u_s − k(|slip|) slip. The drift's chunks find the factors k of
    /// all their rows between the two parts.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn closing_kick(
        &self,
        v: &mut Vect<D>,
        f: &Vect<D>,
        x: &Vect<D>,
        i: usize,
        species: u8,
        tracer: u32,
        alive: bool,
        half_dt_over_m: f64,
    ) -> Option<(DragLaw, Vect<D>, Vect<D>)> {
        if species == RESERVOIR {
            return None;
        }
        *v += half_dt_over_m * f;
        match (self.drag, alive) {
            (Some(law), true) => {
                let us = self.seen_velocity(x, i, tracer);
                Some((law, us, us - *v))
            }
            _ => None,
        }
    }
}

/// The pool tracer of particle `id`'s binding number `binds`: a uniform
/// draw from its own binding stream (one position per binding).
#[inline]
pub(crate) fn pool_binding(seed: u64, id: u64, binds: u32, pool_len: u64) -> u32 {
    let mut rng = CounterRng::new(seed, StreamKind::TracerBinding, id);
    rng.set_position(binds as u64);
    rng.below(pool_len) as u32
}

impl<const D: usize> World<D> {
    /// The fluid the particles see at `time` (within the current tracer
    /// intervals).
    pub(crate) fn fluid_at(&self, time: f64) -> FluidAt<'_, D> {
        let mut f = FluidAt::new(
            &self.cfg,
            self.pool.as_ref(),
            &self.pool_prev,
            self.pool_time,
            time,
            self.field.0.as_deref(),
            self.p.bound.as_ref(),
            self.local_time,
        );
        if let (Some(pool), Some(pool_step)) = (&self.pool, self.seen.pool_step) {
            if pool_step == pool.steps_done {
                f.seen = Some(&self.seen);
            }
        }
        f.pool_first = self.pool_first();
        if self.p.sized() {
            f.sizes = Some((&self.p.radius, self.cfg.radius));
        }
        f
    }

    /// The number of this world's first pool tracer (a split world holds a
    /// share of the pool; one process all of it: 0).
    pub(crate) fn pool_first(&self) -> usize {
        self.slab
            .as_ref()
            .and_then(|s| s.pool_bounds.get(s.rank()).copied())
            .unwrap_or(0)
    }

    /// The number of tracers in the whole pool.
    pub(crate) fn pool_total(&self) -> usize {
        match &self.slab {
            Some(s) if !s.pool_bounds.is_empty() => *s.pool_bounds.last().unwrap_or(&0),
            _ => self.pool.as_ref().map_or(0, |p| p.len()),
        }
    }

    /// Whether this world holds a share of a tracer pool split over ranks.
    pub(crate) fn pool_is_shared(&self) -> bool {
        self.pool.is_some()
            && self
                .slab
                .as_ref()
                .is_some_and(|s| !s.pool_bounds.is_empty())
    }

    /// Gather the pool fluctuations each particle sees (`SeenCache`), in
    /// particle order.
    pub(crate) fn gather_seen(&mut self) {
        if self.pool_is_shared() {
            self.fetch_seen(None);
            return;
        }
        let Some(pool) = &self.pool else {
            return;
        };
        let prev = &self.pool_prev;
        let c = &mut self.seen;
        // Into the rows' own allocation (a second array of rows beside the
        // first would raise the peak memory by a row per particle).
        c.rows.clear();
        c.rows.par_extend(self.p.tracer.par_iter().map(|&t| {
            let l = t as usize * D;
            SeenRow::new(t, &prev[l..l + D], &pool.u[l..l + D])
        }));
        c.pool_step = Some(pool.steps_done);
    }

    /// Gravity g [m/s²] (zero without gravity).
    pub(crate) fn gravity(&self) -> Vect<D> {
        match &self.cfg.gravity {
            Some(gv) => Vect::<D>::from_iterator(gv.iter().copied()),
            None => Vect::zeros(),
        }
    }

    /// The gravity force m g on one particle [N].
    pub(crate) fn weight(&self) -> Vect<D> {
        self.cfg.mass * self.gravity()
    }

    pub(crate) fn bind_tracer(&mut self, i: usize) {
        if self.p.bound.is_some() {
            // Draw the state from its stationary law: w, β, ζ ~ N(0, 1).
            let first = self.p.binds[i] == 0;
            self.p.binds[i] += 1;
            let sigma = self
                .field
                .0
                .as_ref()
                .map(|f| f.sample(self.p.x[i].as_slice()).sigma)
                .unwrap_or(0.0);
            let (seed, id) = (self.cfg.seed, self.p.id[i]);
            if let Some(b) = &mut self.p.bound {
                b.bind(i, seed, id, first, sigma);
            }
            return;
        }
        if self.pool.is_some() {
            let (seed, id, binds) = (self.cfg.seed, self.p.id[i], self.p.binds[i]);
            self.p.tracer[i] = pool_binding(seed, id, binds, self.pool_total() as u64);
            self.p.binds[i] += 1;
        }
    }

    /// Fluid velocity fluctuation seen by particle i at the current time.
    #[inline]
    pub(crate) fn tracer_velocity(
        pool: &TracerPool<D>,
        prev: &[f64],
        frac: f64,
        t: u32,
    ) -> Vect<D> {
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
    pub(crate) fn advance_pool(&mut self) -> Result<(), NumericalFailure> {
        let t_now = self.time;
        let mut moved = false;
        let first = self.pool_first();
        let split = self.slab.is_some();
        if let Some(mut pool) = self.pool.take() {
            while self.pool_time < t_now {
                self.pool_prev.clone_from(&pool.u);
                let mut r = pool.advance_share(first);
                if split {
                    // Each rank advanced its share: a failure on one is
                    // every rank's (the pool steps at the same times on all).
                    r = self.agree_now(r);
                }
                if r.is_err() {
                    self.pool = Some(pool);
                    return r;
                }
                self.pool_time += pool.step;
                moved = true;
            }
            self.pool = Some(pool);
        }
        if moved && (self.cfg.drag.is_some() || split) {
            self.gather_seen();
        }
        Ok(())
    }

    /// Advance the particle-bound tracer states so that their latest time is
    /// ≥ the world time, each with the local statistics at its particle.
    pub(crate) fn advance_local(&mut self) -> Result<(), NumericalFailure> {
        let (Some(duct), Some(field)) = (self.cfg.duct, self.field.0.clone()) else {
            return Ok(());
        };
        if self.p.bound.is_none() {
            return Ok(());
        }
        let h = duct.tracer_step;
        let model = InhomogeneousModel {
            c0: duct.c0,
            a0: duct.a0,
            r_lambda_floor: duct.r_lambda_floor,
        };
        while self.local_time < self.time {
            let (species, alive) = (&self.p.species, &self.p.alive);
            let bad = self.p.bound.as_mut().and_then(|b| {
                b.advance(&*field, &model, h, &self.p.x, |i| {
                    species[i] != RESERVOIR && alive[i]
                })
            });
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
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A cache of `len` rows whose entries name their old position.
    fn cache(len: usize) -> SeenCache<3> {
        SeenCache {
            pool_step: Some(7),
            rows: (0..len)
                .map(|i| SeenRow {
                    base: Vect::<3>::new(i as f64, 0.5, -1.0),
                    delta: Vect::<3>::new(-(i as f64), 2.0, 0.25),
                    tracer: i as u32,
                })
                .collect(),
        }
    }

    /// What `permute` must give: row k is old row `order[k]`, or no entry
    /// for a particle inserted after the gather.
    fn gathered(c: &SeenCache<3>, order: &[usize]) -> Vec<(u32, [f64; 6])> {
        order
            .iter()
            .map(|&i| c.rows.get(i).copied().unwrap_or(SeenRow::NONE))
            .map(|r| {
                let mut v = [0.0; 6];
                v[..3].copy_from_slice(r.base.as_slice());
                v[3..].copy_from_slice(r.delta.as_slice());
                (r.tracer, v)
            })
            .collect()
    }

    /// The in-place reorder (a permutation, with and without particles
    /// inserted since the gather) and the gathering one (particles
    /// dropped) both give each particle its own old row.
    #[test]
    fn reordering_the_seen_cache_keeps_each_row_with_its_particle() {
        let mut rng = CounterRng::new(11, StreamKind::TracerBinding, 3);
        for (rows, n, keep) in [(1000, 1000, 1000), (990, 1000, 1000), (1000, 1000, 930)] {
            let mut order: Vec<usize> = (0..n).collect();
            // A shuffle (Fisher–Yates), then near-sorted runs as after a build.
            for i in (1..n).rev() {
                order.swap(i, rng.below(i as u64 + 1) as usize);
            }
            order[..n / 2].sort_unstable();
            order.truncate(keep);
            let mut c = cache(rows);
            let want = gathered(&c, &order);
            c.permute(&order, n);
            let got: Vec<_> = (0..c.rows.len()).map(|k| gathered(&c, &[k])[0]).collect();
            assert_eq!(got.len(), keep);
            assert_eq!(got, want, "rows {rows}, particles {n}, kept {keep}");
        }
    }
}
