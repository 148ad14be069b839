//! Diagnostics: energies, overlaps, contact counts, box counts, and the
//! failure records of a run that went wrong.

use super::*;
use ductmix_core::exact::ExactSum;

impl<const D: usize> World<D> {
    /// Number of particles in the box (species 1 and 2, alive).
    pub fn box_count(&self) -> usize {
        self.p
            .species
            .iter()
            .zip(&self.p.alive)
            .filter(|(s, a)| **a && **s != RESERVOIR)
            .count()
    }

    /// A neighbour pair that closes more than half a radius in one step can
    /// jump through each other between two force evaluations (the overlap
    /// check would never see it): stop with the pair and the advice.
    pub(crate) fn check_approach(&self) -> Result<(), NumericalFailure> {
        let (Some((speed, a, b)), Some(c)) = (self.fastest_approach, self.cfg.contact) else {
            return Ok(());
        };
        // The smallest radius decides (a size spread).
        let r = self.cfg.min_radius();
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

    pub(crate) fn nonfinite(&self, i: usize) -> NumericalFailure {
        NumericalFailure {
            step: self.step,
            time: self.time,
            entity: format!("particle {}", self.p.id[i]),
            quantity: format!("non-finite state x = {:?}, v = {:?}", self.p.x[i].as_slice(), self.p.v[i].as_slice()),
            cause: "a force or velocity overflowed: the time step is too large for the contact law or the drag (see `ductmix check`)".into(),
        }
    }

    pub(crate) fn escape(&self, i: usize, k: usize, side: &str) -> NumericalFailure {
        NumericalFailure {
            step: self.step,
            time: self.time,
            entity: format!("particle {}", self.p.id[i]),
            quantity: format!("position component {k} = {:e} m is outside the wall at {side}", self.p.x[i][k]),
            cause: "the particle went through a contact wall: the wall stiffness is too low for its speed (raise effects.collisions.stiffness) or the step too large".into(),
        }
    }

    /// Record the overlap distribution of the current contacts (for the summary).
    /// A split world samples its own pairs (with its ghosts), and the
    /// histograms add up in `gather`; a world gathered for the observers
    /// has no list and was sampled by its ranks.
    pub fn sample_overlaps(&mut self) {
        let Some(_) = self.cfg.contact else { return };
        if self.sampled_by_ranks {
            return;
        }
        if self.slab.is_none() && (self.need_rebuild || self.nbr.start.len() < self.p.len() + 1) {
            self.rebuild();
        }
        let n = self.p.len();
        let ghosts = self.slab.as_ref().map(|s| &s.ghosts);
        let x_of = |j: usize| match ghosts {
            Some(g) if j >= n => g.x[j - n],
            _ => self.p.x[j],
        };
        let alive_of = |j: usize| match ghosts {
            Some(g) if j >= n => g.alive[j - n],
            _ => self.p.alive[j],
        };
        let r = self.cfg.radius;
        let images = Images::new(self.cfg.lengths, self.periodic());
        let mut hist = vec![0u64; self.contacts.overlap_hist.len()];
        for i in 0..self.p.len() {
            if !self.p.alive[i] || self.p.species[i] == RESERVOIR {
                continue;
            }
            for &j in &self.nbr.index[self.nbr.start[i] as usize..self.nbr.start[i + 1] as usize] {
                let j = j as usize;
                if j < i || !alive_of(j) {
                    continue;
                }
                let mut d = self.p.x[i] - x_of(j);
                images.apply(&mut d);
                let dist = d.norm();
                // δ over the pair's mean radius (r for equal particles).
                let rp = if self.p.sized() {
                    0.5 * (self.p.radius[i] + self.p.radius[j])
                } else {
                    r
                };
                if dist < 2.0 * rp {
                    let o = ContactLaw::overlap_ratio(rp, dist).min(0.9999);
                    hist[(o * 1000.0) as usize] += 1;
                }
            }
        }
        for (a, b) in self.contacts.overlap_hist.iter_mut().zip(hist) {
            *a += b;
        }
    }

    /// Kinetic energy of the box particles [J] (of this rank's share, for a
    /// split world: see [`World::row_statistics`]).
    pub fn kinetic_energy(&self) -> f64 {
        self.kinetic_energy_sum().value()
    }

    /// The kinetic energy as an exact sum of per-block partial sums (the
    /// blocks are the same at any thread and rank count) [J].
    fn kinetic_energy_sum(&self) -> ExactSum {
        let parts: Vec<f64> = self
            .p
            .v
            .par_chunks(BLOCK)
            .zip(self.p.species.par_chunks(BLOCK))
            .zip(self.p.alive.par_chunks(BLOCK))
            .enumerate()
            .map(|(b, ((v, s), a))| {
                v.iter()
                    .zip(s)
                    .zip(a)
                    .enumerate()
                    .filter(|(_, ((_, s), a))| **a && **s != RESERVOIR)
                    .map(|(li, ((v, _), _))| 0.5 * self.mass(b * BLOCK + li) * v.norm_squared())
                    .sum::<f64>()
            })
            .collect();
        ExactSum::of(parts)
    }

    /// The time-series figures of the whole world: box particles, kinetic
    /// energy [J], contacts per particle, largest overlap ratio. A split
    /// world computes them together with its other ranks (every rank must
    /// call this), with the numbers one process would have.
    pub fn row_statistics(&self) -> RowStatistics {
        let Some(slab) = &self.slab else {
            return RowStatistics {
                box_particles: self.box_count(),
                kinetic_energy: self.kinetic_energy(),
                contacts_per_particle: self.contacts_per_particle(),
                max_overlap_ratio: self.contacts.max_overlap_ratio,
            };
        };
        let mut ints = self.kinetic_energy_sum().to_parts();
        ints.push(self.box_count() as i64);
        ints.push(self.contacts.contact_sum as i64);
        slab.comm.allreduce_sum_i64(&mut ints);
        let mut maxo = [self.contacts.max_overlap_ratio];
        slab.comm.allreduce_max_f64(&mut maxo);
        let ps = self.contacts.particle_sum;
        let k = ExactSum::PARTS;
        RowStatistics {
            box_particles: ints[k] as usize,
            kinetic_energy: ExactSum::from_parts(&ints[..k]).value(),
            contacts_per_particle: if ps > 0.0 {
                2.0 * ints[k + 1] as f64 / ps
            } else {
                0.0
            },
            max_overlap_ratio: maxo[0],
        }
    }

    /// The contact onsets counted so far, over all ranks of a split world
    /// (every rank must call this; the sums are exact, so every rank gets
    /// what one process holds).
    pub fn total_onsets(&self) -> Onsets {
        let Some(slab) = &self.slab else {
            return self.contacts.onsets;
        };
        let c = &self.contacts;
        let mut ints = vec![c.onsets.count as i64];
        ints.extend(c.onset_sums[0].to_parts());
        ints.extend(c.onset_sums[1].to_parts());
        slab.comm.allreduce_sum_i64(&mut ints);
        let k = ExactSum::PARTS;
        Onsets {
            count: ints[0] as f64,
            normal_speed_sum: ExactSum::from_parts(&ints[1..1 + k]).value(),
            speed_sum: ExactSum::from_parts(&ints[1 + k..1 + 2 * k]).value(),
        }
    }

    /// The communicator of a split world's ranks (`None` for one process).
    pub fn ranks(&self) -> Option<&std::sync::Arc<dyn ductmix_core::comm::Communicator>> {
        self.slab.as_ref().map(|s| &s.comm)
    }

    /// The radius of particle `i` [m]: its own with a size spread.
    #[inline]
    pub fn radius(&self, i: usize) -> f64 {
        if self.p.sized() {
            self.p.radius[i]
        } else {
            self.cfg.radius
        }
    }

    /// The mass of particle `i` [kg]: m (r_i/r)^e with a size spread.
    #[inline]
    pub fn mass(&self, i: usize) -> f64 {
        match self.cfg.sizes {
            Some(s) if self.p.sized() => {
                self.cfg.mass * s.mass_ratio(self.p.radius[i] / self.cfg.radius)
            }
            _ => self.cfg.mass,
        }
    }

    /// Elastic energy stored in the contacts and walls, Σ ½ k δ² [J].
    pub fn potential_energy(&self) -> f64 {
        let Some(c) = self.cfg.contact else {
            return 0.0;
        };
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
                let delta = self.radius(i) + self.radius(j) - d.norm();
                if delta > 0.0 {
                    e += c.energy(delta);
                }
            }
            let r = self.radius(i);
            for k in 0..D {
                if self.cfg.faces[k][0] == FaceKind::Wall && self.p.x[i][k] < r {
                    e += c.energy(r - self.p.x[i][k]);
                }
                if self.cfg.faces[k][1] == FaceKind::Wall && self.p.x[i][k] > lengths[k] - r {
                    e += c.energy(self.p.x[i][k] - lengths[k] + r);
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

/// What a particle snapshot carries per box particle (ParaView, OVITO,
/// LAMMPS data files), in particle order.
#[derive(Debug, Clone)]
pub struct ParticleRecord<const D: usize> {
    pub id: u64,
    pub species: u8,
    /// Position [m].
    pub x: Vect<D>,
    /// Velocity [m/s].
    pub v: Vect<D>,
    /// The fluid velocity the particle sees, mean flow plus its tracer's
    /// fluctuation [m/s] (zero without a fluid).
    pub seen: Vect<D>,
    /// Particles it overlaps now.
    pub contacts: u32,
    /// Radius [m] (the scene's, or the particle's own with a size spread).
    pub radius: f64,
}

impl<const D: usize> World<D> {
    /// The box particles (species 1 and 2, alive) as records. Reads the
    /// state only: the contacts come from a cell grid of its own, so that the
    /// neighbour list and the particle order are left as they are (a
    /// snapshot must not change the run).
    pub fn particle_records(&self) -> Vec<ParticleRecord<D>> {
        let idx: Vec<usize> = (0..self.p.len())
            .filter(|&i| self.p.alive[i] && self.p.species[i] != RESERVOIR)
            .collect();
        let contacts = self.contact_counts(&idx);
        let fluid = self.fluid_at(self.time);
        let has_fluid = self.cfg.drag.is_some() || self.pool.is_some();
        idx.iter()
            .zip(contacts)
            .map(|(&i, c)| ParticleRecord {
                id: self.p.id[i],
                species: self.p.species[i],
                x: self.p.x[i],
                v: self.p.v[i],
                seen: if has_fluid {
                    fluid.seen_velocity(&self.p.x[i], i, self.p.tracer[i])
                } else {
                    Vect::zeros()
                },
                contacts: c,
                radius: self.radius(i),
            })
            .collect()
    }

    /// Overlapping neighbours of each particle of `idx` (among `idx`), from a
    /// cell grid of cell size 2r with the periodic axes wrapped.
    fn contact_counts(&self, idx: &[usize]) -> Vec<u32> {
        let r = self.cfg.max_radius();
        let lengths = self.cfg.lengths;
        let periodic = self.periodic();
        let images = Images::new(lengths, periodic);
        // Cells of L_k/n_k ≥ 2r along each axis.
        let n: [i64; D] = std::array::from_fn(|k| ((lengths[k] / (2.0 * r)).floor() as i64).max(1));
        let key = |x: &Vect<D>| -> [i64; D] {
            std::array::from_fn(|k| {
                let c = (x[k] / lengths[k] * n[k] as f64).floor() as i64;
                if periodic[k] {
                    c.rem_euclid(n[k])
                } else {
                    c.clamp(-1, n[k])
                }
            })
        };
        let mut grid: std::collections::HashMap<[i64; D], Vec<usize>> =
            std::collections::HashMap::new();
        for (a, &i) in idx.iter().enumerate() {
            grid.entry(key(&self.p.x[i])).or_default().push(a);
        }
        let mut out = vec![0u32; idx.len()];
        let offsets: Vec<[i64; D]> = (0..3i64.pow(D as u32))
            .map(|m| std::array::from_fn(|k| (m / 3i64.pow(k as u32)) % 3 - 1))
            .collect();
        let mut cells: Vec<[i64; D]> = Vec::with_capacity(offsets.len());
        for (a, &i) in idx.iter().enumerate() {
            let c = key(&self.p.x[i]);
            cells.clear();
            for o in &offsets {
                let mut nb = [0i64; D];
                for k in 0..D {
                    nb[k] = c[k] + o[k];
                    if periodic[k] {
                        nb[k] = nb[k].rem_euclid(n[k]);
                    }
                }
                cells.push(nb);
            }
            // Fewer than three cells on a periodic axis visit one cell twice.
            cells.sort();
            cells.dedup();
            for nb in &cells {
                let Some(list) = grid.get(nb) else { continue };
                for &b in list {
                    if b == a {
                        continue;
                    }
                    let mut d = self.p.x[i] - self.p.x[idx[b]];
                    images.apply(&mut d);
                    if d.norm() < self.radius(i) + self.radius(idx[b]) {
                        out[a] += 1;
                    }
                }
            }
        }
        out
    }
}

/// The figures of one time-series row (`World::row_statistics`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RowStatistics {
    /// Live particles in the box [-].
    pub box_particles: usize,
    /// Their kinetic energy [J].
    pub kinetic_energy: f64,
    /// Contacts per particle, averaged over the force evaluations so far [-].
    pub contacts_per_particle: f64,
    /// Largest overlap δ/r so far [-].
    pub max_overlap_ratio: f64,
}
