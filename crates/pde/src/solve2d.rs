//! The cross-section solver: u(y,z) ∂ρ/∂x = ∇·(D ∇ρ) on a rectangle of cells
//! (faces may be stretched), no-flux walls, θ-scheme in x, sparse Cholesky.
//!
//! Multiplying the finite-volume equations by the cell volumes V makes the
//! matrix symmetric positive definite: A = diag(V u/h) + θ T, where T is the
//! (symmetric, weakly diagonally dominant) face-transmissibility Laplacian.
//! A is factorised once per step size and θ and reused for every step.

use crate::Marching;
pub use ductmix_core::grid::CrossSection;
use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::Llt;
use faer::sparse::{SparseColMat, Triplet};
use faer::{Col, Side};

/// One factorised step: size h and θ.
struct Factor {
    h: f64,
    theta: f64,
    llt: Llt<usize, f64>,
}

/// The cross-section solver.
pub struct Solver2d {
    pub grid: CrossSection,
    /// u per cell [m/s].
    pub velocity: Vec<f64>,
    /// D per cell [m²/s] (faces take the harmonic mean).
    pub diffusivity: Vec<f64>,
    pub marching: Marching,
    pub rho: Vec<f64>,
    pub x: f64,
    pub steps_done: usize,
    /// Faces (p, q, T_pq) with T = D_face A_face / distance.
    faces: Vec<(usize, usize, f64)>,
    factors: Vec<Factor>,
    /// Numeric factorisations done.
    pub factorisations: usize,
}

impl std::fmt::Debug for Solver2d {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Solver2d")
            .field("cells", &self.grid.cells())
            .field("x", &self.x)
            .finish()
    }
}

impl Solver2d {
    /// Start from ρ0 (per cell).
    pub fn new(
        grid: CrossSection,
        velocity: Vec<f64>,
        diffusivity: Vec<f64>,
        marching: Marching,
        rho0: Vec<f64>,
    ) -> Result<Self, String> {
        let n = grid.cells();
        crate::check_fields(n, &velocity, &diffusivity, &rho0)?;
        let (ny, nz) = (grid.ny(), grid.nz());
        let mut faces = Vec::new();
        let harm = |a: f64, b: f64| {
            if a + b > 0.0 {
                2.0 * a * b / (a + b)
            } else {
                0.0
            }
        };
        for k in 0..nz {
            for j in 0..ny {
                let p = grid.index(j, k);
                if j + 1 < ny {
                    let q = grid.index(j + 1, k);
                    let dist = grid.yc(j + 1) - grid.yc(j);
                    faces.push((
                        p,
                        q,
                        harm(diffusivity[p], diffusivity[q]) * grid.dz(k) / dist,
                    ));
                }
                if k + 1 < nz {
                    let q = grid.index(j, k + 1);
                    let dist = grid.zc(k + 1) - grid.zc(k);
                    faces.push((
                        p,
                        q,
                        harm(diffusivity[p], diffusivity[q]) * grid.dy(j) / dist,
                    ));
                }
            }
        }
        Ok(Self {
            grid,
            velocity,
            diffusivity,
            marching,
            rho: rho0,
            x: 0.0,
            steps_done: 0,
            faces,
            factors: Vec::new(),
            factorisations: 0,
        })
    }

    /// Start from the Heaviside inflow in y (species 1 below L_y/2).
    pub fn heaviside(
        grid: CrossSection,
        velocity: Vec<f64>,
        diffusivity: Vec<f64>,
        marching: Marching,
    ) -> Result<Self, String> {
        let rho0 = crate::heaviside_cells(&grid);
        Self::new(grid, velocity, diffusivity, marching, rho0)
    }

    fn mass_diag(&self, h: f64) -> Vec<f64> {
        let ny = self.grid.ny();
        (0..self.grid.cells())
            .map(|p| self.grid.area(p % ny, p / ny) * self.velocity[p] / h)
            .collect()
    }

    fn factor(&mut self, h: f64, theta: f64) -> Result<usize, String> {
        if let Some(i) = self
            .factors
            .iter()
            .position(|f| f.h == h && f.theta == theta)
        {
            return Ok(i);
        }
        let n = self.grid.cells();
        let m = self.mass_diag(h);
        let mut diag = m.clone();
        let mut trips = Vec::with_capacity(n + 2 * self.faces.len());
        for &(p, q, t) in &self.faces {
            diag[p] += theta * t;
            diag[q] += theta * t;
            trips.push(Triplet::new(p, q, -theta * t));
            trips.push(Triplet::new(q, p, -theta * t));
        }
        for (p, d) in diag.iter().enumerate() {
            trips.push(Triplet::new(p, p, *d));
        }
        let a = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &trips)
            .map_err(|e| format!("matrix assembly: {e:?}"))?;
        let llt = a
            .sp_cholesky(Side::Lower)
            .map_err(|e| format!("Cholesky factorisation failed: {e:?}"))?;
        self.factorisations += 1;
        self.factors.push(Factor { h, theta, llt });
        Ok(self.factors.len() - 1)
    }

    fn step(&mut self, h: f64, theta: f64) -> Result<(), String> {
        let fi = self.factor(h, theta)?;
        let n = self.grid.cells();
        let m = self.mass_diag(h);
        let mut b: Col<f64> = Col::from_fn(n, |p| m[p] * self.rho[p]);
        if theta < 1.0 {
            for &(p, q, t) in &self.faces {
                let flux = (1.0 - theta) * t * (self.rho[q] - self.rho[p]);
                b[p] += flux;
                b[q] -= flux;
            }
        }
        let x = self.factors[fi].llt.solve(&b);
        for p in 0..n {
            self.rho[p] = x[p];
        }
        crate::finish_step(&self.rho, &mut self.x, &mut self.steps_done, h)
    }

    /// March to `x_end` (Rannacher start, then Crank–Nicolson).
    pub fn march_to(&mut self, x_end: f64) -> Result<(), String> {
        crate::march_to(self, x_end)
    }

    /// Fields at increasing positions `xs` [m] (full steps, linear
    /// interpolation between the two steps around each position).
    pub fn sample(&mut self, xs: &[f64]) -> Result<Vec<Vec<f64>>, String> {
        crate::sample(self, xs)
    }

    /// [`sample`](Self::sample), ending with `Err(STOPPED)` when `stop` is
    /// raised.
    pub fn sample_polled(
        &mut self,
        xs: &[f64],
        stop: Option<&std::sync::atomic::AtomicBool>,
    ) -> Result<Vec<Vec<f64>>, String> {
        crate::sample_polled(self, xs, stop)
    }

    /// ∫ ρ dA [m²].
    pub fn integral(&self) -> f64 {
        let ny = self.grid.ny();
        self.rho
            .iter()
            .enumerate()
            .map(|(p, r)| r * self.grid.area(p % ny, p / ny))
            .sum()
    }
}

impl crate::Marcher for Solver2d {
    fn position(&self) -> f64 {
        self.x
    }
    fn steps_done(&self) -> usize {
        self.steps_done
    }
    fn marching(&self) -> Marching {
        self.marching
    }
    fn field(&self) -> &[f64] {
        &self.rho
    }
    fn take_step(&mut self, h: f64, theta: f64) -> Result<(), String> {
        self.step(h, theta)
    }
}
