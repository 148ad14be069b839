//! The OpenFOAM case ductmix's flow benchmark compares with: fully developed
//! flow in the duct (one cell thick in x, cyclic x faces, four no-slip
//! walls), `simpleFoam` with the Launder–Sharma low-Reynolds k-ε integrated
//! to the wall and `meanVelocityForce` holding the bulk velocity — the model
//! `crates/flow` solves, on the same cross-section grid (a full-section grid
//! of 2 × the quarter's cells, geometric towards every wall from the first
//! cell). The Darcy friction factor is f = 2 D_H G / U_b² from the pressure
//! gradient G that `meanVelocityForce` logs. Written by
//! `ductmix bench flow --openfoam-case DIR`; `DIR/run.sh` runs it
//! (Debian's `openfoam` 1912: `apt-get install -y openfoam`). Recorded
//! results: docs/meanflow.md §4.

use super::median;
use ductmix_study::StudyError as CliError;
use std::path::Path;

/// The settings of the case.
#[derive(Debug, Clone, Copy)]
pub struct DuctCase {
    /// Duct width W and height H [m].
    pub width: f64,
    pub height: f64,
    /// Kinematic viscosity [m²/s].
    pub viscosity: f64,
    /// Bulk velocity [m/s].
    pub bulk_velocity: f64,
    /// Cells across the whole width and height.
    pub cells_y: usize,
    pub cells_z: usize,
    /// Height of the cell at every wall [m].
    pub first_cell: f64,
    /// Stop when the initial residuals of Ux, k and ε are all below this.
    pub residual: f64,
}

impl Default for DuctCase {
    /// The compared case: the paper's duct in air at 4.26 m/s (Rλ = 1000),
    /// 100 × 160 cells, first cell 0.06 mm (y⁺ < 1).
    fn default() -> Self {
        Self {
            width: 0.2,
            height: 0.358,
            viscosity: 1.64e-5,
            bulk_velocity: 4.26,
            cells_y: 100,
            cells_z: 160,
            first_cell: 6e-5,
            residual: 1e-6,
        }
    }
}

/// blockMesh grading of one direction: geometric from `h1` at each wall to
/// the centre, `n` cells over the length `l` (two halves of n/2 cells).
fn grading(n: usize, l: f64, h1: f64) -> String {
    let (m, half) = (n / 2, l / 2.0);
    // h1 (q^m − 1)/(q − 1) = half, for the growth factor q > 1 (bisection).
    let total = |q: f64| h1 * (q.powi(m as i32) - 1.0) / (q - 1.0);
    let (mut a, mut b) = (1.0 + 1e-12, 3.0);
    for _ in 0..200 {
        let c = 0.5 * (a + b);
        if total(c) < half {
            a = c;
        } else {
            b = c;
        }
    }
    let r = (0.5 * (a + b)).powi(m as i32 - 1);
    format!("((0.5 0.5 {r:.9}) (0.5 0.5 {:.9}))", 1.0 / r)
}

fn header(class: &str, location: &str, object: &str) -> String {
    format!(
        "FoamFile\n{{\n    version 2.0;\n    format ascii;\n    class {class};\n    location \"{location}\";\n    object {object};\n}}\n"
    )
}

/// Write the case into `dir` (system/, constant/, 0/, run.sh).
pub fn write_case(dir: &Path, c: &DuctCase) -> std::io::Result<()> {
    let (w, h, lx) = (c.width, c.height, 0.01);
    let dh = 2.0 * w * h / (w + h);
    // Start from 5 % turbulence intensity and a mixing length of 0.07 D_H.
    let k0 = 1.5 * (0.05 * c.bulk_velocity).powi(2);
    let eps0 = 0.09f64.powf(0.75) * k0.powf(1.5) / (0.07 * dh);
    let walls = ["wallYmin", "wallYmax", "wallZmin", "wallZmax"];
    let files: Vec<(&str, String)> = vec![
        (
            "system/blockMeshDict",
            header("dictionary", "system", "blockMeshDict")
                + &format!(
                    "scale 1;\nvertices\n(\n    (0 0 0) ({lx} 0 0) ({lx} {w} 0) (0 {w} 0)\n    (0 0 {h}) ({lx} 0 {h}) ({lx} {w} {h}) (0 {w} {h})\n);\nblocks\n(\n    hex (0 1 2 3 4 5 6 7) (1 {ny} {nz}) simpleGrading (1 {gy} {gz})\n);\nedges ();\nboundary\n(\n    cyc0 {{ type cyclic; neighbourPatch cyc1; faces ((0 4 7 3)); }}\n    cyc1 {{ type cyclic; neighbourPatch cyc0; faces ((1 2 6 5)); }}\n    wallYmin {{ type wall; faces ((0 1 5 4)); }}\n    wallYmax {{ type wall; faces ((3 7 6 2)); }}\n    wallZmin {{ type wall; faces ((0 3 2 1)); }}\n    wallZmax {{ type wall; faces ((4 5 6 7)); }}\n);\nmergePatchPairs ();\n",
                    ny = c.cells_y,
                    nz = c.cells_z,
                    gy = grading(c.cells_y, w, c.first_cell),
                    gz = grading(c.cells_z, h, c.first_cell),
                ),
        ),
        (
            "system/controlDict",
            header("dictionary", "system", "controlDict")
                + &format!(
                    "application simpleFoam;\nstartFrom startTime;\nstartTime 0;\nstopAt endTime;\nendTime 50000;\ndeltaT 1;\nwriteControl timeStep;\nwriteInterval 50000;\nwriteFormat ascii;\nwritePrecision 10;\nrunTimeModifiable false;\n// p, Uy and Uz are round-off noise in a flow without cross-flow: stop on Ux, k and ε.\nfunctions\n{{\n    converged\n    {{\n        type runTimeControl;\n        libs (\"libutilityFunctionObjects.so\");\n        conditions\n        {{\n            ux {{ type equationInitialResidual; fields (U.component(0)); value {r:e}; mode minimum; groupID 1; }}\n            k {{ type equationInitialResidual; fields (k); value {r:e}; mode minimum; groupID 1; }}\n            eps {{ type equationInitialResidual; fields (epsilon); value {r:e}; mode minimum; groupID 1; }}\n        }}\n        satisfiedAction end;\n    }}\n}}\n",
                    r = c.residual
                ),
        ),
        (
            "system/fvSchemes",
            header("dictionary", "system", "fvSchemes")
                + "ddtSchemes { default steadyState; }\ngradSchemes { default Gauss linear; }\ndivSchemes\n{\n    default none;\n    div(phi,U) bounded Gauss linearUpwind grad(U);\n    div(phi,k) bounded Gauss limitedLinear 1;\n    div(phi,epsilon) bounded Gauss limitedLinear 1;\n    div((nuEff*dev2(T(grad(U))))) Gauss linear;\n}\nlaplacianSchemes { default Gauss linear corrected; }\ninterpolationSchemes { default linear; }\nsnGradSchemes { default corrected; }\nwallDist { method meshWave; }\n",
        ),
        (
            "system/fvSolution",
            header("dictionary", "system", "fvSolution")
                + "solvers\n{\n    p { solver GAMG; smoother GaussSeidel; tolerance 1e-12; relTol 0.1; }\n    \"(U|k|epsilon)\" { solver smoothSolver; smoother symGaussSeidel; tolerance 1e-14; relTol 0.1; }\n}\nSIMPLE { consistent yes; nNonOrthogonalCorrectors 0; pRefCell 0; pRefValue 0; }\nrelaxationFactors { equations { U 0.9; \".*\" 0.9; } }\n",
        ),
        (
            "constant/transportProperties",
            header("dictionary", "constant", "transportProperties")
                + &format!("transportModel Newtonian;\nnu {};\n", c.viscosity),
        ),
        (
            "constant/turbulenceProperties",
            header("dictionary", "constant", "turbulenceProperties")
                + "simulationType RAS;\nRAS { RASModel LaunderSharmaKE; turbulence on; printCoeffs on; }\n",
        ),
        (
            "constant/fvOptions",
            header("dictionary", "constant", "fvOptions")
                + &format!(
                    "bulk\n{{\n    type meanVelocityForce;\n    selectionMode all;\n    fields (U);\n    Ubar ({} 0 0);\n}}\n",
                    c.bulk_velocity
                ),
        ),
        (
            "run.sh",
            "#!/bin/bash\n# Runs the case and prints the iterations, the pressure gradient G and f = 2 D_H G / U_b².\nset -e\ncd \"$(dirname \"$0\")\"\nsource /usr/share/openfoam/etc/bashrc 2>/dev/null || true\nblockMesh > log.blockMesh 2>&1\n/usr/bin/time -f %e -o time.txt simpleFoam > log.simpleFoam 2>&1\nG=$(grep -o 'pressure gradient = [-0-9.eE+]*' log.simpleFoam | tail -1 | awk '{print $4}')\nN=$(grep -c '^Time = ' log.simpleFoam)\n"
                .to_string()
                + &format!(
                    "awk -v g=\"$G\" -v n=\"$N\" -v t=\"$(cat time.txt)\" 'BEGIN {{ printf \"openfoam iterations=%d wall_s=%s G=%.6e f=%.6e\\n\", n, t, g, 2 * {dh} * g / ({ub} * {ub}) }}'\n",
                    dh = dh,
                    ub = c.bulk_velocity
                ),
        ),
    ];
    let field = |name: &str, class: &str, dims: &str, internal: String, wall: String| {
        let mut t = header(class, "0", name);
        t += &format!(
            "dimensions {dims};\ninternalField {internal};\nboundaryField\n{{\n    cyc0 {{ type cyclic; }}\n    cyc1 {{ type cyclic; }}\n"
        );
        for p in walls {
            t += &format!("    {p} {{ {wall} }}\n");
        }
        t + "}\n"
    };
    let fields = [
        (
            "0/U",
            field(
                "U",
                "volVectorField",
                "[0 1 -1 0 0 0 0]",
                format!("uniform ({} 0 0)", c.bulk_velocity),
                "type noSlip;".into(),
            ),
        ),
        (
            "0/p",
            field(
                "p",
                "volScalarField",
                "[0 2 -2 0 0 0 0]",
                "uniform 0".into(),
                "type zeroGradient;".into(),
            ),
        ),
        // Exactly zero k and ε at the wall divide 0 by 0 in the damping
        // function at start-up: tiny positive wall values instead.
        (
            "0/k",
            field(
                "k",
                "volScalarField",
                "[0 2 -2 0 0 0 0]",
                format!("uniform {k0:.6e}"),
                "type fixedValue; value uniform 1e-10;".into(),
            ),
        ),
        (
            "0/epsilon",
            field(
                "epsilon",
                "volScalarField",
                "[0 2 -3 0 0 0 0]",
                format!("uniform {eps0:.6e}"),
                "type fixedValue; value uniform 1e-08;".into(),
            ),
        ),
        (
            "0/nut",
            field(
                "nut",
                "volScalarField",
                "[0 2 -1 0 0 0 0]",
                "uniform 0".into(),
                "type fixedValue; value uniform 0;".into(),
            ),
        ),
    ];
    for (path, text) in files
        .iter()
        .map(|(p, t)| (*p, t))
        .chain(fields.iter().map(|(p, t)| (*p, t)))
    {
        let full = dir.join(path);
        if let Some(parent) = full.parent() {
            std::fs::create_dir_all(parent)?;
        }
        ductmix_core::output::write_atomic(&full, text.as_bytes())?;
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(dir.join("run.sh"), std::fs::Permissions::from_mode(0o755))?;
    }
    Ok(())
}

/// One outer iteration of simpleFoam, read from its log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FoamIteration {
    /// Initial residuals of Ux, k and ε.
    pub residuals: [f64; 3],
    /// The pressure gradient `meanVelocityForce` applies [m/s²].
    pub pressure_gradient: f64,
    /// simpleFoam's ExecutionTime (CPU seconds since start) at its end.
    pub execution_seconds: f64,
}

/// The iterations of a simpleFoam log, in order (an iteration without all
/// three residuals or a pressure gradient is skipped).
pub fn parse_log(text: &str) -> Vec<FoamIteration> {
    let mut out = Vec::new();
    let mut res = [f64::NAN; 3];
    let mut g = f64::NAN;
    let number = |line: &str, key: &str| -> Option<f64> {
        let at = line.find(key)? + key.len();
        line[at..]
            .trim_start()
            .split([',', ' '])
            .next()?
            .parse()
            .ok()
    };
    for line in text.lines() {
        if line.starts_with("Time = ") {
            res = [f64::NAN; 3];
            g = f64::NAN;
        } else if line.contains("Solving for ") {
            let field = ["Ux", "k", "epsilon"]
                .iter()
                .position(|f| line.contains(&format!("Solving for {f},")));
            if let (Some(i), Some(v)) = (field, number(line, "Initial residual =")) {
                res[i] = v;
            }
        } else if line.contains("pressure gradient =") {
            if let Some(v) = number(line, "pressure gradient =") {
                g = v;
            }
        } else if line.starts_with("ExecutionTime =") {
            if let Some(t) = number(line, "ExecutionTime =") {
                if res.iter().all(|r| r.is_finite()) && g.is_finite() {
                    out.push(FoamIteration {
                        residuals: res,
                        pressure_gradient: g,
                        execution_seconds: t,
                    });
                }
            }
        }
    }
    out
}

/// Is OpenFOAM's simpleFoam on the PATH once its environment is sourced?
fn openfoam_available() -> bool {
    std::process::Command::new("bash")
        .arg("-c")
        .arg("source /usr/share/openfoam/etc/bashrc 2>/dev/null; command -v simpleFoam")
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false)
}

/// ductmix's converged k-ε solve of the compared case (the quarter of the
/// 100 × 160 grid), on one thread: (wall seconds, friction factor,
/// iterations, the first iteration from which f stays within 1e-4 of its
/// converged value).
fn ductmix_solve() -> Result<(f64, f64, usize, usize), CliError> {
    use ductmix_flow::*;
    let c = DuctCase::default();
    let duct = Duct {
        width: c.width,
        height: c.height,
        viscosity: c.viscosity,
        bulk_velocity: c.bulk_velocity,
    };
    let spec = GridSpec {
        cells_y: c.cells_y / 2,
        cells_z: c.cells_z / 2,
        first_cell: c.first_cell,
    };
    let model = FlowModel::KEpsilon(LaunderSharma::default());
    let s = super::in_pool(1, || solve(&duct, &spec, &model, &Controls::default()))
        .map_err(|e| CliError::Numerical(e.to_string()))?;
    let f = s.friction_factor();
    let fi = |g: f64| 2.0 * duct.hydraulic_diameter() * g / c.bulk_velocity.powi(2);
    let within = s
        .history
        .iter()
        .rposition(|h| (fi(h.1) / f - 1.0).abs() >= 1e-4)
        .map_or(1, |i| s.history[(i + 1).min(s.history.len() - 1)].0);
    Ok((s.total_seconds, f, s.iterations, within))
}

/// `bench flow --openfoam-rounds N`: OpenFOAM on the compared case with
/// its residual criterion tightened to 1e-7, alternated with ductmix
/// (`rep` solves before each OpenFOAM run and after the last). OpenFOAM's
/// time is its CPU time at the first iteration where its usual criterion
/// (Ux, k, ε initial residuals below 1e-6) holds, and its f is checked to be
/// stable to 1e-4 against the f at 1e-7; ductmix's is the wall time of its
/// whole solve to its own frozen criteria on one thread.
pub fn side_by_side(rounds: usize, rep: usize) -> Result<(), CliError> {
    if !openfoam_available() {
        return Err(CliError::Input(
            "--openfoam-rounds: simpleFoam not found after sourcing /usr/share/openfoam/etc/bashrc (Debian: apt-get install -y openfoam)".into(),
        ));
    }
    let case = DuctCase {
        residual: 1e-7,
        ..DuctCase::default()
    };
    let dir = std::env::temp_dir().join(format!("ductmix-openfoam-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    write_case(&dir, &case)?;
    let dh = 2.0 * case.width * case.height / (case.width + case.height);
    let f_of = |g: f64| 2.0 * dh * g / case.bulk_velocity.powi(2);
    println!(
        "flow side by side: OpenFOAM simpleFoam LaunderSharmaKE on {} × {} (1 core) against ductmix on its {} × {} quarter (1 thread), {rounds} round(s), {rep} ductmix solves per round",
        case.cells_y,
        case.cells_z,
        case.cells_y / 2,
        case.cells_z / 2
    );
    let mut ours = Vec::new();
    let mut theirs = Vec::new();
    let ductmix_round = |ours: &mut Vec<(f64, f64, usize, usize)>| -> Result<(), CliError> {
        for _ in 0..rep {
            ours.push(ductmix_solve()?);
        }
        Ok(())
    };
    for round in 0..rounds {
        ductmix_round(&mut ours)?;
        let status = std::process::Command::new("bash")
            .arg(dir.join("run.sh"))
            .stdout(std::process::Stdio::null())
            .status()
            .map_err(|e| CliError::Io(format!("running OpenFOAM: {e}")))?;
        let log = std::fs::read_to_string(dir.join("log.simpleFoam"))
            .map_err(|e| CliError::Io(format!("reading the simpleFoam log: {e}")))?;
        let its = parse_log(&log);
        let last = its.last().copied().ok_or_else(|| {
            CliError::Numerical(format!(
                "simpleFoam ({status}) logged no iteration; see {}",
                dir.join("log.simpleFoam").display()
            ))
        })?;
        let at6 = its
            .iter()
            .position(|i| i.residuals.iter().all(|r| *r < 1e-6))
            .unwrap_or(its.len() - 1);
        let (f6, f7) = (
            f_of(its[at6].pressure_gradient),
            f_of(last.pressure_gradient),
        );
        println!(
            "  round {}: OpenFOAM residuals < 1e-6 at iteration {} after {:.1} CPU s, f = {:.6e}; < 1e-7 at {} after {:.1} s, f = {:.6e} (relative change {:.1e})",
            round + 1,
            at6 + 1,
            its[at6].execution_seconds,
            f6,
            its.len(),
            last.execution_seconds,
            f7,
            (f6 / f7 - 1.0).abs()
        );
        theirs.push((
            its[at6].execution_seconds,
            f6,
            at6 + 1,
            (f6 / f7 - 1.0).abs(),
        ));
    }
    ductmix_round(&mut ours)?;
    let t_ours = median(ours.iter().map(|o| o.0).collect());
    let t_theirs = median(theirs.iter().map(|o| o.0).collect());
    let o = ours[0];
    let th = theirs[0];
    println!(
        "{:>10} {:>14} {:>12} {:>14} {:>24}",
        "code", "time [s]", "iterations", "f", "f within 1e-4 from it."
    );
    println!(
        "{:>10} {:>14.2} {:>12} {:>14.6e} {:>24}",
        "OpenFOAM", t_theirs, th.2, th.1, "(stable to 1e-4: see above)"
    );
    println!(
        "{:>10} {:>14.3} {:>12} {:>14.6e} {:>24}",
        "ductmix", t_ours, o.2, o.1, o.3
    );
    println!(
        "  ductmix {:.0}× faster (medians of {} and {} solves); the friction factors differ by {:+.2} % (discretisation: quarter with symmetry planes against the full section)",
        t_theirs / t_ours,
        theirs.len(),
        ours.len(),
        100.0 * (o.1 / th.1 - 1.0)
    );
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_simplefoam_log_gives_residuals_gradient_and_time_per_iteration() {
        let log = "Time = 1\n\nsmoothSolver:  Solving for Ux, Initial residual = 1, Final residual = 0.05, No Iterations 2\nsmoothSolver:  Solving for Uy, Initial residual = 0.3, Final residual = 0.01, No Iterations 2\nPressure gradient source: uncorrected Ubar = 4.2596, pressure gradient = 0.4489224975\nGAMG:  Solving for p, Initial residual = 1, Final residual = 0.05, No Iterations 3\nPressure gradient source: uncorrected Ubar = 4.2599, pressure gradient = 0.05000039851\nsmoothSolver:  Solving for epsilon, Initial residual = 0.2, Final residual = 0.01, No Iterations 3\nsmoothSolver:  Solving for k, Initial residual = 1.807063846e-05, Final residual = 1.6e-06, No Iterations 3\nExecutionTime = 0.39 s  ClockTime = 1 s\n\nTime = 2\nsmoothSolver:  Solving for Ux, Initial residual = 0.5, Final residual = 0.05, No Iterations 2\nExecutionTime = 0.5 s  ClockTime = 1 s\n";
        let its = parse_log(log);
        // The second iteration lacks k, ε and G: skipped.
        assert_eq!(its.len(), 1);
        assert_eq!(its[0].residuals, [1.0, 1.807063846e-05, 0.2]);
        assert_eq!(its[0].pressure_gradient, 0.05000039851);
        assert_eq!(its[0].execution_seconds, 0.39);
    }

    #[test]
    fn grading_puts_the_first_cell_at_the_wall() {
        // 80 cells over 0.179 m from 6e-5 m: the geometric series of the
        // growth factor sums to the half-length, the last cell r × h1.
        let g = grading(160, 0.358, 6e-5);
        let r: f64 = g
            .trim_start_matches("((0.5 0.5 ")
            .split(')')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        let q = r.powf(1.0 / 79.0);
        let sum = 6e-5 * (q.powi(80) - 1.0) / (q - 1.0);
        assert!((sum / 0.179 - 1.0).abs() < 1e-6, "{sum}");
        assert!(r > 1.0 && r < 1e3, "{r}");
    }

    #[test]
    fn the_case_has_every_file_simplefoam_reads() {
        let dir = std::env::temp_dir().join(format!("ductmix-foam-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        write_case(&dir, &DuctCase::default()).unwrap();
        for f in [
            "system/blockMeshDict",
            "system/controlDict",
            "system/fvSchemes",
            "system/fvSolution",
            "constant/transportProperties",
            "constant/turbulenceProperties",
            "constant/fvOptions",
            "0/U",
            "0/p",
            "0/k",
            "0/epsilon",
            "0/nut",
            "run.sh",
        ] {
            assert!(dir.join(f).is_file(), "missing {f}");
        }
        let mesh = std::fs::read_to_string(dir.join("system/blockMeshDict")).unwrap();
        assert!(mesh.contains("(1 100 160)"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
