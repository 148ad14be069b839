//! `ductmix pde SCENE --out DIR`, and the PDE run alongside `ductmix run`.

use crate::build::slice_geometry;
use crate::control::RunControl;
use crate::error::StudyError;
use crate::outdir::{OutDir, load_resolved};
use ductmix_analysis::MixingResult;
use ductmix_core::output::CsvTable;
use ductmix_figures::FigureSpec;
use ductmix_pde::yardstick::{mixing_1d, mixing_2d_with};
use ductmix_pde::{CrossSection, Marching};
use ductmix_scene::{Pde, Resolved};
use serde_json::json;
use std::path::PathBuf;

#[derive(Debug, Clone)]
pub struct PdeOptions {
    pub scene: PathBuf,
    pub out: PathBuf,
    pub set: Vec<String>,
    pub force: bool,
}

fn solver_of(pde: &Pde) -> ductmix_pde::CrossSectionSolver {
    match pde.solver {
        ductmix_scene::PdeSolver::Cholesky => ductmix_pde::CrossSectionSolver::Cholesky,
        ductmix_scene::PdeSolver::Adi => ductmix_pde::CrossSectionSolver::Adi,
    }
}

/// The diffusivity of a PDE solve.
#[derive(Debug, Clone, Copy)]
pub enum Diffusivity {
    /// A constant D [m²/s] (D_E, a fitted D, or the scene's).
    Constant(f64),
    /// D = ν_t(y,z)/Sc_t from the duct mean flow, with this Sc_t.
    Eddy(f64),
}

/// Solve eq. 29 (or its cross-section form) on the scene's box and measure
/// it on the analysis slices. Without a duct field: uniform u = the inflow
/// velocity, constant D (the 1D solver in y, or the 2D one). With a duct
/// field: u(y,z) and (for `Eddy`) ν_t/Sc_t sampled at the cell centres of
/// the box's part of the cross-section, on the cross-section solver (one
/// z cell for a 2D scene, whose box is a plane of the duct).
pub fn solve(
    r: &Resolved,
    pde: &Pde,
    d: Diffusivity,
    duct: Option<&ductmix_flow::DuctField>,
    ctl: &RunControl,
) -> Result<MixingResult, StudyError> {
    let failed = |e: String| {
        if e == ductmix_pde::STOPPED {
            StudyError::Interrupted("interrupted during the PDE: stopped before it finished".into())
        } else {
            StudyError::Numerical(format!("PDE: {e}"))
        }
    };
    let g = slice_geometry(r);
    let lx = r.scene.domain.length[0];
    let m = Marching {
        dx: lx / pde.steps as f64,
        start_steps: pde.start_steps,
    };
    let u = r.inflow_velocity;
    match (duct, r.duct_flow.as_ref()) {
        (Some(field), Some(df)) => {
            let nz = if r.scene.dimension == 3 {
                pde.cells_z
            } else {
                1
            };
            let grid = CrossSection::uniform(g.ly, pde.cells_y, g.lz, nz);
            let n = grid.cells();
            let mut vel = vec![0.0; n];
            let mut dif = vec![0.0; n];
            let mut flux = 0.0;
            let mut area = 0.0;
            for k in 0..nz {
                for j in 0..grid.ny() {
                    let y = df.box_origin[0] + grid.yc(j);
                    let z = if r.scene.dimension == 3 {
                        df.box_origin[1] + grid.zc(k)
                    } else {
                        df.box_origin[1]
                    };
                    let p = grid.index(j, k);
                    vel[p] = field.velocity(y, z);
                    dif[p] = match d {
                        Diffusivity::Constant(c) => c,
                        Diffusivity::Eddy(sc) => field.eddy_viscosity(y, z) / sc,
                    };
                    flux += vel[p] * grid.area(j, k);
                    area += grid.area(j, k);
                }
            }
            mixing_2d_with(
                &g,
                grid,
                vel,
                dif,
                flux / area,
                m,
                solver_of(pde),
                Some(ctl.stop),
            )
            .map_err(failed)
        }
        _ => {
            let d = match d {
                Diffusivity::Constant(c) => c,
                Diffusivity::Eddy(_) => {
                    return Err(StudyError::Input("D = ν_t/Sc_t needs a duct mean flow (effects.mean_flow.model = \"k-epsilon\" or \"mixing-length\")".into()));
                }
            };
            if pde.dimension == 1 {
                Ok(mixing_1d(&g, pde.cells_y, u, d, m))
            } else {
                let grid = CrossSection::uniform(g.ly, pde.cells_y, g.lz, pde.cells_z);
                let n = grid.cells();
                mixing_2d_with(
                    &g,
                    grid,
                    vec![u; n],
                    vec![d; n],
                    u,
                    m,
                    solver_of(pde),
                    Some(ctl.stop),
                )
                .map_err(failed)
            }
        }
    }
}

/// Solve eq. 29 on a scene's box into `a.out`; returns the headline.
pub fn pde(a: &PdeOptions, ctl: &RunControl) -> Result<String, StudyError> {
    ctl.check("the PDE")?;
    let r = load_resolved(&a.scene, &a.set)?;
    let pde = r.scene.pde.clone().unwrap_or_default();
    // A duct scene: the solved u(y,z), and D = ν_t/Sc_t unless a constant D is given.
    let field = match &r.duct_flow {
        Some(df) => {
            let sol = crate::build::solve_duct(df, ctl).map_err(|e| match e {
                ductmix_flow::FlowError::Input(m) => {
                    StudyError::Input(format!("effects.mean_flow: {m}"))
                }
                e @ ductmix_flow::FlowError::Stopped { .. } => {
                    StudyError::Interrupted(e.to_string())
                }
                e => StudyError::Numerical(format!("the duct mean flow: {e}")),
            })?;
            Some(ductmix_flow::DuctField::new(&sol, df.wall_clamp_y_plus))
        }
        None => None,
    };
    let diffusivity = match (pde.diffusivity, &field) {
        (Some(c), _) => Diffusivity::Constant(c),
        (None, Some(_)) => Diffusivity::Eddy(pde.turbulent_schmidt),
        (None, None) => Diffusivity::Constant(r.params.taylor_diffusivity),
    };
    let d = match diffusivity {
        Diffusivity::Constant(c) => c,
        Diffusivity::Eddy(_) => f64::NAN,
    };
    let config = json!({ "scene": r.scene, "pde": pde });
    let mut out = OutDir::prepare(
        &a.out,
        "pde",
        &r.scene.name,
        &config,
        &[match diffusivity {
            Diffusivity::Constant(c) => format!("pde: {}D, D = {c:e} m²/s", pde.dimension),
            Diffusivity::Eddy(sc) => format!(
                "pde: cross-section of the duct box, u(y,z) solved, D = ν_t/Sc_t with Sc_t = {sc}"
            ),
        }],
        a.force,
        true,
    )?;
    let res = match solve(&r, &pde, diffusivity, field.as_ref(), ctl) {
        Ok(res) => res,
        Err(e @ StudyError::Interrupted(_)) => {
            out.mark("interrupted")?;
            return Err(e);
        }
        Err(e) => {
            // Keep a failure record: what failed, where, and what to change.
            let record = json!({ "failure": { "quantity": e.to_string(), "cause": "the PDE became non-finite: check pde.diffusivity and pde.steps (a finer x-step)" } });
            out.finish(&record, "failed")?;
            return Err(e);
        }
    };
    let caption = format!(
        "{} — PDE {}D, D = {} — ductmix {}",
        r.scene.name,
        pde.dimension,
        match diffusivity {
            Diffusivity::Constant(c) => format!("{c:.3e} m²/s"),
            Diffusivity::Eddy(sc) => format!("ν_t/{sc}"),
        },
        ductmix_core::VERSION
    );
    let mut lam = CsvTable::new(&["x", "lambda", "lambda_fit", "dispersion"]);
    for s in &res.slices {
        lam.push(vec![
            s.x,
            s.lambda,
            res.mixing_intercept + res.mixing_slope * s.x,
            s.dispersion.coefficient,
        ]);
    }
    FigureSpec::xy(
        "lambda.csv",
        "Mixing zone Λ(x) of the PDE",
        &caption,
        "x",
        "x [mm]",
        "Λ",
        &[
            ("lambda", "Λ (PDE)", true),
            ("lambda_fit", "linear fit (Λ < 0.9 n_s)", false),
        ],
    )
    .grouped(&[("lambda", "pde"), ("lambda_fit", "pde")])
    .x_in_mm()
    .write_all(&out.dir, "lambda", &lam)
    .map_err(StudyError::Io)?;
    let lx = r.scene.domain.length[0];
    let summary = json!({
        "pde_dimension": pde.dimension,
        "pde_diffusivity": d,
        "pde_diffusivity_model": match diffusivity { Diffusivity::Constant(_) => "constant".to_string(), Diffusivity::Eddy(sc) => format!("nu_t/Sc_t, Sc_t = {sc}") },
        "pde_velocity": if field.is_some() { "solved u(y,z) of the duct mean flow" } else { "uniform" },
        "taylor_diffusivity": r.params.taylor_diffusivity,
        "pde_mixing_slope": res.mixing_slope,
        "pde_mixing_slope_stderr": res.mixing_slope_stderr,
        "pde_mixing_fit_r2": res.mixing_fit_r2,
        "pde_mixing_length_90": res.mixing_length_90,
        "pde_dispersion_coefficient": res.dispersion_at(0.8 * lx),
        "pde_mixing_intercept": res.mixing_intercept,
        "pde_undefined": crate::report::undefined_reasons(&res, 0.8 * lx),
        "pde_lambda_outflow": res.slices.last().map(|s| s.lambda),
    });
    let headline = format!(
        "pde: D = {}, dΛ/dx = {:.4e} 1/m, x_90 = {:.4e} m; results in {}",
        match diffusivity {
            Diffusivity::Constant(c) => format!("{c:.4e} m²/s"),
            Diffusivity::Eddy(sc) => format!("ν_t/Sc_t (Sc_t = {sc}) with the solved u(y,z)"),
        },
        res.mixing_slope,
        res.mixing_length_90,
        a.out.display()
    );
    out.finish(&summary, "ok")?;
    Ok(headline)
}
