//! `ductmix bench [tracers|dem|all] [--smoke]`: throughputs and ratios.
//! Figures are medians of `--repeat` timed runs; the machine should be idle.

use crate::common::CliError;
use clap::Args;
use ductmix_core::rng::{CounterRng, StreamKind};
use ductmix_core::space::Vect;
use ductmix_dem::world::{ContactLaw, FaceKind, World, WorldConfig};
use ductmix_turbulence::{Integrator, ModelParams, TracerPool};
use std::time::Instant;

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// tracers, dem or all
    #[arg(default_value = "all")]
    pub what: String,
    /// Tiny sizes: checks that the benchmark works, not how fast.
    #[arg(long)]
    pub smoke: bool,
    /// Timed repetitions (the median is printed).
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn in_pool<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool")
        .install(f)
}

pub fn bench(a: BenchArgs) -> Result<(), CliError> {
    let rep = a.repeat.max(1);
    match a.what.as_str() {
        "tracers" => bench_tracers(a.smoke, rep),
        "dem" => bench_dem(a.smoke, rep),
        "all" => {
            bench_tracers(a.smoke, rep)?;
            bench_dem(a.smoke, rep)
        }
        other => Err(CliError::Input(format!(
            "invalid value for `bench` = {other}: expected tracers, dem or all"
        ))),
    }
}

fn tracer_rate<const D: usize>(n: usize, steps: usize, threads: usize, rep: usize) -> f64 {
    let flow = ductmix_core::FlowParameters::from_r_lambda(
        1000.0,
        1.64e-5,
        Default::default(),
        Default::default(),
    );
    let m = ModelParams::from_flow(&flow);
    let rates: Vec<f64> = (0..rep)
        .map(|r| {
            in_pool(threads, || {
                let mut pool =
                    TracerPool::<D>::new(m, Integrator::Exact, 0.2 * m.t_eta_mean(), n, r as u64);
                let t = Instant::now();
                for _ in 0..steps {
                    pool.advance().expect("exact integrator");
                }
                (n * steps) as f64 / t.elapsed().as_secs_f64()
            })
        })
        .collect();
    median(rates)
}

/// Time to draw the normals of one tracer step (1 + 2D) with the same
/// generator, single thread [s per tracer-step].
fn normals_time(d: usize, n: usize, steps: usize, rep: usize) -> f64 {
    let times: Vec<f64> = (0..rep)
        .map(|r| {
            let mut rngs: Vec<CounterRng> = (0..n)
                .map(|i| CounterRng::new(r as u64, StreamKind::Tracer, i as u64))
                .collect();
            let mut buf = [0.0; 8];
            let mut sink = 0.0;
            let t = Instant::now();
            for _ in 0..steps {
                for g in rngs.iter_mut() {
                    g.fill_normals(&mut buf[..1 + 2 * d]);
                    sink += buf[0];
                }
            }
            let e = t.elapsed().as_secs_f64();
            std::hint::black_box(sink);
            e / (n * steps) as f64
        })
        .collect();
    median(times)
}

fn bench_tracers(smoke: bool, rep: usize) -> Result<(), CliError> {
    let (n, steps) = if smoke { (10_000, 5) } else { (200_000, 40) };
    println!(
        "tracers (exact integrator, Rλ = 1000, h = 0.2 t_η; {n} tracers × {steps} steps; median of {rep})"
    );
    println!(
        "{:>4} {:>16} {:>16} {:>12} {:>22}",
        "dim", "1 thread [/s]", "2 threads [/s]", "2t/1t", "step / own normals (1t)"
    );
    for d in [2usize, 3] {
        let (r1, r2) = if d == 2 {
            (
                tracer_rate::<2>(n, steps, 1, rep),
                tracer_rate::<2>(n, steps, 2, rep),
            )
        } else {
            (
                tracer_rate::<3>(n, steps, 1, rep),
                tracer_rate::<3>(n, steps, 2, rep),
            )
        };
        let tn = normals_time(d, n, steps, rep);
        println!(
            "{:>4} {:>16.4e} {:>16.4e} {:>12.2} {:>22.2}",
            d,
            r1,
            r2,
            r2 / r1,
            (1.0 / r1) / tn
        );
    }
    Ok(())
}

/// The peers' reference workloads (bench/peers/README.md), collision only.
struct Workload {
    tag: &'static str,
    dim: usize,
    lengths: [f64; 3],
    u: f64,
    steps: usize,
    /// LAMMPS particle-steps/s on 1 and 2 ranks (peers README, idle machine).
    lammps: (f64, f64),
}

const WORKLOADS: [Workload; 4] = [
    Workload {
        tag: "2d-phi0.2-U0.01",
        dim: 2,
        lengths: [0.025, 0.002, 0.0],
        u: 0.01,
        steps: 10_000,
        lammps: (4.3e7, 9.3e7),
    },
    Workload {
        tag: "2d-phi0.2-U4",
        dim: 2,
        lengths: [0.025, 0.002, 0.0],
        u: 4.0,
        steps: 10_000,
        lammps: (2.5e7, 4.95e7),
    },
    Workload {
        tag: "3d-phi0.2-U0.01",
        dim: 3,
        lengths: [0.01, 0.001, 0.0003],
        u: 0.01,
        steps: 2_000,
        lammps: (3.25e7, 6.25e7),
    },
    Workload {
        tag: "3d-phi0.2-U4",
        dim: 3,
        lengths: [0.01, 0.001, 0.0003],
        u: 4.0,
        steps: 2_000,
        lammps: (9.1e6, 1.7e7),
    },
];

fn workload_world<const D: usize>(w: &Workload, scale: f64) -> World<D> {
    let r = 1e-5;
    let mut lengths = [0.0; D];
    for k in 0..D {
        lengths[k] = w.lengths[k];
    }
    lengths[0] *= scale;
    let mut faces = vec![[FaceKind::Periodic; 2], [FaceKind::Wall; 2]];
    if D == 3 {
        faces.push([FaceKind::Periodic; 2]);
    }
    let cfg = WorldConfig {
        inflow_velocity: w.u,
        volume_fraction: 0.2,
        seed: 12345,
        ..WorldConfig::collisions_only(
            lengths,
            faces,
            r,
            4.0 / 3.0 * std::f64::consts::PI * r * r * r * 3000.0,
            4e-7,
            Some(ContactLaw::paper(r)),
        )
    };
    let mut world = World::<D>::new(cfg).expect("world");
    world.fill_random().expect("fill");
    let mut rng = CounterRng::new(12345, StreamKind::Test, 1);
    for v in world.p.v.iter_mut() {
        let mut nv = Vect::<D>::zeros();
        for k in 0..D {
            nv[k] = 0.01 * rng.normal();
        }
        nv[0] += w.u;
        *v = nv;
    }
    world
}

fn dem_rate<const D: usize>(
    w: &Workload,
    scale: f64,
    steps: usize,
    threads: usize,
    rep: usize,
) -> (f64, usize, f64) {
    let mut n = 0;
    let mut builds = 0.0;
    let rates: Vec<f64> = (0..rep)
        .map(|_| {
            in_pool(threads, || {
                let mut world = workload_world::<D>(w, scale);
                world.step_once().expect("step");
                let b0 = world.nbr.builds;
                n = world.p.len();
                let t = Instant::now();
                world.advance(steps as u64).expect("step");
                builds = (world.nbr.builds - b0) as f64;
                (n * steps) as f64 / t.elapsed().as_secs_f64()
            })
        })
        .collect();
    (median(rates), n, builds)
}

fn bench_dem(smoke: bool, rep: usize) -> Result<(), CliError> {
    println!(
        "dem (collision only, Hooke k = 1 N/m, γ0 = 1e-6 kg/s, dt = 4e-7 s, periodic x (z), walls y; median of {rep})"
    );
    println!(
        "{:>16} {:>9} {:>7} {:>14} {:>14} {:>9} {:>9} {:>8}",
        "case",
        "particles",
        "steps",
        "1 thread [/s]",
        "2 threads [/s]",
        "vs LMP 1",
        "vs LMP 2",
        "rebuilds"
    );
    for w in &WORKLOADS {
        let (scale, steps) = if smoke {
            (0.05, 50)
        } else {
            (1.0, w.steps / 5)
        };
        let ((r1, n, b), (r2, _, _)) = if w.dim == 2 {
            (
                dem_rate::<2>(w, scale, steps, 1, rep),
                dem_rate::<2>(w, scale, steps, 2, rep),
            )
        } else {
            (
                dem_rate::<3>(w, scale, steps, 1, rep),
                dem_rate::<3>(w, scale, steps, 2, rep),
            )
        };
        println!(
            "{:>16} {:>9} {:>7} {:>14.4e} {:>14.4e} {:>9.2} {:>9.2} {:>8}",
            w.tag,
            n,
            steps,
            r1,
            r2,
            r1 / w.lammps.0,
            r2 / w.lammps.1,
            b
        );
    }
    println!(
        "(LAMMPS figures: bench/peers/README.md, measured on an idle machine of this kind; ratios are only meaningful side by side on an idle machine)"
    );
    Ok(())
}
