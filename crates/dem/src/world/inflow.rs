//! Inflow: the reservoir slab, duct insertion at the local rate, the
//! initial random fill, single particles.

use super::*;

impl<const D: usize> World<D> {
    /// The reservoir's slab (periodic along x, of `length` [m]) and the
    /// particles it holds at the scene's ρv.
    fn reservoir_region(cfg: &WorldConfig<D>) -> (Region<D>, usize, f64) {
        let r = cfg.radius;
        let lx = cfg.lengths[0];
        let cutoff = 2.0 * cfg.max_radius() + cfg.contact.map(|c| c.skin).unwrap_or(0.0);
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
        let n = (cfg.volume_fraction * vol / cfg.mean_particle_volume()).round() as usize;
        (region, n, length)
    }

    /// The initial fill's region and particle count.
    fn fill_region(cfg: &WorldConfig<D>) -> (Region<D>, usize) {
        let mut lo = [0.0; D];
        let hi = cfg.lengths;
        let mut periodic: [bool; D] =
            std::array::from_fn(|k| cfg.faces[k][0] == FaceKind::Periodic);
        if cfg.faces[0][0] == FaceKind::Inflow {
            periodic[0] = false;
            // The reservoir's centres reach up to x = 0: keep the fill's
            // centres at x ≥ r_max + r_i so the two packings do not overlap.
            lo[0] = cfg.max_radius();
        }
        let region = Region { lo, hi, periodic };
        let vol: f64 = cfg.lengths.iter().product();
        let n = (cfg.volume_fraction * vol / cfg.mean_particle_volume()).round() as usize;
        (region, n)
    }

    /// How the initial fill and (with an inflow face) the reservoir are
    /// packed, in words (`ductmix check`): random sequential addition or a
    /// jittered lattice, and how much room its sites leave.
    pub fn describe_packings(cfg: &WorldConfig<D>) -> Vec<(&'static str, String)> {
        let r = cfg.radius;
        if let Some(s) = cfg.sizes {
            let how = if cfg.volume_fraction
                < crate::pack::RSA_FRACTION * ductmix_core::space::rsa_jamming(D)
            {
                "random sequential addition"
            } else {
                "a compressed random packing (random centres, overlaps relaxed to zero)"
            };
            let text = format!(
                "{how} of radii {:.3e}-{:.3e} m (r(1 ± {})): disordered",
                s.min_radius(r),
                s.max_radius(r),
                s.half_width
            );
            if cfg.faces[0][0] == FaceKind::Inflow && cfg.duct.is_none() {
                return vec![
                    (
                        "initial fill",
                        format!(
                            "the inflow's pattern repeated along x every {:.3e} m",
                            Self::reservoir_region(cfg).2
                        ),
                    ),
                    ("inflow", text),
                ];
            }
            return vec![("initial fill", text)];
        }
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
        let (mut pattern, mut radii) = match self.cfg.sizes {
            None => (
                pack(&region, r, n, self.cfg.volume_fraction, &mut rng)?,
                Vec::new(),
            ),
            Some(s) => {
                let mut sizes = CounterRng::new(self.cfg.seed, StreamKind::PatternSize, 0);
                let radii: Vec<f64> = (0..n).map(|_| s.radius(r, sizes.uniform())).collect();
                let pts = pack_sized(&region, &radii, self.cfg.volume_fraction, &mut rng)
                    .map_err(|e| format!("the inflow's reservoir: {e}"))?;
                (pts, radii)
            }
        };
        // Enter in order of decreasing x within a copy (ties by site).
        let mut order: Vec<usize> = (0..pattern.len()).collect();
        order.sort_by(|&a, &b| pattern[b][0].total_cmp(&pattern[a][0]).then(a.cmp(&b)));
        pattern = order.iter().map(|&i| pattern[i]).collect();
        if !radii.is_empty() {
            radii = order.iter().map(|&i| radii[i]).collect();
        }
        self.reservoir = Some(Reservoir {
            pattern,
            radii,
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
            for (s, q) in res.pattern.iter().enumerate() {
                let mut x = *q;
                x[0] += origin;
                let mut v = Vect::<D>::zeros();
                v[0] = u;
                if stores {
                    let radius = res.radii.get(s).copied();
                    self.p
                        .push_sized(self.next_id, RESERVOIR, x, v, f64::NAN, radius);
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
        // With a size spread and an inflow, the reservoir's periodic pattern
        // continued into the box (copies at x = 0, L_res, 2 L_res, …, the
        // centres inside the box): what enters later is the same pattern,
        // the copies meet without overlap as the pattern's own periodic
        // images do, and a compressed packing of the whole box is avoided
        // (its relaxation costs ~0.3 µs per particle and iteration).
        if let (Some(_), Some(res)) = (self.cfg.sizes, self.reservoir.as_ref()) {
            let (pattern, radii, length) = (res.pattern.clone(), res.radii.clone(), res.length);
            let lx = self.cfg.lengths[0];
            let mut sites = Vec::new();
            let mut origin = 0.0;
            while origin < lx {
                for (q, &ri) in pattern.iter().zip(&radii) {
                    let mut x = *q;
                    x[0] += origin;
                    if x[0] < lx {
                        sites.push((x, ri));
                    }
                }
                origin += length;
            }
            // In order of x, as a packing of the box would be added.
            sites.sort_by(|a, b| a.0[0].total_cmp(&b.0[0]));
            for (x, ri) in sites {
                let mut v = Vect::<D>::zeros();
                v[0] = self.cfg.inflow_velocity;
                self.add_sized_particle(x, v, None, ri)?;
            }
            return Ok(());
        }
        let (region, n) = Self::fill_region(&self.cfg);
        let mut rng = CounterRng::new(self.cfg.seed, StreamKind::InitialFill, 0);
        let pts = match self.cfg.sizes {
            None => pack(&region, r, n, self.cfg.volume_fraction, &mut rng)?,
            Some(_) => {
                // The radii of the particles about to be added (by id).
                let radii: Vec<f64> = (0..n as u64)
                    .map(|k| self.radius_of_id(self.next_id + k))
                    .collect();
                pack_sized(&region, &radii, self.cfg.volume_fraction, &mut rng)
                    .map_err(|e| format!("the initial fill: {e}"))?
            }
        };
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

    /// The radius of the particle numbered `id` with a size spread: a draw
    /// from its own stream, so that it is the same however the particle is
    /// added (equal particles: the configuration's) [m].
    pub fn radius_of_id(&self, id: u64) -> f64 {
        match self.cfg.sizes {
            Some(s) => {
                let u = CounterRng::new(self.cfg.seed, StreamKind::ParticleSize, id).uniform();
                s.radius(self.cfg.radius, u)
            }
            None => self.cfg.radius,
        }
    }

    /// Add one box particle of the given radius (a world with a size
    /// spread; the radius within its bounds) and bind it.
    pub fn add_sized_particle(
        &mut self,
        x: Vect<D>,
        v: Vect<D>,
        species: Option<u8>,
        radius: f64,
    ) -> Result<usize, String> {
        let Some(_) = self.cfg.sizes else {
            return Err("a particle of its own radius needs a world with a size spread".into());
        };
        let (lo, hi) = (self.cfg.min_radius(), self.cfg.max_radius());
        if !(radius >= lo * (1.0 - 1e-12) && radius <= hi * (1.0 + 1e-12)) {
            return Err(format!(
                "radius {radius:e} m is outside the size spread's {lo:e}-{hi:e} m"
            ));
        }
        let i = self.add_particle(x, v, species);
        self.p.radius[i] = radius;
        Ok(i)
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
        let radius = self.cfg.sizes.map(|_| self.radius_of_id(id));
        self.p.push_sized(id, sp, x, v, self.time, radius);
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
        // With a size spread, the clearances of the largest particle.
        let r = self.cfg.max_radius();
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
