//! A head-on collision of two spheres with the paper's contact law: the
//! measured restitution against e = exp(−πζ/√(1−ζ²)).
//! Run: cargo run --release --example two_particle_collision

use ductmix::core::params::restitution;
use ductmix::core::space::Vect;
use ductmix::dem::world::{ContactLaw, FaceKind, World, WorldConfig};

fn main() {
    let r = 1e-5;
    let m = 4.0 / 3.0 * std::f64::consts::PI * r * r * r * 3000.0;
    let tc = std::f64::consts::PI * (m / 2.0f64).sqrt();
    let cfg = WorldConfig::<3>::collisions_only(
        [20.0 * r; 3],
        vec![[FaceKind::Periodic; 2]; 3],
        r,
        m,
        tc / 200.0,
        Some(ContactLaw::paper(r)),
    );
    let mut w = World::new(cfg).expect("world");
    let c = Vect::<3>::repeat(10.0 * r);
    w.add_particle(
        c - Vect::<3>::new(1.05 * r, 0.0, 0.0),
        Vect::<3>::new(0.1, 0.0, 0.0),
        Some(1),
    );
    w.add_particle(
        c + Vect::<3>::new(1.05 * r, 0.0, 0.0),
        Vect::<3>::new(-0.1, 0.0, 0.0),
        Some(2),
    );
    for _ in 0..800 {
        w.step_once().expect("step");
    }
    let (a, b) = if w.p.id[0] == 0 { (0, 1) } else { (1, 0) };
    let e = (w.p.v[b][0] - w.p.v[a][0]) / 0.2;
    println!(
        "restitution: simulated {e:.5}, analytic {:.5}",
        restitution(m / 2.0, 1.0, 1e-6)
    );
}
