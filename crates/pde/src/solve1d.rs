//! The 1D solver: cell-centred finite volumes in y, θ-scheme in x.

use crate::Marching;

/// Solve a tridiagonal system a_i x_{i−1} + b_i x_i + c_i x_{i+1} = d_i
/// (Thomas algorithm; the matrices here are diagonally dominant).
pub fn tridiagonal_solve(a: &[f64], b: &[f64], c: &[f64], d: &mut [f64], scratch: &mut Vec<f64>) {
    let n = d.len();
    scratch.clear();
    scratch.resize(n, 0.0);
    let mut beta = b[0];
    d[0] /= beta;
    for i in 1..n {
        scratch[i] = c[i - 1] / beta;
        beta = b[i] - a[i] * scratch[i];
        d[i] = (d[i] - a[i] * d[i - 1]) / beta;
    }
    for i in (0..n - 1).rev() {
        let s = scratch[i + 1];
        d[i] -= s * d[i + 1];
    }
}

/// ⟨u⟩ ∂ρ/∂x = D ∂²ρ/∂y² with no-flux walls at y = 0 and L_y.
#[derive(Debug, Clone)]
pub struct Solver1d {
    pub ly: f64,
    pub cells: usize,
    /// Mean velocity ⟨u_s⟩ [m/s].
    pub velocity: f64,
    /// Diffusivity D [m²/s].
    pub diffusivity: f64,
    pub marching: Marching,
    /// Cell values ρ_i (species 1).
    pub rho: Vec<f64>,
    /// Position reached [m].
    pub x: f64,
    pub steps_done: usize,
    scratch: Vec<f64>,
}

impl Solver1d {
    /// Start from the Heaviside inflow profile.
    pub fn new(ly: f64, cells: usize, velocity: f64, diffusivity: f64, marching: Marching) -> Self {
        let dy = ly / cells as f64;
        let rho = (0..cells)
            .map(|i| crate::heaviside((i as f64 + 0.5) * dy, ly))
            .collect();
        Self {
            ly,
            cells,
            velocity,
            diffusivity,
            marching,
            rho,
            x: 0.0,
            steps_done: 0,
            scratch: Vec::new(),
        }
    }

    pub fn dy(&self) -> f64 {
        self.ly / self.cells as f64
    }

    /// Cell centres [m].
    pub fn centres(&self) -> Vec<f64> {
        let dy = self.dy();
        (0..self.cells).map(|i| (i as f64 + 0.5) * dy).collect()
    }

    /// One θ-step of size h: (ρ' − ρ)/h = (D/u)[θ Lρ' + (1−θ) Lρ].
    fn step(&mut self, h: f64, theta: f64) {
        let n = self.cells;
        let dy = self.dy();
        let r = self.diffusivity * h / (self.velocity * dy * dy);
        let mut rhs = vec![0.0; n];
        let (mut a, mut b, mut c) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        for i in 0..n {
            let left = if i > 0 {
                self.rho[i - 1] - self.rho[i]
            } else {
                0.0
            };
            let right = if i + 1 < n {
                self.rho[i + 1] - self.rho[i]
            } else {
                0.0
            };
            rhs[i] = self.rho[i] + (1.0 - theta) * r * (left + right);
            let nl = if i > 0 { 1.0 } else { 0.0 };
            let nr = if i + 1 < n { 1.0 } else { 0.0 };
            a[i] = -theta * r * nl;
            c[i] = -theta * r * nr;
            b[i] = 1.0 + theta * r * (nl + nr);
        }
        tridiagonal_solve(&a, &b, &c, &mut rhs, &mut self.scratch);
        self.rho = rhs;
        self.x += h;
        self.steps_done += 1;
    }

    /// March to `x_end` (Rannacher start, then Crank–Nicolson).
    pub fn march_to(&mut self, x_end: f64) {
        crate::march_to(self, x_end).expect("the 1D step cannot fail");
    }

    /// Profiles at increasing positions `xs` [m] (full steps, linear
    /// interpolation between the two steps around each position).
    pub fn sample(&mut self, xs: &[f64]) -> Vec<Vec<f64>> {
        crate::sample(self, xs).expect("the 1D step cannot fail")
    }

    /// ∫ ρ dy [m].
    pub fn integral(&self) -> f64 {
        self.rho.iter().sum::<f64>() * self.dy()
    }
}

impl crate::Marcher for Solver1d {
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
        self.step(h, theta);
        Ok(())
    }
}
