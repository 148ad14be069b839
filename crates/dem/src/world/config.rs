//! The configuration of a world: faces, the contact law's parameters, the
//! turbulence and duct couplings, and everything else resolved from a scene.

use super::*;

/// What a face does (mirrors the scene's `Face`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum FaceKind {
    Inflow,
    Outflow,
    Periodic,
    Reflecting,
    Wall,
}

/// The turbulence coupling: a pool of tracers, each particle bound to one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TurbulenceConfig {
    pub model: ModelParams,
    pub integrator: Integrator,
    pub pool_size: usize,
    /// Tracer step [s].
    pub step: f64,
}

/// A solved duct mean flow feeding the particles: the fluid velocity at a
/// particle is u(y,z) of the field and, with turbulence, σ_u w of the
/// particle's own tracer state, advanced every `tracer_step` with the local
/// σ_u, ∇σ_u, ε and Rλ at the particle (the second-order well-mixed form).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DuctCoupling {
    pub turbulence: bool,
    /// Step of the particle-bound tracers [s].
    pub tracer_step: f64,
    pub c0: f64,
    pub a0: f64,
    /// Floor on the local Rλ in σ_χ² and t_η (the model's range).
    pub r_lambda_floor: f64,
    /// Particles entering through x = 0 per second: ρv ∫ u dA / V_p [1/s].
    pub inflow_rate: f64,
    /// Largest u on the inflow face [m/s] (rejection sampling of entries).
    pub inflow_u_max: f64,
}

/// The field a duct scene samples (not serialised: re-attached on resume).
#[derive(Clone, Default)]
pub struct FieldHandle(pub Option<Arc<dyn TurbulenceField + Send + Sync>>);

impl std::fmt::Debug for FieldHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(if self.0.is_some() {
            "FieldHandle(attached)"
        } else {
            "FieldHandle(none)"
        })
    }
}

/// Multi-rate stepping (docs/MODEL.md §1.1): a particle that cannot touch
/// anything within a macro step H = k dt moves in one step of H; the
/// particles that may touch something (closed groups) and those near a face
/// are resolved at dt. With `max_ratio` = 1 it is the fixed step bit for bit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MultiRate {
    /// Largest H/dt [-]. Default 1000: at the paper's Rλ = 50 the list skin
    /// and the tracer step allow H of a few thousand dt, and beyond 1000 the
    /// classification pass is no longer the cost.
    pub max_ratio: u64,
    /// Largest H as a fraction of the drag relaxation time τ(s) at the
    /// largest slip bound [-]. Default 0.1: the free flight's position error
    /// ½H²|a| stays below 5 % of the distance the slip relaxes over H.
    pub drag_fraction: f64,
    /// Share of the particles in groups above which a macro step saves
    /// nothing and k fixed steps are taken instead [-]. Default 0.25: a
    /// member's step at dt costs about three fixed particle-steps (its group
    /// is stepped on its own, outside the fused block pass).
    pub fallback_fraction: f64,
    /// Tests only: a bound that ignores the relative velocity, so that the
    /// missed-contact check can be seen to fire.
    #[doc(hidden)]
    pub weak_bound: bool,
}

impl Default for MultiRate {
    fn default() -> Self {
        Self {
            max_ratio: 1000,
            drag_fraction: 0.1,
            fallback_fraction: 0.25,
            weak_bound: false,
        }
    }
}

pub use ductmix_core::params::SizeSpread;

/// Everything the world needs, resolved from a scene.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct WorldConfig<const D: usize> {
    #[serde(with = "arr")]
    pub lengths: [f64; D],
    /// Faces [min, max] per axis.
    pub faces: Vec<[FaceKind; 2]>,
    /// Radius r [m]: every particle's, or the mean of a size spread.
    pub radius: f64,
    /// Mass of a particle of radius r [kg].
    pub mass: f64,
    /// A spread of radii about `radius`; `None`: equal particles.
    #[serde(default)]
    pub sizes: Option<SizeSpread>,
    /// DEM step [s].
    pub dt: f64,
    pub contact: Option<ContactLaw>,
    pub drag: Option<DragLaw>,
    pub turbulence: Option<TurbulenceConfig>,
    /// Uniform mean fluid velocity along x [m/s] (used with drag).
    pub mean_velocity: f64,
    /// A solved duct mean flow instead of the uniform one.
    pub duct: Option<DuctCoupling>,
    /// Gravity [m/s²].
    pub gravity: Option<Vec<f64>>,
    /// Velocity of inserted particles along x [m/s].
    pub inflow_velocity: f64,
    /// Target volume fraction ρv of the inflow.
    pub volume_fraction: f64,
    pub seed: u64,
    /// Multi-rate stepping; `None`: every particle at dt (the fixed step).
    pub multirate: Option<MultiRate>,
}

impl<const D: usize> WorldConfig<D> {
    /// The largest radius of any particle [m].
    pub fn max_radius(&self) -> f64 {
        self.sizes
            .map_or(self.radius, |s| s.max_radius(self.radius))
    }
    /// The smallest radius of any particle [m].
    pub fn min_radius(&self) -> f64 {
        self.sizes
            .map_or(self.radius, |s| s.min_radius(self.radius))
    }
    /// The mean particle volume [m³] (m² in 2D).
    pub fn mean_particle_volume(&self) -> f64 {
        ductmix_core::space::ball_volume(D, self.radius)
            * self.sizes.map_or(1.0, |s| s.mean_volume_factor(D))
    }

    /// A box with the given faces and contact law and no other effect: no
    /// drag, turbulence, gravity or inflow (override fields as needed).
    pub fn collisions_only(
        lengths: [f64; D],
        faces: Vec<[FaceKind; 2]>,
        radius: f64,
        mass: f64,
        dt: f64,
        contact: Option<ContactLaw>,
    ) -> Self {
        Self {
            lengths,
            faces,
            radius,
            mass,
            sizes: None,
            dt,
            contact,
            drag: None,
            turbulence: None,
            mean_velocity: 0.0,
            duct: None,
            gravity: None,
            inflow_velocity: 0.0,
            volume_fraction: 0.0,
            seed: 1,
            multirate: None,
        }
    }
}

mod arr {
    use serde::{Deserialize, Deserializer, Serializer};
    pub fn serialize<S: Serializer, const D: usize>(a: &[f64; D], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(a.iter())
    }
    pub fn deserialize<'de, De: Deserializer<'de>, const D: usize>(
        d: De,
    ) -> Result<[f64; D], De::Error> {
        let v = Vec::<f64>::deserialize(d)?;
        v.try_into()
            .map_err(|_| serde::de::Error::custom("wrong length"))
    }
}
