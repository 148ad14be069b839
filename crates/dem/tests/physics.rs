//! Physics of the particle core, in 2D and 3D: restitution, energy and
//! momentum conservation, Galilean invariance, insertion, thread independence
//! and the effects that are off.

use ductmix_core::params::restitution;
use ductmix_core::space::Vect;
use ductmix_dem::world::{ContactLaw, FaceKind, World, WorldConfig};

const R: f64 = 1e-5;
const RHO: f64 = 3000.0;

fn mass() -> f64 {
    4.0 / 3.0 * std::f64::consts::PI * R * R * R * RHO
}

fn periodic_cfg<const D: usize>(l: f64, dt: f64, k: f64, gamma: f64) -> WorldConfig<D> {
    WorldConfig::collisions_only(
        [l; D],
        vec![[FaceKind::Periodic; 2]; D],
        R,
        mass(),
        dt,
        Some(ContactLaw {
            stiffness: k,
            damping: gamma,
            skin: 0.25 * R,
        }),
    )
}

fn contact_time() -> f64 {
    std::f64::consts::PI * (mass() / 2.0 / 1.0f64).sqrt()
}

fn head_on<const D: usize>(gamma: f64, dt: f64) -> f64 {
    let mut w = World::<D>::new(periodic_cfg::<D>(20.0 * R, dt, 1.0, gamma)).unwrap();
    let mut x = Vect::<D>::repeat(10.0 * R);
    x[0] = 10.0 * R - 1.05 * R;
    let mut v = Vect::<D>::zeros();
    v[0] = 0.1;
    w.add_particle(x, v, Some(1));
    x[0] = 10.0 * R + 1.05 * R;
    v[0] = -0.1;
    w.add_particle(x, v, Some(2));
    for _ in 0..((3.0 * contact_time() + 0.2 * R / 0.1) / dt) as usize {
        w.step_once().unwrap();
    }
    let (a, b) = if w.p.id[0] == 0 { (0, 1) } else { (1, 0) };
    (w.p.v[b][0] - w.p.v[a][0]) / 0.2
}

/// Head-on restitution e = exp(−πζ/√(1−ζ²)), ζ = γ0/(2√(m_eff k)), at a fine step.
#[test]
fn head_on_restitution_matches_analytic() {
    let dt = contact_time() / 2000.0;
    for gamma in [1e-6, 3e-6] {
        let e = restitution(mass() / 2.0, 1.0, gamma);
        let e2 = head_on::<2>(gamma, dt);
        let e3 = head_on::<3>(gamma, dt);
        assert!((e2 - e).abs() < 1e-3, "2D: {e2} vs {e}");
        assert!((e3 - e).abs() < 1e-3, "3D: {e3} vs {e}");
    }
}

fn random_gas<const D: usize>(phi: f64, l: f64, dt: f64, gamma: f64, seed: u64) -> World<D> {
    let mut cfg = periodic_cfg::<D>(l, dt, 1.0, gamma);
    cfg.volume_fraction = phi;
    cfg.seed = seed;
    cfg.inflow_velocity = 0.0;
    let mut w = World::<D>::new(cfg).unwrap();
    w.fill_random().unwrap();
    // Random velocities, 0.05 m/s per component, zero total momentum.
    let mut rng = ductmix_core::CounterRng::new(seed, ductmix_core::rng::StreamKind::Test, 0);
    let n = w.p.len();
    let mut mean = Vect::<D>::zeros();
    for i in 0..n {
        for k in 0..D {
            w.p.v[i][k] = 0.05 * rng.normal();
        }
        mean += w.p.v[i];
    }
    mean /= n as f64;
    for i in 0..n {
        w.p.v[i] -= mean;
    }
    w
}

/// Without damping the total energy (kinetic + elastic) is conserved: velocity
/// Verlet is symplectic, so the error stays bounded, without drift: for a
/// harmonic contact the computed energy oscillates about the conserved
/// shadow energy by at most (ω dt)²/4 of the energy the contact holds, and
/// at most all of it is in contacts: at dt = t_c/20 (ω dt = π/20) the error
/// stays below 6.2e-3 of the total over the 6000 steps.
#[test]
fn energy_is_conserved_without_damping() {
    let dt = contact_time() / 20.0;
    fn run<const D: usize>(dt: f64) {
        let mut w = random_gas::<D>(0.3, 30.0 * R, dt, 0.0, 3);
        w.step_once().unwrap();
        let e0 = w.kinetic_energy() + w.potential_energy();
        let mut worst: f64 = 0.0;
        for s in 0..6000 {
            w.step_once().unwrap();
            if s % 50 == 0 {
                let e = w.kinetic_energy() + w.potential_energy();
                worst = worst.max((e / e0 - 1.0).abs());
            }
        }
        assert!(
            w.contacts_per_particle() > 0.01,
            "{D}D: the test needs collisions"
        );
        let omega_dt = std::f64::consts::PI / 20.0;
        assert!(
            worst < omega_dt * omega_dt / 4.0,
            "{D}D: energy error {worst}"
        );
    }
    run::<2>(dt);
    run::<3>(dt);
}

/// Pair forces are equal and opposite: total momentum is conserved to round-off.
#[test]
fn momentum_is_conserved() {
    let dt = contact_time() / 20.0;
    fn run<const D: usize>(dt: f64) {
        let mut w = random_gas::<D>(0.35, 25.0 * R, dt, 1e-6, 4);
        let scale: f64 = w.p.v.iter().map(|v| v.norm()).sum::<f64>();
        for _ in 0..3000 {
            w.step_once().unwrap();
        }
        let p: Vect<D> = w.p.v.iter().fold(Vect::<D>::zeros(), |a, v| a + v);
        assert!(
            p.norm() < 1e-12 * scale,
            "{D}D: total momentum {} (scale {scale})",
            p.norm()
        );
    }
    run::<2>(dt);
    run::<3>(dt);
}

/// Adding a uniform velocity U changes nothing relative to the moving frame;
/// the neighbour list is not rebuilt more often because of it.
#[test]
fn galilean_invariance() {
    let dt = contact_time() / 20.0;
    fn run<const D: usize>(dt: f64) {
        let mut a = random_gas::<D>(0.3, 25.0 * R, dt, 1e-6, 5);
        let mut b = a.clone();
        let mut u = Vect::<D>::zeros();
        u[0] = 4.0;
        for v in b.p.v.iter_mut() {
            *v += u;
        }
        let steps = 2000;
        for _ in 0..steps {
            a.step_once().unwrap();
            b.step_once().unwrap();
        }
        let l = 25.0 * R;
        let t = steps as f64 * dt;
        for ia in 0..a.p.len() {
            let ib = b.p.id.iter().position(|&id| id == a.p.id[ia]).unwrap();
            let mut d = b.p.x[ib] - u * t - a.p.x[ia];
            for k in 0..D {
                d[k] -= l * (d[k] / l).round();
            }
            assert!(
                d.norm() < 1e-6 * R,
                "{D}D: position differs by {:e} m",
                d.norm()
            );
            assert!((b.p.v[ib] - u - a.p.v[ia]).norm() < 1e-9, "{D}D velocity");
        }
        assert!(
            b.nbr.builds <= a.nbr.builds + 2,
            "{D}D: streaming triggered rebuilds: {} vs {}",
            b.nbr.builds,
            a.nbr.builds
        );
    }
    run::<2>(dt);
    run::<3>(dt);
}

/// The same run gives bit-identical results on 1 and 2 threads.
#[test]
fn thread_count_does_not_change_results() {
    let dt = contact_time() / 20.0;
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                let mut w = random_gas::<3>(0.3, 30.0 * R, dt, 1e-6, 6);
                for _ in 0..500 {
                    w.step_once().unwrap();
                }
                let mut v: Vec<(u64, [f64; 3], [f64; 3])> = (0..w.p.len())
                    .map(|i| (w.p.id[i], w.p.x[i].into(), w.p.v[i].into()))
                    .collect();
                v.sort_by_key(|e| e.0);
                v
            })
    };
    let a = run(1);
    let b = run(2);
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.1.map(f64::to_bits), y.1.map(f64::to_bits));
        assert_eq!(x.2.map(f64::to_bits), y.2.map(f64::to_bits));
    }
}

fn channel_cfg<const D: usize>(phi: f64, contact: bool) -> WorldConfig<D> {
    let mut lengths = [0.0; D];
    lengths[0] = 1.0e-3;
    lengths[1] = 4.0e-4;
    if D == 3 {
        lengths[2] = 1.0e-4;
    }
    let mut faces = vec![
        [FaceKind::Inflow, FaceKind::Outflow],
        [FaceKind::Reflecting; 2],
    ];
    if D == 3 {
        faces.push([FaceKind::Periodic; 2]);
    }
    WorldConfig {
        mean_velocity: 1.0,
        inflow_velocity: 1.0,
        volume_fraction: phi,
        seed: 7,
        ..WorldConfig::collisions_only(
            lengths,
            faces,
            R,
            mass(),
            contact_time() / 20.0,
            contact.then_some(ContactLaw::paper(R)),
        )
    }
}

/// The inflow holds ρv within 2 % in steady state, never overlaps, and works
/// beyond the RSA jamming limit (2D ρv = 0.6, 3D ρv = 0.5).
#[test]
fn insertion_holds_volume_fraction_without_overlap() {
    fn run<const D: usize>(phi: f64) {
        let cfg = channel_cfg::<D>(phi, true);
        let vol: f64 = cfg.lengths.iter().product();
        let target = phi * vol / ductmix_core::space::ball_volume(D, R);
        let steps = (2.0 * cfg.lengths[0] / cfg.inflow_velocity / cfg.dt) as usize;
        let mut w = World::<D>::new(cfg).unwrap();
        let mut sum = 0.0;
        let mut samples = 0.0;
        for s in 0..steps {
            w.step_once().unwrap();
            if s > steps / 2 && s % 20 == 0 {
                sum += w.box_count() as f64;
                samples += 1.0;
            }
        }
        let mean = sum / samples;
        assert!(
            (mean / target - 1.0).abs() < 0.02,
            "{D}D ρv = {phi}: {mean} particles vs {target}"
        );
        assert!(
            w.contacts.max_overlap_ratio < 1e-9,
            "{D}D ρv = {phi}: insertion overlapped: {}",
            w.contacts.max_overlap_ratio
        );
    }
    run::<2>(0.3);
    run::<2>(0.6);
    run::<3>(0.2);
    run::<3>(0.5);
}

/// With a size spread the inflow holds ρv too, counted with the mean volume
/// ⟨(r_i/r)^D⟩: a compressed random reservoir (2D ρv = 0.8, beyond the
/// equal disks' disordered limit; 3D ρv = 0.55) and the initial fill that
/// repeats it, which meet without overlap (no contact at the start: the
/// largest overlap after the first step stays at the packing's tolerance);
/// every radius within the spread.
#[test]
fn a_size_spread_fills_and_feeds_the_channel_without_overlap() {
    use ductmix_dem::world::SizeSpread;
    fn run<const D: usize>(phi: f64) {
        let mut cfg = channel_cfg::<D>(phi, true);
        let spread = SizeSpread {
            half_width: 0.2,
            mass_exponent: 3,
        };
        cfg.sizes = Some(spread);
        // The shortest contact: two disks of 0.8 r.
        cfg.dt *= 0.8f64.powf(1.5);
        let vol: f64 = cfg.lengths.iter().product();
        let target =
            phi * vol / (ductmix_core::space::ball_volume(D, R) * spread.mean_volume_factor(D));
        let steps = (1.2 * cfg.lengths[0] / cfg.inflow_velocity / cfg.dt) as usize;
        let mut w = World::<D>::new(cfg).unwrap();
        w.fill_random().unwrap();
        let filled = w.box_count() as f64;
        assert!(
            (filled / target - 1.0).abs() < 0.03,
            "{D}D fill: {filled} vs {target}"
        );
        w.step_once().unwrap();
        assert!(
            w.contacts.max_overlap_ratio < 1e-5,
            "{D}D ρv = {phi}: the packings overlap: {}",
            w.contacts.max_overlap_ratio
        );
        let (mut sum, mut samples) = (0.0, 0.0);
        for s in 0..steps {
            w.step_once().unwrap();
            if s > 5 * steps / 6 && s % 20 == 0 {
                sum += w.box_count() as f64;
                samples += 1.0;
            }
        }
        let mean = sum / samples;
        assert!(
            (mean / target - 1.0).abs() < 0.03,
            "{D}D ρv = {phi}: {mean} particles vs {target}"
        );
        assert!(
            w.p.radius.iter().all(|&r| (0.8 * R..=1.2 * R).contains(&r)),
            "{D}D: a radius outside the spread"
        );
    }
    run::<2>(0.8);
    run::<3>(0.55);
}

/// With turbulence off, particles fly straight and the species do not mix;
/// with collisions off, no neighbour list is ever built.
#[test]
fn effects_that_are_off_do_nothing() {
    let cfg = channel_cfg::<2>(0.2, false);
    let ly = cfg.lengths[1];
    let steps = (1.5 * cfg.lengths[0] / cfg.inflow_velocity / cfg.dt) as usize;
    let mut w = World::<2>::new(cfg).unwrap();
    for _ in 0..steps {
        w.step_once().unwrap();
    }
    assert_eq!(w.nbr.builds, 0);
    assert!(w.nbr.index.is_empty());
    assert!(w.pool.is_none());
    let mut n = 0;
    for i in 0..w.p.len() {
        if w.p.alive[i] && w.p.species[i] != 0 {
            n += 1;
            let lower = w.p.x[i][1] < 0.5 * ly;
            assert_eq!(
                lower,
                w.p.species[i] == 1,
                "a particle changed sides without turbulence"
            );
            assert_eq!(w.p.v[i][1], 0.0);
        }
    }
    assert!(n > 100);
}

/// Unequal particles (a size spread): a head-on collision of radii 0.8 r
/// and 1.2 r conserves momentum with the masses m (r_i/r)³, touches at
/// r_i + r_j, and rebounds with the restitution of the pair's own reduced
/// mass m_eff = m_1 m_2/(m_1 + m_2); against a wall a particle touches at
/// its own radius. In 2D and 3D.
#[test]
fn unequal_particles_collide_with_their_own_masses_and_radii() {
    use ductmix_dem::world::SizeSpread;
    fn run<const D: usize>(gamma: f64) -> (f64, f64, f64) {
        let dt = contact_time() / 2000.0;
        let mut cfg = periodic_cfg::<D>(40.0 * R, dt, 1.0, gamma);
        cfg.sizes = Some(SizeSpread {
            half_width: 0.25,
            mass_exponent: 3,
        });
        let mut w = World::<D>::new(cfg).unwrap();
        let (r1, r2) = (0.8 * R, 1.2 * R);
        let mut x = Vect::<D>::repeat(20.0 * R);
        x[0] = 20.0 * R - r1 - 0.05 * R;
        let mut v = Vect::<D>::zeros();
        v[0] = 0.1;
        w.add_sized_particle(x, v, Some(1), r1).unwrap();
        x[0] = 20.0 * R + r2 + 0.05 * R;
        v[0] = -0.1;
        w.add_sized_particle(x, v, Some(2), r2).unwrap();
        let (m1, m2) = (mass() * 0.8f64.powi(3), mass() * 1.2f64.powi(3));
        // Touching at r1 + r2: no force at a gap of 0.1 r, contact after it.
        w.advance(((0.09 * R / 0.2) / dt) as u64).unwrap();
        assert_eq!(w.potential_energy(), 0.0, "{D}D: touching before r1 + r2");
        let steps = ((3.0 * contact_time() + 0.2 * R / 0.1) / dt) as u64;
        w.advance(steps).unwrap();
        let (a, b) = if w.p.id[0] == 0 { (0, 1) } else { (1, 0) };
        let (va, vb) = (w.p.v[a][0], w.p.v[b][0]);
        let p_before = (m1 - m2) * 0.1;
        let p_after = m1 * va + m2 * vb;
        let e = (vb - va) / 0.2;
        let e_pair = restitution(m1 * m2 / (m1 + m2), 1.0, gamma);
        (((p_after - p_before) / (m2 * 0.1)).abs(), e, e_pair)
    }
    for gamma in [1e-6, 3e-6] {
        for (dp, e, want) in [run::<2>(gamma), run::<3>(gamma)] {
            assert!(dp < 1e-12, "momentum changed by {dp:e} of m_2 v");
            assert!((e - want).abs() < 1e-3, "restitution {e} vs {want}");
            // The equal pair's restitution differs by more than the tolerance.
            let equal = restitution(mass() / 2.0, 1.0, gamma);
            assert!((want - equal).abs() > 5e-3, "{want} vs equal {equal}");
        }
    }
    // A wall: a particle of 1.2 r at 1.1 r from a wall feels it, one of
    // 0.8 r at 1.1 r does not; the large one bounces back.
    fn wall<const D: usize>(radius: f64) -> f64 {
        let dt = contact_time() / 200.0;
        let mut faces = vec![[FaceKind::Periodic; 2]; D];
        faces[1] = [FaceKind::Wall; 2];
        let mut cfg = WorldConfig::collisions_only(
            [40.0 * R; D],
            faces,
            R,
            mass(),
            dt,
            Some(ContactLaw {
                stiffness: 1.0,
                damping: 0.0,
                skin: 0.25 * R,
            }),
        );
        cfg.sizes = Some(SizeSpread {
            half_width: 0.25,
            mass_exponent: 3,
        });
        let mut w = World::<D>::new(cfg).unwrap();
        let mut x = Vect::<D>::repeat(20.0 * R);
        x[1] = 1.1 * R;
        w.add_sized_particle(x, Vect::<D>::zeros(), Some(1), radius)
            .unwrap();
        w.advance(2000).unwrap();
        w.p.v[0][1]
    }
    for radius in [0.8 * R, 1.2 * R] {
        let (v2, v3) = (wall::<2>(radius), wall::<3>(radius));
        for v in [v2, v3] {
            if radius > 1.1 * R {
                assert!(v > 0.0, "r_i = {radius:e}: not pushed off the wall ({v})");
            } else {
                assert_eq!(v, 0.0, "r_i = {radius:e}: pushed at a gap");
            }
        }
    }
    // Out of the spread's bounds: refused.
    let mut cfg = periodic_cfg::<2>(40.0 * R, 1e-7, 1.0, 0.0);
    cfg.sizes = Some(SizeSpread {
        half_width: 0.25,
        mass_exponent: 3,
    });
    let mut w = World::<2>::new(cfg).unwrap();
    let e = w
        .add_sized_particle(Vect::<2>::repeat(2e-4), Vect::<2>::zeros(), None, 1.3 * R)
        .unwrap_err();
    assert!(e.contains("outside the size spread"), "{e}");
}

/// The drag of a particle of radius ρr: Stokes τ_i ∝ r_i², quadratic K ∝
/// 1/r_i, Schiller–Naumann both, against the law built at r_i itself.
#[test]
fn the_drag_follows_each_particles_radius() {
    use ductmix_dem::DragLaw;
    use ductmix_dem::world::SizeSpread;
    fn run<const D: usize>(law: DragLaw, sized: Option<f64>, dt: f64, steps: u64) -> f64 {
        let mut cfg = WorldConfig {
            drag: Some(law),
            mean_velocity: 2.0,
            ..WorldConfig::collisions_only(
                [1.0; D],
                vec![[FaceKind::Periodic; 2]; D],
                R,
                mass(),
                dt,
                None,
            )
        };
        if sized.is_some() {
            cfg.sizes = Some(SizeSpread {
                half_width: 0.3,
                mass_exponent: 3,
            });
        }
        let mut w = World::<D>::new(cfg).unwrap();
        match sized {
            Some(r) => {
                w.add_sized_particle(Vect::<D>::repeat(0.5), Vect::<D>::zeros(), Some(1), r)
                    .unwrap();
            }
            None => {
                w.add_particle(Vect::<D>::repeat(0.5), Vect::<D>::zeros(), Some(1));
            }
        }
        w.advance(steps).unwrap();
        w.p.v[0][0]
    }
    let (nu, rho_f) = (1.64e-5, 1.14);
    for ri in [0.7 * R, 1.3 * R] {
        let laws = [
            (
                DragLaw::stokes(R, RHO, nu, rho_f),
                DragLaw::stokes(ri, RHO, nu, rho_f),
            ),
            (
                DragLaw::quadratic(R, RHO, rho_f, 0.45),
                DragLaw::quadratic(ri, RHO, rho_f, 0.45),
            ),
            (
                DragLaw::schiller_naumann(R, RHO, nu, rho_f),
                DragLaw::schiller_naumann(ri, RHO, nu, rho_f),
            ),
        ];
        for (at_r, at_ri) in laws {
            let tau = at_ri.relaxation_time(2.0);
            let (dt, steps) = (tau / 50.0, 60);
            let sized = run::<2>(at_r, Some(ri), dt, steps);
            let own = run::<2>(at_ri, None, dt, steps);
            let equal = run::<2>(at_r, None, dt, steps);
            assert!(
                (sized / own - 1.0).abs() < 1e-12,
                "{at_r:?} at {ri:e}: {sized} vs {own}"
            );
            assert!(
                (sized / equal - 1.0).abs() > 1e-3,
                "{at_r:?}: the radius changed nothing"
            );
            let sized3 = run::<3>(at_r, Some(ri), dt, steps);
            assert!(
                (sized3 / own - 1.0).abs() < 1e-12,
                "3D {at_r:?}: {sized3} vs {own}"
            );
        }
    }
}

/// A particle released at rest in a uniform stream U relaxes as the analytic
/// solutions say, in 2D and 3D, also with a step far above the relaxation
/// time: Stokes v = U(1 − e^{−t/τ_i}); quadratic Δ = U/(1 + K U t).
#[test]
fn drag_relaxation_in_the_world_matches_analytic() {
    use ductmix_dem::DragLaw;
    fn run<const D: usize>(law: DragLaw, dt: f64, steps: usize) -> f64 {
        let cfg = WorldConfig {
            drag: Some(law),
            mean_velocity: 2.0,
            ..WorldConfig::collisions_only(
                [1.0; D],
                vec![[FaceKind::Periodic; 2]; D],
                R,
                mass(),
                dt,
                None,
            )
        };
        let mut w = World::<D>::new(cfg).unwrap();
        w.add_particle(Vect::<D>::repeat(0.5), Vect::<D>::zeros(), Some(1));
        w.advance(steps as u64).unwrap();
        w.p.v[0][0]
    }
    let stokes = DragLaw::stokes(R, RHO, 1.64e-5, 1.14);
    let DragLaw::Stokes { tau } = stokes else {
        unreachable!()
    };
    let quad = DragLaw::quadratic(R, RHO, 1.14, 0.45);
    let DragLaw::Quadratic { k } = quad else {
        unreachable!()
    };
    for (dt, steps) in [(tau / 50.0, 100), (10.0 * tau, 3)] {
        let t = dt * steps as f64;
        let want = 2.0 * (1.0 - (-t / tau).exp());
        for got in [run::<2>(stokes, dt, steps), run::<3>(stokes, dt, steps)] {
            assert!((got - want).abs() < 1e-12, "Stokes: {got} vs {want}");
        }
        let want = 2.0 - 2.0 / (1.0 + k * 2.0 * t);
        for got in [run::<2>(quad, dt, steps), run::<3>(quad, dt, steps)] {
            assert!((got - want).abs() < 1e-12, "quadratic: {got} vs {want}");
        }
    }
}

/// A box of `lengths` with walls on y and periodic x (and z), a random
/// fill at ρv = `phi` and random velocities (0.05 m/s per component).
fn walled_gas<const D: usize>(lengths: [f64; D], phi: f64, seed: u64) -> World<D> {
    let mut faces = vec![[FaceKind::Periodic; 2], [FaceKind::Wall; 2]];
    if D == 3 {
        faces.push([FaceKind::Periodic; 2]);
    }
    gas(lengths, faces, phi, seed, None, 0.05, 0.0)
}

/// A random fill at ρv = `phi` in a box of `lengths` and `faces`, with the
/// paper's contact law at t_c/20, `gravity` [m/s²], velocities normal with
/// `sigma` [m/s] per component plus `stream` [m/s] along x.
fn gas<const D: usize>(
    lengths: [f64; D],
    faces: Vec<[FaceKind; 2]>,
    phi: f64,
    seed: u64,
    gravity: Option<Vec<f64>>,
    sigma: f64,
    stream: f64,
) -> World<D> {
    let cfg = WorldConfig {
        volume_fraction: phi,
        seed,
        inflow_velocity: 0.0,
        gravity,
        ..WorldConfig::collisions_only(
            lengths,
            faces,
            R,
            mass(),
            contact_time() / 20.0,
            Some(ContactLaw::paper(R)),
        )
    };
    let mut w = World::<D>::new(cfg).unwrap();
    w.fill_random().unwrap();
    let mut rng = ductmix_core::CounterRng::new(seed, ductmix_core::rng::StreamKind::Test, 1);
    for v in w.p.v.iter_mut() {
        for k in 0..D {
            v[k] = sigma * rng.normal();
        }
        v[0] += stream;
    }
    w
}

/// The neighbour list holds exactly the pairs closer than 2r + skin
/// (minimum image), each once as (i, j > i), sorted per particle: checked
/// against all pairs, in boxes whose periodic axes have 1, 3 and many cells
/// (the row ranges of the search, their wrap round a periodic face, and the
/// general stencil at the seams).
#[test]
fn neighbour_list_matches_all_pairs() {
    fn check<const D: usize>(lengths: [f64; D], seed: u64, pairs_per_particle: f64) {
        let mut w = walled_gas::<D>(lengths, 0.3, seed);
        // Move the particles off the fill's positions first.
        w.advance(200).unwrap();
        w.rebuild();
        let rc = 2.0 * R + 0.25 * R;
        let n = w.p.len();
        let periodic: Vec<bool> = (0..D).map(|k| k != 1).collect();
        let mut want = Vec::new();
        for i in 0..n {
            for j in i + 1..n {
                let mut d = w.p.x[i] - w.p.x[j];
                for k in 0..D {
                    if periodic[k] {
                        d[k] -= lengths[k] * (d[k] / lengths[k]).round();
                    }
                }
                if d.norm_squared() < rc * rc {
                    want.push((i as u32, j as u32));
                }
            }
        }
        let mut got = Vec::new();
        for i in 0..n {
            let row = &w.nbr.index[w.nbr.start[i] as usize..w.nbr.start[i + 1] as usize];
            assert!(
                row.windows(2).all(|p| p[0] < p[1]),
                "{D}D: list of {i} not sorted: {row:?}"
            );
            got.extend(row.iter().map(|&j| (i as u32, j)));
        }
        assert!(
            want.len() as f64 >= pairs_per_particle * n as f64,
            "{D}D: the test needs pairs ({} for {n})",
            want.len()
        );
        assert_eq!(got, want, "{D}D {lengths:?}: list differs from all pairs");
    }
    // The pairs each box needs for the check to mean something: a quarter
    // per particle, and in the 14-disk channel (about 2 pairs) a tenth.
    check::<3>([60.0 * R, 40.0 * R, 5.0 * R], 11, 0.25); // 1 cell along z
    check::<3>([60.0 * R, 30.0 * R, 7.0 * R], 12, 0.25); // 3 cells along z
    check::<3>([40.0 * R, 30.0 * R, 30.0 * R], 13, 0.25);
    check::<2>([200.0 * R, 60.0 * R], 14, 0.25);
    check::<2>([30.0 * R, 5.0 * R], 15, 0.1); // walls 5 r apart
}

/// Between builds the list must still hold every pair that touches: the
/// rebuild criterion bounds each particle's displacement relative to the
/// common motion, and a reflection on a side face counts only on its axis.
/// Checked against all pairs after every step of a gas streaming at 2 m/s
/// along the periodic x with a random 0.5 m/s, falling under gravity onto a
/// reflecting floor (the common motion has a component normal to the face,
/// so a particle bouncing up moves against it), with the paper's thin skin.
#[test]
fn the_list_holds_every_touching_pair_between_builds_with_reflecting_faces() {
    fn run<const D: usize>(lengths: [f64; D], seed: u64) {
        let mut faces = vec![[FaceKind::Periodic; 2], [FaceKind::Reflecting; 2]];
        if D == 3 {
            faces.push([FaceKind::Reflecting; 2]);
        }
        let mut g = vec![0.0; D];
        g[1] = -2e4; // [m/s²]: 0.5 m/s of fall per ~64 steps
        let mut w = gas(lengths, faces, 0.3, seed, Some(g), 0.5, 2.0);
        let n = w.p.len();
        let b0 = w.nbr.builds;
        let mut touching = 0usize;
        for step in 0..1500 {
            w.step_once().unwrap();
            let mut listed = std::collections::HashSet::new();
            for i in 0..n {
                for &j in &w.nbr.index[w.nbr.start[i] as usize..w.nbr.start[i + 1] as usize] {
                    listed.insert((i as u32, j));
                }
            }
            for i in 0..n {
                for j in i + 1..n {
                    let mut d = w.p.x[i] - w.p.x[j];
                    d[0] -= lengths[0] * (d[0] / lengths[0]).round();
                    if d.norm_squared() < 4.0 * R * R {
                        touching += 1;
                        assert!(
                            listed.contains(&(i as u32, j as u32)),
                            "{D}D step {step}: touching pair ({i}, {j}) at {:.3} r is not in the list",
                            d.norm() / R
                        );
                    }
                }
            }
        }
        let builds = w.nbr.builds - b0;
        // The check means something: pairs touched, and the list was used
        // across many steps between builds.
        assert!(touching > 100, "{D}D: only {touching} touching pairs");
        assert!(builds > 5 && builds < 500, "{D}D: {builds} builds");
    }
    run::<2>([60.0 * R, 20.0 * R], 21);
    run::<3>([30.0 * R, 12.0 * R, 12.0 * R], 22);
}

/// `advance(n)` (forces and drift fused into one sweep over the blocks)
/// gives bit for bit the state of n calls of `step_once` (separate passes),
/// and the same at 1, 2 and 3 threads, with contacts across the threads'
/// shares and the periodic seam (dense enough for many contacts, large
/// enough for several blocks per share).
#[test]
fn fused_sweep_matches_separate_passes_at_any_thread_count() {
    fn state<const D: usize>(w: &World<D>) -> Vec<(u64, Vec<u64>)> {
        let mut v: Vec<(u64, Vec<u64>)> = (0..w.p.len())
            .map(|i| {
                let bits = w.p.x[i]
                    .iter()
                    .chain(w.p.v[i].iter())
                    .map(|c| c.to_bits())
                    .collect();
                (w.p.id[i], bits)
            })
            .collect();
        v.sort();
        v
    }
    fn run<const D: usize>(
        lengths: [f64; D],
        threads: usize,
        fused: bool,
    ) -> (Vec<(u64, Vec<u64>)>, f64, u64) {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                let mut w = walled_gas::<D>(lengths, 0.35, 21);
                if fused {
                    w.advance(400).unwrap();
                } else {
                    for _ in 0..400 {
                        w.step_once().unwrap();
                    }
                }
                (state(&w), w.contacts_per_particle(), w.nbr.builds)
            })
    }
    fn check<const D: usize>(lengths: [f64; D]) {
        let (reference, contacts, builds) = run::<D>(lengths, 1, false);
        assert!(
            reference.len() > 4 * 512,
            "{D}D: {} particles, want several blocks",
            reference.len()
        );
        assert!(
            contacts > 0.02,
            "{D}D: the test needs contacts ({contacts})"
        );
        assert!(builds > 2, "{D}D: the test needs rebuilds ({builds})");
        for (threads, fused) in [(1, true), (2, true), (3, true), (2, false)] {
            let (s, _, _) = run::<D>(lengths, threads, fused);
            assert!(
                s == reference,
                "{D}D: {threads} threads, fused {fused}: state differs"
            );
        }
    }
    check::<3>([60.0 * R, 40.0 * R, 12.0 * R]);
    check::<2>([600.0 * R, 40.0 * R]);
}

/// A head-on pair too fast for the soft contact (relative 8 m/s: δ_max =
/// v √(m_eff/k) = 2 r, while each step closes only 0.32 r, so the rebuild's
/// approach check lets it through) is stopped inside the fused sweep with
/// the pair and the overlap, and the world it leaves is the consistent end
/// of the step that found it (every block drifted, the clock advanced).
#[test]
fn interpenetration_stops_the_fused_sweep_with_the_pair() {
    fn run<const D: usize>() {
        let cfg = periodic_cfg::<D>(40.0 * R, 4e-7, 1.0, 0.0);
        let mut w = World::<D>::new(cfg).unwrap();
        let mut xa = Vect::<D>::repeat(20.0 * R);
        let mut xb = xa;
        xa[0] -= 2.5 * R;
        xb[0] += 2.5 * R;
        let mut v = Vect::<D>::zeros();
        v[0] = 4.0;
        let a = w.add_particle(xa, v, Some(1));
        let b = w.add_particle(xb, -v, Some(2));
        let (ida, idb) = (w.p.id[a], w.p.id[b]);
        let e = w.advance(100).expect_err("the pair must be stopped");
        assert!(
            e.entity.contains(&ida.to_string()) && e.entity.contains(&idb.to_string()),
            "{D}D: {}",
            e.entity
        );
        assert!(e.quantity.contains("overlap δ/r"), "{D}D: {}", e.quantity);
        assert_eq!(
            w.step,
            e.step + 1,
            "{D}D: the step that found it is complete"
        );
        assert!(w.p.x.iter().all(|x| x.iter().all(|c| c.is_finite())));
        // Stopped within the contact: approach from 0.5 r apart at 8 m/s.
        assert!(e.step < 20, "{D}D: stopped at step {}", e.step);
    }
    run::<2>();
    run::<3>();
}

/// The collision rate of an elastic gas of soft disks and spheres against
/// Enskog's hard-particle value ω = 2 n σ χ √(π T/m) (2D) and
/// 4 n σ² χ √(π T/m) (3D), σ = 2r, T/m the velocity variance per component,
/// χ the contact value of the pair correlation (Henderson's
/// (1 − 7φ/16)/(1 − φ)² for disks, Carnahan–Starling's (1 − φ/2)/(1 − φ)³
/// for spheres). The onsets are counted where the force pass finds a pair
/// in contact that was apart one step before. At φ = 0.1 Enskog's rate is
/// within a few per cent of hard-particle molecular dynamics; about 10⁴
/// collisions make a statistical error near 1 %; the largest overlap stays
/// below 0.1 r, so the disks are nearly hard. Second, every linear spring-dashpot
/// collision without damping lasts half a period of the normal spring, t_c
/// for a head-on one, so the mean number of contacts per particle is the
/// rate times about t_c.
#[test]
fn collision_rate_of_an_elastic_gas_matches_enskog() {
    fn run<const D: usize>(l: f64, warm: usize, measured: usize) -> (f64, f64, f64, f64) {
        let dt = contact_time() / 20.0;
        let mut w = random_gas::<D>(0.1, l, dt, 0.0, 11);
        for _ in 0..warm {
            w.step_once().unwrap();
        }
        let n = w.p.len() as f64;
        let t_over_m = |w: &World<D>| 2.0 * w.kinetic_energy() / (n * D as f64 * mass());
        let (o0, t0, c0, p0) = (
            w.contacts.onsets,
            w.time,
            w.contacts.contact_sum,
            w.contacts.particle_sum,
        );
        let tm0 = t_over_m(&w);
        for _ in 0..measured {
            w.step_once().unwrap();
        }
        let tm = 0.5 * (tm0 + t_over_m(&w));
        let count = w.contacts.onsets.count - o0.count;
        let rate = 2.0 * count / (n * (w.time - t0));
        let phi = 0.1;
        let volume = if D == 2 {
            std::f64::consts::PI * R * R
        } else {
            4.0 / 3.0 * std::f64::consts::PI * R * R * R
        };
        let nd = phi / volume;
        let sigma = 2.0 * R;
        let enskog = if D == 2 {
            let chi = (1.0 - 7.0 * phi / 16.0) / (1.0 - phi).powi(2);
            2.0 * nd * sigma * chi * (std::f64::consts::PI * tm).sqrt()
        } else {
            let chi = (1.0 - phi / 2.0) / (1.0 - phi).powi(3);
            4.0 * nd * sigma * sigma * chi * (std::f64::consts::PI * tm).sqrt()
        };
        let contacts = 2.0 * (w.contacts.contact_sum - c0) / (w.contacts.particle_sum - p0);
        assert!(
            w.contacts.max_overlap_ratio < 0.1,
            "{}",
            w.contacts.max_overlap_ratio
        );
        (count, rate, enskog, contacts / (rate * contact_time()))
    }
    for (d, (count, rate, enskog, duration)) in [
        (2, run::<2>(300.0 * R, 3000, 15000)),
        (3, run::<3>(60.0 * R, 1000, 4000)),
    ] {
        eprintln!(
            "{d}D: {count} collisions, rate {rate:.1} 1/s, Enskog {enskog:.1}, duration/t_c {duration:.4}"
        );
        assert!(count > 8000.0, "{d}D: {count} collisions");
        assert!(
            (rate / enskog - 1.0).abs() < 0.05,
            "{d}D: rate {rate} against Enskog's {enskog}"
        );
        assert!(
            (duration - 1.0).abs() < 0.05,
            "{d}D: mean contact duration {duration} t_c"
        );
    }
}
