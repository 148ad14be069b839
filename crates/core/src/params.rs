//! Physical parameters from Rλ and the duct, fluid and particle data
//! (docs/MODEL.md §2, the paper's Table I). Everything is SI.

use serde::{Deserialize, Serialize};

/// Constants of the stochastic model (eq. 12).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModelConstants {
    /// Lagrangian structure-function constant C0 [-]; 7.0 as in the paper
    /// (it makes T_L/t_η = 0.0696 Rλ, docs/turbulence.md §1.1).
    pub c0: f64,
    /// Conditional acceleration constant a0 [-]; 3.3 as in the paper, which
    /// gives a0,eff ≈ 6.1 at Rλ = 1000 (docs/turbulence.md §1.3).
    pub a0: f64,
}

impl Default for ModelConstants {
    fn default() -> Self {
        Self { c0: 7.0, a0: 3.3 }
    }
}

/// The duct whose centre the paper's box sits in.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DuctGeometry {
    /// Width W [m]; 0.2 m in the paper.
    pub width: f64,
    /// Height H [m]; 0.358 m in the paper.
    pub height: f64,
}

impl Default for DuctGeometry {
    fn default() -> Self {
        Self {
            width: 0.2,
            height: 0.358,
        }
    }
}

impl DuctGeometry {
    /// Hydraulic diameter D_H = 2WH/(W+H) [m] (0.256631 m for the paper's duct).
    pub fn hydraulic_diameter(&self) -> f64 {
        2.0 * self.width * self.height / (self.width + self.height)
    }
}

/// Everything that follows from Rλ (Table I and the derived quantities of
/// docs/MODEL.md §2 and docs/turbulence.md §1.1, §4).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FlowParameters {
    /// Taylor-scale Reynolds number Rλ [-].
    pub r_lambda: f64,
    /// Kinematic viscosity ν [m²/s].
    pub viscosity: f64,
    /// Integral length L = D_H [m].
    pub integral_length: f64,
    /// Mean streaming velocity ⟨u_s⟩ = Rλ² ν/(15 D_H) [m/s] (eq. 13).
    pub mean_velocity: f64,
    /// Velocity variance σ_u² [m²/s²], with σ_u = ⟨u_s⟩ (eq. 16).
    pub velocity_variance: f64,
    /// Mean dissipation ⟨ε⟩ = σ_u³/D_H [m²/s³] (eq. 15).
    pub mean_dissipation: f64,
    /// Kolmogorov time τ_η = √(ν/⟨ε⟩) [s] (eq. 17).
    pub kolmogorov_time: f64,
    /// Lagrangian integral time at ⟨ε⟩, T_L = 2σ_u²/(C0⟨ε⟩) [s].
    pub lagrangian_time: f64,
    /// The model's t_η = C0 ν^{1/2}/(2 a0 ⟨ε⟩^{1/2}) [s] (eq. 12).
    pub model_t_eta: f64,
    /// Variance of χ = ln(ε/⟨ε⟩): σ_χ² = −0.354 + 0.289 ln Rλ [-].
    pub chi_variance: f64,
    /// Taylor diffusivity D_E = σ_u² T_L = 2νRλ²/(15 C0) [m²/s] (eqs. 32-33).
    pub taylor_diffusivity: f64,
    /// Conditional acceleration variance at ⟨ε⟩: a0 ⟨ε⟩^{3/2} ν^{-1/2} [m²/s⁴].
    pub acceleration_variance_at_mean: f64,
    /// The model constants used.
    pub constants: ModelConstants,
}

impl FlowParameters {
    /// The parameters of the paper's model at Rλ in the given duct.
    pub fn from_r_lambda(
        r_lambda: f64,
        viscosity: f64,
        duct: DuctGeometry,
        constants: ModelConstants,
    ) -> Self {
        let l = duct.hydraulic_diameter();
        let u = r_lambda * r_lambda * viscosity / (15.0 * l);
        Self::from_velocity(r_lambda, u, l, viscosity, constants)
    }

    fn from_velocity(
        r_lambda: f64,
        sigma_u: f64,
        l: f64,
        viscosity: f64,
        constants: ModelConstants,
    ) -> Self {
        let var = sigma_u * sigma_u;
        let eps = sigma_u * var / l;
        let tau_eta = (viscosity / eps).sqrt();
        let t_l = 2.0 * var / (constants.c0 * eps);
        let t_eta = constants.c0 * viscosity.sqrt() / (2.0 * constants.a0 * eps.sqrt());
        Self {
            r_lambda,
            viscosity,
            integral_length: l,
            mean_velocity: sigma_u,
            velocity_variance: var,
            mean_dissipation: eps,
            kolmogorov_time: tau_eta,
            lagrangian_time: t_l,
            model_t_eta: t_eta,
            chi_variance: chi_variance(r_lambda),
            taylor_diffusivity: var * t_l,
            acceleration_variance_at_mean: constants.a0 * eps.powf(1.5) / viscosity.sqrt(),
            constants,
        }
    }

    /// Parameters given σ_u and ⟨ε⟩ explicitly; Rλ follows from eq. 15,
    /// Rλ = σ_u² √(15/(ν⟨ε⟩)).
    pub fn from_explicit(
        sigma_u: f64,
        mean_dissipation: f64,
        viscosity: f64,
        constants: ModelConstants,
    ) -> Self {
        let var = sigma_u * sigma_u;
        let r_lambda = var * (15.0 / (viscosity * mean_dissipation)).sqrt();
        let l = sigma_u * var / mean_dissipation;
        Self::from_velocity(r_lambda, sigma_u, l, viscosity, constants)
    }

    /// Transit time of a box of length `lx` at ⟨u_s⟩ [s].
    pub fn transit_time(&self, lx: f64) -> f64 {
        lx / self.mean_velocity
    }
}

/// σ_χ² = −0.354 + 0.289 ln Rλ (eq. 12); negative below Rλ ≈ 3.4.
pub fn chi_variance(r_lambda: f64) -> f64 {
    -0.354 + 0.289 * r_lambda.ln()
}

/// Particle data that the Stokes number and contact time depend on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ParticleProperties {
    /// Radius r [m].
    pub radius: f64,
    /// Material density ρ_i [kg/m³].
    pub density: f64,
    /// Mass m [kg] (in 2D by the scene's mass convention, docs/MODEL.md §3.4).
    pub mass: f64,
}

/// Stokes relaxation time τ_i = 4r²ρ_i/(18νρ_f) [s] (eq. 18).
pub fn stokes_time(radius: f64, density: f64, viscosity: f64, fluid_density: f64) -> f64 {
    4.0 * radius * radius * density / (18.0 * viscosity * fluid_density)
}

/// Duration of a linear spring-dashpot contact, t_c = π/√(k/m_eff − (γ0/2m_eff)²)
/// [s]; with no damping this is π√(m_eff/k) (docs/MODEL.md §2).
pub fn contact_time(m_eff: f64, stiffness: f64, damping: f64) -> f64 {
    let w0sq = stiffness / m_eff;
    let g = damping / (2.0 * m_eff);
    let wd = (w0sq - g * g).max(w0sq * 1e-12).sqrt();
    std::f64::consts::PI / wd
}

/// The stability limit of the dashpot in the project's velocity-Verlet
/// order [-]: with the contact force computed from the positions and the
/// half-step velocities (docs/MODEL.md §1), the relative coordinate of a
/// pair in contact follows u' = (1 − c dt) u − ω0² dt x, x' = x + dt u'
/// (u the half-step velocity, c = γ0/m_eff, ω0² = k/m_eff), a linear map of
/// determinant 1 − c dt and trace 2 − c dt − (ω0 dt)². Its eigenvalues lie
/// inside the unit circle (Jury) exactly while c dt < 2 − (ω0 dt)²/2, which
/// this returns: above it a contact gains energy every step.
pub fn dashpot_stability_limit(m_eff: f64, stiffness: f64, dt: f64) -> f64 {
    2.0 - stiffness / m_eff * dt * dt / 2.0
}

/// Coefficient of normal restitution of the linear spring-dashpot,
/// e = exp(−πζ/√(1−ζ²)), ζ = γ0/(2√(m_eff k)).
pub fn restitution(m_eff: f64, stiffness: f64, damping: f64) -> f64 {
    let zeta = damping / (2.0 * (m_eff * stiffness).sqrt());
    if zeta >= 1.0 {
        0.0
    } else {
        (-std::f64::consts::PI * zeta / (1.0 - zeta * zeta).sqrt()).exp()
    }
}

/// One row of the paper's Table I, with the extra derived columns.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TableRow {
    pub r_lambda: f64,
    pub stokes_number: f64,
    pub mean_velocity: f64,
    pub mean_dissipation: f64,
    pub velocity_variance: f64,
    pub stokes_time: f64,
    pub kolmogorov_time: f64,
    pub lagrangian_time: f64,
    pub model_t_eta: f64,
    pub chi_variance: f64,
    pub taylor_diffusivity: f64,
    /// Pair contact time t_c [s] (m_eff = m/2).
    pub contact_time: f64,
    /// Largest accepted DEM step t_c/5 [s].
    pub max_time_step: f64,
    /// Default DEM step t_c/20 [s].
    pub default_time_step: f64,
}

/// The twelve Rλ of Table I.
pub const TABLE_R_LAMBDA: [f64; 12] = [
    50., 100., 150., 200., 300., 400., 500., 600., 700., 800., 900., 1000.,
];

/// Table I for the paper's particles (r = 1e-5 m, ρ = 3000 kg/m³, k = 1 N/m,
/// γ0 = 1e-6 kg/s), fluid (ν = 1.64e-5 m²/s, ρ_f = 1.14 kg/m³) and duct.
pub fn paper_table(
    viscosity: f64,
    fluid_density: f64,
    duct: DuctGeometry,
    particle: ParticleProperties,
    stiffness: f64,
    damping: f64,
    constants: ModelConstants,
) -> Vec<TableRow> {
    let tau_i = stokes_time(particle.radius, particle.density, viscosity, fluid_density);
    let _ = damping; // t_c of docs/MODEL.md §2 is the undamped π√(m_eff/k)
    let tc = contact_time(particle.mass / 2.0, stiffness, 0.0);
    TABLE_R_LAMBDA
        .iter()
        .map(|&rl| {
            let p = FlowParameters::from_r_lambda(rl, viscosity, duct, constants);
            TableRow {
                r_lambda: rl,
                stokes_number: tau_i / p.kolmogorov_time,
                mean_velocity: p.mean_velocity,
                mean_dissipation: p.mean_dissipation,
                velocity_variance: p.velocity_variance,
                stokes_time: tau_i,
                kolmogorov_time: p.kolmogorov_time,
                lagrangian_time: p.lagrangian_time,
                model_t_eta: p.model_t_eta,
                chi_variance: p.chi_variance,
                taylor_diffusivity: p.taylor_diffusivity,
                contact_time: tc,
                max_time_step: tc / 5.0,
                default_time_step: tc / 20.0,
            }
        })
        .collect()
}

/// A spread of particle radii: each particle's radius is drawn uniformly
/// from [r(1 − s), r(1 + s)] about the scene's radius r (the mean radius).
/// Equal disks crystallise above ρv ≈ 0.70; a spread frustrates the
/// triangular order, and dense packings up to random close packing (0.84
/// for disks) become reachable (docs/MODEL.md §4, size spread). Every size-dependent
/// quantity follows the particle's radius r_i: the contact distance
/// r_i + r_j, the wall distance r_i, the mass m (r_i/r)^e and the drag law's
/// constants (quadratic K ∝ 1/r_i, Stokes τ_i ∝ r_i², Schiller–Naumann both).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SizeSpread {
    /// Relative half-width s of the uniform radius distribution, 0 < s ≤ 0.5 [-].
    pub half_width: f64,
    /// Exponent e of the mass in the radius: 3 for spheres and the 2D
    /// sphere-mass convention, 2 for the 2D disk mass [-].
    pub mass_exponent: i32,
}

impl SizeSpread {
    /// The largest radius r(1 + s) [m].
    pub fn max_radius(&self, r: f64) -> f64 {
        r * (1.0 + self.half_width)
    }
    /// The smallest radius r(1 − s) [m].
    pub fn min_radius(&self, r: f64) -> f64 {
        r * (1.0 - self.half_width)
    }
    /// A radius from a uniform draw `u` in [0, 1) [m].
    pub fn radius(&self, r: f64, u: f64) -> f64 {
        r * (1.0 + self.half_width * (2.0 * u - 1.0))
    }
    /// The mean particle volume over the distribution in units of the
    /// volume at the mean radius, ⟨(r_i/r)^D⟩ = ((1+s)^{D+1} − (1−s)^{D+1}) /
    /// (2s(D+1)) [-]: the particle count of a volume fraction divides by it.
    pub fn mean_volume_factor(&self, d: usize) -> f64 {
        let s = self.half_width;
        let e = d as i32 + 1;
        ((1.0 + s).powi(e) - (1.0 - s).powi(e)) / (2.0 * s * e as f64)
    }
    /// The mass of a particle of radius ratio ρ = r_i/r over the mass at r [-].
    #[inline(always)]
    pub fn mass_ratio(&self, rho: f64) -> f64 {
        rho.powi(self.mass_exponent)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hydraulic_diameter_and_identities() {
        let d = DuctGeometry::default();
        assert!((d.hydraulic_diameter() - 0.256631).abs() < 1e-6);
        // docs/turbulence.md §0.4: Rλ = σ_u² √(15/(ν⟨ε⟩)) is an identity of eqs. 13-16.
        for rl in TABLE_R_LAMBDA {
            let p = FlowParameters::from_r_lambda(rl, 1.64e-5, d, ModelConstants::default());
            let back = p.velocity_variance * (15.0 / (p.viscosity * p.mean_dissipation)).sqrt();
            assert!((back / rl - 1.0).abs() < 1e-12);
            // T_L/t_η = 4 a0 Rλ/(C0² √15) = 0.0696 Rλ.
            assert!((p.lagrangian_time / p.model_t_eta / (0.0696 * rl) - 1.0).abs() < 1e-3);
            // t_transit/T_L = C0 Lx/(2 D_H) = 0.341 for the 2D box.
            assert!((p.transit_time(0.025) / p.lagrangian_time - 0.341).abs() < 1e-3);
        }
    }

    #[test]
    fn taylor_diffusivity_reference_values() {
        // docs/MODEL.md §5: D_E at Rλ = 50 / 300 / 1000.
        let d = DuctGeometry::default();
        for (rl, de) in [(50.0, 7.81e-4), (300.0, 2.81e-2), (1000.0, 0.312)] {
            let p = FlowParameters::from_r_lambda(rl, 1.64e-5, d, ModelConstants::default());
            assert!(
                (p.taylor_diffusivity / de - 1.0).abs() < 3e-3,
                "{rl}: {}",
                p.taylor_diffusivity
            );
        }
    }

    #[test]
    fn restitution_of_the_paper_contact() {
        let m = 4.0 / 3.0 * std::f64::consts::PI * 1e-15 * 3000.0;
        let e = restitution(m / 2.0, 1.0, 1e-6);
        assert!((e - 0.53).abs() < 0.01, "{e}");
        let tc = contact_time(m / 2.0, 1.0, 0.0);
        assert!((tc - 7.87e-6).abs() < 0.01e-6, "{tc}");
    }
}
