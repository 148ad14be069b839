//! The Lagrangian stochastic model of turbulence of eq. 12 (Sawford's
//! second-order model with log-normal ε), per `docs/turbulence.md`.
//!
//! * [`exact`]: the exact, unconditionally stable 2×2 update with frozen
//!   coefficients, accurate from h = 1e-9 t_η to 1e3 t_η;
//! * [`model`]: the homogeneous model and its [`TracerPool`];
//! * [`stats`]: free-tracer statistics (`ductmix tracers`, tests T1-T6);
//! * [`inhomogeneous`]: the well-mixed forms for σ_u(x), ε(x), Rλ(x).

pub mod exact;
pub mod inhomogeneous;
pub mod model;
pub mod stats;

pub use model::{Integrator, ModelParams, TracerPool};
