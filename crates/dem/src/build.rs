//! From a resolved scene to a [`World`]: each effect is selected here, once.

use crate::drag::DragLaw;
use crate::lammps;
use crate::world::{ContactLaw, DuctCoupling, FaceKind, TurbulenceConfig, World, WorldConfig};
use ductmix_core::space::Vect;
use ductmix_scene::{Drag, Face, InitialState, Resolved};
use ductmix_turbulence::inhomogeneous::TurbulenceField;
use ductmix_turbulence::{Integrator, ModelParams};
use std::sync::Arc;

fn face(f: Face) -> FaceKind {
    match f {
        Face::Inflow => FaceKind::Inflow,
        Face::Outflow => FaceKind::Outflow,
        Face::Periodic => FaceKind::Periodic,
        Face::Reflecting => FaceKind::Reflecting,
        Face::Wall => FaceKind::Wall,
    }
}

/// What a duct scene needs besides the scene: the solved field seen from
/// the box, and numbers integrated from it by the caller.
#[derive(Clone)]
pub struct DuctInput {
    pub field: Arc<dyn TurbulenceField + Send + Sync>,
    /// Particles entering per second: ρv ∫ u dA / V_p [1/s].
    pub inflow_rate: f64,
    /// Largest u on the inflow face [m/s].
    pub inflow_u_max: f64,
    /// Step of the particle-bound tracers [s].
    pub tracer_step: f64,
}

impl std::fmt::Debug for DuctInput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DuctInput")
            .field("inflow_rate", &self.inflow_rate)
            .field("tracer_step", &self.tracer_step)
            .finish()
    }
}

/// The world configuration of a resolved scene.
pub fn config_from_scene<const D: usize>(r: &Resolved) -> WorldConfig<D> {
    config_with_duct(r, None)
}

/// The world configuration of a resolved scene with its duct field.
pub fn config_with_duct<const D: usize>(r: &Resolved, duct: Option<&DuctInput>) -> WorldConfig<D> {
    let s = &r.scene;
    let mut lengths = [0.0; D];
    lengths.copy_from_slice(&s.domain.length);
    let faces = s
        .domain
        .faces
        .per_axis(D)
        .into_iter()
        .map(|[a, b]| [face(a), face(b)])
        .collect::<Vec<_>>();
    let p = &s.particles;
    let e = &s.effects;
    // Box faces on the duct wall are walls (contact walls with collisions on).
    let mut faces = faces;
    if let Some(df) = &r.duct_flow {
        for a in 1..D {
            for side in 0..2 {
                if df.wall_faces[a][side] {
                    faces[a][side] = if e.collisions.is_some() {
                        FaceKind::Wall
                    } else {
                        FaceKind::Reflecting
                    };
                }
            }
        }
    }
    let contact = e.collisions.as_ref().map(|c| ContactLaw {
        stiffness: c.stiffness,
        damping: c.damping,
        skin: c.skin.unwrap_or(if e.turbulence.is_some() {
            p.radius
        } else {
            0.25 * p.radius
        }),
    });
    let drag = e.drag.as_ref().map(|d| match d {
        Drag::Quadratic { drag_coefficient } => {
            DragLaw::quadratic(p.radius, p.density, s.fluid.density, *drag_coefficient)
        }
        Drag::Stokes => DragLaw::stokes(p.radius, p.density, s.fluid.viscosity, s.fluid.density),
        Drag::SchillerNaumann => {
            DragLaw::schiller_naumann(p.radius, p.density, s.fluid.viscosity, s.fluid.density)
        }
    });
    let coupling = duct.map(|d| DuctCoupling {
        turbulence: e.turbulence.is_some(),
        tracer_step: d.tracer_step,
        c0: s.flow.c0,
        a0: s.flow.a0,
        r_lambda_floor: 20.0,
        inflow_rate: d.inflow_rate,
        inflow_u_max: d.inflow_u_max,
    });
    // In a duct the turbulence is carried by the particle-bound tracers.
    let turbulence = e
        .turbulence
        .as_ref()
        .filter(|_| duct.is_none())
        .map(|t| TurbulenceConfig {
            model: ModelParams::from_flow(&r.params),
            integrator: match t.integrator {
                ductmix_scene::Integrator::Exact => Integrator::Exact,
                ductmix_scene::Integrator::EulerIto => Integrator::EulerIto,
                ductmix_scene::Integrator::EulerStratonovich => Integrator::EulerStratonovich,
            },
            pool_size: r.pool_size,
            step: r.tracer_step,
        });
    WorldConfig {
        lengths,
        faces,
        radius: p.radius,
        mass: r.mass,
        dt: r.dt,
        contact,
        drag,
        turbulence,
        mean_velocity: r.mean_velocity,
        duct: coupling,
        gravity: e.gravity.as_ref().map(|g| g.acceleration.clone()),
        inflow_velocity: r.inflow_velocity,
        volume_fraction: p.volume_fraction,
        seed: s.seed,
    }
}

/// Build the world of a resolved scene, with its initial state.
pub fn world_from_scene<const D: usize>(r: &Resolved) -> Result<World<D>, String> {
    world_with_duct(r, None)
}

/// Build the world of a resolved scene with its duct field (duct scenes).
pub fn world_with_duct<const D: usize>(
    r: &Resolved,
    duct: Option<&DuctInput>,
) -> Result<World<D>, String> {
    if r.duct_flow.is_some() && duct.is_none() {
        return Err("a duct mean flow needs its solved field (world_with_duct)".into());
    }
    let cfg = config_with_duct::<D>(r, duct);
    let mut w = World::new(cfg)?;
    if let Some(d) = duct {
        w.attach_field(d.field.clone());
    }
    match r.scene.particles.initial {
        InitialState::Empty => {}
        InitialState::Random => w.fill_random()?,
        InitialState::LammpsData => {
            let path = r.initial_data.as_ref().ok_or("initial_data missing")?;
            let text = std::fs::read_to_string(path)
                .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
            let data = lammps::parse(&text).map_err(|e| format!("{}: {e}", path.display()))?;
            load_data(&mut w, &data).map_err(|e| format!("{}: {e}", path.display()))?;
        }
    }
    Ok(w)
}

/// Put the atoms of a LAMMPS data file into the world (species = atom type).
pub fn load_data<const D: usize>(w: &mut World<D>, data: &lammps::DataFile) -> Result<(), String> {
    let r = w.cfg.radius;
    for a in &data.atoms {
        if (0.5 * a.diameter / r - 1.0).abs() > 1e-6 {
            return Err(format!(
                "atom {} has diameter {:e} m; the scene's particles have radius {:e} m",
                a.id, a.diameter, r
            ));
        }
        let mut x = Vect::<D>::zeros();
        let mut v = Vect::<D>::zeros();
        for k in 0..D {
            x[k] = a.x[k] - data.lo[k];
            v[k] = a.v[k];
        }
        w.add_particle(x, v, Some(if a.kind == 2 { 2 } else { 1 }));
    }
    Ok(())
}
