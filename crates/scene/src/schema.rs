//! The scene schema. A missing `[effects.*]` table means that effect is off and
//! is not simulated at all. Every struct denies unknown fields; serde's error
//! then names the field, the expected ones, and the line and column.

use serde::{Deserialize, Serialize};

/// The current scene format version.
pub const FORMAT_VERSION: u32 = 1;

fn default_name() -> String {
    "scene".into()
}

/// One simulation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// Format version; must be 1. Lets the format evolve without guessing.
    pub version: u32,
    /// A short name, written into manifests and figure captions.
    #[serde(default = "default_name")]
    pub name: String,
    /// 2 (disks) or 3 (spheres).
    pub dimension: usize,
    /// Master seed; every random stream is derived from it and an entity id.
    pub seed: u64,
    pub domain: Domain,
    pub particles: Particles,
    #[serde(default)]
    pub fluid: Fluid,
    /// The turbulence level and the duct it belongs to.
    #[serde(default)]
    pub flow: Flow,
    #[serde(default)]
    pub time: Time,
    #[serde(default)]
    pub effects: Effects,
    #[serde(default)]
    pub analysis: Analysis,
    #[serde(default)]
    pub output: Output,
    /// The advection-diffusion solver run alongside (or by `ductmix pde`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pde: Option<Pde>,
}

/// The finite-difference solver of eq. 29 on the scene's box, sampled on the
/// analysis slices and boxes. In `ductmix run` it runs twice, with the D
/// fitted from the particles and with Taylor's D_E; `ductmix pde` runs it
/// with `diffusivity` (default D_E).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Pde {
    /// 1: in y only (eq. 29); 2: the y–z cross-section (3D scenes).
    #[serde(default = "Pde::d_dim")]
    pub dimension: usize,
    /// D [m²/s] for `ductmix pde`; default D_E of eq. 33.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diffusivity: Option<f64>,
    /// Cells across y; default 400 (10 per box of the default 20 boxes at least).
    #[serde(default = "Pde::d_cy")]
    pub cells_y: usize,
    /// Cells across z (dimension 2); default 10.
    #[serde(default = "Pde::d_cz")]
    pub cells_z: usize,
    /// x-steps over L_x; default 4000 (Crank–Nicolson is second order, and
    /// D_E mixes the paper's box within tens of micrometres: 4000 steps of
    /// 6 µm resolve it).
    #[serde(default = "Pde::d_steps")]
    pub steps: usize,
    /// Implicit-Euler half steps at the start (Rannacher); default 4.
    #[serde(default = "Pde::d_start")]
    pub start_steps: usize,
    /// Turbulent Schmidt number Sc_t of D = ν_t/Sc_t in duct scenes;
    /// default 0.71, the stochastic model's own ratio ν_t/(σ_u² T_L) =
    /// 9 C_μ C0/8 at C0 = 7 (so that D matches Taylor's σ_u² T_L locally).
    #[serde(default = "Pde::d_sct")]
    pub turbulent_schmidt: f64,
    /// The cross-section solver: "cholesky" (faer, exact linear algebra;
    /// default) or "adi" (alternating directions, cost linear in the cells,
    /// for large grids).
    #[serde(default)]
    pub solver: PdeSolver,
}

/// The cross-section solver of the PDE.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum PdeSolver {
    #[default]
    Cholesky,
    Adi,
}

impl Pde {
    fn d_dim() -> usize {
        1
    }
    fn d_cy() -> usize {
        400
    }
    fn d_cz() -> usize {
        10
    }
    fn d_steps() -> usize {
        4000
    }
    fn d_start() -> usize {
        4
    }
    fn d_sct() -> f64 {
        0.71
    }
}

impl Default for Pde {
    fn default() -> Self {
        Self {
            dimension: 1,
            diffusivity: None,
            cells_y: 400,
            cells_z: 10,
            steps: 4000,
            start_steps: 4,
            turbulent_schmidt: 0.71,
            solver: PdeSolver::Cholesky,
        }
    }
}

/// The simulation box [m] and what each face is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Domain {
    /// Box lengths [m]: [Lx, Ly] in 2D, [Lx, Ly, Lz] in 3D. x is the flow direction.
    pub length: Vec<f64>,
    #[serde(default)]
    pub faces: Faces,
}

/// What a face of the box does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum Face {
    /// New particles enter here (x_min only), species 1 in the lower half of
    /// the face and species 2 in the upper half.
    Inflow,
    /// Particles leave here and are removed (x_max only).
    Outflow,
    /// Periodic: leaving through it re-enters through the opposite face.
    Periodic,
    /// Elastic reflection of the particle (normal velocity reversed) and a
    /// fresh tracer drawn from the pool, as in the paper.
    Reflecting,
    /// A flat linear spring-dashpot wall with the collision law's coefficients
    /// (m_eff = m).
    Wall,
}

impl Face {
    pub fn name(&self) -> &'static str {
        match self {
            Face::Inflow => "inflow",
            Face::Outflow => "outflow",
            Face::Periodic => "periodic",
            Face::Reflecting => "reflecting",
            Face::Wall => "wall",
        }
    }
}

/// The faces of the box. Defaults are the paper's channel: inflow at x = 0,
/// outflow at x = Lx, reflecting transverse faces in y, periodic in z.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Faces {
    #[serde(default = "Faces::d_inflow")]
    pub x_min: Face,
    #[serde(default = "Faces::d_outflow")]
    pub x_max: Face,
    #[serde(default = "Faces::d_reflecting")]
    pub y_min: Face,
    #[serde(default = "Faces::d_reflecting")]
    pub y_max: Face,
    /// 3D only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub z_min: Option<Face>,
    /// 3D only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub z_max: Option<Face>,
}

impl Faces {
    fn d_inflow() -> Face {
        Face::Inflow
    }
    fn d_outflow() -> Face {
        Face::Outflow
    }
    fn d_reflecting() -> Face {
        Face::Reflecting
    }
    /// Faces as [min, max] per axis, with z defaulting to periodic.
    pub fn per_axis(&self, dimension: usize) -> Vec<[Face; 2]> {
        let mut v = vec![[self.x_min, self.x_max], [self.y_min, self.y_max]];
        if dimension == 3 {
            v.push([
                self.z_min.unwrap_or(Face::Periodic),
                self.z_max.unwrap_or(Face::Periodic),
            ]);
        }
        v
    }
}

impl Default for Faces {
    fn default() -> Self {
        Self {
            x_min: Face::Inflow,
            x_max: Face::Outflow,
            y_min: Face::Reflecting,
            y_max: Face::Reflecting,
            z_min: None,
            z_max: None,
        }
    }
}

/// How the mass of a 2D disk is computed (docs/MODEL.md §3.4).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum Mass2d {
    /// m = 4/3 π r³ ρ: a monolayer of spheres. Default, because it keeps the
    /// drag law (written for spheres) and the contact time the same in 2D and
    /// 3D; LAMMPS uses it too.
    #[default]
    Sphere,
    /// m = π r² ρ (per unit depth of 1 m), as LIGGGHTS does.
    Disk,
}

/// The initial state of the box.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum InitialState {
    /// No particles; the inflow fills the box.
    Empty,
    /// Filled at the target ρv, species by the side of the inflow face their
    /// y lies on, velocity ⟨u_s⟩ along x. Default: a run then needs no
    /// filling transit.
    #[default]
    Random,
    /// Read from a LAMMPS data file (`atom_style sphere`) named by `initial_data`.
    LammpsData,
}

/// The particles (both species are identical but for their colour).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Particles {
    /// Radius r [m]; the paper uses 1e-5 m.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub radius: f64,
    /// Material density ρ_i [kg/m³]; the paper uses 3000.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub density: f64,
    /// Volume fraction ρv [-] (eq. 20), kept constant by the inflow; below
    /// random close packing (0.84 for disks, 0.64 for spheres: the schema
    /// states the 2D bound).
    #[schemars(range(min = 0.0), extend("exclusiveMaximum" = 0.84))]
    pub volume_fraction: f64,
    /// 2D mass convention.
    #[serde(default)]
    pub mass_2d: Mass2d,
    #[serde(default)]
    pub initial: InitialState,
    /// Path of the LAMMPS data file when `initial = "lammps-data"` (relative
    /// to the scene file).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_data: Option<String>,
    /// Velocity of inserted and initial particles [m/s]; default ⟨u_s⟩.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inflow_velocity: Option<f64>,
    /// A spread of radii [-]: each particle's radius is drawn uniformly from
    /// [r(1 − s), r(1 + s)], 0 < s ≤ 0.5, about the mean `radius` r; mass,
    /// contact distance and drag follow each particle's own radius. Default:
    /// none (equal particles, as in the paper). Equal disks crystallise above
    /// ρv ≈ 0.70; a spread of s ≈ 0.2-0.3 keeps them disordered and packs
    /// them up to random close packing (0.84 for disks).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 0.0, max = 0.5))]
    pub size_spread: Option<f64>,
}

/// The carrier fluid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Fluid {
    /// Kinematic viscosity ν [m²/s]; default 1.64e-5 (the paper's air).
    #[serde(default = "Fluid::d_nu")]
    pub viscosity: f64,
    /// Density ρ_f [kg/m³]; default 1.14, the value the paper's Stokes numbers
    /// imply (air near 35 °C, docs/MODEL.md §2).
    #[serde(default = "Fluid::d_rho")]
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub density: f64,
}

impl Fluid {
    fn d_nu() -> f64 {
        1.64e-5
    }
    fn d_rho() -> f64 {
        1.14
    }
}

impl Default for Fluid {
    fn default() -> Self {
        Self {
            viscosity: Self::d_nu(),
            density: Self::d_rho(),
        }
    }
}

/// The turbulence level: Rλ, from which every parameter follows (docs/MODEL.md §2),
/// or explicit σ_u and ⟨ε⟩.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Flow {
    /// Taylor-scale Reynolds number Rλ [-]. Default 1000 (the paper's upper end).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub r_lambda: Option<f64>,
    /// Explicit rms velocity σ_u [m/s] (with `mean_dissipation`; replaces Rλ).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity_rms: Option<f64>,
    /// Explicit mean dissipation ⟨ε⟩ [m²/s³] (with `velocity_rms`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_dissipation: Option<f64>,
    /// Duct width W [m]; default 0.2 (the paper's duct).
    #[serde(default = "Flow::d_w")]
    pub duct_width: f64,
    /// Duct height H [m]; default 0.358.
    #[serde(default = "Flow::d_h")]
    pub duct_height: f64,
    /// C0 [-]; default 7 as in the paper.
    #[serde(default = "Flow::d_c0")]
    pub c0: f64,
    /// a0 [-]; default 3.3 as in the paper.
    #[serde(default = "Flow::d_a0")]
    pub a0: f64,
}

impl Flow {
    fn d_w() -> f64 {
        0.2
    }
    fn d_h() -> f64 {
        0.358
    }
    fn d_c0() -> f64 {
        7.0
    }
    fn d_a0() -> f64 {
        3.3
    }
}

impl Default for Flow {
    fn default() -> Self {
        Self {
            r_lambda: None,
            velocity_rms: None,
            mean_dissipation: None,
            duct_width: Self::d_w(),
            duct_height: Self::d_h(),
            c0: Self::d_c0(),
            a0: Self::d_a0(),
        }
    }
}

/// Time stepping and duration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Time {
    /// DEM step [s]. Default t_c/20 with collisions on (4e-7 s for the paper's
    /// particles), else the larger of that and 0.05 of the drag relaxation
    /// time. Refused above t_c/5.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub step: Option<f64>,
    /// Simulated duration [s]. Give either this or `transits`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub duration: Option<f64>,
    /// Duration in box transits Lx/⟨u_s⟩. Default 2 (one to fill and settle,
    /// one to measure).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub transits: Option<f64>,
    /// How the particles are stepped: "fixed" (every particle at `step`),
    /// "multi-rate" (contacts at `step`, free flight in macro steps of up to
    /// `max_step_ratio` steps; docs/MODEL.md §1.1) or "auto" (the default:
    /// multi-rate where the macro step the scene allows is long enough to
    /// pay, else fixed; the rule and the benchmark behind it are in
    /// docs/MODEL.md §1.1, and `check` and the manifest say which runs).
    #[serde(default, skip_serializing_if = "is_default")]
    pub scheme: SteppingScheme,
    /// Largest macro step of the multi-rate scheme in steps [-]. Default
    /// 1000 (the list skin and the tracer step bound it first at low Rλ).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 1))]
    pub max_step_ratio: Option<u64>,
}

/// The stepping scheme of the particles.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum SteppingScheme {
    /// Multi-rate where the scene's estimated macro step pays, else fixed
    /// (resolved once, in `resolve`; never reaches the engine).
    #[default]
    Auto,
    /// Every particle at the contact step.
    Fixed,
    /// Contacts at the contact step, free flight at the flow's own step.
    MultiRate,
}

impl SteppingScheme {
    pub fn name(&self) -> &'static str {
        match self {
            SteppingScheme::Auto => "auto",
            SteppingScheme::Fixed => "fixed",
            SteppingScheme::MultiRate => "multi-rate",
        }
    }
}

fn is_default<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}

/// The physical effects. A missing table is an effect that is off.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Effects {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub collisions: Option<Collisions>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drag: Option<Drag>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub turbulence: Option<Turbulence>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_flow: Option<MeanFlow>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gravity: Option<Gravity>,
}

/// The contact law.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum ContactLawKind {
    /// F = (k δ + γ0 v_n) n (eq. 4), net force not clipped.
    #[default]
    LinearSpringDashpot,
}

/// Particle-particle (and particle-wall) contacts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Collisions {
    #[serde(default)]
    pub law: ContactLawKind,
    /// Spring stiffness k [N/m]; the paper's 1.0.
    #[serde(default = "Collisions::d_k")]
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub stiffness: f64,
    /// Dashpot coefficient γ0 [kg/s]; the paper's 1e-6 (restitution 0.53).
    #[serde(default = "Collisions::d_g")]
    #[schemars(range(min = 0.0))]
    pub damping: f64,
    /// Neighbour-list skin [m]. Default 0.25 r without turbulence (uniform
    /// streaming never triggers a rebuild, so only the slow relative motion
    /// counts), r with turbulence: there neighbours move apart at up to σ_u
    /// (4.26 m/s at Rλ = 1000) and a thin skin rebuilds every step; on the
    /// paper's 2D scene at Rλ = 1000 skin r runs 1.5× faster than 0.25 r
    /// (`ductmix bench effects`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub skin: Option<f64>,
}

impl Collisions {
    fn d_k() -> f64 {
        1.0
    }
    fn d_g() -> f64 {
        1e-6
    }
    /// The list skin [m]: `skin`, else its default for particles of radius
    /// `radius` [m] with or without turbulence (see `skin`).
    pub fn skin_or_default(&self, radius: f64, turbulence: bool) -> f64 {
        self.skin
            .unwrap_or(if turbulence { radius } else { 0.25 * radius })
    }
}

impl Default for Collisions {
    fn default() -> Self {
        Self {
            law: ContactLawKind::default(),
            stiffness: Self::d_k(),
            damping: Self::d_g(),
            skin: None,
        }
    }
}

/// The drag law (docs/MODEL.md §3.3). All are integrated with an update that is
/// exact for a constant fluid velocity, so τ ≪ dt is stable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(tag = "law", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Drag {
    /// The paper's law: 1/τ = (3/8) ρ_f C_D |u_s − v| / (ρ_i r_i).
    Quadratic {
        /// C_D [-]; the paper's 0.45 (the Newton-regime value).
        #[serde(default = "d_cd")]
        drag_coefficient: f64,
    },
    /// τ = τ_i = 4r²ρ_i/(18νρ_f): right for Re_p ≪ 1.
    Stokes,
    /// C_D = 24/Re_p (1 + 0.15 Re_p^0.687), Re_p < 1000.
    SchillerNaumann,
}

fn d_cd() -> f64 {
    0.45
}

impl Drag {
    pub fn name(&self) -> &'static str {
        match self {
            Drag::Quadratic { .. } => "quadratic",
            Drag::Stokes => "stokes",
            Drag::SchillerNaumann => "schiller-naumann",
        }
    }
}

/// The integrator of the stochastic model.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum Integrator {
    /// Exact update with frozen coefficients; unconditionally stable.
    #[default]
    Exact,
    /// Euler–Maruyama, Itô reading of the dσ term (reference only).
    EulerIto,
    /// Euler–Maruyama with the Itô-to-Stratonovich drift correction (reference only).
    EulerStratonovich,
}

impl Integrator {
    pub fn name(&self) -> &'static str {
        match self {
            Integrator::Exact => "exact",
            Integrator::EulerIto => "euler-ito",
            Integrator::EulerStratonovich => "euler-stratonovich",
        }
    }
}

/// The turbulence model.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum TurbulenceModel {
    /// Eq. 12: Sawford's second-order model with log-normal ε.
    #[default]
    Reynolds,
}

/// Fluid velocity fluctuations seen by the particles, from a tracer pool.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Turbulence {
    #[serde(default)]
    pub model: TurbulenceModel,
    /// Number of tracers; default twice the mean particle count, so sharing is
    /// rare (docs/MODEL.md §3.6).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pool_size: Option<usize>,
    #[serde(default)]
    pub integrator: Integrator,
    /// Tracer step as a fraction of t_η(⟨ε⟩); default 0.2, where every
    /// stationary statistic is within 3 % (docs/turbulence.md §2.2). The fluid
    /// velocity is interpolated linearly inside DEM steps (u is C¹).
    #[serde(default = "Turbulence::d_ratio")]
    pub step_ratio: f64,
}

impl Turbulence {
    fn d_ratio() -> f64 {
        0.2
    }
}

impl Default for Turbulence {
    fn default() -> Self {
        Self {
            model: TurbulenceModel::Reynolds,
            pool_size: None,
            integrator: Integrator::Exact,
            step_ratio: 0.2,
        }
    }
}

/// The mean fluid velocity ⟨u_s⟩ along x.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(tag = "model", rename_all = "kebab-case", deny_unknown_fields)]
pub enum MeanFlow {
    /// Uniform ⟨u_s⟩ as in the paper.
    Uniform {
        /// [m/s]; default ⟨u_s⟩ from Rλ (eq. 13).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        velocity: Option<f64>,
    },
    /// Fully developed laminar duct flow (exact series as its check).
    Laminar(DuctFlow),
    /// Mixing-length duct flow (van Driest, Escudier cap, laminar switch
    /// below Re_DH = 2300); k and ε from local equilibrium.
    MixingLength(DuctFlow),
    /// Launder–Sharma low-Reynolds k-ε duct flow integrated to the wall.
    KEpsilon(DuctFlow),
}

impl MeanFlow {
    /// The duct settings, for the solved models.
    pub fn duct(&self) -> Option<&DuctFlow> {
        match self {
            MeanFlow::Uniform { .. } => None,
            MeanFlow::Laminar(d) | MeanFlow::MixingLength(d) | MeanFlow::KEpsilon(d) => Some(d),
        }
    }
    /// The solved model, `None` for the uniform mean flow.
    pub fn duct_model(&self) -> Option<DuctModel> {
        match self {
            MeanFlow::Uniform { .. } => None,
            MeanFlow::Laminar(_) => Some(DuctModel::Laminar),
            MeanFlow::MixingLength(_) => Some(DuctModel::MixingLength),
            MeanFlow::KEpsilon(_) => Some(DuctModel::KEpsilon),
        }
    }
    pub fn model_name(&self) -> &'static str {
        match self {
            MeanFlow::Uniform { .. } => "uniform",
            MeanFlow::Laminar(_) => "laminar",
            MeanFlow::MixingLength(_) => "mixing-length",
            MeanFlow::KEpsilon(_) => "k-epsilon",
        }
    }
}

/// The model of a solved duct mean flow, typed from the scene to the solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum DuctModel {
    /// Fully developed laminar flow.
    Laminar,
    /// Mixing length with van Driest damping.
    MixingLength,
    /// Launder–Sharma low-Reynolds k-ε.
    KEpsilon,
}

impl DuctModel {
    /// The scene's spelling of the model.
    pub fn name(self) -> &'static str {
        match self {
            DuctModel::Laminar => "laminar",
            DuctModel::MixingLength => "mixing-length",
            DuctModel::KEpsilon => "k-epsilon",
        }
    }
}

impl std::fmt::Display for DuctModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A mean flow solved on the duct cross-section (`flow.duct_width` ×
/// `flow.duct_height`), with the particle box placed inside it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DuctFlow {
    /// Bulk velocity U_b [m/s]; default ⟨u_s⟩ from Rλ (eq. 13), so that a
    /// scene's Rλ keeps its meaning.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bulk_velocity: Option<f64>,
    /// Cells across half the width (one quarter of the duct is solved, by
    /// symmetry); default 50, the grid compared with OpenFOAM.
    #[serde(default = "DuctFlow::d_cy")]
    pub cells_y: usize,
    /// Cells across half the height; default 80.
    #[serde(default = "DuctFlow::d_cz")]
    pub cells_z: usize,
    /// Width of the wall-adjacent cells [m]; default 6e-5 (y⁺ < 1 up to
    /// 4.3 m/s, as the low-Reynolds model needs).
    #[serde(default = "DuctFlow::d_first")]
    pub first_cell: f64,
    /// (y0, z0) of the particle box's corner in the duct [m]. Default: y0 = 0
    /// (the box starts at a wall); z0 = H/2 for a 2D box (the mid-plane),
    /// centred in z for a 3D box.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub box_origin: Option<[f64; 2]>,
    /// The turbulence is sampled at least this many wall units from a wall
    /// (the stochastic model's range ends in the buffer layer); default 30.
    #[serde(default = "DuctFlow::d_clamp")]
    pub wall_clamp_y_plus: f64,
    /// Outer-iteration limit; default 20000.
    #[serde(default = "DuctFlow::d_iter")]
    pub max_iterations: usize,
}

impl DuctFlow {
    fn d_cy() -> usize {
        50
    }
    fn d_cz() -> usize {
        80
    }
    fn d_first() -> f64 {
        6e-5
    }
    fn d_clamp() -> f64 {
        30.0
    }
    fn d_iter() -> usize {
        20_000
    }
}

impl Default for DuctFlow {
    fn default() -> Self {
        Self {
            bulk_velocity: None,
            cells_y: Self::d_cy(),
            cells_z: Self::d_cz(),
            first_cell: Self::d_first(),
            box_origin: None,
            wall_clamp_y_plus: Self::d_clamp(),
            max_iterations: Self::d_iter(),
        }
    }
}

/// Constant body acceleration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Gravity {
    /// Acceleration vector [m/s²], one component per dimension.
    pub acceleration: Vec<f64>,
}

/// Slices and boxes of the mixing analysis (paper sec. IV).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Analysis {
    /// Number of equally spaced slices across the box; default 20.
    #[serde(default = "Analysis::d_slices")]
    #[schemars(range(min = 1, max = 10000))]
    pub slices: usize,
    /// Explicit slice centres x_s [m] (replaces `slices`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slice_positions: Option<Vec<f64>>,
    /// Slice width [m]; default Lx/(2·slices).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slice_width: Option<f64>,
    /// Boxes n_s across y per slice; default 20.
    #[serde(default = "Analysis::d_boxes")]
    #[schemars(range(min = 1, max = 10000))]
    pub boxes: usize,
    /// Boxes n_s,z across z (3D; eqs. 35-36); default 1.
    #[serde(default = "Analysis::d_boxes_z")]
    #[schemars(range(min = 1))]
    pub boxes_z: usize,
    /// Sampling interval [DEM steps]; default the larger of 50 and 1/2000
    /// of a transit (50 above Rλ ≈ 300 in the paper's boxes; at low Rλ a
    /// transit is millions of steps and samples 50 steps apart are the same
    /// picture, while they would cap the multi-rate scheme's macro step).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sample_every: Option<u64>,
    /// Warm-up before counting, in transits; default 1 (the box is refilled
    /// by the inflow once).
    #[serde(default = "Analysis::d_warm")]
    #[schemars(range(min = 0.0))]
    pub warmup_transits: f64,
    /// Batches for the statistical errors (batch means); default 8.
    #[serde(default = "Analysis::d_batches")]
    #[schemars(range(min = 2, max = 1000))]
    pub batches: usize,
}

impl Analysis {
    fn d_slices() -> usize {
        20
    }
    fn d_boxes() -> usize {
        20
    }
    fn d_boxes_z() -> usize {
        1
    }
    fn d_warm() -> f64 {
        1.0
    }
    fn d_batches() -> usize {
        8
    }
}

impl Default for Analysis {
    fn default() -> Self {
        Self {
            slices: Self::d_slices(),
            slice_positions: None,
            slice_width: None,
            boxes: Self::d_boxes(),
            boxes_z: Self::d_boxes_z(),
            sample_every: None,
            warmup_transits: Self::d_warm(),
            batches: Self::d_batches(),
        }
    }
}

/// What a run writes besides the manifest and summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Output {
    /// Snapshots (SVG) written over the run; default 1 (at the end).
    #[serde(default = "Output::d_snap")]
    pub snapshots: usize,
    /// Also write every snapshot (and the final state) as VTK XML PolyData,
    /// `particles_NNN.vtp`, with the collection `particles.pvd` that
    /// ParaView plays; off by default (a 3D snapshot is MBs).
    #[serde(default)]
    pub vtk: bool,
    /// Also write every snapshot (and the final state) as a LAMMPS `dump
    /// custom` text file, `particles_NNN.lammpstrj` (OVITO reads the
    /// sequence); off by default.
    #[serde(default)]
    pub lammps_dump: bool,
    /// Also write the state as a LAMMPS data file (`atom_style sphere`,
    /// with velocities): `state.data` at the end and `state_NNN.data` at
    /// every snapshot. LAMMPS reads it with `read_data`, and a new scene
    /// starts from it with `initial = "lammps-data"`; off by default.
    #[serde(default)]
    pub lammps_data: bool,
    /// Time-series rows over the run; default 200.
    #[serde(default = "Output::d_rows")]
    pub time_series_rows: usize,
    /// Wall-clock seconds between checkpoints; default 300. A checkpoint is
    /// also written on SIGINT or SIGTERM.
    #[serde(default = "Output::d_ckpt")]
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub checkpoint_interval: f64,
    /// The 99th percentile of the overlap δ/r above which a run warns that
    /// its contacts leave the small-overlap regime the linear spring-dashpot
    /// models [-]; default 0.05 (5 % of the radius, where the contact force
    /// of real grains is already far from linear).
    #[serde(default = "Output::d_overlap")]
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub overlap_warning: f64,
}

impl Output {
    fn d_snap() -> usize {
        1
    }
    fn d_rows() -> usize {
        200
    }
    fn d_ckpt() -> f64 {
        300.0
    }
    fn d_overlap() -> f64 {
        0.05
    }
}

impl Default for Output {
    fn default() -> Self {
        Self {
            snapshots: Self::d_snap(),
            vtk: false,
            lammps_dump: false,
            lammps_data: false,
            time_series_rows: Self::d_rows(),
            checkpoint_interval: Self::d_ckpt(),
            overlap_warning: Self::d_overlap(),
        }
    }
}

impl Scene {
    /// A scene with every optional table present, used to list valid paths.
    pub fn fully_populated() -> Self {
        Scene {
            version: FORMAT_VERSION,
            name: "all".into(),
            dimension: 3,
            seed: 1,
            domain: Domain {
                length: vec![0.01, 0.001, 0.0003],
                faces: Faces {
                    z_min: Some(Face::Periodic),
                    z_max: Some(Face::Periodic),
                    ..Faces::default()
                },
            },
            particles: Particles {
                radius: 1e-5,
                density: 3000.0,
                volume_fraction: 0.2,
                size_spread: Some(0.2),
                mass_2d: Mass2d::Sphere,
                initial: InitialState::Random,
                initial_data: Some("x".into()),
                inflow_velocity: Some(1.0),
            },
            fluid: Fluid::default(),
            flow: Flow {
                r_lambda: Some(1.0),
                velocity_rms: Some(1.0),
                mean_dissipation: Some(1.0),
                ..Flow::default()
            },
            time: Time {
                step: Some(1.0),
                duration: Some(1.0),
                transits: Some(1.0),
                scheme: SteppingScheme::MultiRate,
                max_step_ratio: Some(1),
            },
            effects: Effects {
                collisions: Some(Collisions {
                    skin: Some(1.0),
                    ..Collisions::default()
                }),
                drag: Some(Drag::Quadratic {
                    drag_coefficient: 0.45,
                }),
                turbulence: Some(Turbulence {
                    pool_size: Some(1),
                    ..Turbulence::default()
                }),
                mean_flow: Some(MeanFlow::Uniform {
                    velocity: Some(1.0),
                }),
                gravity: Some(Gravity {
                    acceleration: vec![0.0, 0.0, 0.0],
                }),
            },
            analysis: Analysis {
                slice_positions: Some(vec![0.0]),
                sample_every: Some(1),
                slice_width: Some(1.0),
                ..Analysis::default()
            },
            output: Output::default(),
            pde: Some(Pde {
                diffusivity: Some(1.0),
                ..Pde::default()
            }),
        }
    }
}
