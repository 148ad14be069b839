//! The benchmarks behind `ductmix bench`: throughputs and ratios (tracers
//! against the bare random numbers, the DEM against LAMMPS, all effects
//! against collisions only, the PDE's cost model, the flow solver, memory per
//! particle). Figures are medians of `repeat` timed runs (or the best, with
//! `best`); they are printed as tables, which is what a benchmark is for.

use ductmix_core::rng::{CounterRng, StreamKind};
use ductmix_core::space::Vect;
use ductmix_dem::lammps::load_data;
use ductmix_dem::lammps::{self, DataFile};
use ductmix_dem::world::{ContactLaw, FaceKind, World, WorldConfig};
mod busy;
pub mod mpi;
mod multirate;
pub mod openfoam;
pub mod start;

use ductmix_study::StudyError as CliError;
use ductmix_turbulence::{Integrator, ModelParams, TracerPool};
use std::time::Instant;

/// What to benchmark.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BenchTarget {
    Tracers,
    Dem,
    Effects,
    Pde,
    Flow,
    Memory,
    /// Multi-rate stepping against the fixed step.
    Multirate,
    /// Whole runs alone and two at once, one and two threads each.
    Busy,
    /// Every benchmark, then one summary table.
    All,
}

/// The settings of a benchmark run.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    pub what: BenchTarget,
    /// Tiny sizes: checks that the benchmark works, not how fast.
    pub smoke: bool,
    /// Timed repetitions (the median is printed).
    pub repeat: usize,
    /// A LAMMPS log summary measured in the same sitting (lines `lmp CASE
    /// ranks=N ... particle_steps_per_s=R`), for the ratios (default: the
    /// recorded figures, `crates/bench/peers/lammps/README.md`).
    pub lammps: Option<std::path::PathBuf>,
    /// Run LAMMPS itself alternately with ductmix, this many rounds per case
    /// and thread count, and compare the best round of each: on a shared
    /// machine interference only ever slows a run down, and alternating
    /// exposes both codes to the same conditions.
    pub lammps_rounds: Option<usize>,
    /// Only this DEM workload (its tag, e.g. `3d-phi0.2-U0.01`).
    pub case: Option<String>,
    /// Only this thread count of the DEM table (profiling one column).
    pub threads: Option<usize>,
    /// The best of the repeats instead of the median (comparing two builds
    /// on a noisy machine: interference only ever slows a run down).
    pub best: bool,
    /// Print the time per particle-step of each phase of the DEM step.
    pub profile: bool,
    /// Write the OpenFOAM case the flow benchmark compares with into this
    /// folder (with `run.sh`) instead of benchmarking.
    pub openfoam_case: Option<std::path::PathBuf>,
    /// `bench flow`: run OpenFOAM on the same case this many times,
    /// alternately with ductmix (`openfoam::side_by_side`).
    pub openfoam_rounds: Option<usize>,
    /// Another build of ductmix, alternated with this one (`bench busy`).
    pub binary: Option<std::path::PathBuf>,
}

/// One row per component for the closing table of `bench all`:
/// (component, throughput, ratio, what the ratio compares).
static SUMMARY: std::sync::Mutex<Vec<[String; 4]>> = std::sync::Mutex::new(Vec::new());

fn summary_row(component: &str, throughput: String, ratio: String, meaning: &str) {
    if let Ok(mut v) = SUMMARY.lock() {
        v.push([component.into(), throughput, ratio, meaning.into()]);
    }
}

pub(crate) fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

pub(crate) fn in_pool<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool")
        .install(f)
}

/// Run the benchmarks `a.what` and print their tables.
pub fn bench(a: &BenchOptions) -> Result<(), CliError> {
    let a = a.clone();
    if let Some(dir) = &a.openfoam_case {
        let case = openfoam::DuctCase::default();
        openfoam::write_case(dir, &case)?;
        println!(
            "OpenFOAM case (Launder–Sharma k-ε, U_b = {} m/s, {} × {} cells, first cell {:e} m) in {}; run it with {}/run.sh",
            case.bulk_velocity,
            case.cells_y,
            case.cells_z,
            case.first_cell,
            dir.display(),
            dir.display()
        );
        return Ok(());
    }
    let rep = a.repeat.max(1);
    match a.what {
        BenchTarget::Tracers => bench_tracers(a.smoke, rep),
        BenchTarget::Dem => bench_dem(&a),
        BenchTarget::Memory => bench_memory(a.smoke),
        BenchTarget::Effects => bench_effects(a.smoke, rep, a.profile),
        BenchTarget::Pde => bench_pde(a.smoke, rep),
        BenchTarget::Flow => {
            bench_flow(a.smoke, rep)?;
            match a.openfoam_rounds {
                Some(r) => openfoam::side_by_side(r.max(1), rep),
                None => Ok(()),
            }
        }
        BenchTarget::Multirate => multirate::bench_multirate(a.smoke, rep, a.case.as_deref()),
        BenchTarget::Busy => busy::bench_busy(a.smoke, rep, a.binary.as_deref()),
        BenchTarget::All => {
            bench_tracers(a.smoke, rep)?;
            bench_dem(&a)?;
            bench_effects(a.smoke, rep, a.profile)?;
            bench_pde(a.smoke, rep)?;
            bench_flow(a.smoke, rep)?;
            multirate::bench_multirate(a.smoke, rep, None)?;
            busy::bench_busy(a.smoke, rep, a.binary.as_deref())?;
            bench_memory(a.smoke)?;
            println!();
            println!(
                "summary (one row per component{})",
                if a.smoke {
                    "; smoke sizes: checks that it works, not how fast"
                } else {
                    ""
                }
            );
            println!(
                "{:<22} {:>26} {:>12}  {}",
                "component", "throughput", "ratio", "ratio of"
            );
            for r in SUMMARY.lock().map(|v| v.clone()).unwrap_or_default() {
                println!("{:<22} {:>26} {:>12}  {}", r[0], r[1], r[2], r[3]);
            }
            Ok(())
        }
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

/// Normals per second on one thread from the counter streams: the
/// ziggurat of `CounterRng` (`fill_normals`) and rand_distr's ziggurat
/// (`StandardNormal` through rand 0.10's traits), and 3D exact tracer steps
/// per second with each source (the same step arithmetic,
/// `ExactStep::step_from`). Returns (ductmix normals/s, rand_distr
/// normals/s, steps/s with each).
fn normal_sources(n: usize, steps: usize, rep: usize) -> [f64; 4] {
    use rand_distr::{Distribution, StandardNormal};
    let flow = ductmix_core::FlowParameters::from_r_lambda(
        1000.0,
        1.64e-5,
        Default::default(),
        Default::default(),
    );
    let m = ModelParams::from_flow(&flow);
    let h = 0.2 * m.t_eta_mean();
    let exact = ductmix_turbulence::model::ExactStep::new(&m, h);
    let mut out = [Vec::new(), Vec::new(), Vec::new(), Vec::new()];
    for r in 0..rep {
        let streams = || -> Vec<CounterRng> {
            (0..n)
                .map(|i| CounterRng::new(r as u64, StreamKind::Tracer, i as u64))
                .collect()
        };
        // Normals alone: seven per tracer and step, as a 3D step draws.
        for (k, zig) in [(0usize, false), (1, true)] {
            let mut rngs = streams();
            let mut buf = [0.0; 8];
            let mut sink = 0.0;
            let t = Instant::now();
            for _ in 0..steps {
                for g in rngs.iter_mut() {
                    if zig {
                        for z in buf[..7].iter_mut() {
                            *z = StandardNormal.sample(g);
                        }
                    } else {
                        g.fill_normals(&mut buf[..7]);
                    }
                    sink += buf[0];
                }
            }
            std::hint::black_box(sink);
            out[k].push((7 * n * steps) as f64 / t.elapsed().as_secs_f64());
        }
        // The whole 3D exact step with each source.
        for (k, zig) in [(2usize, false), (3, true)] {
            let mut rngs = streams();
            let mut chi = vec![m.chi_mean(); n];
            let mut u = vec![[0.0f64; 3]; n];
            let mut a = vec![[0.0f64; 3]; n];
            let t = Instant::now();
            for _ in 0..steps {
                for i in 0..n {
                    let mut z = [0.0; 8];
                    if zig {
                        for x in z[..7].iter_mut() {
                            *x = StandardNormal.sample(&mut rngs[i]);
                        }
                    } else {
                        rngs[i].fill_normals(&mut z[..7]);
                    }
                    exact.step_from::<3>(&mut chi[i], &mut u[i], &mut a[i], &z);
                }
            }
            std::hint::black_box(&u);
            out[k].push((n * steps) as f64 / t.elapsed().as_secs_f64());
        }
    }
    [0, 1, 2, 3].map(|k| median(out[k].clone()))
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
        summary_row(
            &format!("tracers {d}D"),
            format!("{r2:.3e} steps/s (2t)"),
            format!("{:.2}", (1.0 / r1) / tn),
            "exact step / drawing its own normals (target ≤ 2.5)",
        );
    }
    let [bm, zig, st_bm, st_zig] = normal_sources(n, steps.min(20), rep);
    println!(
        "normals on the counter streams (1 thread): ductmix's ziggurat (two per Philox block, four blocks side by side) {bm:.3e}/s, rand_distr's ziggurat (one block per normal) {zig:.3e}/s ({:.2}×); 3D exact step with them {st_bm:.3e} and {st_zig:.3e} steps/s ({:.2}×)",
        bm / zig,
        st_bm / st_zig
    );
    summary_row(
        "normals",
        format!("{bm:.3e} normals/s (1t)"),
        format!("{:.2}", bm / zig),
        "ductmix's ziggurat / rand_distr's, on the same counter streams",
    );
    Ok(())
}

/// The reference workloads (`crates/bench/peers/lammps/README.md`), collision only.
#[derive(Clone)]
struct Workload {
    tag: &'static str,
    dim: usize,
    lengths: [f64; 3],
    u: f64,
    steps: usize,
    /// LAMMPS particle-steps/s on 1 and 2 ranks, recorded on an idle machine
    /// (`crates/bench/peers/lammps/README.md`).
    lammps: (f64, f64),
    /// The neighbour skin given to LAMMPS [m].
    lammps_skin: f64,
}

const WORKLOADS: [Workload; 4] = [
    Workload {
        tag: "2d-phi0.2-U0.01",
        dim: 2,
        lengths: [0.025, 0.002, 0.0],
        u: 0.01,
        steps: 10_000,
        lammps: (4.3e7, 9.3e7),
        lammps_skin: 5e-6,
    },
    Workload {
        tag: "2d-phi0.2-U4",
        dim: 2,
        lengths: [0.025, 0.002, 0.0],
        u: 4.0,
        steps: 10_000,
        lammps: (2.5e7, 4.95e7),
        lammps_skin: 1e-5,
    },
    Workload {
        tag: "3d-phi0.2-U0.01",
        dim: 3,
        lengths: [0.01, 0.001, 0.0003],
        u: 0.01,
        steps: 2_000,
        lammps: (3.25e7, 6.25e7),
        lammps_skin: 5e-6,
    },
    Workload {
        tag: "3d-phi0.2-U4",
        dim: 3,
        lengths: [0.01, 0.001, 0.0003],
        u: 4.0,
        steps: 2_000,
        lammps: (9.1e6, 1.7e7),
        lammps_skin: 1e-5,
    },
];

/// The workload's world: the reference start when given (the exact start
/// LAMMPS ran), else ductmix's own random packing with the same count and velocities.
fn workload_world<const D: usize>(w: &Workload, scale: f64, start: Option<&DataFile>) -> World<D> {
    let r = 1e-5;
    let mass = 4.0 / 3.0 * std::f64::consts::PI * r * r * r * 3000.0;
    let mut lengths = [0.0; D];
    for k in 0..D {
        lengths[k] = w.lengths[k];
    }
    lengths[0] *= scale;
    let mut faces = vec![[FaceKind::Periodic; 2], [FaceKind::Wall; 2]];
    if D == 3 {
        faces.push([FaceKind::Periodic; 2]);
    }
    // The peers' damping: γ_n = 159154.943 s⁻¹ times m_eff (= 79577.4715 m).
    let contact = ContactLaw {
        damping: 79577.4715 * mass,
        ..ContactLaw::paper(r)
    };
    let cfg = WorldConfig {
        inflow_velocity: w.u,
        volume_fraction: 0.2,
        seed: 12345,
        ..WorldConfig::collisions_only(lengths, faces, r, mass, 4e-7, Some(contact))
    };
    let mut world = World::<D>::new(cfg).expect("world");
    if let Some(data) = start {
        load_data(&mut world, data).expect("reference start");
        return world;
    }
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

/// The folder of the generated starts and the LAMMPS decks: a cache outside
/// the repository and outside any output directory.
fn peer_dir() -> std::path::PathBuf {
    std::env::temp_dir().join("ductmix-peer-data")
}

/// The reference start of a workload (`start.rs`: byte for byte the file
/// LAMMPS's recorded figures were measured on), written once into the
/// cache and read back as LAMMPS reads it.
fn peer_start(w: &Workload) -> Option<DataFile> {
    let dir = peer_dir();
    std::fs::create_dir_all(&dir).ok()?;
    let path = dir.join(format!("{}.data", w.tag));
    if !path.is_file() {
        let l = w.lengths;
        let text = start::reference_start(w.dim, l[0], l[1], l[2], 0.2, w.u, 0.01, 12345)?;
        ductmix_core::output::write_atomic(&path, text.as_bytes()).ok()?;
    }
    lammps::parse(&std::fs::read_to_string(&path).ok()?).ok()
}

/// The LAMMPS deck of a dimension, written into the cache.
fn lammps_deck(dim: usize) -> std::io::Result<std::path::PathBuf> {
    let text = if dim == 2 {
        include_str!("../peers/lammps/dem.2d.in")
    } else {
        include_str!("../peers/lammps/dem.3d.in")
    };
    let path = peer_dir().join(format!("dem.{dim}d.in"));
    std::fs::create_dir_all(peer_dir())?;
    ductmix_core::output::write_atomic(&path, text.as_bytes())?;
    Ok(path)
}

fn dem_rate<const D: usize>(
    w: &Workload,
    scale: f64,
    steps: usize,
    threads: usize,
    rep: usize,
    start: Option<&DataFile>,
    best: bool,
    profile: bool,
) -> (f64, usize, f64) {
    let mut n = 0;
    let mut builds = 0.0;
    let rates: Vec<f64> = (0..rep)
        .map(|_| {
            in_pool(threads, || {
                let mut world = workload_world::<D>(w, scale, start);
                world.step_once().expect("step");
                let b0 = world.nbr.builds;
                n = world.p.len();
                if profile {
                    world.profile = Some(Default::default());
                }
                let t = Instant::now();
                world.advance(steps as u64).expect("step");
                builds = (world.nbr.builds - b0) as f64;
                if let Some(p) = world.profile {
                    let ps = p.particle_steps * 1e-9;
                    println!(
                        "  {} {threads}t: ns/particle-step: forces+drift {:.1}, pool+rebuild {:.1}",
                        w.tag,
                        p.forces_drift_s / ps,
                        p.pool_rebuild_s / ps
                    );
                }
                (n * steps) as f64 / t.elapsed().as_secs_f64()
            })
        })
        .collect();
    // The best of the repeats instead of the median (comparing two builds
    // on a shared, noisy machine: interference only ever slows a run down).
    let rate = if best {
        rates.iter().cloned().fold(0.0, f64::max)
    } else {
        median(rates)
    };
    (rate, n, builds)
}

/// Kinetic energies after 100 steps from the U = 0.01 reference starts, on
/// which LAMMPS and LIGGGHTS agree (`crates/bench/peers/lammps/README.md`).
const KE_AFTER_100: [(&str, f64); 2] = [
    ("2d-phi0.2-U0.01", 5.9653585e-11),
    ("3d-phi0.2-U0.01", 3.542641e-10),
];

fn lammps_measured(path: &std::path::Path) -> Result<Vec<(String, usize, f64)>, CliError> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        CliError::Input(format!(
            "invalid value for `--lammps` = {}: {e}",
            path.display()
        ))
    })?;
    let mut out = Vec::new();
    for line in text.lines() {
        let w: Vec<&str> = line.split_whitespace().collect();
        if w.len() >= 7 && w[0] == "lmp" {
            let get = |k: &str| w.iter().find_map(|x| x.strip_prefix(k));
            if let (Some(ranks), Some(rate)) = (get("ranks="), get("particle_steps_per_s=")) {
                if let (Ok(r), Ok(x)) = (ranks.parse(), rate.parse()) {
                    out.push((w[1].to_string(), r, x));
                }
            }
        }
    }
    Ok(out)
}

fn bench_dem(a: &BenchOptions) -> Result<(), CliError> {
    if let Some(rounds) = a.lammps_rounds {
        return bench_dem_side_by_side(a, rounds.max(1));
    }
    let (smoke, rep) = (a.smoke, a.repeat.max(1));
    let measured = match &a.lammps {
        Some(p) => Some(lammps_measured(p)?),
        None => None,
    };
    println!(
        "dem (collision only, Hooke k = 1 N/m, γ0 = 1e-6 kg/s, dt = 4e-7 s, periodic x (z), walls y; median of {rep})"
    );
    println!(
        "{:>16} {:>9} {:>7} {:>7} {:>14} {:>14} {:>9} {:>9} {:>8}",
        "case",
        "particles",
        "start",
        "steps",
        "1 thread [/s]",
        "2 threads [/s]",
        "vs LMP 1",
        "vs LMP 2",
        "rebuilds"
    );
    let only = a.case.clone();
    let mut ke_lines = Vec::new();
    for w in WORKLOADS
        .iter()
        .filter(|w| only.as_deref().is_none_or(|o| o == w.tag))
    {
        let (scale, steps) = if smoke { (0.05, 50) } else { (1.0, w.steps) };
        let start = if smoke { None } else { peer_start(w) };
        if let (Some(data), Some((_, ke_ref))) =
            (&start, KE_AFTER_100.iter().find(|k| k.0 == w.tag))
        {
            let ke = if w.dim == 2 {
                ke_after::<2>(w, data)
            } else {
                ke_after::<3>(w, data)
            };
            ke_lines.push(format!("{}: kinetic energy after 100 steps {ke:.8e} J, peers {ke_ref:.8e} J, relative difference {:.2e} ({})", w.tag, (ke / ke_ref - 1.0).abs(), if (ke / ke_ref - 1.0).abs() < 1e-6 { "within 1e-6" } else { "OUTSIDE 1e-6" }));
        }
        // One of the two columns only (profiling one thread count with perf).
        let only_threads: Option<usize> = a.threads;
        let rate = |threads: usize| {
            if only_threads.is_some_and(|t| t != threads) {
                return (f64::NAN, 0, f64::NAN);
            }
            if w.dim == 2 {
                dem_rate::<2>(
                    w,
                    scale,
                    steps,
                    threads,
                    rep,
                    start.as_ref(),
                    a.best,
                    a.profile,
                )
            } else {
                dem_rate::<3>(
                    w,
                    scale,
                    steps,
                    threads,
                    rep,
                    start.as_ref(),
                    a.best,
                    a.profile,
                )
            }
        };
        let ((r1, n1, b1), (r2, n2, b2)) = (rate(1), rate(2));
        let (n, b) = if n1 > 0 { (n1, b1) } else { (n2, b2) };
        let lmp = |ranks: usize, readme: f64| {
            measured
                .as_ref()
                .and_then(|m| m.iter().find(|e| e.0 == w.tag && e.1 == ranks).map(|e| e.2))
                .unwrap_or(readme)
        };
        println!(
            "{:>16} {:>9} {:>7} {:>7} {:>14.4e} {:>14.4e} {:>9.2} {:>9.2} {:>8}",
            w.tag,
            n,
            if start.is_some() { "ref" } else { "own" },
            steps,
            r1,
            r2,
            r1 / lmp(1, w.lammps.0),
            r2 / lmp(2, w.lammps.1),
            b
        );
        summary_row(
            &format!("dem {}", w.tag),
            format!("{r2:.3e} p-steps/s (2t)"),
            format!("{:.2}", r2 / lmp(2, w.lammps.1)),
            "ductmix / LAMMPS, 2 threads vs 2 ranks",
        );
    }
    for l in ke_lines {
        println!("{l}");
    }
    println!(
        "(LAMMPS: {}; ratios are only meaningful side by side on an idle machine)",
        if a.lammps.is_some() {
            "measured in this sitting (--lammps)"
        } else {
            "the recorded figures of crates/bench/peers/lammps/README.md"
        }
    );
    Ok(())
}

/// LAMMPS on a workload: particle-steps per second of the timed loop
/// (`Loop time of T on P procs for S steps with N atoms`).
fn lammps_rate(w: &Workload, ranks: usize) -> Result<f64, CliError> {
    let data = peer_dir().join(format!("{}.data", w.tag));
    let log = std::env::temp_dir().join(format!("ductmix-lmp-{}-np{ranks}.log", w.tag));
    let deck = lammps_deck(w.dim)?;
    let mut cmd = if ranks == 1 {
        std::process::Command::new("lmp")
    } else {
        let mut c = std::process::Command::new("mpirun");
        c.args([
            "--allow-run-as-root",
            "-np",
            &ranks.to_string(),
            "--bind-to",
            "core",
            "lmp",
        ]);
        c
    };
    cmd.arg("-in")
        .arg(&deck)
        .arg("-var")
        .arg("data")
        .arg(&data)
        .args(["-var", "skin", &w.lammps_skin.to_string()])
        .args(["-var", "ly", &w.lengths[1].to_string()])
        .args([
            "-var",
            "nsteps",
            &w.steps.to_string(),
            "-var",
            "nequil",
            "0",
        ])
        .arg("-log")
        .arg(&log)
        .args(["-screen", "none"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    let fail = |why: String| {
        CliError::Input(format!(
            "invalid value for `--lammps-rounds`: LAMMPS on {} ({ranks} ranks) {why} (needs `lmp` and `mpirun`: apt-get install lammps)",
            w.tag
        ))
    };
    let status = cmd
        .status()
        .map_err(|e| fail(format!("did not start: {e}")))?;
    if !status.success() {
        return Err(fail(format!("failed: {status}")));
    }
    let text = std::fs::read_to_string(&log).map_err(|e| fail(format!("left no log: {e}")))?;
    let timed = format!(" for {} steps ", w.steps);
    let line = text
        .lines()
        .rfind(|l| l.starts_with("Loop time of") && l.contains(&timed))
        .ok_or_else(|| fail("printed no loop time".into()))?;
    let words: Vec<&str> = line.split_whitespace().collect();
    let (secs, steps, atoms) = (
        words.get(3).and_then(|x| x.parse::<f64>().ok()),
        words.get(8).and_then(|x| x.parse::<f64>().ok()),
        words.get(11).and_then(|x| x.parse::<f64>().ok()),
    );
    match (secs, steps, atoms) {
        (Some(t), Some(s), Some(n)) if t > 0.0 => Ok(n * s / t),
        _ => Err(fail(format!("printed an unreadable loop line: {line}"))),
    }
}

/// `bench dem --lammps-rounds N`: LAMMPS and ductmix alternately, N rounds
/// per case and thread count, the best round of each and their ratio.
fn bench_dem_side_by_side(a: &BenchOptions, rounds: usize) -> Result<(), CliError> {
    println!(
        "dem side by side with LAMMPS (collision only; {rounds} alternating rounds, the best round of each code)"
    );
    println!(
        "{:>16} {:>9} {:>8} {:>14} {:>14} {:>7} {:>14} {:>14} {:>7}",
        "case",
        "particles",
        "",
        "LAMMPS 1 [/s]",
        "ductmix 1t",
        "ratio",
        "LAMMPS 2 [/s]",
        "ductmix 2t",
        "ratio"
    );
    let only = a.case.clone();
    for w in WORKLOADS
        .iter()
        .filter(|w| only.as_deref().is_none_or(|o| o == w.tag))
    {
        let start = peer_start(w).ok_or_else(|| {
            CliError::Io(format!(
                "the {} start could not be written into {}",
                w.tag,
                peer_dir().display()
            ))
        })?;
        let mut best = [[0.0f64; 2]; 2];
        let mut n = 0;
        for _ in 0..rounds {
            for (ti, threads) in [1usize, 2].into_iter().enumerate() {
                best[ti][0] = best[ti][0].max(lammps_rate(w, threads)?);
                let (r, np, _) = if w.dim == 2 {
                    dem_rate::<2>(w, 1.0, w.steps, threads, 1, Some(&start), false, false)
                } else {
                    dem_rate::<3>(w, 1.0, w.steps, threads, 1, Some(&start), false, false)
                };
                n = np;
                best[ti][1] = best[ti][1].max(r);
            }
        }
        println!(
            "{:>16} {:>9} {:>8} {:>14.4e} {:>14.4e} {:>7.2} {:>14.4e} {:>14.4e} {:>7.2}",
            w.tag,
            n,
            "",
            best[0][0],
            best[0][1],
            best[0][1] / best[0][0],
            best[1][0],
            best[1][1],
            best[1][1] / best[1][0]
        );
        summary_row(
            &format!("dem {}", w.tag),
            format!("{:.3e} p-steps/s (2t)", best[1][1]),
            format!("{:.2}", best[1][1] / best[1][0]),
            "ductmix / LAMMPS, 2 threads vs 2 ranks, best of alternating rounds",
        );
    }
    Ok(())
}

fn ke_after<const D: usize>(w: &Workload, data: &DataFile) -> f64 {
    let mut world = workload_world::<D>(w, 1.0, Some(data));
    world.advance(100).expect("100 steps");
    world.kinetic_energy()
}

/// Peak resident memory of this process [bytes] (VmHWM of /proc/self/status).
fn peak_rss() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024.0)
}

/// In a child process (so that the peak belongs to this world alone): a 3D
/// box of `n` spheres at ρv = 0.2 with all effects on (collisions, quadratic
/// drag, turbulence with the default pool of two tracers per particle),
/// filled and stepped; prints the peak memory per particle.
fn memory_child(n: usize) -> Result<(), CliError> {
    let base = peak_rss().unwrap_or(0.0);
    let r = 1e-5;
    let (ly, lz) = (1e-3, 3e-4);
    let lx = n as f64 * ductmix_core::space::ball_volume(3, r) / (0.2 * ly * lz);
    let mass = 4.0 / 3.0 * std::f64::consts::PI * r * r * r * 3000.0;
    let flow = ductmix_core::FlowParameters::from_r_lambda(
        1000.0,
        1.64e-5,
        Default::default(),
        Default::default(),
    );
    let model = ModelParams::from_flow(&flow);
    let faces = vec![
        [FaceKind::Periodic; 2],
        [FaceKind::Reflecting; 2],
        [FaceKind::Periodic; 2],
    ];
    let cfg = WorldConfig {
        drag: Some(ductmix_dem::DragLaw::quadratic(r, 3000.0, 1.14, 0.45)),
        turbulence: Some(ductmix_dem::world::TurbulenceConfig {
            model,
            integrator: Integrator::Exact,
            pool_size: 2 * n,
            step: 0.2 * model.t_eta_mean(),
        }),
        mean_velocity: flow.mean_velocity,
        inflow_velocity: flow.mean_velocity,
        volume_fraction: 0.2,
        ..WorldConfig::collisions_only(
            [lx, ly, lz],
            faces,
            r,
            mass,
            4e-7,
            Some(ContactLaw::paper(r)),
        )
    };
    let mut w = World::<3>::new(cfg).map_err(CliError::Input)?;
    w.fill_random().map_err(CliError::Input)?;
    w.advance(20).map_err(CliError::from)?;
    let peak = peak_rss().unwrap_or(0.0);
    println!(
        "MEMORY particles={} peak_bytes={:.0} baseline_bytes={:.0} bytes_per_particle={:.1}",
        w.p.len(),
        peak,
        base,
        (peak - base) / w.p.len() as f64
    );
    Ok(())
}

fn bench_memory(smoke: bool) -> Result<(), CliError> {
    if let Ok(n) = std::env::var("DUCTMIX_MEMORY_CHILD") {
        return memory_child(n.parse().unwrap_or(1_000_000));
    }
    let n = if smoke { 20_000 } else { 1_000_000 };
    let exe = std::env::current_exe().map_err(|e| CliError::Io(e.to_string()))?;
    let out = std::process::Command::new(exe)
        .args(["bench", "memory"])
        .env("DUCTMIX_MEMORY_CHILD", n.to_string())
        .output()
        .map_err(|e| CliError::Io(e.to_string()))?;
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .find(|l| l.starts_with("MEMORY"))
        .ok_or_else(|| {
            CliError::Io(format!(
                "memory child failed: {}",
                String::from_utf8_lossy(&out.stderr)
            ))
        })?;
    println!(
        "memory (3D, ρv = 0.2, all effects, tracer pool of 2 per particle, after fill and 20 steps; peak RSS above the process baseline):"
    );
    println!("  {}", line.trim_start_matches("MEMORY "));
    Ok(())
}

/// Cost per particle-step of the paper's 2D scene at Rλ = 1000 with every
/// effect on, against the same scene with collisions only.
fn bench_effects(smoke: bool, rep: usize, profile: bool) -> Result<(), CliError> {
    let path = &ductmix_core::config_file("configs/paper-2d.toml");
    let mut overrides = vec!["flow.r_lambda=1000".to_string()];
    if smoke {
        overrides.push("domain.length=[0.004, 0.001]".into());
    }
    let scene = ductmix_scene::load_scene_file(path, &overrides).map_err(CliError::from)?;
    let resolved = ductmix_scene::resolve(&scene, path.parent()).map_err(CliError::from)?;
    let steps = if smoke { 50 } else { 2000 };
    // One timed run (particle-steps/s, box particles, list builds).
    let time = |all: bool| -> Result<(f64, usize, u64), CliError> {
        let mut cfg = ductmix_study::build::config_from_scene::<2>(&resolved);
        if !all {
            cfg.drag = None;
            cfg.turbulence = None;
        }
        let (rate, n, builds);
        {
            let mut w = World::<2>::new(cfg.clone()).map_err(CliError::Input)?;
            w.fill_random().map_err(CliError::Input)?;
            w.advance(10).map_err(CliError::from)?;
            n = w.box_count();
            if profile {
                w.profile = Some(Default::default());
            }
            let t = Instant::now();
            w.advance(steps).map_err(CliError::from)?;
            rate = w.p.len() as f64 * steps as f64 / t.elapsed().as_secs_f64();
            builds = w.nbr.builds;
            if let Some(p) = w.profile {
                let ps = p.particle_steps * 1e-9;
                println!(
                    "  {}: ns/particle-step: forces+drift {:.1}, tracers+inflow {:.1}, neighbour-list builds {:.1}",
                    if all {
                        "all effects"
                    } else {
                        "collisions only"
                    },
                    p.forces_drift_s / ps,
                    (p.pool_rebuild_s - p.rebuild_s) / ps,
                    p.rebuild_s / ps
                );
            }
        }
        Ok((rate, n, builds))
    };
    // Alternated, so that both see the same machine (it is shared and its
    // speed drifts by ±15 % between rounds); the median of each.
    let (mut fulls, mut bares, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    let (mut n, mut b_full, mut b_bare) = (0, 0, 0);
    for _ in 0..rep {
        let (f, nn, bf) = time(true)?;
        let (b, _, bb) = time(false)?;
        fulls.push(f);
        bares.push(b);
        ratios.push(b / f);
        (n, b_full, b_bare) = (nn, bf, bb);
    }
    let (full, bare) = (median(fulls), median(bares));
    println!(
        "effects (configs/paper-2d.toml at Rλ = 1000, {n} disks, {steps} steps, all threads; median of {rep} alternated rounds):"
    );
    println!(
        "  collisions + quadratic drag + turbulence: {full:.4e} particle-steps/s; collisions only: {bare:.4e}; cost ratio all/collisions-only = {:.2} (per round {}); neighbour-list builds {b_full} vs {b_bare}",
        median(ratios.clone()),
        ratios
            .iter()
            .map(|r| format!("{r:.2}"))
            .collect::<Vec<_>>()
            .join(" ")
    );
    summary_row(
        "effects",
        format!("{full:.3e} p-steps/s"),
        format!("{:.2}", median(ratios)),
        "cost of all effects / collisions only",
    );
    Ok(())
}

/// The PDE solvers: time per x-step at three sizes, and the ratio of the cost
/// per step and cell to that of the smallest size (1 = linear in the cells).
fn bench_pde(smoke: bool, rep: usize) -> Result<(), CliError> {
    use ductmix_pde::{CrossSection, Marching, Solver1d, Solver2d};
    let steps = if smoke { 20 } else { 1000 };
    println!(
        "pde ({steps} x-steps per run, Crank–Nicolson after 4 implicit-Euler half steps; median of {rep})"
    );
    println!(
        "{:>10} {:>10} {:>16} {:>18} {:>14}",
        "solver", "cells", "time/step [s]", "time/(step·cell)", "vs linear"
    );
    let sizes_1d: [usize; 3] = if smoke {
        [50, 100, 200]
    } else {
        [250, 500, 1000]
    };
    let mut base = None;
    for n in sizes_1d {
        let t = median(
            (0..rep)
                .map(|_| {
                    let mut s = Solver1d::new(
                        2e-3,
                        n,
                        4.26,
                        1e-5,
                        Marching {
                            dx: 1e-5,
                            start_steps: 4,
                        },
                    );
                    let t0 = Instant::now();
                    s.march_to(1e-5 * (steps as f64 - 2.0));
                    t0.elapsed().as_secs_f64() / steps as f64
                })
                .collect(),
        );
        let per = t / n as f64;
        let b = *base.get_or_insert(per);
        println!(
            "{:>10} {:>10} {:>16.4e} {:>18.4e} {:>14.2}",
            "1D",
            n,
            t,
            per,
            per / b
        );
    }
    let sizes_2d: [(usize, usize); 3] = if smoke {
        [(10, 18), (20, 36), (40, 72)]
    } else {
        [(50, 90), (100, 179), (200, 358)]
    };
    let mut base = None;
    let mut last = (1usize, 1.0f64, 1.0f64);
    for (ny, nz) in sizes_2d {
        let mut fact = 0.0;
        let t = median(
            (0..rep)
                .map(|_| {
                    let g = CrossSection::uniform(0.2, ny, 0.358, nz);
                    let n = g.cells();
                    let mut s = Solver2d::heaviside(
                        g,
                        vec![4.26; n],
                        vec![1e-3; n],
                        Marching {
                            dx: 1e-3,
                            start_steps: 4,
                        },
                    )
                    .expect("solver");
                    let t0 = Instant::now();
                    s.march_to(2e-3).expect("start");
                    fact = t0.elapsed().as_secs_f64();
                    let t1 = Instant::now();
                    s.march_to(1e-3 * (steps as f64 - 2.0)).expect("march");
                    t1.elapsed().as_secs_f64() / (steps as f64 - 4.0)
                })
                .collect(),
        );
        let cells = ny * nz;
        let per = t / cells as f64;
        let b = *base.get_or_insert(per);
        println!(
            "{:>10} {:>10} {:>16.4e} {:>18.4e} {:>14.2}   (start incl. 2 factorisations: {fact:.3} s)",
            "2D",
            format!("{ny}×{nz}"),
            t,
            per,
            per / b
        );
        last = (ny * nz, t, per / b);
    }
    summary_row(
        "pde 2D cholesky",
        format!("{:.3e} cell-steps/s", last.0 as f64 / last.1),
        format!("{:.2}", last.2),
        "cost per step and cell, largest / smallest size (1 = linear)",
    );
    let mut base = None;
    for (ny, nz) in sizes_2d {
        let t = median(
            (0..rep)
                .map(|_| {
                    let g = CrossSection::uniform(0.2, ny, 0.358, nz);
                    let n = g.cells();
                    let mut s = ductmix_pde::SolverAdi::heaviside(
                        g,
                        vec![4.26; n],
                        vec![1e-3; n],
                        Marching {
                            dx: 1e-3,
                            start_steps: 4,
                        },
                    )
                    .expect("solver");
                    s.march_to(2e-3).expect("start");
                    let t1 = Instant::now();
                    s.march_to(1e-3 * (steps as f64 - 2.0)).expect("march");
                    t1.elapsed().as_secs_f64() / (steps as f64 - 4.0)
                })
                .collect(),
        );
        let cells = ny * nz;
        let per = t / cells as f64;
        let b = *base.get_or_insert(per);
        println!(
            "{:>10} {:>10} {:>16.4e} {:>18.4e} {:>14.2}",
            "2D ADI",
            format!("{ny}×{nz}"),
            t,
            per,
            per / b
        );
        last = (cells, t, per / b);
    }
    summary_row(
        "pde 2D adi",
        format!("{:.3e} cell-steps/s", last.0 as f64 / last.1),
        format!("{:.2}", last.2),
        "cost per step and cell, largest / smallest size (1 = linear)",
    );
    Ok(())
}

/// The mean-flow solver: Launder–Sharma k-ε at 4.26 m/s from the default
/// guess to convergence on three quarter grids; wall time, iterations, the
/// share of the time in the numeric factorisations and solves, and the time
/// per iteration and cell against the smallest grid. OpenFOAM's
/// LaunderSharmaKE took 155 s for the 100 × 160 full grid (docs/meanflow.md §4),
/// which the 50 × 80 quarter grid represents.
fn bench_flow(smoke: bool, rep: usize) -> Result<(), CliError> {
    use ductmix_flow::*;
    let grids: [(usize, usize); 3] = if smoke {
        [(6, 10), (8, 13), (10, 16)]
    } else {
        [(12, 20), (25, 40), (50, 80)]
    };
    println!(
        "flow (Launder–Sharma k-ε, U_b = 4.26 m/s, first cell 0.06 mm, quarter grids, converged to residual 1e-10; median of {rep})"
    );
    println!(
        "{:>10} {:>10} {:>10} {:>16} {:>22} {:>10}",
        "grid", "wall [s]", "iterations", "factorisation", "s/(iteration·cell)", "vs first"
    );
    let duct = Duct {
        width: 0.2,
        height: 0.358,
        viscosity: 1.64e-5,
        bulk_velocity: 4.26,
    };
    let mut base = None;
    let mut last = (0.0, 0.0, 0.0);
    for (ny, nz) in grids {
        let mut its = 0;
        let mut share = 0.0;
        let t = median(
            (0..rep)
                .map(|_| {
                    let s = solve(
                        &duct,
                        &GridSpec {
                            cells_y: ny,
                            cells_z: nz,
                            first_cell: 6e-5,
                        },
                        &FlowModel::KEpsilon(LaunderSharma::default()),
                        &Controls::default(),
                    );
                    match s {
                        Ok(s) => {
                            its = s.iterations;
                            share = s.factorisation_seconds / s.total_seconds;
                            s.total_seconds
                        }
                        Err(_) => f64::NAN,
                    }
                })
                .collect(),
        );
        let per = t / (its.max(1) as f64 * (ny * nz) as f64);
        let b = *base.get_or_insert(per);
        println!(
            "{:>10} {:>10.3} {:>10} {:>15.0}% {:>22.4e} {:>10.2}",
            format!("{ny}×{nz}"),
            t,
            its,
            100.0 * share,
            per,
            per / b
        );
        last = (t, share, per / b);
    }
    if !smoke {
        println!(
            "  OpenFOAM v1912 LaunderSharmaKE, 100 × 160 full grid, 1 core: 155 s (docs/meanflow.md §4): ratio {:.1}",
            155.0 / last.0
        );
    }
    summary_row(
        "flow k-ε",
        format!("{:.2} s to converge", last.0),
        format!("{:.0} %", 100.0 * last.1),
        "share of the time in factorisations and solves",
    );
    Ok(())
}
