//! Inflow: the reservoir slab, duct insertion at the local rate, the
//! initial random fill, single particles.

use super::*;

impl<const D: usize> World<D> {
    /// The reservoir's slab (periodic along x, of `length` [m]) and the
    /// particles it holds at the scene's ρv.
    fn reservoir_region(cfg: &WorldConfig<D>) -> (Region<D>, usize, f64) {
        let r = cfg.radius;
        let lx = cfg.lengths[0];
        let cutoff = 2.0 * r + cfg.contact.map(|c| c.skin).unwrap_or(0.0);
        let length = (40.0 * r).max(4.0 * cutoff).min(lx.max(4.0 * r));
        let mut lo = [0.0; D];
        let mut hi = cfg.lengths;
        hi[0] = length;
        lo[0] = 0.0;
        let mut periodic: [bool; D] =
            std::array::from_fn(|k| cfg.faces[k][0] == FaceKind::Periodic);
        periodic[0] = true;
        let region = Region { lo, hi, periodic };
        let vol: f64 = (0..D).map(|k| hi[k] - lo[k]).product();
        let pv = ductmix_core::space::ball_volume(D, r);
        let n = (cfg.volume_fraction * vol / pv).round() as usize;
        (region, n, length)
    }

    /// The initial fill's region and particle count.
    fn fill_region(cfg: &WorldConfig<D>) -> (Region<D>, usize) {
        let r = cfg.radius;
        let mut lo = [0.0; D];
        let hi = cfg.lengths;
        let mut periodic: [bool; D] =
            std::array::from_fn(|k| cfg.faces[k][0] == FaceKind::Periodic);
        if cfg.faces[0][0] == FaceKind::Inflow {
            periodic[0] = false;
            // The reservoir's centres reach up to x = 0: keep the fill's
            // centres at x ≥ 2r so the two packings do not overlap.
            lo[0] = cfg.radius;
        }
        let region = Region { lo, hi, periodic };
        let vol: f64 = cfg.lengths.iter().product();
        let n =
            (cfg.volume_fraction * vol / ductmix_core::space::ball_volume(D, r)).round() as usize;
        (region, n)
    }

    /// How the initial fill and (with an inflow face) the reservoir are
    /// packed, in words (`ductmix check`): random sequential addition or a
    /// jittered lattice, and how much room its sites leave.
    pub fn describe_packings(cfg: &WorldConfig<D>) -> Vec<(&'static str, String)> {
        let r = cfg.radius;
        let (fill, n_fill) = Self::fill_region(cfg);
        let mut v = vec![(
            "initial fill",
            describe_packing(&fill, r, n_fill, cfg.volume_fraction),
        )];
        if cfg.faces[0][0] == FaceKind::Inflow && cfg.duct.is_none() {
            let (res, n_res, _) = Self::reservoir_region(cfg);
            v.push((
                "inflow",
                describe_packing(&res, r, n_res, cfg.volume_fraction),
            ));
        }
        v
    }

    pub(crate) fn setup_reservoir(&mut self) -> Result<(), String> {
        let r = self.cfg.radius;
        let (region, n, length) = Self::reservoir_region(&self.cfg);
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
    /// In a split world every rank keeps the reservoir's state and numbers
    /// the new particles alike, but only the last rank stores them (at the
    /// end of the global order, where one process appends them); the build
    /// that follows at once sorts them to the first ranks.
    pub(crate) fn refill_reservoir(&mut self) {
        let u = self.cfg.inflow_velocity;
        let stores = self.slab.as_ref().is_none_or(|s| s.rank() + 1 == s.size());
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
                if stores {
                    self.p.push(self.next_id, RESERVOIR, x, v, f64::NAN);
                }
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
        let (region, n) = Self::fill_region(&self.cfg);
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

    /// Duct scenes: particles enter through x = 0 at the local rate
    /// ρv u(y,z)/V_p per unit area, at random places (rejection on u), moved
    /// in by the distance u covers in a random part of the step, without
    /// overlapping the particles near the inflow face.
    pub(crate) fn insert_duct(&mut self) {
        self.insert_duct_over(1);
    }

    /// The same for the entries of `span` steps at once (a macro step of
    /// multi-rate stepping; `span` = 1 is one step).
    pub(crate) fn insert_duct_over(&mut self, span: u64) {
        let Some(duct) = self.cfg.duct else {
            return;
        };
        if self.cfg.faces[0][0] != FaceKind::Inflow || duct.inflow_rate <= 0.0 {
            return;
        }
        let Some(field) = self.field.0.clone() else {
            return;
        };
        let dt = self.cfg.dt * span as f64;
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
        // A split world: the particles near the face from every rank (their
        // order does not matter, only whether one is too close), so that
        // every rank takes the same decisions; the last rank stores the new
        // particles, at the end of the global order where one process
        // appends them, and the others only number them.
        let stores = self.slab.as_ref().is_none_or(|s| s.rank() + 1 == s.size());
        if let Some(slab) = &self.slab {
            let mine: Vec<f64> = near.iter().flat_map(|x| x.iter().copied()).collect();
            near = slab
                .comm
                .allgather(bytemuck::cast_slice(&mine))
                .iter()
                .flat_map(|m| {
                    ductmix_core::comm::from_bytes::<f64>(m)
                        .chunks_exact(D)
                        .map(Vect::<D>::from_column_slice)
                        .collect::<Vec<_>>()
                })
                .collect();
        }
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
                if stores {
                    let i = self.add_particle(x, v, None);
                    self.need_rebuild = need_rebuild;
                    if listed {
                        let last = *self.nbr.start.last().unwrap_or(&0);
                        self.nbr.start.push(last);
                    }
                    self.p.entry_time[i] = self.time - x[0] / u;
                    self.inserted += 1;
                } else {
                    self.next_id += 1;
                }
                // The last rank's share, and the total, grew by one.
                if let Some(slab) = self.slab.as_mut()
                    && let Some(total) = slab.bounds.last_mut()
                {
                    *total += 1;
                }
                near.push(x);
                placed = true;
                break;
            }
            if !placed && stores {
                self.insertions_skipped += 1;
            }
        }
    }
}
