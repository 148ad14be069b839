//! Multi-rate stepping (docs/MODEL.md §1.1): contacts at dt, free flight at
//! the flow's own step H = k dt.
//!
//! In a dilute scene almost every particle is in free flight almost all of
//! the time: it feels only drag (exact for a constant seen velocity) and
//! gravity. A *macro step* of H = k dt moves every particle that provably
//! cannot touch anything within H in one velocity-Verlet step of H, and
//! resolves the others at dt, as closed *groups*: every particle that a
//! member could reach within H is itself a member, so each group is stepped
//! on its own, k steps of dt, with the fixed scheme's operations in the
//! fixed scheme's order.
//!
//! **The bound.** Over [0, H] a free particle's path in the fixed scheme
//! leaves its ballistic line x₀ + v₀ t by at most
//! E = ½ H (H + dt) A, where A bounds its acceleration: the drag at the
//! largest slip it can reach, s₀ + ΔU + |g| H (s₀ the slip now, ΔU the
//! largest change of the seen velocity over H: the pool's or the bound
//! tracer's linear interpolation, the duct's mean velocity by its maximum),
//! plus |g|. The drag relaxes the slip monotonically, so the slip never
//! exceeds that bound, and a step of the fixed scheme changes the velocity by
//! at most A dt (1 − e^{−x} ≤ x). A listed pair (i, j) is *at risk* when the
//! closest approach of the two ballistic lines within H, less E_i + E_j, is
//! below the contact distance 2r; a particle is at risk on its own when its
//! reach |v_k| H + E along an axis meets a face that acts (reflection,
//! outflow, a contact wall, entry from the reservoir). Groups are the
//! connected components of the at-risk pairs; face-risk particles are
//! members. H is an integer multiple of dt, never straddles a tracer time
//! (the seen velocity is then linear in time within H), keeps every
//! particle's displacement relative to the common motion within the list's
//! skin, and is at most `drag_fraction` of the smallest drag relaxation time.
//!
//! **The check.** After every macro step every listed pair that was not
//! resolved in one group is tested: one found overlapping stops the run
//! (the bound failed; a missed contact is never silently absorbed).
//!
//! With `max_ratio` = 1, or where no macro step is possible, the fixed
//! step's own code runs: bit for bit the fixed scheme.

use super::*;

/// Counters of the multi-rate scheme (for the summary and the benchmark).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct MultiRateStats {
    /// Macro steps taken [-].
    pub macro_steps: u64,
    /// Steps of dt covered by macro steps [-].
    pub macro_dt_steps: u64,
    /// Steps of dt taken by the fixed scheme (fallbacks) [-].
    pub fixed_steps: u64,
    /// Particle-steps (in steps of dt) covered, all particles [-].
    pub particle_steps: f64,
    /// Particle-steps taken at dt: group members and fixed steps [-].
    pub fine_particle_steps: f64,
    /// Groups, summed over macro steps [-].
    pub group_sum: f64,
    /// Plans that chose fewer than `max_ratio` steps, by what bound them:
    /// [the observers' next need or the end, the tracer time, the skin,
    /// the drag, the members' reach within the skin, too many members].
    pub limited_by: [u64; 6],
    /// Macro steps redone with the energy bound because a member left the
    /// local reach its plan assumed [-].
    pub redone: u64,
}

impl MultiRateStats {
    /// Fraction of the particle-steps taken at the contact step [-].
    pub fn fine_fraction(&self) -> f64 {
        if self.particle_steps > 0.0 {
            self.fine_particle_steps / self.particle_steps
        } else {
            0.0
        }
    }
    /// Mean H/dt of the macro steps [-].
    pub fn mean_ratio(&self) -> f64 {
        if self.macro_steps > 0 {
            self.macro_dt_steps as f64 / self.macro_steps as f64
        } else {
            0.0
        }
    }
}

/// A closed group: its members (ascending storage indices) and the listed
/// pairs among them (local indices, in list order).
struct Group<const D: usize> {
    idx: Vec<u32>,
    pairs: Vec<(u32, u32)>,
    /// Per member: the ballistic velocity of the plan [m/s] and the reach
    /// from its ballistic line assumed by the plan [m] (infinite where the
    /// plan used the energy bound, which needs no check).
    vb: Vec<Vect<D>>,
    reach: Vec<f64>,
}

/// Smallest H/dt worth a macro step [-]: a plan costs about three passes
/// over the neighbour list (classification, group closure, the check), so
/// below 16 steps of dt the fixed step is cheaper.
const MIN_RATIO: u64 = 16;

/// Largest group whose members' reach is bounded by the whole group's
/// energy [-]. In larger groups that bound grows with the group (the energy
/// of every member could in principle end in one) and the groups grow
/// without end through chains of lasting contacts; their members are given
/// the bound over their partners and their partners' partners instead, and
/// a step in which one of them leaves it is redone with the whole bound.
const SMALL_GROUP: usize = 8;

/// Rounds of group growth before a plan gives up and takes fixed steps
/// [-]. Each round bounds again only the groups that grew and tests only
/// their pairs; chains of lasting contacts grow by a few members a round.
const MAX_GROWTH_ROUNDS: usize = 256;

/// Plans tried at a shorter H before a macro step gives way to fixed steps
/// [-]: each costs about one plan's passes over the list.
const MAX_PLAN_DEPTH: u32 = 3;

/// What one macro step does.
enum Plan<const D: usize> {
    /// k steps of the fixed scheme.
    Fixed(u64),
    /// Rebuild the neighbour list first: the displacement since the last
    /// build leaves too little of the skin for a worthwhile H.
    Rebuild,
    Macro {
        k: u64,
        groups: Vec<Group<D>>,
        /// Group of each particle (`u32::MAX`: free).
        group_of: Vec<u32>,
        members: usize,
    },
}

/// A deferred event of a group member: (step within H, particle, kind).
const MR_EXIT: u8 = 1;
const MR_REBIND_BOUND: u8 = 2;
const MR_ESCAPE: u8 = 3;

/// What a group's k steps produced.
struct GroupResult<const D: usize> {
    x: Vec<Vect<D>>,
    v: Vec<Vect<D>>,
    f: Vec<Vect<D>>,
    species: Vec<u8>,
    tracer: Vec<u32>,
    binds: Vec<u32>,
    alive: Vec<bool>,
    entry_time: Vec<f64>,
    entry_y: Vec<f64>,
    /// (substep, global index, kind, axis, lateral y at the event).
    events: Vec<(u64, u32, u8, u8, f64)>,
    entered: u64,
    contacts: f64,
    onsets: Onsets,
    max_overlap: f64,
    bad: Option<(usize, usize, f64, u64)>,
    /// Largest Σ |v − v̄| dt of a member [m].
    displacement: f64,
    /// A member left the reach its plan assumed (the step is redone).
    left_reach: bool,
    velocity_sum: Vect<D>,
    nonfinite: Option<usize>,
}

/// Per-chunk result of the free pass.
struct FreeChunk<const D: usize> {
    velocity_sum: Vect<D>,
    max_deviation: f64,
    nonfinite: Option<usize>,
}

/// One chunk of `reach`: v_b, E, the slip bound, the largest drift, the
/// smallest drag time.
type ReachChunk<const D: usize> = (Vec<Vect<D>>, Vec<f64>, Vec<f64>, f64, f64);

/// The per-particle quantities of the plan at a trial H.
struct Reach<const D: usize> {
    /// Ballistic velocity (box particles: v after gravity's half kick over
    /// H, the opening half kick of a free step; reservoir: the inflow
    /// velocity; removed: zero) [m/s].
    vb: Vec<Vect<D>>,
    /// Deviation bound E from the ballistic line over H [m].
    e: Vec<f64>,
    /// Bound on the slip over H of a free particle [m/s].
    slip: Vec<f64>,
    /// |g| [m/s²].
    g: f64,
    /// Largest |v_b − v̄| H + E [m].
    max_drift: f64,
    /// Smallest drag relaxation time at the slip bound [s].
    min_tau: f64,
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let p = parent[i as usize];
        parent[i as usize] = parent[p as usize];
        i = p;
    }
    i
}

impl<const D: usize> World<D> {
    /// `n` steps of dt with multi-rate stepping (see the module text).
    /// A raised `stop` ends it between two plans (or inside a fixed-step
    /// stretch, whose rest is kept in `fixed_left`); returns the steps taken.
    pub(crate) fn advance_multirate(
        &mut self,
        n: u64,
        mr: MultiRate,
        stop: Option<&std::sync::atomic::AtomicBool>,
    ) -> Result<u64, NumericalFailure> {
        if self.need_rebuild {
            self.rebuild();
            self.check_approach()?;
            self.compute_forces()?;
        }
        let half_skin = 0.5 * self.cfg.contact.map(|c| c.skin).unwrap_or(0.0);
        let stopped = || stop.is_some_and(|f| f.load(std::sync::atomic::Ordering::Relaxed));
        let mut left = n;
        // The next plan uses the energy bound for the members' reach (the
        // local reach of the last one did not hold).
        let mut energy_bound = false;
        while left > 0 {
            if left < n && stopped() {
                break;
            }
            if self.fixed_left > 0 {
                // The rest of a fixed-step stretch a stop cut short.
                let m = self.fixed_left.min(left);
                let (done, ps) = self.advance_fixed_counted(m, stop)?;
                self.fixed_left -= done;
                self.count_fixed(done, ps);
                left -= done;
                continue;
            }
            if self.need_rebuild || self.dead * 8 > self.p.len() || self.drift_bound > half_skin {
                self.rebuild();
                self.check_approach()?;
            }
            let mut why = None;
            // A cap on H from the last plans whose groups grew too large
            // (`ratio_hint`), so that a plan does not start each macro step
            // far above the H where its groups close.
            let capped = if self.ratio_hint > 0 {
                left.min(self.ratio_hint)
            } else {
                left
            };
            let mut closed_at = None;
            let plan = self.plan(
                capped,
                mr,
                half_skin,
                0,
                energy_bound,
                &mut why,
                &mut closed_at,
            );
            energy_bound = false;
            if capped < left && why == Some(0) {
                why = Some(5);
            }
            if let (Plan::Fixed(_), Some(c)) = (&plan, closed_at) {
                self.ratio_hint = c.max(MIN_RATIO);
            }
            if let Some(w) = why {
                self.multirate.limited_by[w] += 1;
            }
            match plan {
                Plan::Rebuild => {
                    self.rebuild();
                    self.check_approach()?;
                }
                Plan::Fixed(m) => {
                    let m = m.clamp(1, left);
                    let (done, ps) = self.advance_fixed_counted(m, stop)?;
                    self.fixed_left = m - done;
                    self.count_fixed(done, ps);
                    left -= done;
                }
                Plan::Macro {
                    k,
                    groups,
                    group_of,
                    members,
                } => {
                    let n_p = self.p.len() as f64;
                    let ng = groups.len() as f64;
                    let Some(over) = self.macro_step(k, &groups, &group_of)? else {
                        // A member left its assumed reach: nothing was
                        // changed; plan this step again with the energy bound.
                        self.multirate.redone += 1;
                        energy_bound = true;
                        continue;
                    };
                    // The cap follows the H where the groups closed after a
                    // shorter trial, and grows by a quarter after a macro
                    // step it limited.
                    if let Some(c) = closed_at {
                        self.ratio_hint = c;
                    } else if self.ratio_hint > 0 && k >= self.ratio_hint {
                        self.ratio_hint = (k + k / 4 + 1).min(mr.max_ratio.max(1));
                    }
                    self.multirate.macro_steps += 1;
                    self.multirate.macro_dt_steps += k;
                    self.multirate.particle_steps += k as f64 * n_p;
                    self.multirate.fine_particle_steps += k as f64 * members as f64;
                    self.multirate.group_sum += ng;
                    left -= k;
                    self.advance_pool()?;
                    self.advance_local()?;
                    self.refill_reservoir();
                    self.insert_duct_over(k);
                    if over {
                        // A member moved farther than planned: the list may
                        // have missed a pair. Rebuild and test every pair
                        // not resolved in one group.
                        let ids: std::collections::HashMap<u64, u32> = (0..self.p.len())
                            .filter(|&i| i < group_of.len() && group_of[i] != u32::MAX)
                            .map(|i| (self.p.id[i], group_of[i]))
                            .collect();
                        self.rebuild();
                        self.check_approach()?;
                        let gid: Vec<u32> = self
                            .p
                            .id
                            .iter()
                            .map(|id| ids.get(id).copied().unwrap_or(u32::MAX))
                            .collect();
                        self.check_missed(&gid)?;
                    }
                }
            }
        }
        Ok(n - left)
    }

    /// Counters of `m` steps at the fixed step, `ps` particle-steps.
    fn count_fixed(&mut self, m: u64, ps: u64) {
        self.multirate.fixed_steps += m;
        self.multirate.particle_steps += ps as f64;
        self.multirate.fine_particle_steps += ps as f64;
    }

    /// The per-particle reach at H = k dt (see the module text).
    fn reach(&self, k: u64, entry_slip: f64) -> Reach<D> {
        let dt = self.cfg.dt;
        let h = k as f64 * dt;
        let uin = self.cfg.inflow_velocity;
        let g: f64 = self
            .cfg
            .gravity
            .as_ref()
            .map(|g| g.iter().map(|c| c * c).sum::<f64>().sqrt())
            .unwrap_or(0.0);
        let gvec = self.gravity();
        let fluid = self.fluid_at(self.time);
        // The largest change of the seen velocity over H per particle: the
        // interpolations are linear in time within H (H does not straddle a
        // tracer time); the duct's mean velocity lies in [0, u_max].
        let pool_rate = self.pool.as_ref().map(|p| h / p.step);
        let local_rate = self
            .cfg
            .duct
            .filter(|d| d.tracer_step > 0.0)
            .map(|d| h / d.tracer_step);
        let duct_mean = self.cfg.duct.map(|d| d.inflow_u_max).unwrap_or(0.0);
        let vbar = self.mean_velocity;
        let parts: Vec<ReachChunk<D>> = (0..self.p.len())
            .into_par_iter()
            .chunks(KICK_CHUNK)
            .map(|ch| {
                let mut vb = Vec::with_capacity(ch.len());
                let mut e = Vec::with_capacity(ch.len());
                let mut sl = Vec::with_capacity(ch.len());
                let (mut md, mut mt) = (0.0f64, f64::INFINITY);
                for i in ch {
                    let mut slip = 0.0;
                    let (v, ei) = if self.p.species[i] == RESERVOIR {
                        let mut v = Vect::<D>::zeros();
                        v[0] = uin;
                        // Rigid until it enters; one that enters within H
                        // then feels the drag of a tracer not yet drawn.
                        if self.p.x[i][0] + uin * h >= 0.0 {
                            let mut a = g;
                            if let Some(law) = fluid.drag {
                                a += entry_slip / law.relaxation_time(entry_slip);
                            }
                            slip = entry_slip;
                            (v, 0.5 * h * (h + dt) * a * (1.0 + 1e-9))
                        } else {
                            (v, 0.0)
                        }
                    } else if !self.p.alive[i] {
                        (Vect::<D>::zeros(), 0.0)
                    } else {
                        // Gravity's half kick only: a member's contact force
                        // does not hold over H (its reach is bounded below by
                        // the energy of its group instead).
                        let v = self.p.v[i] + (0.5 * h) * gvec;
                        let mut a = g;
                        if let Some(law) = fluid.drag {
                            let x = &self.p.x[i];
                            let mut us = Vect::<D>::zeros();
                            us[0] = match fluid.field {
                                Some(fl) => fl.mean_velocity(x.as_slice()),
                                None => fluid.u_mean,
                            };
                            let mut du = duct_mean;
                            if let (Some(pool), Some(rate)) = (fluid.pool, pool_rate) {
                                let t = self.p.tracer[i] as usize;
                                us += World::<D>::tracer_velocity(
                                    pool,
                                    fluid.prev,
                                    fluid.frac,
                                    self.p.tracer[i],
                                );
                                let mut d2 = 0.0;
                                for c in 0..D {
                                    let dd = pool.u[t * D + c] - fluid.prev[t * D + c];
                                    d2 += dd * dd;
                                }
                                du += rate * d2.sqrt();
                            }
                            if let (Some(b), Some(rate)) = (fluid.local, local_rate) {
                                us += b.seen(i, fluid.local_frac);
                                du += rate * (b.u_now[i] - b.u_prev[i]).norm();
                            }
                            let s = (us - self.p.v[i]).norm() + du + g * h;
                            slip = s;
                            let tau = law.relaxation_time(s);
                            a += s / tau;
                            mt = mt.min(tau);
                        }
                        // 1 + 1e-9: the round-off of the sums above.
                        (v, 0.5 * h * (h + dt) * a * (1.0 + 1e-9))
                    };
                    // A removed particle does not move.
                    if self.p.alive[i] {
                        md = md.max((v - vbar).norm() * h + ei);
                    }
                    vb.push(v);
                    e.push(ei);
                    sl.push(slip);
                }
                (vb, e, sl, md, mt)
            })
            .collect();
        let mut r = Reach {
            vb: Vec::with_capacity(self.p.len()),
            e: Vec::with_capacity(self.p.len()),
            slip: Vec::with_capacity(self.p.len()),
            g,
            max_drift: 0.0,
            min_tau: f64::INFINITY,
        };
        for (vb, e, sl, md, mt) in parts {
            r.vb.extend(vb);
            r.e.extend(e);
            r.slip.extend(sl);
            r.max_drift = r.max_drift.max(md);
            r.min_tau = r.min_tau.min(mt);
        }
        r
    }

    /// The next macro step: H and its groups, or fixed steps. `left` caps
    /// H/dt; `depth` counts the shorter trials so far. Where a trial at a
    /// longer H made too many members or groups that did not close,
    /// `closed_at` is set to the H/dt of the shorter trial after it, and to
    /// the H/dt of the macro step planned in the end (the cap of the next
    /// plans, `World::ratio_hint`).
    fn plan(
        &self,
        left: u64,
        mr: MultiRate,
        half_skin: f64,
        depth: u32,
        energy_bound: bool,
        why: &mut Option<usize>,
        closed_at: &mut Option<u64>,
    ) -> Plan<D> {
        let dt = self.cfg.dt;
        let mut k = left.min(mr.max_ratio.max(1));
        if left < mr.max_ratio && depth == 0 {
            *why = Some(0);
        }
        // H never straddles a tracer time (the seen velocity is then linear
        // in time over H, and group members read one interval).
        let until =
            |t_next: f64| ((t_next - self.time) / dt * (1.0 + 1e-12)).floor().max(0.0) as u64;
        if self.pool.is_some() && until(self.pool_time) < k {
            k = until(self.pool_time);
            *why = Some(1);
        }
        if self.p.bound.is_some()
            && self.cfg.duct.is_some_and(|d| d.tracer_step > 0.0)
            && until(self.local_time) < k
        {
            k = until(self.local_time);
            *why = Some(1);
        }
        if k < MIN_RATIO {
            return Plan::Fixed(k.max(1).min(MIN_RATIO.min(left)));
        }
        // A first estimate from the latest pass's largest deviation from the
        // common motion (no pass over the particles): the skin left, and
        // the skin of a fresh list.
        let per_step = self.last_deviation * dt;
        if per_step > 0.0 {
            let room = half_skin - self.drift_bound;
            let k_room = (room / per_step).floor().max(0.0) as u64;
            let k_fresh = (half_skin / per_step).floor() as u64;
            if k_fresh < 2 * MIN_RATIO {
                *why = Some(2);
                // Nothing to gain here: the rest of this call at the fixed
                // step, in one fused run of it.
                return Plan::Fixed(left);
            }
            if k_room < MIN_RATIO.min(k) {
                *why = Some(2);
                return if k_fresh >= 2 * k_room.max(1) && self.drift_bound > 0.0 {
                    Plan::Rebuild
                } else {
                    Plan::Fixed(MIN_RATIO.min(left))
                };
            }
            k = k.min(k_room.max(MIN_RATIO));
        }
        // The largest slip of a particle entering from the reservoir: the
        // inflow velocity against the mean flow and the fastest tracer.
        let entry_slip = match (&self.reservoir, &self.pool) {
            (Some(_), pool) => {
                let mut umax2: f64 = 0.0;
                if let Some(pool) = pool {
                    for (a, b) in pool.u.chunks_exact(D).zip(self.pool_prev.chunks_exact(D)) {
                        let (mut na, mut nb) = (0.0, 0.0);
                        for c in 0..D {
                            na += a[c] * a[c];
                            nb += b[c] * b[c];
                        }
                        umax2 = umax2.max(na).max(nb);
                    }
                }
                (self.cfg.mean_velocity - self.cfg.inflow_velocity).abs() + umax2.sqrt()
            }
            (None, _) => 0.0,
        };
        // The skin and the drag limit H; a few trials, as E grows with H.
        let k_asked = k;
        let mut reach = self.reach(k, entry_slip);
        let mut skin_bound = false;
        for _ in 0..4 {
            let room = half_skin - self.drift_bound;
            let mut shrink = 1.0f64;
            if reach.max_drift > room {
                shrink = shrink.min(0.9 * room.max(0.0) / reach.max_drift);
                skin_bound = true;
                *why = Some(2);
            }
            let h = k as f64 * dt;
            if h > mr.drag_fraction * reach.min_tau {
                shrink = shrink.min(mr.drag_fraction * reach.min_tau / h);
                *why = Some(3);
            }
            if shrink >= 1.0 {
                break;
            }
            k = (k as f64 * shrink).floor() as u64;
            if k < 2 {
                break;
            }
            reach = self.reach(k, entry_slip);
        }
        // A fresh list would allow about twice the H: rebuild first.
        if skin_bound
            && self.drift_bound > 0.5 * half_skin
            && k < k_asked
            && k_asked >= 2 * MIN_RATIO
        {
            return Plan::Rebuild;
        }
        let h = k as f64 * dt;
        if k < MIN_RATIO
            || reach.max_drift > half_skin - self.drift_bound
            || h > mr.drag_fraction * reach.min_tau * (1.0 + 1e-9)
        {
            // Nothing to gain here: fixed steps, then plan again.
            return Plan::Fixed(MIN_RATIO.min(left));
        }
        let n = self.p.len();
        let r = self.cfg.radius;
        let uin = self.cfg.inflow_velocity;
        // Face risk: the thresholds where a face acts.
        let kernel = self.drift_kernel(false);
        let mut lo = [f64::NEG_INFINITY; D];
        let mut hi = [f64::INFINITY; D];
        for ax in 0..D {
            let [fmin, fmax] = self.cfg.faces[ax];
            if fmin == FaceKind::Periodic {
                continue;
            }
            lo[ax] = match fmin {
                FaceKind::Wall => r,
                _ => kernel.inside_lo[ax],
            };
            hi[ax] = match fmax {
                FaceKind::Wall => self.cfg.lengths[ax] - r,
                _ => kernel.inside_hi[ax],
            };
        }
        // Per particle: the axes on which its reach meets a face that acts
        // (bit ax), bit D: a reservoir particle that enters within H.
        let face: Vec<u8> = (0..n)
            .into_par_iter()
            .map(|i| {
                if !self.p.alive[i] {
                    return 0;
                }
                let x = &self.p.x[i];
                if self.p.species[i] == RESERVOIR {
                    return if x[0] + uin * h >= 0.0 { 1 << D } else { 0 };
                }
                let (v, e) = (&reach.vb[i], reach.e[i]);
                // Bit ax: a face on axis ax that changes the velocity
                // (reflection, a contact wall); bit D + 1: the outflow.
                let mut bits = 0u8;
                for ax in 0..D {
                    // The reach towards each face along the ballistic line.
                    if x[ax] + v[ax].min(0.0) * h - e < lo[ax] {
                        bits |= 1 << ax;
                    }
                    if x[ax] + v[ax].max(0.0) * h + e >= hi[ax] {
                        bits |= if self.cfg.faces[ax][1] == FaceKind::Outflow {
                            1 << (D + 1)
                        } else {
                            1 << ax
                        };
                    }
                }
                bits
            })
            .collect();
        let mut member: Vec<bool> = face.iter().map(|&b| b != 0).collect();
        let images = Images::new(self.cfg.lengths, self.periodic());
        let weak = mr.weak_bound;
        // Whether the pair (i, j) may touch within H, with deviation bounds
        // e_i and e_j from the ballistic lines.
        let at_risk = |i: usize, j: usize, ei: f64, ej: f64| -> bool {
            let mut d = self.p.x[i] - self.p.x[j];
            images.apply(&mut d);
            let w = if weak {
                Vect::<D>::zeros()
            } else {
                reach.vb[i] - reach.vb[j]
            };
            let ww = w.norm_squared();
            let t = if ww > 0.0 {
                (-d.dot(&w) / ww).clamp(0.0, h)
            } else {
                0.0
            };
            let closest = (d + t * w).norm();
            let margin = if weak { 0.0 } else { ei + ej };
            // 1e-12 r: round-off of the distance.
            closest - margin < 2.0 * r + 1e-12 * r
        };
        // Two reservoir particles move rigidly together, unless one enters
        // the box within H.
        let entering = |i: usize| face[i] & (1 << D) != 0;
        let skip = |i: usize, j: usize| {
            !self.p.alive[j]
                || (self.p.species[i] == RESERVOIR
                    && self.p.species[j] == RESERVOIR
                    && !entering(i)
                    && !entering(j))
        };
        // Pair risk over the listed pairs, free flight assumed.
        let risky =
            self.listed_pairs_where(|i, j| !skip(i, j) && at_risk(i, j, reach.e[i], reach.e[j]));
        let mut parent: Vec<u32> = (0..n as u32).collect();
        let union = |parent: &mut Vec<u32>, i: u32, j: u32| -> bool {
            let (a, b) = (find(parent, i), find(parent, j));
            if a == b {
                return false;
            }
            // The lower index is the root (deterministic).
            let (lo, hi) = if a < b { (a, b) } else { (b, a) };
            parent[hi as usize] = lo;
            true
        };
        // The at-risk partners of each member (for the local reach).
        let mut adj: Vec<Vec<u32>> = vec![Vec::new(); n];
        for &(i, j) in &risky {
            member[i as usize] = true;
            member[j as usize] = true;
            union(&mut parent, i, j);
            adj[i as usize].push(j);
            adj[j as usize].push(i);
        }
        // A member's path is not ballistic: contacts, reflections and walls
        // change its velocity. Within a group the kinetic energy in a frame
        // where every acting boundary is at rest (the group's mean velocity
        // on the axes without an acting face; zero on the others; the
        // reservoir's velocity when the reservoir takes part), plus the
        // elastic energy, does not grow under contacts, reflections and
        // walls, so |v_i(t) − v_f| ≤ √(2(K_f + U)/m) and the member leaves
        // its ballistic line by at most W_i H with W_i = that + |v_i − v_f|
        // (×1.5 for the drag's and gravity's work, which E covers
        // separately). The groups are grown with these reaches until closed.
        let law = self.cfg.contact.expect("plans exist only with contacts");
        let m = self.cfg.mass;
        // The frame of a set of members (its mean velocity on the axes
        // without an acting face, zero on the others, the reservoir's
        // velocity when the reservoir takes part) and √(2(K_f + U)/m), with
        // U the elastic energy of its overlaps with particles `in_set`.
        let frame_and_spread = |idx: &[usize], in_set: &dyn Fn(usize) -> bool| -> (Vect<D>, f64) {
            let mut frame = Vect::<D>::zeros();
            let mut nbox = 0.0;
            let mut bits = 0u8;
            for &i in idx {
                bits |= face[i];
                if self.p.species[i] != RESERVOIR {
                    frame += reach.vb[i];
                    nbox += 1.0;
                }
            }
            if nbox > 0.0 {
                frame /= nbox;
            }
            for ax in 0..D {
                if bits & (1 << ax) != 0 {
                    frame[ax] = 0.0;
                }
            }
            if bits & (1 << D) != 0 || idx.iter().any(|&i| self.p.species[i] == RESERVOIR) {
                frame = Vect::zeros();
                frame[0] = uin;
            }
            let mut energy = 0.0;
            for &i in idx {
                if self.p.species[i] == RESERVOIR {
                    continue;
                }
                energy += 0.5 * m * (reach.vb[i] - frame).norm_squared();
                let (s, e) = (self.nbr.start[i] as usize, self.nbr.start[i + 1] as usize);
                for &j in &self.nbr.index[s..e] {
                    let j = j as usize;
                    if !in_set(j) || skip(i, j) {
                        continue;
                    }
                    let mut d = self.p.x[i] - self.p.x[j];
                    images.apply(&mut d);
                    let delta = 2.0 * r - d.norm();
                    if delta > 0.0 {
                        energy += law.energy(delta);
                    }
                }
                for ax in 0..D {
                    let [wl, wh] = self.cfg.faces[ax].map(|fk| fk == FaceKind::Wall);
                    let xa = self.p.x[i][ax];
                    if wl && xa < r {
                        energy += law.energy(r - xa);
                    }
                    if wh && xa > self.cfg.lengths[ax] - r {
                        energy += law.energy(xa - (self.cfg.lengths[ax] - r));
                    }
                }
            }
            (frame, (2.0 * energy / m).sqrt())
        };
        let mut ereach = reach.e.clone();
        // Members whose reach is the local one (checked after the step).
        let mut local_reach = vec![false; n];
        let mut closed = false;
        // The members in the order they joined; the particles whose group
        // must be bounded again (they joined, or their group grew); the
        // members whose reach was bounded again in this round.
        let mut members_list: Vec<usize> = (0..n).filter(|&i| member[i]).collect();
        let mut dirty: Vec<usize> = members_list.clone();
        let mut fresh = vec![false; n];
        for _ in 0..MAX_GROWTH_ROUNDS {
            // The groups to bound again (root → members).
            let roots: std::collections::BTreeSet<u32> =
                dirty.iter().map(|&i| find(&mut parent, i as u32)).collect();
            dirty.clear();
            let mut root_members: std::collections::BTreeMap<u32, Vec<usize>> = Default::default();
            for &i in &members_list {
                let root = find(&mut parent, i as u32);
                if roots.contains(&root) {
                    root_members.entry(root).or_default().push(i);
                }
            }
            for idx in root_members.values_mut() {
                idx.sort_unstable();
                // The energy bound (a small group, or a step redone): the
                // group's frame and energy.
                let whole = energy_bound || idx.len() <= SMALL_GROUP;
                let group = whole.then(|| frame_and_spread(idx, &|j: usize| member[j]));
                for &i in idx.iter() {
                    fresh[i] = true;
                    if !self.p.alive[i] || (self.p.species[i] == RESERVOIR && !entering(i)) {
                        continue;
                    }
                    // The local reach: the same bound over the member and
                    // its at-risk partners and theirs, checked after the step.
                    let (frame, spread) = match group {
                        Some(fs) => fs,
                        None => {
                            let mut set = vec![i];
                            for &j in &adj[i] {
                                set.push(j as usize);
                                set.extend(adj[j as usize].iter().map(|&l| l as usize));
                            }
                            set.sort_unstable();
                            set.dedup();
                            frame_and_spread(&set, &|j: usize| set.binary_search(&j).is_ok())
                        }
                    };
                    local_reach[i] = group.is_none();
                    // An entering reservoir particle is at rest in the
                    // reservoir's frame until it enters.
                    let own = if self.p.species[i] == RESERVOIR {
                        0.0
                    } else {
                        (reach.vb[i] - frame).norm()
                    };
                    let w = 1.5 * (spread + own);
                    let mut a = reach.g;
                    if let Some(dl) = self.cfg.drag {
                        let s = reach.slip[i] + w;
                        a += s / dl.relaxation_time(s);
                    }
                    ereach[i] = 0.5 * h * (h + dt) * a * (1.0 + 1e-9) + w * h;
                }
            }
            // Pairs with a member bounded again, not in one group, under the
            // grown reach (the other pairs were tested with the same reach).
            let grown = self.listed_pairs_where(|i, j| {
                (fresh[i] || fresh[j]) && !skip(i, j) && at_risk(i, j, ereach[i], ereach[j])
            });
            for idx in root_members.values() {
                for &i in idx {
                    fresh[i] = false;
                }
            }
            let mut changed = false;
            let too_many = members_list.len() as f64 > mr.fallback_fraction * n as f64;
            for &(i, j) in &grown {
                for q in [i as usize, j as usize] {
                    if !member[q] {
                        member[q] = true;
                        members_list.push(q);
                    }
                }
                if union(&mut parent, i, j) {
                    changed = true;
                    dirty.push(i as usize);
                }
                if !adj[i as usize].contains(&j) {
                    adj[i as usize].push(j);
                    adj[j as usize].push(i);
                }
            }
            if !changed {
                closed = true;
                break;
            }
            // Too many members already: no need to close the groups.
            if too_many {
                break;
            }
        }
        let members = member.iter().filter(|&&m| m).count();
        let over_share = members as f64 > mr.fallback_fraction * n as f64;
        if !closed || over_share {
            if over_share {
                *why = Some(5);
            }
            // The members grow faster than H (a member's reach is ∝ H; in 3D
            // at ρv = 0.2 on the paper's box at Rλ = 200: 4.6 % of the
            // particles at H = 102 dt, 8.6 % at 175, 27 % at 336), and groups
            // that did not close may close at a shorter H: try one, rather
            // than all of this one's steps at dt.
            *closed_at = Some(k / 2);
            if k / 2 >= MIN_RATIO && depth < MAX_PLAN_DEPTH {
                return self.plan(
                    k / 2,
                    mr,
                    half_skin,
                    depth + 1,
                    energy_bound,
                    why,
                    closed_at,
                );
            }
            return Plan::Fixed(k);
        }
        // The members must stay within the list's skin too.
        let member_drift = (0..n)
            .filter(|&i| member[i])
            .map(|i| (reach.vb[i] - self.mean_velocity).norm() * h + ereach[i])
            .fold(0.0, f64::max);
        let room = half_skin - self.drift_bound;
        if member_drift > room {
            *why = Some(4);
            // E grows faster than H: the shorter step fits.
            let k2 = (k as f64 * 0.9 * room.max(0.0) / member_drift).floor() as u64;
            if k2 < MIN_RATIO || depth >= MAX_PLAN_DEPTH {
                return Plan::Fixed(MIN_RATIO.min(left));
            }
            return self.plan(k2, mr, half_skin, depth + 1, energy_bound, why, closed_at);
        }
        let mut group_of = vec![u32::MAX; n];
        let mut local = vec![0u32; n];
        let mut groups: Vec<Group<D>> = Vec::new();
        for i in 0..n {
            if !member[i] {
                continue;
            }
            let root = find(&mut parent, i as u32) as usize;
            if group_of[root] == u32::MAX {
                group_of[root] = groups.len() as u32;
                groups.push(Group {
                    idx: Vec::new(),
                    pairs: Vec::new(),
                    vb: Vec::new(),
                    reach: Vec::new(),
                });
            }
            let g = group_of[root];
            group_of[i] = g;
            let gr = &mut groups[g as usize];
            local[i] = gr.idx.len() as u32;
            gr.idx.push(i as u32);
            gr.vb.push(reach.vb[i]);
            gr.reach.push(if local_reach[i] {
                ereach[i]
            } else {
                f64::INFINITY
            });
        }
        for g in &mut groups {
            for (li, &i) in g.idx.iter().enumerate() {
                let i = i as usize;
                let (s, e) = (self.nbr.start[i] as usize, self.nbr.start[i + 1] as usize);
                for &j in &self.nbr.index[s..e] {
                    if group_of[j as usize] == group_of[i] {
                        g.pairs.push((li as u32, local[j as usize]));
                    }
                }
            }
        }
        if closed_at.is_some() {
            *closed_at = Some(k);
        }
        Plan::Macro {
            k,
            groups,
            group_of,
            members,
        }
    }

    /// One macro step of H = k dt: the free particles in one step of H, the
    /// groups in k steps of dt; then the bookkeeping and the missed-contact
    /// check. Returns whether a member moved farther than the list allows.
    fn macro_step(
        &mut self,
        k: u64,
        groups: &[Group<D>],
        group_of: &[u32],
    ) -> Result<Option<bool>, NumericalFailure> {
        let dt = self.cfg.dt;
        let h = k as f64 * dt;
        let m = self.cfg.mass;
        let uin = self.cfg.inflow_velocity;
        let t0 = self.time;
        let vbar = self.mean_velocity;
        let mut v_res = Vect::<D>::zeros();
        v_res[0] = uin;
        let results: Vec<GroupResult<D>> = {
            let kernel = self.drift_kernel(false);
            let w = &*self;
            groups
                .par_iter()
                .map(|g| w.step_group(g, k, &kernel, t0))
                .collect()
        };
        if results.iter().any(|r| r.left_reach) {
            // Nothing has been changed yet: the caller plans again.
            return Ok(None);
        }
        // The free particles: one velocity-Verlet step of H with the drag
        // over H towards the fluid velocity seen at t + H.
        let mut xs_all = std::mem::take(&mut self.p.x);
        let mut vs_all = std::mem::take(&mut self.p.v);
        let free: Vec<FreeChunk<D>> = {
            let kernel = self.drift_kernel(false);
            let fluid_end = self.fluid_at(t0 + h);
            // The seen velocity at mid-step, for the free flight's path.
            let fluid_mid = self.fluid_at(t0 + 0.5 * h);
            let (xs, vs) = (&mut xs_all, &mut vs_all);
            let (fs, ss, al, ts) = (&self.p.f, &self.p.species, &self.p.alive, &self.p.tracer);
            xs.par_chunks_mut(KICK_CHUNK)
                .zip(vs.par_chunks_mut(KICK_CHUNK))
                .enumerate()
                .map(|(ci, (xc, vc))| {
                    let mut sum = Vect::<D>::zeros();
                    let mut dev: f64 = 0.0;
                    let mut nonfinite = None;
                    for li in 0..xc.len() {
                        let i = ci * KICK_CHUNK + li;
                        if group_of[i] != u32::MAX {
                            continue;
                        }
                        let hk = 0.5 * h / m;
                        if ss[i] == RESERVOIR {
                            xc[li][0] += h * uin;
                            sum += v_res;
                            dev = dev.max((v_res - vbar).norm());
                            continue;
                        }
                        if al[i] {
                            // The path under drag towards a constant seen
                            // velocity u: x(H) = x₀ + u H − Δ₀ Φ(H) with
                            // Δ₀ = u − v₀ and Φ = ∫₀^H φ, φ the law's slip
                            // factor (Simpson; H ≤ 0.1 τ), plus gravity's
                            // parabola: the kick-drift below with the
                            // correction Δ₀ (H − Φ). Without it the free
                            // flight's position error ½ H² a is first order
                            // in H over a run and biases slow approaches
                            // (pairs pressed together by drag).
                            let correction = match fluid_mid.drag {
                                Some(law) => {
                                    let u = fluid_mid.seen_velocity(&xc[li], i, ts[i]);
                                    let d0 = u - vc[li];
                                    let s0 = d0.norm();
                                    let phi = h / 6.0
                                        * (1.0
                                            + 4.0 * law.slip_factor(s0, 0.5 * h)
                                            + law.slip_factor(s0, h));
                                    (h - phi) * d0
                                }
                                None => Vect::<D>::zeros(),
                            };
                            vc[li] += hk * fs[i];
                            xc[li] += h * vc[li] + correction;
                            let mut outside = false;
                            for ax in 0..D {
                                outside |= xc[li][ax] < kernel.inside_lo[ax]
                                    || xc[li][ax] >= kernel.inside_hi[ax];
                            }
                            if outside {
                                // Only a periodic wrap can act on a free
                                // particle (the plan made the others members).
                                let mut x: [f64; D] = xc[li].into();
                                let mut v: [f64; D] = vc[li].into();
                                let _ = kernel.faces(&mut x, &mut v, i);
                                xc[li] = x.into();
                                vc[li] = v.into();
                            }
                        }
                        sum += vc[li];
                        dev = dev.max((vc[li] - vbar).norm());
                        // The closing half: f is m g for a free particle.
                        fluid_end.close_step(
                            &mut vc[li],
                            &fs[i],
                            &xc[li],
                            i,
                            ss[i],
                            ts[i],
                            al[i],
                            hk,
                            h,
                        );
                        if nonfinite.is_none()
                            && !(vc[li].iter().all(|c| c.is_finite())
                                && xc[li].iter().all(|c| c.is_finite()))
                        {
                            nonfinite = Some(i);
                        }
                    }
                    FreeChunk {
                        velocity_sum: sum,
                        max_deviation: dev,
                        nonfinite,
                    }
                })
                .collect()
        };
        self.p.x = xs_all;
        self.p.v = vs_all;
        // The groups' rows back into the world.
        let mut contacts = 0.0;
        let mut max_overlap: f64 = 0.0;
        let mut bad = None;
        let mut nonfinite = None;
        let mut sum = Vect::<D>::zeros();
        let mut member_disp: f64 = 0.0;
        let mut events = Vec::new();
        for (g, res) in groups.iter().zip(results) {
            for (li, &i) in g.idx.iter().enumerate() {
                let i = i as usize;
                self.p.x[i] = res.x[li];
                self.p.v[i] = res.v[li];
                self.p.f[i] = res.f[li];
                self.p.species[i] = res.species[li];
                self.p.tracer[i] = res.tracer[li];
                self.p.binds[i] = res.binds[li];
                self.p.alive[i] = res.alive[li];
                self.p.entry_time[i] = res.entry_time[li];
                self.p.entry_y[i] = res.entry_y[li];
            }
            contacts += res.contacts;
            self.contacts.add_onsets(&res.onsets);
            max_overlap = max_overlap.max(res.max_overlap);
            if bad.is_none() {
                bad = res.bad;
            }
            if nonfinite.is_none() {
                nonfinite = res.nonfinite;
            }
            sum += res.velocity_sum;
            member_disp = member_disp.max(res.displacement);
            self.inserted += res.entered;
            events.extend(res.events);
        }
        self.contacts.sync_onsets();
        let mut free_dev: f64 = 0.0;
        for c in &free {
            sum += c.velocity_sum;
            free_dev = free_dev.max(c.max_deviation);
            if nonfinite.is_none() {
                nonfinite = c.nonfinite;
            }
        }
        // The clock as the fixed scheme advances it (k additions of dt), so
        // that both schemes sample at the same times.
        for _ in 0..k {
            self.time += dt;
            if let Some(res) = self.reservoir.as_mut() {
                res.upstream_edge += dt * uin;
            }
        }
        self.step += k;
        if !self.p.is_empty() {
            self.mean_velocity = sum / self.p.len() as f64;
        }
        let before = self.drift_bound;
        self.drift_bound += (free_dev * h).max(member_disp);
        self.last_deviation = free_dev.max(member_disp / h);
        self.contacts.contact_sum += contacts;
        self.contacts.particle_sum += k as f64 * self.p.len() as f64;
        self.contacts.max_overlap_ratio = self.contacts.max_overlap_ratio.max(max_overlap);
        events.sort_by_key(|e| (e.0, e.1));
        for &(s, i, kind, axis, y) in &events {
            let i = i as usize;
            match kind {
                MR_EXIT => {
                    if let Some(exits) = &mut self.exits {
                        exits.push((t0 + s as f64 * dt, y));
                    }
                    self.removed += 1;
                    self.dead += 1;
                }
                MR_REBIND_BOUND => self.bind_tracer(i),
                _ => {}
            }
            let _ = axis;
        }
        if let Some(i) = nonfinite {
            return Err(self.nonfinite(i));
        }
        if let Some(&(_, i, _, axis, _)) = events.iter().find(|e| e.2 == MR_ESCAPE) {
            let i = i as usize;
            let side = if self.p.x[i][axis as usize] < 0.0 {
                "min"
            } else {
                "max"
            };
            return Err(self.escape(i, axis as usize, side));
        }
        if let Some((i, j, o, s)) = bad {
            let c = self.cfg.contact.expect("groups exist only with contacts");
            return Err(NumericalFailure {
                step: self.step - k + s,
                time: t0 + s as f64 * dt,
                entity: format!("particles {} and {}", self.p.id[i], self.p.id[j]),
                quantity: format!("overlap δ/r = {o:.3}: centres closer than one radius"),
                cause: format!(
                    "the particles pass through each other: the contact is too soft for their relative speed (δ_max = v_n √(m_eff/k)); raise effects.collisions.stiffness (now {} N/m) and lower time.step accordingly",
                    c.stiffness
                ),
            });
        }
        self.check_missed(group_of)?;
        let half_skin = 0.5 * self.cfg.contact.map(|c| c.skin).unwrap_or(0.0);
        // The plan kept the free particles within the skin; a member that
        // went farther (a collision) may have met an unlisted particle.
        Ok(Some(
            member_disp > half_skin - before && self.drift_bound > half_skin,
        ))
    }

    /// k steps of dt of one group (the fixed scheme's operations in its
    /// order: kick, drift, faces; forces; kick, drag).
    fn step_group(
        &self,
        g: &Group<D>,
        k: u64,
        kernel: &DriftKernel<'_, D>,
        t0: f64,
    ) -> GroupResult<D> {
        let dt = self.cfg.dt;
        let m = self.cfg.mass;
        let hk = 0.5 * dt / m;
        let uin = self.cfg.inflow_velocity;
        let r = self.cfg.radius;
        let law = self.cfg.contact.expect("groups exist only with contacts");
        let lengths = self.cfg.lengths;
        let images = Images::new(lengths, self.periodic());
        let mg = self.weight();
        let idx: Vec<usize> = g.idx.iter().map(|&i| i as usize).collect();
        let take = |a: &Vec<Vect<D>>| idx.iter().map(|&i| a[i]).collect::<Vec<_>>();
        let mut x = take(&self.p.x);
        let x0 = x.clone();
        let mut left_reach = false;
        let round_off = 4.0 * f64::EPSILON * lengths.iter().copied().fold(r, f64::max);
        let mut v = take(&self.p.v);
        let mut f = take(&self.p.f);
        let mut species: Vec<u8> = idx.iter().map(|&i| self.p.species[i]).collect();
        let mut tracer: Vec<u32> = idx.iter().map(|&i| self.p.tracer[i]).collect();
        let mut binds: Vec<u32> = idx.iter().map(|&i| self.p.binds[i]).collect();
        let mut alive: Vec<bool> = idx.iter().map(|&i| self.p.alive[i]).collect();
        let mut entry_time: Vec<f64> = idx.iter().map(|&i| self.p.entry_time[i]).collect();
        let mut entry_y: Vec<f64> = idx.iter().map(|&i| self.p.entry_y[i]).collect();
        let mut disp = vec![0.0f64; idx.len()];
        let mut events = Vec::new();
        let (mut entered, mut contacts, mut maxo) = (0u64, 0.0, 0.0f64);
        let mut onsets = Onsets::default();
        let mut bad = None;
        let mut nonfinite = None;
        let mut velocity_sum = Vect::<D>::zeros();
        let mut v_res = Vect::<D>::zeros();
        v_res[0] = uin;
        let vbar = self.mean_velocity;
        let pool_len = self.pool.as_ref().map(|p| p.len() as u64);
        let mut wall = [[false; 2]; D];
        for ax in 0..D {
            wall[ax] = self.cfg.faces[ax].map(|fk| fk == FaceKind::Wall);
        }
        let mut t = t0;
        for s in 1..=k {
            t += dt;
            // Opening half kick, drift, faces.
            velocity_sum = Vect::zeros();
            for li in 0..idx.len() {
                let mut mirrored = 0u8;
                if species[li] == RESERVOIR {
                    x[li][0] += dt * uin;
                    if x[li][0] >= 0.0 {
                        let y = x[li][1];
                        species[li] = if y < 0.5 * lengths[1] { 1 } else { 2 };
                        entry_time[li] = t - x[li][0] / uin;
                        entry_y[li] = y;
                        entered += 1;
                        if let Some(np) = pool_len {
                            tracer[li] =
                                pool_binding(self.cfg.seed, self.p.id[idx[li]], binds[li], np);
                            binds[li] += 1;
                        }
                    }
                } else if alive[li] {
                    v[li] += hk * f[li];
                    x[li] += dt * v[li];
                    let mut outside = false;
                    for ax in 0..D {
                        outside |=
                            x[li][ax] < kernel.inside_lo[ax] || x[li][ax] >= kernel.inside_hi[ax];
                    }
                    if outside {
                        let mut xa: [f64; D] = x[li].into();
                        let mut va: [f64; D] = v[li].into();
                        let (ev, axis, mir) = kernel.faces(&mut xa, &mut va, idx[li]);
                        x[li] = xa.into();
                        v[li] = va.into();
                        mirrored = mir;
                        let gi = idx[li] as u32;
                        if ev & EV_ESCAPE != 0 {
                            events.push((s, gi, MR_ESCAPE, axis, x[li][1]));
                        }
                        if ev & EV_REMOVED != 0 {
                            alive[li] = false;
                            events.push((s, gi, MR_EXIT, 0, x[li][1]));
                        }
                        if ev & EV_REBIND != 0 {
                            if let Some(np) = pool_len {
                                tracer[li] =
                                    pool_binding(self.cfg.seed, self.p.id[idx[li]], binds[li], np);
                                binds[li] += 1;
                            } else if self.p.bound.is_some() {
                                events.push((s, gi, MR_REBIND_BOUND, 0, 0.0));
                            }
                        }
                    }
                }
                let vi = if species[li] == RESERVOIR {
                    v_res
                } else {
                    v[li]
                };
                velocity_sum += vi;
                // The plan's assumption: within `reach` of the ballistic
                // line at every step (beyond it by the round-off of s sums
                // of positions up to the box length only).
                if alive[li] && !left_reach && g.reach[li].is_finite() {
                    let mut d = x[li] - x0[li] - (s as f64 * dt) * g.vb[li];
                    images.apply(&mut d);
                    left_reach = d.norm() > g.reach[li] + s as f64 * round_off;
                }
                let dev = if mirrored != 0 {
                    let vb: [f64; D] = vbar.into();
                    super::drift::mirrored_deviation2(vi.as_slice(), &vb, mirrored).sqrt()
                } else {
                    (vi - vbar).norm()
                };
                disp[li] += dev * dt;
            }
            // Forces: gravity, the pairs, the walls.
            for fi in f.iter_mut() {
                *fi = mg;
            }
            for &(a, b) in &g.pairs {
                let (a, b) = (a as usize, b as usize);
                if !alive[a] || !alive[b] || (species[a] == RESERVOIR && species[b] == RESERVOIR) {
                    continue;
                }
                let mut d = x[a] - x[b];
                images.apply(&mut d);
                let rr = d.norm_squared();
                if rr < 4.0 * r * r {
                    let dist = rr.sqrt();
                    let delta = 2.0 * r - dist;
                    if delta > r && bad.is_none() {
                        bad = Some((idx[a], idx[b], delta / r, s));
                    }
                    let n = d / dist.max(1e-300);
                    let v_rel = v[a] - v[b];
                    onsets.observe(d, v_rel, n, dt, 4.0 * r * r);
                    let fab = law.pair_force(delta, n, v_rel);
                    f[a] += fab;
                    f[b] -= fab;
                    contacts += 1.0;
                    maxo = maxo.max(delta / r);
                }
            }
            for li in 0..idx.len() {
                if species[li] == RESERVOIR || !alive[li] {
                    continue;
                }
                for ax in 0..D {
                    if wall[ax][0] && x[li][ax] < r {
                        let delta = r - x[li][ax];
                        f[li][ax] += law.wall_force(delta, v[li][ax]);
                        maxo = maxo.max(delta / r);
                    }
                    if wall[ax][1] && x[li][ax] > lengths[ax] - r {
                        let delta = x[li][ax] - (lengths[ax] - r);
                        f[li][ax] -= law.wall_force(delta, -v[li][ax]);
                        maxo = maxo.max(delta / r);
                    }
                }
            }
            // Closing half kick and drag towards the fluid seen at t.
            let fluid = self.fluid_at(t);
            for li in 0..idx.len() {
                fluid.close_step(
                    &mut v[li],
                    &f[li],
                    &x[li],
                    idx[li],
                    species[li],
                    tracer[li],
                    alive[li],
                    hk,
                    dt,
                );
                if nonfinite.is_none()
                    && !(v[li].iter().all(|c| c.is_finite()) && x[li].iter().all(|c| c.is_finite()))
                {
                    nonfinite = Some(idx[li]);
                }
            }
        }
        GroupResult {
            x,
            v,
            f,
            species,
            tracer,
            binds,
            alive,
            entry_time,
            entry_y,
            events,
            entered,
            contacts,
            onsets,
            max_overlap: maxo,
            bad,
            displacement: disp.iter().copied().fold(0.0, f64::max),
            left_reach,
            velocity_sum,
            nonfinite,
        }
    }

    /// The listed pairs (i, j) of live particles i for which `keep(i, j)`
    /// holds, in list order (chunks of fixed size: the same at any thread
    /// count).
    fn listed_pairs_where(&self, keep: impl Fn(usize, usize) -> bool + Sync) -> Vec<(u32, u32)> {
        let parts: Vec<Vec<(u32, u32)>> = (0..self.p.len())
            .into_par_iter()
            .chunks(KICK_CHUNK)
            .map(|ch| {
                let mut out = Vec::new();
                for i in ch {
                    if !self.p.alive[i] {
                        continue;
                    }
                    let (s, e) = (self.nbr.start[i] as usize, self.nbr.start[i + 1] as usize);
                    for &j in &self.nbr.index[s..e] {
                        if keep(i, j as usize) {
                            out.push((i as u32, j));
                        }
                    }
                }
                out
            })
            .collect();
        parts.concat()
    }

    /// Every listed pair not resolved in one group (`group_of`: the group of
    /// each particle, `u32::MAX` free) must be apart: one that overlaps is a
    /// contact the bound missed, and the run stops naming it.
    fn check_missed(&self, group_of: &[u32]) -> Result<(), NumericalFailure> {
        let n = self.p.len().min(group_of.len());
        let r = self.cfg.radius;
        let images = Images::new(self.cfg.lengths, self.periodic());
        let found = (0..n)
            .into_par_iter()
            .chunks(KICK_CHUNK)
            .map(|ch| {
                for i in ch {
                    if !self.p.alive[i] {
                        continue;
                    }
                    let (s, e) = (self.nbr.start[i] as usize, self.nbr.start[i + 1] as usize);
                    for &j in &self.nbr.index[s..e] {
                        let j = j as usize;
                        if j >= n
                            || !self.p.alive[j]
                            || (group_of[i] != u32::MAX && group_of[i] == group_of[j])
                            || (self.p.species[i] == RESERVOIR && self.p.species[j] == RESERVOIR)
                        {
                            continue;
                        }
                        let mut d = self.p.x[i] - self.p.x[j];
                        images.apply(&mut d);
                        let dist = d.norm();
                        if dist < 2.0 * r {
                            return Some((i, j, dist));
                        }
                    }
                }
                None
            })
            .find_first(|f| f.is_some())
            .flatten();
        match found {
            None => Ok(()),
            Some((i, j, dist)) => Err(NumericalFailure {
                step: self.step,
                time: self.time,
                entity: format!("particles {} and {}", self.p.id[i], self.p.id[j]),
                quantity: format!(
                    "overlap δ/r = {:.3e} found at the end of a macro step, in a pair the multi-rate bound had excluded",
                    ContactLaw::overlap_ratio(r, dist)
                ),
                cause: "the multi-rate contact bound failed (a contact was missed): run with time.scheme = \"fixed\" and report the scene".into(),
            }),
        }
    }
}
