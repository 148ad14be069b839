//! From a resolved scene to the problems of the physics crates: the one
//! module that knows both vocabularies. Scene → [`WorldConfig`]/[`World`]
//! (each effect selected here, once), scene → duct flow problem, scene →
//! analysis slices and PDE problem.

use crate::control::RunControl;
use crate::error::StudyError;
use ductmix_analysis::SliceGeometry;
use ductmix_dem::lammps;
use ductmix_dem::world::{DuctCoupling, MultiRate, TurbulenceConfig};
use ductmix_dem::{ContactLaw, DragLaw, FaceKind, World, WorldConfig};
use ductmix_flow::{
    Controls, Duct, FlowError, FlowModel, FlowSolution, GridSpec, LaunderSharma, MixingLength,
};
use ductmix_scene::{Drag, DuctFlowResolved, DuctModel, Face, InitialState, Resolved};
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

/// A duct scene's mean flow: the solution, the field it defines on the
/// whole cross-section, and what the particle world needs of it.
#[derive(Debug, Clone)]
pub struct DuctProblem {
    /// The field seen from the particle box, the inflow rate, the tracer step.
    pub input: DuctInput,
    /// The converged mean-flow solution (for its outputs and summary).
    pub solution: FlowSolution,
    /// The field on the whole cross-section (the PDE samples it).
    pub field: Arc<ductmix_flow::DuctField>,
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
        skin: c.skin_or_default(p.radius, e.turbulence.is_some()),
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
        sizes: ductmix_scene::resolve::size_spread(&r.scene, D),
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
        multirate: (r.stepping.scheme == ductmix_scene::SteppingScheme::MultiRate).then(|| {
            let mut m = MultiRate::default();
            if let Some(k) = s.time.max_step_ratio {
                m.max_ratio = k;
            }
            m
        }),
    }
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
            // The density column is the scene's: the mass comes from it.
            let rho = r.scene.particles.density;
            if let Some(a) = data
                .atoms
                .iter()
                .find(|a| (a.density / rho - 1.0).abs() > 1e-9)
            {
                return Err(format!(
                    "{}: atom {} has density {:e} kg/m³, the scene's particles {rho:e} (particles.density): the masses would differ from the file's",
                    path.display(),
                    a.id,
                    a.density
                ));
            }
            lammps::load_data(&mut w, &data).map_err(|e| format!("{}: {e}", path.display()))?;
        }
    }
    Ok(w)
}

/// Open and check the initial-state file of a scene (`initial =
/// "lammps-data"`) as a run would: the same parsing, density and fit to the
/// box (a world is built and dropped). Returns a one-line description, or
/// None for scenes without a file. Duct scenes are checked without their
/// solved field (it does not enter the file's checks).
pub fn check_initial_data(r: &Resolved) -> Result<Option<String>, String> {
    if r.scene.particles.initial != InitialState::LammpsData {
        return Ok(None);
    }
    let path = r.initial_data.as_ref().ok_or("initial_data missing")?;
    let mut r2 = r.clone();
    r2.duct_flow = None;
    let n = match r.scene.dimension {
        2 => world_with_duct::<2>(&r2, None)?.p.len(),
        _ => world_with_duct::<3>(&r2, None)?.p.len(),
    };
    Ok(Some(format!(
        "initial state {}: {n} atoms, atom_style sphere, fits the box",
        path.display()
    )))
}

/// Solve the duct flow a scene asks for; `ctl`'s stop request is honoured
/// between outer iterations.
pub fn solve_duct(df: &DuctFlowResolved, ctl: &RunControl) -> Result<FlowSolution, FlowError> {
    let duct = Duct {
        width: df.width,
        height: df.height,
        viscosity: df.viscosity,
        bulk_velocity: df.bulk_velocity,
    };
    let grid = GridSpec {
        cells_y: df.cells_y,
        cells_z: df.cells_z,
        first_cell: df.first_cell,
    };
    let model = match df.model {
        DuctModel::Laminar => FlowModel::Laminar,
        DuctModel::MixingLength => FlowModel::MixingLength(MixingLength::default()),
        DuctModel::KEpsilon => FlowModel::KEpsilon(LaunderSharma::default()),
    };
    let controls = Controls {
        max_iterations: df.max_iterations,
        ..Controls::default()
    };
    ductmix_flow::solve_stoppable(&duct, &grid, &model, &controls, &|| ctl.stop_requested())
}

/// The solved duct flow of a particle scene, seen from its box: the field,
/// the inflow rate ρv ∫u dA / V_p over the inflow face (midpoint rule on
/// 4000 points in 2D, 300 × 300 in 3D), the largest u there, and the tracer
/// step: step_ratio × the smallest local t_η = √(ν/ε) over the box section.
pub fn duct_problem<const D: usize>(
    r: &Resolved,
    ctl: &RunControl,
) -> Result<DuctProblem, StudyError> {
    let df = r
        .duct_flow
        .as_ref()
        .ok_or_else(|| StudyError::Input("not a duct scene".into()))?;
    let sol = match solve_duct(df, ctl) {
        Ok(s) => s,
        Err(e @ FlowError::Stopped { .. }) => return Err(StudyError::Interrupted(e.to_string())),
        Err(FlowError::Input(m)) => {
            return Err(StudyError::Input(format!("effects.mean_flow: {m}")));
        }
        Err(e) => return Err(StudyError::Numerical(format!("the duct mean flow: {e}"))),
    };
    let field = std::sync::Arc::new(ductmix_flow::DuctField::new(&sol, df.wall_clamp_y_plus));
    let view = ductmix_flow::BoxView {
        field: field.clone(),
        dimension: D,
        origin: df.box_origin,
    };
    let s = &r.scene;
    let rad = s.particles.radius;
    let ly = s.domain.length[1];
    let lz = if D == 3 { s.domain.length[2] } else { 0.0 };
    let (ny, nz) = if D == 3 { (300, 300) } else { (4000, 1) };
    let mut flux = 0.0;
    let mut umax: f64 = 0.0;
    let mut t_eta_min = f64::INFINITY;
    use ductmix_turbulence::inhomogeneous::TurbulenceField;
    for b in 0..nz {
        for a in 0..ny {
            let mut x = [0.0; 3];
            let hy = (ly - 2.0 * rad) / ny as f64;
            x[1] = rad + (a as f64 + 0.5) * hy;
            let mut w = hy;
            if D == 3 {
                let hz = (lz - 2.0 * rad) / nz as f64;
                x[2] = rad + (b as f64 + 0.5) * hz;
                w *= hz;
            }
            let u = view.mean_velocity(&x[..D]);
            flux += u * w;
            umax = umax.max(u);
            if s.effects.turbulence.is_some() {
                let lt = view.sample(&x[..D]);
                t_eta_min = t_eta_min.min((df.viscosity / lt.dissipation).sqrt());
            }
        }
    }
    let ratio = s
        .effects
        .turbulence
        .as_ref()
        .map(|t| t.step_ratio)
        .unwrap_or(0.0);
    let input = DuctInput {
        field: std::sync::Arc::new(view),
        inflow_rate: s.particles.volume_fraction * flux / r.particle_volume,
        inflow_u_max: umax * 1.000_001,
        // Never below the DEM step: the seen velocity is interpolated between
        // the last two tracer times.
        tracer_step: if t_eta_min.is_finite() {
            (ratio * t_eta_min).max(r.dt)
        } else {
            0.0
        },
    };
    Ok(DuctProblem {
        input,
        solution: sol,
        field,
    })
}

/// The analysis slices and boxes of a scene.
pub fn slice_geometry(r: &Resolved) -> SliceGeometry {
    let s = &r.scene;
    let an = &s.analysis;
    let lx = s.domain.length[0];
    let positions = an.slice_positions.clone().unwrap_or_else(|| {
        (0..an.slices)
            .map(|i| (i as f64 + 0.5) * lx / an.slices as f64)
            .collect()
    });
    SliceGeometry {
        positions,
        width: an.slice_width.unwrap_or(lx / (2.0 * an.slices as f64)),
        ly: s.domain.length[1],
        boxes: an.boxes,
        lz: if s.dimension == 3 {
            s.domain.length[2]
        } else {
            1.0
        },
        boxes_z: an.boxes_z,
    }
}
