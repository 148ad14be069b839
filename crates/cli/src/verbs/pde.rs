//! `ductmix pde SCENE --out DIR`, and the PDE run alongside `ductmix run`.

use crate::common::{CliError, OutDir, load_resolved};
use clap::Args;
use ductmix_analysis::{MixingResult, SliceGeometry};
use ductmix_core::output::CsvTable;
use ductmix_figures::FigureSpec;
use ductmix_pde::yardstick::{mixing_1d, mixing_2d};
use ductmix_pde::{CrossSection, Marching};
use ductmix_scene::{Pde, Resolved};
use serde_json::json;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct PdeArgs {
    pub scene: PathBuf,
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    #[arg(long)]
    pub force: bool,
}

/// The analysis slices and boxes of a scene.
pub fn slice_geometry(r: &Resolved) -> SliceGeometry {
    let s = &r.scene;
    let an = &s.analysis;
    let lx = s.domain.length[0];
    let positions = an.slice_positions.clone().unwrap_or_else(|| {
        (0..an.slices)
            .map(|i| (i as f64 + 0.5) * lx / an.slices as f64)
            .collect()
    });
    SliceGeometry {
        positions,
        width: an.slice_width.unwrap_or(lx / (2.0 * an.slices as f64)),
        ly: s.domain.length[1],
        boxes: an.boxes,
        lz: if s.dimension == 3 {
            s.domain.length[2]
        } else {
            1.0
        },
        boxes_z: an.boxes_z,
    }
}

/// Solve eq. 29 (or its cross-section form) on the scene's box with D and
/// measure it on the analysis slices.
pub fn solve(r: &Resolved, pde: &Pde, d: f64) -> Result<MixingResult, CliError> {
    let g = slice_geometry(r);
    let lx = r.scene.domain.length[0];
    let m = Marching {
        dx: lx / pde.steps as f64,
        start_steps: pde.start_steps,
    };
    let u = r.inflow_velocity;
    if pde.dimension == 1 {
        Ok(mixing_1d(&g, pde.cells_y, u, d, m))
    } else {
        let grid = CrossSection::uniform(g.ly, pde.cells_y, g.lz, pde.cells_z);
        let n = grid.cells();
        mixing_2d(&g, grid, vec![u; n], vec![d; n], u, m)
            .map_err(|e| CliError::Numerical(format!("PDE: {e}")))
    }
}

pub fn pde(a: PdeArgs) -> Result<(), CliError> {
    let r = load_resolved(&a.scene, &a.set)?;
    let pde = r.scene.pde.clone().unwrap_or_default();
    let d = pde.diffusivity.unwrap_or(r.params.taylor_diffusivity);
    let config = json!({ "scene": r.scene, "pde": pde });
    let out = OutDir::prepare(
        &a.out,
        "pde",
        &r.scene.name,
        &config,
        &[format!("pde: {}D, D = {d:e} m²/s", pde.dimension)],
        a.force,
    )?;
    let res = match solve(&r, &pde, d) {
        Ok(res) => res,
        Err(e) => {
            // Keep a failure record: what failed, where, and what to change.
            let record = json!({ "failure": { "quantity": e.to_string(), "cause": "the PDE became non-finite: check pde.diffusivity and pde.steps (a finer x-step)" } });
            out.finish(&record, "failed")?;
            return Err(e);
        }
    };
    let caption = format!(
        "{} — PDE {}D, D = {d:.3e} m²/s — ductmix {}",
        r.scene.name,
        pde.dimension,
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
        "x [m]",
        "Λ",
        &[
            ("lambda", "Λ (PDE)", true),
            ("lambda_fit", "linear fit (Λ < 0.9 n_s)", false),
        ],
    )
    .write_all(&out.dir, "lambda", &lam)
    .map_err(CliError::Io)?;
    let lx = r.scene.domain.length[0];
    let summary = json!({
        "pde_dimension": pde.dimension,
        "pde_diffusivity": d,
        "taylor_diffusivity": r.params.taylor_diffusivity,
        "pde_mixing_slope": res.mixing_slope,
        "pde_mixing_slope_stderr": res.mixing_slope_stderr,
        "pde_mixing_fit_r2": res.mixing_fit_r2,
        "pde_mixing_length_90": res.mixing_length_90,
        "pde_dispersion_coefficient": res.dispersion_at(0.8 * lx),
        "pde_lambda_outflow": res.slices.last().map(|s| s.lambda),
    });
    println!(
        "pde: D = {d:.4e} m²/s, dΛ/dx = {:.4e} 1/m, x_90 = {:.4e} m; results in {}",
        res.mixing_slope,
        res.mixing_length_90,
        a.out.display()
    );
    out.finish(&summary, "ok")
}
