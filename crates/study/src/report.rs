//! From a finished [`ParticleRun`] to its [`RunReport`]: the mixing
//! analysis, the free-tracer reference, the overlap statistics, the outflow
//! flux of duct scenes and the PDE beside the particles. Computes only;
//! [`crate::outputs`] writes.

use crate::control::RunControl;
use crate::error::{StudyError, StudyResult};
use crate::pde::{Diffusivity, solve};
use crate::run::{ParticleRun, RunParts, RunReport};
use ductmix_analysis::MixingResult;
use ductmix_core::output::CsvTable;
use ductmix_scene::Resolved;
use serde_json::{Value, json};

/// Λ(x) and ρ_i,1 of the particles beside the PDE: with the D fitted from
/// the particles, with Taylor's D_E and (duct scenes) with ν_t/Sc_t.
#[derive(Debug, Clone)]
pub struct PdeComparison {
    /// x, Λ of the particles, of the PDE with the fitted D, with D_E, with ν_t/Sc_t.
    pub lambda: CsvTable,
    /// y, ρ_i,1 of the particles, the PDE with the fitted D and with D_E, across the centre slice.
    pub profile: CsvTable,
    /// The centre slice's position [m].
    pub profile_x: f64,
    /// Whether the ν_t/Sc_t curve exists (duct scenes).
    pub eddy: bool,
}

/// The overlap mean and 99th percentile from the histogram of δ/r (bins of
/// 0.001).
fn overlap_moments(hist: &[u64]) -> (f64, f64) {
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
    (mean_o, p99)
}

pub(crate) fn report<const D: usize>(
    run: ParticleRun<D>,
    ctl: &RunControl,
) -> StudyResult<RunReport<D>> {
    let caption = run.caption();
    let RunParts {
        resolved: r,
        world: mut w,
        observers: mut obs,
        duct,
        failure,
        wall,
    } = run.into_parts();
    let s = &r.scene;
    let lx = s.domain.length[0];
    let ly = s.domain.length[1];
    ctl.check("the analysis")?;
    ctl.progress.tick("analysis", 0, 3);
    // Exits of a last stretch that ended in a failure are still to count.
    if let Some(f) = &mut obs.flux {
        f.drain(&mut w);
    }
    let res = obs.mixing.evaluate(r.inflow_velocity);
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
    ctl.check("the analysis")?;
    ctl.progress.tick("analysis", 1, 3);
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
    let curve = obs.msd.curve();
    for &(t, y2) in &curve {
        m.push(vec![t, y2, su2 * t * t, tracer_at(t)]);
    }
    let msd_transit = curve.last().map(|&(t, y2)| (t, y2, tracer_at(t)));
    let (mean_o, p99) = overlap_moments(&w.contacts.overlap_hist);
    let series = obs.series;
    let particle_steps: f64 = series.rows.iter().map(|r| r[1]).sum::<f64>()
        / series.rows.len().max(1) as f64
        * w.step as f64;
    let (count_sum, count_n) = (obs.count_sum, obs.count_n);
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
        "stepping_scheme": if w.cfg.multirate.is_some() { "multi-rate" } else { "fixed" },
        "multirate_macro_steps": w.multirate.macro_steps,
        "multirate_mean_ratio": w.multirate.mean_ratio(),
        "multirate_fine_fraction": w.multirate.fine_fraction(),
        "multirate_limited_by": w.multirate.limited_by,
        "multirate_redone": w.multirate.redone,
        "inserted": w.inserted,
        "removed": w.removed,
        "nonfinite_count": if failure.is_some() { 1 } else { 0 },
        "mixing_slope": res.mixing_slope,
        "mixing_slope_stderr": res.mixing_slope_stderr,
        "mixing_fit_r2": res.mixing_fit_r2,
        "mixing_fit_points": res.mixing_fit_points,
        "mixing_exponent": res.mixing_exponent,
        "mixing_exponent_stderr": res.mixing_exponent_stderr,
        "mixing_length_90": res.mixing_length_90,
        "mixing_length_90_extrapolated": res.mixing_length_90_extrapolated(),
        "dispersion_coefficient": res.dispersion_at(0.8 * lx),
        "taylor_diffusivity": r.params.taylor_diffusivity,
        "msd_exponent": obs.msd.exponent(),
        "msd_time": msd_transit.map(|v| v.0),
        "particle_msd": msd_transit.map(|v| v.1),
        "tracer_msd": msd_transit.map(|v| v.2).filter(|v| v.is_finite()),
        "analysis_samples": res.samples,
        "statistical_errors": "batch means over analysis.batches consecutive time batches",
        "mixing_intercept": res.mixing_intercept,
        "undefined": undefined_reasons(&res, 0.8 * lx),
    });
    if let Some(m) = summary.as_object_mut() {
        m.extend(collision_summary(
            obs.collisions_since,
            &w,
            &r,
            count_sum,
            count_n,
        ));
    }
    // The structure along x: the first and the last bin with particles
    // (entry and end of the channel) into the summary.
    let bins = obs.structure.evaluate();
    let mut structure =
        CsvTable::new(&["x", "particles", "g_contact", "psi6_local", "psi6_global"]);
    for b in &bins {
        structure.push(vec![
            b.x,
            b.particles,
            b.g_contact,
            b.psi6_local,
            b.psi6_global,
        ]);
    }
    {
        let filled: Vec<_> = bins.iter().filter(|b| b.g_contact.is_finite()).collect();
        let num = |x: Option<f64>| match x {
            Some(v) if v.is_finite() => json!(v),
            _ => Value::Null,
        };
        let (first, last) = (filled.first(), filled.last());
        summary["structure_samples"] = json!(obs.structure.samples);
        summary["g_contact_entry"] = num(first.map(|b| b.g_contact));
        summary["g_contact_exit"] = num(last.map(|b| b.g_contact));
        summary["psi6_local_entry"] = num(first.map(|b| b.psi6_local));
        summary["psi6_local_exit"] = num(last.map(|b| b.psi6_local));
        summary["psi6_global_entry"] = num(first.map(|b| b.psi6_global));
        summary["psi6_global_exit"] = num(last.map(|b| b.psi6_global));
    }
    let mut flux = None;
    if let Some(d) = &duct {
        // Particle flux through the outflow face per y-bin against ρv ū/V_p
        // (ū the mean of u(y,z) over the bin's part of the face).
        let (counts, since) = obs
            .flux
            .as_ref()
            .map(|f| (f.counts.clone(), f.since))
            .unwrap_or_default();
        let nb = counts.len();
        let span = w.time - since;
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
                        ubar += d.input.field.mean_velocity(&x[..D]);
                    }
                }
                ubar /= (m * if D == 3 { 16 } else { 1 }) as f64;
                let expected =
                    s.particles.volume_fraction * ubar * (y1 - y0) * lzf / r.particle_volume;
                let measured = counts[b] as f64 / span;
                tot_m += measured;
                tot_e += expected;
                let ratio = measured / expected;
                if expected > 0.0 && counts[b] >= 100 {
                    worst = worst.max((ratio - 1.0).abs());
                }
                tab.push(vec![0.5 * (y0 + y1), measured, expected, ratio]);
            }
            summary["outflow_flux_ratio"] = json!(tot_m / tot_e);
            summary["outflow_flux_max_bin_deviation"] = json!(worst);
            flux = Some(tab);
        }
        summary["mean_flow"] = crate::flow::flow_summary(&d.solution);
        summary["insertions_skipped"] = json!(w.insertions_skipped);
        summary["inflow_rate_expected"] = json!(d.input.inflow_rate);
        summary["inflow_rate_measured"] = json!(w.inserted as f64 / w.time.max(1e-300));
    }
    let mut pde = None;
    let mut late_failure = None;
    if let (Some(p), None) = (&s.pde, &failure) {
        ctl.check("the PDE beside the particles")?;
        ctl.progress.tick("analysis", 2, 3);
        match alongside_pde(
            &r,
            p,
            &res,
            &mut summary,
            duct.as_ref().map(|d| &*d.field),
            ctl,
        ) {
            Ok(c) => pde = Some(c),
            Err(e @ StudyError::Interrupted(_)) => return Err(e),
            // The particle results stand: the summary records what failed,
            // and a resume with corrected [pde] settings redoes only this.
            Err(e) => {
                summary["failure"] = json!({
                    "phase": "pde",
                    "message": e.to_string(),
                });
                late_failure = Some(format!("the PDE beside the particles failed: {e}"));
            }
        }
    }
    ctl.check("the analysis")?;
    ctl.progress.tick("analysis", 3, 3);
    if let Some(f) = &failure {
        summary["failure"] = serde_json::to_value(f).unwrap_or_default();
    }
    let warnings = doubts(&summary, &r);
    for w in &warnings {
        log::warn!("{w}");
    }
    summary["warnings"] = json!(warnings);
    Ok(RunReport {
        summary,
        mixing: res,
        series,
        msd: m,
        structure,
        flux,
        pde,
        world: w,
        caption,
        failure,
        late_failure,
        resolved: r,
    })
}

/// Largest relative deviation of the measured ρv from the scene's target
/// before a run is called doubtful [-]: the batch scatter of ρv in the
/// paper's scenes is below 1 %, the reservoir's own fill a few per cent.
pub const VOLUME_FRACTION_TOLERANCE: f64 = 0.1;

// The overlap threshold is the scene's `output.overlap_warning` (0.05 r by
// default: DEM practice keeps overlaps within a few per cent of r; the
// paper's own spring, k = 1 N/m, passes it up to Rλ ≈ 400 and not above).

/// What makes a finished run's numbers doubtful (the summary's `warnings`,
/// also printed): a statistic without data, ρv off its target, overlaps
/// beyond the small-overlap model.
fn doubts(summary: &Value, r: &Resolved) -> Vec<String> {
    let num = |k: &str| summary[k].as_f64().unwrap_or(f64::NAN);
    let mut w = Vec::new();
    if summary["analysis_samples"].as_u64() == Some(0) {
        w.push("no analysis sample was taken: Λ(x), dΛ/dx and D have no data".to_string());
    } else if !num("mixing_slope").is_finite() {
        w.push(format!(
            "dΛ/dx has no data: {} slices below 0.9 n_s (a fit needs 2, its error 3)",
            summary["mixing_fit_points"]
        ));
    }
    let (phi, target) = (
        num("volume_fraction_measured"),
        r.scene.particles.volume_fraction,
    );
    if phi.is_finite() && ((phi - target) / target).abs() > VOLUME_FRACTION_TOLERANCE {
        w.push(format!(
            "the measured volume fraction {phi:.4} is {:+.1} % off the target {target} (more than {:.0} %): the inflow does not keep the box at its ρv",
            100.0 * (phi - target) / target,
            100.0 * VOLUME_FRACTION_TOLERANCE
        ));
    }
    let (o, p99) = (num("max_overlap_ratio"), num("overlap_ratio_p99"));
    let limit = r.scene.output.overlap_warning;
    if p99 > limit || (!p99.is_finite() && o > limit) {
        w.push(format!(
            "1 % of the contacts overlap more than {p99:.3} r and the largest overlap was {o:.3} r (output.overlap_warning = {limit} r): beyond the small overlaps the linear spring-dashpot models (the paper's k = 1 N/m does this above Rλ ≈ 400); a stiffer spring (effects.collisions.stiffness, with its shorter default step) keeps them small"
        ));
    }
    w
}

/// The PDE beside the particles: with the D fitted from the particle run
/// (at x_ref = 0.8 L_x; the median over slices if that one has no fit) and
/// with Taylor's D_E; in a duct also with D = ν_t/Sc_t.
fn alongside_pde(
    r: &Resolved,
    pde: &ductmix_scene::Pde,
    res: &MixingResult,
    summary: &mut Value,
    duct: Option<&ductmix_flow::DuctField>,
    ctl: &RunControl,
) -> Result<PdeComparison, StudyError> {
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
    let taylor = solve(r, pde, Diffusivity::Constant(d_e), duct, ctl)?;
    let fitted = if d_fit.is_finite() {
        Some(solve(r, pde, Diffusivity::Constant(d_fit), duct, ctl)?)
    } else {
        None
    };
    let eddy = match duct {
        Some(_) => Some(solve(
            r,
            pde,
            Diffusivity::Eddy(pde.turbulent_schmidt),
            duct,
            ctl,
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
        "lambda_particles_stderr",
    ]);
    for (i, s) in res.slices.iter().enumerate() {
        let f = fitted.as_ref().map(|f| f.slices[i].lambda).unwrap_or(nan);
        let e = eddy.as_ref().map(|f| f.slices[i].lambda).unwrap_or(nan);
        lam.push(vec![
            s.x,
            s.lambda,
            f,
            taylor.slices[i].lambda,
            e,
            s.lambda_stderr,
        ]);
    }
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
    Ok(PdeComparison {
        lambda: lam,
        profile: prof,
        profile_x: res.slices[mid].x,
        eddy: eddy.is_some(),
    })
}

/// Why each undefined headline statistic has no value (`summary.json`'s
/// `undefined`: key → reason; empty when all are defined).
pub fn undefined_reasons(res: &ductmix_analysis::MixingResult, x_ref: f64) -> Value {
    let mut m = serde_json::Map::new();
    if let Some(r) = res.slope_reason() {
        m.insert("mixing_slope".into(), json!(r));
    }
    if let Some(r) = res.x90_reason() {
        m.insert("mixing_length_90".into(), json!(r));
    }
    if let Some(r) = res.dispersion_reason(x_ref) {
        m.insert("dispersion_coefficient".into(), json!(r));
    }
    Value::Object(m)
}

/// The collision statistics after the warm-up (`Onsets`), against the
/// granular-gas mean free time of the paper's eq. 34 and the Kolmogorov time:
/// `collision_rate` (collisions per box particle and second: two particles
/// per onset, over the mean box count times the measured time),
/// `collision_mean_free_time` (its inverse), the mean normal approach and
/// relative speeds at the onset, `granular_free_time_eq34` (eq. 34,
/// τ_g = π r/(2√2 ρv ⟨u_s⟩), the disks' form; for spheres the same kinetic
/// theory gives r/(3√2 ρv ⟨u_s⟩), used in 3D), the same with the measured
/// relative speed in place of ⟨u_s⟩ (`granular_free_time_measured_speed`;
/// particles enter with the mean flow's velocity, so ⟨u_s⟩ is not their
/// relative speed), and `kolmogorov_time` τ_η. Without collisions, or
/// before the first analysis sample, the fields are null.
fn collision_summary<const D: usize>(
    since: Option<(ductmix_dem::world::Onsets, f64)>,
    w: &ductmix_dem::World<D>,
    r: &Resolved,
    count_sum: f64,
    count_n: f64,
) -> serde_json::Map<String, Value> {
    let mut m = serde_json::Map::new();
    let rv = r.scene.particles.volume_fraction;
    let radius = r.scene.particles.radius;
    let free_time = |u: f64| {
        if D == 2 {
            std::f64::consts::PI * radius / (2.0 * 2f64.sqrt() * rv * u)
        } else {
            radius / (3.0 * 2f64.sqrt() * rv * u)
        }
    };
    m.insert("kolmogorov_time".into(), json!(r.params.kolmogorov_time));
    m.insert(
        "granular_free_time_eq34".into(),
        json!(free_time(r.params.mean_velocity)),
    );
    let measured = (|| {
        let (since, t0) = since?;
        w.cfg.contact?;
        let o = w.contacts.onsets;
        let (count, span, n_mean) = (o.count - since.count, w.time - t0, count_sum / count_n);
        (span > 0.0 && n_mean > 0.0).then_some(())?;
        let rate = 2.0 * count / (n_mean * span);
        let mean = |a: f64, b: f64| {
            if count > 0.0 {
                (a - b) / count
            } else {
                f64::NAN
            }
        };
        let vn = mean(o.normal_speed_sum, since.normal_speed_sum);
        let vr = mean(o.speed_sum, since.speed_sum);
        Some((count, rate, vn, vr))
    })();
    let num = |x: f64| if x.is_finite() { json!(x) } else { Value::Null };
    match measured {
        Some((count, rate, vn, vr)) => {
            m.insert("collisions".into(), json!(count));
            m.insert("collision_rate".into(), json!(rate));
            m.insert(
                "collision_mean_free_time".into(),
                num(if rate > 0.0 {
                    1.0 / rate
                } else {
                    f64::INFINITY
                }),
            );
            m.insert("collision_normal_speed".into(), num(vn));
            m.insert("collision_relative_speed".into(), num(vr));
            m.insert(
                "granular_free_time_measured_speed".into(),
                num(free_time(vr)),
            );
        }
        None => {
            for k in [
                "collisions",
                "collision_rate",
                "collision_mean_free_time",
                "collision_normal_speed",
                "collision_relative_speed",
                "granular_free_time_measured_speed",
            ] {
                m.insert(k.into(), Value::Null);
            }
        }
    }
    m
}
