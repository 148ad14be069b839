//! Validation of the duct mean-flow solver against docs/meanflow.md §3-4: the
//! exact laminar series, the smooth-duct correlations, OpenFOAM's
//! Launder–Sharma k-ε on the same grid, the log law, and robustness.

use ductmix_flow::correlations::{blasius, colebrook, jones, laminar_f_re, petukhov};
use ductmix_flow::solver::K_FLOOR;
use ductmix_flow::*;

const W: f64 = 0.2;
const H: f64 = 0.358;
const NU: f64 = 1.64e-5;

fn duct(u: f64) -> Duct {
    Duct {
        width: W,
        height: H,
        viscosity: NU,
        bulk_velocity: u,
    }
}

fn grid(ny: usize, nz: usize, first: f64) -> GridSpec {
    GridSpec {
        cells_y: ny,
        cells_z: nz,
        first_cell: first,
    }
}

fn ke() -> FlowModel {
    FlowModel::KEpsilon(LaunderSharma::default())
}

fn run(u: f64, g: GridSpec, m: FlowModel) -> FlowSolution {
    let s = solve(&duct(u), &g, &m, &Controls::default()).unwrap_or_else(|e| panic!("{e}"));
    // Every converged solution: the target bulk velocity and the global
    // force balance G A = ∮ τ_w ds to round-off.
    assert!(
        (s.bulk_velocity() - u).abs() < 1e-12 * u,
        "{}",
        s.bulk_velocity()
    );
    assert!(
        s.force_balance_error() < 1e-11,
        "balance {:e}",
        s.force_balance_error()
    );
    s
}

#[test]
fn laminar_friction_matches_the_exact_series_at_second_order() {
    let exact = laminar_f_re(W / H);
    assert!((exact - 60.753).abs() < 2e-3);
    let re = duct(0.01).reynolds();
    let mut errs = Vec::new();
    for (ny, nz) in [(12, 22), (25, 45), (50, 90)] {
        let s = run(0.01, grid(ny, nz, 1.0), FlowModel::Laminar);
        errs.push((s.friction_factor() * re - exact).abs() / exact);
        assert!(s.residual < 1e-10);
        if ny == 50 {
            // u_max/u_b = 2.0211 from the series (the corner cell of the
            // quarter is half a cell from the centre: O(h²) as well).
            assert!(
                (s.centreline_to_bulk() - 2.0211).abs() < 2e-3,
                "{}",
                s.centreline_to_bulk()
            );
        }
    }
    for w in errs.windows(2) {
        let order = (w[0] / w[1]).ln()
            / (25.0f64 / 12.0)
                .ln()
                .max((45.0f64 / 22.0).ln())
                .min(2f64.ln());
        assert!(
            (1.7..2.3).contains(&order),
            "order {order}, errors {errs:?}"
        );
    }
    assert!(errs[2] < 5e-4, "{errs:?}");
    // Square duct, and the parallel-plate limit.
    let sq = Duct {
        width: 0.1,
        height: 0.1,
        ..duct(0.01)
    };
    let s = solve(
        &sq,
        &grid(40, 40, 1.0),
        &FlowModel::Laminar,
        &Controls::default(),
    )
    .unwrap();
    let fre = s.friction_factor() * sq.reynolds();
    assert!((fre - 56.908).abs() / 56.908 < 1e-3, "square fRe {fre}");
    let plates = Duct {
        width: 0.01,
        height: 1.0,
        ..duct(0.01)
    };
    let s = solve(
        &plates,
        &grid(20, 200, 1.0),
        &FlowModel::Laminar,
        &Controls::default(),
    )
    .unwrap();
    let fre = s.friction_factor() * plates.reynolds();
    let exact = laminar_f_re(0.01);
    assert!(
        (fre - exact).abs() / exact < 2e-3 && exact > 90.0,
        "plates fRe {fre} vs {exact}"
    );
}

#[test]
fn every_turbulent_model_reduces_to_laminar_at_a_hundredth_of_a_metre_per_second() {
    let g = grid(20, 30, 6e-5);
    let lam = run(0.01, g, FlowModel::Laminar).friction_factor();
    for m in [FlowModel::MixingLength(MixingLength::default()), ke()] {
        let f = run(0.01, g, m).friction_factor();
        assert!(
            (f / lam - 1.0).abs() < 0.02,
            "{}: f {f} vs laminar {lam}",
            m.name()
        );
    }
    // Without the laminar switch the mixing length misses it (docs/meanflow.md §2).
    let no_switch = FlowModel::MixingLength(MixingLength {
        laminar_below: 0.0,
        ..MixingLength::default()
    });
    let f = run(0.01, g, no_switch).friction_factor();
    assert!(
        f / lam - 1.0 > 0.02,
        "uncorrected mixing length {f} vs {lam}"
    );
}

#[test]
fn mixing_length_friction_is_within_five_percent_of_the_correlations() {
    for u in [1.0, 4.26] {
        let s = run(
            u,
            grid(50, 90, 2e-4),
            FlowModel::MixingLength(MixingLength::default()),
        );
        let re = duct(u).reynolds();
        let f = s.friction_factor();
        for (name, c) in [
            ("Blasius", blasius(re)),
            ("Petukhov", petukhov(re)),
            ("Colebrook", colebrook(re)),
            ("Jones", jones(re, W / H)),
        ] {
            println!(
                "U {u}: mixing length f {f:.5}, {name} {c:.5} ({:+.1} %)",
                100.0 * (f / c - 1.0)
            );
            assert!((f / c - 1.0).abs() < 0.05, "U {u}: f {f} vs {name} {c}");
        }
    }
}

/// OpenFOAM v1912 LaunderSharmaKE on 100 × 160 cells, first cell 0.06 mm
/// (docs/meanflow.md §4): f = 0.01844 at 4.26 m/s and 0.02450 at 1.0 m/s, u_c/u_b
/// 1.215 and 1.269. The quarter grid here is 50 × 80 with the same first cell.
#[test]
fn launder_sharma_matches_openfoam_on_the_same_grid() {
    for (u, f_of, uc_of) in [(4.26, 0.01844, 1.215), (1.0, 0.02450, 1.269)] {
        let s = run(u, grid(50, 80, 6e-5), ke());
        let f = s.friction_factor();
        let re = duct(u).reynolds();
        println!(
            "U {u}: k-ε f {f:.5}, OpenFOAM {f_of} ({:+.2} %), Colebrook {:.5} ({:+.1} %), u_c/u_b {:.3} (OpenFOAM {uc_of}), y+ {:.2}, {} iterations",
            100.0 * (f / f_of - 1.0),
            colebrook(re),
            100.0 * (f / colebrook(re) - 1.0),
            s.centreline_to_bulk(),
            s.first_cell_y_plus(),
            s.iterations
        );
        assert!(
            (f / f_of - 1.0).abs() < 0.03,
            "U {u}: f {f} vs OpenFOAM {f_of}"
        );
        assert!((s.centreline_to_bulk() / uc_of - 1.0).abs() < 0.02);
        // The model itself sits below the correlations, as OpenFOAM's does.
        assert!(f < colebrook(re));
        assert!(s.first_cell_y_plus() < 1.0);
        assert!(s.residual < 1e-10 && s.pressure_gradient_change < 1e-8);
    }
}

/// The Anderson mixing, the mixing-length starting guess and the reused
/// factors (conjugate gradients preconditioned by an earlier Cholesky factor)
/// change the path of the outer iteration, not its fixed point: f and u agree
/// with the plain relaxed Picard iteration from the uniform guess, a fresh
/// factor every time being the limit of the reuse, to 1e-6, in less than half
/// its outer iterations and a quarter of its factorisations, at both speeds.
#[test]
fn the_accelerated_iteration_converges_to_the_plain_iterations_solution() {
    for u in [4.26, 1.0] {
        let g = grid(30, 50, 6e-5);
        let plain = solve(
            &duct(u),
            &g,
            &ke(),
            &Controls {
                anderson_depth: 0,
                initial_guess: KeGuess::Uniform,
                ..Controls::default()
            },
        )
        .unwrap();
        let fast = run(u, g, ke());
        let df = (fast.friction_factor() / plain.friction_factor() - 1.0).abs();
        // The largest difference relative to the field's largest value.
        let rel = |a: &[f64], b: &[f64]| {
            let max = b.iter().fold(0.0f64, |m, v| m.max(*v));
            a.iter()
                .zip(b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max)
                / max
        };
        let (du, dk) = (rel(&fast.u, &plain.u), rel(&fast.k, &plain.k));
        println!(
            "U {u}: f {:.10} vs {:.10} ({df:.1e}), u {du:.1e}, k {dk:.1e}; iterations {} vs {}, factorisations {} vs {} (+{} CG iterations)",
            fast.friction_factor(),
            plain.friction_factor(),
            fast.iterations,
            plain.iterations,
            fast.factorisations,
            plain.factorisations,
            fast.reused_factor_cg_iterations
        );
        assert!(
            df < 1e-6 && du < 1e-6 && dk < 1e-5,
            "U {u}: {df:e} {du:e} {dk:e}"
        );
        assert!(2 * fast.iterations < plain.iterations);
        assert!(4 * fast.factorisations < plain.factorisations);
    }
}

#[test]
fn the_mid_wall_profile_follows_the_log_law() {
    // u⁺ = ln(y⁺)/0.41 + 5.2 between y⁺ = 30 and y = 0.2 (W/2).
    for m in [ke(), FlowModel::MixingLength(MixingLength::default())] {
        let s = run(4.26, grid(50, 80, 6e-5), m);
        let prof = s.mid_wall_profile();
        // The log layer: y⁺ > 30 and y < 0.2 (W/2), about y⁺ < 250 here.
        let ut = prof[0].0 * NU / s.grid.yc(0);
        let y_outer = 0.2 * 0.5 * W * ut / NU;
        assert!(y_outer > 150.0 && y_outer < 400.0, "{y_outer}");
        let mut n = 0;
        for &(yp, up) in &prof {
            if yp > 30.0 && yp < y_outer {
                let law = yp.ln() / 0.41 + 5.2;
                assert!(
                    (up / law - 1.0).abs() < 0.05,
                    "{}: y+ {yp:.1} u+ {up:.2} vs {law:.2}",
                    m.name()
                );
                n += 1;
            }
        }
        assert!(n >= 5, "{n} points in the log layer");
        // ... and the viscous sublayer u⁺ = y⁺ below y⁺ = 2.
        for &(yp, up) in prof.iter().filter(|p| p.0 < 2.0) {
            assert!((up / yp - 1.0).abs() < 0.05, "y+ {yp} u+ {up}");
        }
    }
}

#[test]
fn k_and_epsilon_stay_positive_on_grids_of_aspect_ratio_ten_thousand() {
    // Re_DH = 6.7e4, first cell 1e-6 m (y⁺ ≈ 0.01) and 1e-5 m.
    for (ny, nz, first) in [(30, 50, 1e-6), (40, 60, 1e-5)] {
        let g = grid(ny, nz, first);
        let ar = g.build(&duct(4.3)).max_aspect_ratio();
        let s = run(4.3, g, ke());
        assert!(ar > 1e3, "aspect ratio {ar}");
        assert!(s.first_cell_y_plus() < 1.0);
        // The floor may hold k only in the corner of the viscous sublayer
        // (both wall distances below y⁺ = 1), where the exact k ∝ (y⁺ z⁺)²
        // is below it; everywhere else k is the solved, positive value.
        let ut = s.friction_velocity();
        let gr = &s.grid;
        for k in 0..gr.nz() {
            for j in 0..gr.ny() {
                if s.k[gr.index(j, k)] <= K_FLOOR {
                    let (yp, zp) = (gr.yc(j) * ut / NU, gr.zc(k) * ut / NU);
                    assert!(yp < 1.0 && zp < 1.0, "k floored at y+ {yp:.3}, z+ {zp:.3}");
                }
            }
        }
        assert!(s.epsilon.iter().all(|&e| e > 0.0 && e.is_finite()));
        assert!(s.k.iter().all(|&k| k > 0.0 && k.is_finite()));
        assert!(s.nu_t.iter().all(|&v| v >= 0.0));
        println!(
            "aspect ratio {ar:.0}: f {:.5}, {} iterations",
            s.friction_factor(),
            s.iterations
        );
    }
}

#[test]
fn k_epsilon_converges_to_the_same_flow_from_poor_initial_guesses() {
    let reference = run(4.26, grid(30, 50, 6e-5), ke()).friction_factor();
    // k 100× too high with ε̃ 100× too low (ν_t 10⁶× too high), and the
    // reverse at 0.1 (ν_t 1000× too low): both fall onto the stable laminar
    // solution of the Launder–Sharma model with the default relaxation and
    // are rescued by the stronger relaxation of the restart schedule.
    for scale in [100.0, 0.1] {
        let ctl = Controls {
            initial_scale: scale,
            ..Controls::default()
        };
        let s = solve(&duct(4.26), &grid(30, 50, 6e-5), &ke(), &ctl).unwrap();
        let f = s.friction_factor();
        assert!(
            (f / reference - 1.0).abs() < 1e-6,
            "scale {scale}: {f} vs {reference}"
        );
        assert!(s.relaxation_attempts >= 1);
    }
    // A guess with ν_t 10⁶× too low cannot be rescued: a clear error.
    let ctl = Controls {
        initial_scale: 0.01,
        ..Controls::default()
    };
    let e = solve(&duct(4.26), &grid(30, 50, 6e-5), &ke(), &ctl).unwrap_err();
    assert!(
        e.to_string().contains("collapsed to the laminar solution"),
        "{e}"
    );
}

#[test]
fn bad_input_is_refused_and_non_convergence_keeps_the_last_iterate() {
    let mut d = duct(1.0);
    d.viscosity = -1.0;
    match solve(&d, &grid(10, 10, 1e-4), &ke(), &Controls::default()) {
        Err(FlowError::Input(m)) => assert!(m.contains("viscosity"), "{m}"),
        other => panic!("{other:?}"),
    }
    let ctl = Controls {
        max_iterations: 5,
        ..Controls::default()
    };
    match solve(&duct(1.0), &grid(10, 10, 1e-4), &ke(), &ctl) {
        Err(e @ FlowError::Numerical { .. }) => {
            let msg = e.to_string();
            assert!(msg.contains("not converged after 5"), "{msg}");
            if let FlowError::Numerical { last, .. } = e {
                assert_eq!(last.iterations, 5);
                assert!(last.u.iter().all(|v| v.is_finite()));
            }
        }
        other => panic!("{other:?}"),
    }
}
