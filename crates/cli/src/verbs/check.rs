//! `ductmix check SCENE`: validate and print the resolved scene.

use crate::common::{CliError, load_resolved};
use std::path::Path;

pub fn check(path: &Path, set: &[String]) -> Result<(), CliError> {
    let r = load_resolved(path, set)?;
    let p = &r.params;
    println!("scene `{}` ({}): valid", r.scene.name, path.display());
    println!(
        "dimension {}, seed {}, box {:?} m",
        r.scene.dimension, r.scene.seed, r.scene.domain.length
    );
    println!(
        "Rλ = {}, ⟨u_s⟩ = {:.6e} m/s, σ_u² = {:.6e} m²/s², ⟨ε⟩ = {:.6e} m²/s³",
        p.r_lambda, p.mean_velocity, p.velocity_variance, p.mean_dissipation
    );
    println!(
        "τ_η = {:.4e} s, T_L = {:.4e} s, t_η = {:.4e} s, σ_χ² = {:.4}, D_E = {:.4e} m²/s",
        p.kolmogorov_time, p.lagrangian_time, p.model_t_eta, p.chi_variance, p.taylor_diffusivity
    );
    println!(
        "particles: mass {:.4e} kg, mean count {:.0}, τ_i = {:.4e} s, St = {:.4}",
        r.mass,
        r.mean_particles,
        r.stokes_time,
        r.stokes_time / p.kolmogorov_time
    );
    if let Some(tc) = r.contact_time {
        println!(
            "contact time t_c = {tc:.4e} s; step {:.4e} s = t_c/{:.1}",
            r.dt,
            tc / r.dt
        );
    } else {
        println!("step {:.4e} s", r.dt);
    }
    match r.stepping.scheme {
        ductmix_scene::SteppingScheme::MultiRate => println!(
            "stepping: multi-rate (contacts at the step, free flight in macro steps of up to {} steps; {})",
            r.scene.time.max_step_ratio.unwrap_or(1000),
            r.stepping.reason
        ),
        _ => println!(
            "stepping: fixed (every particle at the step; {})",
            r.stepping.reason
        ),
    }
    println!(
        "duration {:.4e} s = {} steps ({:.3} transits)",
        r.duration,
        r.steps,
        r.duration / r.transit_time
    );
    println!("effects on:");
    for e in &r.effects_on {
        println!("  - {e}");
    }
    if r.effects_on.is_empty() {
        println!("  (none)");
    }
    for w in &r.warnings {
        println!("warning: {w}");
    }
    println!("--- resolved scene ---");
    print!(
        "{}",
        toml::to_string(&r.scene).map_err(|e| CliError::Io(e.to_string()))?
    );
    Ok(())
}
