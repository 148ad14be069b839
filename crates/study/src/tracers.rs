//! `ductmix tracers`: free tracers of the stochastic model and their statistics.

use crate::checkpoint::{self, CHECKPOINT_FILE, CheckpointKind};
use crate::control::RunControl;
use crate::error::StudyError;
use crate::outdir::OutDir;
use ductmix_core::output::CsvTable;
use ductmix_core::{DuctGeometry, FlowParameters, ModelConstants};
use ductmix_figures::FigureSpec;
use ductmix_turbulence::stats::{TracerRunConfig, frozen_correlations, la_porta_pdf, model_pdf};
use ductmix_turbulence::{Integrator, ModelParams};
use serde_json::json;
use std::path::PathBuf;

#[derive(Debug, Clone)]
pub struct TracerOptions {
    /// Rλ (the paper's duct and air give σ_u, ⟨ε⟩ by eqs. 13-16).
    pub r_lambda: f64,
    pub dimension: usize,
    pub tracers: usize,
    /// Simulated time [s]; default 5 T_L(⟨ε⟩).
    pub duration: Option<f64>,
    /// Step [s]; default 0.2 t_η(⟨ε⟩).
    pub step: Option<f64>,
    /// The integrator of eq. 12.
    pub integrator: Integrator,
    pub seed: u64,
    pub out: PathBuf,
    /// Overwrite an --out directory that holds another configuration.
    pub force: bool,
    /// Continue from the checkpoint in --out (the same arguments are required:
    /// a different configuration is refused with the differing keys named).
    pub resume: bool,
    /// Wall-clock seconds between checkpoints (300 in the command line: a
    /// lost interval costs at most five minutes).
    pub checkpoint_every: f64,
}

/// Advance a tracer run to the end, checkpointing every `interval` wall
/// seconds and when a stop is requested (bit-identical continuation).
fn drive<const D: usize>(
    cfg: &TracerRunConfig,
    out: &mut OutDir,
    resume: bool,
    interval: f64,
    ctl: &RunControl,
) -> Result<ductmix_turbulence::stats::TracerStats, StudyError> {
    use ductmix_turbulence::stats::TracerRun;
    let ck = out.path(CHECKPOINT_FILE);
    let mut run = if resume {
        let bytes = std::fs::read(&ck).map_err(|e| {
            StudyError::Input(format!(
                "invalid value for `--resume`: no checkpoint in {} ({e})",
                out.dir.display()
            ))
        })?;
        let what = "`--resume`";
        let v = checkpoint::verify(&bytes, what)?;
        if v.dimension != D {
            return Err(StudyError::Input(format!(
                "invalid value for `--resume`: the checkpoint in {} is not a {D}D tracer run",
                out.dir.display()
            )));
        }
        let run: TracerRun<D> = checkpoint::decode(&v, CheckpointKind::TracerRun, what)?;
        let (x, y) = (
            serde_json::to_value(&run.cfg).unwrap_or_default(),
            serde_json::to_value(cfg).unwrap_or_default(),
        );
        if x != y {
            let keys: Vec<String> = x
                .as_object()
                .into_iter()
                .flatten()
                .filter(|(k, v)| y.get(k.as_str()) != Some(*v))
                .map(|(k, _)| k.clone())
                .collect();
            return Err(StudyError::Input(format!(
                "invalid value for `--resume`: the arguments differ from the checkpoint's in {}",
                keys.join(", ")
            )));
        }
        run
    } else {
        TracerRun::<D>::new(cfg.clone())
    };
    let mut last = std::time::Instant::now();
    while !run.is_done() {
        let interrupted = ctl.stop_requested();
        if interrupted || last.elapsed().as_secs_f64() >= interval {
            let written = checkpoint::write(&ck, CheckpointKind::TracerRun, D, &run);
            last = std::time::Instant::now();
            match written {
                Err(e) if interrupted => {
                    out.mark("interrupted")?;
                    return Err(e);
                }
                Err(e) => log::warn!(
                    "the periodic checkpoint could not be written ({e}); the previous one is intact, the run goes on"
                ),
                Ok(()) => {}
            }
            if interrupted {
                out.mark("interrupted")?;
                return Err(StudyError::Interrupted(format!(
                    "interrupted at step {} of {}: checkpoint written; continue with the same arguments and --resume",
                    run.step, run.steps
                )));
            }
        }
        run.advance(20);
        ctl.progress.tick("tracers", run.step, run.steps);
    }
    let _ = std::fs::remove_file(&ck);
    Ok(run.finish())
}

/// Run free tracers and write their statistics; returns the headline.
pub fn tracers(a: &TracerOptions, ctl: &RunControl) -> Result<String, StudyError> {
    let bad = |k: &str, v: String, why: &str| {
        StudyError::Input(format!("invalid value for `{k}` = {v}: {why}"))
    };
    if !(a.r_lambda.is_finite() && a.r_lambda > 3.4) {
        return Err(bad(
            "--rl",
            a.r_lambda.to_string(),
            "must be > 3.4 (σ_χ² = −0.354 + 0.289 ln Rλ must be positive)",
        ));
    }
    if a.dimension != 2 && a.dimension != 3 {
        return Err(bad(
            "--dimension",
            a.dimension.to_string(),
            "must be 2 or 3",
        ));
    }
    if a.tracers == 0 || a.tracers > 20_000_000 {
        return Err(bad(
            "--tracers",
            a.tracers.to_string(),
            "must be in 1..=2e7",
        ));
    }
    let integrator = a.integrator;
    let flow = FlowParameters::from_r_lambda(
        a.r_lambda,
        1.64e-5,
        DuctGeometry::default(),
        ModelConstants::default(),
    );
    let model = ModelParams::from_flow(&flow);
    let step = a.step.unwrap_or(0.2 * model.t_eta_mean());
    let duration = a.duration.unwrap_or(5.0 * model.t_l_mean());
    if !(step.is_finite() && step > 0.0) {
        return Err(bad("--step", step.to_string(), "must be > 0"));
    }
    if !(duration.is_finite() && duration >= step) {
        return Err(bad(
            "--duration",
            duration.to_string(),
            "must be at least one step",
        ));
    }
    let steps = duration / step;
    if steps * a.tracers as f64 > 5e11 || steps > 5e6 {
        return Err(bad(
            "--duration",
            duration.to_string(),
            &format!(
                "needs {steps:.3e} steps of {} tracers: too long for one run",
                a.tracers
            ),
        ));
    }
    let cfg = TracerRunConfig {
        dimension: a.dimension,
        tracers: a.tracers,
        duration,
        step,
        integrator,
        seed: a.seed,
        model,
    };
    let config = serde_json::to_value(&cfg).map_err(|e| StudyError::Io(e.to_string()))?;
    let mut out = OutDir::prepare(
        &a.out,
        "tracers",
        "tracers",
        &config,
        &[format!(
            "turbulence: reynolds, integrator {}",
            integrator.name()
        )],
        a.force || a.resume,
        !a.resume,
    )?;
    out.annotate(
        "flow_parameters",
        serde_json::to_value(flow).unwrap_or_default(),
    );
    let t0 = std::time::Instant::now();
    let s = match a.dimension {
        2 => drive::<2>(&cfg, &mut out, a.resume, a.checkpoint_every, ctl)?,
        _ => drive::<3>(&cfg, &mut out, a.resume, a.checkpoint_every, ctl)?,
    };
    let wall = t0.elapsed().as_secs_f64();
    let caption = format!(
        "tracers Rλ = {}, {}D, seed {}, {} tracers, h = {:.3e} s, {} — ductmix {}",
        a.r_lambda,
        a.dimension,
        a.seed,
        a.tracers,
        step,
        integrator.name(),
        ductmix_core::VERSION
    );
    // CSVs and figures.
    let (tl, te) = (model.t_l_mean(), model.t_eta_mean());
    let mut corr = CsvTable::new(&[
        "lag_s",
        "lag_tau_eta",
        "rho_u",
        "rho_a",
        "rho_u_frozen",
        "rho_a_frozen",
    ]);
    for r in &s.correlations {
        let (fu, fa) = frozen_correlations(tl, te, r[0]);
        corr.push(vec![r[0], r[0] / model.tau_eta(), r[1], r[2], fu, fa]);
    }
    let fig =
        |csv: &str, title: &str, x: &str, xl: &str, yl: &str, curves: &[(&str, &str, bool)]| {
            FigureSpec::xy(csv, title, &caption, x, xl, yl, curves)
        };
    let ferr = |e: String| StudyError::Io(e);
    fig(
        "correlations.csv",
        "Velocity and acceleration autocorrelation",
        "lag_tau_eta",
        "s / τ_η",
        "ρ(s)",
        &[
            ("rho_u", "ρ_u (model)", false),
            ("rho_u_frozen", "ρ_u frozen ε", false),
            ("rho_a", "ρ_a (model)", false),
            ("rho_a_frozen", "ρ_a frozen ε", false),
        ],
    )
    .write_all(&out.dir, "correlations", &corr)
    .map_err(ferr)?;
    let mut pdf = CsvTable::new(&["a_std", "pdf", "la_porta", "model_lognormal"]);
    for p in &s.pdf {
        pdf.push(vec![
            p[0],
            p[1],
            la_porta_pdf(p[0]),
            model_pdf(p[0], model.s2()),
        ]);
    }
    let mut f = fig(
        "acceleration_pdf.csv",
        "Standardised acceleration PDF",
        "a_std",
        "a / a_rms",
        "P",
        &[
            ("pdf", "simulated", true),
            ("la_porta", "La Porta et al. 2001 fit (Rλ = 970)", false),
            ("model_lognormal", "model: log-normal mixture", false),
        ],
    );
    f.log_y = true;
    f.write_all(&out.dir, "acceleration_pdf", &pdf)
        .map_err(ferr)?;
    let mut msd = CsvTable::new(&["t", "msd", "ballistic", "diffusive"]);
    let tint = s.velocity_integral_time * tl;
    for r in s.msd.iter().skip(1) {
        msd.push(vec![
            r[0],
            r[1],
            model.sigma_u.powi(2) * r[0] * r[0],
            2.0 * model.sigma_u.powi(2) * tint * r[0],
        ]);
    }
    let mut f = fig(
        "msd.csv",
        "Lateral mean-squared displacement",
        "t",
        "t [s]",
        "⟨y²⟩ [m²]",
        &[
            ("msd", "tracers", false),
            ("ballistic", "Taylor ballistic σ_u² t²", false),
            ("diffusive", "Taylor diffusive 2σ_u² T_int t", false),
        ],
    );
    f.log_x = true;
    f.log_y = true;
    f.vlines = vec![(
        flow.transit_time(0.025),
        "transit of the paper's 2D box".into(),
    )];
    f.write_all(&out.dir, "msd", &msd).map_err(ferr)?;
    let mut cond = CsvTable::new(&["z_low", "z_high", "samples", "a2_ratio", "kurtosis"]);
    for b in &s.conditional {
        cond.push(vec![
            b.z_low,
            b.z_high,
            b.samples,
            b.acceleration_variance_ratio,
            b.kurtosis,
        ]);
    }
    cond.write(&out.path("conditional.csv"))?;
    let mut summary = serde_json::to_value(&s).map_err(|e| StudyError::Io(e.to_string()))?;
    summary["tracer_steps"] = json!(s.steps as f64 * a.tracers as f64);
    summary["tracer_steps_per_second"] = json!(s.steps as f64 * a.tracers as f64 / wall);
    summary["step"] = json!(step);
    summary["duration"] = json!(duration);
    summary["lagrangian_time"] = json!(tl);
    summary["kolmogorov_time"] = json!(model.tau_eta());
    summary["model_t_eta"] = json!(te);
    summary["model_flatness"] = json!(ductmix_turbulence::stats::model_flatness(model.s2()));
    let status = if s.failure.is_some() { "failed" } else { "ok" };
    out.finish(&summary, status)?;
    if let Some(f) = s.failure {
        return Err(StudyError::Numerical(format!(
            "{f} (statistics up to the failure are in {})",
            a.out.display()
        )));
    }
    Ok(format!(
        "tracers: ⟨u²⟩/σ_u² = {:.4}, a0,eff = {:.3}, flatness = {:.1}, zero crossing = {:.2} τ_η, T_int = {:.2} T_L; results in {}",
        s.velocity_variance_ratio,
        s.a0_effective,
        s.acceleration_flatness,
        s.acceleration_zero_crossing,
        s.velocity_integral_time,
        a.out.display()
    ))
}
