//! The PDE measured with the particles' yardstick: the D fitted (by the
//! analysis code, eq. 31) on the PDE's own output returns the D it was given.

use ductmix::analysis::SliceGeometry;
use ductmix::pde::CrossSection;
use ductmix::pde::Marching;
use ductmix::pde::yardstick::{mixing_1d, mixing_2d};

#[test]
fn fitted_d_on_pde_output_returns_its_d() {
    // The paper's 2D box: Lx = 0.025, Ly = 0.002 m, ⟨u_s⟩ = 4.26 m/s, and a D
    // that spreads the front over a few boxes without reaching the walls.
    let (lx, ly, u, d) = (0.025, 0.002, 4.26, 2e-5);
    let geometry = SliceGeometry {
        positions: (0..10).map(|i| (i as f64 + 0.5) * lx / 10.0).collect(),
        width: lx / 20.0,
        ly,
        boxes: 40,
        lz: 1.0,
        boxes_z: 1,
    };
    let m = Marching {
        dx: lx / 2000.0,
        start_steps: 4,
    };
    let r = mixing_1d(&geometry, 800, u, d, m);
    let mid = &r.slices[5];
    assert!(
        (mid.dispersion.coefficient / d - 1.0).abs() < 0.01,
        "1D: fitted D {} vs {d}",
        mid.dispersion.coefficient
    );
    assert!(r.mixing_slope > 0.0 && r.mixing_fit_r2 > 0.9);
    let grid = CrossSection::uniform(ly, 200, 3e-4, 3);
    let n = grid.cells();
    let r2 = mixing_2d(&geometry, grid, vec![u; n], vec![d; n], u, m).unwrap();
    let d2 = r2.slices[5].dispersion.coefficient;
    assert!((d2 / d - 1.0).abs() < 0.01, "2D: fitted D {d2} vs {d}");
    // Same yardstick, same answer: Λ from 1D and 2D agree.
    for (a, b) in r.slices.iter().zip(&r2.slices) {
        assert!(
            (a.lambda - b.lambda).abs() < 0.02 * a.lambda.max(1.0),
            "Λ {} vs {}",
            a.lambda,
            b.lambda
        );
    }
}
