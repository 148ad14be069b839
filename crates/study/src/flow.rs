//! `ductmix flow SCENE --out DIR`: the fully developed duct mean flow of a
//! scene's `[effects.mean_flow]` (laminar, mixing-length or k-epsilon).

use crate::control::RunControl;
use crate::error::StudyError;
use crate::outdir::{OutDir, load_resolved};
use ductmix_core::output::{CsvTable, write_atomic};
use ductmix_figures::FigureSpec;
use ductmix_flow::correlations::{blasius, colebrook, jones, laminar_f_re, petukhov};
use ductmix_flow::{FlowError, FlowSolution};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone)]
pub struct FlowOptions {
    pub scene: PathBuf,
    pub out: PathBuf,
    pub set: Vec<String>,
    pub force: bool,
    /// Also write the fields as legacy VTK (fields.vtk) for ParaView.
    pub vtk: bool,
}

/// The summary numbers of a solution (also embedded in particle runs).
pub fn flow_summary(s: &FlowSolution) -> Value {
    let re = s.duct.reynolds();
    let f = s.friction_factor();
    let alpha = s.duct.width.min(s.duct.height) / s.duct.width.max(s.duct.height);
    json!({
        "model": s.model.name(),
        "bulk_velocity": s.bulk_velocity(),
        "reynolds_dh": re,
        "hydraulic_diameter": s.duct.hydraulic_diameter(),
        "pressure_gradient": s.pressure_gradient,
        "friction_factor": f,
        "friction_factor_times_re": f * re,
        "friction_velocity": s.friction_velocity(),
        "centreline_to_bulk": s.centreline_to_bulk(),
        "first_cell_y_plus": s.first_cell_y_plus(),
        "iterations": s.iterations,
        "residual": s.residual,
        "pressure_gradient_change": s.pressure_gradient_change,
        "force_balance_error": s.force_balance_error(),
        "laminar_switch": s.laminar_switch,
        "relaxation_attempts": s.relaxation_attempts,
        "grid_quarter": [s.grid.ny(), s.grid.nz()],
        "max_cell_aspect_ratio": s.grid.max_aspect_ratio(),
        "factorisations": s.factorisations,
        "factorisation_share": if s.total_seconds > 0.0 { s.factorisation_seconds / s.total_seconds } else { 0.0 },
        "reference": {
            "laminar_f_re_exact": laminar_f_re(alpha),
            "blasius": blasius(re),
            "petukhov": petukhov(re),
            "colebrook": colebrook(re),
            "jones": jones(re, alpha),
            "gap_to_colebrook": f / colebrook(re) - 1.0,
        },
    })
}

/// Cells of the whole duct (the quarter mirrored): (y0, y1, z0, z1, cell).
fn full_cells(s: &FlowSolution) -> Vec<(f64, f64, f64, f64, usize)> {
    let g = &s.grid;
    let (w, h) = (s.duct.width, s.duct.height);
    let mut out = Vec::with_capacity(4 * g.cells());
    let ys: Vec<(f64, f64, usize)> = (0..g.ny())
        .map(|j| (g.y_faces[j], g.y_faces[j + 1], j))
        .chain(
            (0..g.ny())
                .rev()
                .map(|j| (w - g.y_faces[j + 1], w - g.y_faces[j], j)),
        )
        .collect();
    let zs: Vec<(f64, f64, usize)> = (0..g.nz())
        .map(|k| (g.z_faces[k], g.z_faces[k + 1], k))
        .chain(
            (0..g.nz())
                .rev()
                .map(|k| (h - g.z_faces[k + 1], h - g.z_faces[k], k)),
        )
        .collect();
    for &(z0, z1, k) in &zs {
        for &(y0, y1, j) in &ys {
            out.push((y0, y1, z0, z1, g.index(j, k)));
        }
    }
    out
}

/// Write fields, profiles, convergence history and figures of a solution.
pub fn write_flow_outputs(
    dir: &Path,
    s: &FlowSolution,
    caption: &str,
    vtk: bool,
) -> Result<(), StudyError> {
    let ub = s.bulk_velocity();
    let sigma = s.sigma();
    let cells = full_cells(s);
    let mut fields = CsvTable::new(&[
        "y0",
        "y1",
        "z0",
        "z1",
        "y",
        "z",
        "u",
        "u_over_ub",
        "k",
        "epsilon",
        "nu_t",
        "sigma_u",
        "dsigma_dy",
        "dsigma_dz",
    ]);
    // ∇σ_u of the interpolation the particles use (without the wall clamp).
    let interp = ductmix_flow::DuctField::new(s, 0.0);
    let mut umax: f64 = 0.0;
    for &(y0, y1, z0, z1, p) in &cells {
        umax = umax.max(s.u[p] / ub);
        fields.push(vec![
            y0,
            y1,
            z0,
            z1,
            0.5 * (y0 + y1),
            0.5 * (z0 + z1),
            s.u[p],
            s.u[p] / ub,
            s.k[p],
            s.epsilon[p],
            s.nu_t[p],
            sigma[p],
            {
                let t = interp.turbulence(0.5 * (y0 + y1), 0.5 * (z0 + z1));
                t.grad_sigma[1]
            },
            interp
                .turbulence(0.5 * (y0 + y1), 0.5 * (z0 + z1))
                .grad_sigma[2],
        ]);
    }
    FigureSpec::field(
        "fields.csv",
        &format!(
            "u(y,z)/u_b, {} model, Re_DH = {:.0}",
            s.model.name(),
            s.duct.reynolds()
        ),
        caption,
        "u_over_ub",
        "u/u_b",
        0.0,
        (umax * 10.0).ceil() / 10.0,
    )
    .write_all(dir, "velocity_map", &fields)
    .map_err(StudyError::Io)?;
    let mut prof = CsvTable::new(&["y_plus", "u_plus", "log_law", "viscous_sublayer"]);
    for (yp, up) in s.mid_wall_profile() {
        prof.push(vec![
            yp,
            up,
            if yp > 5.0 {
                yp.ln() / 0.41 + 5.2
            } else {
                f64::NAN
            },
            if yp < 15.0 { yp } else { f64::NAN },
        ]);
    }
    let mut spec = FigureSpec::xy(
        "wall_profile.csv",
        "Mid-wall profile in wall units (y = 0 wall, z = H/2)",
        caption,
        "y_plus",
        "y⁺",
        "u⁺",
        &[
            ("u_plus", "solution", true),
            ("log_law", "log law κ = 0.41, B = 5.2", false),
            ("viscous_sublayer", "u⁺ = y⁺", false),
        ],
    );
    spec.log_x = true;
    spec.write_all(dir, "wall_profile", &prof)
        .map_err(StudyError::Io)?;
    let mut conv = CsvTable::new(&["iteration", "pressure_gradient", "residual"]);
    for &(i, g, r) in &s.history {
        conv.push(vec![i as f64, g, r]);
    }
    let mut spec = FigureSpec::xy(
        "convergence.csv",
        "Convergence of the outer iterations",
        caption,
        "iteration",
        "iteration",
        "scaled residual",
        &[("residual", "residual", false)],
    );
    spec.log_y = true;
    spec.write_all(dir, "convergence", &conv)
        .map_err(StudyError::Io)?;
    if vtk {
        write_atomic(&dir.join("fields.vtk"), vtk_text(s, &cells).as_bytes())?;
    }
    Ok(())
}

/// Legacy VTK rectilinear grid (x one cell thick) with cell data.
fn vtk_text(s: &FlowSolution, cells: &[(f64, f64, f64, f64, usize)]) -> String {
    let g = &s.grid;
    let (w, h) = (s.duct.width, s.duct.height);
    let mut yf: Vec<f64> = g.y_faces.clone();
    yf.extend(g.y_faces.iter().rev().skip(1).map(|y| w - y));
    let mut zf: Vec<f64> = g.z_faces.clone();
    zf.extend(g.z_faces.iter().rev().skip(1).map(|z| h - z));
    let mut t = String::new();
    t.push_str(
        "# vtk DataFile Version 3.0\nductmix duct mean flow\nASCII\nDATASET RECTILINEAR_GRID\n",
    );
    t.push_str(&format!("DIMENSIONS 2 {} {}\n", yf.len(), zf.len()));
    t.push_str("X_COORDINATES 2 double\n0 0.01\n");
    let join = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:e}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    t.push_str(&format!(
        "Y_COORDINATES {} double\n{}\n",
        yf.len(),
        join(&yf)
    ));
    t.push_str(&format!(
        "Z_COORDINATES {} double\n{}\n",
        zf.len(),
        join(&zf)
    ));
    t.push_str(&format!("CELL_DATA {}\n", cells.len()));
    let sigma = s.sigma();
    for (name, f) in [
        ("u", &s.u),
        ("k", &s.k),
        ("epsilon", &s.epsilon),
        ("nu_t", &s.nu_t),
        ("sigma_u", &sigma),
    ] {
        t.push_str(&format!("SCALARS {name} double 1\nLOOKUP_TABLE default\n"));
        t.push_str(&join(&cells.iter().map(|c| f[c.4]).collect::<Vec<_>>()));
        t.push('\n');
    }
    // The mean velocity as a vector (along x, the flow direction), so that
    // ParaView's glyphs and stream tracers take it as it is.
    t.push_str("VECTORS velocity double\n");
    for c in cells {
        t.push_str(&format!("{:e} 0 0\n", s.u[c.4]));
    }
    t
}

/// Solve a scene's duct flow into `a.out`; returns the headline.
pub fn flow(a: &FlowOptions, ctl: &RunControl) -> Result<String, StudyError> {
    ctl.check("the mean-flow solve")?;
    let r = load_resolved(&a.scene, &a.set)?;
    let Some(df) = r.duct_flow.clone() else {
        return Err(StudyError::Input(format!(
            "invalid value for `effects.mean_flow.model` = {}: `ductmix flow` solves a duct model (laminar, mixing-length or k-epsilon); set [effects.mean_flow] model = \"k-epsilon\"",
            r.scene
                .effects
                .mean_flow
                .as_ref()
                .map(|m| m.model_name())
                .unwrap_or("(none)")
        )));
    };
    let config = json!({ "scene": r.scene, "flow": df });
    let mut out = OutDir::prepare(
        &a.out,
        "flow",
        &r.scene.name,
        &config,
        &[format!(
            "mean flow: {} on {} × {} cells of the quarter duct",
            df.model, df.cells_y, df.cells_z
        )],
        a.force,
        true,
    )?;
    let caption = format!(
        "{} — {} duct flow, U_b = {:.4} m/s — ductmix {}",
        r.scene.name,
        df.model,
        df.bulk_velocity,
        ductmix_core::VERSION
    );
    match crate::build::solve_duct(&df, ctl) {
        Ok(s) => {
            write_flow_outputs(&out.dir, &s, &caption, a.vtk)?;
            let summary = flow_summary(&s);
            let headline = format!(
                "flow: {} at U_b = {} m/s (Re_DH = {:.0}): f = {:.5} (Colebrook {:.5}), G = {:.4e} m/s², u_c/u_b = {:.3}, first-cell y⁺ = {:.2}, {} iterations, residual {:.1e}; results in {}",
                df.model,
                df.bulk_velocity,
                df.reynolds,
                s.friction_factor(),
                colebrook(df.reynolds),
                s.pressure_gradient,
                s.centreline_to_bulk(),
                s.first_cell_y_plus(),
                s.iterations,
                s.residual,
                a.out.display()
            );
            out.finish(&summary, "ok")?;
            Ok(headline)
        }
        Err(FlowError::Input(m)) => Err(StudyError::Input(format!("effects.mean_flow: {m}"))),
        Err(e @ FlowError::Stopped { .. }) => {
            out.mark("interrupted")?;
            Err(StudyError::Interrupted(e.to_string()))
        }
        Err(e @ FlowError::Numerical { .. }) => {
            // Keep what was computed: the last iterate's fields and history.
            let msg = e.to_string();
            if let FlowError::Numerical { last, .. } = &e {
                write_flow_outputs(&out.dir, last, &caption, a.vtk)?;
            }
            let record = json!({ "failure": { "quantity": msg, "cause": "the outer iterations of the mean-flow solver did not converge; the last iterate is in fields.csv" } });
            out.finish(&record, "failed")?;
            Err(StudyError::Numerical(msg))
        }
    }
}
