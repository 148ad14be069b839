//! From a resolved scene to a [`World`]: each effect is selected here, once.

use crate::drag::DragLaw;
use crate::lammps;
use crate::world::{ContactLaw, FaceKind, TurbulenceConfig, World, WorldConfig};
use ductmix_core::space::Vect;
use ductmix_scene::{Drag, Face, InitialState, Resolved};
use ductmix_turbulence::{Integrator, ModelParams};

fn face(f: Face) -> FaceKind {
    match f {
        Face::Inflow => FaceKind::Inflow,
        Face::Outflow => FaceKind::Outflow,
        Face::Periodic => FaceKind::Periodic,
        Face::Reflecting => FaceKind::Reflecting,
        Face::Wall => FaceKind::Wall,
    }
}

/// The world configuration of a resolved scene.
pub fn config_from_scene<const D: usize>(r: &Resolved) -> WorldConfig<D> {
    let s = &r.scene;
    let mut lengths = [0.0; D];
    lengths.copy_from_slice(&s.domain.length);
    let faces = s
        .domain
        .faces
        .per_axis(D)
        .into_iter()
        .map(|[a, b]| [face(a), face(b)])
        .collect();
    let p = &s.particles;
    let e = &s.effects;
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
    let turbulence = e.turbulence.as_ref().map(|t| TurbulenceConfig {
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
        gravity: e.gravity.as_ref().map(|g| g.acceleration.clone()),
        inflow_velocity: r.inflow_velocity,
        volume_fraction: p.volume_fraction,
        seed: s.seed,
    }
}

/// Build the world of a resolved scene, with its initial state.
pub fn world_from_scene<const D: usize>(r: &Resolved) -> Result<World<D>, String> {
    let cfg = config_from_scene::<D>(r);
    let mut w = World::new(cfg)?;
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
