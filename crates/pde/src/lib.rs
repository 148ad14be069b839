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

mod solve1d;
mod solve2d;
pub mod yardstick;

pub use solve1d::{Solver1d, tridiagonal_solve};
pub use solve2d::{CrossSection, Solver2d};

/// Settings of the x-marching shared by both solvers.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Marching {
    /// x-step [m].
    pub dx: f64,
    /// Implicit-Euler half steps at the start (Rannacher); default 4.
    pub start_steps: usize,
}

/// The Heaviside inflow: species 1 below the middle of y.
pub fn heaviside(y: f64, ly: f64) -> f64 {
    if y < 0.5 * ly { 1.0 } else { 0.0 }
}
