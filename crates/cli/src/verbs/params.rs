//! `ductmix params`: the paper's Table I, computed.

use crate::common::{CliError, load_resolved};
use ductmix_core::params::{ParticleProperties, paper_table};
use ductmix_core::{DuctGeometry, ModelConstants};
use serde_json::json;
use std::path::Path;

pub fn params(as_json: bool, scene: Option<&Path>, set: &[String]) -> Result<(), CliError> {
    let (nu, rho_f, duct, particle, k, g, c) = match scene {
        Some(p) => {
            let r = load_resolved(p, set)?;
            let s = &r.scene;
            let (k, g) = s
                .effects
                .collisions
                .as_ref()
                .map(|c| (c.stiffness, c.damping))
                .unwrap_or((1.0, 1e-6));
            (
                s.fluid.viscosity,
                s.fluid.density,
                DuctGeometry {
                    width: s.flow.duct_width,
                    height: s.flow.duct_height,
                },
                ParticleProperties {
                    radius: s.particles.radius,
                    density: s.particles.density,
                    mass: r.mass,
                },
                k,
                g,
                ModelConstants {
                    c0: s.flow.c0,
                    a0: s.flow.a0,
                },
            )
        }
        None => {
            let r = 1e-5;
            let rho = 3000.0;
            (
                1.64e-5,
                1.14,
                DuctGeometry::default(),
                ParticleProperties {
                    radius: r,
                    density: rho,
                    mass: 4.0 / 3.0 * std::f64::consts::PI * r * r * r * rho,
                },
                1.0,
                1e-6,
                ModelConstants::default(),
            )
        }
    };
    let rows = paper_table(nu, rho_f, duct, particle, k, g, c);
    if as_json {
        let v: Vec<_> = rows
            .iter()
            .map(|r| {
                json!({
                    "r_lambda": r.r_lambda,
                    "stokes_number": r.stokes_number,
                    "mean_velocity": r.mean_velocity,
                    "mean_dissipation": r.mean_dissipation,
                    "velocity_variance": r.velocity_variance,
                    "stokes_time": r.stokes_time,
                    "kolmogorov_time": r.kolmogorov_time,
                    "lagrangian_time": r.lagrangian_time,
                    "model_t_eta": r.model_t_eta,
                    "chi_variance": r.chi_variance,
                    "taylor_diffusivity": r.taylor_diffusivity,
                    "contact_time": r.contact_time,
                    "max_time_step": r.max_time_step,
                    "default_time_step": r.default_time_step,
                })
            })
            .collect();
        say!(
            "{}",
            serde_json::to_string_pretty(&v).map_err(|e| CliError::Io(e.to_string()))?
        );
        return Ok(());
    }
    say!(
        "Table I (computed; SI units). D_H = {:.6} m, ν = {nu:e} m²/s, ρ_f = {rho_f} kg/m³",
        duct.hydraulic_diameter()
    );
    say!(
        "{:>6} {:>9} {:>10} {:>11} {:>11} {:>10} {:>10} {:>10} {:>7} {:>10}",
        "Rλ",
        "St",
        "<u_s>",
        "<ε>",
        "σ_u²",
        "τ_η",
        "T_L",
        "t_η",
        "σ_χ²",
        "D_E"
    );
    for r in &rows {
        say!(
            "{:>6} {:>9.4} {:>10.4e} {:>11.4e} {:>11.4e} {:>10.3e} {:>10.3e} {:>10.3e} {:>7.3} {:>10.3e}",
            r.r_lambda,
            r.stokes_number,
            r.mean_velocity,
            r.mean_dissipation,
            r.velocity_variance,
            r.kolmogorov_time,
            r.lagrangian_time,
            r.model_t_eta,
            r.chi_variance,
            r.taylor_diffusivity
        );
    }
    let r0 = &rows[0];
    say!(
        "contact time t_c = π√(m_eff/k) = {:.4e} s; largest step t_c/5 = {:.4e} s; default t_c/20 = {:.4e} s",
        r0.contact_time,
        r0.max_time_step,
        r0.default_time_step
    );
    say!(
        "(the printed paper has two misprints: <u_s> at Rλ = 400 is 0.6817, not 6.817; σ_u² at Rλ = 900 is 11.91, not 1.191)"
    );
    Ok(())
}
