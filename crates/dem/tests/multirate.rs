//! Multi-rate stepping against the fixed step (docs/MODEL.md §1.1): the same
//! collisions and post-collision velocities without drag, the derived
//! position bound with drag, bit-for-bit equality at H = dt, thread
//! independence, and the missed-contact check firing on a bound made too
//! weak on purpose.

use ductmix_core::params::restitution;
use ductmix_core::space::Vect;
use ductmix_dem::DragLaw;
use ductmix_dem::world::{ContactLaw, FaceKind, MultiRate, World, WorldConfig};

const R: f64 = 1e-5;
const RHO: f64 = 3000.0;

fn mass() -> f64 {
    4.0 / 3.0 * std::f64::consts::PI * R * R * R * RHO
}

fn contact_time() -> f64 {
    std::f64::consts::PI * (mass() / 2.0).sqrt()
}

fn law() -> ContactLaw {
    ContactLaw {
        stiffness: 1.0,
        damping: 1e-6,
        skin: R,
    }
}

/// A box periodic along x and reflecting across, the paper's contact law.
fn cfg<const D: usize>(l: f64, multirate: Option<MultiRate>) -> WorldConfig<D> {
    let mut faces = vec![[FaceKind::Reflecting; 2]; D];
    faces[0] = [FaceKind::Periodic; 2];
    let mut c =
        WorldConfig::collisions_only([l; D], faces, R, mass(), contact_time() / 20.0, Some(law()));
    c.multirate = multirate;
    c
}

/// A deterministic pseudo-random sequence in [0, 1) (64-bit LCG).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A dilute gas on a jittered lattice (spacing 6r) with a common stream
/// along x and random relative velocities of `spread` [m/s].
fn gas<const D: usize>(
    multirate: Option<MultiRate>,
    cells: usize,
    spread: f64,
    seed: u64,
) -> World<D> {
    let a = 6.0 * R;
    let l = cells as f64 * a;
    let mut w = World::<D>::new(cfg::<D>(l, multirate)).unwrap();
    let mut rng = Lcg(seed);
    let total = cells.pow(D as u32);
    for c in 0..total {
        let mut x = Vect::<D>::zeros();
        let mut rem = c;
        for k in 0..D {
            x[k] = ((rem % cells) as f64 + 0.5) * a + (rng.next() - 0.5) * 1.5 * R;
            rem /= cells;
        }
        let mut v = Vect::<D>::zeros();
        v[0] = 0.05;
        for k in 0..D {
            v[k] += spread * (rng.next() - 0.5);
        }
        w.add_particle(x, v, Some(1 + (c % 2) as u8));
    }
    w
}

/// Velocities in id order.
fn by_id<const D: usize>(w: &World<D>) -> Vec<(u64, Vect<D>, Vect<D>)> {
    let mut out: Vec<_> = (0..w.p.len())
        .map(|i| (w.p.id[i], w.p.x[i], w.p.v[i]))
        .collect();
    out.sort_by_key(|e| e.0);
    out
}

/// Without drag and turbulence every particle moves on a straight line
/// between collisions, so the multi-rate scheme must reproduce the fixed
/// step: the same number of contact evaluations (a contact entered one step
/// early or late changes it) and the same velocities to round-off, with the
/// free flight taken in macro steps most of the time.
fn same_collisions<const D: usize>(steps: u64, spread: f64) {
    let mut fixed = gas::<D>(None, 8, spread, 7);
    let mut multi = gas::<D>(Some(MultiRate::default()), 8, spread, 7);
    fixed.advance(steps).unwrap();
    multi.advance(steps).unwrap();
    assert!(
        fixed.contacts.contact_sum > 50.0,
        "the gas must collide: {}",
        fixed.contacts.contact_sum
    );
    assert_eq!(
        fixed.contacts.contact_sum, multi.contacts.contact_sum,
        "{D}D: contact evaluations differ (a contact entered at another step)"
    );
    let st = &multi.multirate;
    assert!(
        st.macro_steps > 0 && st.fine_fraction() < 0.5,
        "{D}D: macro steps {} fine fraction {}",
        st.macro_steps,
        st.fine_fraction()
    );
    let (a, b) = (by_id(&fixed), by_id(&multi));
    let vmax = a.iter().map(|e| e.2.norm()).fold(0.0, f64::max);
    for (ea, eb) in a.iter().zip(&b) {
        assert_eq!(ea.0, eb.0);
        let dv = (ea.2 - eb.2).norm();
        // Round-off (1e-16 of x) grows through each collision by about
        // v_n dt / δ: 1e-8 of the largest speed after a few collisions.
        assert!(
            dv <= 1e-8 * vmax,
            "{D}D particle {}: velocity differs by {dv:e} m/s",
            ea.0
        );
        let mut dx = ea.1 - eb.1;
        // The periodic axis: the minimum image.
        let l = fixed.cfg.lengths[0];
        dx[0] -= l * (dx[0] / l).round();
        assert!(
            dx.norm() <= 1e-7 * R,
            "{D}D particle {}: position differs by {:e} m",
            ea.0,
            dx.norm()
        );
    }
}

#[test]
fn same_collisions_as_the_fixed_step_2d() {
    same_collisions::<2>(4000, 0.4);
}

#[test]
fn same_collisions_as_the_fixed_step_3d() {
    same_collisions::<3>(8000, 0.1);
}

/// H = dt (max_ratio 1) is the fixed step bit for bit.
#[test]
fn ratio_one_is_the_fixed_step_bit_for_bit() {
    let one = MultiRate {
        max_ratio: 1,
        ..MultiRate::default()
    };
    let mut fixed = gas::<2>(None, 8, 0.4, 3);
    let mut multi = gas::<2>(Some(one), 8, 0.4, 3);
    fixed.advance(1500).unwrap();
    multi.advance(1500).unwrap();
    assert_eq!(by_id(&fixed), by_id(&multi));
    assert_eq!(fixed.contacts.contact_sum, multi.contacts.contact_sum);
}

/// The same run on one and on two threads gives the same bits.
#[test]
fn multirate_is_thread_independent() {
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut w = gas::<3>(Some(MultiRate::default()), 7, 0.4, 11);
            w.advance(3000).unwrap();
            (by_id(&w), w.contacts.contact_sum, w.multirate.macro_steps)
        })
    };
    assert_eq!(run(1), run(2));
}

/// A head-on collision resolved inside a group keeps the fixed step's
/// restitution (and the analytic one of the linear spring-dashpot).
#[test]
fn binary_collision_keeps_the_restitution() {
    let e = |multirate: Option<MultiRate>| {
        let mut w = World::<2>::new(cfg::<2>(60.0 * R, multirate)).unwrap();
        w.add_particle(
            Vect::<2>::new(20.0 * R, 30.0 * R),
            Vect::<2>::new(0.05, 0.0),
            Some(1),
        );
        w.add_particle(
            Vect::<2>::new(40.0 * R, 30.0 * R),
            Vect::<2>::new(-0.05, 0.0),
            Some(2),
        );
        w.advance(8_000).unwrap();
        let (a, b) = if w.p.id[0] == 0 { (0, 1) } else { (1, 0) };
        ((w.p.v[b][0] - w.p.v[a][0]) / 0.1, w.multirate.macro_steps)
    };
    let (ef, _) = e(None);
    let (em, macros) = e(Some(MultiRate::default()));
    assert!(macros > 0);
    assert!(
        (ef - em).abs() < 1e-9 * ef.abs(),
        "fixed {ef} against multi-rate {em}"
    );
    let analytic = restitution(mass() / 2.0, 1.0, 1e-6);
    assert!(
        (em - analytic).abs() < 0.02,
        "{em} against the analytic {analytic}"
    );
}

/// With drag and gravity on, a free particle's macro step leaves the fixed
/// step's path by at most ½ H (H + dt) A, A = s/τ(s) + |g| at the slip
/// bound s = |u − v| + |g| H (the bound the scheme's classification uses).
#[test]
fn free_flight_with_drag_stays_within_the_bound() {
    let k = 800u64;
    let g = [0.0, -9.81];
    let law = DragLaw::stokes(R, RHO, 1.64e-5, 1.14);
    let law_ = self::law;
    let setup = |multirate: Option<MultiRate>| {
        let mut c = cfg::<2>(2000.0 * R, multirate);
        // A wide skin, so that the list does not bound H here.
        c.contact = Some(ContactLaw {
            skin: 100.0 * R,
            ..law_()
        });
        c.drag = Some(law);
        c.mean_velocity = 0.3;
        c.gravity = Some(g.to_vec());
        let mut w = World::<2>::new(c).unwrap();
        let mut rng = Lcg(5);
        for i in 0..20 {
            let x = Vect::<2>::new((100.0 + 90.0 * i as f64) * R, 1000.0 * R);
            let v = Vect::<2>::new(0.5 * rng.next(), 0.4 * (rng.next() - 0.5));
            w.add_particle(x, v, Some(1));
        }
        w
    };
    let mr = MultiRate {
        max_ratio: k,
        drag_fraction: 1.0,
        ..MultiRate::default()
    };
    let mut fixed = setup(None);
    let mut multi = setup(Some(mr));
    let start = by_id(&fixed);
    fixed.advance(k).unwrap();
    multi.advance(k).unwrap();
    assert_eq!(multi.multirate.macro_steps, 1, "one macro step of {k} dt");
    let dt = fixed.cfg.dt;
    let h = k as f64 * dt;
    let DragLaw::Stokes { tau } = law else {
        unreachable!()
    };
    let gn = 9.81;
    let mut worst: f64 = 0.0;
    for ((s, a), b) in start.iter().zip(by_id(&fixed)).zip(by_id(&multi)) {
        let slip = (Vect::<2>::new(0.3, 0.0) - s.2).norm() + gn * h;
        let bound = 0.5 * h * (h + dt) * (slip / tau + gn);
        let dx = (a.1 - b.1).norm();
        assert!(
            dx <= bound,
            "particle {}: {dx:e} m off the fixed path, bound {bound:e} m",
            s.0
        );
        worst = worst.max(dx / bound);
    }
    // The bound is not vacuous: the free flight does leave the fixed path.
    assert!(worst > 1e-3, "largest ratio to the bound {worst}");
}

/// A bound that ignores the relative velocity (a test-only switch) lets an
/// approaching pair through a macro step; the check finds the overlap at the
/// macro-step boundary and stops the run naming the pair. With the real
/// bound the same pair collides inside a group.
#[test]
fn missed_contact_check_fires_on_a_weak_bound() {
    let setup = |weak: bool| {
        let mr = MultiRate {
            weak_bound: weak,
            ..MultiRate::default()
        };
        let mut w = World::<2>::new(cfg::<2>(400.0 * R, Some(mr))).unwrap();
        // Gap 0.3 r, closing at 0.1 m/s: touching after 3e-5 s ≈ 76 dt.
        w.add_particle(
            Vect::<2>::new(100.0 * R, 200.0 * R),
            Vect::<2>::new(0.05, 0.0),
            Some(1),
        );
        w.add_particle(
            Vect::<2>::new(102.3 * R, 200.0 * R),
            Vect::<2>::new(-0.05, 0.0),
            Some(2),
        );
        w
    };
    let mut weak = setup(true);
    let err = weak
        .advance(1000)
        .expect_err("the weak bound must be caught");
    let text = err.to_string();
    assert!(
        text.contains("particles 0 and 1") && text.contains("multi-rate"),
        "{text}"
    );
    let mut sound = setup(false);
    sound
        .advance(1000)
        .expect("the real bound resolves the collision");
    assert!(sound.contacts.contact_sum > 10.0);
    assert!(
        sound.p.v[0][0] * sound.p.v[1][0] < 0.0 || sound.p.v[0][0] < 0.0 || sound.p.v[1][0] > 0.0
    );
}

/// A row of touching disks struck at one end (a Newton's cradle) is a group
/// larger than `SMALL_GROUP`, whose members get the local reach: the far
/// end's partners are at rest, so the pulse that reaches it leaves that
/// reach, and the step must be redone with the whole group's energy bound.
/// The collisions and every velocity are then still the fixed step's.
#[test]
fn a_pulse_through_a_chain_is_redone_and_stays_exact() {
    let run = |multirate: Option<MultiRate>| {
        let l = 200.0 * R;
        let mut w = World::<2>::new(cfg::<2>(l, multirate)).unwrap();
        let y = 100.0 * R;
        // The projectile, 0.2 r from the first disk.
        w.add_particle(
            Vect::<2>::new(20.0 * R, y),
            Vect::<2>::new(0.05, 0.0),
            Some(1),
        );
        // Twelve disks at rest, touching (centres 2r apart).
        for c in 0..12 {
            w.add_particle(
                Vect::<2>::new(22.2 * R + 2.0 * R * c as f64, y),
                Vect::<2>::zeros(),
                Some(2),
            );
        }
        // Free particles elsewhere, so that the macro steps carry them.
        for row in [30.0, 60.0, 140.0] {
            for c in 0..20 {
                w.add_particle(
                    Vect::<2>::new(10.0 * R * c as f64 + 5.0 * R, row * R),
                    Vect::<2>::new(0.01, 0.0),
                    Some(1),
                );
            }
        }
        w.advance(6_000).unwrap();
        w
    };
    let fixed = run(None);
    let multi = run(Some(MultiRate::default()));
    let st = &multi.multirate;
    assert!(st.macro_steps > 0, "no macro step");
    assert!(
        st.redone > 0,
        "the pulse never left the local reach: {st:?}"
    );
    assert_eq!(fixed.contacts.contact_sum, multi.contacts.contact_sum);
    let (a, b) = (by_id(&fixed), by_id(&multi));
    // The pulse went through: the far disk moves.
    assert!(a[12].2[0] > 0.01, "far disk {:?}", a[12].2);
    for (ea, eb) in a.iter().zip(&b) {
        let dv = (ea.2 - eb.2).norm();
        assert!(
            dv <= 1e-8 * 0.05,
            "particle {}: velocity differs by {dv:e} m/s",
            ea.0
        );
    }
}
