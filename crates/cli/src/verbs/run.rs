//! `ductmix run SCENE --out DIR`: run a particle scene to the end.

use crate::common::{CliError, OutDir, Progress, load_resolved};
use clap::Args;
use ductmix_analysis::{MixingAccumulator, MsdAccumulator, SliceGeometry};
use ductmix_core::output::{CsvTable, write_atomic};
use ductmix_dem::World;
use ductmix_figures::FigureSpec;
use ductmix_scene::{Resolved, Scene, load_scene_file};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

#[derive(Args, Debug)]
pub struct RunArgs {
    /// The scene (with --resume: optional, and checked against the checkpoint's).
    pub scene: Option<PathBuf>,
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Overwrite an --out directory that holds another scene's results.
    #[arg(long)]
    pub force: bool,
    /// Continue the run in DIR from its latest checkpoint (bit-identical to
    /// an uninterrupted run, at any thread count).
    #[arg(long, value_name = "DIR")]
    pub resume: Option<PathBuf>,
    /// Wall-clock seconds between checkpoints (overrides output.checkpoint_interval).
    #[arg(long, value_name = "SECONDS")]
    pub checkpoint_every: Option<f64>,
}

/// Everything a run needs to continue exactly: the scene, the world (particles,
/// tracers and their random streams, neighbour list), the accumulators and
/// the step reached. Written with postcard (bit-exact, NaN included).
#[derive(Serialize, Deserialize)]
struct RunState<const D: usize> {
    /// The scene as JSON (the scene's optional fields are skipped when
    /// absent, which a non-self-describing format cannot read back).
    scene: String,
    base_dir: Option<PathBuf>,
    step: u64,
    world: World<D>,
    mixing: MixingAccumulator,
    msd: MsdAccumulator,
    series: CsvTable,
    count_sum: f64,
    count_n: f64,
    snap_no: usize,
}

const CHECKPOINT: &str = "checkpoint.bin";

fn write_checkpoint<const D: usize>(dir: &Path, state: &RunState<D>) -> Result<(), CliError> {
    let mut bytes = vec![D as u8];
    bytes.extend(postcard::to_stdvec(state).map_err(|e| CliError::Io(format!("checkpoint: {e}")))?);
    // Temporary name, sync, rename: the previous checkpoint stays until the new one is complete.
    write_atomic(&dir.join(CHECKPOINT), &bytes)?;
    Ok(())
}

/// Keys whose values differ between two scenes (output settings excepted).
fn differing_keys(a: &Value, b: &Value, prefix: &str, out: &mut Vec<String>) {
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                if p == "output" {
                    continue;
                }
                differing_keys(
                    x.get(k).unwrap_or(&Value::Null),
                    y.get(k).unwrap_or(&Value::Null),
                    &p,
                    out,
                );
            }
        }
        _ if a != b => out.push(format!("{prefix} ({a} in the checkpoint, {b} now)")),
        _ => {}
    }
}

pub fn run(a: RunArgs) -> Result<(), CliError> {
    if let Some(dir) = a.resume.clone() {
        return resume(a, &dir);
    }
    let scene_path = a
        .scene
        .clone()
        .ok_or_else(|| CliError::Input("`ductmix run` needs a SCENE (or --resume DIR)".into()))?;
    let out_dir = a
        .out
        .clone()
        .ok_or_else(|| CliError::Input("`ductmix run` needs --out DIR".into()))?;
    let r = load_resolved(&scene_path, &a.set)?;
    let out = prepare_out(&r, &out_dir, a.force)?;
    let base = scene_path.parent().map(|p| p.to_path_buf());
    match r.scene.dimension {
        2 => run_d::<2>(&r, out, None, base, a.checkpoint_every),
        _ => run_d::<3>(&r, out, None, base, a.checkpoint_every),
    }
}

fn resume(a: RunArgs, dir: &Path) -> Result<(), CliError> {
    let path = dir.join(CHECKPOINT);
    let bytes = std::fs::read(&path).map_err(|e| {
        CliError::Input(format!(
            "invalid value for `--resume` = {}: no checkpoint ({e}); a finished run keeps none",
            dir.display()
        ))
    })?;
    let bad = |e: postcard::Error| {
        CliError::Input(format!(
            "invalid value for `--resume` = {}: unreadable checkpoint: {e}",
            dir.display()
        ))
    };
    match bytes.first() {
        Some(2) => {
            let st: RunState<2> = postcard::from_bytes(&bytes[1..]).map_err(bad)?;
            resume_d(a, dir, st)
        }
        Some(3) => {
            let st: RunState<3> = postcard::from_bytes(&bytes[1..]).map_err(bad)?;
            resume_d(a, dir, st)
        }
        _ => Err(CliError::Input(format!(
            "invalid value for `--resume` = {}: not a ductmix checkpoint",
            dir.display()
        ))),
    }
}

fn resume_d<const D: usize>(a: RunArgs, dir: &Path, st: RunState<D>) -> Result<(), CliError> {
    if let Some(scene_path) = &a.scene {
        let given = load_scene_file(scene_path, &a.set)?;
        let (x, y) = (
            serde_json::from_str::<Value>(&st.scene).unwrap_or_default(),
            serde_json::to_value(&given).unwrap_or_default(),
        );
        let mut diff = Vec::new();
        differing_keys(&x, &y, "", &mut diff);
        if !diff.is_empty() {
            return Err(CliError::Input(format!(
                "invalid value for `--resume` = {}: the scene differs from the checkpoint's in {}; only output settings may change",
                dir.display(),
                diff.join(", ")
            )));
        }
    }
    let scene: Scene = serde_json::from_str(&st.scene).map_err(|e| {
        CliError::Input(format!(
            "invalid value for `--resume` = {}: checkpoint scene: {e}",
            dir.display()
        ))
    })?;
    let r = ductmix_scene::resolve(&scene, st.base_dir.as_deref())?;
    let out = prepare_out(&r, dir, false)?;
    let base = st.base_dir.clone();
    run_d::<D>(&r, out, Some(st), base, a.checkpoint_every)
}

fn prepare_out(r: &Resolved, dir: &Path, force: bool) -> Result<OutDir, CliError> {
    let config = serde_json::to_value(&r.scene).map_err(|e| CliError::Io(e.to_string()))?;
    let mut out = OutDir::prepare(dir, "run", &r.scene.name, &config, &r.effects_on, force)?;
    out.annotate("resolved", json!({
        "dt": r.dt, "steps": r.steps, "duration": r.duration, "mass": r.mass,
        "mass_2d_convention": format!("{:?}", r.scene.particles.mass_2d),
        "mean_particles": r.mean_particles, "pool_size": r.pool_size, "tracer_step": r.tracer_step,
        "flow_parameters": r.params, "warnings": r.warnings,
    }));
    Ok(out)
}

fn run_d<const D: usize>(
    r: &Resolved,
    mut out: OutDir,
    state: Option<RunState<D>>,
    base_dir: Option<PathBuf>,
    checkpoint_every: Option<f64>,
) -> Result<(), CliError> {
    let s = &r.scene;
    let lx = s.domain.length[0];
    let ly = s.domain.length[1];
    let lz = if D == 3 { s.domain.length[2] } else { 1.0 };
    let an = &s.analysis;
    let positions = an.slice_positions.clone().unwrap_or_else(|| {
        (0..an.slices)
            .map(|i| (i as f64 + 0.5) * lx / an.slices as f64)
            .collect()
    });
    let width = an.slice_width.unwrap_or(lx / (2.0 * an.slices as f64));
    let geometry = SliceGeometry {
        positions,
        width,
        ly,
        boxes: an.boxes,
        lz,
        boxes_z: an.boxes_z,
    };
    // A duct scene: solve its mean flow first (deterministic, so a resumed
    // run re-attaches the same field).
    let duct = match &r.duct_flow {
        Some(_) => {
            let (input, sol, field) = super::flow::duct_input::<D>(r)?;
            let fdir = out.dir.join("flow");
            std::fs::create_dir_all(&fdir)?;
            let cap = format!("{} — mean flow — ductmix {}", s.name, ductmix_core::VERSION);
            super::flow::write_flow_outputs(&fdir, &sol, &cap, false)?;
            out.annotate("mean_flow", super::flow::flow_summary(&sol));
            out.annotate(
                "duct_coupling",
                json!({
                    "inflow_rate_per_s": input.inflow_rate,
                    "inflow_u_max": input.inflow_u_max,
                    "tracer_step": input.tracer_step,
                }),
            );
            Some((input, sol, field))
        }
        None => None,
    };
    let mut st = match state {
        Some(mut st) => {
            if let Some((input, _, _)) = &duct {
                st.world.attach_field(input.field.clone());
            }
            st
        }
        None => RunState {
            scene: serde_json::to_string(s).map_err(|e| CliError::Io(e.to_string()))?,
            base_dir,
            step: 0,
            world: ductmix_dem::world_with_duct(r, duct.as_ref().map(|d| &d.0))
                .map_err(CliError::Input)?,
            mixing: MixingAccumulator::new(geometry, an.batches),
            msd: MsdAccumulator::new(r.transit_time.min(r.duration), 40),
            series: CsvTable::new(&[
                "t",
                "particles",
                "volume_fraction",
                "kinetic_energy",
                "contacts_per_particle",
                "max_overlap_ratio",
            ]),
            count_sum: 0.0,
            count_n: 0.0,
            snap_no: 0,
        },
    };
    if duct.is_some()
        && st.world.outflow_counts.is_empty()
        && s.domain.faces.x_max == ductmix_scene::Face::Outflow
    {
        st.world.outflow_counts = vec![0; an.boxes];
        st.world.outflow_since = an.warmup_transits * r.transit_time;
    }
    let RunState {
        scene: st_scene,
        base_dir: st_base,
        mut step,
        world: mut w,
        mut mixing,
        mut msd,
        mut series,
        mut count_sum,
        mut count_n,
        mut snap_no,
    } = st;
    let warm = an.warmup_transits * r.transit_time;
    let warm_steps = if warm.is_finite() {
        (warm / r.dt).ceil() as u64
    } else {
        0
    };
    let measured = r.steps.saturating_sub(warm_steps).max(1);
    let rows = s.output.time_series_rows.max(1) as u64;
    let row_every = (r.steps / rows).max(1);
    let snap_every = if s.output.snapshots > 0 {
        (r.steps / s.output.snapshots as u64).max(1)
    } else {
        u64::MAX
    };
    let caption = format!(
        "{} — seed {}, {}D, Rλ = {}, ρv = {} — ductmix {}",
        s.name,
        s.seed,
        D,
        r.params.r_lambda,
        s.particles.volume_fraction,
        ductmix_core::VERSION
    );
    let mut progress = Progress::new("run");
    let t0 = std::time::Instant::now();
    let mut failure = None;
    // Checkpoints: periodically (wall clock) and on SIGINT or SIGTERM.
    let interval = checkpoint_every.unwrap_or(s.output.checkpoint_interval);
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let _ = signal_hook::flag::register(sig, std::sync::Arc::clone(&stop));
    }
    let mut last_ckpt = std::time::Instant::now();
    // Advance in runs of steps up to the next step that samples, writes a
    // row or a snapshot (at most 1000 steps, for the progress report), so
    // that the world can fuse the end of one step with the start of the next.
    let next_multiple = |s: u64, every: u64| {
        if every == u64::MAX {
            u64::MAX
        } else {
            (s / every + 1) * every
        }
    };
    while step < r.steps {
        let interrupted = stop.load(std::sync::atomic::Ordering::Relaxed);
        if interrupted || last_ckpt.elapsed().as_secs_f64() >= interval {
            let state = RunState {
                scene: st_scene.clone(),
                base_dir: st_base.clone(),
                step,
                world: w,
                mixing,
                msd,
                series,
                count_sum,
                count_n,
                snap_no,
            };
            write_checkpoint(&out.dir, &state)?;
            RunState {
                world: w,
                mixing,
                msd,
                series,
                ..
            } = state;
            last_ckpt = std::time::Instant::now();
            if interrupted {
                out.mark("interrupted")?;
                return Err(CliError::Interrupted(format!(
                    "interrupted at step {step} of {}: checkpoint written; continue with `ductmix run --resume {}`",
                    r.steps,
                    out.dir.display()
                )));
            }
        }
        let mut next = (step + 1000).min(r.steps);
        next = next
            .min(next_multiple(step, row_every))
            .min(next_multiple(step, snap_every));
        next = next.min(next_multiple(step.max(warm_steps), an.sample_every));
        if let Err(f) = w.advance(next - step) {
            failure = Some(f);
            break;
        }
        step = next;
        if step > warm_steps && step % an.sample_every == 0 {
            let batch = (((step - warm_steps - 1) * an.batches as u64) / measured)
                .min(an.batches as u64 - 1) as usize;
            let it = (0..w.p.len())
                .filter(|&i| w.p.alive[i] && w.p.species[i] != 0)
                .map(|i| {
                    let x = w.p.x[i];
                    (
                        [x[0], x[1], if D == 3 { x[2] } else { 0.0 }],
                        w.p.species[i],
                    )
                });
            mixing.sample(batch, it);
            for i in 0..w.p.len() {
                if w.p.alive[i] && w.p.species[i] != 0 {
                    msd.add(w.time - w.p.entry_time[i], w.p.x[i][1] - w.p.entry_y[i]);
                }
            }
            w.sample_overlaps();
            count_sum += w.box_count() as f64;
            count_n += 1.0;
        }
        if step % row_every == 0 || step == r.steps {
            let n = w.box_count();
            series.push(vec![
                w.time,
                n as f64,
                n as f64 * r.particle_volume / r.box_volume,
                w.kinetic_energy(),
                w.contacts_per_particle(),
                w.contacts.max_overlap_ratio,
            ]);
        }
        if step % snap_every == 0 && step != r.steps {
            snap_no += 1;
            write_snapshot(
                &w,
                &out,
                &format!("snapshot_{snap_no:03}"),
                &caption,
                lx,
                ly,
            )
            .map_err(CliError::Io)?;
        }
        progress.tick(step, r.steps);
    }
    let wall = t0.elapsed().as_secs_f64();
    write_snapshot(&w, &out, "snapshot", &caption, lx, ly).map_err(CliError::Io)?;
    if s.output.vtk {
        write_vtk(&w, &out.path("snapshot.vtk"))?;
    }
    let fspec =
        |csv: &str, title: &str, x: &str, xl: &str, yl: &str, curves: &[(&str, &str, bool)]| {
            FigureSpec::xy(csv, title, &caption, x, xl, yl, curves)
        };
    fspec(
        "time_series.csv",
        "Particles in the box",
        "t",
        "t [s]",
        "count",
        &[("particles", "particles", false)],
    )
    .write_all(&out.dir, "time_series", &series)
    .map_err(CliError::Io)?;
    // Mixing results.
    let res = mixing.evaluate(r.inflow_velocity);
    let mut lam = CsvTable::new(&["x", "lambda", "lambda_stderr", "lambda_fit", "dispersion"]);
    for sl in &res.slices {
        lam.push(vec![
            sl.x,
            sl.lambda,
            sl.lambda_stderr,
            res.mixing_intercept + res.mixing_slope * sl.x,
            sl.dispersion.coefficient,
        ]);
    }
    fspec(
        "lambda.csv",
        "Mixing zone Λ(x)",
        "x",
        "x [m]",
        "Λ",
        &[
            ("lambda", "Λ (particles)", true),
            ("lambda_fit", "linear fit (Λ < 0.9 n_s)", false),
        ],
    )
    .write_all(&out.dir, "lambda", &lam)
    .map_err(CliError::Io)?;
    if !res.slices.is_empty() {
        let mid = res.slices.len() / 2;
        let last = res.slices.len() - 1;
        let mut mu = CsvTable::new(&["y", "mu_mid", "mu_last", "rho1_mid", "rho2_mid"]);
        for k in 0..s.analysis.boxes {
            let y = (k as f64 + 0.5) * ly / s.analysis.boxes as f64;
            let r1 = res.slices[mid].rho1[k];
            mu.push(vec![
                y,
                res.slices[mid].mu[k],
                res.slices[last].mu[k],
                r1,
                1.0 - r1,
            ]);
        }
        fspec(
            "mu.csv",
            &format!(
                "µ_i across slices x = {:.4} m and {:.4} m",
                res.slices[mid].x, res.slices[last].x
            ),
            "y",
            "y [m]",
            "µ_i, ρ_i,k",
            &[
                ("mu_mid", "µ (centre slice)", true),
                ("mu_last", "µ (last slice)", true),
                ("rho1_mid", "ρ_i,1 centre", false),
                ("rho2_mid", "ρ_i,2 centre", false),
            ],
        )
        .write_all(&out.dir, "mu", &mu)
        .map_err(CliError::Io)?;
    }
    // The tracers' own lateral dispersion over the same transit: free
    // tracers of the scene's model, integrator and step (2000 of them, a
    // stream of their own), ⟨Y²⟩(t) from a stationary start.
    let tracer_msd: Option<Vec<[f64; 2]>> = w.cfg.turbulence.map(|tc| {
        ductmix_turbulence::stats::run_tracers(&ductmix_turbulence::stats::TracerRunConfig {
            dimension: D,
            tracers: 2000,
            duration: r.transit_time.min(r.duration),
            step: tc.step,
            integrator: tc.integrator,
            seed: s.seed.wrapping_add(0x7472_6163_6572),
            model: tc.model,
        })
        .msd
    });
    let tracer_at = |t: f64| -> f64 {
        let Some(c) = &tracer_msd else {
            return f64::NAN;
        };
        match c.iter().position(|p| p[0] >= t) {
            Some(0) => c[0][1],
            Some(k) => {
                let (a, b) = (c[k - 1], c[k]);
                a[1] + (b[1] - a[1]) * (t - a[0]) / (b[0] - a[0])
            }
            None => f64::NAN,
        }
    };
    let mut m = CsvTable::new(&["t", "msd", "ballistic", "tracers"]);
    let su2 = r.params.velocity_variance;
    let curve = msd.curve();
    for &(t, y2) in &curve {
        m.push(vec![t, y2, su2 * t * t, tracer_at(t)]);
    }
    let msd_transit = curve.last().map(|&(t, y2)| (t, y2, tracer_at(t)));
    let mut f = fspec(
        "msd.csv",
        "Lateral MSD of particles since entry",
        "t",
        "t [s]",
        "⟨Δy²⟩ [m²]",
        &[
            ("msd", "particles", true),
            ("tracers", "fluid tracers (same model)", false),
            ("ballistic", "fluid ballistic σ_u² t²", false),
        ],
    );
    f.log_x = true;
    f.log_y = true;
    f.write_all(&out.dir, "msd", &m).map_err(CliError::Io)?;
    let hist = &w.contacts.overlap_hist;
    let total: u64 = hist.iter().sum();
    let (mut mean_o, mut p99) = (0.0, 0.0);
    if total > 0 {
        let mut acc = 0u64;
        for (b, &c) in hist.iter().enumerate() {
            mean_o += (b as f64 + 0.5) / 1000.0 * c as f64;
            acc += c;
            if p99 == 0.0 && acc as f64 >= 0.99 * total as f64 {
                p99 = (b as f64 + 1.0) / 1000.0;
            }
        }
        mean_o /= total as f64;
    }
    let particle_steps: f64 = series.rows.iter().map(|r| r[1]).sum::<f64>()
        / series.rows.len().max(1) as f64
        * w.step as f64;
    let mut summary: Value = json!({
        "particles_mean": if count_n > 0.0 { count_sum / count_n } else { w.box_count() as f64 },
        "particles_target": r.mean_particles,
        "volume_fraction_measured": if count_n > 0.0 { count_sum / count_n * r.particle_volume / r.box_volume } else { f64::NAN },
        "steps": w.step,
        "simulated_time": w.time,
        "wall_time_s": wall,
        "particle_steps_per_second": particle_steps / wall,
        "contacts_per_particle": w.contacts_per_particle(),
        "max_overlap_ratio": w.contacts.max_overlap_ratio,
        "overlap_ratio_mean": mean_o,
        "overlap_ratio_p99": p99,
        "neighbor_list_builds": w.nbr.builds,
        "inserted": w.inserted,
        "removed": w.removed,
        "nonfinite_count": if failure.is_some() { 1 } else { 0 },
        "mixing_slope": res.mixing_slope,
        "mixing_slope_stderr": res.mixing_slope_stderr,
        "mixing_fit_r2": res.mixing_fit_r2,
        "mixing_fit_points": res.mixing_fit_points,
        "mixing_length_90": res.mixing_length_90,
        "dispersion_coefficient": res.dispersion_at(0.8 * lx),
        "taylor_diffusivity": r.params.taylor_diffusivity,
        "msd_exponent": msd.exponent(),
        "msd_time": msd_transit.map(|v| v.0),
        "particle_msd": msd_transit.map(|v| v.1),
        "tracer_msd": msd_transit.map(|v| v.2).filter(|v| v.is_finite()),
        "analysis_samples": res.samples,
        "statistical_errors": "batch means over analysis.batches consecutive time batches",
    });
    if let Some((input, sol, _)) = &duct {
        // Particle flux through the outflow face per y-bin against ρv ū/V_p
        // (ū the mean of u(y,z) over the bin's part of the face).
        let nb = w.outflow_counts.len();
        let span = w.time - w.outflow_since;
        if nb > 0 && span > 0.0 {
            let mut tab = CsvTable::new(&["y", "flux_measured", "flux_expected", "ratio"]);
            let mut worst: f64 = 0.0;
            let (mut tot_m, mut tot_e) = (0.0, 0.0);
            let lzf = if D == 3 { s.domain.length[2] } else { 1.0 };
            for b in 0..nb {
                let (y0, y1) = (b as f64 * ly / nb as f64, (b as f64 + 1.0) * ly / nb as f64);
                let mut ubar = 0.0;
                let m = 64;
                for q in 0..m {
                    for t in 0..(if D == 3 { 16 } else { 1 }) {
                        let mut x = [lx, y0 + (q as f64 + 0.5) * (y1 - y0) / m as f64, 0.0];
                        if D == 3 {
                            x[2] = (t as f64 + 0.5) * lzf / 16.0;
                        }
                        ubar += input.field.mean_velocity(&x[..D]);
                    }
                }
                ubar /= (m * if D == 3 { 16 } else { 1 }) as f64;
                let expected =
                    s.particles.volume_fraction * ubar * (y1 - y0) * lzf / r.particle_volume;
                let measured = w.outflow_counts[b] as f64 / span;
                tot_m += measured;
                tot_e += expected;
                let ratio = measured / expected;
                if expected > 0.0 && w.outflow_counts[b] >= 100 {
                    worst = worst.max((ratio - 1.0).abs());
                }
                tab.push(vec![0.5 * (y0 + y1), measured, expected, ratio]);
            }
            FigureSpec::xy(
                "flux_profile.csv",
                "Particle flux through the outflow face against ρv u(y)/V_p",
                &caption,
                "y",
                "y [m]",
                "particles per second",
                &[
                    ("flux_measured", "measured", true),
                    ("flux_expected", "ρv ū/V_p", false),
                ],
            )
            .write_all(&out.dir, "flux_profile", &tab)
            .map_err(CliError::Io)?;
            summary["outflow_flux_ratio"] = json!(tot_m / tot_e);
            summary["outflow_flux_max_bin_deviation"] = json!(worst);
        }
        summary["mean_flow"] = super::flow::flow_summary(sol);
        summary["insertions_skipped"] = json!(w.insertions_skipped);
        summary["inflow_rate_expected"] = json!(input.inflow_rate);
        summary["inflow_rate_measured"] = json!(w.inserted as f64 / w.time.max(1e-300));
    }
    if let (Some(pde), None) = (&s.pde, &failure) {
        alongside_pde(
            r,
            pde,
            &res,
            &out,
            &caption,
            &mut summary,
            duct.as_ref().map(|d| &*d.2),
        )?;
    }
    let status = if failure.is_some() { "failed" } else { "ok" };
    if failure.is_none() {
        // A finished run needs no checkpoint; a failed one keeps its last good one.
        let _ = std::fs::remove_file(out.dir.join(CHECKPOINT));
    }
    if let Some(f) = &failure {
        summary["failure"] = serde_json::to_value(f).unwrap_or_default();
    }
    let out_dir = out.dir.clone();
    out.finish(&summary, status)?;
    if let Some(f) = failure {
        return Err(CliError::Numerical(format!(
            "{f}; what was computed up to the failure is in {}",
            out_dir.display()
        )));
    }
    println!(
        "run `{}`: {} steps, {:.0} particles, dΛ/dx = {:.4e} ± {:.1e} 1/m (R² {:.3}), x_90 = {:.4e} m, D(0.8 Lx) = {:.3e} m²/s, {:.3e} particle-steps/s",
        s.name,
        w.step,
        summary["particles_mean"].as_f64().unwrap_or(0.0),
        res.mixing_slope,
        res.mixing_slope_stderr,
        res.mixing_fit_r2,
        res.mixing_length_90,
        res.dispersion_at(0.8 * lx),
        particle_steps / wall
    );
    Ok(())
}

fn write_snapshot<const D: usize>(
    w: &World<D>,
    out: &OutDir,
    stem: &str,
    caption: &str,
    lx: f64,
    ly: f64,
) -> Result<(), String> {
    let mut t = CsvTable::new(&["x", "y", "z", "species"]);
    for i in 0..w.p.len() {
        if w.p.alive[i] && w.p.species[i] != 0 {
            let x = w.p.x[i];
            t.push(vec![
                x[0],
                x[1],
                if D == 3 { x[2] } else { 0.0 },
                w.p.species[i] as f64,
            ]);
        }
    }
    let spec = FigureSpec::snapshot(
        &format!("{stem}.csv"),
        &format!("Particles seen from above, t = {:.4e} s", w.time),
        caption,
        lx,
        ly,
    );
    spec.write_all(&out.dir, stem, &t)
}

fn write_vtk<const D: usize>(w: &World<D>, path: &std::path::Path) -> Result<(), CliError> {
    let idx: Vec<usize> = (0..w.p.len())
        .filter(|&i| w.p.alive[i] && w.p.species[i] != 0)
        .collect();
    let mut s = format!(
        "# vtk DataFile Version 3.0\nductmix particles\nASCII\nDATASET POLYDATA\nPOINTS {} double\n",
        idx.len()
    );
    for &i in &idx {
        let x = w.p.x[i];
        s.push_str(&format!(
            "{:e} {:e} {:e}\n",
            x[0],
            x[1],
            if D == 3 { x[2] } else { 0.0 }
        ));
    }
    s.push_str(&format!(
        "POINT_DATA {}\nSCALARS species int 1\nLOOKUP_TABLE default\n",
        idx.len()
    ));
    for &i in &idx {
        s.push_str(&format!("{}\n", w.p.species[i]));
    }
    write_atomic(path, s.as_bytes())?;
    Ok(())
}

/// The PDE beside the particles: with the D fitted from the particle run
/// (at x_ref = 0.8 L_x; the median over slices if that one has no fit) and
/// with Taylor's D_E; summary fields and the two overlay figures.
fn alongside_pde(
    r: &Resolved,
    pde: &ductmix_scene::Pde,
    res: &ductmix_analysis::MixingResult,
    out: &OutDir,
    caption: &str,
    summary: &mut Value,
    duct: Option<&ductmix_flow::DuctField>,
) -> Result<(), CliError> {
    use super::pde::Diffusivity;
    let lx = r.scene.domain.length[0];
    let mut d_fit = res.dispersion_at(0.8 * lx);
    if !(d_fit.is_finite() && d_fit > 0.0) {
        let mut ds: Vec<f64> = res
            .slices
            .iter()
            .map(|s| s.dispersion.coefficient)
            .filter(|d| d.is_finite() && *d > 0.0)
            .collect();
        ds.sort_by(|a, b| a.total_cmp(b));
        d_fit = ds.get(ds.len() / 2).copied().unwrap_or(f64::NAN);
    }
    let d_e = r.params.taylor_diffusivity;
    let taylor = super::pde::solve(r, pde, Diffusivity::Constant(d_e), duct)?;
    let fitted = if d_fit.is_finite() {
        Some(super::pde::solve(
            r,
            pde,
            Diffusivity::Constant(d_fit),
            duct,
        )?)
    } else {
        None
    };
    // In a duct: also D = ν_t/Sc_t from the mean-flow solution.
    let eddy = match duct {
        Some(_) => Some(super::pde::solve(
            r,
            pde,
            Diffusivity::Eddy(pde.turbulent_schmidt),
            duct,
        )?),
        None => None,
    };
    if let Some(e) = &eddy {
        summary["pde_turbulent_schmidt"] = json!(pde.turbulent_schmidt);
        summary["pde_mixing_slope_eddy"] = json!(e.mixing_slope);
        summary["pde_mixing_length_90_eddy"] = json!(e.mixing_length_90);
    }
    summary["pde_diffusivity_fitted"] = json!(d_fit);
    summary["pde_mixing_slope"] = json!(fitted.as_ref().map(|f| f.mixing_slope));
    summary["pde_mixing_length_90"] = json!(fitted.as_ref().map(|f| f.mixing_length_90));
    summary["pde_mixing_slope_taylor"] = json!(taylor.mixing_slope);
    summary["pde_mixing_length_90_taylor"] = json!(taylor.mixing_length_90);
    let nan = f64::NAN;
    let mut lam = CsvTable::new(&[
        "x",
        "lambda_particles",
        "lambda_pde_fitted",
        "lambda_pde_taylor",
        "lambda_pde_eddy",
    ]);
    for (i, s) in res.slices.iter().enumerate() {
        let f = fitted.as_ref().map(|f| f.slices[i].lambda).unwrap_or(nan);
        let e = eddy.as_ref().map(|f| f.slices[i].lambda).unwrap_or(nan);
        lam.push(vec![s.x, s.lambda, f, taylor.slices[i].lambda, e]);
    }
    FigureSpec::xy(
        "lambda_compare.csv",
        "Λ(x): particles and the PDE",
        caption,
        "x",
        "x [m]",
        "Λ",
        &[
            ("lambda_particles", "particles", true),
            (
                "lambda_pde_fitted",
                "PDE, D fitted from the particles",
                false,
            ),
            ("lambda_pde_taylor", "PDE, D = D_E (Taylor)", false),
            ("lambda_pde_eddy", "PDE, D = ν_t/Sc_t (duct scenes)", false),
        ],
    )
    .write_all(&out.dir, "lambda_compare", &lam)
    .map_err(CliError::Io)?;
    let mid = res.slices.len() / 2;
    let boxes = r.scene.analysis.boxes;
    let ly = r.scene.domain.length[1];
    let mut prof = CsvTable::new(&["y", "rho1_particles", "rho1_pde_fitted", "rho1_pde_taylor"]);
    for k in 0..boxes {
        let f = fitted
            .as_ref()
            .map(|f| f.slices[mid].rho1[k])
            .unwrap_or(nan);
        prof.push(vec![
            (k as f64 + 0.5) * ly / boxes as f64,
            res.slices[mid].rho1[k],
            f,
            taylor.slices[mid].rho1[k],
        ]);
    }
    FigureSpec::xy(
        "profile_compare.csv",
        &format!("ρ_i,1 across the slice x = {:.4e} m", res.slices[mid].x),
        caption,
        "y",
        "y [m]",
        "ρ_i,1",
        &[
            ("rho1_particles", "particles", true),
            ("rho1_pde_fitted", "PDE, D fitted", false),
            ("rho1_pde_taylor", "PDE, D_E", false),
        ],
    )
    .write_all(&out.dir, "profile_compare", &prof)
    .map_err(CliError::Io)?;
    Ok(())
}
