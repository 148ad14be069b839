//! `ductmix accuracy --out DIR [--component C] [--smoke]`: what accuracy
//! costs in time. For each component a ladder of settings is run and the
//! error of a headline number is recorded against an analytic value where
//! one exists, otherwise against the finest setting (with its own
//! uncertainty), beside the wall time: `accuracy.csv`, one work-precision
//! figure per component (error against time, log-log, one curve per setting
//! family), and in `summary.json` the cheapest setting of each family within
//! 1 %, 5 % and 10 %.

use crate::control::RunControl;
use crate::error::StudyError;
use crate::outdir::{OutDir, finished_with};
use crate::run::{RunOptions, run_scene};
use ductmix_core::output::write_atomic;
use ductmix_figures::{Figure, Series};
use serde_json::{Value, json};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Debug, Clone)]
pub struct AccuracyOptions {
    pub out: PathBuf,
    /// The component whose ladders run.
    pub component: Component,
    /// Tiny ladders: checks that the study works, not what it finds.
    pub smoke: bool,
    /// The particle scene of the particle ladders.
    pub scene: PathBuf,
    /// Rλ values of the particle ladders.
    pub r_lambda: Vec<f64>,
    pub force: bool,
    /// Recompute the figures and the summary from the directory's
    /// accuracy-<component>.csv without running anything.
    pub reevaluate: bool,
}

/// The components of the study.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Component {
    Tracers,
    Statistics,
    Flow,
    Pde,
    Particles,
    /// Every component in turn.
    All,
}

impl Component {
    fn names(self) -> Vec<&'static str> {
        match self {
            Component::All => vec!["tracers", "statistics", "flow", "pde", "particles"],
            Component::Tracers => vec!["tracers"],
            Component::Statistics => vec!["statistics"],
            Component::Flow => vec!["flow"],
            Component::Pde => vec!["pde"],
            Component::Particles => vec!["particles"],
        }
    }
}

/// One rung of a ladder.
#[derive(Debug, Clone)]
struct Point {
    component: &'static str,
    family: String,
    headline: &'static str,
    setting: String,
    /// The ladder parameter (for ordering: larger = costlier).
    cost_rank: f64,
    value: f64,
    reference: f64,
    /// Uncertainty of the reference (statistical), or 0 for an analytic one.
    reference_uncertainty: f64,
    /// Uncertainty of the value itself (statistical).
    value_uncertainty: f64,
    wall: f64,
    /// "analytic" or "finest".
    against: &'static str,
}

impl Point {
    /// A rung of a deterministic ladder (no sampling uncertainty).
    #[allow(clippy::too_many_arguments)]
    fn exact(
        component: &'static str,
        family: String,
        headline: &'static str,
        setting: String,
        cost_rank: f64,
        value: f64,
        reference: f64,
        against: &'static str,
        wall: f64,
    ) -> Self {
        Self {
            component,
            family,
            headline,
            setting,
            cost_rank,
            value,
            reference,
            reference_uncertainty: 0.0,
            value_uncertainty: 0.0,
            wall,
            against,
        }
    }

    fn error(&self) -> f64 {
        ((self.value - self.reference) / self.reference).abs()
    }
    /// The error with two standard errors of the value and of the
    /// reference added: a rung is "within" a tolerance only if this is.
    fn error_bound(&self) -> f64 {
        let r = self.reference.abs();
        self.error() + 2.0 * (self.value_uncertainty + self.reference_uncertainty) / r
    }
}

/// Split one CSV line (fields may be double-quoted, with commas inside).
fn csv_fields(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut quoted = false;
    for ch in line.chars() {
        match ch {
            '"' => quoted = !quoted,
            ',' if !quoted => out.push(std::mem::take(&mut cur)),
            c => cur.push(c),
        }
    }
    out.push(cur);
    out
}

/// The points of an earlier pass (`--reevaluate`).
fn load_points(path: &std::path::Path) -> Result<Vec<Point>, StudyError> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        StudyError::Input(format!(
            "invalid value for `--reevaluate`: {}: {e}",
            path.display()
        ))
    })?;
    let leak = |s: &str| -> &'static str { Box::leak(s.to_string().into_boxed_str()) };
    let mut out = Vec::new();
    for (row, line) in text.lines().skip(1).enumerate() {
        let f = csv_fields(line);
        if f.len() < 11 {
            continue;
        }
        let num = |i: usize| f[i].parse::<f64>().unwrap_or(f64::NAN);
        // Files written before the cost_rank column: the ladders were
        // written in their own order, so the row stands for the rank.
        let cost_rank = if f.len() > 11 { num(11) } else { row as f64 };
        out.push(Point {
            component: leak(&f[0]),
            family: f[1].clone(),
            headline: leak(&f[2]),
            setting: f[3].clone(),
            cost_rank,
            value: num(4),
            reference: num(5),
            against: leak(&f[6]),
            reference_uncertainty: num(7),
            value_uncertainty: num(8),
            wall: num(10),
        });
    }
    Ok(out)
}

fn timed<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let t = Instant::now();
    let v = f();
    (v, t.elapsed().as_secs_f64())
}

/// Tracers: the step h/t_η and the integrator. ⟨a²⟩ against the model's
/// own stationary value (the ratio is 1 exactly); the velocity integral time
/// ∫ρ_u dt over the run (truncated at the run's 2 T_L, so not T_L itself)
/// against the exact integrator at the smallest step of the same duration,
/// with that rung's sampling uncertainty.
fn tracers(smoke: bool) -> Vec<Point> {
    use ductmix_turbulence::Integrator;
    use ductmix_turbulence::stats::{TracerRunConfig, run_tracers};
    let flow = ductmix_core::FlowParameters::from_r_lambda(
        1000.0,
        1.64e-5,
        Default::default(),
        Default::default(),
    );
    let m = ductmix_turbulence::ModelParams::from_flow(&flow);
    let n = if smoke { 2000 } else { 20_000 };
    let duration = 2.0 * m.t_l_mean();
    let ratios: &[f64] = if smoke {
        &[1.0, 0.2]
    } else {
        &[4.0, 2.0, 1.0, 0.5, 0.2, 0.1, 0.05, 0.02]
    };
    let eff = (n as f64 * 3.0 * 2.0).sqrt();
    let mut raw = Vec::new();
    for (integ, name) in [
        (Integrator::Exact, "exact"),
        (Integrator::EulerStratonovich, "euler-stratonovich"),
        (Integrator::EulerIto, "euler-ito"),
    ] {
        for &r in ratios {
            let cfg = TracerRunConfig {
                dimension: 3,
                tracers: n,
                duration,
                step: r * m.t_eta_mean(),
                integrator: integ,
                seed: 1,
                model: m,
            };
            let (s, wall) = timed(|| run_tracers(&cfg));
            if s.failure.is_some() || s.nonfinite_count > 0 {
                log::warn!(
                    "accuracy: tracers {name} at h = {r} t_η failed (reported, not plotted)"
                );
                continue;
            }
            raw.push((
                name,
                r,
                s.acceleration_variance_ratio,
                s.velocity_integral_time,
                wall,
            ));
        }
    }
    // The reference integral time: the exact integrator's smallest step.
    let t_ref = raw
        .iter()
        .filter(|x| x.0 == "exact")
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|x| x.3)
        .unwrap_or(f64::NAN);
    let mut out = Vec::new();
    for (name, r, a2, tint, wall) in raw {
        out.push(Point {
            component: "tracers",
            family: format!("{name}, acceleration variance"),
            headline: "acceleration variance / model",
            setting: format!("h = {r} t_η"),
            cost_rank: 1.0 / r,
            value: a2,
            reference: 1.0,
            reference_uncertainty: 0.0,
            value_uncertainty: 2.0 / eff,
            wall,
            against: "analytic",
        });
        out.push(Point {
            component: "tracers",
            family: format!("{name}, velocity integral time"),
            headline: "∫ρ_u dt over 2 T_L",
            setting: format!("h = {r} t_η"),
            cost_rank: 1.0 / r,
            value: tint,
            reference: t_ref,
            reference_uncertainty: 2.0 / eff * t_ref,
            value_uncertainty: 2.0 / eff * tint,
            wall,
            against: "finest",
        });
    }
    out
}

/// Run `scene` with `set` into `sub`, or reuse a finished run of the same
/// configuration in `sub` or in any other directory of the study `dir` (a
/// study can be resumed or re-evaluated without re-running; ladders share
/// rungs). Returns the run's directory and its wall time, or `None` when the
/// run failed (reported); an interrupt stops the study.
fn run_or_reuse(
    scene: &std::path::Path,
    set: Vec<String>,
    sub: PathBuf,
    dir: &std::path::Path,
    label: &str,
    ctl: &RunControl,
) -> Result<Option<(PathBuf, f64)>, StudyError> {
    let want = ductmix_scene::load_scene_file(scene, &set)
        .ok()
        .and_then(|sc| serde_json::to_value(sc).ok());
    let finished = |d: &std::path::Path| -> Option<f64> { finished_with(d, want.as_ref()?) };
    if let Some(w) = finished(&sub) {
        return Ok(Some((sub, w)));
    }
    if let Ok(rd) = std::fs::read_dir(dir) {
        let mut others: Vec<PathBuf> = rd.filter_map(|e| e.ok()).map(|e| e.path()).collect();
        others.sort();
        if let Some((d, w)) = others
            .into_iter()
            .find_map(|d| finished(&d).map(|w| (d, w)))
        {
            return Ok(Some((d, w)));
        }
    }
    let opts = RunOptions {
        scene: Some(scene.to_path_buf()),
        out: Some(sub.clone()),
        set,
        force: true,
        resume: None,
    };
    let (r, wall) = timed(|| run_scene(&opts, ctl));
    match r {
        Err(e @ StudyError::Interrupted(_)) => Err(e),
        Err(e) => {
            log::warn!("accuracy: {label}: {e}");
            Ok(None)
        }
        Ok(_) => Ok(Some((sub, wall))),
    }
}

/// Statistics of a particle run: the tracer-pool size (particles bound to
/// a pool of 0.25 … 4 tracers per particle) on the quickstart scene, the
/// mixing slope against the largest pool with its batch-means uncertainty.
fn pool_sizes(
    a: &AccuracyOptions,
    dir: &std::path::Path,
    ctl: &RunControl,
) -> Result<Vec<Point>, StudyError> {
    let scene = ductmix_core::config_file("configs/quickstart.toml");
    let base = ductmix_scene::load_scene_file(&scene, &[]).map_err(StudyError::from)?;
    let r = ductmix_scene::resolve(&base, scene.parent()).map_err(StudyError::from)?;
    let n = r.mean_particles;
    let factors: &[f64] = if a.smoke {
        &[0.5, 1.0]
    } else {
        &[0.25, 0.5, 1.0, 2.0, 4.0]
    };
    let mut rows = Vec::new();
    for &fct in factors {
        let mut set = vec![
            format!(
                "effects.turbulence.pool_size={}",
                ((fct * n).round() as usize).max(1)
            ),
            "pde.steps=100".to_string(),
        ];
        if a.smoke {
            set.push("domain.length=[0.003, 0.001]".into());
            set.push("time.transits=2".into());
        }
        let Some((sub, wall)) = run_or_reuse(
            &scene,
            set,
            dir.join(format!("pool-{fct}")),
            dir,
            &format!("pool size {fct}"),
            ctl,
        )?
        else {
            continue;
        };
        let s: Value = serde_json::from_str(&std::fs::read_to_string(sub.join("summary.json"))?)
            .unwrap_or_default();
        rows.push((
            fct,
            s["mixing_slope"].as_f64().unwrap_or(f64::NAN),
            s["mixing_slope_stderr"].as_f64().unwrap_or(f64::NAN),
            wall,
        ));
    }
    let Some(&(_, reference, ref_err, _)) = rows.last() else {
        return Ok(Vec::new());
    };
    Ok(rows
        .into_iter()
        .map(|(fct, v, e, wall)| Point {
            component: "statistics",
            family: "tracer pool size (quickstart scene), dΛ/dx".into(),
            headline: "mixing slope dΛ/dx",
            setting: format!("{fct} tracers per particle"),
            cost_rank: fct,
            value: v,
            reference,
            reference_uncertainty: ref_err,
            value_uncertainty: e,
            wall,
            against: "finest",
        })
        .collect())
}

/// Statistics: the number of tracers, the averaging time and the number of
/// independent seeds, for σ_u² and T_L against the model (the exact
/// integrator at h = 0.2 t_η).
fn statistics(smoke: bool) -> Vec<Point> {
    use ductmix_turbulence::Integrator;
    use ductmix_turbulence::stats::{TracerRunConfig, run_tracers};
    let flow = ductmix_core::FlowParameters::from_r_lambda(
        1000.0,
        1.64e-5,
        Default::default(),
        Default::default(),
    );
    let m = ductmix_turbulence::ModelParams::from_flow(&flow);
    let mut out = Vec::new();
    let counts: &[usize] = if smoke {
        &[500, 2000]
    } else {
        &[1000, 4000, 16_000, 64_000, 256_000]
    };
    for &n in counts {
        let cfg = TracerRunConfig {
            dimension: 3,
            tracers: n,
            duration: 2.0 * m.t_l_mean(),
            step: 0.2 * m.t_eta_mean(),
            integrator: Integrator::Exact,
            seed: 2,
            model: m,
        };
        let (s, wall) = timed(|| run_tracers(&cfg));
        out.push(Point {
            component: "statistics",
            family: "tracer count (2 T_L), velocity variance".into(),
            headline: "velocity variance / σ_u²",
            setting: format!("{n} tracers"),
            cost_rank: n as f64,
            value: s.velocity_variance_ratio,
            reference: 1.0,
            reference_uncertainty: 0.0,
            value_uncertainty: (2.0 / (3.0 * n as f64)).sqrt(),
            wall,
            against: "analytic",
        });
    }
    let times: &[f64] = if smoke {
        &[0.5, 1.0]
    } else {
        &[0.5, 1.0, 2.0, 4.0, 8.0]
    };
    for &t in times {
        let cfg = TracerRunConfig {
            dimension: 3,
            tracers: if smoke { 1000 } else { 8000 },
            duration: t * m.t_l_mean(),
            step: 0.2 * m.t_eta_mean(),
            integrator: Integrator::Exact,
            seed: 3,
            model: m,
        };
        let (s, wall) = timed(|| run_tracers(&cfg));
        out.push(Point {
            component: "statistics",
            family: "averaging time (8000 tracers), velocity variance".into(),
            headline: "velocity variance / σ_u²",
            setting: format!("{t} T_L"),
            cost_rank: t,
            value: s.velocity_variance_ratio,
            reference: 1.0,
            reference_uncertainty: 0.0,
            value_uncertainty: (2.0 / (8000.0 * 3.0 * t.max(1.0))).sqrt(),
            wall,
            against: "analytic",
        });
    }
    // Independent seeds: the mean of σ_u² over k runs of 2000 tracers × 2 T_L.
    let seeds: &[usize] = if smoke { &[1, 2] } else { &[1, 2, 4, 8, 16] };
    let mut runs: Vec<(f64, f64)> = Vec::new();
    for k in 0..*seeds.last().unwrap_or(&1) {
        let cfg = TracerRunConfig {
            dimension: 3,
            tracers: if smoke { 500 } else { 2000 },
            duration: 2.0 * m.t_l_mean(),
            step: 0.2 * m.t_eta_mean(),
            integrator: Integrator::Exact,
            seed: 100 + k as u64,
            model: m,
        };
        let (s, wall) = timed(|| run_tracers(&cfg));
        runs.push((s.velocity_variance_ratio, wall));
    }
    for &k in seeds {
        let v = runs[..k].iter().map(|r| r.0).sum::<f64>() / k as f64;
        let wall = runs[..k].iter().map(|r| r.1).sum::<f64>();
        let sd = (runs[..k].iter().map(|r| (r.0 - v).powi(2)).sum::<f64>() / (k.max(2) - 1) as f64)
            .sqrt();
        out.push(Point {
            component: "statistics",
            family: "independent seeds (2000 tracers, 2 T_L each), velocity variance".into(),
            headline: "velocity variance / σ_u²",
            setting: format!("{k} seeds"),
            cost_rank: k as f64,
            value: v,
            reference: 1.0,
            reference_uncertainty: 0.0,
            value_uncertainty: sd / (k as f64).sqrt(),
            wall,
            against: "analytic",
        });
    }
    out
}

/// Mean flow: the grid, per model; laminar against the exact series, the
/// turbulent models against their finest grid.
fn flow(smoke: bool) -> Vec<Point> {
    use ductmix_flow::correlations::laminar_f_re;
    use ductmix_flow::*;
    let grids: &[(usize, usize)] = if smoke {
        &[(6, 10), (12, 20)]
    } else {
        &[(6, 10), (12, 20), (25, 40), (50, 80), (100, 160)]
    };
    let mut out = Vec::new();
    for (model, u, name) in [
        (FlowModel::Laminar, 0.01, "laminar, 0.01 m/s"),
        (
            FlowModel::MixingLength(MixingLength::default()),
            4.26,
            "mixing length, 4.26 m/s",
        ),
        (
            FlowModel::KEpsilon(LaunderSharma::default()),
            4.26,
            "Launder–Sharma k-ε, 4.26 m/s",
        ),
    ] {
        let duct = Duct {
            width: 0.2,
            height: 0.358,
            viscosity: 1.64e-5,
            bulk_velocity: u,
        };
        let mut rows = Vec::new();
        for &(ny, nz) in grids {
            let spec = GridSpec {
                cells_y: ny,
                cells_z: nz,
                first_cell: if u > 1.0 { 6e-5 } else { 1.0 },
            };
            let (s, wall) = timed(|| solve(&duct, &spec, &model, &Controls::default()));
            if let Ok(s) = s {
                rows.push((ny, nz, s.friction_factor(), wall));
            }
        }
        let (reference, against) = match model {
            FlowModel::Laminar => (laminar_f_re(0.2 / 0.358) / duct.reynolds(), "analytic"),
            _ => (rows.last().map(|r| r.2).unwrap_or(f64::NAN), "finest"),
        };
        for (ny, nz, f, wall) in rows {
            out.push(Point::exact(
                "flow",
                name.into(),
                "Darcy friction factor",
                format!("{ny}×{nz} quarter"),
                (ny * nz) as f64,
                f,
                reference,
                against,
                wall,
            ));
        }
    }
    out
}

/// PDE: Δx and Δy on the quickstart box (L_y = 2 mm, L_x = 10 mm, u = 4.26
/// m/s, D = 1e-5 m²/s, 20 boxes); Λ at the outflow slice against the finest
/// grid of both ladders.
fn pde(smoke: bool) -> Vec<Point> {
    use ductmix_analysis::SliceGeometry;
    use ductmix_pde::Marching;
    use ductmix_pde::yardstick::mixing_1d;
    let (lx, ly, u, d) = (0.01, 0.002, 4.26, 1e-5);
    let g = SliceGeometry {
        positions: (0..10).map(|i| (i as f64 + 0.5) * lx / 10.0).collect(),
        width: lx / 20.0,
        ly,
        boxes: 20,
        lz: 1.0,
        boxes_z: 1,
    };
    let lam = |cells: usize, steps: usize| {
        let m = Marching {
            dx: lx / steps as f64,
            start_steps: 4,
        };
        timed(|| {
            mixing_1d(&g, cells, u, d, m)
                .slices
                .last()
                .map(|s| s.lambda)
                .unwrap_or(f64::NAN)
        })
    };
    let (fine_c, fine_s) = if smoke { (200, 400) } else { (3200, 12_800) };
    let (reference, _) = lam(fine_c, fine_s);
    let mut out = Vec::new();
    let cells: &[usize] = if smoke {
        &[20, 40]
    } else {
        &[20, 40, 80, 160, 400, 800, 1600]
    };
    for &c in cells {
        let (v, wall) = lam(c, fine_s);
        out.push(Point::exact(
            "pde",
            format!("Δy ({fine_s} x-steps)"),
            "Λ at the outflow slice",
            format!("{c} cells"),
            c as f64,
            v,
            reference,
            "finest",
            wall,
        ));
    }
    let steps: &[usize] = if smoke {
        &[20, 40]
    } else {
        &[25, 50, 100, 200, 400, 1000, 4000]
    };
    for &s in steps {
        let (v, wall) = lam(fine_c, s);
        out.push(Point::exact(
            "pde",
            format!("Δx ({fine_c} cells)"),
            "Λ at the outflow slice",
            format!("{s} x-steps"),
            s as f64,
            v,
            reference,
            "finest",
            wall,
        ));
    }
    out
}

/// Particles: the DEM step (t_c/5 … t_c/40) and the stiffness k (0.25 … 4
/// N/m, step t_c(k)/20) on the scene at each Rλ; the mixing slope and x_90
/// against the finest (smallest step, stiffest contact) with its batch-means
/// uncertainty.
/// The work-precision family of the multi-rate scheme's macro step.
const MACRO_FAMILY: &str = "multi-rate macro step (dt = t_c/20)";

fn particles(
    a: &AccuracyOptions,
    dir: &std::path::Path,
    ctl: &RunControl,
) -> Result<Vec<Point>, StudyError> {
    let mut out = Vec::new();
    let base = ductmix_scene::load_scene_file(&a.scene, &[]).map_err(StudyError::from)?;
    let mass = ductmix_scene::resolve(&base, a.scene.parent())
        .map_err(StudyError::from)?
        .mass;
    let t_c = |k: f64| std::f64::consts::PI * (0.5 * mass / k).sqrt();
    // The ladders; below Rλ = 500 a transit is 3-10× longer, so the finest
    // rungs there are t_c/20 and k = 1 N/m (the paper's contact).
    let ladder = |rl: f64| -> Vec<(String, f64, Vec<String>)> {
        let mut sets = Vec::new();
        let divisors: &[f64] = if a.smoke {
            &[10.0, 20.0]
        } else if rl < 500.0 {
            &[5.0, 10.0, 20.0]
        } else {
            &[5.0, 10.0, 20.0, 40.0]
        };
        for &dv in divisors {
            sets.push((
                "time step (k = 1 N/m)".to_string(),
                dv,
                vec![format!("time.step={:e}", t_c(1.0) / dv)],
            ));
        }
        let ks: &[f64] = if a.smoke {
            &[1.0, 2.0]
        } else if rl < 500.0 {
            &[0.25, 1.0]
        } else {
            &[0.25, 1.0, 4.0]
        };
        for &k in ks {
            sets.push((
                "contact stiffness (step t_c/20)".to_string(),
                k,
                vec![
                    format!("effects.collisions.stiffness={k:e}"),
                    format!("time.step={:e}", t_c(k) / 20.0),
                ],
            ));
        }
        // The multi-rate macro step, from the largest H down to H = dt (the
        // fixed step bit for bit, the reference); the rank is dt/H.
        let ratios: &[u64] = if a.smoke {
            &[64, 1]
        } else {
            &[1000, 256, 64, 16, 1]
        };
        for &h in ratios {
            sets.push((
                MACRO_FAMILY.to_string(),
                1.0 / h as f64,
                vec![
                    "time.scheme=multi-rate".to_string(),
                    format!("time.max_step_ratio={h}"),
                ],
            ));
        }
        sets
    };
    for &rl in &a.r_lambda {
        let mut results: Vec<(String, f64, String, f64, f64, f64, f64)> = Vec::new();
        for (family, param, set) in &ladder(rl) {
            let mut set = set.clone();
            if family != MACRO_FAMILY {
                // The step and stiffness families measure the fixed step:
                // "auto" would switch to multi-rate as the step shrinks.
                set.push("time.scheme=fixed".into());
            }
            set.push(format!("flow.r_lambda={rl}"));
            set.push("time.transits=2".into());
            if a.smoke {
                set.push("domain.length=[0.003, 0.001]".into());
                set.push("analysis.slices=6".into());
                set.push("analysis.boxes=10".into());
            }
            let sub = dir.join(format!(
                "particles-rl{rl}-{}-{param}",
                if family.starts_with("time") {
                    "dt"
                } else if family == MACRO_FAMILY {
                    "h"
                } else {
                    "k"
                }
            ));
            let label = format!("particles Rλ = {rl}, {family} {param}");
            let Some((sub, wall)) = run_or_reuse(&a.scene, set, sub, dir, &label, ctl)? else {
                continue;
            };
            let s: Value =
                serde_json::from_str(&std::fs::read_to_string(sub.join("summary.json"))?)
                    .unwrap_or_default();
            let f = |k: &str| s[k].as_f64().unwrap_or(f64::NAN);
            // x_90 where Λ reaches 0.9 n_s; where Λ stays below it in the
            // box, where the linear fit reaches it.
            let mut x90 = f("mixing_length_90");
            let fit_table = if x90.is_finite() {
                None
            } else {
                ductmix_core::output::CsvTable::read(&sub.join("lambda.csv")).ok()
            };
            if let Some(t) = fit_table {
                let (x, fit) = (
                    t.column("x").unwrap_or_default(),
                    t.column("lambda_fit").unwrap_or_default(),
                );
                let boxes = if a.smoke {
                    10.0
                } else {
                    base.analysis.boxes as f64
                };
                if let (Some(x0), Some(f0)) = (x.first(), fit.first()) {
                    let slope = f("mixing_slope");
                    x90 = (0.9 * boxes - (f0 - slope * x0)) / slope;
                }
            }
            results.push((
                family.clone(),
                *param,
                format!("{family}: {param}"),
                f("mixing_slope"),
                f("mixing_slope_stderr"),
                x90,
                wall,
            ));
        }
        for family in [
            "time step (k = 1 N/m)",
            "contact stiffness (step t_c/20)",
            MACRO_FAMILY,
        ] {
            let rows: Vec<_> = results.iter().filter(|r| r.0 == family).collect();
            // The finest: the smallest step, the stiffest contact (last rung).
            let Some(fine) = rows.last() else { continue };
            for r in &rows {
                let setting = if family.starts_with("time") {
                    format!("dt = t_c/{}", r.1)
                } else if family == MACRO_FAMILY {
                    format!("H ≤ {} dt", (1.0 / r.1).round())
                } else {
                    format!("k = {} N/m", r.1)
                };
                out.push(Point {
                    component: "particles",
                    family: format!("Rλ = {rl}, {family}, dΛ/dx"),
                    headline: "mixing slope dΛ/dx",
                    setting: setting.clone(),
                    cost_rank: r.1,
                    value: r.3,
                    reference: fine.3,
                    reference_uncertainty: fine.4,
                    value_uncertainty: r.4,
                    wall: r.6,
                    against: "finest",
                });
                out.push(Point::exact(
                    "particles",
                    format!("Rλ = {rl}, {family}, x_90"),
                    "x_90 (fit-extrapolated)",
                    setting,
                    r.1,
                    r.5,
                    fine.5,
                    "finest",
                    r.6,
                ));
            }
        }
    }
    Ok(out)
}

/// Run the work-precision ladders of `a.component` into `a.out`; returns
/// the cheapest rung of every family within 1, 5 and 10 %, as text.
pub fn accuracy(a: &AccuracyOptions, ctl: &RunControl) -> Result<String, StudyError> {
    let comps = a.component.names();
    // Passes over different components share a directory: each writes its
    // own accuracy-<component>.csv and figure, and the summary keeps the
    // components of earlier passes.
    let config = json!({ "smoke": a.smoke, "scene": a.scene, "r_lambda": a.r_lambda });
    let out = OutDir::prepare(&a.out, "accuracy", "accuracy", &config, &[], a.force, false)?;
    let mut points = Vec::new();
    for c in &comps {
        if a.reevaluate {
            points.extend(load_points(&out.dir.join(format!("accuracy-{c}.csv")))?);
            continue;
        }
        ctl.check("the accuracy study")?;
        log::info!("accuracy: {c} …");
        let p = match *c {
            "tracers" => tracers(a.smoke),
            "statistics" => {
                let mut v = statistics(a.smoke);
                v.extend(pool_sizes(a, &out.dir, ctl)?);
                v
            }
            "flow" => flow(a.smoke),
            "pde" => pde(a.smoke),
            _ => particles(a, &out.dir, ctl)?,
        };
        points.extend(p);
    }
    // CSV per component, and all components of this directory together.
    const HEADER: &str = "component,family,headline,setting,value,reference,against,reference_uncertainty,value_uncertainty,relative_error,wall_time_s,cost_rank\n";
    fn row(p: &Point) -> String {
        format!(
            "{},\"{}\",\"{}\",\"{}\",{:e},{:e},{},{:e},{:e},{:e},{:e},{:e}\n",
            p.component,
            p.family,
            p.headline,
            p.setting,
            p.value,
            p.reference,
            p.against,
            p.reference_uncertainty,
            p.value_uncertainty,
            p.error(),
            p.wall,
            p.cost_rank
        )
    }
    for c in &comps {
        let mut csv = String::from(HEADER);
        for p in points.iter().filter(|p| p.component == *c) {
            csv.push_str(&row(p));
        }
        write_atomic(&out.dir.join(format!("accuracy-{c}.csv")), csv.as_bytes())?;
    }
    let mut csv = String::from(HEADER);
    for c in ["tracers", "statistics", "flow", "pde", "particles"] {
        if let Ok(t) = std::fs::read_to_string(out.dir.join(format!("accuracy-{c}.csv"))) {
            csv.extend(t.lines().skip(1).map(|l| format!("{l}\n")));
        }
    }
    write_atomic(&out.dir.join("accuracy.csv"), csv.as_bytes())?;
    // One work-precision figure per component; the cheapest rung within
    // 1/5/10 % per family.
    let mut summary: serde_json::Map<String, Value> =
        std::fs::read_to_string(out.dir.join("summary.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or_default();
    for c in &comps {
        let mine: Vec<&Point> = points.iter().filter(|p| p.component == *c).collect();
        if mine.is_empty() {
            continue;
        }
        let mut fams: Vec<String> = mine.iter().map(|p| p.family.clone()).collect();
        let mut seen = std::collections::HashSet::new();
        fams.retain(|f| seen.insert(f.clone()));
        let mut fig = Figure::new(
            &{
                let mut h: Vec<&str> = mine.iter().map(|p| p.headline).collect();
                h.sort();
                h.dedup();
                format!("Work-precision: {c} ({})", h.join("; "))
            },
            &format!(
                "ductmix accuracy — error against {} — ductmix {}",
                mine[0].against,
                ductmix_core::VERSION
            ),
            "wall time [s]",
            "relative error",
        );
        fig.log_x = true;
        fig.log_y = true;
        let mut fam_summary = serde_json::Map::new();
        for f in &fams {
            let mut rows: Vec<&&Point> = mine.iter().filter(|p| &p.family == f).collect();
            rows.sort_by(|x, y| x.cost_rank.total_cmp(&y.cost_rank));
            fig.series.push(Series::line(
                f,
                rows.iter().map(|p| (p.wall, p.error())).collect(),
            ));
            let cheapest = |tol: f64| {
                rows.iter()
                    .filter(|p| p.error_bound() <= tol)
                    .min_by(|x, y| x.wall.total_cmp(&y.wall))
                    .map(|p| json!({ "setting": p.setting, "error": p.error(), "error_bound": p.error_bound(), "wall_time_s": p.wall }))
                    .unwrap_or(Value::Null)
            };
            let noise = rows
                .last()
                .map(|p| p.reference_uncertainty / p.reference.abs())
                .unwrap_or(0.0);
            fam_summary.insert(
                f.clone(),
                json!({
                    "within_1_percent": cheapest(0.01),
                    "within_5_percent": cheapest(0.05),
                    "within_10_percent": cheapest(0.10),
                    "reference": rows.last().map(|p| p.reference),
                    "reference_relative_uncertainty": noise,
                    "against": rows.last().map(|p| p.against),
                }),
            );
        }
        fig.write(&out.dir.join(format!("work_precision_{c}.svg")))
            .map_err(StudyError::Io)?;
        summary.insert(c.to_string(), Value::Object(fam_summary));
    }
    let mut text = String::new();
    for (c, v) in &summary {
        text.push_str(&format!("{c}:\n"));
        if let Value::Object(m) = v {
            for (f, s) in m {
                let show = |k: &str| s[k]["setting"].as_str().unwrap_or("—").to_string();
                text.push_str(&format!(
                    "  {f}: 1 % {}, 5 % {}, 10 % {}\n",
                    show("within_1_percent"),
                    show("within_5_percent"),
                    show("within_10_percent")
                ));
            }
        }
    }
    out.finish(&Value::Object(summary), "ok")?;
    Ok(text)
}
