//! The PDE measured with the particles' yardstick: the solution is sampled on
//! the same slices and boxes as the particle analysis, giving ρ_{i,k}, µ_i,
//! Λ(x) and a fitted D by the same code (`ductmix-analysis`).

use crate::{CrossSection, CrossSectionSolver, Marching, Solver1d, Solver2d, SolverAdi};
use ductmix_analysis::{MixingAccumulator, MixingResult, SliceGeometry};

/// Amounts of the two species in the boxes of one slice from a cell field:
/// each cell goes to the box containing its centre, weighted by its area.
fn add_field(
    acc: &mut MixingAccumulator,
    batch: usize,
    s: usize,
    grid: &CrossSection,
    rho: &[f64],
) {
    let g = acc.geometry.clone();
    let ny = grid.ny();
    for (p, &r) in rho.iter().enumerate() {
        let (j, k) = (p % ny, p / ny);
        let ky = ((grid.yc(j) / g.ly * g.boxes as f64) as usize).min(g.boxes - 1);
        let kz = if g.boxes_z > 1 {
            ((grid.zc(k) / g.lz * g.boxes_z as f64) as usize).min(g.boxes_z - 1)
        } else {
            0
        };
        let w = grid.area(j, k);
        acc.add_amounts(batch, s, ky, kz, r * w, (1.0 - r) * w);
    }
}

/// Λ(x), its fit and D from the 1D solver with diffusivity `d`.
pub fn mixing_1d(
    geometry: &SliceGeometry,
    cells: usize,
    velocity: f64,
    d: f64,
    marching: Marching,
) -> MixingResult {
    let mut solver = Solver1d::new(geometry.ly, cells, velocity, d, marching);
    let fields = solver.sample(&geometry.positions);
    let grid = CrossSection::uniform(geometry.ly, cells, 1.0, 1);
    let mut acc = MixingAccumulator::new(geometry.clone(), 2);
    acc.min_box_count = 0.0;
    // The PDE has no sampling noise: both batches hold the same field, so
    // the batch-means error is zero.
    for batch in 0..2 {
        for (s, f) in fields.iter().enumerate() {
            add_field(&mut acc, batch, s, &grid, f);
        }
    }
    acc.evaluate(velocity)
}

/// Λ(x), its fit and D from the cross-section solver.
pub fn mixing_2d(
    geometry: &SliceGeometry,
    grid: CrossSection,
    velocity: Vec<f64>,
    d: Vec<f64>,
    mean_velocity: f64,
    marching: Marching,
) -> Result<MixingResult, String> {
    mixing_2d_with(
        geometry,
        grid,
        velocity,
        d,
        mean_velocity,
        marching,
        CrossSectionSolver::Cholesky,
        None,
    )
}

/// Λ(x), its fit and D from the cross-section form with the chosen solver
/// (a raised `stop` ends the march with `Err(STOPPED)`).
pub fn mixing_2d_with(
    geometry: &SliceGeometry,
    grid: CrossSection,
    velocity: Vec<f64>,
    d: Vec<f64>,
    mean_velocity: f64,
    marching: Marching,
    solver: CrossSectionSolver,
    stop: Option<&std::sync::atomic::AtomicBool>,
) -> Result<MixingResult, String> {
    let fields = match solver {
        CrossSectionSolver::Cholesky => Solver2d::heaviside(grid.clone(), velocity, d, marching)?
            .sample_polled(&geometry.positions, stop)?,
        CrossSectionSolver::Adi => SolverAdi::heaviside(grid.clone(), velocity, d, marching)?
            .sample_polled(&geometry.positions, stop)?,
    };
    let mut acc = MixingAccumulator::new(geometry.clone(), 2);
    acc.min_box_count = 0.0;
    // The PDE has no sampling noise: both batches hold the same field, so
    // the batch-means error is zero.
    for batch in 0..2 {
        for (s, f) in fields.iter().enumerate() {
            add_field(&mut acc, batch, s, &grid, f);
        }
    }
    Ok(acc.evaluate(mean_velocity))
}
