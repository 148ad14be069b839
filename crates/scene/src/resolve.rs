//! Validation of a parsed scene and its derived parameters.
//!
//! Every rule names the key, the value and the reason. Rules that span several
//! fields (the time step against the contact time, an inflow without an
//! outflow, ρv against random close packing) live here.

use crate::schema::*;
use ductmix_core::params::{contact_time, stokes_time};
use ductmix_core::space::{ball_volume, random_close_packing};
use ductmix_core::{DuctGeometry, FlowParameters, InputError, ModelConstants};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// A validated scene with everything that follows from it.
#[derive(Debug, Clone, Serialize)]
pub struct Resolved {
    pub scene: Scene,
    /// Sampling interval of the analysis [DEM steps] (`analysis.sample_every`
    /// or its default).
    pub sample_every: u64,
    /// The stepping scheme that runs (`time.scheme`, "auto" resolved).
    pub stepping: Stepping,
    /// Parameters from Rλ (or the explicit σ_u, ⟨ε⟩).
    pub params: FlowParameters,
    /// Particle mass m [kg] (2D by the scene's convention).
    pub mass: f64,
    /// Volume (2D: area) of one particle for ρv, the mean ⟨V_i⟩ with a size
    /// spread [m³ or m²].
    pub particle_volume: f64,
    /// Box volume (2D: area) [m³ or m²].
    pub box_volume: f64,
    /// Mean particle count at the target ρv.
    pub mean_particles: f64,
    /// Pair contact time π√(m_eff/k) with m_eff = m/2 (of the smallest
    /// particles with a size spread) [s], if collisions are on.
    pub contact_time: Option<f64>,
    /// DEM time step [s].
    pub dt: f64,
    /// Simulated duration [s].
    pub duration: f64,
    /// Number of DEM steps.
    pub steps: u64,
    /// Mean fluid velocity along x [m/s] (the uniform ⟨u_s⟩).
    pub mean_velocity: f64,
    /// Velocity of inserted particles [m/s].
    pub inflow_velocity: f64,
    /// Transit time Lx/u_in [s] (∞ without streaming).
    pub transit_time: f64,
    /// Tracer pool size (0 with turbulence off).
    pub pool_size: usize,
    /// Tracer step [s] (0 with turbulence off).
    pub tracer_step: f64,
    /// Stokes relaxation time τ_i [s].
    pub stokes_time: f64,
    /// Path of the initial LAMMPS data file, resolved against the scene's folder.
    pub initial_data: Option<PathBuf>,
    /// The solved duct mean flow and where the box sits in it.
    pub duct_flow: Option<DuctFlowResolved>,
    /// Human-readable list of the effects that are on.
    pub effects_on: Vec<String>,
    /// Non-fatal remarks (numbers the user should know).
    pub warnings: Vec<String>,
}

/// A duct mean flow resolved from a scene: what the flow solver needs and
/// where the particle box sits in the cross-section.
#[derive(Debug, Clone, Serialize)]
pub struct DuctFlowResolved {
    /// The solved model.
    pub model: DuctModel,
    pub width: f64,
    pub height: f64,
    pub viscosity: f64,
    pub bulk_velocity: f64,
    pub reynolds: f64,
    pub cells_y: usize,
    pub cells_z: usize,
    pub first_cell: f64,
    pub max_iterations: usize,
    pub wall_clamp_y_plus: f64,
    /// (y0, z0) of the box corner in the duct [m] (2D: z0 is the plane).
    pub box_origin: [f64; 2],
    /// Box faces [axis][min, max] that lie on the duct wall (they become
    /// contact walls, or reflecting faces with collisions off).
    pub wall_faces: [[bool; 2]; 3],
}

fn positive(key: &str, v: f64) -> Result<(), InputError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(InputError::new(key, v, "must be a finite number > 0"))
    }
}

/// Largest particle count a scene may ask for (memory: about 0.5 kB each).
pub const MAX_PARTICLES: f64 = 2.0e7;
/// Largest number of slices or boxes per axis.
pub const MAX_BINS: usize = 10_000;

/// Longest scene `name` [characters]: it is copied into every figure.
pub const MAX_NAME_CHARS: usize = 200;

/// The smallest macro step, in contact steps, the scene must allow for
/// `time.scheme = "auto"` to choose the multi-rate scheme [-]. Measured
/// (`ductmix bench multirate`, README): right after a fill of the paper's 2D
/// box the scheme gains 18× at an estimate of 298 (Rλ = 100) and 4.4× at 47
/// (Rλ = 250), and at 33 (Rλ = 300) three quarters of the work fall back;
/// in the steady state (a transit after the fill) it falls back at every
/// estimate of 74 and below and costs what the fixed step costs (0.93-1.26×,
/// noise), so the choice is harmless where the scheme cannot save. On the
/// paper's 3D box at Rλ = 300 (estimate 33) it ran at 0.75× the fixed step
/// after a quarter transit (`--case 3d-rl300`), so the threshold holds in
/// 3D too.
pub const AUTO_MIN_RATIO: f64 = 40.0;

/// The stepping scheme a scene runs with, and why.
#[derive(Debug, Clone, Serialize)]
pub struct Stepping {
    /// `Fixed` or `MultiRate` (never `Auto`).
    pub scheme: SteppingScheme,
    /// The macro step the scene allows, estimated before the run, in
    /// contact steps [-] (0 without collisions): the smallest of
    /// `max_step_ratio`, the tracer step, a tenth of the Stokes time, the
    /// sampling interval, and the steps in which a particle moving at the
    /// scene's velocity scale relative to its neighbours (σ_u with
    /// turbulence, the duct's bulk velocity, the entry slip, the settling
    /// velocity) crosses half the list skin.
    pub estimated_ratio: f64,
    /// Why this scheme, in words (for `check` and the manifest).
    pub reason: String,
}

/// `time.scheme` and `time.max_step_ratio`: validated, "auto" resolved.
fn stepping_scheme(
    s: &Scene,
    params: &FlowParameters,
    dt: f64,
    collisions: bool,
    (mean_velocity, inflow_velocity): (f64, f64),
    duct: Option<&DuctFlowResolved>,
    (tracer_step, tau_i, sample_every): (f64, f64, u64),
) -> Result<Stepping, InputError> {
    let asked = s.time.scheme;
    if asked == SteppingScheme::MultiRate && !collisions {
        return Err(InputError::new(
            "time.scheme",
            "multi-rate",
            "multi-rate stepping resolves contacts at the contact step and free flight in larger steps: without [effects.collisions] the fixed step is already the flow's own step; remove time.scheme",
        ));
    }
    if let Some(k) = s.time.max_step_ratio {
        if !(1..=1_000_000).contains(&k) {
            return Err(InputError::new(
                "time.max_step_ratio",
                k,
                "must be in 1..=1000000 (macro steps of up to that many contact steps)",
            ));
        }
        if asked == SteppingScheme::Fixed {
            return Err(InputError::new(
                "time.max_step_ratio",
                k,
                "applies to time.scheme = \"multi-rate\" or \"auto\" only",
            ));
        }
    }
    if !collisions {
        return Ok(Stepping {
            scheme: SteppingScheme::Fixed,
            estimated_ratio: 0.0,
            reason: "no collisions: the step is already the flow's own".into(),
        });
    }
    if let Some(sp) = s.particles.size_spread {
        if asked == SteppingScheme::MultiRate {
            return Err(InputError::new(
                "time.scheme",
                "multi-rate",
                format!(
                    "multi-rate stepping does not handle a size spread yet (particles.size_spread = {sp}; its contact bounds assume equal radii): use time.scheme = \"fixed\" or \"auto\""
                ),
            ));
        }
        return Ok(Stepping {
            scheme: SteppingScheme::Fixed,
            estimated_ratio: 0.0,
            reason: format!(
                "a size spread (particles.size_spread = {sp}): the multi-rate scheme does not handle it yet"
            ),
        });
    }
    let e = &s.effects;
    let radius = s.particles.radius;
    let skin = e.collisions.as_ref().map_or(radius, |c| {
        c.skin_or_default(radius, e.turbulence.is_some())
    });
    // The velocity at which neighbours move apart (or together).
    let mut u_rel = (mean_velocity - inflow_velocity).abs();
    if let Some(df) = duct {
        u_rel += df.bulk_velocity;
    } else if e.turbulence.is_some() {
        u_rel += params.velocity_variance.sqrt();
    }
    if let Some(g) = &e.gravity {
        u_rel += g.acceleration.iter().map(|a| a * a).sum::<f64>().sqrt() * tau_i;
    }
    let max_ratio = s.time.max_step_ratio.unwrap_or(1000) as f64;
    let mut k = max_ratio.min(0.1 * tau_i / dt).min(sample_every as f64);
    if u_rel > 0.0 {
        k = k.min(0.5 * skin / (u_rel * dt));
    }
    if tracer_step > 0.0 {
        k = k.min(tracer_step / dt);
    }
    let k = k.floor().max(1.0);
    let (scheme, reason) = match asked {
        SteppingScheme::Fixed => (SteppingScheme::Fixed, "time.scheme = \"fixed\"".to_string()),
        SteppingScheme::MultiRate => (
            SteppingScheme::MultiRate,
            "time.scheme = \"multi-rate\"".to_string(),
        ),
        SteppingScheme::Auto if k >= AUTO_MIN_RATIO => (
            SteppingScheme::MultiRate,
            format!(
                "auto: the scene allows macro steps of about {k:.0} steps, at least {AUTO_MIN_RATIO:.0}"
            ),
        ),
        SteppingScheme::Auto => (
            SteppingScheme::Fixed,
            format!(
                "auto: the scene allows macro steps of about {k:.0} steps only, below {AUTO_MIN_RATIO:.0}, where the multi-rate scheme does not pay"
            ),
        ),
    };
    Ok(Stepping {
        scheme,
        estimated_ratio: k,
        reason,
    })
}

/// Validate `scene` and derive its parameters. `base_dir` is the folder of the
/// scene file (for relative paths). The checks run section by section, in
/// the order of the scene file.
pub fn resolve(scene: &Scene, base_dir: Option<&Path>) -> Result<Resolved, InputError> {
    let s = scene;
    let mut warnings = Vec::new();
    let d = check_format(s)?;
    check_particles(s, d)?;
    check_domain(s, d)?;
    let params = flow_parameters(s, &mut warnings)?;
    let (mass, particle_volume, box_volume, mean_particles) = volumes(s, d)?;
    let (mean_velocity, duct_flow, inflow_velocity, transit_time) =
        velocities(s, d, &params, &mut warnings)?;
    let (tau_i, contact, dt, duration, steps) = stepping(s, mass, transit_time)?;
    let (mut pool_size, tracer_step) = tracers(s, d, &params, mean_particles, &mut warnings)?;
    if s.effects.turbulence.is_some() {
        // A tracer step that collapses (flow.a0 = 1e308 gives t_η = 0) is
        // work without end, not a run.
        let n = duration / tracer_step;
        if !(tracer_step.is_finite() && tracer_step > 0.0 && n <= 1e13) {
            return Err(InputError::new(
                "flow.a0",
                format!("{:e}", s.flow.a0),
                format!(
                    "gives the model's t_η = {:.3e} s and a tracer step of {tracer_step:.3e} s, {n:.3e} tracer steps for the run, beyond what one run can do (flow.a0, flow.c0 and Rλ set t_η)",
                    params.model_t_eta
                ),
            ));
        }
    }
    check_analysis(s, d, inflow_velocity)?;
    let warmup = s.analysis.warmup_transits * transit_time;
    if transit_time.is_finite() && warmup / dt > 1e13 {
        // A step count beyond what one run can do (1e308 spun forever).
        return Err(InputError::new(
            "analysis.warmup_transits",
            s.analysis.warmup_transits,
            format!(
                "a warm-up of {:.3e} steps, beyond what one run can do; the analysis starts after it",
                warmup / dt
            ),
        ));
    }
    if transit_time.is_finite() && warmup >= duration {
        // A run for its state or its speed alone may want this; say it.
        warnings.push(format!(
            "the warm-up ({warmup:.4e} s, analysis.warmup_transits = {}) is not shorter than the run ({duration:.4e} s = {:.4} transits): no analysis sample will be taken, and Λ(x), dΛ/dx and D will have no data",
            s.analysis.warmup_transits,
            duration / transit_time
        ));
    }
    let sample_every = s.analysis.sample_every.unwrap_or_else(|| {
        let per_transit = transit_time / dt;
        if per_transit.is_finite() {
            ((per_transit / 2000.0).round() as u64).max(50)
        } else {
            50
        }
    });
    let stepping = stepping_scheme(
        s,
        &params,
        dt,
        contact.is_some(),
        (mean_velocity, inflow_velocity),
        duct_flow.as_ref(),
        (tracer_step, tau_i, sample_every),
    )?;
    let initial_data = initial_data(s, base_dir)?;
    let effects_on = effects_on(
        s,
        &duct_flow,
        &mut pool_size,
        tracer_step,
        mean_velocity,
        &mut warnings,
    )?;
    let r = Resolved {
        scene: s.clone(),
        stepping,
        params,
        mass,
        particle_volume,
        box_volume,
        mean_particles,
        contact_time: contact,
        dt,
        duration,
        steps,
        sample_every,
        mean_velocity,
        inflow_velocity,
        transit_time,
        pool_size,
        tracer_step,
        stokes_time: tau_i,
        initial_data,
        duct_flow,
        effects_on,
        warnings,
    };
    // Memory is admitted before any of it is spent.
    if let Some((limit, source)) = ductmix_core::memory::limit() {
        crate::admission::admit(&r, limit, &source)?;
    }
    Ok(r)
}

/// The format version and the dimension.
fn check_format(s: &Scene) -> Result<usize, InputError> {
    if s.version != FORMAT_VERSION {
        return Err(InputError::new(
            "version",
            s.version,
            format!("this program reads scene format version {FORMAT_VERSION}"),
        ));
    }
    // The name goes into every manifest, figure caption and SVG: printable
    // text (XML 1.0 has no control characters, escaped or not) of a bounded
    // length.
    if let Some(c) = s.name.chars().find(|c| c.is_control()) {
        return Err(InputError::new(
            "name",
            s.name.escape_debug(),
            format!(
                "contains the control character U+{:04X}: a name is printed into every figure (SVG) and manifest; use printable text",
                c as u32
            ),
        ));
    }
    if s.name.chars().count() > MAX_NAME_CHARS {
        return Err(InputError::new(
            "name",
            format!("{}…", s.name.chars().take(40).collect::<String>()),
            format!(
                "{} characters, more than {MAX_NAME_CHARS}: a name is copied into every figure and manifest",
                s.name.chars().count()
            ),
        ));
    }
    let d = s.dimension;
    if d != 2 && d != 3 {
        return Err(InputError::new(
            "dimension",
            d,
            "must be 2 (disks) or 3 (spheres)",
        ));
    }
    Ok(d)
}

/// The particles: radius, density, volume fraction below random close packing.
fn check_particles(s: &Scene, d: usize) -> Result<(), InputError> {
    // Particles.
    let p = &s.particles;
    positive("particles.radius", p.radius)?;
    positive("particles.density", p.density)?;
    let rcp = random_close_packing(d);
    if !(p.volume_fraction.is_finite() && p.volume_fraction >= 0.0) {
        return Err(InputError::new(
            "particles.volume_fraction",
            p.volume_fraction,
            "must be a finite number >= 0",
        ));
    }
    if let Some(sp) = p.size_spread {
        if !(sp.is_finite() && sp > 0.0 && sp <= 0.5) {
            return Err(InputError::new(
                "particles.size_spread",
                sp,
                "must be in (0, 0.5]: the relative half-width s of the radii r(1 ± s) (leave it out for equal particles)",
            ));
        }
        if p.initial == InitialState::LammpsData {
            return Err(InputError::new(
                "particles.size_spread",
                sp,
                "does not apply to an initial state read from a LAMMPS data file (initial = \"lammps-data\"), whose atoms have one diameter: remove one of the two",
            ));
        }
    }
    if p.volume_fraction >= rcp {
        return Err(InputError::new(
            "particles.volume_fraction",
            p.volume_fraction,
            format!(
                "at or above random close packing ({rcp} for {}), which no packing of equal particles can exceed without overlaps",
                if d == 2 { "disks" } else { "spheres" }
            ),
        ));
    }
    Ok(())
}

/// The box and its faces.
fn check_domain(s: &Scene, d: usize) -> Result<(), InputError> {
    let p = &s.particles;
    // Domain.
    if s.domain.length.len() != d {
        return Err(InputError::new(
            "domain.length",
            format!("{:?}", s.domain.length),
            format!("needs {d} lengths (one per dimension) for dimension = {d}"),
        ));
    }
    for (i, &l) in s.domain.length.iter().enumerate() {
        let key = format!("domain.length[{i}]");
        positive(&key, l)?;
        if l < 2.0 * p.radius {
            return Err(InputError::new(
                key,
                l,
                format!(
                    "the box is smaller than one particle diameter ({:e} m)",
                    2.0 * p.radius
                ),
            ));
        }
    }
    let f = &s.domain.faces;
    if d == 2 && (f.z_min.is_some() || f.z_max.is_some()) {
        return Err(InputError::new(
            "domain.faces.z_min",
            "set",
            "z faces exist only in 3D (dimension = 3)",
        ));
    }
    let axes = f.per_axis(d);
    let names = ["x", "y", "z"];
    for (a, pair) in axes.iter().enumerate() {
        for (side, face) in pair.iter().enumerate() {
            let key = format!(
                "domain.faces.{}_{}",
                names[a],
                if side == 0 { "min" } else { "max" }
            );
            if *face == Face::Inflow && !(a == 0 && side == 0) {
                return Err(InputError::new(
                    key,
                    face.name(),
                    "inflow is only possible at x_min (x is the flow direction)",
                ));
            }
            if *face == Face::Outflow && !(a == 0 && side == 1) {
                return Err(InputError::new(
                    key,
                    face.name(),
                    "outflow is only possible at x_max (x is the flow direction)",
                ));
            }
        }
        if (pair[0] == Face::Periodic) != (pair[1] == Face::Periodic) {
            return Err(InputError::new(
                format!("domain.faces.{}_min", names[a]),
                pair[0].name(),
                format!(
                    "periodic faces come in pairs: {}_min is {} but {}_max is {}",
                    names[a],
                    pair[0].name(),
                    names[a],
                    pair[1].name()
                ),
            ));
        }
    }
    if f.x_min == Face::Inflow && f.x_max != Face::Outflow {
        return Err(InputError::new(
            "domain.faces.x_max",
            f.x_max.name(),
            "an inflow face needs an outflow face at x_max, or the box fills up",
        ));
    }
    if f.x_max == Face::Outflow && f.x_min != Face::Inflow {
        return Err(InputError::new(
            "domain.faces.x_min",
            f.x_min.name(),
            "an outflow face needs an inflow face at x_min, or the box empties",
        ));
    }
    Ok(())
}

/// The fluid and the flow parameters of Table I.
fn flow_parameters(s: &Scene, warnings: &mut Vec<String>) -> Result<FlowParameters, InputError> {
    // Fluid and flow.
    positive("fluid.viscosity", s.fluid.viscosity)?;
    positive("fluid.density", s.fluid.density)?;
    positive("flow.duct_width", s.flow.duct_width)?;
    positive("flow.duct_height", s.flow.duct_height)?;
    positive("flow.c0", s.flow.c0)?;
    positive("flow.a0", s.flow.a0)?;
    let constants = ModelConstants {
        c0: s.flow.c0,
        a0: s.flow.a0,
    };
    let duct = DuctGeometry {
        width: s.flow.duct_width,
        height: s.flow.duct_height,
    };
    let params = match (
        s.flow.r_lambda,
        s.flow.velocity_rms,
        s.flow.mean_dissipation,
    ) {
        (Some(_), Some(_), _) | (Some(_), _, Some(_)) => {
            return Err(InputError::new(
                "flow.r_lambda",
                "set",
                "give either flow.r_lambda or flow.velocity_rms with flow.mean_dissipation, not both",
            ));
        }
        (None, Some(u), Some(e)) => {
            positive("flow.velocity_rms", u)?;
            positive("flow.mean_dissipation", e)?;
            FlowParameters::from_explicit(u, e, s.fluid.viscosity, constants)
        }
        (None, Some(_), None) => {
            return Err(InputError::new(
                "flow.mean_dissipation",
                "missing",
                "flow.velocity_rms needs flow.mean_dissipation",
            ));
        }
        (None, None, Some(_)) => {
            return Err(InputError::new(
                "flow.velocity_rms",
                "missing",
                "flow.mean_dissipation needs flow.velocity_rms",
            ));
        }
        (rl, None, None) => {
            let rl = rl.unwrap_or(1000.0);
            positive("flow.r_lambda", rl)?;
            FlowParameters::from_r_lambda(rl, s.fluid.viscosity, duct, constants)
        }
    };
    let e = &s.effects;
    if e.turbulence.is_some() && params.chi_variance <= 0.0 {
        return Err(InputError::new(
            "flow.r_lambda",
            params.r_lambda,
            format!(
                "σ_χ² = −0.354 + 0.289 ln Rλ = {:.3} ≤ 0: the stochastic model needs Rλ > 3.4",
                params.chi_variance
            ),
        ));
    }
    if e.turbulence.is_some() && params.lagrangian_time < params.model_t_eta {
        warnings.push(format!(
            "Rλ = {} is below about 14.4, where T_L < t_η: the model is at its low-Reynolds limit (handled, but not physical)",
            params.r_lambda
        ));
    }
    Ok(params)
}

/// The scene's size spread with the mass exponent of its convention
/// (`None`: equal particles).
pub fn size_spread(s: &Scene, d: usize) -> Option<ductmix_core::params::SizeSpread> {
    s.particles
        .size_spread
        .map(|half_width| ductmix_core::params::SizeSpread {
            half_width,
            mass_exponent: match (d, s.particles.mass_2d) {
                (2, Mass2d::Disk) => 2,
                _ => 3,
            },
        })
}

/// The particle mass, the volumes and the mean particle count.
fn volumes(s: &Scene, d: usize) -> Result<(f64, f64, f64, f64), InputError> {
    let p = &s.particles;
    // Mass and volumes.
    let mass = match (d, p.mass_2d) {
        (2, Mass2d::Disk) => std::f64::consts::PI * p.radius * p.radius * p.density,
        _ => 4.0 / 3.0 * std::f64::consts::PI * p.radius.powi(3) * p.density,
    };
    // The mean particle volume: with a size spread ⟨V_i⟩, so that ρv
    // counts the particles' own volumes.
    let particle_volume =
        ball_volume(d, p.radius) * size_spread(s, d).map_or(1.0, |sp| sp.mean_volume_factor(d));
    let box_volume: f64 = s.domain.length.iter().product();
    let mean_particles = p.volume_fraction * box_volume / particle_volume;
    if mean_particles > MAX_PARTICLES {
        return Err(InputError::new(
            "particles.volume_fraction",
            p.volume_fraction,
            format!(
                "gives {mean_particles:.3e} particles in this box, above the limit of {MAX_PARTICLES:e} of one run (about 0.5 kB each)"
            ),
        ));
    }
    Ok((mass, particle_volume, box_volume, mean_particles))
}

/// The mean flow (uniform, or a duct flow and the box in it), the inflow
/// velocity and the transit time.
fn velocities(
    s: &Scene,
    d: usize,
    params: &FlowParameters,
    warnings: &mut Vec<String>,
) -> Result<(f64, Option<DuctFlowResolved>, f64, f64), InputError> {
    let p = &s.particles;
    let e = &s.effects;
    let f = &s.domain.faces;
    // Velocities.
    let mean_velocity = match &e.mean_flow {
        Some(MeanFlow::Uniform { velocity: Some(v) }) => {
            if !v.is_finite() {
                return Err(InputError::new(
                    "effects.mean_flow.velocity",
                    v,
                    "must be finite",
                ));
            }
            *v
        }
        _ => params.mean_velocity,
    };
    let mut duct_flow = None;
    let mean_velocity = if let Some(df) = e.mean_flow.as_ref().and_then(|m| m.duct()) {
        let model = e
            .mean_flow
            .as_ref()
            .and_then(|m| m.duct_model())
            .unwrap_or(DuctModel::KEpsilon);
        let ub = df.bulk_velocity.unwrap_or(params.mean_velocity);
        positive("effects.mean_flow.bulk_velocity", ub)?;
        positive("effects.mean_flow.first_cell", df.first_cell)?;
        for (key, n) in [
            ("effects.mean_flow.cells_y", df.cells_y),
            ("effects.mean_flow.cells_z", df.cells_z),
        ] {
            if !(2..=2000).contains(&n) {
                return Err(InputError::new(
                    key,
                    n,
                    "must be in 2..=2000 cells across the half-duct",
                ));
            }
        }
        if !(df.wall_clamp_y_plus.is_finite() && df.wall_clamp_y_plus >= 0.0) {
            return Err(InputError::new(
                "effects.mean_flow.wall_clamp_y_plus",
                df.wall_clamp_y_plus,
                "must be a finite number >= 0",
            ));
        }
        if df.max_iterations == 0 {
            return Err(InputError::new(
                "effects.mean_flow.max_iterations",
                0,
                "must be >= 1",
            ));
        }
        let (w, h) = (s.flow.duct_width, s.flow.duct_height);
        let ly = s.domain.length[1];
        let lz = if d == 3 { s.domain.length[2] } else { 0.0 };
        let origin = df
            .box_origin
            .unwrap_or([0.0, if d == 3 { 0.5 * (h - lz) } else { 0.5 * h }]);
        let tol = 1e-12 * w.max(h);
        if !(origin[0] >= -tol && origin[0] + ly <= w + tol) {
            return Err(InputError::new(
                "effects.mean_flow.box_origin",
                format!("{origin:?}"),
                format!(
                    "the box spans y = {} .. {} m, outside the duct width 0 .. {w} m",
                    origin[0],
                    origin[0] + ly
                ),
            ));
        }
        if d == 2 && !(origin[1] > 1e-6 * h && origin[1] < h * (1.0 - 1e-6)) {
            // A 2D box is the plane z = origin[1]: on a wall the fluid is at
            // rest, and nothing would cross the box.
            return Err(InputError::new(
                "effects.mean_flow.box_origin",
                format!("{origin:?}"),
                format!(
                    "a 2D box is the plane z = {} m, which must lie inside the duct height 0 .. {h} m, not on a wall (the fluid is at rest there)",
                    origin[1]
                ),
            ));
        }
        if !(origin[1] >= -tol && origin[1] + lz <= h + tol) {
            return Err(InputError::new(
                "effects.mean_flow.box_origin",
                format!("{origin:?}"),
                format!(
                    "the box spans z = {} .. {} m, outside the duct height 0 .. {h} m",
                    origin[1],
                    origin[1] + lz
                ),
            ));
        }
        if e.turbulence.is_some() && model != DuctModel::KEpsilon {
            return Err(InputError::new(
                "effects.mean_flow.model",
                model,
                "the stochastic turbulence in a duct needs k and ε everywhere: use model = \"k-epsilon\" (the laminar model has none, and the mixing length's local equilibrium gives k = 0 on the centre planes, where the model would have no time scale)",
            ));
        }
        if f.x_min == Face::Inflow && p.volume_fraction > 0.2 {
            return Err(InputError::new(
                "particles.volume_fraction",
                p.volume_fraction,
                "above 0.2 with a duct mean flow: particles enter at the local rate ρv u(y,z) by random placement, which cannot pack densely (use the uniform mean flow for dense inflow)",
            ));
        }
        let mut wall_faces = [[false; 2]; 3];
        wall_faces[1] = [origin[0].abs() <= tol, (origin[0] + ly - w).abs() <= tol];
        if d == 3 {
            wall_faces[2] = [origin[1].abs() <= tol, (origin[1] + lz - h).abs() <= tol];
        }
        for (a, pair) in wall_faces.iter().enumerate().skip(1) {
            for (side, on) in pair.iter().enumerate() {
                if *on {
                    warnings.push(format!(
                        "domain.faces.{}_{} lies on the duct wall: it is a {} wall",
                        ["x", "y", "z"][a],
                        if side == 0 { "min" } else { "max" },
                        if e.collisions.is_some() {
                            "contact"
                        } else {
                            "reflecting (collisions are off)"
                        }
                    ));
                }
            }
        }
        let dh = 2.0 * w * h / (w + h);
        duct_flow = Some(DuctFlowResolved {
            model,
            width: w,
            height: h,
            viscosity: s.fluid.viscosity,
            bulk_velocity: ub,
            reynolds: ub * dh / s.fluid.viscosity,
            cells_y: df.cells_y,
            cells_z: df.cells_z,
            first_cell: df.first_cell,
            max_iterations: df.max_iterations,
            wall_clamp_y_plus: df.wall_clamp_y_plus,
            box_origin: origin,
            wall_faces,
        });
        ub
    } else {
        mean_velocity
    };
    let inflow_velocity = p.inflow_velocity.unwrap_or(mean_velocity);
    if !inflow_velocity.is_finite() {
        return Err(InputError::new(
            "particles.inflow_velocity",
            inflow_velocity,
            "must be finite",
        ));
    }
    if f.x_min == Face::Inflow && inflow_velocity <= 0.0 {
        return Err(InputError::new(
            "particles.inflow_velocity",
            inflow_velocity,
            "must be > 0 with an inflow face: particles must enter the box",
        ));
    }
    let lx = s.domain.length[0];
    let transit_time = if inflow_velocity.abs() > 0.0 {
        lx / inflow_velocity.abs()
    } else {
        f64::INFINITY
    };
    Ok((mean_velocity, duct_flow, inflow_velocity, transit_time))
}

/// The contact time, the step (refused above t_c/5), the duration and the
/// step count.
fn stepping(
    s: &Scene,
    mass: f64,
    transit_time: f64,
) -> Result<(f64, Option<f64>, f64, f64, u64), InputError> {
    let p = &s.particles;
    let e = &s.effects;
    let f = &s.domain.faces;
    // Contact and time step.
    let tau_i = stokes_time(p.radius, p.density, s.fluid.viscosity, s.fluid.density);
    let mut contact = None;
    if let Some(c) = &e.collisions {
        positive("effects.collisions.stiffness", c.stiffness)?;
        if !(c.damping.is_finite() && c.damping >= 0.0) {
            return Err(InputError::new(
                "effects.collisions.damping",
                c.damping,
                "must be a finite number >= 0",
            ));
        }
        if let Some(skin) = c.skin {
            positive("effects.collisions.skin", skin)?;
        }
        // With a size spread, the shortest contact: two of the smallest.
        let smallest =
            size_spread(s, s.dimension).map_or(1.0, |sp| sp.mass_ratio(1.0 - sp.half_width));
        contact = Some(contact_time(smallest * mass / 2.0, c.stiffness, 0.0));
    }
    let dt = match s.time.step {
        Some(h) => {
            positive("time.step", h)?;
            h
        }
        None => match contact {
            Some(tc) => tc / 20.0,
            None if transit_time.is_finite() => transit_time / 2000.0,
            None => tau_i.max(1e-6),
        },
    };
    if let Some(tc) = contact {
        if dt > tc / 5.0 {
            return Err(InputError::new(
                "time.step",
                dt,
                format!(
                    "above t_c/5 = {:.4e} s of the contact law (t_c = π√(m_eff/k) = {:.4e} s): contacts would be unstable or inaccurate; use ≤ t_c/20 = {:.4e} s",
                    tc / 5.0,
                    tc,
                    tc / 20.0
                ),
            ));
        }
    }
    if let (Some(c), Some(_)) = (&e.collisions, contact) {
        // The dashpot's own stability limit for this step (docs/MODEL.md §3),
        // at half of it: as t_c/5 keeps the spring at a third of its limit.
        let m_eff = mass / 2.0;
        let limit = ductmix_core::params::dashpot_stability_limit(m_eff, c.stiffness, dt);
        let c_dt = c.damping * dt / m_eff;
        if c_dt > 0.5 * limit {
            return Err(InputError::new(
                "effects.collisions.damping",
                c.damping,
                format!(
                    "γ0 dt/m_eff = {c_dt:.4e} with the step {dt:.4e} s and m_eff = m/2 = {m_eff:.4e} kg: above half the dashpot's stability limit 2 − (ω0 dt)²/2 = {limit:.4} (docs/MODEL.md §3); a contact would gain energy every step. Use γ0 ≤ {:.4e} kg/s or a shorter time.step",
                    0.5 * limit * m_eff / dt
                ),
            ));
        }
    }
    if f.x_min == Face::Inflow && transit_time < 10.0 * dt {
        // Blame the key the user set: the step if given, else what sets the
        // velocity (the step is then the contact's own, t_c/20).
        let (key, value) = if let Some(step) = s.time.step {
            ("time.step", format!("{step:e}"))
        } else if let Some(u) = s.particles.inflow_velocity {
            ("particles.inflow_velocity", format!("{u:e}"))
        } else if let Some(MeanFlow::Uniform { velocity: Some(u) }) = &s.effects.mean_flow {
            ("effects.mean_flow.velocity", format!("{u:e}"))
        } else if let (Some(rl), None | Some(MeanFlow::Uniform { .. })) =
            (s.flow.r_lambda, &s.effects.mean_flow)
        {
            // ⟨u_s⟩ ∝ Rλ² (eq. 13).
            ("flow.r_lambda", format!("{rl:e}"))
        } else {
            ("time.step", format!("{dt:e}"))
        };
        return Err(InputError::new(
            key,
            value,
            format!(
                "a particle crosses the box in {transit_time:.3e} s, fewer than 10 steps of {dt:.3e} s: the inflow and the analysis cannot be resolved (lower the velocity, lengthen the box, or shorten time.step)"
            ),
        ));
    }
    let duration = match (s.time.duration, s.time.transits) {
        (Some(_), Some(_)) => {
            return Err(InputError::new(
                "time.duration",
                "set",
                "give either time.duration or time.transits, not both",
            ));
        }
        (Some(t), None) => {
            positive("time.duration", t)?;
            t
        }
        (None, tr) => {
            let tr = tr.unwrap_or(2.0);
            positive("time.transits", tr)?;
            if !transit_time.is_finite() {
                return Err(InputError::new(
                    "time.transits",
                    tr,
                    "there is no streaming velocity, so a transit is undefined: give time.duration",
                ));
            }
            tr * transit_time
        }
    };
    // Round-off in duration/dt must not add a step (4e-5/4e-7 = 100.00000000000001).
    let steps_f = (duration / dt * (1.0 - 1e-12)).ceil().max(1.0);
    if steps_f > 1e13 {
        return Err(InputError::new(
            "time.duration",
            duration,
            format!("needs {steps_f:.3e} steps of {dt:.3e} s, beyond what one run can do"),
        ));
    }
    let steps = steps_f as u64;
    Ok((tau_i, contact, dt, duration, steps))
}

/// Drag, turbulence (the tracer pool and step) and gravity.
fn tracers(
    s: &Scene,
    d: usize,
    params: &FlowParameters,
    mean_particles: f64,
    warnings: &mut Vec<String>,
) -> Result<(usize, f64), InputError> {
    let e = &s.effects;
    // Drag.
    if let Some(Drag::Quadratic { drag_coefficient }) = &e.drag {
        positive("effects.drag.drag_coefficient", *drag_coefficient)?;
    }
    // Turbulence.
    let (mut pool_size, mut tracer_step) = (0, 0.0);
    if let Some(t) = &e.turbulence {
        if e.drag.is_none() {
            return Err(InputError::new(
                "effects.turbulence",
                "on",
                "the turbulence acts on particles only through drag: add [effects.drag] or remove [effects.turbulence]",
            ));
        }
        if !(t.step_ratio.is_finite() && t.step_ratio > 0.0 && t.step_ratio <= 100.0) {
            return Err(InputError::new(
                "effects.turbulence.step_ratio",
                t.step_ratio,
                "must be in (0, 100] (tracer step in units of t_η(⟨ε⟩); 0.2 recommended)",
            ));
        }
        if t.integrator != Integrator::Exact && t.step_ratio > 0.02 {
            warnings.push(format!(
                "integrator {} at h = {} t_η is biased and may diverge (docs/turbulence.md §2.3): it is a reference only",
                t.integrator.name(),
                t.step_ratio
            ));
        }
        pool_size = match t.pool_size {
            Some(0) => {
                return Err(InputError::new(
                    "effects.turbulence.pool_size",
                    0,
                    "must be >= 1",
                ));
            }
            Some(n) => n,
            None => ((2.0 * mean_particles).ceil() as usize).max(1),
        };
        if pool_size as f64 > 2.0 * MAX_PARTICLES {
            return Err(InputError::new(
                "effects.turbulence.pool_size",
                pool_size,
                format!("above the limit of {:e}", 2.0 * MAX_PARTICLES),
            ));
        }
        tracer_step = t.step_ratio * params.model_t_eta;
    }
    if let Some(g) = &e.gravity {
        if g.acceleration.len() != d {
            return Err(InputError::new(
                "effects.gravity.acceleration",
                format!("{:?}", g.acceleration),
                format!("needs {d} components for dimension = {d}"),
            ));
        }
        if g.acceleration.iter().any(|a| !a.is_finite()) {
            return Err(InputError::new(
                "effects.gravity.acceleration",
                format!("{:?}", g.acceleration),
                "components must be finite",
            ));
        }
    }
    Ok((pool_size, tracer_step))
}

/// The analysis, output and PDE settings.
fn check_analysis(s: &Scene, d: usize, inflow_velocity: f64) -> Result<(), InputError> {
    let lx = s.domain.length[0];
    // Analysis.
    let a = &s.analysis;
    if a.slices == 0 || a.slices > MAX_BINS {
        return Err(InputError::new(
            "analysis.slices",
            a.slices,
            format!("must be in 1..={MAX_BINS}"),
        ));
    }
    if a.boxes == 0 || a.boxes > MAX_BINS {
        return Err(InputError::new(
            "analysis.boxes",
            a.boxes,
            format!("must be in 1..={MAX_BINS}"),
        ));
    }
    if a.boxes_z == 0 || a.boxes_z > MAX_BINS || (d == 2 && a.boxes_z != 1) {
        return Err(InputError::new(
            "analysis.boxes_z",
            a.boxes_z,
            format!("must be 1 in 2D and in 1..={MAX_BINS} in 3D"),
        ));
    }
    if let Some(xs) = &a.slice_positions {
        if xs.is_empty() || xs.len() > MAX_BINS {
            return Err(InputError::new(
                "analysis.slice_positions",
                xs.len(),
                format!("needs 1..={MAX_BINS} positions"),
            ));
        }
        for (i, &x) in xs.iter().enumerate() {
            if !(x.is_finite() && (0.0..=lx).contains(&x)) {
                return Err(InputError::new(
                    format!("analysis.slice_positions[{i}]"),
                    x,
                    format!("must lie in [0, Lx = {lx}]"),
                ));
            }
        }
    }
    if let Some(w) = a.slice_width {
        positive("analysis.slice_width", w)?;
        if w > lx {
            return Err(InputError::new(
                "analysis.slice_width",
                w,
                format!("wider than the box (Lx = {lx})"),
            ));
        }
    }
    if a.sample_every == Some(0) {
        return Err(InputError::new(
            "analysis.sample_every",
            0,
            "must be >= 1 step",
        ));
    }
    if !(a.warmup_transits.is_finite() && a.warmup_transits >= 0.0) {
        return Err(InputError::new(
            "analysis.warmup_transits",
            a.warmup_transits,
            "must be a finite number >= 0",
        ));
    }
    if a.batches < 2 || a.batches > 1000 {
        return Err(InputError::new(
            "analysis.batches",
            a.batches,
            "must be in 2..=1000 (batch means need at least two batches)",
        ));
    }
    if s.output.snapshots > 1000 {
        return Err(InputError::new(
            "output.snapshots",
            s.output.snapshots,
            "must be <= 1000",
        ));
    }
    positive("output.checkpoint_interval", s.output.checkpoint_interval)?;
    positive("output.overlap_warning", s.output.overlap_warning)?;
    if s.output.time_series_rows > 1_000_000 {
        return Err(InputError::new(
            "output.time_series_rows",
            s.output.time_series_rows,
            "must be <= 1e6",
        ));
    }
    if let Some(pde) = &s.pde {
        if pde.dimension != 1 && pde.dimension != 2 {
            return Err(InputError::new(
                "pde.dimension",
                pde.dimension,
                "must be 1 (in y) or 2 (the y–z cross-section)",
            ));
        }
        if pde.dimension == 2 && d != 3 {
            return Err(InputError::new(
                "pde.dimension",
                2,
                "the cross-section solver needs a 3D scene (a z extent)",
            ));
        }
        if !(2..=100_000).contains(&pde.cells_y) {
            return Err(InputError::new(
                "pde.cells_y",
                pde.cells_y,
                "must be in 2..=1e5",
            ));
        }
        if pde.dimension == 2 && (pde.cells_z == 0 || pde.cells_y * pde.cells_z > 4_000_000) {
            return Err(InputError::new(
                "pde.cells_z",
                pde.cells_z,
                "must be >= 1 with cells_y × cells_z ≤ 4e6",
            ));
        }
        if !(1..=10_000_000).contains(&pde.steps) {
            return Err(InputError::new(
                "pde.steps",
                pde.steps,
                "must be in 1..=1e7",
            ));
        }
        if let Some(dv) = pde.diffusivity {
            positive("pde.diffusivity", dv)?;
        }
        // Checked here, before the particle run, although only a duct
        // scene's PDE reads it: a value that fails late loses the run.
        positive("pde.turbulent_schmidt", pde.turbulent_schmidt)?;
        if inflow_velocity <= 0.0 {
            return Err(InputError::new(
                "pde",
                "on",
                "the PDE marches in x with ⟨u_s⟩ > 0: give the scene a positive streaming velocity",
            ));
        }
    }
    Ok(())
}

/// The initial state and its data file.
fn initial_data(s: &Scene, base_dir: Option<&Path>) -> Result<Option<PathBuf>, InputError> {
    let p = &s.particles;
    // Initial state.
    let initial_data = match (p.initial, &p.initial_data) {
        (InitialState::LammpsData, None) => {
            return Err(InputError::new(
                "particles.initial_data",
                "missing",
                "initial = \"lammps-data\" needs the path of the data file",
            ));
        }
        (InitialState::LammpsData, Some(path)) => {
            let full = base_dir
                .map(|b| b.join(path))
                .unwrap_or_else(|| PathBuf::from(path));
            if !full.is_file() {
                return Err(InputError::new(
                    "particles.initial_data",
                    path,
                    format!("file not found: {}", full.display()),
                ));
            }
            Some(full)
        }
        (_, Some(path)) => {
            return Err(InputError::new(
                "particles.initial_data",
                path,
                "only used with initial = \"lammps-data\"",
            ));
        }
        _ => None,
    };
    Ok(initial_data)
}

/// The effects that are on, in words (and the pool of a duct scene, whose
/// particles carry their own tracers).
fn effects_on(
    s: &Scene,
    duct_flow: &Option<DuctFlowResolved>,
    pool_size: &mut usize,
    tracer_step: f64,
    mean_velocity: f64,
    warnings: &mut Vec<String>,
) -> Result<Vec<String>, InputError> {
    let e = &s.effects;
    let mut effects_on = Vec::new();
    if let Some(c) = &e.collisions {
        effects_on.push(format!(
            "collisions: linear spring-dashpot, k = {} N/m, γ0 = {} kg/s",
            c.stiffness, c.damping
        ));
    }
    if let Some(dr) = &e.drag {
        effects_on.push(match dr {
            Drag::Quadratic { drag_coefficient } => {
                format!("drag: quadratic, C_D = {drag_coefficient}")
            }
            other => format!("drag: {}", other.name()),
        });
    }
    if let (Some(t), Some(_)) = (&e.turbulence, &duct_flow) {
        if t.integrator != Integrator::Exact {
            return Err(InputError::new(
                "effects.turbulence.integrator",
                t.integrator.name(),
                "a duct mean flow advances its particle-bound tracers with the exact integrator of the well-mixed form only",
            ));
        }
        *pool_size = 0;
        effects_on.push(format!(
            "turbulence: one tracer per particle (second-order well-mixed form) with the local σ_u, ∇σ_u, ε and Rλ of the k-ε field, exact integrator, h = {} × the smallest local t_η in the box (set after the flow solve)",
            t.step_ratio
        ));
    } else if let Some(t) = &e.turbulence {
        effects_on.push(format!(
            "turbulence: reynolds, {} tracers, integrator {}, h = {} t_η = {:.3e} s",
            *pool_size,
            t.integrator.name(),
            t.step_ratio,
            tracer_step
        ));
    }
    match &duct_flow {
        Some(df) => effects_on.push(format!(
            "mean flow: {} duct flow solved on {} × {} cells of the quarter duct, bulk {:.5} m/s (Re_DH = {:.0}), box at (y0, z0) = ({}, {}) m",
            df.model, df.cells_y, df.cells_z, df.bulk_velocity, df.reynolds, df.box_origin[0], df.box_origin[1]
        )),
        None if e.mean_flow.is_some() => {
            effects_on.push(format!("mean flow: uniform, {mean_velocity:.5} m/s"))
        }
        None => {}
    }
    if let Some(g) = &e.gravity {
        effects_on.push(format!("gravity: {:?} m/s²", g.acceleration));
    }
    if effects_on.is_empty() {
        warnings.push("no effect is on: particles move ballistically".into());
    }
    Ok(effects_on)
}
