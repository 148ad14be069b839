//! Writes the dense starts of the LAMMPS cross-check (tests/lammps_crosscheck.rs):
//! a few thousand particles packed (RSA) with a radius 10 % smaller than their own, so
//! that many pairs and the flat walls at y = 0, Ly overlap from the first step,
//! with random velocities of 0.1 m/s per component.
//! Run: cargo run --release --example lammps_crosscheck_start -- DIR

use ductmix::core::rng::{CounterRng, StreamKind};
use ductmix::dem::lammps::{DataAtom, DataFile, write};
use ductmix::dem::pack::{Region, pack};

fn start<const D: usize>(lengths: [f64; D], phi: f64, seed: u64) -> DataFile {
    let r = 1e-5;
    let r_pack = 0.9 * r;
    let mut periodic = [true; D];
    periodic[1] = false;
    let region = Region {
        lo: [0.0; D],
        hi: lengths,
        periodic,
    };
    let vol: f64 = lengths.iter().product();
    let n = (phi * vol / ductmix::core::space::ball_volume(D, r)).round() as usize;
    let mut rng = CounterRng::new(seed, StreamKind::InitialFill, 0);
    let phi_pack = phi * (r_pack / r).powi(D as i32);
    let pts = pack(&region, r_pack, n, phi_pack, &mut rng).expect("packing");
    let mut vr = CounterRng::new(seed, StreamKind::Test, 1);
    let atoms = pts
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let mut x = [0.0; 3];
            let mut v = [0.0; 3];
            for k in 0..D {
                x[k] = p[k];
                v[k] = 0.1 * vr.normal();
            }
            DataAtom {
                id: i as u64 + 1,
                kind: 1 + (i % 2) as u32,
                diameter: 2.0 * r,
                density: 3000.0,
                x,
                v,
            }
        })
        .collect();
    let mut hi = [0.0; 3];
    let mut lo = [0.0; 3];
    for k in 0..D {
        hi[k] = lengths[k];
    }
    if D == 2 {
        lo[2] = -r;
        hi[2] = r;
    }
    DataFile { lo, hi, atoms }
}

fn main() {
    let dir = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "tests/fixtures/lammps".into());
    let d2 = start::<2>([1.5e-3, 1.0e-3], 0.55, 2);
    let d3 = start::<3>([4e-4, 3e-4, 2e-4], 0.44, 3);
    std::fs::write(
        format!("{dir}/start-2d.data"),
        write(
            &d2,
            2,
            "ductmix LAMMPS cross-check start, 2D, dense, contact walls at y = 0 and Ly",
        ),
    )
    .unwrap();
    std::fs::write(
        format!("{dir}/start-3d.data"),
        write(
            &d3,
            3,
            "ductmix LAMMPS cross-check start, 3D, dense, contact walls at y = 0 and Ly",
        ),
    )
    .unwrap();
    println!(
        "wrote {} 2D and {} 3D atoms to {dir}",
        d2.atoms.len(),
        d3.atoms.len()
    );
}
