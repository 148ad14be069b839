//! The tracers' hard cases: each stays finite and right, or is reported as the
//! numerical failure it is. Each case says what would break without the method.

use ductmix_core::rng::{CounterRng, StreamKind};
use ductmix_turbulence::model::{Integrator, ModelParams, TracerPool, step_exact};
use ductmix_turbulence::stats::{TracerRunConfig, run_tracers};

fn dimensionless(r_lambda: f64) -> ModelParams {
    let c0 = 7.0;
    let eps = 2.0 / c0;
    ModelParams {
        sigma_u: 1.0,
        mean_dissipation: eps,
        viscosity: 15.0 / (eps * r_lambda * r_lambda),
        c0,
        a0: 3.3,
        chi_variance: -0.354 + 0.289 * r_lambda.ln(),
        frozen_epsilon: false,
    }
}

/// h = 10 t_η(⟨ε⟩) at Rλ = 1000: Euler would diverge at once (h > 2 t_η);
/// the exact update is unconditionally stable and the stationary statistics
/// hold within 3 %, because the product density is invariant for any h.
#[test]
fn exact_integrator_at_ten_t_eta_is_stationary() {
    let m = dimensionless(1000.0);
    let c = TracerRunConfig {
        dimension: 3,
        tracers: 100_000,
        duration: 1.0,
        step: 10.0 * m.t_eta_mean(),
        integrator: Integrator::Exact,
        seed: 3,
        model: m,
    };
    let s = run_tracers(&c);
    assert_eq!(s.nonfinite_count, 0);
    assert!(s.failure.is_none());
    assert!(
        (s.velocity_variance_ratio - 1.0).abs() < 0.03,
        "var u {}",
        s.velocity_variance_ratio
    );
    assert!((s.chi_variance / s.chi_variance_expected - 1.0).abs() < 0.03);
    assert!(
        (s.acceleration_variance_ratio - 1.0).abs() < 0.05,
        "⟨a²⟩ {}",
        s.acceleration_variance_ratio
    );
    for b in &s.conditional {
        assert!(
            (b.acceleration_variance_ratio - 1.0).abs() < 0.03,
            "bin [{}, {}): {}",
            b.z_low,
            b.z_high,
            b.acceleration_variance_ratio
        );
    }
}

/// χ at +6 standard deviations: t_η(χ) is e^{-3s} ≈ 0.02 of its mean, so a
/// step of 0.2 t_η(⟨ε⟩) is 10 t_η(χ): the exact update must decay, not explode.
#[test]
fn chi_at_six_sigma_stays_finite() {
    let m = dimensionless(1000.0);
    let h = 0.2 * m.t_eta_mean();
    let mut chi = m.chi_mean() + 6.0 * m.s2().sqrt();
    let mut u = [1.0, -2.0, 0.5];
    let mut a = [3.0, -3.0, 1.0];
    let mut rng = CounterRng::new(1, StreamKind::Test, 0);
    for _ in 0..2000 {
        step_exact::<3>(&m, h, &mut chi, &mut u, &mut a, &mut rng).unwrap();
        assert!(
            u.iter()
                .chain(a.iter())
                .all(|x| x.is_finite() && x.abs() < 10.0),
            "u {u:?} A {a:?} χ {chi}"
        );
    }
}

/// T_L = t_η exactly: the eigenvalues coincide and the textbook formula
/// (e^{λ1 h} − e^{λ2 h})/(λ1 − λ2) is 0/0; the expm1 form stays finite and
/// keeps the stationary variances.
#[test]
fn degenerate_time_scales_stay_stationary() {
    let mut m = dimensionless(100.0);
    m.frozen_epsilon = true;
    // Choose ν so that T_L = t_η at ⟨ε⟩: 4 a0 Rλ/(C0²√15) = 1.
    let rl = 7.0 * 7.0 * 15f64.sqrt() / (4.0 * 3.3);
    m.viscosity = 15.0 / (m.mean_dissipation * rl * rl);
    assert!((m.t_l_mean() / m.t_eta_mean() - 1.0).abs() < 1e-12);
    let mut pool = TracerPool::<3>::new(m, Integrator::Exact, 0.1, 50_000, 9);
    for _ in 0..50 {
        pool.advance().unwrap();
    }
    let n = pool.u.len() as f64;
    let vu = pool.u.iter().map(|x| x * x).sum::<f64>() / n;
    let va = pool.a_norm.iter().map(|x| x * x).sum::<f64>() / n;
    assert!(
        (vu - 1.0).abs() < 0.02 && (va - 1.0).abs() < 0.02,
        "var u {vu}, var A {va}"
    );
}

/// Euler–Maruyama with 2e5 tracers over 0.5 T_L at Rλ = 1000 and h = 0.5 t_η
/// diverges in the high-ε tails (turbulence.md §2.3: 349 of 2e5 non-finite);
/// it must be detected and reported with the tracer, the step and the advice.
#[test]
fn euler_divergence_is_reported_not_returned() {
    let m = dimensionless(1000.0);
    let c = TracerRunConfig {
        dimension: 3,
        tracers: 200_000,
        duration: 0.5,
        step: 0.5 * m.t_eta_mean(),
        integrator: Integrator::EulerIto,
        seed: 5,
        model: m,
    };
    let s = run_tracers(&c);
    let f = s
        .failure
        .expect("Euler at h = 0.5 t_η must be detected as diverging");
    assert!(f.entity.starts_with("tracer "), "{f}");
    assert!(f.step > 0 && f.cause.contains("exact"), "{f}");
}
