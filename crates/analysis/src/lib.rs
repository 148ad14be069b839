//! The mixing analysis of the paper (sec. IV), fed during a run.
//!
//! Slices at x_s (width w) are cut into n_s boxes across y (3D: n_s,y × n_s,z,
//! averaged over z, eqs. 35-36). Counts N_{i,k} are accumulated after a
//! warm-up into `batches` consecutive time batches; the statistical error of
//! every derived number is the batch-means standard error.
//!
//! * ρ_{i,k} = N_{i,k}/(N_{i,1} + N_{i,2}) (eq. 21), µ_i = 1 − |ρ_{i,1} − ρ_{i,2}|
//!   (eq. 22), Λ = Σ µ_i (eq. 23);
//! * the linear fit of Λ(x) over the slices where Λ < 0.9 n_s, and x_90;
//! * D(x_s) from eq. 31: erf⁻¹(1 − 2ρ_{i,1}) is linear in y with slope
//!   1/(2√(D x/⟨u_s⟩)); boxes with ρ within 0.01 of 0 or 1 (saturated, where
//!   erf⁻¹ amplifies counting noise without bound) or with fewer than 20
//!   particles are excluded, and a slice needs three boxes.

pub mod structure;
use ductmix_core::exact::ExactSum;
use serde::{Deserialize, Serialize};
use statrs::function::erf::erf_inv;
pub use structure::{StructureAccumulator, StructureBin, StructureSums};

/// Slices and boxes.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SliceGeometry {
    /// Slice centres x_s [m].
    pub positions: Vec<f64>,
    /// Slice width [m].
    pub width: f64,
    /// Box length L_y and n_s.
    pub ly: f64,
    pub boxes: usize,
    /// L_z and n_s,z (1 in 2D).
    pub lz: f64,
    pub boxes_z: usize,
}

/// Counts per batch, slice, box (y, z) and species.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MixingAccumulator {
    pub geometry: SliceGeometry,
    pub batches: usize,
    /// [batch][slice][box_y * boxes_z + box_z][species 0/1].
    counts: Vec<f64>,
    pub samples: u64,
    /// Fewest particles a box needs to enter the D fit (20 for particle
    /// counts; 0 for PDE densities, which carry no counting noise).
    pub min_box_count: f64,
}

impl MixingAccumulator {
    pub fn new(geometry: SliceGeometry, batches: usize) -> Self {
        let n = batches * geometry.positions.len() * geometry.boxes * geometry.boxes_z * 2;
        Self {
            geometry,
            batches,
            counts: vec![0.0; n],
            samples: 0,
            min_box_count: 20.0,
        }
    }

    fn idx(&self, b: usize, s: usize, k: usize, sp: usize) -> usize {
        let g = &self.geometry;
        ((b * g.positions.len() + s) * g.boxes * g.boxes_z + k) * 2 + sp
    }

    /// Add one sample of particles (x, y, z, species 1 or 2) to batch `batch`.
    pub fn sample(&mut self, batch: usize, particles: impl Iterator<Item = ([f64; 3], u8)>) {
        let c = self.sample_counts(particles);
        self.add_sample(batch, &c);
    }

    /// Length of one sample's counts ([`Self::sample_counts`]): slices ×
    /// boxes (y, z) × 2 species.
    pub fn sample_len(&self) -> usize {
        let g = &self.geometry;
        g.positions.len() * g.boxes * g.boxes_z * 2
    }

    /// One sample's counts per slice, box and species, indexed
    /// `(slice · boxes + box) · 2 + species`. They are integers, so the
    /// counts of disjoint sets of particles (the shares of MPI ranks) add up
    /// exactly, in any order, to the counts of the whole set.
    pub fn sample_counts(&self, particles: impl Iterator<Item = ([f64; 3], u8)>) -> Vec<f64> {
        let g = &self.geometry;
        let mut counts = vec![0.0; self.sample_len()];
        let at = |s: usize, k: usize, sp: u8| (s * g.boxes * g.boxes_z + k) * 2 + sp as usize - 1;
        let half = 0.5 * g.width;
        let dx = if g.positions.len() > 1 {
            g.positions[1] - g.positions[0]
        } else {
            f64::INFINITY
        };
        let uniform = g.positions.len() > 1
            && g.positions
                .windows(2)
                .all(|w| ((w[1] - w[0]) - dx).abs() < 1e-12 * dx.abs());
        for (x, sp) in particles {
            if sp != 1 && sp != 2 {
                continue;
            }
            let ky = ((x[1] / g.ly * g.boxes as f64).floor() as isize)
                .clamp(0, g.boxes as isize - 1) as usize;
            let kz = if g.boxes_z > 1 {
                ((x[2] / g.lz * g.boxes_z as f64).floor() as isize).clamp(0, g.boxes_z as isize - 1)
                    as usize
            } else {
                0
            };
            let k = ky * g.boxes_z + kz;
            if uniform {
                // Only the slices whose window can contain x.
                let s0 = ((x[0] - half - g.positions[0]) / dx).ceil().max(0.0) as usize;
                let mut s = s0;
                while s < g.positions.len() && g.positions[s] - half <= x[0] {
                    if x[0] >= g.positions[s] - half && x[0] < g.positions[s] + half {
                        counts[at(s, k, sp)] += 1.0;
                    }
                    s += 1;
                }
            } else {
                for (s, &xs) in g.positions.iter().enumerate() {
                    if x[0] >= xs - half && x[0] < xs + half {
                        counts[at(s, k, sp)] += 1.0;
                    }
                }
            }
        }
        counts
    }

    /// Add one sample's counts ([`Self::sample_counts`], or the sum of
    /// those of the ranks' shares) to batch `batch`.
    pub fn add_sample(&mut self, batch: usize, counts: &[f64]) {
        let n = self.sample_len();
        assert_eq!(counts.len(), n, "a sample of this geometry has {n} counts");
        for (a, c) in self.counts[batch * n..(batch + 1) * n]
            .iter_mut()
            .zip(counts)
        {
            *a += c;
        }
        self.samples += 1;
    }

    /// The counts of every batch as integers, to add over ranks;
    /// [`Self::set_count_parts`] reads them back.
    pub fn count_parts(&self, out: &mut Vec<i64>) {
        out.extend(self.counts.iter().map(|&c| c as i64));
    }
    /// The counts from the front of `v` (as [`Self::count_parts`] wrote
    /// them, or their sum over ranks); `v` is advanced past them.
    pub fn set_count_parts(&mut self, v: &mut &[i64]) {
        let n = self.counts.len();
        for (c, &x) in self.counts.iter_mut().zip(&v[..n]) {
            *c = x as f64;
        }
        *v = &v[n..];
    }
    /// Forget every count, keeping the number of samples (a rank whose
    /// counts went to rank 0).
    pub fn clear_counts(&mut self) {
        self.counts.iter_mut().for_each(|c| *c = 0.0);
    }

    /// Add amounts (n1, n2) of the two species to box (y box `ky`, z box
    /// `kz`) of slice `s` in batch `batch`: the PDE's densities times cell
    /// volumes, measured with the same yardstick as particle counts.
    pub fn add_amounts(&mut self, batch: usize, s: usize, ky: usize, kz: usize, n1: f64, n2: f64) {
        let k = ky * self.geometry.boxes_z + kz;
        let i = self.idx(batch, s, k, 0);
        self.counts[i] += n1;
        self.counts[i + 1] += n2;
    }

    /// Counts N_{i,k} of one slice summed over z boxes (eqs. 35-36 average
    /// the relative densities over z; with equal z boxes the count sum is the
    /// count-weighted version of that average), for a set of batches.
    fn slice_counts(&self, s: usize, batches: &[usize]) -> Vec<[f64; 2]> {
        let g = &self.geometry;
        let mut out = vec![[0.0; 2]; g.boxes];
        for &b in batches {
            for ky in 0..g.boxes {
                for kz in 0..g.boxes_z {
                    for sp in 0..2 {
                        out[ky][sp] += self.counts[self.idx(b, s, ky * g.boxes_z + kz, sp)];
                    }
                }
            }
        }
        out
    }

    /// Evaluate everything with batch-means errors.
    pub fn evaluate(&self, mean_velocity: f64) -> MixingResult {
        let g = &self.geometry;
        let all: Vec<usize> = (0..self.batches).collect();
        let ns = g.boxes as f64;
        let mut slices = Vec::new();
        for (s, &xs) in g.positions.iter().enumerate() {
            let counts = self.slice_counts(s, &all);
            let (rho, mu, lambda) = profile(&counts);
            let per_batch: Vec<f64> = (0..self.batches)
                .map(|b| profile(&self.slice_counts(s, &[b])).2)
                .collect();
            let lambda_err = batch_error(&per_batch);
            let y: Vec<f64> = (0..g.boxes).map(|k| (k as f64 + 0.5) * g.ly / ns).collect();
            let d = fit_dispersion(&y, &rho, &counts, xs, mean_velocity, self.min_box_count);
            slices.push(SliceResult {
                x: xs,
                lambda,
                lambda_stderr: lambda_err,
                rho1: rho,
                mu,
                counts: counts.iter().map(|c| c[0] + c[1]).collect(),
                dispersion: d,
            });
        }
        // Linear fit of Λ(x) where Λ < 0.9 n_s; x_90 where Λ first reaches it.
        let lim = 0.9 * ns;
        let mut x90 = f64::NAN;
        for w in slices.windows(2) {
            if w[0].lambda < lim && w[1].lambda >= lim {
                x90 =
                    w[0].x + (lim - w[0].lambda) * (w[1].x - w[0].x) / (w[1].lambda - w[0].lambda);
                break;
            }
        }
        if slices.first().map(|s| s.lambda >= lim).unwrap_or(false) {
            x90 = slices[0].x;
        }
        let pts: Vec<(f64, f64)> = slices
            .iter()
            .take_while(|s| s.lambda < lim)
            .filter(|s| s.lambda.is_finite())
            .map(|s| (s.x, s.lambda))
            .collect();
        let fit = linear_fit(&pts);
        let power = power_law_fit(&pts);
        MixingResult {
            mixing_exponent: power.slope,
            mixing_exponent_stderr: power.slope_stderr,
            slices,
            mixing_slope: fit.slope,
            mixing_slope_stderr: fit.slope_stderr,
            mixing_intercept: fit.intercept,
            mixing_fit_r2: fit.r2,
            mixing_fit_points: pts.len(),
            mixing_length_90: x90,
            lambda_limit: lim,
            samples: self.samples,
        }
    }
}

fn profile(counts: &[[f64; 2]]) -> (Vec<f64>, Vec<f64>, f64) {
    let mut rho = Vec::with_capacity(counts.len());
    let mut mu = Vec::with_capacity(counts.len());
    // Λ of a slice without a single particle is undefined, not 0.
    let mut lambda = if counts.iter().any(|c| c[0] + c[1] > 0.0) {
        0.0
    } else {
        f64::NAN
    };
    for c in counts {
        let n = c[0] + c[1];
        if n > 0.0 {
            let r1 = c[0] / n;
            let m = 1.0 - (r1 - (1.0 - r1)).abs();
            rho.push(r1);
            mu.push(m);
            lambda += m;
        } else {
            rho.push(f64::NAN);
            mu.push(f64::NAN);
        }
    }
    (rho, mu, lambda)
}

/// Standard error of the mean of the batch values that have data (NaN with
/// fewer than two).
fn batch_error(v: &[f64]) -> f64 {
    let v: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    let n = v.len() as f64;
    if n < 2.0 {
        return f64::NAN;
    }
    let m = v.iter().sum::<f64>() / n;
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0) / n).sqrt()
}

/// Dispersion coefficient of one slice (eq. 31).
#[derive(Debug, Clone, Serialize)]
pub struct DispersionFit {
    /// D [m²/s] (NaN when the profile supports no fit: `rejected` says why).
    pub coefficient: f64,
    pub boxes_used: usize,
    pub r2: f64,
    /// Why the slice has no D (too few unsaturated boxes, a profile too flat
    /// to resolve, a line that explains too little of it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rejected: Option<String>,
}

/// Least variation of ρ_i,1 across the boxes used that an erf fit may
/// resolve: a flatter profile is already mixed (or not yet spread) and its
/// fitted slope is dominated by counting noise, so that D runs to 1e24 m²/s.
pub const DISPERSION_MIN_RANGE: f64 = 0.2;
/// Least R² of the erf⁻¹(1 − 2ρ) line for its slope to be read as D.
pub const DISPERSION_MIN_R2: f64 = 0.5;

/// Fit D from ρ_{i,1}(y) at slice x: erf⁻¹(1 − 2ρ) = (y − y0)/(2√(D x/u)).
/// The fit is rejected (D = NaN, with the reason) when fewer than three
/// boxes are unsaturated and populated, when ρ_i,1 varies by less than
/// [`DISPERSION_MIN_RANGE`] across them, or when the line's R² is below
/// [`DISPERSION_MIN_R2`].
pub fn fit_dispersion(
    y: &[f64],
    rho1: &[f64],
    counts: &[[f64; 2]],
    x: f64,
    u: f64,
    min_count: f64,
) -> DispersionFit {
    let used: Vec<(f64, f64)> = y
        .iter()
        .zip(rho1)
        .zip(counts)
        .filter(|((_, r), c)| r.is_finite() && **r > 0.01 && **r < 0.99 && c[0] + c[1] >= min_count)
        .map(|((y, r), _)| (*y, *r))
        .collect();
    let reject = |n: usize, r2: f64, why: String| DispersionFit {
        coefficient: f64::NAN,
        boxes_used: n,
        r2,
        rejected: Some(why),
    };
    if x <= 0.0 {
        return reject(
            used.len(),
            f64::NAN,
            "the slice is at the inflow face".into(),
        );
    }
    if used.len() < 3 {
        return reject(
            used.len(),
            f64::NAN,
            format!(
                "{} of {} boxes have 0.01 < ρ_i,1 < 0.99 and at least {min_count} particles (3 needed): the profile is saturated (not yet spread) or sparse",
                used.len(),
                y.len()
            ),
        );
    }
    let (lo, hi) = used
        .iter()
        .fold((f64::MAX, f64::MIN), |a, p| (a.0.min(p.1), a.1.max(p.1)));
    if hi - lo < DISPERSION_MIN_RANGE {
        return reject(
            used.len(),
            f64::NAN,
            format!(
                "ρ_i,1 varies by {:.3} (< {DISPERSION_MIN_RANGE}) across the slice: the profile is already mixed and an erf fit cannot resolve D",
                hi - lo
            ),
        );
    }
    let pts: Vec<(f64, f64)> = used
        .iter()
        .map(|&(y, r)| (y, erf_inv(1.0 - 2.0 * r)))
        .collect();
    let f = linear_fit(&pts);
    if !(f.r2 >= DISPERSION_MIN_R2) {
        return reject(
            used.len(),
            f.r2,
            format!(
                "the erf⁻¹ line explains R² = {:.2} (< {DISPERSION_MIN_R2}) of the profile",
                f.r2
            ),
        );
    }
    if !(f.slope > 0.0) {
        return reject(
            used.len(),
            f.r2,
            "species 1 does not fall off across y as the inflow set it (erf slope ≤ 0)".into(),
        );
    }
    DispersionFit {
        coefficient: u / (4.0 * x * f.slope * f.slope),
        boxes_used: used.len(),
        r2: f.r2,
        rejected: None,
    }
}

/// Ordinary least squares with the slope's standard error and R².
#[derive(Debug, Clone, Copy, Serialize)]
pub struct LinearFit {
    pub slope: f64,
    pub intercept: f64,
    pub slope_stderr: f64,
    pub r2: f64,
}

/// The power law y ∝ x^p through the points with x, y > 0: the
/// least-squares line of ln y against ln x (its slope is p).
pub fn power_law_fit(p: &[(f64, f64)]) -> LinearFit {
    let logs: Vec<(f64, f64)> = p
        .iter()
        .filter(|&&(x, y)| x > 0.0 && y > 0.0)
        .map(|&(x, y)| (x.ln(), y.ln()))
        .collect();
    linear_fit(&logs)
}

pub fn linear_fit(p: &[(f64, f64)]) -> LinearFit {
    let n = p.len() as f64;
    if p.len() < 2 {
        return LinearFit {
            slope: f64::NAN,
            intercept: f64::NAN,
            slope_stderr: f64::NAN,
            r2: f64::NAN,
        };
    }
    let mx = p.iter().map(|a| a.0).sum::<f64>() / n;
    let my = p.iter().map(|a| a.1).sum::<f64>() / n;
    let sxx: f64 = p.iter().map(|a| (a.0 - mx).powi(2)).sum();
    let sxy: f64 = p.iter().map(|a| (a.0 - mx) * (a.1 - my)).sum();
    let syy: f64 = p.iter().map(|a| (a.1 - my).powi(2)).sum();
    let slope = sxy / sxx;
    let intercept = my - slope * mx;
    let sse: f64 = p
        .iter()
        .map(|a| (a.1 - intercept - slope * a.0).powi(2))
        .sum();
    let se = if p.len() > 2 {
        (sse / (n - 2.0) / sxx).sqrt()
    } else {
        f64::NAN
    };
    LinearFit {
        slope,
        intercept,
        slope_stderr: se,
        // Points without spread explain nothing: R² is undefined there.
        r2: if syy > 0.0 { 1.0 - sse / syy } else { f64::NAN },
    }
}

/// One slice.
#[derive(Debug, Clone, Serialize)]
pub struct SliceResult {
    pub x: f64,
    pub lambda: f64,
    pub lambda_stderr: f64,
    pub rho1: Vec<f64>,
    pub mu: Vec<f64>,
    pub counts: Vec<f64>,
    pub dispersion: DispersionFit,
}

/// All slices and the fits.
#[derive(Debug, Clone, Serialize)]
pub struct MixingResult {
    pub slices: Vec<SliceResult>,
    pub mixing_slope: f64,
    pub mixing_slope_stderr: f64,
    pub mixing_intercept: f64,
    pub mixing_fit_r2: f64,
    pub mixing_fit_points: usize,
    /// The exponent p of a power law Λ ∝ x^p fitted (least squares in
    /// ln Λ, ln x) to the slices of the linear fit with Λ > 0 [-]; 1 for a
    /// mixing zone that grows linearly from zero, 2 for y ∝ x² spreading.
    pub mixing_exponent: f64,
    pub mixing_exponent_stderr: f64,
    pub mixing_length_90: f64,
    /// The level 0.9 n_s that defines x_90 [-].
    pub lambda_limit: f64,
    pub samples: u64,
}

impl MixingResult {
    /// x_90 where Λ reaches 0.9 n_s inside the box, else where the linear
    /// fit of Λ(x) reaches it (an extrapolation beyond the box) [m].
    pub fn mixing_length_90_extrapolated(&self) -> f64 {
        if self.mixing_length_90.is_finite() {
            self.mixing_length_90
        } else if self.mixing_slope > 0.0 {
            (self.lambda_limit - self.mixing_intercept) / self.mixing_slope
        } else {
            f64::NAN
        }
    }

    /// D at the slice nearest to x_ref.
    pub fn dispersion_at(&self, x_ref: f64) -> f64 {
        self.slice_near(x_ref)
            .map(|s| s.dispersion.coefficient)
            .unwrap_or(f64::NAN)
    }

    fn slice_near(&self, x_ref: f64) -> Option<&SliceResult> {
        self.slices
            .iter()
            .min_by(|a, b| (a.x - x_ref).abs().total_cmp(&(b.x - x_ref).abs()))
    }

    /// Why D at the slice nearest x_ref is undefined (None when it is not).
    pub fn dispersion_reason(&self, x_ref: f64) -> Option<String> {
        if self.samples == 0 {
            return Some("no analysis sample was taken".into());
        }
        match self.slice_near(x_ref) {
            None => Some("no slices".into()),
            Some(s) => s
                .dispersion
                .rejected
                .as_ref()
                .map(|r| format!("slice x = {:.4e} m: {r}", s.x)),
        }
    }

    /// Why dΛ/dx is undefined (None when it is not).
    pub fn slope_reason(&self) -> Option<String> {
        if self.mixing_slope.is_finite() {
            return None;
        }
        Some(if self.slices.is_empty() {
            "no slices".into()
        } else if self.slices.iter().all(|s| !s.lambda.is_finite()) {
            format!("no particle reached a slice in {} samples", self.samples)
        } else {
            format!(
                "{} slices with Λ below 0.9 n_s = {} (2 needed for a line)",
                self.mixing_fit_points, self.lambda_limit
            )
        })
    }

    /// Why x_90 is undefined (None when Λ reaches 0.9 n_s in the box).
    pub fn x90_reason(&self) -> Option<String> {
        if self.mixing_length_90.is_finite() {
            return None;
        }
        if self.samples == 0 {
            return Some("no analysis sample was taken".into());
        }
        let Some(last) = self.slices.iter().rev().find(|s| s.lambda.is_finite()) else {
            return Some("no particle reached a slice".into());
        };
        let ext = self.mixing_length_90_extrapolated();
        Some(if ext.is_finite() {
            format!(
                "beyond the box: Λ reaches {:.3} of 0.9 n_s = {} at the last slice (x = {:.4e} m); the linear fit reaches it at x = {:.4e} m (mixing_length_90_extrapolated)",
                last.lambda, self.lambda_limit, last.x, ext
            )
        } else {
            format!(
                "beyond the box: Λ reaches {:.3} of 0.9 n_s = {} at the last slice (x = {:.4e} m), and no rising fit extrapolates it",
                last.lambda, self.lambda_limit, last.x
            )
        })
    }
}

/// Mean-squared lateral displacement against time since entry. The sums
/// of Δy² are exact ([`ExactSum`]), so that the accumulators of disjoint
/// sets of particles (the shares of MPI ranks) add up to the accumulator of
/// the whole, bit for bit, whatever the order of the particles.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MsdAccumulator {
    pub bin_width: f64,
    /// Σ Δy² per bin of age [m²] and the number of terms [-].
    pub sum: Vec<ExactSum>,
    pub count: Vec<f64>,
}

impl MsdAccumulator {
    pub fn new(max_age: f64, bins: usize) -> Self {
        Self {
            bin_width: max_age / bins as f64,
            sum: vec![ExactSum::new(); bins],
            count: vec![0.0; bins],
        }
    }
    /// Add a particle of age `age` [s] displaced by `dy` [m] since entry.
    pub fn add(&mut self, age: f64, dy: f64) {
        if age.is_finite() && age >= 0.0 {
            let b = (age / self.bin_width) as usize;
            if b < self.sum.len() {
                self.sum[b].add(dy * dy);
                self.count[b] += 1.0;
            }
        }
    }
    /// The sums as integers (counts, then each bin's exact sum), to add
    /// over ranks; [`Self::set_parts`] reads them back.
    pub fn parts(&self, out: &mut Vec<i64>) {
        out.extend(self.count.iter().map(|&c| c as i64));
        for s in &self.sum {
            out.extend(s.to_parts());
        }
    }
    /// The sums from the front of `v` (as [`Self::parts`] wrote them, or
    /// their sum over ranks); `v` is advanced past them.
    pub fn set_parts(&mut self, v: &mut &[i64]) {
        let n = self.count.len();
        for (c, &x) in self.count.iter_mut().zip(&v[..n]) {
            *c = x as f64;
        }
        *v = &v[n..];
        let p = ExactSum::PARTS;
        for (b, s) in self.sum.iter_mut().enumerate() {
            *s = ExactSum::from_parts(&v[b * p..(b + 1) * p]);
        }
        *v = &v[n * p..];
    }
    /// Forget every term (a rank whose terms went to rank 0).
    pub fn clear(&mut self) {
        self.sum.iter_mut().for_each(|s| *s = ExactSum::new());
        self.count.iter_mut().for_each(|c| *c = 0.0);
    }
    /// (t, ⟨Δy²⟩) for bins with samples.
    pub fn curve(&self) -> Vec<(f64, f64)> {
        (0..self.sum.len())
            .filter(|&b| self.count[b] > 0.0)
            .map(|b| {
                (
                    (b as f64 + 0.5) * self.bin_width,
                    self.sum[b].value() / self.count[b],
                )
            })
            .collect()
    }
    /// Exponent of ⟨Δy²⟩ ∝ t^n fitted on log axes (2: ballistic, 1: diffusive).
    pub fn exponent(&self) -> f64 {
        let c = self.curve();
        let pts: Vec<(f64, f64)> = c
            .iter()
            .filter(|p| p.1 > 0.0)
            .skip(1)
            .map(|p| (p.0.ln(), p.1.ln()))
            .collect();
        linear_fit(&pts).slope
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use statrs::function::erf::erf;

    fn geometry(n_slices: usize, lx: f64) -> SliceGeometry {
        SliceGeometry {
            positions: (0..n_slices)
                .map(|i| (i as f64 + 0.5) * lx / n_slices as f64)
                .collect(),
            width: lx / n_slices as f64,
            ly: 1.0,
            boxes: 20,
            lz: 1.0,
            boxes_z: 1,
        }
    }

    /// The slices' counts and the MSD of disjoint shares of the particles
    /// (as MPI ranks hold them), added up through their integer parts, are
    /// those of the whole set bit for bit, in whatever order the shares
    /// came; a float sum of the MSD would not be.
    #[test]
    fn shares_add_up_to_the_whole_exactly() {
        let g = geometry(6, 0.01);
        let mut rng = ductmix_core::CounterRng::new(21, ductmix_core::rng::StreamKind::Test, 0);
        let pts: Vec<([f64; 3], u8, f64, f64)> = (0..5000)
            .map(|_| {
                let x = [0.01 * rng.uniform(), g.ly * rng.uniform(), 0.0];
                let sp = if rng.uniform() < 0.5 { 1 } else { 2 };
                // Ages over the bins and displacements over 12 decades.
                (
                    x,
                    sp,
                    0.02 * rng.uniform(),
                    1e-9 * 1e6f64.powf(rng.uniform()) - 5e-10,
                )
            })
            .collect();
        let fill = |set: &[([f64; 3], u8, f64, f64)]| {
            let mut m = MixingAccumulator::new(g.clone(), 2);
            let mut d = MsdAccumulator::new(0.02, 10);
            m.sample(1, set.iter().map(|p| (p.0, p.1)));
            for p in set {
                d.add(p.2, p.3);
            }
            let mut v = Vec::new();
            m.count_parts(&mut v);
            d.parts(&mut v);
            v
        };
        let whole = fill(&pts);
        for cuts in [vec![0, 1700, 5000], vec![0, 10, 2500, 2600, 5000]] {
            let mut total = vec![0i64; whole.len()];
            for w in cuts.windows(2).rev() {
                for (t, x) in total.iter_mut().zip(fill(&pts[w[0]..w[1]])) {
                    *t += x;
                }
            }
            let (mut m, mut d) = (
                MixingAccumulator::new(g.clone(), 2),
                MsdAccumulator::new(0.02, 10),
            );
            let mut v = total.as_slice();
            m.set_count_parts(&mut v);
            d.set_parts(&mut v);
            let mut back = Vec::new();
            m.count_parts(&mut back);
            d.parts(&mut back);
            assert_eq!(back, whole, "{cuts:?}");
        }
        // Reversed order: the exact curve is unchanged, the plain float
        // sum of one bin moves in its last bits.
        let mut d = MsdAccumulator::new(0.02, 10);
        let mut r = MsdAccumulator::new(0.02, 10);
        for p in &pts {
            d.add(p.2, p.3);
        }
        for p in pts.iter().rev() {
            r.add(p.2, p.3);
        }
        assert_eq!(d.curve(), r.curve());
        let plain = |it: &mut dyn Iterator<Item = f64>| it.fold(0.0, |a, x| a + x);
        let sq: Vec<f64> = pts.iter().map(|p| p.3 * p.3).collect();
        assert_ne!(
            plain(&mut sq.iter().copied()),
            plain(&mut sq.iter().rev().copied())
        );
    }

    /// Fully segregated: µ = 0 everywhere except the interface box; fully
    /// mixed: Λ = n_s.
    #[test]
    fn segregated_and_mixed_limits() {
        let mut acc = MixingAccumulator::new(geometry(4, 1.0), 2);
        let mut pts = Vec::new();
        for i in 0..4000 {
            let x = (i % 400) as f64 / 400.0;
            let y = (i / 400) as f64 / 10.0 + 0.025;
            pts.push(([x, y, 0.0], if y < 0.5 { 1 } else { 2 }));
        }
        acc.sample(0, pts.clone().into_iter());
        acc.sample(1, pts.into_iter());
        let r = acc.evaluate(1.0);
        for s in &r.slices {
            assert!(s.lambda.abs() < 1e-12, "segregated Λ = {}", s.lambda);
        }
        let mut acc = MixingAccumulator::new(geometry(4, 1.0), 2);
        let pts: Vec<_> = (0..8000)
            .map(|i| {
                (
                    [
                        (i % 400) as f64 / 400.0,
                        ((i / 400) as f64 + 0.5) / 20.0,
                        0.0,
                    ],
                    1 + (i % 2) as u8,
                )
            })
            .collect();
        acc.sample(0, pts.clone().into_iter());
        acc.sample(1, pts.into_iter());
        let r = acc.evaluate(1.0);
        for s in &r.slices {
            assert!((s.lambda - 20.0).abs() < 1e-12, "mixed Λ = {}", s.lambda);
        }
    }

    /// The erf⁻¹ fit on exact eq. 30 profiles returns D.
    #[test]
    fn erf_fit_returns_d() {
        let (d, u, x): (f64, f64, f64) = (0.02, 1.0, 0.5);
        let n = 20;
        let y: Vec<f64> = (0..n).map(|k| (k as f64 + 0.5) / n as f64).collect();
        let rho: Vec<f64> = y
            .iter()
            .map(|y| 0.5 * (1.0 - erf((y - 0.5) / (2.0 * (d * x / u).sqrt()))))
            .collect();
        let counts = vec![[1000.0, 1000.0]; n];
        let f = fit_dispersion(&y, &rho, &counts, x, u, 20.0);
        assert!(
            (f.coefficient / d - 1.0).abs() < 1e-9,
            "{} vs {d}",
            f.coefficient
        );
    }

    /// A Gaussian spreading front with known D, sampled as particles, is
    /// recovered within 2 %.
    #[test]
    fn gaussian_front_recovers_d() {
        let (d, u): (f64, f64) = (0.02, 1.0);
        let lx = 1.0;
        let mut acc = MixingAccumulator::new(
            SliceGeometry {
                positions: vec![0.5],
                width: 0.02,
                ly: 1.0,
                boxes: 20,
                lz: 1.0,
                boxes_z: 1,
            },
            4,
        );
        let mut rng = ductmix_core::CounterRng::new(3, ductmix_core::rng::StreamKind::Test, 0);
        for b in 0..4 {
            let pts: Vec<_> = (0..400_000)
                .map(|_| {
                    let x = 0.49 + 0.02 * rng.uniform();
                    let sp: u8 = if rng.uniform() < 0.5 { 1 } else { 2 };
                    let y0 = if sp == 1 {
                        0.5 * rng.uniform()
                    } else {
                        0.5 + 0.5 * rng.uniform()
                    };
                    let y = y0 + (2.0 * d * x / u).sqrt() * rng.normal();
                    // Reflect at the walls (no-flux).
                    let y = if y < 0.0 {
                        -y
                    } else if y > 1.0 {
                        2.0 - y
                    } else {
                        y
                    };
                    ([x, y, 0.0], sp)
                })
                .collect();
            acc.sample(b, pts.into_iter());
        }
        let r = acc.evaluate(u);
        let _ = lx;
        let got = r.slices[0].dispersion.coefficient;
        assert!((got / d - 1.0).abs() < 0.02, "{got} vs {d}");
    }

    /// Fronts of width w ∝ x^q (q = 1/2: diffusion with a constant D; q = 2:
    /// the ballistic y ∝ x² of a weakly coupled particle) give Λ ∝ x^q: the
    /// power-law fit returns q while the front spans many boxes and stays
    /// far from the walls.
    #[test]
    fn mixing_exponent_of_power_law_fronts() {
        for q in [0.5, 2.0] {
            let n_slices = 10;
            let boxes = 400;
            let geo = SliceGeometry {
                positions: (0..n_slices)
                    .map(|i| 1.0 + 2.0 * i as f64 / (n_slices - 1) as f64)
                    .collect(),
                width: 1e-3,
                ly: 1.0,
                boxes,
                lz: 1.0,
                boxes_z: 1,
            };
            let mut acc = MixingAccumulator::new(geo.clone(), 1);
            let mut pts = Vec::new();
            for &x in &geo.positions {
                // At least 4 boxes wide (Δy = 1/400), at most 36.
                let w = 0.01 * f64::powf(x, q);
                for k in 0..boxes {
                    let y = (k as f64 + 0.5) / boxes as f64;
                    let rho1 = 0.5 * (1.0 - erf((y - 0.5) / w));
                    let n1 = (1e3 * rho1).round() as usize;
                    pts.extend((0..n1).map(|_| ([x, y, 0.0], 1u8)));
                    pts.extend((n1..1000).map(|_| ([x, y, 0.0], 2u8)));
                }
            }
            acc.sample(0, pts.into_iter());
            let r = acc.evaluate(1.0);
            assert_eq!(r.mixing_fit_points, n_slices);
            assert!(
                (r.mixing_exponent / q - 1.0).abs() < 0.02,
                "q = {q}: p = {}",
                r.mixing_exponent
            );
        }
    }

    #[test]
    fn linear_fit_exact() {
        let f = linear_fit(&[(0.0, 1.0), (1.0, 3.0), (2.0, 5.0)]);
        assert!((f.slope - 2.0).abs() < 1e-14 && (f.r2 - 1.0).abs() < 1e-14);
    }
}

/// Least-squares c of D = c Rλ² through the origin (paper Fig. 5b).
pub fn quadratic_through_origin(pts: &[(f64, f64)]) -> Option<f64> {
    let good: Vec<&(f64, f64)> = pts
        .iter()
        .filter(|p| p.0.is_finite() && p.1.is_finite() && p.1 > 0.0)
        .collect();
    let (sxy, sxx) = good.iter().fold((0.0, 0.0), |a, p| {
        (a.0 + p.0 * p.0 * p.1, a.1 + p.0.powi(4))
    });
    (good.len() >= 2 && sxx > 0.0).then(|| sxy / sxx)
}
