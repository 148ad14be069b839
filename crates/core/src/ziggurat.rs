//! Standard normals from 64-bit words by the ziggurat method (Marsaglia &
//! Tsang 2000, "The Ziggurat Method for Generating Random Variables", with
//! Doornik's 2005 remedy: the layer index and the uniform come from
//! different bits of the word, so they are independent).
//!
//! The normal density, unnormalised f(x) = exp(−x²/2), is covered by 256
//! layers of equal area V: layer 0 is the base strip [0, x_0] × [0, f(R)]
//! (the part beyond R = x_1 stands for the tail), layer i ≥ 1 the rectangle
//! [0, x_i] × [f(x_i), f(x_{i+1})]. A word picks a layer i (its low 8 bits),
//! a sign and a uniform position u x_i (its high 53 bits, u ∈ [−1, 1)); the
//! point lies under the curve outright when |u| < x_{i+1}/x_i, which is so
//! for 98.5 % of words: one word, one multiplication and one comparison per
//! normal, against a logarithm, a square root and a sine and cosine per
//! pair for Box–Muller. The rest (the wedges next to the curve and the tail
//! beyond R, sampled by Marsaglia's exponential method) draws further words.
//! The result is exactly normal up to the 2⁻⁵³ resolution of u.
//!
//! The tables (`ziggurat_tables.rs`) were computed in 50-digit arithmetic
//! (R found so that the top layer closes at f = 1); the tests below
//! recompute them in f64 and check the layers' areas.

use crate::ziggurat_tables::{F, K, R, X};

/// u ∈ [−1, 1) from the high 53 bits of `w` (bits 11-63: none of the layer
/// index's bits 0-7).
#[inline(always)]
pub(crate) fn signed_unit(w: u64) -> f64 {
    (w >> 11) as f64 * (1.0 / (1u64 << 52) as f64) - 1.0
}

/// A uniform in (0, 1] from the high 53 bits (never zero, so `ln` is finite).
#[inline(always)]
fn open_unit(w: u64) -> f64 {
    ((w >> 11) + 1) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// A uniform in [0, 1) from the high 53 bits.
#[inline(always)]
fn unit(w: u64) -> f64 {
    (w >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// x_i, the outer edge of layer i (`i` < 256).
#[inline(always)]
pub(crate) fn layer_edge(i: usize) -> f64 {
    X[i & 0xff]
}

/// x_{i+1}/x_i: draws of layer i with |u| below it are accepted at once.
#[inline(always)]
pub(crate) fn safe_ratio(i: usize) -> f64 {
    K[i & 0xff]
}

/// The fast path: the normal of word `w` when its point lies inside its
/// layer's safe rectangle (98.5 % of words), else `None`.
#[inline(always)]
pub fn fast(w: u64) -> Option<f64> {
    let i = (w & 0xff) as usize;
    let u = signed_unit(w);
    (u.abs() < K[i]).then(|| u * X[i])
}

/// The normal of word `w` by the whole method, drawing the further words
/// that a wedge test, the tail or a rejection need from `more`.
pub fn normal_from(mut w: u64, more: &mut impl FnMut() -> u64) -> f64 {
    loop {
        let i = (w & 0xff) as usize;
        let u = signed_unit(w);
        let x = u * X[i];
        if u.abs() < K[i] {
            return x;
        }
        if i == 0 {
            // The tail beyond R (Marsaglia 1964): x = R + e/R with e
            // exponential, accepted with probability exp(−e²/(2R²)).
            loop {
                let e = -open_unit(more()).ln() / R;
                let y = -open_unit(more()).ln();
                if 2.0 * y > e * e {
                    return if u < 0.0 { -(R + e) } else { R + e };
                }
            }
        }
        // The wedge of layer i between x_{i+1} and x_i: a uniform height in
        // [f(x_i), f(x_{i+1})] under the curve accepts.
        if F[i + 1] + (F[i] - F[i + 1]) * unit(more()) < (-0.5 * x * x).exp() {
            return x;
        }
        w = more();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ziggurat_tables::V;

    fn f(x: f64) -> f64 {
        (-0.5 * x * x).exp()
    }

    #[test]
    fn the_tables_are_the_equal_area_layers() {
        // Recomputed in f64 from R and V by the layers' recursion.
        let mut x = [0.0f64; 257];
        x[0] = V / f(R);
        x[1] = R;
        for i in 1..255 {
            x[i + 1] = (-2.0 * (V / x[i] + f(x[i])).ln()).sqrt();
        }
        for i in 0..257 {
            assert!(
                (x[i] - X[i]).abs() <= 1e-12 * X[i],
                "x_{i}: {} against the table's {}",
                x[i],
                X[i]
            );
            assert!((F[i] - f(X[i])).abs() <= 1e-15, "f_{i}");
        }
        // The top layer closes at the peak: V = x_255 (1 − f(x_255)).
        assert!((X[255] * (1.0 - F[255]) - V).abs() < 1e-14);
        // Every layer i ≥ 1 has the area V, and the base strip with the
        // tail too: V = R f(R) + √(π/2) erfc(R/√2) (erfc by its continued
        // fraction at R = 3.65: 30 terms converge to 1e-16).
        for i in 1..255 {
            assert!((X[i] * (F[i + 1] - F[i]) - V).abs() < 1e-14, "layer {i}");
        }
        let tail = {
            // ∫_R^∞ exp(−t²/2) dt = f(R) / (R + 1/(R + 2/(R + 3/(R + …)))).
            let mut c = R;
            for k in (1..60).rev() {
                c = R + k as f64 / c;
            }
            f(R) / c
        };
        assert!((R * f(R) + tail - V).abs() < 1e-15, "base strip");
        assert_eq!(X[256], 0.0);
        for i in 0..256 {
            assert!((K[i] - X[i + 1] / X[i]).abs() < 1e-15);
        }
    }

    /// Words from a SplitMix64 sequence (independent of the Philox
    /// streams, to test the method on its own).
    fn words(seed: u64) -> impl FnMut() -> u64 {
        let mut s = seed;
        move || {
            s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
            crate::rng::mix64(s)
        }
    }

    #[test]
    fn the_draws_have_the_normal_distribution() {
        // 2e6 draws binned on 0.25-wide bins over [−5, 5] and two tails:
        // chi-square against the exact bin probabilities (erf by its
        // series), and the moments against 0, 1, 0, 3.
        let n = 2_000_000usize;
        let mut next = words(17);
        let mut bins = vec![0u64; 42];
        let (mut s1, mut s2, mut s3, mut s4) = (0.0, 0.0, 0.0, 0.0);
        let mut beyond_r = 0u64;
        for _ in 0..n {
            let w = next();
            let z = match fast(w) {
                Some(x) => x,
                None => normal_from(w, &mut next),
            };
            s1 += z;
            s2 += z * z;
            s3 += z * z * z;
            s4 += z * z * z * z;
            if z.abs() > R {
                beyond_r += 1;
            }
            let b = if z < -5.0 {
                0
            } else if z >= 5.0 {
                41
            } else {
                1 + ((z + 5.0) / 0.25) as usize
            };
            bins[b.min(41)] += 1;
        }
        let nf = n as f64;
        assert!((s1 / nf).abs() < 5.0 / nf.sqrt());
        assert!((s2 / nf - 1.0).abs() < 5.0 * (2.0 / nf).sqrt());
        assert!((s3 / nf).abs() < 5.0 * (15.0 / nf).sqrt());
        assert!((s4 / nf - 3.0).abs() < 5.0 * (96.0 / nf).sqrt());
        // Φ: the series of the upper tail Q below |x| = 2, its continued
        // fraction beyond (both to about 1e-15 there).
        let phi = |x: f64| -> f64 {
            let t = x.abs();
            let q = if t < 2.0 {
                // Q(t) = 1/2 − (1/√(2π)) Σ (−1)^k t^(2k+1) / (2^k k! (2k+1)).
                let mut term = t;
                let mut sum = t;
                for k in 1..60 {
                    term *= -t * t / (2.0 * k as f64);
                    sum += term / (2 * k + 1) as f64;
                }
                0.5 - sum / (2.0 * std::f64::consts::PI).sqrt()
            } else {
                let mut c = t;
                for k in (1..80).rev() {
                    c = t + k as f64 / c;
                }
                (-0.5 * t * t).exp() / (2.0 * std::f64::consts::PI).sqrt() / c
            };
            if x >= 0.0 { 1.0 - q } else { q }
        };
        let mut chi2 = 0.0;
        let mut dof = 0;
        for (b, &count) in bins.iter().enumerate() {
            let (lo, hi) = match b {
                0 => (f64::NEG_INFINITY, -5.0),
                41 => (5.0, f64::INFINITY),
                _ => (-5.0 + 0.25 * (b - 1) as f64, -5.0 + 0.25 * b as f64),
            };
            let p = phi(hi) - phi(lo);
            let e = p * nf;
            if e > 20.0 {
                chi2 += (count as f64 - e).powi(2) / e;
                dof += 1;
            }
        }
        // 36 well-filled bins: the 99.99 % point of chi-square(35) is about 75.
        assert!(dof >= 34, "{dof} bins");
        assert!(chi2 < 75.0, "chi-square {chi2:.1} on {dof} bins");
        // The tail beyond R: 2 Q(R) = 2.58e-4 of the draws, within 5 sigma.
        let p_tail = 2.0 * (1.0 - phi(R));
        let e = p_tail * nf;
        assert!(
            (beyond_r as f64 - e).abs() < 5.0 * e.sqrt(),
            "{beyond_r} beyond R, expected {e:.0}"
        );
    }

    #[test]
    fn the_fast_path_takes_nearly_every_word() {
        // The safe rectangles hold 1 − (wedges + tail)/area of the 256
        // layers: about 98.5 % of the words.
        let mut next = words(3);
        let n = 1_000_000;
        let fast_ones = (0..n).filter(|_| fast(next()).is_some()).count();
        let share = fast_ones as f64 / n as f64;
        let expected: f64 = (0..256).map(|i| K[i]).sum::<f64>() / 256.0;
        assert!((share - expected).abs() < 5.0 * (expected * (1.0 - expected) / n as f64).sqrt());
        assert!(share > 0.98, "{share}");
    }
}
