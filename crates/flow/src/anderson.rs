//! Anderson acceleration of a fixed-point iteration x ← F(x) (Walker & Ni,
//! "Anderson acceleration for fixed-point iterations", SIAM J. Numer. Anal.
//! 49, 2011; type II, mixing parameter 1).
//!
//! The outer iteration of the k-ε model is a relaxed Picard map of the state
//! (k, ε̃, ν_t) that contracts linearly and slowly near the solution (by about
//! 0.96 per iteration on the 50 × 80 quarter grid at 4.26 m/s): most of its
//! 550 iterations are spent in that tail. Anderson's method replaces x_{i+1} =
//! F(x_i) by the combination of the last `depth` + 1 images whose residuals
//! g = F(x) − x combine to the smallest least-squares norm, which on a
//! linear map is GMRES in disguise (Walker & Ni, Theorem 2.2). A fixed point
//! of F is a fixed point of the accelerated iteration, so the converged
//! solution does not change; only the path to it does.

use std::collections::VecDeque;

/// Columns whose norm falls below this fraction of their original norm in
/// the Gram–Schmidt sweep are dropped (near linear dependence); 1e-8 keeps
/// the least-squares problem well conditioned in double precision.
const DEPENDENCE_DROP: f64 = 1e-8;

/// The history of an Anderson-accelerated iteration.
#[derive(Debug, Clone)]
pub struct Anderson {
    /// How many differences enter the least-squares problem (m).
    depth: usize,
    /// The last m + 1 iterates x_i and their residuals g_i = F(x_i) − x_i.
    xs: VecDeque<Vec<f64>>,
    gs: VecDeque<Vec<f64>>,
}

impl Anderson {
    /// A method combining the last `depth` differences (depth ≥ 1).
    pub fn new(depth: usize) -> Self {
        Self {
            depth: depth.max(1),
            xs: VecDeque::new(),
            gs: VecDeque::new(),
        }
    }

    /// Forget the history (the next step is a plain fixed-point step).
    pub fn restart(&mut self) {
        self.xs.clear();
        self.gs.clear();
    }

    /// Entries in the history.
    pub fn len(&self) -> usize {
        self.xs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.xs.is_empty()
    }

    /// The next iterate from the current one `x` and its image `fx` = F(x).
    pub fn next(&mut self, x: &[f64], fx: &[f64]) -> Vec<f64> {
        let g: Vec<f64> = fx.iter().zip(x).map(|(a, b)| a - b).collect();
        self.xs.push_back(x.to_vec());
        self.gs.push_back(g);
        while self.xs.len() > self.depth + 1 {
            self.xs.pop_front();
            self.gs.pop_front();
        }
        let m = self.xs.len() - 1;
        if m == 0 {
            return fx.to_vec();
        }
        let n = x.len();
        let g = &self.gs[m];
        // Differences ΔG_j = g_{j+1} − g_j and ΔX_j = x_{j+1} − x_j.
        let mut dg: Vec<Vec<f64>> = (0..m)
            .map(|j| (0..n).map(|i| self.gs[j + 1][i] - self.gs[j][i]).collect())
            .collect();
        let dx: Vec<Vec<f64>> = (0..m)
            .map(|j| (0..n).map(|i| self.xs[j + 1][i] - self.xs[j][i]).collect())
            .collect();
        // Least squares min ‖g − ΔG γ‖₂ by modified Gram–Schmidt (ΔG = QR),
        // newest column first so that a dropped column is an old one.
        let order: Vec<usize> = (0..m).rev().collect();
        let mut q: Vec<usize> = Vec::new();
        let mut r = vec![vec![0.0; m]; m];
        let mut kept = Vec::new();
        for &j in &order {
            let norm0 = dot(&dg[j], &dg[j]).sqrt();
            for &l in &q {
                let c = dot(&dg[l], &dg[j]);
                r[l][j] = c;
                let (a, b) = two(&mut dg, l, j);
                for i in 0..n {
                    b[i] -= c * a[i];
                }
            }
            let norm = dot(&dg[j], &dg[j]).sqrt();
            if norm0 == 0.0 || norm <= DEPENDENCE_DROP * norm0 {
                continue;
            }
            for v in dg[j].iter_mut() {
                *v /= norm;
            }
            r[j][j] = norm;
            q.push(j);
            kept.push(j);
        }
        if kept.is_empty() {
            return fx.to_vec();
        }
        // γ from R γ = Qᵀ g, back substitution in the order the columns were kept.
        let qtg: Vec<f64> = kept.iter().map(|&j| dot(&dg[j], g)).collect();
        let mut gamma = vec![0.0; m];
        for a in (0..kept.len()).rev() {
            let j = kept[a];
            let mut s = qtg[a];
            for &l in &kept[a + 1..] {
                s -= r[j][l] * gamma[l];
            }
            gamma[j] = s / r[j][j];
        }
        // x_{i+1} = x_i + g_i − Σ γ_j (ΔX_j + ΔG_j), with the original ΔG.
        let mut out = fx.to_vec();
        for &j in &kept {
            if gamma[j] == 0.0 {
                continue;
            }
            for i in 0..n {
                let dgj = (self.gs[j + 1][i] - self.gs[j][i]) + dx[j][i];
                out[i] -= gamma[j] * dgj;
            }
        }
        out
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Two distinct columns, the first shared and the second mutable.
fn two(v: &mut [Vec<f64>], a: usize, b: usize) -> (&[f64], &mut [f64]) {
    assert_ne!(a, b);
    if a < b {
        let (lo, hi) = v.split_at_mut(b);
        (&lo[a], &mut hi[0])
    } else {
        let (lo, hi) = v.split_at_mut(a);
        (&hi[0], &mut lo[b])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A linear contraction x ← M x + b with spectral radius 0.99 on a
    /// 40-dimensional space: Picard needs ~2,000 steps for 1e-9, Anderson
    /// (depth 8, restarted as GMRES(8) is not) far fewer, to the same point.
    #[test]
    fn a_slow_linear_contraction_converges_to_the_same_fixed_point_much_sooner() {
        let n = 40;
        // Symmetric M with eigenvalues spread over [0.2, 0.99] (a tridiagonal
        // Toeplitz shifted), b arbitrary.
        let m = |x: &[f64]| -> Vec<f64> {
            (0..n)
                .map(|i| {
                    let l = if i > 0 { x[i - 1] } else { 0.0 };
                    let r = if i + 1 < n { x[i + 1] } else { 0.0 };
                    0.595 * x[i] + 0.1975 * (l + r)
                })
                .collect()
        };
        let b: Vec<f64> = (0..n).map(|i| ((i * 7) % 5) as f64 - 2.0).collect();
        let f = |x: &[f64]| -> Vec<f64> { m(x).iter().zip(&b).map(|(a, c)| a + c).collect() };
        let err = |x: &[f64]| -> f64 {
            f(x).iter()
                .zip(x)
                .map(|(a, c)| (a - c).abs())
                .fold(0.0, f64::max)
        };
        let mut x = vec![0.0; n];
        let mut picard = 0;
        while err(&x) > 1e-9 {
            x = f(&x);
            picard += 1;
            assert!(picard < 100_000);
        }
        let mut aa = Anderson::new(8);
        let mut y = vec![0.0; n];
        let mut accelerated = 0;
        while err(&y) > 1e-9 {
            let fy = f(&y);
            y = aa.next(&y, &fy);
            accelerated += 1;
            assert!(accelerated < 100_000);
        }
        assert!(
            accelerated * 10 < picard,
            "Anderson {accelerated} steps, Picard {picard}"
        );
        let diff = x
            .iter()
            .zip(&y)
            .map(|(a, c)| (a - c).abs())
            .fold(0.0, f64::max);
        // Both within 1e-9 in residual of a map with 1/(1 − ρ) = 100.
        assert!(diff < 2e-7, "fixed points differ by {diff}");
    }

    /// A scalar nonlinear map with a known fixed point (x = cos x, the Dottie
    /// number 0.739085133215161): the first step is the plain map, and the
    /// accelerated sequence reaches the fixed point to 1e-14.
    #[test]
    fn the_dottie_number_is_found_and_the_first_step_is_plain() {
        let mut aa = Anderson::new(3);
        let x0 = [1.0];
        let x1 = aa.next(&x0, &[x0[0].cos()]);
        assert_eq!(x1[0], 1f64.cos());
        let mut x = x1;
        for _ in 0..12 {
            let fx = [x[0].cos()];
            x = aa.next(&x, &fx);
        }
        assert!((x[0] - 0.739_085_133_215_160_6).abs() < 1e-14, "{}", x[0]);
    }
}
