use ductmix_flow::*;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let model = args[1].as_str();
    let ub: f64 = args[2].parse().unwrap();
    let ny: usize = args[3].parse().unwrap();
    let nz: usize = args[4].parse().unwrap();
    let first: f64 = args[5].parse().unwrap();
    let duct = Duct {
        width: 0.2,
        height: 0.358,
        viscosity: 1.64e-5,
        bulk_velocity: ub,
    };
    let m = match model {
        "lam" => FlowModel::Laminar,
        "ml" => FlowModel::MixingLength(MixingLength::default()),
        _ => FlowModel::KEpsilon(LaunderSharma::default()),
    };
    let mut ctl = Controls::default();
    if let Some(s) = args.get(6) {
        ctl.initial_scale = s.parse().unwrap();
    }
    if let Some(s) = args.get(7) {
        ctl.relax_turbulence = s.parse().unwrap();
    }
    if let Some(s) = args.get(8) {
        ctl.relax_viscosity = s.parse().unwrap();
    }
    let t = std::time::Instant::now();
    match solve(
        &duct,
        &GridSpec {
            cells_y: ny,
            cells_z: nz,
            first_cell: first,
        },
        &m,
        &ctl,
    ) {
        Ok(s) => {
            let re = duct.reynolds();
            let fl: Vec<usize> = (0..s.k.len())
                .filter(|&p| s.k[p] <= ductmix_flow::solver::K_FLOOR)
                .collect();
            println!(
                "floored {:?}",
                fl.iter().map(|p| (p % ny, p / ny)).collect::<Vec<_>>()
            );
            println!(
                "Re {re:.0} f {:.5} fRe {:.3} G {:.4e} uc/ub {:.4} y+ {:.3} it {} res {:.2e} bal {:.2e} t {:.2}s col {:.5} fact {}",
                s.friction_factor(),
                s.friction_factor() * re,
                s.pressure_gradient,
                s.centreline_to_bulk(),
                s.first_cell_y_plus(),
                s.iterations,
                s.residual,
                s.force_balance_error(),
                t.elapsed().as_secs_f64(),
                correlations::colebrook(re),
                s.factorisations
            );
            for (i, h) in s.history.iter().enumerate() {
                if i % 200 == 0 {
                    println!("  {:?}", h);
                }
            }
            for (yp, up) in s.mid_wall_profile().iter().step_by(4) {
                println!(
                    "   y+ {yp:.2} u+ {up:.3} loglaw {:.3}",
                    yp.ln() / 0.41 + 5.0
                );
            }
        }
        Err(e) => println!("error {e}"),
    }
}
