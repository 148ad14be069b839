//! `ductmix check SCENE`: validate and print the resolved scene.

use crate::common::{CliError, load_resolved};
use std::path::Path;

pub fn check(path: &Path, set: &[String]) -> Result<(), CliError> {
    let r = load_resolved(path, set)?;
    // The initial-state file is opened and checked as a run would.
    let initial = ductmix_study::build::check_initial_data(&r)
        .map_err(|e| CliError::Input(format!("invalid value for `particles.initial_data`: {e}")))?;
    let p = &r.params;
    say!("scene `{}` ({}): valid", r.scene.name, path.display());
    say!(
        "dimension {}, seed {}, box {:?} m",
        r.scene.dimension,
        r.scene.seed,
        r.scene.domain.length
    );
    say!(
        "Rλ = {}, ⟨u_s⟩ = {:.6e} m/s, σ_u² = {:.6e} m²/s², ⟨ε⟩ = {:.6e} m²/s³",
        p.r_lambda,
        p.mean_velocity,
        p.velocity_variance,
        p.mean_dissipation
    );
    say!(
        "τ_η = {:.4e} s, T_L = {:.4e} s, t_η = {:.4e} s, σ_χ² = {:.4}, D_E = {:.4e} m²/s",
        p.kolmogorov_time,
        p.lagrangian_time,
        p.model_t_eta,
        p.chi_variance,
        p.taylor_diffusivity
    );
    say!(
        "particles: mass {:.4e} kg, mean count {:.0}, τ_i = {:.4e} s, St = {:.4}",
        r.mass,
        r.mean_particles,
        r.stokes_time,
        r.stokes_time / p.kolmogorov_time
    );
    if let Some(tc) = r.contact_time {
        say!(
            "contact time t_c = {tc:.4e} s; step {:.4e} s = t_c/{:.1}",
            r.dt,
            tc / r.dt
        );
    } else {
        say!("step {:.4e} s", r.dt);
    }
    // How the initial fill (a random start) and the inflow's reservoir are
    // packed: at high ρv a lattice, with how little room its sites leave.
    let packings = if r.scene.dimension == 2 {
        ductmix_dem::World::<2>::describe_packings(&ductmix_study::build::config_from_scene::<2>(
            &r,
        ))
    } else {
        ductmix_dem::World::<3>::describe_packings(&ductmix_study::build::config_from_scene::<3>(
            &r,
        ))
    };
    let random = r.scene.particles.initial == ductmix_scene::InitialState::Random;
    for (what, how) in packings {
        if random || what != "initial fill" {
            say!("{what}: {how}");
        }
    }
    match r.stepping.scheme {
        ductmix_scene::SteppingScheme::MultiRate => say!(
            "stepping: multi-rate (contacts at the step, free flight in macro steps of up to {} steps; {})",
            r.scene.time.max_step_ratio.unwrap_or(1000),
            r.stepping.reason
        ),
        _ => say!(
            "stepping: fixed (every particle at the step; {})",
            r.stepping.reason
        ),
    }
    say!(
        "duration {:.4e} s = {} steps ({:.3} transits)",
        r.duration,
        r.steps,
        r.duration / r.transit_time
    );
    let (steps, ps) = ductmix_scene::admission::work(&r);
    say!(
        "work: {steps} steps × {:.0} particles = {ps:.3e} particle-steps at the step (about {:.2} core-hours at {:.0e} particle-steps/s per core{})",
        r.mean_particles,
        ps / WORK_RATE / 3600.0,
        WORK_RATE,
        if r.stepping.scheme == ductmix_scene::SteppingScheme::MultiRate {
            "; the multi-rate scheme takes fewer where it can"
        } else {
            ""
        }
    );
    let demands = ductmix_scene::admission::memory_demands(&r);
    let total: f64 = demands.iter().map(|d| d.bytes).sum();
    let limit = ductmix_core::memory::limit()
        .map(|(l, src)| format!(", limit {} ({src})", ductmix_scene::admission::human(l)))
        .unwrap_or_default();
    say!(
        "memory: about {}{limit}: {}",
        ductmix_scene::admission::human(total),
        demands
            .iter()
            .map(|d| format!("{} {}", d.what, ductmix_scene::admission::human(d.bytes)))
            .collect::<Vec<_>>()
            .join(", ")
    );
    if let Some(line) = &initial {
        say!("{line}");
    }
    say!("effects on:");
    for e in &r.effects_on {
        say!("  - {e}");
    }
    if r.effects_on.is_empty() {
        say!("  (none)");
    }
    for w in &r.warnings {
        say!("warning: {w}");
    }
    say!("--- resolved scene ---");
    print!(
        "{}",
        toml::to_string(&r.scene).map_err(|e| CliError::Io(e.to_string()))?
    );
    Ok(())
}

/// The speed `check` quotes its work at [particle-steps/s per core]: the DEM
/// core's order of magnitude on one core of a 2020s machine (1.2e7/s on two
/// threads in 2D, 7e6/s in 3D, measured by the quickstart's own headline).
const WORK_RATE: f64 = 5e6;
