//! The PDE solvers against analytic solutions (eq. 30 and the Fourier series
//! with walls), their order of accuracy, the discrete maximum principle at
//! Péclet 1e8, conservation, and the 2D solver's reduction to the 1D one.

use ductmix_pde::{CrossSection, Marching, Solver1d, Solver2d};
use statrs::function::erf::erf;

/// 5-point Gauss–Legendre average of f over [a, b].
fn cell_average(a: f64, b: f64, f: impl Fn(f64) -> f64) -> f64 {
    let nodes = [
        0.0,
        0.538469310105683,
        -0.538469310105683,
        0.906179845938664,
        -0.906179845938664,
    ];
    let w = [
        0.568888888888889,
        0.478628670499366,
        0.478628670499366,
        0.236926885056189,
        0.236926885056189,
    ];
    let (m, h) = (0.5 * (a + b), 0.5 * (b - a));
    (0..5).map(|i| w[i] * f(m + h * nodes[i])).sum::<f64>() * 0.5
}

/// Eq. 30: ρ = ½(1 − erf((y − L/2)/(2√(D x/u)))), no walls.
fn erf_solution(y: f64, x: f64, d_over_u: f64) -> f64 {
    0.5 * (1.0 - erf((y - 0.5) / (2.0 * (d_over_u * x).sqrt())))
}

fn max_error(s: &Solver1d, exact: impl Fn(f64) -> f64) -> f64 {
    let dy = s.dy();
    s.rho
        .iter()
        .enumerate()
        .map(|(i, r)| (r - cell_average(i as f64 * dy, (i + 1) as f64 * dy, &exact)).abs())
        .fold(0.0, f64::max)
}

const D_OVER_U: f64 = 1.25e-3; // spreading σ = √(2 D x/u) = 0.05 at x = 1: the walls (0.5 away) do not matter

/// Second order in Δy: against the exact cell averages of eq. 30, with a
/// step so fine that the x error is negligible.
#[test]
fn erf_solution_second_order_in_dy() {
    let errs: Vec<f64> = [50, 100, 200]
        .iter()
        .map(|&n| {
            let mut s = Solver1d::new(
                1.0,
                n,
                1.0,
                D_OVER_U,
                Marching {
                    dx: 2e-4,
                    start_steps: 4,
                },
            );
            s.march_to(1.0);
            max_error(&s, |y| erf_solution(y, 1.0, D_OVER_U))
        })
        .collect();
    for w in errs.windows(2) {
        let order = (w[0] / w[1]).log2();
        assert!((order - 2.0).abs() < 0.25, "Δy order {order} ({errs:?})");
    }
    assert!(errs[2] < 5e-4, "{errs:?}");
}

/// Second order in Δx after the Rannacher start: the x error against a
/// solution on the same grid with a 64× finer step.
#[test]
fn second_order_in_dx_after_the_start() {
    let n = 400;
    let mut fine = Solver1d::new(
        1.0,
        n,
        1.0,
        D_OVER_U,
        Marching {
            dx: 0.1 / 64.0,
            start_steps: 4,
        },
    );
    fine.march_to(1.0);
    let errs: Vec<f64> = [0.1, 0.05, 0.025]
        .iter()
        .map(|&dx| {
            let mut s = Solver1d::new(1.0, n, 1.0, D_OVER_U, Marching { dx, start_steps: 4 });
            s.march_to(1.0);
            s.rho
                .iter()
                .zip(&fine.rho)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max)
        })
        .collect();
    for w in errs.windows(2) {
        let order = (w[0] / w[1]).log2();
        assert!((order - 2.0).abs() < 0.3, "Δx order {order} ({errs:?})");
    }
}

/// With walls: the cosine series ρ = ½ + Σ (2/(nπ)) sin(nπ/2) cos(nπy/L) e^{−(nπ/L)² D x/u}.
#[test]
fn wall_bounded_solution_matches_fourier_series() {
    let d_over_u = 0.02;
    let x = 1.0;
    let series = |y: f64| {
        let mut s = 0.5;
        for n in 1..400 {
            let k = n as f64 * std::f64::consts::PI;
            s += 2.0 / k * (0.5 * k).sin() * (k * y).cos() * (-k * k * d_over_u * x).exp();
        }
        s
    };
    let mut s = Solver1d::new(
        1.0,
        400,
        1.0,
        d_over_u,
        Marching {
            dx: 1e-3,
            start_steps: 4,
        },
    );
    s.march_to(x);
    let e = max_error(&s, series);
    assert!(e < 1e-5, "max error {e}");
}

/// Péclet u L/D = 1e8 from the Heaviside start: 0 ≤ ρ ≤ 1 with no overshoot,
/// and the front stays sharp.
#[test]
fn maximum_principle_at_peclet_1e8() {
    let mut s = Solver1d::new(
        1.0,
        200,
        1.0,
        1e-8,
        Marching {
            dx: 0.01,
            start_steps: 4,
        },
    );
    s.march_to(1.0);
    for (i, r) in s.rho.iter().enumerate() {
        assert!((0.0..=1.0).contains(r), "cell {i}: ρ = {r:e}");
    }
    assert!(s.rho[98] > 0.999 && s.rho[101] < 0.001);
    // The same in 2D.
    let g = CrossSection::uniform(1.0, 100, 0.5, 4);
    let n = g.cells();
    let mut s2 = Solver2d::heaviside(
        g,
        vec![1.0; n],
        vec![1e-8; n],
        Marching {
            dx: 0.01,
            start_steps: 4,
        },
    )
    .unwrap();
    s2.march_to(1.0).unwrap();
    // Round-off of the sparse solves only (1e-12), no overshoot.
    assert!(s2.rho.iter().all(|r| *r >= -1e-12 && *r <= 1.0 + 1e-12));
}

/// ∫ ρ dy is conserved to round-off: the fluxes cancel in pairs.
#[test]
fn conservation_to_round_off() {
    let mut s = Solver1d::new(
        2e-3,
        300,
        4.26,
        0.3,
        Marching {
            dx: 1e-5,
            start_steps: 4,
        },
    );
    let m0 = s.integral();
    s.march_to(0.025);
    // Round-off: at most ε per cell and step (300 cells × 2500 steps × 1.1e-16 = 8e-11).
    assert!(
        (s.integral() - m0).abs() < 8e-11 * m0,
        "{} vs {m0}",
        s.integral()
    );
    let g = CrossSection::uniform(2e-3, 40, 1e-3, 20);
    let n = g.cells();
    let u: Vec<f64> = (0..n).map(|p| 1.0 + 0.1 * (p % 7) as f64).collect();
    let d: Vec<f64> = (0..n).map(|p| 1e-4 * (1.0 + (p % 5) as f64)).collect();
    let mut s2 = Solver2d::heaviside(
        g,
        u,
        d,
        Marching {
            dx: 1e-4,
            start_steps: 4,
        },
    )
    .unwrap();
    // With non-uniform u the conserved amount is ∫ u ρ dA.
    let flux = |s: &Solver2d| {
        s.rho
            .iter()
            .enumerate()
            .map(|(p, r)| r * s.velocity[p] * s.grid.area(p % s.grid.ny(), p / s.grid.ny()))
            .sum::<f64>()
    };
    let f0 = flux(&s2);
    s2.march_to(0.01).unwrap();
    assert!((flux(&s2) - f0).abs() < 1e-12 * f0, "{} vs {f0}", flux(&s2));
}

/// Uniform u and D: the cross-section solver gives the 1D profile in every z column.
#[test]
fn two_d_reduces_to_one_d() {
    let (ly, ny, u, d) = (1.0, 80, 2.0, 3e-3);
    let m = Marching {
        dx: 0.01,
        start_steps: 4,
    };
    let mut s1 = Solver1d::new(ly, ny, u, d, m);
    s1.march_to(0.5);
    let g = CrossSection::uniform(ly, ny, 0.3, 6);
    let n = g.cells();
    let mut s2 = Solver2d::heaviside(g, vec![u; n], vec![d; n], m).unwrap();
    s2.march_to(0.5).unwrap();
    for k in 0..6 {
        for j in 0..ny {
            let a = s2.rho[s2.grid.index(j, k)];
            assert!(
                (a - s1.rho[j]).abs() < 1e-10,
                "({j}, {k}): {a} vs {}",
                s1.rho[j]
            );
        }
    }
    assert_eq!(
        s2.factorisations, 2,
        "one factorisation per step size and θ"
    );
}

/// The alternating-direction solver: the same finite volumes as the Cholesky
/// one, so with variable u and D it agrees with it to the splitting error
/// (second order in Δx: the difference falls 4× when Δx halves); it
/// conserves ∫ u ρ dA to round-off, keeps 0 ≤ ρ ≤ 1 at Péclet 1e8, and with
/// a field uniform in z it is the 1D Crank–Nicolson solution.
#[test]
fn adi_matches_the_cholesky_solver_and_keeps_its_invariants() {
    use ductmix_pde::SolverAdi;
    let g = CrossSection::uniform(2e-3, 40, 1e-3, 20);
    let n = g.cells();
    let u: Vec<f64> = (0..n)
        .map(|p| 1.0 + 0.5 * ((p % 40) as f64 / 40.0) + 0.2 * ((p / 40) as f64 / 20.0))
        .collect();
    let d: Vec<f64> = (0..n)
        .map(|p| 1e-4 * (1.0 + ((p * 7) % 5) as f64))
        .collect();
    let diff = |dx: f64| {
        let m = Marching { dx, start_steps: 4 };
        let mut a = SolverAdi::heaviside(g.clone(), u.clone(), d.clone(), m).unwrap();
        let mut c = Solver2d::heaviside(g.clone(), u.clone(), d.clone(), m).unwrap();
        a.march_to(0.004).unwrap();
        c.march_to(0.004).unwrap();
        a.rho
            .iter()
            .zip(&c.rho)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    };
    let (e1, e2) = (diff(1e-4), diff(5e-5));
    assert!(e1 < 5e-3, "ADI vs Cholesky {e1}");
    assert!(
        e1 / e2 > 3.0,
        "splitting error not second order: {e1} then {e2}"
    );
    // Conservation of the flux-weighted amount.
    let m = Marching {
        dx: 1e-4,
        start_steps: 4,
    };
    let mut a = SolverAdi::heaviside(g.clone(), u.clone(), d.clone(), m).unwrap();
    let f0 = a.flux();
    a.march_to(0.01).unwrap();
    assert!((a.flux() - f0).abs() < 1e-12 * f0);
    // Péclet 1e8 from the Heaviside start.
    let mut p = SolverAdi::heaviside(
        g.clone(),
        vec![4.26; n],
        vec![4.26 * 2e-3 / 1e8; n],
        Marching {
            dx: 2.5e-5,
            start_steps: 4,
        },
    )
    .unwrap();
    for i in 1..=20 {
        p.march_to(i as f64 * 2.5e-4).unwrap();
        assert!(
            p.rho.iter().all(|r| (-1e-12..=1.0 + 1e-12).contains(r)),
            "overshoot at {i}"
        );
    }
    // Uniform u and D: the 1D solution in every z column.
    let mm = Marching {
        dx: 0.01,
        start_steps: 4,
    };
    let mut s1 = Solver1d::new(1.0, 80, 2.0, 3e-3, mm);
    s1.march_to(0.5);
    let g2 = CrossSection::uniform(1.0, 80, 0.3, 6);
    let mut s2 = SolverAdi::heaviside(
        g2.clone(),
        vec![2.0; g2.cells()],
        vec![3e-3; g2.cells()],
        mm,
    )
    .unwrap();
    s2.march_to(0.5).unwrap();
    for k in 0..6 {
        for j in 0..80 {
            assert!((s2.rho[g2.index(j, k)] - s1.rho[j]).abs() < 1e-10);
        }
    }
}
