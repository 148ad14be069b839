//! The advection-diffusion equation of the paper (eq. 29) and its
//! cross-section form, marched in the flow direction x:
//!
//! * [`Solver1d`]: ⟨u_s⟩ ∂ρ/∂x = D ∂²ρ/∂y² on 0 < y < L_y, no-flux walls;
//! * [`Solver2d`]: u(y,z) ∂ρ/∂x = ∇·(D(y,z) ∇ρ) on the rectangle, no-flux walls,
//!   sparse Cholesky (faer) factorised once per step size.
//!
//! Both are cell-centred finite volumes (so Σ ρ ΔV is conserved to round-off:
//! the fluxes cancel in pairs), with a θ-scheme in x started by Rannacher's
//! smoothing: the first `start_steps` steps are implicit Euler with half the
//! step (monotone, damping the discontinuity of the Heaviside inflow), then
//! Crank–Nicolson (second order). Implicit Euler is an M-matrix scheme, so
//! 0 ≤ ρ ≤ 1 holds exactly during the start; Crank–Nicolson keeps it when the
//! diffusion number D Δx/(u Δy²) is small, as at high Péclet number.

mod adi;
mod solve1d;
mod solve2d;
pub mod yardstick;

pub use adi::SolverAdi;
pub use solve1d::{Solver1d, tridiagonal_solve};
pub use solve2d::{CrossSection, Solver2d};

/// Which solver marches the cross-section form.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CrossSectionSolver {
    /// Sparse Cholesky (faer), factorised once per step size: exact linear
    /// algebra, cost per step ∝ the factor's size (n log n and cache-bound).
    #[default]
    Cholesky,
    /// Alternating directions (Douglas): tridiagonal lines, cost linear in n.
    Adi,
}

/// Settings of the x-marching shared by both solvers.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Marching {
    /// x-step [m].
    pub dx: f64,
    /// Implicit-Euler half steps at the start (Rannacher); default 4.
    pub start_steps: usize,
}

/// The checks both cross-section solvers make of their fields: one value
/// per cell, u > 0 (the march is in x), D ≥ 0, all finite.
pub(crate) fn check_fields(
    n: usize,
    velocity: &[f64],
    diffusivity: &[f64],
    rho0: &[f64],
) -> Result<(), String> {
    if velocity.len() != n || diffusivity.len() != n || rho0.len() != n {
        return Err(format!("fields must have one value per cell ({n})"));
    }
    if let Some(p) = velocity.iter().position(|u| !(u.is_finite() && *u > 0.0)) {
        return Err(format!(
            "u must be > 0 in every cell to march in x (cell {p}: {})",
            velocity[p]
        ));
    }
    if let Some(p) = diffusivity
        .iter()
        .position(|d| !(d.is_finite() && *d >= 0.0))
    {
        return Err(format!("D must be ≥ 0 (cell {p}: {})", diffusivity[p]));
    }
    Ok(())
}

/// The Heaviside inflow on a cross-section grid, per cell (species 1 below L_y/2).
pub(crate) fn heaviside_cells(grid: &CrossSection) -> Vec<f64> {
    let ly = *grid.y_faces.last().unwrap();
    (0..grid.cells())
        .map(|p| heaviside(grid.yc(p % grid.ny()), ly))
        .collect()
}

/// After a step: stop on a non-finite ρ naming the cell, else advance x.
pub(crate) fn finish_step(
    rho: &[f64],
    x: &mut f64,
    steps_done: &mut usize,
    h: f64,
) -> Result<(), String> {
    if let Some(p) = rho.iter().position(|r| !r.is_finite()) {
        return Err(format!(
            "non-finite ρ in cell {p} at x = {:e} m (step {})",
            *x,
            *steps_done + 1
        ));
    }
    *x += h;
    *steps_done += 1;
    Ok(())
}

/// The Heaviside inflow: species 1 below the middle of y.
pub fn heaviside(y: f64, ly: f64) -> f64 {
    if y < 0.5 * ly { 1.0 } else { 0.0 }
}

/// What the x-marching needs of a solver; the march and the sampling are
/// written once for both solvers.
pub(crate) trait Marcher {
    fn position(&self) -> f64;
    fn steps_done(&self) -> usize;
    fn marching(&self) -> Marching;
    fn field(&self) -> &[f64];
    fn take_step(&mut self, h: f64, theta: f64) -> Result<(), String>;
}

/// March to `x_end`: Rannacher start (implicit Euler, half steps), then
/// Crank–Nicolson; the last step is shortened to land on `x_end` (a
/// remainder within 1e-9 of a full step is a full step, so no extra
/// factorisation is made for round-off).
pub(crate) fn march_to<M: Marcher>(m: &mut M, x_end: f64) -> Result<(), String> {
    let dx = m.marching().dx;
    let size = |full: f64, rem: f64| if rem > full * (1.0 - 1e-9) { full } else { rem };
    while m.steps_done() < m.marching().start_steps && x_end - m.position() > 1e-9 * dx {
        let h = size(0.5 * dx, x_end - m.position());
        m.take_step(h, 1.0)?;
    }
    while x_end - m.position() > 1e-9 * dx {
        let h = size(dx, x_end - m.position());
        m.take_step(h, 0.5)?;
    }
    Ok(())
}

/// Fields at increasing positions `xs`: full steps, with linear interpolation
/// between the two steps around each position (second order, like the scheme).
pub(crate) fn sample<M: Marcher>(m: &mut M, xs: &[f64]) -> Result<Vec<Vec<f64>>, String> {
    sample_polled(m, xs, None)
}

/// The message of a march that a raised stop flag ended.
pub const STOPPED: &str = "stopped on request";

/// [`sample`], ending with `Err(STOPPED)` between two steps when `stop` is
/// raised (a long march honours a stop within one step).
pub(crate) fn sample_polled<M: Marcher>(
    m: &mut M,
    xs: &[f64],
    stop: Option<&std::sync::atomic::AtomicBool>,
) -> Result<Vec<Vec<f64>>, String> {
    let mut out = Vec::with_capacity(xs.len());
    let mut prev = (m.position(), m.field().to_vec());
    let dx = m.marching().dx;
    for &xt in xs {
        while m.position() < xt {
            if stop.is_some_and(|f| f.load(std::sync::atomic::Ordering::Relaxed)) {
                return Err(STOPPED.into());
            }
            prev = (m.position(), m.field().to_vec());
            let (h, theta) = if m.steps_done() < m.marching().start_steps {
                (0.5 * dx, 1.0)
            } else {
                (dx, 0.5)
            };
            m.take_step(h, theta)?;
        }
        let w = if m.position() > prev.0 {
            (xt - prev.0) / (m.position() - prev.0)
        } else {
            1.0
        };
        out.push(
            prev.1
                .iter()
                .zip(m.field())
                .map(|(a, b)| a + w * (b - a))
                .collect(),
        );
    }
    Ok(out)
}
