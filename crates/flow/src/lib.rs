//! Fully developed turbulent (or laminar) flow in the rectangular duct, per
//! `docs/meanflow.md`:
//!
//!   0 = G + ∇·((ν + ν_t) ∇u) on the cross-section, u = 0 on the walls,
//!
//! with ν_t from a mixing-length model (van Driest damping, Escudier cap,
//! laminar switch) or the Launder–Sharma low-Reynolds k-ε model integrated to
//! the wall, and G set so that the bulk velocity hits its target. With no
//! secondary flow every equation is a symmetric diffusion problem with
//! sources, solved by finite volumes on a wall-stretched grid of one quarter
//! of the duct (the models and the geometry are symmetric about both
//! mid-planes), with faer's sparse Cholesky: one symbolic factorisation per
//! grid, a numeric one per equation and outer iteration.
//!
//! Limitation: a linear eddy-viscosity model cannot produce Prandtl's
//! secondary flow of the second kind, so the corner bulges of measured
//! isovels are missing; OpenFOAM's k-ε models, and these, sit 6-11 % below
//! the smooth-duct correlations (`docs/meanflow.md` §4).
//!
//! [`field::DuctField`] interpolates the solution for the particles
//! (u, σ_u = √(2k/3) with a consistent gradient, ε, Rλ).

pub mod anderson;
pub mod correlations;
pub mod field;
pub mod solver;

pub use field::{BoxView, CrossSectionView, DuctField};
pub use solver::{
    Controls, Duct, FlowError, FlowModel, FlowSolution, GridSpec, KeGuess, LaunderSharma,
    MixingLength, solve, solve_stoppable,
};
