//! Eq. 29 in the paper's 2D box: the Heaviside inflow spread by D, measured
//! with the particles' yardstick (Λ(x) and the fitted D on the same slices).
//! Run: cargo run --release --example pde_solve

use ductmix::analysis::SliceGeometry;
use ductmix::pde::Marching;
use ductmix::pde::yardstick::mixing_1d;

fn main() {
    let (lx, ly, u) = (0.025, 0.002, 4.26);
    let geometry = SliceGeometry {
        positions: (0..20).map(|i| (i as f64 + 0.5) * lx / 20.0).collect(),
        width: lx / 40.0,
        ly,
        boxes: 20,
        lz: 1.0,
        boxes_z: 1,
    };
    for d in [1e-6, 1e-5, 1e-4] {
        let r = mixing_1d(
            &geometry,
            400,
            u,
            d,
            Marching {
                dx: lx / 4000.0,
                start_steps: 4,
            },
        );
        println!(
            "D = {d:.0e} m²/s: dΛ/dx = {:.1} 1/m (R² {:.3}), x_90 = {:.4} m, fitted D at x = {:.4} m: {:.3e} m²/s",
            r.mixing_slope,
            r.mixing_fit_r2,
            r.mixing_length_90,
            r.slices[10].x,
            r.slices[10].dispersion.coefficient
        );
    }
}
