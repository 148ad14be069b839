//! The cross-section equation u(y,z) ∂ρ/∂x = ∇·(D ∇ρ) by alternating
//! directions: the same finite volumes as [`crate::Solver2d`], but each step
//! is two sweeps of independent tridiagonal solves (y-lines, then z-lines),
//! so its cost is linear in the cell count at any size (the sparse Cholesky
//! factor's solves grow as n log n and leave the cache on large grids).
//!
//! With M = diag(V u / h) and T_y, T_z the y- and z-face parts of the
//! transmissibility Laplacian:
//! * Crank–Nicolson steps use Douglas' scheme (second order, unconditionally
//!   stable): (M + ½T_y) ρ* = (M − ½T_y − T_z) ρⁿ, (M + ½T_z) ρⁿ⁺¹ = M ρ* + ½T_z ρⁿ;
//! * the Rannacher start uses Lie splitting of implicit Euler,
//!   (M + T_y) ρ* = M ρⁿ, (M + T_z) ρⁿ⁺¹ = M ρ*: two M-matrix solves, so the
//!   start keeps 0 ≤ ρ ≤ 1 exactly on the discontinuous inflow.
//!
//! Both conserve Σ M ρ (the faces cancel in pairs) to round-off.

use crate::{CrossSection, Marching, solve1d::tridiagonal_solve};

/// The alternating-direction cross-section solver.
#[derive(Debug, Clone)]
pub struct SolverAdi {
    pub grid: CrossSection,
    pub velocity: Vec<f64>,
    pub marching: Marching,
    pub rho: Vec<f64>,
    pub x: f64,
    pub steps_done: usize,
    /// T of the y-faces between (j, k) and (j+1, k), index k·(ny−1) + j.
    ty: Vec<f64>,
    /// T of the z-faces between (j, k) and (j, k+1), index k·ny + j.
    tz: Vec<f64>,
}

impl SolverAdi {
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
        let harm = |a: f64, b: f64| {
            if a + b > 0.0 {
                2.0 * a * b / (a + b)
            } else {
                0.0
            }
        };
        let mut ty = vec![0.0; nz * ny.saturating_sub(1)];
        let mut tz = vec![0.0; nz.saturating_sub(1) * ny];
        for k in 0..nz {
            for j in 0..ny {
                let p = grid.index(j, k);
                if j + 1 < ny {
                    let q = grid.index(j + 1, k);
                    ty[k * (ny - 1) + j] = harm(diffusivity[p], diffusivity[q]) * grid.dz(k)
                        / (grid.yc(j + 1) - grid.yc(j));
                }
                if k + 1 < nz {
                    let q = grid.index(j, k + 1);
                    tz[k * ny + j] = harm(diffusivity[p], diffusivity[q]) * grid.dy(j)
                        / (grid.zc(k + 1) - grid.zc(k));
                }
            }
        }
        Ok(Self {
            grid,
            velocity,
            marching,
            rho: rho0,
            x: 0.0,
            steps_done: 0,
            ty,
            tz,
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

    /// (T_y ρ) and (T_z ρ) per cell.
    fn apply(&self, rho: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let (ny, nz) = (self.grid.ny(), self.grid.nz());
        let mut ay = vec![0.0; ny * nz];
        let mut az = vec![0.0; ny * nz];
        for k in 0..nz {
            for j in 0..ny {
                let p = k * ny + j;
                if j + 1 < ny {
                    let f = self.ty[k * (ny - 1) + j] * (rho[p] - rho[p + 1]);
                    ay[p] += f;
                    ay[p + 1] -= f;
                }
                if k + 1 < nz {
                    let f = self.tz[k * ny + j] * (rho[p] - rho[p + ny]);
                    az[p] += f;
                    az[p + ny] -= f;
                }
            }
        }
        (ay, az)
    }

    /// Solve (M + θ T_y) out = rhs line by line (y-lines), in place.
    fn sweep_y(&self, m: &[f64], theta: f64, rhs: &mut [f64]) {
        let (ny, nz) = (self.grid.ny(), self.grid.nz());
        let (mut a, mut b, mut c, mut s) =
            (vec![0.0; ny], vec![0.0; ny], vec![0.0; ny], Vec::new());
        for k in 0..nz {
            for j in 0..ny {
                let tl = if j > 0 {
                    self.ty[k * (ny - 1) + j - 1]
                } else {
                    0.0
                };
                let tr = if j + 1 < ny {
                    self.ty[k * (ny - 1) + j]
                } else {
                    0.0
                };
                a[j] = -theta * tl;
                c[j] = -theta * tr;
                b[j] = m[k * ny + j] + theta * (tl + tr);
            }
            tridiagonal_solve(&a, &b, &c, &mut rhs[k * ny..(k + 1) * ny], &mut s);
        }
    }

    /// Solve (M + θ T_z) out = rhs line by line (z-lines), in place.
    fn sweep_z(&self, m: &[f64], theta: f64, rhs: &mut [f64]) {
        let (ny, nz) = (self.grid.ny(), self.grid.nz());
        let (mut a, mut b, mut c, mut d, mut s) = (
            vec![0.0; nz],
            vec![0.0; nz],
            vec![0.0; nz],
            vec![0.0; nz],
            Vec::new(),
        );
        for j in 0..ny {
            for k in 0..nz {
                let tl = if k > 0 {
                    self.tz[(k - 1) * ny + j]
                } else {
                    0.0
                };
                let tr = if k + 1 < nz { self.tz[k * ny + j] } else { 0.0 };
                a[k] = -theta * tl;
                c[k] = -theta * tr;
                b[k] = m[k * ny + j] + theta * (tl + tr);
                d[k] = rhs[k * ny + j];
            }
            tridiagonal_solve(&a, &b, &c, &mut d, &mut s);
            for k in 0..nz {
                rhs[k * ny + j] = d[k];
            }
        }
    }

    fn step(&mut self, h: f64, theta: f64) -> Result<(), String> {
        let n = self.grid.cells();
        let ny = self.grid.ny();
        let m: Vec<f64> = (0..n)
            .map(|p| self.grid.area(p % ny, p / ny) * self.velocity[p] / h)
            .collect();
        if theta >= 1.0 {
            let mut r: Vec<f64> = (0..n).map(|p| m[p] * self.rho[p]).collect();
            self.sweep_y(&m, 1.0, &mut r);
            for p in 0..n {
                r[p] *= m[p];
            }
            self.sweep_z(&m, 1.0, &mut r);
            self.rho = r;
        } else {
            let (ay, az) = self.apply(&self.rho);
            let mut r: Vec<f64> = (0..n)
                .map(|p| m[p] * self.rho[p] - 0.5 * ay[p] - az[p])
                .collect();
            self.sweep_y(&m, 0.5, &mut r);
            for p in 0..n {
                r[p] = m[p] * r[p] + 0.5 * az[p];
            }
            self.sweep_z(&m, 0.5, &mut r);
            self.rho = r;
        }
        crate::finish_step(&self.rho, &mut self.x, &mut self.steps_done, h)
    }

    /// March to `x_end` (Rannacher start, then Douglas–Crank–Nicolson).
    pub fn march_to(&mut self, x_end: f64) -> Result<(), String> {
        crate::march_to(self, x_end)
    }

    /// Fields at increasing positions `xs` [m].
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

    /// ∫ u ρ dA, the conserved flux [m³/s].
    pub fn flux(&self) -> f64 {
        let ny = self.grid.ny();
        self.rho
            .iter()
            .enumerate()
            .map(|(p, r)| r * self.velocity[p] * self.grid.area(p % ny, p / ny))
            .sum()
    }
}

impl crate::Marcher for SolverAdi {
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
