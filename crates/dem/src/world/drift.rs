//! The drift pass: half kicks, drift, faces (periodic wrap, reflection,
//! outflow, wall escape, entry from the reservoir), the displacement bound of
//! the rebuild criterion; and the closing half kick with the drag.

use super::*;
use ductmix_core::exact::ExactSum;

/// What happened to a particle in the drift pass (bit flags).
pub(crate) const EV_REBIND: u8 = 1;
pub(crate) const EV_ENTERED: u8 = 2;
pub(crate) const EV_REMOVED: u8 = 4;
pub(crate) const EV_ESCAPE: u8 = 8;

/// The drag's update of a chunk's rows, found before the row loop: the seen
/// velocity, the slip after the closing kick, and the slip factor.
#[derive(Default)]
struct DragRows<const D: usize> {
    us: Vec<Vect<D>>,
    slip: Vec<Vect<D>>,
    k: Vec<f64>,
}

/// Per-chunk result of the drift pass.
pub(crate) struct DriftChunk<const D: usize> {
    pub(crate) velocity_sum: Vect<D>,
    /// Largest |v_i − v̄| of the pass (|v_i| + |v̄| for a reflected particle).
    pub(crate) max_deviation: f64,
    /// (particle index, event flags, axis of an escape).
    pub(crate) events: Vec<(u32, u8, u8)>,
    /// First particle whose state was non-finite at the end of the previous step.
    pub(crate) nonfinite: Option<usize>,
}

/// Adds a particle's velocity v to the sum and raises the largest squared
/// deviation of the pass (squares here, one root per chunk).
#[inline(always)]
pub(crate) fn deviation<const D: usize>(
    v: &[f64],
    vbar: &[f64; D],
    mirrored: u8,
    velocity_sum: &mut [f64; D],
    max_dev2: &mut f64,
) {
    let mut dev2 = 0.0;
    for k in 0..D {
        velocity_sum[k] += v[k];
        dev2 += (v[k] - vbar[k]) * (v[k] - vbar[k]);
    }
    if mirrored != 0 {
        dev2 = mirrored_deviation2(v, vbar, mirrored);
    }
    if dev2 > *max_dev2 {
        *max_dev2 = dev2;
    }
}

/// The squared bound on a step's displacement relative to the common motion
/// v̄ dt, over dt², of a particle mirrored on the axes of the bit mask
/// `mirrored` (v its velocity after the reflection). On a mirrored axis the
/// particle was within |v_k| dt of the face and ends on the same side of it,
/// so it moved at most |v_k| dt there and |v_k| + |v̄_k| bounds the deviation;
/// on the other axes the velocity is unchanged and the deviation is
/// v_k − v̄_k as for any particle. (A bound over all axes at once,
/// 2(|v|² + |v̄|²), counted the streamwise |v_x| + |v̄_x| ≈ 2 U for every
/// particle reflected on a side wall: on the paper's 2D scene at Rλ = 1000
/// it set the list's rebuild rate, 350 builds in 2,000 steps against 86.)
#[inline]
pub(crate) fn mirrored_deviation2<const D: usize>(v: &[f64], vbar: &[f64; D], mirrored: u8) -> f64 {
    let mut dev2 = 0.0;
    for k in 0..D {
        let d = if mirrored & (1 << k) != 0 {
            v[k].abs() + vbar[k].abs()
        } else {
            v[k] - vbar[k]
        };
        dev2 += d * d;
    }
    dev2
}

/// A slice of vectors as the flat slice of their components (nalgebra's
/// vectors are plain old data: bytemuck checks size and alignment).
pub(crate) fn flat<const D: usize>(s: &[Vect<D>]) -> &[f64] {
    bytemuck::cast_slice(s)
}

pub(crate) fn flat_mut<const D: usize>(s: &mut [Vect<D>]) -> &mut [f64] {
    bytemuck::cast_slice_mut(s)
}

/// The rows of one chunk of the drift pass.
pub(crate) struct DriftRows<'c, const D: usize> {
    pub(crate) xs: &'c mut [Vect<D>],
    pub(crate) vs: &'c mut [Vect<D>],
    pub(crate) fs: &'c [Vect<D>],
    pub(crate) ss: &'c [u8],
    pub(crate) al: &'c [bool],
    pub(crate) ts: &'c [u32],
}

/// What the drift pass reads, gathered once per pass (plain values, so the
/// loop keeps them in registers).
pub(crate) struct DriftKernel<'a, const D: usize> {
    pub(crate) dt: f64,
    /// Half kick factor dt / (2m) [s/kg].
    pub(crate) h: f64,
    pub(crate) uin: f64,
    pub(crate) r: f64,
    pub(crate) lengths: [f64; D],
    pub(crate) faces: [[FaceKind; 2]; D],
    pub(crate) track: bool,
    pub(crate) vbar: Vect<D>,
    pub(crate) v_res: Vect<D>,
    pub(crate) fluid: FluidAt<'a, D>,
    pub(crate) close_previous: bool,
    /// Per axis, the interval inside which a particle needs no face action
    /// (conservative: `faces` decides exactly) [m].
    pub(crate) inside_lo: [f64; D],
    pub(crate) inside_hi: [f64; D],
}

impl<const D: usize> DriftKernel<'_, D> {
    /// The faces for a particle that left the interior `inside_lo..inside_hi`
    /// on some axis: periodic wrap, reflection, outflow, wall escape.
    /// Returns the event flags, the axis of an escape and the axes on which
    /// the particle was mirrored (bit k for axis k).
    #[cold]
    #[inline(never)]
    pub(crate) fn faces(&self, x: &mut [f64; D], v: &mut [f64; D], i: usize) -> (u8, u8, u8) {
        let (lengths, faces) = (self.lengths, self.faces);
        // A reflecting face mirrors the centre at the particle's radius.
        let r = match self.fluid.sizes {
            Some((radius, _)) => radius[i],
            None => self.r,
        };
        let mut ev = 0u8;
        let mut axis = 0u8;
        let mut mirrored = 0u8;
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
                        mirrored |= 1 << k;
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
                        mirrored |= 1 << k;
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
    pub(crate) fn chunk<const DRAG: bool, const FLAT: bool>(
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
            // forwarding). The rows that need no face action run in an inner
            // loop without a call, so that the running sum and maximum stay
            // in registers there (every vector register is the out-of-line
            // face call's to clobber: in one loop with the call they lived
            // in memory, a chain of store-to-load forwarding through every
            // row); the loop leaves it for a row outside the interior.
            let mut li = 0;
            while li < n {
                while li < n {
                    let xc = &xf[li * D..li * D + D];
                    // Not inside (NaN is never inside).
                    let mut inside = true;
                    for k in 0..D {
                        inside &= (xc[k] >= self.inside_lo[k]) & (xc[k] < self.inside_hi[k]);
                    }
                    if !inside {
                        break;
                    }
                    if track {
                        let vc = &vf[li * D..li * D + D];
                        deviation(vc, &vbar, 0, &mut velocity_sum, &mut max_dev2);
                    }
                    li += 1;
                }
                if li == n {
                    break;
                }
                let (xc, vc) = (&mut xf[li * D..li * D + D], &mut vf[li * D..li * D + D]);
                if !xc.iter().all(|c| c.is_finite()) {
                    poison = f64::NAN;
                    li += 1;
                    continue;
                }
                let mut x = [0.0; D];
                let mut v = [0.0; D];
                x.copy_from_slice(xc);
                v.copy_from_slice(vc);
                let (ev, axis, m) = self.faces(&mut x, &mut v, base + li);
                xc.copy_from_slice(&x);
                vc.copy_from_slice(&v);
                if track {
                    deviation(vc, &vbar, m, &mut velocity_sum, &mut max_dev2);
                }
                if ev != 0 {
                    events.push(((base + li) as u32, ev, axis));
                }
                li += 1;
            }
            if track && !velocity_sum.iter().all(|c| c.is_finite()) {
                poison = f64::NAN;
            }
        }
        // With the drag, the closing half kick and the drag's factors of the
        // whole chunk come first (`FluidAt::close_step` in its two parts,
        // with the factors of all rows between them): the factor's root and
        // division then overlap across the rows, instead of each row's
        // waiting on its own in the row loop.
        let mut drag = DragRows::<D>::default();
        if DRAG && close && !FLAT {
            drag.us.resize(n, Vect::<D>::zeros());
            drag.slip.resize(n, Vect::<D>::zeros());
            drag.k.resize(n, 0.0);
            let mut law = None;
            for li in 0..n {
                let mut v = vs[li];
                let (sp, t, alive) = (ss[li], ts[li], al[li]);
                let kick =
                    self.fluid
                        .closing_kick(&mut v, &fs[li], &xs[li], base + li, sp, t, alive, h);
                if let Some((l, us, slip)) = kick {
                    law = Some(l);
                    drag.us[li] = us;
                    drag.slip[li] = slip;
                    drag.k[li] = slip.norm();
                }
                vs[li] = v;
            }
            // The slips' magnitudes become the factors (a removed or reservoir
            // row's is unused).
            if let Some(law) = law {
                if self.fluid.sizes.is_some() {
                    for (li, k) in drag.k.iter_mut().enumerate() {
                        *k = self.fluid.slip_factor_of(&law, base + li, *k, dt);
                    }
                } else {
                    for k in &mut drag.k {
                        *k = law.slip_factor(*k, dt);
                    }
                }
            }
        }
        // The general row loop (the flat path above has done every row). As
        // there, the rows without a face action or an event run in an inner
        // loop without a call; it leaves the row that needs one to the
        // outer loop.
        let rows = if FLAT { 0 } else { n };
        let mut li = 0;
        while li < rows {
            let mut stop = None;
            while li < rows {
                // Component by component on copies, each vector written once:
                // a store and a reload of differently split halves of one
                // vector stall store forwarding, which cost more than the
                // arithmetic.
                let mut x: [f64; D] = xs[li].into();
                let mut v: [f64; D] = vs[li].into();
                let sp = ss[li];
                let alive = al[li];
                let f: [f64; D] = fs[li].into();
                if close {
                    if DRAG {
                        // The closing kick is in `v` already (above); the
                        // drag's update with the factor found above.
                        if sp != RESERVOIR && alive {
                            v = (drag.us[li] - drag.k[li] * drag.slip[li]).into();
                        }
                    } else if sp != RESERVOIR {
                        for k in 0..D {
                            v[k] += h * f[k];
                        }
                    }
                    for k in 0..D {
                        poison += 0.0 * (v[k] + x[k]);
                    }
                }
                let mut entered = false;
                let mut outside = false;
                if sp == RESERVOIR {
                    x[0] += dt * uin;
                    entered = x[0] >= 0.0;
                } else if alive {
                    for k in 0..D {
                        v[k] += h * f[k];
                        x[k] += dt * v[k];
                    }
                    // Most particles touch no face: one conservative test
                    // here, the face logic out of line.
                    for k in 0..D {
                        outside |= x[k] < self.inside_lo[k] || x[k] >= self.inside_hi[k];
                    }
                }
                if entered | outside {
                    stop = Some((x, v, outside));
                    break;
                }
                if track {
                    let vi = if sp == RESERVOIR { v_res } else { v };
                    deviation(&vi, &vbar, 0, &mut velocity_sum, &mut max_dev2);
                }
                xs[li] = x.into();
                vs[li] = v.into();
                li += 1;
            }
            let Some((mut x, mut v, outside)) = stop else {
                break;
            };
            // A particle that entered from the reservoir, or one outside the
            // interior: the faces (periodic wrap, reflection, outflow, wall
            // escape).
            let (mut ev, mut axis, mut mirrored) = (EV_ENTERED, 0u8, 0u8);
            if outside {
                (ev, axis, mirrored) = self.faces(&mut x, &mut v, base + li);
            }
            if track {
                let vi = if ss[li] == RESERVOIR { v_res } else { v };
                deviation(&vi, &vbar, mirrored, &mut velocity_sum, &mut max_dev2);
            }
            xs[li] = x.into();
            vs[li] = v.into();
            if ev != 0 {
                events.push(((base + li) as u32, ev, axis));
            }
            li += 1;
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

impl<const D: usize> World<D> {
    /// Half kick and drift of every particle, the faces (periodic wrap,
    /// reflection, outflow, wall escape, entry from the reservoir), and the
    /// largest squared deviation of a displacement since the last build from
    /// the common (mean) displacement. Per-particle work runs in parallel;
    /// the rare events are then applied in index order.
    pub(crate) fn drift(&mut self, close_previous: bool) -> Result<(), NumericalFailure> {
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
        let outcome = self.finish_drift(chunks);
        self.agree(outcome)
    }

    /// What the drift pass reads: the step, the faces, the fluid for the
    /// drag, the common velocity of the previous pass.
    pub(crate) fn drift_kernel(&self, close_previous: bool) -> DriftKernel<'_, D> {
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
        let fluid = self.fluid_at(self.time);
        // What needs a face action (see `DriftKernel::faces`): leaving a
        // periodic axis, passing a reflecting or inflow face by r (by 0 on
        // x; by the largest radius with a size spread), the outflow face,
        // or going through a contact wall.
        let r_max = self.cfg.max_radius();
        let mut inside_lo = [f64::NEG_INFINITY; D];
        let mut inside_hi = [f64::INFINITY; D];
        for k in 0..D {
            let l = lengths[k];
            let (lo, hi) = if k == 0 { (0.0, l) } else { (r_max, l - r_max) };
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
    pub(crate) fn finish_drift(
        &mut self,
        chunks: Vec<DriftChunk<D>>,
    ) -> Result<(), NumericalFailure> {
        let dt = self.cfg.dt;
        let uin = self.cfg.inflow_velocity;
        let lengths = self.cfg.lengths;
        let failing = std::mem::take(&mut self.failing);
        if let Some(i) = chunks.iter().find_map(|c| c.nonfinite) {
            if self.slab.is_some() {
                // The other ranks' sums wait for this one's.
                self.across_ranks([ExactSum::new(); D], 0, 0.0, true, 0, 0);
            }
            return Err(self.nonfinite(i));
        }
        self.time += dt;
        self.step += 1;
        if let Some(res) = self.reservoir.as_mut() {
            res.upstream_edge += dt * uin;
        }
        // The block sums are added exactly: the common velocity is then the
        // same however the blocks are shared among threads and ranks.
        let mut sum = [ExactSum::new(); D];
        let mut dev: f64 = 0.0;
        for c in &chunks {
            for k in 0..D {
                sum[k].add(c.velocity_sum[k]);
            }
            dev = dev.max(c.max_deviation);
        }
        // What this step fails on or removes is known before the events
        // are applied, so that the ranks agree on it with the sums.
        let (mut escapes, mut removed) = (false, 0usize);
        let mut rebound = Vec::new();
        if self.slab.is_some() {
            for c in &chunks {
                for &(i, ev, _) in &c.events {
                    escapes |= ev & EV_ESCAPE != 0;
                    removed += (ev & EV_REMOVED != 0) as usize;
                    if ev & (EV_REBIND | EV_ENTERED) != 0 && ev & EV_REMOVED == 0 {
                        rebound.push(i as usize);
                    }
                }
            }
        }
        let (sum, rows, dev) = self.across_ranks(
            sum,
            self.p.len(),
            dev,
            failing || escapes,
            removed,
            rebound.len(),
        );
        if rows > 0 {
            self.mean_velocity = sum / rows as f64;
        }
        self.drift_bound += dev * dt;
        self.last_deviation = dev;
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
                    if let Some(exits) = &mut self.exits {
                        exits.push((t, self.p.x[i][1]));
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
        // A split world with a shared pool: the particles bound anew read
        // their tracers through the cache, which the ranks fill now (they
        // agreed with the sums that some rank has such particles).
        if self.pool.is_some() && self.agreed.as_ref().is_some_and(|a| a.rebinds) {
            self.fetch_seen(Some(&rebound));
        }
        Ok(())
    }

    /// Closing half of the last step: second half kick, the drag update
    /// towards the fluid velocity seen at the new time, the finite check.
    pub(crate) fn kick_and_drag(&mut self) -> Result<(), NumericalFailure> {
        let dt = self.cfg.dt;
        let m = self.cfg.mass;
        // The velocities leave the world for the pass (a move), so that the
        // fluid can borrow the rest of it.
        let mut vel = std::mem::take(&mut self.p.v);
        let fluid = self.fluid_at(self.time);
        const CH: usize = KICK_CHUNK;
        let bad = vel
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
        self.p.v = vel;
        let outcome = match bad {
            Some(i) => Err(self.nonfinite(i)),
            None => Ok(()),
        };
        self.agree(outcome)
    }
}
