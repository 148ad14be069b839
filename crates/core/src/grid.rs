//! The rectangular cross-section grid shared by the mean-flow solver and the
//! cross-section PDE solver: face coordinates in y and z, uniform or
//! stretched towards walls.

use serde::{Deserialize, Serialize};

/// A rectangular cross-section grid: face coordinates in y and z [m].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CrossSection {
    pub y_faces: Vec<f64>,
    pub z_faces: Vec<f64>,
}

impl CrossSection {
    /// Uniform cells.
    pub fn uniform(ly: f64, ny: usize, lz: f64, nz: usize) -> Self {
        Self {
            y_faces: uniform_faces(ly, ny),
            z_faces: uniform_faces(lz, nz),
        }
    }
    pub fn ny(&self) -> usize {
        self.y_faces.len() - 1
    }
    pub fn nz(&self) -> usize {
        self.z_faces.len() - 1
    }
    pub fn cells(&self) -> usize {
        self.ny() * self.nz()
    }
    /// Index of cell (j, k): y fastest.
    pub fn index(&self, j: usize, k: usize) -> usize {
        k * self.ny() + j
    }
    pub fn yc(&self, j: usize) -> f64 {
        0.5 * (self.y_faces[j] + self.y_faces[j + 1])
    }
    pub fn zc(&self, k: usize) -> f64 {
        0.5 * (self.z_faces[k] + self.z_faces[k + 1])
    }
    pub fn dy(&self, j: usize) -> f64 {
        self.y_faces[j + 1] - self.y_faces[j]
    }
    pub fn dz(&self, k: usize) -> f64 {
        self.z_faces[k + 1] - self.z_faces[k]
    }
    pub fn area(&self, j: usize, k: usize) -> f64 {
        self.dy(j) * self.dz(k)
    }
    pub fn ly(&self) -> f64 {
        self.y_faces[self.ny()] - self.y_faces[0]
    }
    pub fn lz(&self) -> f64 {
        self.z_faces[self.nz()] - self.z_faces[0]
    }
    /// Largest ratio of a cell's long side to its short side.
    pub fn max_aspect_ratio(&self) -> f64 {
        let (mut dy_min, mut dy_max, mut dz_min, mut dz_max) = (f64::MAX, 0f64, f64::MAX, 0f64);
        for j in 0..self.ny() {
            dy_min = dy_min.min(self.dy(j));
            dy_max = dy_max.max(self.dy(j));
        }
        for k in 0..self.nz() {
            dz_min = dz_min.min(self.dz(k));
            dz_max = dz_max.max(self.dz(k));
        }
        (dy_max / dz_min).max(dz_max / dy_min)
    }
}

/// `n` equal cells on [0, l].
pub fn uniform_faces(l: f64, n: usize) -> Vec<f64> {
    (0..=n).map(|i| l * i as f64 / n as f64).collect()
}

/// `n` cells on [0, l], refined towards x = 0 only (a wall at 0, a symmetry
/// plane at l), the first cell `first` wide: a one-sided tanh map
/// x(s) = l (1 + tanh(β (s − 1)) / tanh β), s = i/n, with β found by
/// bisection. Falls back to uniform cells when `first` ≥ l/n.
pub fn one_sided_faces(l: f64, n: usize, first: f64) -> Vec<f64> {
    if n == 0 || first >= l / n as f64 {
        return uniform_faces(l, n);
    }
    let map = |beta: f64, s: f64| l * (1.0 + (beta * (s - 1.0)).tanh() / beta.tanh());
    let s1 = 1.0 / n as f64;
    // First width decreases monotonically with β.
    let (mut lo, mut hi) = (1e-6, 50.0);
    if map(hi, s1) > first {
        hi = 50.0; // the finest this map reaches; accept it
        return (0..=n).map(|i| map(hi, i as f64 / n as f64)).collect();
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if map(mid, s1) > first {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let beta = 0.5 * (lo + hi);
    let mut f: Vec<f64> = (0..=n).map(|i| map(beta, i as f64 / n as f64)).collect();
    f[0] = 0.0;
    f[n] = l;
    f
}

/// `n` cells on [0, l] refined symmetrically towards both ends (walls at
/// both), the first cell `first` wide.
pub fn two_sided_faces(l: f64, n: usize, first: f64) -> Vec<f64> {
    let half = n / 2;
    if n % 2 == 1 || half == 0 {
        // Odd count: stretch on [0, l/2] with n/2 cells and a centre cell.
        let inner = one_sided_faces(0.5 * l - 0.5 * first.max(l / n as f64), half, first);
        let mut f = inner.clone();
        let mut right: Vec<f64> = inner.iter().rev().map(|x| l - x).collect();
        f.append(&mut right);
        return f;
    }
    let inner = one_sided_faces(0.5 * l, half, first);
    let mut f = inner.clone();
    f.extend(inner.iter().rev().skip(1).map(|x| l - x));
    f
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn stretched_faces_hit_the_first_cell_and_the_length() {
        let f = one_sided_faces(0.1, 60, 1e-5);
        assert_eq!(f.len(), 61);
        assert!((f[1] - 1e-5).abs() < 1e-9, "{}", f[1]);
        assert!((f[60] - 0.1).abs() < 1e-15);
        assert!(f.windows(2).all(|w| w[1] > w[0]));
        let g = two_sided_faces(0.2, 40, 1e-4);
        assert_eq!(g.len(), 41);
        assert!((g[1] - 1e-4).abs() < 1e-9 && (0.2 - g[39] - 1e-4).abs() < 1e-9);
        let u = one_sided_faces(1.0, 10, 0.5);
        assert_eq!(u, uniform_faces(1.0, 10));
    }
}
