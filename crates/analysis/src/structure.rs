//! The local structure of the particles along the channel: the pair
//! correlation at contact g(σ) (clustering) and, for disks, the hexatic
//! order ψ6 (crystallinity), in bins along x.
//!
//! g(σ) is the number of neighbours at centre distances in
//! [σ(1 − 0.02), σ(1 + SHELL)] (σ = 2r; the lower bound takes in the small
//! overlaps of soft contacts) over the number a uniform arrangement at the
//! bin's density would put there. For hard disks in equilibrium it is
//! Henderson's χ = (1 − 7φ/16)/(1 − φ)² at contact (1.41 at φ = 0.2; the shell
//! average is a little lower); a value above that of the entering packing
//! means the particles cluster as they travel. Walls in y hide part of the
//! shell of the particles next to them: that lowers g(σ) by a few per cent
//! in every bin alike, so bins compare among themselves.
//!
//! ψ6 per disk j is (1/n_j) Σ_k exp(6iθ_jk) over its n_j neighbours within
//! PSI6_CUTOFF σ (near the first minimum of g in dense disk fluids); the
//! local order is the mean of |ψ6_j| (1 in a perfect triangular lattice,
//! about 0.3-0.5 in a dense fluid), the global order |⟨ψ6_j⟩| over a bin
//! (near 1 for one crystal orientation, ∼ 1/√N for a fluid or a
//! polycrystal), averaged over the samples.

use serde::{Deserialize, Serialize};

/// The shell above contact that g(σ) counts, in units of σ.
pub const SHELL: f64 = 0.1;
/// The neighbour distance of ψ6, in units of σ.
pub const PSI6_CUTOFF: f64 = 1.4;

/// Sums per bin along x over the samples.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StructureAccumulator {
    /// Dimension (2 or 3).
    pub dimension: usize,
    /// Particle radius r [m].
    pub radius: f64,
    /// Box lengths [m] (the third is 1 in 2D) and which axes are periodic.
    pub lengths: [f64; 3],
    pub periodic: [bool; 3],
    /// Bins along x.
    pub bins: usize,
    /// Per bin: particles counted, shell neighbours, shell neighbours of a
    /// uniform arrangement, Σ|ψ6_j|, Σ over samples of |⟨ψ6_j⟩|, samples
    /// with particles in the bin.
    count: Vec<f64>,
    shell: Vec<f64>,
    shell_uniform: Vec<f64>,
    psi6_local: Vec<f64>,
    psi6_global: Vec<f64>,
    bin_samples: Vec<f64>,
    pub samples: u64,
}

/// The structure in one bin.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct StructureBin {
    /// Bin centre [m].
    pub x: f64,
    /// Mean particles in the bin per sample.
    pub particles: f64,
    /// g at contact [-].
    pub g_contact: f64,
    /// Mean |ψ6_j| and mean |⟨ψ6_j⟩| (NaN in 3D) [-].
    pub psi6_local: f64,
    pub psi6_global: f64,
}

impl StructureAccumulator {
    pub fn new(
        dimension: usize,
        radius: f64,
        lengths: [f64; 3],
        periodic: [bool; 3],
        bins: usize,
    ) -> Self {
        let bins = bins.max(1);
        Self {
            dimension,
            radius,
            lengths,
            periodic,
            bins,
            count: vec![0.0; bins],
            shell: vec![0.0; bins],
            shell_uniform: vec![0.0; bins],
            psi6_local: vec![0.0; bins],
            psi6_global: vec![0.0; bins],
            bin_samples: vec![0.0; bins],
            samples: 0,
        }
    }

    fn bin_of(&self, x: f64) -> Option<usize> {
        let b = (x / self.lengths[0] * self.bins as f64).floor();
        (b >= 0.0 && b < self.bins as f64).then_some(b as usize)
    }

    /// Add one sample: the box particles' centres (z = 0 in 2D).
    pub fn sample(&mut self, pts: &[[f64; 3]]) {
        let d = self.dimension;
        let sigma = 2.0 * self.radius;
        let cut = sigma * PSI6_CUTOFF;
        let (lo2, hi2) = ((sigma * 0.98).powi(2), (sigma * (1.0 + SHELL)).powi(2));
        // A cell grid of side ≥ cut over the box (periodic axes wrap).
        let mut nc = [1usize; 3];
        for k in 0..d {
            nc[k] = ((self.lengths[k] / cut).floor() as usize).max(1);
        }
        let cell_of = |p: &[f64; 3]| -> [usize; 3] {
            std::array::from_fn(|k| {
                if k < d {
                    let c = (p[k] / self.lengths[k] * nc[k] as f64).floor();
                    (c.max(0.0) as usize).min(nc[k] - 1)
                } else {
                    0
                }
            })
        };
        let flat = |c: [usize; 3]| (c[2] * nc[1] + c[1]) * nc[0] + c[0];
        let ncell = nc[0] * nc[1] * nc[2];
        let mut head = vec![usize::MAX; ncell];
        let mut next = vec![usize::MAX; pts.len()];
        for (i, p) in pts.iter().enumerate() {
            let c = flat(cell_of(p));
            next[i] = head[c];
            head[c] = i;
        }
        let bins = self.bins;
        let mut count = vec![0.0; bins];
        let mut shell = vec![0.0; bins];
        let mut local = vec![0.0; bins];
        let mut glob = vec![(0.0f64, 0.0f64); bins];
        let span = |k: usize| -> std::ops::RangeInclusive<isize> {
            if k < d {
                if nc[k] >= 3 || !self.periodic[k] {
                    -1..=1
                } else {
                    0..=(nc[k] as isize - 1)
                }
            } else {
                0..=0
            }
        };
        for (i, p) in pts.iter().enumerate() {
            let Some(b) = self.bin_of(p[0]) else {
                continue;
            };
            let c = cell_of(p);
            let (mut n6, mut re, mut im) = (0.0, 0.0, 0.0);
            let mut near = 0.0;
            for dz in span(2) {
                for dy in span(1) {
                    for dx in span(0) {
                        let off = [dx, dy, dz];
                        let mut q = [0usize; 3];
                        let mut ok = true;
                        for k in 0..3 {
                            let raw = if nc[k] >= 3 || !self.periodic[k] || k >= d {
                                c[k] as isize + off[k]
                            } else {
                                off[k]
                            };
                            if raw < 0 || raw >= nc[k] as isize {
                                if k < d && self.periodic[k] {
                                    q[k] = raw.rem_euclid(nc[k] as isize) as usize;
                                } else {
                                    ok = false;
                                }
                            } else {
                                q[k] = raw as usize;
                            }
                        }
                        if !ok {
                            continue;
                        }
                        let mut j = head[flat(q)];
                        while j != usize::MAX {
                            if j != i {
                                let mut dv = [0.0; 3];
                                for k in 0..d {
                                    dv[k] = pts[j][k] - p[k];
                                    if self.periodic[k] {
                                        let l = self.lengths[k];
                                        dv[k] -= l * (dv[k] / l).round();
                                    }
                                }
                                let rr = dv[0] * dv[0] + dv[1] * dv[1] + dv[2] * dv[2];
                                if rr >= lo2 && rr <= hi2 {
                                    near += 1.0;
                                }
                                if d == 2 && rr < cut * cut {
                                    let th = dv[1].atan2(dv[0]);
                                    re += (6.0 * th).cos();
                                    im += (6.0 * th).sin();
                                    n6 += 1.0;
                                }
                            }
                            j = next[j];
                        }
                    }
                }
            }
            count[b] += 1.0;
            shell[b] += near;
            if n6 > 0.0 {
                let (a, s) = (re / n6, im / n6);
                local[b] += (a * a + s * s).sqrt();
                glob[b].0 += a;
                glob[b].1 += s;
            }
        }
        // The uniform arrangement's shell count at each bin's density.
        let bin_volume = self.lengths[0] / bins as f64 * self.lengths[1] * self.lengths[2];
        let shell_volume = if d == 2 {
            std::f64::consts::PI * (hi2 - lo2)
        } else {
            4.0 / 3.0 * std::f64::consts::PI * (hi2.powf(1.5) - lo2.powf(1.5))
        };
        for b in 0..bins {
            if count[b] == 0.0 {
                continue;
            }
            let density = count[b] / bin_volume;
            self.count[b] += count[b];
            self.shell[b] += shell[b];
            self.shell_uniform[b] += count[b] * density * shell_volume;
            self.psi6_local[b] += local[b];
            self.psi6_global[b] += (glob[b].0.powi(2) + glob[b].1.powi(2)).sqrt() / count[b];
            self.bin_samples[b] += 1.0;
        }
        self.samples += 1;
    }

    /// The bins' structure (NaN where a bin never held a particle).
    pub fn evaluate(&self) -> Vec<StructureBin> {
        let w = self.lengths[0] / self.bins as f64;
        (0..self.bins)
            .map(|b| {
                let (n, s) = (self.count[b], self.bin_samples[b]);
                let ok = n > 0.0;
                let psi = |v: f64, by: f64| {
                    if ok && self.dimension == 2 {
                        v / by
                    } else {
                        f64::NAN
                    }
                };
                StructureBin {
                    x: (b as f64 + 0.5) * w,
                    particles: if s > 0.0 { n / s } else { f64::NAN },
                    g_contact: if ok {
                        self.shell[b] / self.shell_uniform[b]
                    } else {
                        f64::NAN
                    },
                    psi6_local: psi(self.psi6_local[b], n),
                    psi6_global: psi(self.psi6_global[b], s),
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A perfect triangular lattice has ψ6 = 1 (local and global), and its
    /// contact shell holds 6 neighbours where a uniform arrangement at the
    /// same density would put 6 · (area of the shell) / (area per disk)
    /// fewer; a uniform random arrangement (Poisson) has g(σ) = 1 and a low
    /// global order.
    #[test]
    fn lattice_and_poisson_limits() {
        let r = 1.0;
        let sigma = 2.0 * r;
        let (nx, ny) = (40usize, 24usize);
        let (lx, ly) = (nx as f64 * sigma, ny as f64 * sigma * 3f64.sqrt() / 2.0);
        let mut pts = Vec::new();
        for j in 0..ny {
            for i in 0..nx {
                let x = (i as f64 + 0.5 * (j % 2) as f64) * sigma;
                pts.push([x, (j as f64 + 0.5) * sigma * 3f64.sqrt() / 2.0, 0.0]);
            }
        }
        let mut acc = StructureAccumulator::new(2, r, [lx, ly, 1.0], [true, true, false], 4);
        acc.sample(&pts);
        let n = pts.len() as f64;
        let density = n / (lx * ly);
        let shell_area =
            std::f64::consts::PI * sigma * sigma * ((1.0 + SHELL).powi(2) - 0.98f64.powi(2));
        let g_lattice = 6.0 / (density * shell_area);
        for b in acc.evaluate() {
            assert!((b.psi6_local - 1.0).abs() < 1e-9, "{b:?}");
            assert!((b.psi6_global - 1.0).abs() < 1e-9, "{b:?}");
            assert!(
                (b.g_contact / g_lattice - 1.0).abs() < 1e-9,
                "{b:?} vs {g_lattice}"
            );
        }
        // Poisson points: g(σ) = 1 within the sampling error of about
        // 2e4 points × 0.5 expected shell neighbours each.
        let mut rng = ductmix_core::CounterRng::new(9, ductmix_core::rng::StreamKind::Test, 0);
        let (lx, ly) = (400.0, 400.0);
        let pts: Vec<[f64; 3]> = (0..20_000)
            .map(|_| [lx * rng.uniform(), ly * rng.uniform(), 0.0])
            .collect();
        let mut acc = StructureAccumulator::new(2, r, [lx, ly, 1.0], [true, true, false], 1);
        acc.sample(&pts);
        let b = acc.evaluate()[0];
        assert!((b.g_contact - 1.0).abs() < 0.03, "{b:?}");
        assert!(b.psi6_global < 0.05, "{b:?}");
        assert!(b.psi6_local > 0.2 && b.psi6_local < 0.8, "{b:?}");
    }

    /// Spheres: a Poisson arrangement in a periodic box has g(σ) = 1, and
    /// ψ6 is not defined (NaN).
    #[test]
    fn poisson_spheres_have_unit_contact_value() {
        let mut rng = ductmix_core::CounterRng::new(10, ductmix_core::rng::StreamKind::Test, 0);
        let l = 60.0;
        let pts: Vec<[f64; 3]> = (0..40_000)
            .map(|_| [l * rng.uniform(), l * rng.uniform(), l * rng.uniform()])
            .collect();
        let mut acc = StructureAccumulator::new(3, 1.0, [l, l, l], [true, true, true], 2);
        acc.sample(&pts);
        for b in acc.evaluate() {
            assert!((b.g_contact - 1.0).abs() < 0.05, "{b:?}");
            assert!(b.psi6_local.is_nan());
        }
    }
}
