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

use ductmix_core::exact::ExactSum;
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

/// One sample's sums per bin along x over a set of particles
/// ([`StructureAccumulator::sample_sums`]): counts, and exact sums of the
/// ψ6 terms, so that the sums of the ranks' shares add up exactly.
#[derive(Debug, Clone)]
pub struct StructureSums {
    /// Particles and shell neighbours per bin (integers) [-].
    pub count: Vec<f64>,
    pub shell: Vec<f64>,
    /// Σ|ψ6_j|, Σ Re ψ6_j and Σ Im ψ6_j per bin (2D; zero in 3D) [-].
    pub local: Vec<ExactSum>,
    pub re: Vec<ExactSum>,
    pub im: Vec<ExactSum>,
}

impl StructureSums {
    fn empty(bins: usize) -> Self {
        Self {
            count: vec![0.0; bins],
            shell: vec![0.0; bins],
            local: vec![ExactSum::new(); bins],
            re: vec![ExactSum::new(); bins],
            im: vec![ExactSum::new(); bins],
        }
    }
    /// The sums as integers, to add over ranks (`allreduce_sum_i64`); the
    /// ψ6 sums only in 2D (`psi6`).
    pub fn encode(&self, psi6: bool, out: &mut Vec<i64>) {
        out.extend(self.count.iter().chain(&self.shell).map(|&c| c as i64));
        if psi6 {
            for s in self.local.iter().chain(&self.re).chain(&self.im) {
                out.extend(s.to_parts());
            }
        }
    }
    /// The sums of `bins` bins from the front of `v` (as [`Self::encode`]
    /// wrote them, or their sum over ranks); `v` is advanced past them.
    pub fn decode(bins: usize, psi6: bool, v: &mut &[i64]) -> Self {
        let mut s = Self::empty(bins);
        for (k, c) in s.count.iter_mut().chain(s.shell.iter_mut()).enumerate() {
            *c = v[k] as f64;
        }
        *v = &v[2 * bins..];
        if psi6 {
            let p = ExactSum::PARTS;
            for (k, e) in s
                .local
                .iter_mut()
                .chain(s.re.iter_mut())
                .chain(s.im.iter_mut())
                .enumerate()
            {
                *e = ExactSum::from_parts(&v[k * p..(k + 1) * p]);
            }
            *v = &v[3 * bins * p..];
        }
        s
    }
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
        let s = self.sample_sums(pts, 0..pts.len());
        self.add_sums(&s);
    }

    /// The search cells of a sample per axis: the box cut into cells of
    /// side ≥ 1.4 σ (the ψ6 cutoff).
    fn cells(&self) -> [usize; 3] {
        let cut = 2.0 * self.radius * PSI6_CUTOFF;
        let mut nc = [1usize; 3];
        for k in 0..self.dimension {
            nc[k] = ((self.lengths[k] / cut).floor() as usize).max(1);
        }
        nc
    }

    /// The layers of search cells along x, and the layer of `x` [m].
    pub fn x_layers(&self) -> usize {
        self.cells()[0]
    }
    pub fn x_layer(&self, x: f64) -> usize {
        let n = self.x_layers();
        let c = (x / self.lengths[0] * n as f64).floor();
        (c.max(0.0) as usize).min(n - 1)
    }

    /// Whether x-layer `l` neighbours (or is one of) the layers `lo..=hi`:
    /// the layers a particle of `lo..=hi` reads.
    pub fn layer_is_read(&self, l: usize, lo: usize, hi: usize) -> bool {
        let n = self.x_layers();
        if n < 3 || hi + 3 >= lo + n {
            return true;
        }
        if self.periodic[0] {
            let d = (l + n - lo) % n;
            d <= hi - lo + 1 || d == n - 1
        } else {
            l + 1 >= lo && l <= hi + 1
        }
    }

    /// One sample's sums for the particles `own` of `pts` (the box
    /// particles' centres, z = 0 in 2D). `pts` must hold, besides `own`,
    /// every particle in the x-layers next to theirs ([`Self::layer_is_read`]),
    /// all in one fixed order (that of the whole set): each particle's
    /// neighbours are then visited as in the whole set, and the sums of
    /// disjoint shares add up exactly to those of the whole.
    pub fn sample_sums(&self, pts: &[[f64; 3]], own: std::ops::Range<usize>) -> StructureSums {
        let d = self.dimension;
        let sigma = 2.0 * self.radius;
        let cut = sigma * PSI6_CUTOFF;
        let (lo2, hi2) = ((sigma * 0.98).powi(2), (sigma * (1.0 + SHELL)).powi(2));
        // A cell grid of side ≥ cut over the box (periodic axes wrap).
        let nc = self.cells();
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
        let mut out = StructureSums::empty(bins);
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
        for (i, p) in pts.iter().enumerate().take(own.end).skip(own.start) {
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
            out.count[b] += 1.0;
            out.shell[b] += near;
            if n6 > 0.0 {
                let (a, s) = (re / n6, im / n6);
                out.local[b].add((a * a + s * s).sqrt());
                out.re[b].add(a);
                out.im[b].add(s);
            }
        }
        out
    }

    /// Add one sample's sums ([`Self::sample_sums`], or their exact sum
    /// over the ranks' shares).
    pub fn add_sums(&mut self, s: &StructureSums) {
        let d = self.dimension;
        let bins = self.bins;
        let sigma = 2.0 * self.radius;
        let (lo2, hi2) = ((sigma * 0.98).powi(2), (sigma * (1.0 + SHELL)).powi(2));
        let count = &s.count;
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
            self.shell[b] += s.shell[b];
            self.shell_uniform[b] += count[b] * density * shell_volume;
            self.psi6_local[b] += s.local[b].value();
            let (re, im) = (s.re[b].value(), s.im[b].value());
            self.psi6_global[b] += (re.powi(2) + im.powi(2)).sqrt() / count[b];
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

    /// The sums of a sample split into contiguous shares (as MPI ranks hold
    /// a run's particles), each with the points of the others in the
    /// layers it reads, add up exactly to the sums of the whole set, with a
    /// periodic and a walled x axis, in 2D and 3D; leaving out the
    /// neighbouring layers breaks that.
    #[test]
    fn shares_with_their_halos_add_up_to_the_whole() {
        let r = 1.0;
        for (d, periodic_x) in [(2, true), (2, false), (3, true), (3, false)] {
            let mut rng = ductmix_core::CounterRng::new(
                11 + d as u64,
                ductmix_core::rng::StreamKind::Test,
                0,
            );
            let l = [60.0, 24.0, if d == 3 { 12.0 } else { 1.0 }];
            let n = if d == 2 { 300 } else { 1500 };
            let mut pts: Vec<[f64; 3]> = (0..n)
                .map(|_| {
                    [
                        l[0] * rng.uniform(),
                        l[1] * rng.uniform(),
                        if d == 3 { l[2] * rng.uniform() } else { 0.0 },
                    ]
                })
                .collect();
            // Roughly in x order, as storage in cell order is between builds.
            pts.sort_by(|a, b| (a[0] / 4.0).floor().total_cmp(&(b[0] / 4.0).floor()));
            let acc = StructureAccumulator::new(d, r, l, [periodic_x, true, d == 3], 7);
            let whole = acc.sample_sums(&pts, 0..pts.len());
            let encode = |s: &StructureSums| {
                let mut v = Vec::new();
                s.encode(d == 2, &mut v);
                v
            };
            for parts in [2usize, 3, 5] {
                for halo in [true, false] {
                    let cut: Vec<usize> = (0..=parts).map(|k| k * n / parts).collect();
                    let mut total = vec![0i64; encode(&whole).len()];
                    for q in 0..parts {
                        let own = cut[q]..cut[q + 1];
                        let layers = pts[own.clone()]
                            .iter()
                            .map(|p| acc.x_layer(p[0]))
                            .fold((usize::MAX, 0), |(a, b), l| (a.min(l), b.max(l)));
                        let mut share = Vec::new();
                        let mut mine = 0..0;
                        for (j, p) in pts.iter().enumerate() {
                            if own.contains(&j) {
                                if mine.is_empty() {
                                    mine = share.len()..share.len();
                                }
                                share.push(*p);
                                mine.end = share.len();
                            } else if halo
                                && acc.layer_is_read(acc.x_layer(p[0]), layers.0, layers.1)
                            {
                                share.push(*p);
                            }
                        }
                        for (t, x) in total.iter_mut().zip(encode(&acc.sample_sums(&share, mine))) {
                            *t += x;
                        }
                    }
                    let sum = StructureSums::decode(acc.bins, d == 2, &mut total.as_slice());
                    let what = format!("{d}D, periodic x {periodic_x}, {parts} shares");
                    assert_eq!(sum.count, whole.count, "{what}");
                    if halo {
                        assert_eq!(encode(&sum), encode(&whole), "{what}");
                    } else {
                        assert_ne!(sum.shell, whole.shell, "{what}");
                    }
                }
            }
        }
    }
}
