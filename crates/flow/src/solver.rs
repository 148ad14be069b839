//! The finite-volume solver of the duct cross-section (one quarter: walls at
//! y = 0 and z = 0, symmetry planes at y = W/2 and z = H/2).

use crate::anderson::Anderson;
use ductmix_core::grid::{CrossSection, one_sided_faces};
use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{SparseColMat, SymbolicSparseColMat};
use faer::{Col, Side};
use serde::{Deserialize, Serialize};

/// The duct and its fluid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Duct {
    /// Width W along y [m].
    pub width: f64,
    /// Height H along z [m].
    pub height: f64,
    /// Kinematic viscosity ν [m²/s].
    pub viscosity: f64,
    /// Target bulk velocity U_b [m/s].
    pub bulk_velocity: f64,
}

impl Duct {
    /// Hydraulic diameter D_H = 4A/P = 2WH/(W + H) [m].
    pub fn hydraulic_diameter(&self) -> f64 {
        2.0 * self.width * self.height / (self.width + self.height)
    }
    /// Re_DH = U_b D_H / ν.
    pub fn reynolds(&self) -> f64 {
        self.bulk_velocity * self.hydraulic_diameter() / self.viscosity
    }
}

/// The quarter-duct grid: `cells_y` × `cells_z` cells on [0, W/2] × [0, H/2],
/// refined towards the walls so that the wall-adjacent cells are
/// `first_cell` wide (uniform when `first_cell` ≥ the uniform width).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GridSpec {
    pub cells_y: usize,
    pub cells_z: usize,
    /// Width of the wall-adjacent cells [m].
    pub first_cell: f64,
}

impl GridSpec {
    pub fn build(&self, duct: &Duct) -> CrossSection {
        CrossSection {
            y_faces: one_sided_faces(0.5 * duct.width, self.cells_y, self.first_cell),
            z_faces: one_sided_faces(0.5 * duct.height, self.cells_z, self.first_cell),
        }
    }
}

/// Prandtl's mixing length with van Driest damping and Escudier's cap.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MixingLength {
    /// von Kármán constant κ; 0.41.
    pub kappa: f64,
    /// van Driest constant A⁺; 26.
    pub a_plus: f64,
    /// Cap l_m ≤ cap δ with δ the half-width normal to the nearest wall;
    /// 0.09 (Escudier): uncapped, the model over-predicts friction by ~7 %.
    pub cap: f64,
    /// Below this Re_DH the flow is laminar (ν_t = 0); 2300. Without a
    /// switch the model gives 5 % too much pressure gradient at 0.01 m/s.
    pub laminar_below: f64,
}

impl Default for MixingLength {
    fn default() -> Self {
        Self {
            kappa: 0.41,
            a_plus: 26.0,
            cap: 0.09,
            laminar_below: 2300.0,
        }
    }
}

/// The Launder–Sharma low-Reynolds k-ε model (constants as in OpenFOAM's
/// `LaunderSharmaKE`, the peer): ν_t = C_μ f_μ k²/ε̃,
/// f_μ = exp(−3.4/(1 + R_t/50)²), f₂ = 1 − 0.3 exp(−R_t²), R_t = k²/(ν ε̃),
/// D = 2ν|∇√k|², E = 2νν_t|∇∇u|², ε = ε̃ + D; k = ε̃ = 0 on the walls.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LaunderSharma {
    pub c_mu: f64,
    pub c1: f64,
    pub c2: f64,
    pub sigma_k: f64,
    pub sigma_eps: f64,
}

impl Default for LaunderSharma {
    fn default() -> Self {
        Self {
            c_mu: 0.09,
            c1: 1.44,
            c2: 1.92,
            sigma_k: 1.0,
            sigma_eps: 1.3,
        }
    }
}

/// Which turbulence closure.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum FlowModel {
    Laminar,
    MixingLength(MixingLength),
    KEpsilon(LaunderSharma),
}

impl FlowModel {
    pub fn name(&self) -> &'static str {
        match self {
            FlowModel::Laminar => "laminar",
            FlowModel::MixingLength(_) => "mixing-length",
            FlowModel::KEpsilon(_) => "k-epsilon",
        }
    }
}

/// Iteration controls.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Controls {
    pub max_iterations: usize,
    /// Converged when |ΔG|/G between iterations is below this; 1e-8.
    pub tolerance_pressure_gradient: f64,
    /// ... and the scaled nonlinear residual is below this; 1e-10.
    pub tolerance_residual: f64,
    /// Under-relaxation of ν_t; 0.9 (0.5 converges too, 2-3× slower).
    pub relax_viscosity: f64,
    /// Under-relaxation of the mixing-length ν_t; 0.5 (ν_t = l_m²|∇u| feeds
    /// back on u directly, and 0.9 oscillates, doubling the iterations).
    pub relax_mixing_length: f64,
    /// Patankar under-relaxation of k and ε̃; 0.95 (0.8 converges too, 2× slower).
    pub relax_turbulence: f64,
    /// Scale of the initial k and ε̃ guess (k × s, ε̃ / s, so ν_t × s³)
    /// relative to [`Controls::initial_guess`]; 1. Used by the
    /// poor-initial-guess test.
    pub initial_scale: f64,
    /// k-ε: Anderson acceleration of the outer iteration over this many
    /// past iterates (0: plain relaxed Picard iteration); 6. The relaxed
    /// iteration contracts by ~0.96 per step near the solution, and Anderson
    /// mixing takes the 50 × 80 case at 4.26 m/s from 552 to 207 outer
    /// iterations from the uniform guess, 122 with the mixing-length guess
    /// (docs/meanflow.md §5); depths 4-10 do about as well.
    pub anderson_depth: usize,
    /// ... switched on once every equation's scaled residual is below this;
    /// 1e-2. Earlier, the iterate is far from the solution and may still
    /// fall onto the model's laminar solution: the plain iteration finds
    /// the turbulent branch first.
    pub anderson_from_residual: f64,
    /// k-ε: where the outer iteration starts; [`KeGuess::MixingLength`].
    pub initial_guess: KeGuess,
}

/// The starting k and ε̃ of the k-ε iteration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum KeGuess {
    /// Uniform: 5 % turbulence intensity, k = 1.5 (0.05 U_b)², and a length
    /// scale of 0.07 D_H, ε̃ = C_μ^¾ k^{3/2}/(0.07 D_H) (OpenFOAM's usual
    /// inlet estimate, and the peer case's initial field). The iteration
    /// spends ~125 of its outer iterations growing the wall layers from it.
    Uniform,
    /// The local equilibrium (k = ν_t|∇u|/√C_μ, ε̃ = ν_t|∇u|²) of the
    /// mixing-length solution on the same grid, converged loosely (|ΔG|/G
    /// and residual below 1e-3, ~15 cheap iterations): the wall layers and
    /// the core are already in place. The default; below the mixing-length
    /// model's laminar switch (Re_DH 2300) the uniform guess is used.
    MixingLength,
}

impl Default for Controls {
    fn default() -> Self {
        Self {
            max_iterations: 20_000,
            tolerance_pressure_gradient: 1e-8,
            tolerance_residual: 1e-10,
            relax_viscosity: 0.9,
            relax_turbulence: 0.95,
            relax_mixing_length: 0.5,
            initial_scale: 1.0,
            anderson_depth: 6,
            anderson_from_residual: 1e-2,
            initial_guess: KeGuess::MixingLength,
        }
    }
}

/// Why a solve did not produce a converged field.
#[derive(Clone, PartialEq)]
pub enum FlowError {
    Input(String),
    /// No convergence or a non-finite value; the last iterate is kept.
    Numerical {
        iteration: usize,
        cell: Option<(usize, usize)>,
        message: String,
        last: Box<FlowSolution>,
    },
    /// The caller asked the solve to stop (between outer iterations).
    Stopped {
        iteration: usize,
    },
}

impl std::fmt::Debug for FlowError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "FlowError({self})")
    }
}

impl std::fmt::Display for FlowError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FlowError::Input(m) => write!(f, "{m}"),
            FlowError::Numerical {
                iteration,
                cell,
                message,
                ..
            } => write!(
                f,
                "mean-flow solve failed at iteration {iteration}{}: {message}",
                cell.map(|(j, k)| format!(" in cell ({j}, {k})"))
                    .unwrap_or_default()
            ),
            FlowError::Stopped { iteration } => {
                write!(f, "mean-flow solve stopped at outer iteration {iteration}")
            }
        }
    }
}

/// A converged (or last) solution on the quarter duct. Cell values, index
/// `grid.index(j, k)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlowSolution {
    pub duct: Duct,
    pub model: FlowModel,
    pub grid: CrossSection,
    /// Streamwise velocity u [m/s].
    pub u: Vec<f64>,
    /// Turbulent kinetic energy k [m²/s²] (local equilibrium for the mixing length).
    pub k: Vec<f64>,
    /// Dissipation ε [m²/s³] (ε̃ + D for Launder–Sharma).
    pub epsilon: Vec<f64>,
    /// Eddy viscosity ν_t [m²/s].
    pub nu_t: Vec<f64>,
    /// G = −(1/ρ) dp/dx [m/s²].
    pub pressure_gradient: f64,
    pub iterations: usize,
    /// Scaled nonlinear residual at the end.
    pub residual: f64,
    /// |ΔG|/G of the last iteration.
    pub pressure_gradient_change: f64,
    /// (iteration, G, residual) every iteration.
    pub history: Vec<(usize, f64, f64)>,
    /// The laminar switch of the mixing-length model was engaged.
    pub laminar_switch: bool,
    /// k-ε: the restart schedule entries used (1 = the requested relaxation
    /// from the requested guess; 2-3 stronger relaxations; 4-6 the same from
    /// the uniform guess when the mixing-length one collapsed).
    pub relaxation_attempts: usize,
    /// Numeric factorisations done (symbolic: one).
    pub factorisations: usize,
    /// Conjugate-gradient iterations of the solves that reused an earlier
    /// factor as the preconditioner instead of factoring afresh.
    #[serde(default)]
    pub reused_factor_cg_iterations: usize,
    /// Wall time in the numeric factorisations and solves [s] and in total.
    pub factorisation_seconds: f64,
    pub total_seconds: f64,
}

impl FlowSolution {
    /// Darcy friction factor f = 2 D_H G / U_b².
    pub fn friction_factor(&self) -> f64 {
        2.0 * self.duct.hydraulic_diameter() * self.pressure_gradient
            / self.duct.bulk_velocity.powi(2)
    }
    /// Mean friction velocity u_τ = √(G D_H / 4) [m/s].
    pub fn friction_velocity(&self) -> f64 {
        (self.pressure_gradient * self.duct.hydraulic_diameter() / 4.0).sqrt()
    }
    /// Bulk velocity of the field (quarter = whole by symmetry) [m/s].
    pub fn bulk_velocity(&self) -> f64 {
        let g = &self.grid;
        let mut q = 0.0;
        for k in 0..g.nz() {
            for j in 0..g.ny() {
                q += self.u[g.index(j, k)] * g.area(j, k);
            }
        }
        q / (g.ly() * g.lz())
    }
    /// u at the duct centre over the bulk velocity (the corner cell of the
    /// quarter, which touches both symmetry planes).
    pub fn centreline_to_bulk(&self) -> f64 {
        let g = &self.grid;
        self.u[g.index(g.ny() - 1, g.nz() - 1)] / self.bulk_velocity()
    }
    /// Wall shear stress per unit density on the wall faces: (position
    /// along the wall [m], τ_w/ρ [m²/s²]) for the y = 0 wall (along z) and the
    /// z = 0 wall (along y).
    pub fn wall_shear(&self) -> (WallProfile, WallProfile) {
        let g = &self.grid;
        let nu = self.duct.viscosity;
        let a = (0..g.nz())
            .map(|k| (g.zc(k), nu * self.u[g.index(0, k)] / g.yc(0)))
            .collect();
        let b = (0..g.ny())
            .map(|j| (g.yc(j), nu * self.u[g.index(j, 0)] / g.zc(0)))
            .collect();
        (a, b)
    }
    /// Global force balance: G A = ∮ τ_w ds / ρ, as the relative mismatch.
    pub fn force_balance_error(&self) -> f64 {
        let g = &self.grid;
        let (a, b) = self.wall_shear();
        let mut s = 0.0;
        for (k, (_, t)) in a.iter().enumerate() {
            s += t * g.dz(k);
        }
        for (j, (_, t)) in b.iter().enumerate() {
            s += t * g.dy(j);
        }
        let ga = self.pressure_gradient * g.ly() * g.lz();
        (ga - s).abs() / ga
    }
    /// Largest y⁺ of a wall-adjacent cell centre, with the local wall shear.
    pub fn first_cell_y_plus(&self) -> f64 {
        let g = &self.grid;
        let nu = self.duct.viscosity;
        let (a, b) = self.wall_shear();
        let ya = a
            .iter()
            .map(|(_, t)| t.max(0.0).sqrt() * g.yc(0) / nu)
            .fold(0.0, f64::max);
        let yb = b
            .iter()
            .map(|(_, t)| t.max(0.0).sqrt() * g.zc(0) / nu)
            .fold(0.0, f64::max);
        ya.max(yb)
    }
    /// σ_u = √(2k/3) per cell [m/s].
    pub fn sigma(&self) -> Vec<f64> {
        self.k
            .iter()
            .map(|k| (2.0 * k.max(0.0) / 3.0).sqrt())
            .collect()
    }
    /// The mid-wall profile of the y = 0 wall (along y at the z-symmetry
    /// plane, the last z row) in wall units with the local u_τ there:
    /// (y⁺, u⁺).
    pub fn mid_wall_profile(&self) -> Vec<(f64, f64)> {
        let g = &self.grid;
        let nu = self.duct.viscosity;
        let k = g.nz() - 1;
        let tau = nu * self.u[g.index(0, k)] / g.yc(0);
        let ut = tau.max(1e-300).sqrt();
        (0..g.ny())
            .map(|j| (g.yc(j) * ut / nu, self.u[g.index(j, k)] / ut))
            .collect()
    }
}

/// (position along a wall [m], τ_w/ρ [m²/s²]) per wall face.
pub type WallProfile = Vec<(f64, f64)>;

/// The finite-volume operator pieces of the quarter grid.
struct Stencil {
    n: usize,
    /// Interior faces (p, q, area/distance).
    faces: Vec<(usize, usize, f64)>,
    /// Wall faces (p, area/distance to the wall).
    walls: Vec<(usize, f64)>,
    volume: Vec<f64>,
    /// Distance to the nearest wall and the half-width normal to it.
    wall_distance: Vec<f64>,
    half_width: Vec<f64>,
    symbolic: SymbolicLlt<usize>,
    sym_matrix: SymbolicSparseColMat<usize>,
    argsort: faer::sparse::Argsort<usize>,
    /// Position in the value array of each cell's diagonal, and each face's
    /// two off-diagonals.
    diag_slot: Vec<usize>,
    face_slot: Vec<(usize, usize)>,
    nnz_entries: usize,
}

impl Stencil {
    fn new(g: &CrossSection) -> Result<Self, String> {
        let (ny, nz) = (g.ny(), g.nz());
        let n = ny * nz;
        let mut faces = Vec::new();
        let mut walls = Vec::new();
        let mut volume = vec![0.0; n];
        let mut wall_distance = vec![0.0; n];
        let mut half_width = vec![0.0; n];
        for k in 0..nz {
            for j in 0..ny {
                let p = g.index(j, k);
                volume[p] = g.area(j, k);
                let (y, z) = (g.yc(j), g.zc(k));
                if y <= z {
                    wall_distance[p] = y;
                    half_width[p] = g.ly();
                } else {
                    wall_distance[p] = z;
                    half_width[p] = g.lz();
                }
                if j + 1 < ny {
                    faces.push((p, g.index(j + 1, k), g.dz(k) / (g.yc(j + 1) - g.yc(j))));
                }
                if k + 1 < nz {
                    faces.push((p, g.index(j, k + 1), g.dy(j) / (g.zc(k + 1) - g.zc(k))));
                }
                if j == 0 {
                    walls.push((p, g.dz(k) / g.yc(0)));
                }
                if k == 0 {
                    walls.push((p, g.dy(j) / g.zc(0)));
                }
            }
        }
        let mut pairs = Vec::with_capacity(n + 2 * faces.len());
        let mut diag_slot = vec![0; n];
        for p in 0..n {
            diag_slot[p] = pairs.len();
            pairs.push(faer::sparse::Pair::new(p, p));
        }
        let mut face_slot = Vec::with_capacity(faces.len());
        for &(p, q, _) in &faces {
            face_slot.push((pairs.len(), pairs.len() + 1));
            pairs.push(faer::sparse::Pair::new(p, q));
            pairs.push(faer::sparse::Pair::new(q, p));
        }
        let (sym_matrix, argsort) = SymbolicSparseColMat::try_new_from_indices(n, n, &pairs)
            .map_err(|e| format!("sparsity pattern: {e:?}"))?;
        let symbolic = SymbolicLlt::try_new(sym_matrix.as_ref(), Side::Lower)
            .map_err(|e| format!("symbolic factorisation: {e:?}"))?;
        Ok(Self {
            n,
            nnz_entries: pairs.len(),
            faces,
            walls,
            volume,
            wall_distance,
            half_width,
            symbolic,
            sym_matrix,
            argsort,
            diag_slot,
            face_slot,
        })
    }

    /// Assemble −∇·(Γ∇φ) + S_p φ (times volume) with Γ at faces the
    /// arithmetic mean of the cell values, Γ_wall at walls (Dirichlet 0).
    /// Returns the value array (pattern order).
    fn assemble(&self, gamma: &[f64], gamma_wall: &[f64], sp: &[f64]) -> Vec<f64> {
        let mut vals = vec![0.0; self.nnz_entries];
        for p in 0..self.n {
            vals[self.diag_slot[p]] = sp[p] * self.volume[p];
        }
        for (f, &(p, q, c)) in self.faces.iter().enumerate() {
            let t = 0.5 * (gamma[p] + gamma[q]) * c;
            vals[self.diag_slot[p]] += t;
            vals[self.diag_slot[q]] += t;
            vals[self.face_slot[f].0] = -t;
            vals[self.face_slot[f].1] = -t;
        }
        for &(p, c) in &self.walls {
            vals[self.diag_slot[p]] += gamma_wall[p] * c;
        }
        vals
    }

    fn apply(&self, vals: &[f64], x: &[f64]) -> Vec<f64> {
        let mut y = vec![0.0; self.n];
        for p in 0..self.n {
            y[p] = vals[self.diag_slot[p]] * x[p];
        }
        for (f, &(p, q, _)) in self.faces.iter().enumerate() {
            y[p] += vals[self.face_slot[f].0] * x[q];
            y[q] += vals[self.face_slot[f].1] * x[p];
        }
        y
    }

    fn factor(&self, vals: &[f64]) -> Result<Llt<usize, f64>, String> {
        let a = SparseColMat::new_from_argsort(self.sym_matrix.clone(), &self.argsort, vals)
            .map_err(|e| format!("matrix values: {e:?}"))?;
        Llt::try_new_with_symbolic(self.symbolic.clone(), a.as_ref(), Side::Lower)
            .map_err(|e| format!("Cholesky factorisation (matrix not positive definite): {e:?}"))
    }

    /// Solve A x = b with the factor of an earlier matrix of the same
    /// equation as the preconditioner of conjugate gradients, started from
    /// `x0`; when there is no factor yet, or CG does not reach the
    /// tolerance within [`REUSE_MAX_CG`] iterations (A has moved too far from
    /// the factored matrix), A itself is factored and kept.
    fn solve_reusing(
        &self,
        factor: &mut ReusedFactor,
        vals: &[f64],
        rhs: &[f64],
        x0: &[f64],
    ) -> Result<Vec<f64>, String> {
        if let Some(llt) = &factor.llt {
            if let Some((x, its)) = self.preconditioned_cg(vals, llt, rhs, x0, REUSE_TOLERANCE) {
                factor.cg_iterations += its;
                return Ok(x);
            }
        }
        let llt = self.factor(vals)?;
        let x = llt_solve(&llt, rhs);
        factor.llt = Some(llt);
        factor.factorisations += 1;
        Ok(x)
    }

    /// Conjugate gradients on A x = b preconditioned by the Cholesky factor
    /// `m` of a nearby SPD matrix: the iterations and x when ‖b − A x‖₂ ≤
    /// `tolerance` ‖b‖₂, or `None` after [`REUSE_MAX_CG`].
    fn preconditioned_cg(
        &self,
        vals: &[f64],
        m: &Llt<usize, f64>,
        b: &[f64],
        x0: &[f64],
        tolerance: f64,
    ) -> Option<(Vec<f64>, usize)> {
        let dot = |a: &[f64], c: &[f64]| -> f64 { a.iter().zip(c).map(|(x, y)| x * y).sum() };
        let bnorm = dot(b, b).sqrt();
        let mut x = x0.to_vec();
        let ax = self.apply(vals, &x);
        let mut r: Vec<f64> = b.iter().zip(&ax).map(|(a, c)| a - c).collect();
        let tol = tolerance * bnorm;
        if dot(&r, &r).sqrt() <= tol {
            return Some((x, 0));
        }
        let mut z = llt_solve(m, &r);
        let mut p = z.clone();
        let mut rz = dot(&r, &z);
        for i in 1..=REUSE_MAX_CG {
            let q = self.apply(vals, &p);
            let pq = dot(&p, &q);
            if !(pq > 0.0 && rz.is_finite()) {
                return None;
            }
            let alpha = rz / pq;
            for j in 0..self.n {
                x[j] += alpha * p[j];
                r[j] -= alpha * q[j];
            }
            if dot(&r, &r).sqrt() <= tol {
                return Some((x, i));
            }
            z = llt_solve(m, &r);
            let rz_new = dot(&r, &z);
            let beta = rz_new / rz;
            rz = rz_new;
            for j in 0..self.n {
                p[j] = z[j] + beta * p[j];
            }
        }
        None
    }
}

/// Relative residual ‖b − A x‖₂/‖b‖₂ at which a solve with a reused factor
/// stops; 1e-12, near the round-off of the direct solve on these
/// wall-stretched grids, so that the outer iteration follows the path it
/// takes with a fresh factor every time. Looser inner solves (measured on the
/// 50 × 80 case: a fixed 1e-10, or a fraction 1e-4 to 1e-1 of the outer
/// residual as inexact Newton methods choose it) cost more outer iterations
/// than they save, because the Anderson mixing models the map from its
/// history and inexact solves make that map noisy; below 1e-3 × the outer
/// residual the outer iteration stalls.
const REUSE_TOLERANCE: f64 = 1e-12;

/// CG iterations allowed with a reused factor before A is factored afresh;
/// 8. One iteration (a triangular solve pair and a product with A) costs
/// about a tenth of a numeric factorisation on the 50 × 80 grid, and an old
/// factor that needs more iterations than this is too far from A.
const REUSE_MAX_CG: usize = 8;

/// The factor kept for one equation across outer iterations.
#[derive(Default)]
struct ReusedFactor {
    llt: Option<Llt<usize, f64>>,
    factorisations: usize,
    cg_iterations: usize,
}

fn llt_solve(llt: &Llt<usize, f64>, rhs: &[f64]) -> Vec<f64> {
    let b = Col::<f64>::from_fn(rhs.len(), |i| rhs[i]);
    let x = llt.solve(&b);
    (0..rhs.len()).map(|i| x[i]).collect()
}

/// Cell-centre derivatives on the quarter grid: ∂/∂y and ∂/∂z with the wall
/// value `wall` at y = 0 / z = 0 and even symmetry at the far planes.
fn derivatives(g: &CrossSection, f: &[f64], wall: f64) -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) {
    let (ny, nz) = (g.ny(), g.nz());
    let n = ny * nz;
    let mut fy = vec![0.0; n];
    let mut fz = vec![0.0; n];
    let mut fyy = vec![0.0; n];
    let mut fzz = vec![0.0; n];
    // Three-point derivatives on a non-uniform stencil.
    let d = |xm: f64, x0: f64, xp: f64, fm: f64, f0: f64, fp: f64| {
        let hm = x0 - xm;
        let hp = xp - x0;
        let den = hm * hp * (hm + hp);
        (
            (hm * hm * fp - hp * hp * fm + (hp * hp - hm * hm) * f0) / den,
            2.0 * (hm * (fp - f0) - hp * (f0 - fm)) / den,
        )
    };
    let ly = g.ly();
    let lz = g.lz();
    for k in 0..nz {
        for j in 0..ny {
            let p = g.index(j, k);
            let (ym, fm) = if j == 0 {
                (0.0, wall)
            } else {
                (g.yc(j - 1), f[g.index(j - 1, k)])
            };
            let (yp, fp) = if j + 1 == ny {
                (2.0 * ly - g.yc(j), f[p])
            } else {
                (g.yc(j + 1), f[g.index(j + 1, k)])
            };
            let (a, b) = d(ym, g.yc(j), yp, fm, f[p], fp);
            fy[p] = a;
            fyy[p] = b;
            let (zm, fm) = if k == 0 {
                (0.0, wall)
            } else {
                (g.zc(k - 1), f[g.index(j, k - 1)])
            };
            let (zp, fp) = if k + 1 == nz {
                (2.0 * lz - g.zc(k), f[p])
            } else {
                (g.zc(k + 1), f[g.index(j, k + 1)])
            };
            let (a, b) = d(zm, g.zc(k), zp, fm, f[p], fp);
            fz[p] = a;
            fzz[p] = b;
        }
    }
    (fy, fz, fyy, fzz)
}

/// Floors of k and ε̃ [m²/s², m²/s³] relative to the inflow scales, as
/// OpenFOAM bounds them (its LaunderSharma case crashed with exact zeros).
pub const K_FLOOR: f64 = 1e-14;
pub const EPS_FLOOR: f64 = 1e-14;

/// Solve for fully developed flow.
pub fn solve(
    duct: &Duct,
    spec: &GridSpec,
    model: &FlowModel,
    ctl: &Controls,
) -> Result<FlowSolution, FlowError> {
    solve_stoppable(duct, spec, model, ctl, &|| false)
}

/// Solve for fully developed flow, asking `stop` before every outer
/// iteration; a `true` ends the solve with [`FlowError::Stopped`].
pub fn solve_stoppable(
    duct: &Duct,
    spec: &GridSpec,
    model: &FlowModel,
    ctl: &Controls,
    stop: &dyn Fn() -> bool,
) -> Result<FlowSolution, FlowError> {
    let t_start = std::time::Instant::now();
    for (name, v) in [
        ("width", duct.width),
        ("height", duct.height),
        ("viscosity", duct.viscosity),
        ("bulk_velocity", duct.bulk_velocity),
        ("first_cell", spec.first_cell),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(FlowError::Input(format!(
                "{name} = {v}: must be a positive number"
            )));
        }
    }
    if spec.cells_y < 2 || spec.cells_z < 2 {
        return Err(FlowError::Input(format!(
            "the quarter grid needs at least 2 × 2 cells (got {} × {})",
            spec.cells_y, spec.cells_z
        )));
    }
    let grid = spec.build(duct);
    let st = Stencil::new(&grid).map_err(FlowError::Input)?;
    let n = st.n;
    let nu = duct.viscosity;
    let ub = duct.bulk_velocity;
    let dh = duct.hydraulic_diameter();
    let area_total = grid.ly() * grid.lz();
    let re = duct.reynolds();

    let mut sol = FlowSolution {
        duct: *duct,
        model: *model,
        grid: grid.clone(),
        u: vec![0.0; n],
        k: vec![0.0; n],
        epsilon: vec![0.0; n],
        nu_t: vec![0.0; n],
        pressure_gradient: 0.0,
        iterations: 0,
        residual: f64::INFINITY,
        pressure_gradient_change: f64::INFINITY,
        history: Vec::new(),
        laminar_switch: false,
        relaxation_attempts: 0,
        factorisations: 0,
        reused_factor_cg_iterations: 0,
        factorisation_seconds: 0.0,
        total_seconds: 0.0,
    };
    let mut fact_time = 0.0;
    let u_factor = std::cell::RefCell::new(ReusedFactor::default());
    // The u equation for a given ν_t: A φ = V, G = U_b A / Σ φ V, u = G φ.
    let solve_u =
        |nu_t: &[f64], sol: &mut FlowSolution, fact_time: &mut f64| -> Result<(f64, f64), String> {
            let gamma: Vec<f64> = nu_t.iter().map(|t| nu + t).collect();
            let gw = vec![nu; n];
            let zeros = vec![0.0; n];
            let vals = st.assemble(&gamma, &gw, &zeros);
            // Residual of the current u with this ν_t.
            let res = if sol.pressure_gradient > 0.0 {
                let au = st.apply(&vals, &sol.u);
                let mut num = 0.0f64;
                let mut den = 0.0f64;
                for p in 0..n {
                    let b = sol.pressure_gradient * st.volume[p];
                    num = num.max((au[p] - b).abs());
                    den = den.max(b.abs());
                }
                num / den
            } else {
                f64::INFINITY
            };
            // φ = u/G of the last solve starts the reused-factor CG.
            let x0: Vec<f64> = if sol.pressure_gradient > 0.0 {
                sol.u.iter().map(|u| u / sol.pressure_gradient).collect()
            } else {
                vec![0.0; n]
            };
            let t0 = std::time::Instant::now();
            let phi = {
                let mut f = u_factor.borrow_mut();
                let before = (f.factorisations, f.cg_iterations);
                let phi = st.solve_reusing(&mut f, &vals, &st.volume, &x0)?;
                sol.factorisations += f.factorisations - before.0;
                sol.reused_factor_cg_iterations += f.cg_iterations - before.1;
                phi
            };
            *fact_time += t0.elapsed().as_secs_f64();
            let q: f64 = phi.iter().zip(&st.volume).map(|(a, b)| a * b).sum();
            let g = ub * area_total / q;
            for p in 0..n {
                sol.u[p] = g * phi[p];
            }
            let change = if sol.pressure_gradient > 0.0 {
                (g - sol.pressure_gradient).abs() / g
            } else {
                f64::INFINITY
            };
            sol.pressure_gradient = g;
            Ok((res, change))
        };
    let fail = |it: usize, msg: String, sol: &FlowSolution| FlowError::Numerical {
        iteration: it,
        cell: None,
        message: msg,
        last: Box::new(sol.clone()),
    };

    match model {
        FlowModel::Laminar => {
            let (_, _) = solve_u(&sol.nu_t.clone(), &mut sol, &mut fact_time)
                .map_err(|m| fail(0, m, &sol))?;
            let (res, _) = {
                // Residual of the solution itself (round-off level).
                let gamma = vec![nu; n];
                let vals = st.assemble(&gamma, &gamma, &vec![0.0; n]);
                let au = st.apply(&vals, &sol.u);
                let mut num = 0.0f64;
                let mut den = 0.0f64;
                for p in 0..n {
                    let b = sol.pressure_gradient * st.volume[p];
                    num = num.max((au[p] - b).abs());
                    den = den.max(b.abs());
                }
                (num / den, 0.0)
            };
            sol.iterations = 1;
            sol.residual = res;
            sol.pressure_gradient_change = 0.0;
            sol.history.push((1, sol.pressure_gradient, res));
        }
        FlowModel::MixingLength(ml) => {
            if re < ml.laminar_below {
                sol.laminar_switch = true;
                solve_u(&sol.nu_t.clone(), &mut sol, &mut fact_time)
                    .map_err(|m| fail(0, m, &sol))?;
                sol.iterations = 1;
                sol.residual = 0.0;
                sol.pressure_gradient_change = 0.0;
            } else {
                // Start from the laminar solution.
                solve_u(&sol.nu_t.clone(), &mut sol, &mut fact_time)
                    .map_err(|m| fail(0, m, &sol))?;
                let mut it = 0;
                loop {
                    if stop() {
                        return Err(FlowError::Stopped { iteration: it });
                    }
                    it += 1;
                    let ut = (sol.pressure_gradient * dh / 4.0).sqrt();
                    let (uy, uz, _, _) = derivatives(&grid, &sol.u, 0.0);
                    let a = ctl.relax_mixing_length;
                    for p in 0..n {
                        let d = st.wall_distance[p];
                        let lm = (ml.kappa * d * (1.0 - (-d * ut / nu / ml.a_plus).exp()))
                            .min(ml.cap * st.half_width[p]);
                        let grad = (uy[p] * uy[p] + uz[p] * uz[p]).sqrt();
                        let target = lm * lm * grad;
                        sol.nu_t[p] = (1.0 - a) * sol.nu_t[p] + a * target;
                    }
                    let (res, change) = solve_u(&sol.nu_t.clone(), &mut sol, &mut fact_time)
                        .map_err(|m| fail(it, m, &sol))?;
                    sol.history.push((it, sol.pressure_gradient, res));
                    sol.iterations = it;
                    sol.residual = res;
                    sol.pressure_gradient_change = change;
                    if !sol.pressure_gradient.is_finite() {
                        return Err(fail(it, "non-finite pressure gradient".into(), &sol));
                    }
                    if change < ctl.tolerance_pressure_gradient && res < ctl.tolerance_residual {
                        break;
                    }
                    if it >= ctl.max_iterations {
                        return Err(fail(
                            it,
                            format!(
                                "not converged after {it} iterations (|ΔG|/G = {change:.2e}, residual {res:.2e}); raise max_iterations or refine the grid"
                            ),
                            &sol,
                        ));
                    }
                }
            }
            // Local equilibrium: ε = ν_t |∇u|², k = √(ν_t ε / C_μ) = ν_t |∇u| / √C_μ.
            let (uy, uz, _, _) = derivatives(&grid, &sol.u, 0.0);
            for p in 0..n {
                let g2 = uy[p] * uy[p] + uz[p] * uz[p];
                sol.epsilon[p] = sol.nu_t[p] * g2;
                sol.k[p] = sol.nu_t[p] * g2.sqrt() / 0.09f64.sqrt();
            }
        }
        FlowModel::KEpsilon(ls) => {
            // The Launder–Sharma model has a stable laminar solution (k = 0):
            // from a poor guess, weak relaxation can fall onto it. A collapse
            // of the turbulence at a turbulent Re_DH restarts the iteration
            // from the guess with stronger relaxation (0.8/0.5, then 0.5/0.3).
            let ml = MixingLength::default();
            let guess = if ctl.initial_guess == KeGuess::MixingLength && re >= ml.laminar_below {
                let loose = Controls {
                    tolerance_pressure_gradient: 1e-3,
                    tolerance_residual: 1e-3,
                    max_iterations: 500,
                    ..*ctl
                };
                match solve_stoppable(duct, spec, &FlowModel::MixingLength(ml), &loose, stop) {
                    Ok(m) => Some((m.k, m.epsilon)),
                    Err(FlowError::Stopped { iteration }) => {
                        return Err(FlowError::Stopped { iteration });
                    }
                    // The uniform guess still works without it.
                    Err(_) => None,
                }
            } else {
                None
            };
            let start = sol.clone();
            let relaxations = [
                (ctl.relax_turbulence, ctl.relax_viscosity),
                (ctl.relax_turbulence.min(0.8), ctl.relax_viscosity.min(0.5)),
                (ctl.relax_turbulence.min(0.5), ctl.relax_viscosity.min(0.3)),
            ];
            // Every relaxation from the requested guess, then (if that was the
            // mixing-length one) every relaxation from the uniform guess: a
            // scaled-down equilibrium guess can sit closer to the laminar
            // branch than the uniform one does.
            let guesses: Vec<Option<&(Vec<f64>, Vec<f64>)>> = match &guess {
                Some(g) => vec![Some(g), None],
                None => vec![None],
            };
            let schedule: Vec<_> = guesses
                .iter()
                .flat_map(|g| relaxations.iter().map(move |r| (*g, *r)))
                .collect();
            let mut attempt = 0;
            loop {
                let (g, (a_t, a_v)) = schedule[attempt];
                let c = Controls {
                    relax_turbulence: a_t,
                    relax_viscosity: a_v,
                    ..*ctl
                };
                sol = start.clone();
                sol.relaxation_attempts = attempt + 1;
                match solve_ke(
                    duct,
                    &grid,
                    &st,
                    ls,
                    &c,
                    g,
                    &mut sol,
                    &mut fact_time,
                    &solve_u,
                    stop,
                ) {
                    Ok(()) => break,
                    Err(Collapse::Failed(e)) => return Err(e),
                    Err(Collapse::Relaminarised(_)) if attempt + 1 < schedule.len() => {
                        sol.history.clear();
                        attempt += 1;
                    }
                    Err(Collapse::Relaminarised(it)) => {
                        return Err(FlowError::Numerical {
                            iteration: it,
                            cell: None,
                            message: format!(
                                "the turbulence collapsed to the laminar solution at Re_DH = {re:.0} with every relaxation and starting guess tried; start from a better guess (controls.initial_scale)"
                            ),
                            last: Box::new(sol),
                        });
                    }
                }
            }
        }
    }
    if let Some(p) = sol.u.iter().position(|v| !v.is_finite()) {
        let j = p % grid.ny();
        return Err(FlowError::Numerical {
            iteration: sol.iterations,
            cell: Some((j, p / grid.ny())),
            message: "non-finite velocity".into(),
            last: Box::new(sol),
        });
    }
    sol.factorisation_seconds = fact_time;
    sol.total_seconds = t_start.elapsed().as_secs_f64();
    Ok(sol)
}

enum Collapse {
    Failed(FlowError),
    /// ν_t fell below 1 % of ν everywhere at a turbulent Re_DH (iteration).
    Relaminarised(usize),
}

impl From<FlowError> for Collapse {
    fn from(e: FlowError) -> Self {
        Collapse::Failed(e)
    }
}

type SolveU<'a> = dyn Fn(&[f64], &mut FlowSolution, &mut f64) -> Result<(f64, f64), String> + 'a;

#[allow(clippy::too_many_arguments)]
fn solve_ke(
    duct: &Duct,
    grid: &CrossSection,
    st: &Stencil,
    ls: &LaunderSharma,
    ctl: &Controls,
    guess: Option<&(Vec<f64>, Vec<f64>)>,
    sol: &mut FlowSolution,
    fact_time: &mut f64,
    solve_u: &SolveU<'_>,
    stop: &dyn Fn() -> bool,
) -> Result<(), Collapse> {
    let n = st.n;
    let nu = duct.viscosity;
    let ub = duct.bulk_velocity;
    let dh = duct.hydraulic_diameter();
    let fail =
        |it: usize, cell: Option<usize>, msg: String, sol: &FlowSolution| FlowError::Numerical {
            iteration: it,
            cell: cell.map(|p| (p % grid.ny(), p / grid.ny())),
            message: msg,
            last: Box::new(sol.clone()),
        };
    // The uniform guess: 5 % turbulence intensity, length scale 0.07 D_H, scaled.
    let k0 = 1.5 * (0.05 * ub).powi(2) * ctl.initial_scale;
    let e0 = ls.c_mu.powf(0.75) * k0.powf(1.5) / (0.07 * dh) / ctl.initial_scale;
    let (mut k, mut et) = match guess {
        Some((gk, ge)) => (
            gk.iter()
                .map(|v| (v * ctl.initial_scale).max(K_FLOOR))
                .collect(),
            ge.iter()
                .map(|v| (v / ctl.initial_scale).max(EPS_FLOOR))
                .collect(),
        ),
        None => (vec![k0; n], vec![e0; n]),
    };
    let fmu = |k: f64, e: f64| {
        let rt = k * k / (nu * e);
        (-3.4 / (1.0 + rt / 50.0).powi(2)).exp()
    };
    let target_nut = |k: &[f64], et: &[f64]| -> Vec<f64> {
        (0..n)
            .map(|p| ls.c_mu * fmu(k[p], et[p]) * k[p] * k[p] / et[p])
            .collect()
    };
    sol.nu_t = target_nut(&k, &et);
    let a_t = ctl.relax_turbulence;
    let a_v = ctl.relax_viscosity;
    let mut it = 0;
    let mut dk = vec![0.0; n];
    let mut anderson = (ctl.anderson_depth > 0).then(|| Anderson::new(ctl.anderson_depth));
    let mut accelerating = false;
    let mut mixing_map: Option<MixingVariables> = None;
    let mut best_residual = f64::INFINITY;
    let mut eps_factor = ReusedFactor::default();
    let mut k_factor = ReusedFactor::default();
    // (factorisations, CG iterations) of the two already in `sol`.
    let mut counted = (0, 0);
    loop {
        if stop() {
            return Err(Collapse::Failed(FlowError::Stopped { iteration: it }));
        }
        it += 1;
        // The state this iteration maps.
        let state = anderson
            .as_ref()
            .map(|_| [k.clone(), et.clone(), sol.nu_t.clone()]);
        let (res_u, change) =
            solve_u(&sol.nu_t.clone(), sol, fact_time).map_err(|m| fail(it, None, m, sol))?;
        let (uy, uz, uyy, uzz) = derivatives(grid, &sol.u, 0.0);
        // Cross derivative u_yz = ∂/∂y (u_z); u_z vanishes on the y = 0 wall.
        let (uyz, _, _, _) = derivatives(grid, &uz, 0.0);
        let prod: Vec<f64> = (0..n)
            .map(|p| sol.nu_t[p] * (uy[p] * uy[p] + uz[p] * uz[p]))
            .collect();
        let extra: Vec<f64> = (0..n)
            .map(|p| {
                2.0 * nu * sol.nu_t[p] * (uyy[p] * uyy[p] + 2.0 * uyz[p] * uyz[p] + uzz[p] * uzz[p])
            })
            .collect();
        // D = 2ν |∇√k|².
        let sk: Vec<f64> = k.iter().map(|v| v.max(0.0).sqrt()).collect();
        let (sky, skz, _, _) = derivatives(grid, &sk, 0.0);
        for p in 0..n {
            dk[p] = 2.0 * nu * (sky[p] * sky[p] + skz[p] * skz[p]);
        }
        // ε̃ equation: −∇·((ν + ν_t/σ_ε)∇ε̃) + C2 f2 ε̃_old/k_old ε̃ = C1 P ε̃_old/k_old + E.
        let gw = vec![nu; n];
        let gamma_e: Vec<f64> = sol.nu_t.iter().map(|t| nu + t / ls.sigma_eps).collect();
        let mut sp_e = vec![0.0; n];
        let mut su_e = vec![0.0; n];
        for p in 0..n {
            let rt = k[p] * k[p] / (nu * et[p]);
            let f2 = 1.0 - 0.3 * (-(rt * rt).min(50.0)).exp();
            let ratio = et[p] / k[p];
            sp_e[p] = ls.c2 * f2 * ratio;
            su_e[p] = ls.c1 * prod[p] * ratio + extra[p];
        }
        let vals_e = st.assemble(&gamma_e, &gw, &sp_e);
        let res_e = scaled_residual(st, &vals_e, &et, &su_e, EPS_FLOOR);
        let t0 = std::time::Instant::now();
        let new_e = relaxed_solve(st, &mut eps_factor, vals_e, &et, &su_e, a_t)
            .map_err(|m| fail(it, None, m, sol))?;
        *fact_time += t0.elapsed().as_secs_f64();
        // k equation: −∇·((ν + ν_t/σ_k)∇k) + (ε̃_old + D)/k_old k = P.
        let gamma_k: Vec<f64> = sol.nu_t.iter().map(|t| nu + t / ls.sigma_k).collect();
        let sp_k: Vec<f64> = (0..n).map(|p| (et[p] + dk[p]) / k[p]).collect();
        let vals_k = st.assemble(&gamma_k, &gw, &sp_k);
        let res_k = scaled_residual(st, &vals_k, &k, &prod, K_FLOOR);
        let t0 = std::time::Instant::now();
        let new_k = relaxed_solve(st, &mut k_factor, vals_k, &k, &prod, a_t)
            .map_err(|m| fail(it, None, m, sol))?;
        *fact_time += t0.elapsed().as_secs_f64();
        let tally = |f: &ReusedFactor| (f.factorisations, f.cg_iterations);
        let now = (tally(&eps_factor), tally(&k_factor));
        sol.factorisations += now.0.0 + now.1.0 - counted.0;
        sol.reused_factor_cg_iterations += now.0.1 + now.1.1 - counted.1;
        counted = (now.0.0 + now.1.0, now.0.1 + now.1.1);
        for p in 0..n {
            et[p] = new_e[p].max(EPS_FLOOR);
            k[p] = new_k[p].max(K_FLOOR);
        }
        if let Some(p) = (0..n).find(|&p| !(k[p].is_finite() && et[p].is_finite())) {
            return Err(Collapse::Failed(fail(
                it,
                Some(p),
                format!("non-finite k = {} or ε̃ = {}", k[p], et[p]),
                sol,
            )));
        }
        let tn = target_nut(&k, &et);
        for p in 0..n {
            sol.nu_t[p] = (1.0 - a_v) * sol.nu_t[p] + a_v * tn[p];
        }
        let res = res_u.max(res_e).max(res_k);
        if let (Some(aa), Some(x)) = (anderson.as_mut(), state) {
            accelerating |= res < ctl.anderson_from_residual;
            if accelerating {
                // A residual ten times the best since the last restart means
                // the history no longer describes the map: start it afresh.
                if res > 10.0 * best_residual {
                    aa.restart();
                    best_residual = res;
                }
                best_residual = best_residual.min(res);
                let map = *mixing_map.get_or_insert_with(|| MixingVariables::of(&x));
                let next = aa.next(&map.forward(&x), &map.forward(&[&k, &et, &sol.nu_t]));
                map.inverse(&next, [&mut k, &mut et, &mut sol.nu_t]);
                if let Some(p) = (0..n)
                    .find(|&p| !(k[p].is_finite() && et[p].is_finite() && sol.nu_t[p].is_finite()))
                {
                    return Err(Collapse::Failed(fail(
                        it,
                        Some(p),
                        format!(
                            "non-finite k = {}, ε̃ = {} or ν_t = {} after Anderson mixing",
                            k[p], et[p], sol.nu_t[p]
                        ),
                        sol,
                    )));
                }
            }
        }
        if duct.reynolds() > 4000.0 && it > 20 && sol.nu_t.iter().all(|&v| v < 0.01 * nu) {
            return Err(Collapse::Relaminarised(it));
        }
        sol.history.push((it, sol.pressure_gradient, res));
        sol.iterations = it;
        sol.residual = res;
        sol.pressure_gradient_change = change;
        if change < ctl.tolerance_pressure_gradient && res < ctl.tolerance_residual {
            break;
        }
        if it >= ctl.max_iterations {
            sol.k.clone_from(&k);
            for p in 0..n {
                sol.epsilon[p] = et[p] + dk[p];
            }
            return Err(Collapse::Failed(fail(
                it,
                None,
                format!(
                    "not converged after {it} iterations (|ΔG|/G = {change:.2e}, residual {res:.2e}); raise max_iterations, lower the relaxation or refine the grid"
                ),
                sol,
            )));
        }
    }
    let sk: Vec<f64> = k.iter().map(|v| v.sqrt()).collect();
    let (sky, skz, _, _) = derivatives(grid, &sk, 0.0);
    for p in 0..n {
        sol.epsilon[p] = et[p] + 2.0 * nu * (sky[p] * sky[p] + skz[p] * skz[p]);
    }
    sol.k = k;
    Ok(())
}

/// The variables of the Anderson mixing of the k-ε state: s = ln(φ + δ) for
/// φ = k, ε̃, ν_t, with δ a fixed fraction [`MIXING_SHIFT`] of the field's
/// largest value when the mixing starts. Logarithms weigh relative changes
/// alike in the wall layers and the core and keep every mixed iterate
/// positive above the shift; the shift keeps the cells near the floors (the
/// sublayer corner at 1 m/s, k ~ 1e-14) out of the least-squares problem:
/// as plain logarithms, their jumps between 1e-14 and 1e-12 were the
/// largest entries of the residual and stalled the mixing near 1e-8.
#[derive(Debug, Clone, Copy)]
struct MixingVariables {
    shift: [f64; 3],
}

/// See [`MixingVariables`]; 1e-3. Measured on the 30 × 50 and 50 × 80
/// quarters at 1.0 and 4.26 m/s: plain logarithms (shift → 0) took 217-242
/// outer iterations at 1.0 m/s, 1e-8 144-451, 1e-4 114-175, 1e-3 113-163
/// (87-112 at 4.26 m/s). Below the shift the variable is nearly linear in
/// φ, so a mixed value there can fall below zero: the floors catch it.
const MIXING_SHIFT: f64 = 1e-3;

impl MixingVariables {
    fn of<V: AsRef<[f64]>>(state: &[V; 3]) -> Self {
        let shift = std::array::from_fn(|i| {
            let m = state[i].as_ref().iter().fold(0.0f64, |a, b| a.max(*b));
            (MIXING_SHIFT * m).max(f64::MIN_POSITIVE)
        });
        Self { shift }
    }
    fn forward<V: AsRef<[f64]>>(&self, state: &[V; 3]) -> Vec<f64> {
        (0..3)
            .flat_map(|i| {
                state[i]
                    .as_ref()
                    .iter()
                    .map(move |v| (v + self.shift[i]).ln())
            })
            .collect()
    }
    fn inverse(&self, s: &[f64], out: [&mut Vec<f64>; 3]) {
        let n = s.len() / 3;
        let floors = [K_FLOOR, EPS_FLOOR, 0.0];
        for (i, o) in out.into_iter().enumerate() {
            for p in 0..n {
                o[p] = (s[i * n + p].exp() - self.shift[i]).max(floors[i]);
            }
        }
    }
}

/// ‖A φ − b‖∞ / max(‖b‖∞, ‖diag(A) φ‖∞): the residual of the current
/// iterate. A cell held at the floor whose equation asks for a still lower
/// value (A φ − b > 0) satisfies the bound constraint and counts as converged
/// (the complementarity form of a bounded equation).
fn scaled_residual(st: &Stencil, vals: &[f64], phi: &[f64], src: &[f64], floor: f64) -> f64 {
    let ap = st.apply(vals, phi);
    let mut num = 0.0f64;
    let mut den = 0.0f64;
    for p in 0..st.n {
        let b = src[p] * st.volume[p];
        let r = ap[p] - b;
        if !(phi[p] <= floor * (1.0 + 1e-12) && r > 0.0) {
            num = num.max(r.abs());
        }
        den = den.max(b.abs()).max((vals[st.diag_slot[p]] * phi[p]).abs());
    }
    if den > 0.0 { num / den } else { 0.0 }
}

/// Patankar under-relaxation: a_P/α on the diagonal, (1−α)/α a_P φ_old added
/// to the right-hand side (keeps the M-matrix), then solve.
fn relaxed_solve(
    st: &Stencil,
    factor: &mut ReusedFactor,
    mut vals: Vec<f64>,
    old: &[f64],
    src: &[f64],
    alpha: f64,
) -> Result<Vec<f64>, String> {
    let mut rhs = vec![0.0; st.n];
    for p in 0..st.n {
        let d = st.diag_slot[p];
        let ap = vals[d];
        vals[d] = ap / alpha;
        rhs[p] = src[p] * st.volume[p] + (1.0 - alpha) / alpha * ap * old[p];
    }
    st.solve_reusing(factor, &vals, &rhs, old)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn laminar_square_duct_on_a_coarse_grid_is_close_to_the_series() {
        let duct = Duct {
            width: 0.1,
            height: 0.1,
            viscosity: 1.64e-5,
            bulk_velocity: 0.01,
        };
        let spec = GridSpec {
            cells_y: 20,
            cells_z: 20,
            first_cell: 1.0,
        };
        let s = solve(&duct, &spec, &FlowModel::Laminar, &Controls::default()).unwrap();
        let fre = s.friction_factor() * duct.reynolds();
        assert!((fre - 56.908).abs() / 56.908 < 0.01, "fRe {fre}");
        assert!(
            s.force_balance_error() < 1e-10,
            "{}",
            s.force_balance_error()
        );
        assert!((s.bulk_velocity() - 0.01).abs() < 1e-14);
    }
}
