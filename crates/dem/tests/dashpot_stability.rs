//! The dashpot's stability limit in the engine's own integration order
//! (docs/MODEL.md §3, item 7): a pair in contact is stable exactly while
//! c dt < 2 − (ω0 dt)²/2 (c = γ0/m_eff, ω0² = k/m_eff). Two spheres start at
//! rest, pressed together; below the limit the contact can only lose the
//! elastic energy it started with, above it the relative velocity flips
//! sign and grows every step: the pair leaves faster than its stored energy
//! allows (the contact opens within a few steps, so the growth is seen as
//! energy gained, not as a blow-up to infinity).

use ductmix_core::params::dashpot_stability_limit;
use ductmix_core::space::Vect;
use ductmix_dem::world::{ContactLaw, FaceKind, World, WorldConfig};

const R: f64 = 1e-5;
const K: f64 = 1.0;

fn mass() -> f64 {
    4.0 / 3.0 * std::f64::consts::PI * R * R * R * 3000.0
}

/// The largest relative speed over `steps` steps of a pair started at rest
/// with overlap `overlap` [m], at γ0 = `fraction` of the limit, and the
/// step `dt` [s]; and whether the engine stopped the run (a blow-up).
fn largest_relative_speed(fraction: f64, dt: f64, overlap: f64, steps: usize) -> (f64, bool) {
    let m_eff = mass() / 2.0;
    let damping = fraction * dashpot_stability_limit(m_eff, K, dt) * m_eff / dt;
    let l = 20.0 * R;
    let faces = vec![[FaceKind::Reflecting; 2]; 3];
    let law = ContactLaw {
        stiffness: K,
        damping,
        skin: R,
    };
    let cfg = WorldConfig::<3>::collisions_only([l; 3], faces, R, mass(), dt, Some(law));
    let mut w = World::<3>::new(cfg).unwrap();
    let c = Vect::<3>::from([0.5 * l; 3]);
    let mut a = c;
    a[0] -= R - 0.5 * overlap;
    let mut b = c;
    b[0] += R - 0.5 * overlap;
    w.add_particle(a, Vect::<3>::zeros(), Some(1));
    w.add_particle(b, Vect::<3>::zeros(), Some(2));
    let mut vmax: f64 = 0.0;
    for _ in 0..steps {
        if w.advance(1).is_err() {
            return (vmax, true);
        }
        let dv = w.p.v[1] - w.p.v[0];
        vmax = vmax.max(dv.norm());
        if !vmax.is_finite() {
            return (vmax, true);
        }
    }
    (vmax, false)
}

#[test]
fn below_the_limit_a_contact_only_loses_energy_and_above_it_the_velocity_grows() {
    let m_eff = mass() / 2.0;
    let omega = (K / m_eff).sqrt();
    let t_c = std::f64::consts::PI / omega;
    let overlap = 1e-3 * R;
    // The speed the stored elastic energy ½ k δ² could give the pair.
    let elastic = omega * overlap;
    for dt in [t_c / 20.0, t_c / 5.0] {
        let limit = dashpot_stability_limit(m_eff, K, dt);
        assert!(limit > 1.5 && limit < 2.0, "{limit}");
        for fraction in [0.5, 0.9, 0.98] {
            let (v, blew) = largest_relative_speed(fraction, dt, overlap, 400);
            assert!(
                !blew,
                "dt = t_c/{:.0}, γ0 at {fraction} of the limit",
                t_c / dt
            );
            // The first step converts at most ω0² dt δ of velocity; the
            // dashpot then only removes energy.
            assert!(
                v <= 1.05 * elastic.max(omega * omega * dt * overlap),
                "{v} vs {elastic}"
            );
        }
        // At the default step the limit is sharp (0.08 of the elastic speed
        // at the limit, 1.5 at 1.02 of it). At t_c/5 the contact opens
        // before the unstable mode has grown unless γ0 is well above it
        // (1.7 at 1.5 of it): there the limit is sufficient, not sharp.
        let above: &[f64] = if dt > t_c / 10.0 {
            &[1.5, 2.0]
        } else {
            &[1.02, 1.1]
        };
        for &fraction in above {
            let (v, blew) = largest_relative_speed(fraction, dt, overlap, 400);
            assert!(
                blew || v > 1.3 * elastic,
                "dt = t_c/{:.0}, γ0 at {fraction} of the limit: largest speed {v:.3e} against {elastic:.3e}",
                t_c / dt
            );
        }
    }
}
