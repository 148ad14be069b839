//! The force pass over fixed blocks of particles, alone or fused with the
//! kick and drift of the next step.
//!
//! Storage is in cell order with x slowest, and the neighbour list is a half
//! list (j > i): the pairs owned by a block reach only into that block and a
//! few y-z layers ahead (and, across a periodic x face, into the last layer).
//! A particle's x and v are read only by owners at or before it, and its
//! force receives contributions only from them. So once the pairs of block b
//! are done, the force on every particle of b is complete, nothing later
//! reads b, and b can be kicked and drifted at once, while its rows are in
//! the fastest cache: one sweep over the particles per step instead of two,
//! each streaming the whole of x, v and f.
//!
//! Each thread takes a contiguous share of blocks, as an MPI rank takes a
//! slab. A block whose first reader lies in another share is *deferred*: its
//! x and v are copied for the readers beforehand (ghosts), the contributions
//! from the other share come through an outbox, and it is finished after
//! the parallel region. Every force is summed in one order whatever the
//! shares are: gravity, the pairs of its own block in list order, the pairs
//! from other blocks in owner order, then the walls.

use super::*;

/// A contribution to the force on particle `.0` from a pair owned by
/// another block [N].
type Contribution<const D: usize> = (u32, Vect<D>);

impl NeighborList {
    /// Set `first_reader` from `owner` and `index` for `n` particles.
    pub fn fill_readers(&mut self, n: usize) {
        let nb = n.div_ceil(BLOCK);
        self.first_reader.clear();
        self.first_reader.extend(0..nb as u32);
        for (&i, &j) in self.owner.iter().zip(&self.index) {
            let (bi, bj) = (i / BLOCK as u32, j as usize / BLOCK);
            // A ghost of a split world (j ≥ n) is read here, finished by
            // its owner.
            if bj < nb && bi < self.first_reader[bj] {
                self.first_reader[bj] = bi;
            }
        }
    }
}

/// The rows of one share of blocks (a contiguous range of particles).
struct ShareRows<'s, const D: usize> {
    /// Blocks `b0..b1`.
    b0: usize,
    b1: usize,
    /// Index of the share's first particle.
    lo: usize,
    x: &'s mut [Vect<D>],
    v: &'s mut [Vect<D>],
    f: &'s mut [Vect<D>],
    /// Contributions from other blocks of the share, per block of the share.
    inbox: &'s mut [Vec<Contribution<D>>],
}

/// Per block: contact statistics and, in a fused pass, the drift results.
struct BlockResult<const D: usize> {
    contacts: f64,
    /// Contact onsets and their speeds (`Onsets`).
    onsets: Onsets,
    max_overlap: f64,
    /// First pair closer than one radius: (i, j, δ/r).
    bad: Option<(usize, usize, f64)>,
    drift: Option<DriftChunk<D>>,
}

/// What the block pass reads (plain values and shared slices).
struct BlockKernel<'a, const D: usize> {
    n: usize,
    start: &'a [u32],
    index: &'a [u32],
    owner: &'a [u32],
    species: &'a [u8],
    alive: &'a [bool],
    tracer: &'a [u32],
    /// Whether each block is finished after the parallel region.
    deferred: &'a [bool],
    /// x and v of the deferred blocks as their readers in other shares see
    /// them; block b starts at `ghost_at[b]`.
    gx: &'a [Vect<D>],
    gv: &'a [Vect<D>],
    ghost_at: &'a [usize],
    /// Gravity force m g [N].
    mg: Vect<D>,
    r: f64,
    /// Each particle's radius with a size spread (empty for equal
    /// particles) [m], and the spread (its mass exponent).
    radius: &'a [f64],
    sizes: Option<SizeSpread>,
    /// The largest radius [m] (r for equal particles).
    r_max: f64,
    /// Contact distance squared (2r)² [m²].
    d2: f64,
    /// The step [s]: a pair in contact whose centres were 2r or more apart
    /// one step before (x − dt v) has just begun its contact.
    dt: f64,
    /// The contact law (eq. 4).
    law: ContactLaw,
    images: Images<D>,
    /// Per axis, the centre positions beyond which a contact wall pushes
    /// (r and L − r; ∓∞ without a wall) [m].
    wall_lo: [f64; D],
    wall_hi: [f64; D],
    /// The axes with a contact wall (the first `n_wall_axes`).
    wall_axes: [usize; D],
    n_wall_axes: usize,
    /// The kick and drift that follow the forces (fused pass), if any.
    drift: Option<&'a DriftKernel<'a, D>>,
}

impl<const D: usize> BlockKernel<'_, D> {
    fn rows(&self, b: usize) -> (usize, usize) {
        (b * BLOCK, ((b + 1) * BLOCK).min(self.n))
    }

    /// m_i/m of particle `i` (with a size spread) [-].
    #[inline(always)]
    fn mass_ratio(&self, i: usize) -> f64 {
        match self.sizes {
            Some(s) => s.mass_ratio(self.radius[i] / self.r),
            None => 1.0,
        }
    }

    /// The pairs owned by block `b`, its forces accumulated in `fb` (its
    /// rows, zeroed here): on the block's own particles directly, on other
    /// blocks of the share to their inbox, on other shares to `outbox`.
    /// `GUARD` is false when the world holds neither removed nor reservoir
    /// particles, so the liveness tests compile out.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn pairs<const GUARD: bool, const SIZED: bool>(
        &self,
        b: usize,
        (lo, x, v): (usize, &[Vect<D>], &[Vect<D>]),
        fb: &mut [Vect<D>],
        (b0, inbox): (usize, &mut [Vec<Contribution<D>>]),
        outbox: &mut Vec<Contribution<D>>,
    ) -> BlockResult<D> {
        let (plo, phi) = self.rows(b);
        let len = x.len();
        let (r, d2, law) = (self.r, self.d2, self.law);
        let mut contacts = 0.0;
        let mut onsets = Onsets::default();
        let mut maxo: f64 = 0.0;
        let mut bad = None;
        // Gravity first (the order of every sum is fixed: gravity, the
        // block's pairs, the other blocks' pairs, the walls).
        if SIZED {
            for (li, f) in fb.iter_mut().enumerate() {
                *f = self.mass_ratio(plo + li) * self.mg;
            }
        } else {
            for f in fb.iter_mut() {
                *f = self.mg;
            }
        }
        let (e0, e1) = (self.start[plo] as usize, self.start[phi] as usize);
        for (&i, &j) in self.owner[e0..e1].iter().zip(&self.index[e0..e1]) {
            let (i, j) = (i as usize, j as usize);
            if GUARD
                && (!self.alive[i]
                    || !self.alive[j]
                    || (self.species[i] == RESERVOIR && self.species[j] == RESERVOIR))
            {
                continue;
            }
            // j > i ≥ lo: j is in the share or in a later one (a ghost).
            let (li, lj) = (i - lo, j - lo);
            let local = lj < len;
            let ghost = |a: &[Vect<D>]| a[self.ghost_at[j / BLOCK] + j % BLOCK];
            let xj = if local { x[lj] } else { ghost(self.gx) };
            let mut d = x[li] - xj;
            self.images.apply(&mut d);
            let rr = d.norm_squared();
            // The contact distance r_i + r_j (2r for equal particles) and
            // the pair's mean radius, the unit of δ/r.
            let (sigma, r_pair, d2) = if SIZED {
                let s = self.radius[i] + self.radius[j];
                (s, 0.5 * s, s * s)
            } else {
                (2.0 * r, r, d2)
            };
            if rr < d2 {
                let vj = if local { v[lj] } else { ghost(self.gv) };
                let dist = rr.sqrt();
                let delta = sigma - dist;
                if delta > r_pair && bad.is_none() {
                    bad = Some((i, j, delta / r_pair));
                }
                let n = d / dist.max(1e-300);
                let v_rel = v[li] - vj;
                onsets.observe(d, v_rel, n, self.dt, d2);
                let fij = law.pair_force(delta, n, v_rel);
                fb[i - plo] += fij;
                if j < phi {
                    fb[j - plo] -= fij;
                } else if local {
                    inbox[j / BLOCK - b0].push((j as u32, -fij));
                } else {
                    outbox.push((j as u32, -fij));
                }
                contacts += 1.0;
                maxo = maxo.max(delta / r_pair);
            }
        }
        BlockResult {
            contacts,
            onsets,
            max_overlap: maxo,
            bad,
            drift: None,
        }
    }

    /// Completes block `b` (its rows `xb`, `vb`, `fb`, which already hold
    /// gravity and the block's own pairs) once every pair reaching it is
    /// done: the contributions of other blocks (in owner order) and the
    /// walls, then (fused pass) the kick and drift.
    #[inline(always)]
    fn finish<const GUARD: bool, const SIZED: bool>(
        &self,
        b: usize,
        (xb, vb, fb): (&mut [Vect<D>], &mut [Vect<D>], &mut [Vect<D>]),
        inbox: &mut Vec<Contribution<D>>,
        res: &mut BlockResult<D>,
    ) {
        let (plo, phi) = self.rows(b);
        for (j, c) in inbox.drain(..) {
            fb[j as usize - plo] += c;
        }
        let (r, law) = (self.r, self.law);
        let mut maxo = res.max_overlap;
        for (li, fi) in fb.iter_mut().enumerate() {
            let i = plo + li;
            if GUARD && (self.species[i] == RESERVOIR || !self.alive[i]) {
                continue;
            }
            let (xi, vi) = (&xb[li], &vb[li]);
            // With a size spread the walls are at r_i (the bounds are at
            // r_max, so that the test stays conservative).
            let ri = if SIZED { self.radius[i] } else { r };
            let mut near = false;
            for &k in &self.wall_axes[..self.n_wall_axes] {
                near |= (xi[k] < self.wall_lo[k]) | (xi[k] > self.wall_hi[k]);
            }
            if !near {
                continue;
            }
            for k in 0..D {
                let (lo, hi) = if SIZED {
                    let excess = self.r_max - ri;
                    (self.wall_lo[k] - excess, self.wall_hi[k] + excess)
                } else {
                    (self.wall_lo[k], self.wall_hi[k])
                };
                if xi[k] < lo {
                    let delta = ri - xi[k];
                    fi[k] += law.wall_force(delta, vi[k]);
                    maxo = maxo.max(delta / ri);
                }
                if xi[k] > hi {
                    let delta = xi[k] - hi;
                    fi[k] -= law.wall_force(delta, -vi[k]);
                    maxo = maxo.max(delta / ri);
                }
            }
        }
        res.max_overlap = maxo;
        // With a size spread the rows hold F m/m_i, so that every kick
        // (dt/2m) F gives the particle's own acceleration F/m_i.
        if SIZED {
            for (li, fi) in fb.iter_mut().enumerate() {
                *fi /= self.mass_ratio(plo + li);
            }
        }
        if let Some(dk) = self.drift {
            let rows = DriftRows {
                xs: xb,
                vs: vb,
                fs: fb,
                ss: &self.species[plo..phi],
                al: &self.alive[plo..phi],
                ts: &self.tracer[plo..phi],
            };
            // The fused pass runs only where every row is a live box
            // particle: the flat kick and drift, or with drag the same
            // chunk as the separate drift pass.
            res.drift = Some(if dk.fluid.drag.is_some() {
                dk.chunk::<true, false>(plo, rows)
            } else {
                dk.chunk::<false, true>(plo, rows)
            });
        }
    }

    /// One share, block by block; returns the per-block results and the
    /// contributions to other shares. In the fused pass the forces of a
    /// block finished here live only in a block-sized scratch (in the
    /// fastest cache): the world's `f` is rewritten by the closing force
    /// pass of `advance`.
    fn share<const GUARD: bool, const SIZED: bool>(
        &self,
        s: ShareRows<'_, D>,
    ) -> (Vec<BlockResult<D>>, Vec<Contribution<D>>) {
        let ShareRows {
            b0,
            b1,
            lo,
            x,
            v,
            f,
            inbox,
        } = s;
        let mut out = Vec::with_capacity(b1 - b0);
        let mut outbox = Vec::new();
        let mut scratch = vec![Vect::<D>::zeros(); if self.drift.is_some() { BLOCK } else { 0 }];
        for b in b0..b1 {
            let (plo, phi) = self.rows(b);
            let (ro, rs) = (plo - lo..phi - lo, 0..phi - plo);
            let done_here = !self.deferred[b];
            let fb = if done_here && self.drift.is_some() {
                &mut scratch[rs]
            } else {
                &mut f[ro.clone()]
            };
            let mut res = self.pairs::<GUARD, SIZED>(b, (lo, x, v), fb, (b0, inbox), &mut outbox);
            if done_here {
                let rows = (&mut x[ro.clone()], &mut v[ro], fb);
                self.finish::<GUARD, SIZED>(b, rows, &mut inbox[b - b0], &mut res);
            }
            out.push(res);
        }
        (out, outbox)
    }
}

impl<const D: usize> World<D> {
    /// The forces at the current positions (`fused == false`), or the forces
    /// followed by the closing half kick of this step and the opening half
    /// kick and drift of the next, block by block (`fused == true`, only
    /// where every row is a live box particle).
    pub(super) fn block_pass(&mut self, fused: bool) -> Result<(), NumericalFailure> {
        let mg = self.weight();
        let Some(c) = self.cfg.contact else {
            self.p.f.par_iter_mut().for_each(|f| *f = mg);
            if fused {
                return self.drift(true);
            }
            return Ok(());
        };
        // A split world first copies its ghosts from their owners.
        self.refresh_ghosts();
        let n = self.p.len();
        if self.nbr.owner.len() != self.nbr.index.len() {
            self.nbr.fill_owner();
        }
        let nb = n.div_ceil(BLOCK);
        if self.nbr.first_reader.len() != nb {
            self.nbr.fill_readers(n);
        }
        // The shares: thread t takes blocks b_t..b_{t+1} (as in
        // `stable_chunk_map`, one item per thread).
        let ns = rayon::current_num_threads().min(nb).max(1);
        let bounds: Vec<usize> = (0..=ns).map(|s| s * nb / ns).collect();
        let mut share_of = vec![0usize; nb];
        for s in 0..ns {
            share_of[bounds[s]..bounds[s + 1]].fill(s);
        }
        // Deferred: read by another share, or by another rank.
        let remote_read = self.slab.as_ref().map(|s| &s.remote_read[..]);
        let deferred: Vec<bool> = (0..nb)
            .map(|b| {
                share_of[self.nbr.first_reader[b] as usize] != share_of[b]
                    || remote_read.is_some_and(|r| r.get(b).copied().unwrap_or(false))
            })
            .collect();
        // Ghost copies of the deferred blocks for their readers.
        let mut ghost_at = vec![usize::MAX; nb];
        let mut gx = Vec::new();
        let mut gv = Vec::new();
        for b in (0..nb).filter(|&b| deferred[b]) {
            let (plo, phi) = (b * BLOCK, ((b + 1) * BLOCK).min(n));
            ghost_at[b] = gx.len();
            gx.extend_from_slice(&self.p.x[plo..phi]);
            gv.extend_from_slice(&self.p.v[plo..phi]);
        }
        // The ghosts of a split world: rows n.. (n a multiple of BLOCK
        // wherever there are ghosts), read like deferred blocks.
        let (mut guard_species, mut guard_alive) = (Vec::new(), Vec::new());
        let mut ghost_dead = false;
        if let Some(slab) = &self.slab {
            let g = &slab.ghosts;
            if !g.x.is_empty() {
                ghost_at.resize(nb + g.x.len().div_ceil(BLOCK), usize::MAX);
                for k in 0..g.x.len().div_ceil(BLOCK) {
                    ghost_at[nb + k] = gx.len() + k * BLOCK;
                }
                gx.extend_from_slice(&g.x);
                gv.extend_from_slice(&g.v);
                ghost_dead = g.alive.iter().any(|a| !a) || g.species.contains(&RESERVOIR);
            }
        }
        let guard = self.reservoir.is_some() || self.dead > 0 || ghost_dead;
        if guard && let Some(slab) = &self.slab {
            guard_species = self.p.species.clone();
            guard_species.extend_from_slice(&slab.ghosts.species);
            guard_alive = self.p.alive.clone();
            guard_alive.extend_from_slice(&slab.ghosts.alive);
        }
        debug_assert!(!(fused && guard), "the fused pass needs every row live");
        let r = self.cfg.radius;
        let r_max = self.cfg.max_radius();
        let sized = self.p.sized();
        let mut wall_lo = [f64::NEG_INFINITY; D];
        let mut wall_hi = [f64::INFINITY; D];
        let mut wall_axes = [0usize; D];
        let mut n_wall_axes = 0;
        for k in 0..D {
            let [lo, hi] = self.cfg.faces[k].map(|f| f == FaceKind::Wall);
            if lo {
                wall_lo[k] = r_max;
            }
            if hi {
                wall_hi[k] = self.cfg.lengths[k] - r_max;
            }
            if lo || hi {
                wall_axes[n_wall_axes] = k;
                n_wall_axes += 1;
            }
        }
        // The mutable rows leave the world for the pass (moves, not copies).
        let mut x = std::mem::take(&mut self.p.x);
        let mut v = std::mem::take(&mut self.p.v);
        let mut f = std::mem::take(&mut self.p.f);
        let mut inbox = std::mem::take(&mut self.inbox);
        inbox.resize_with(nb, Vec::new);
        let results: Vec<BlockResult<D>> = {
            let dk = fused.then(|| self.drift_kernel(true));
            let kernel = BlockKernel {
                n,
                start: &self.nbr.start,
                index: &self.nbr.index,
                owner: &self.nbr.owner,
                species: if guard_species.is_empty() {
                    &self.p.species
                } else {
                    &guard_species
                },
                alive: if guard_alive.is_empty() {
                    &self.p.alive
                } else {
                    &guard_alive
                },
                tracer: &self.p.tracer,
                deferred: &deferred,
                gx: &gx,
                gv: &gv,
                ghost_at: &ghost_at,
                mg,
                r,
                radius: &self.p.radius,
                sizes: self.cfg.sizes.filter(|_| sized),
                r_max,
                d2: 4.0 * r * r,
                dt: self.cfg.dt,
                law: c,
                images: Images::new(self.cfg.lengths, self.periodic()),
                wall_lo,
                wall_hi,
                wall_axes,
                n_wall_axes,
                drift: dk.as_ref(),
            };
            let mut items = Vec::with_capacity(ns);
            {
                let (mut xr, mut vr, mut fr) = (&mut x[..], &mut v[..], &mut f[..]);
                let mut ir = &mut inbox[..];
                for s in 0..ns {
                    let (b0, b1) = (bounds[s], bounds[s + 1]);
                    let rows = (b1 * BLOCK).min(n) - b0 * BLOCK;
                    let (xs, xt) = std::mem::take(&mut xr).split_at_mut(rows);
                    let (vs, vt) = std::mem::take(&mut vr).split_at_mut(rows);
                    let (fs, ft) = std::mem::take(&mut fr).split_at_mut(rows);
                    let (is, it) = std::mem::take(&mut ir).split_at_mut(b1 - b0);
                    (xr, vr, fr, ir) = (xt, vt, ft, it);
                    items.push(ShareRows {
                        b0,
                        b1,
                        lo: b0 * BLOCK,
                        x: xs,
                        v: vs,
                        f: fs,
                        inbox: is,
                    });
                }
            }
            let shares = stable_chunk_map(items, |_, s| match (guard, sized) {
                (true, false) => kernel.share::<true, false>(s),
                (false, false) => kernel.share::<false, false>(s),
                (true, true) => kernel.share::<true, true>(s),
                (false, true) => kernel.share::<false, true>(s),
            });
            // After the region: the contributions across shares (in share
            // order, which is owner order), then the deferred blocks.
            let mut results = Vec::with_capacity(nb);
            let mut outboxes = Vec::with_capacity(ns);
            for (res, out) in shares {
                results.extend(res);
                outboxes.push(out);
            }
            // A split world: the contributions to ghosts go to their owners,
            // and those from other ranks (earlier owners) come first.
            let mut remote = Vec::new();
            let mut local = Vec::new();
            for (j, cj) in outboxes.into_iter().flatten() {
                if (j as usize) < n {
                    local.push((j, cj));
                } else {
                    remote.push((j, cj));
                }
            }
            if self.slab.is_some() {
                for (j, cj) in self.exchange_contributions(remote) {
                    f[j as usize] += cj;
                }
            }
            for (j, cj) in local {
                f[j as usize] += cj;
            }
            for b in (0..nb).filter(|&b| deferred[b]) {
                let (plo, phi) = (b * BLOCK, ((b + 1) * BLOCK).min(n));
                let rows = (&mut x[plo..phi], &mut v[plo..phi], &mut f[plo..phi]);
                let (ib, res) = (&mut inbox[b], &mut results[b]);
                match (guard, sized) {
                    (true, false) => kernel.finish::<true, false>(b, rows, ib, res),
                    (false, false) => kernel.finish::<false, false>(b, rows, ib, res),
                    (true, true) => kernel.finish::<true, true>(b, rows, ib, res),
                    (false, true) => kernel.finish::<false, true>(b, rows, ib, res),
                }
            }
            results
        };
        self.p.x = x;
        self.p.v = v;
        self.p.f = f;
        self.inbox = inbox;
        let mut contacts = 0.0;
        let mut drift = Vec::with_capacity(if fused { nb } else { 0 });
        let mut first_bad = None;
        for res in results {
            contacts += res.contacts;
            self.contacts.add_onsets(&res.onsets);
            self.contacts.max_overlap_ratio = self.contacts.max_overlap_ratio.max(res.max_overlap);
            if first_bad.is_none() {
                first_bad = res.bad;
            }
            drift.extend(res.drift);
        }
        self.contacts.sync_onsets();
        self.contacts.contact_sum += contacts;
        self.contacts.particle_sum += match &self.slab {
            Some(s) => *s.bounds.last().unwrap_or(&0) as f64,
            None => n as f64,
        };
        let (step, time) = (self.step, self.time);
        // The fused pass has drifted every block: its bookkeeping is done
        // first, so that the world a failed run keeps is consistent.
        self.failing = first_bad.is_some();
        let drifted = if fused {
            self.finish_drift(drift)
        } else {
            Ok(())
        };
        let outcome = self.pair_outcome(first_bad, c, step, time).and(drifted);
        self.agree(outcome)
    }

    /// The first pair closer than one radius, as a failure.
    fn pair_outcome(
        &self,
        first_bad: Option<(usize, usize, f64)>,
        c: ContactLaw,
        step: u64,
        time: f64,
    ) -> Result<(), NumericalFailure> {
        if let Some((i, j, o)) = first_bad {
            let id_of = |k: usize| match &self.slab {
                Some(s) if k >= self.p.len() => s.ghosts.id[k - self.p.len()],
                _ => self.p.id[k],
            };
            return Err(NumericalFailure {
                step,
                time,
                entity: format!("particles {} and {}", id_of(i), id_of(j)),
                quantity: format!("overlap δ/r = {o:.3}: centres closer than one radius"),
                cause: format!(
                    "the particles pass through each other: the contact is too soft for their relative speed (δ_max = v_n √(m_eff/k)); raise effects.collisions.stiffness (now {} N/m) and lower time.step accordingly",
                    c.stiffness
                ),
            });
        }
        Ok(())
    }
}
