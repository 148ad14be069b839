//! `ductmix bench mpi`: one run split over MPI ranks (slabs along x,
//! docs/PARALLEL.md) against one process, side by side with LAMMPS at the
//! same rank count, and a model of the communication fitted to what the
//! ranks measured, which predicts the parallel efficiency at 16-256 ranks.
//!
//! The driver (this process, not under `mpirun`) starts every measurement as
//! a child: `ductmix --threads T bench mpi --worker ...` alone for one rank,
//! under `mpirun -np P` for P ranks. A worker builds the box (every rank the
//! whole box: the initial packing is not distributed), splits it, steps a
//! warm-up (which holds the first neighbour-list build), then times `steps`
//! steps and prints one `mpi-result` line from rank 0 with every rank's
//! figures: its particles and ghosts, the bytes it sent and the calls and
//! seconds inside the collectives (the transfers and the waits), and the
//! phases of its steps.

use super::{Workload, lammps_rate, peer_start, workload_world};
use ductmix_core::comm::{Communicator, from_bytes};
use ductmix_dem::world::{PhaseTimes, World};
use ductmix_study::StudyError as CliError;
use std::sync::Arc;
use std::time::Instant;

/// The two workloads of the issue: collisions only (the reference
/// workloads' contact law, the LAMMPS-identical start) and every effect
/// (collisions, quadratic drag, the tracer pool of the turbulence model,
/// a streaming mean flow).
/// `Reference(tag)`: a 3D reference workload of `bench dem` (143,239
/// spheres from the start LAMMPS reads), for the comparison with LAMMPS at
/// the same rank count.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MpiCase {
    Collisions,
    AllEffects,
    Reference(&'static str),
}

/// The 3D reference workloads of `bench dem`.
fn reference_workloads() -> impl Iterator<Item = &'static Workload> {
    super::WORKLOADS.iter().filter(|w| w.dim == 3)
}

impl MpiCase {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "collisions" => Some(Self::Collisions),
            "all" => Some(Self::AllEffects),
            _ => reference_workloads()
                .find(|w| w.tag == s)
                .map(|w| Self::Reference(w.tag)),
        }
    }
    fn tag(self) -> &'static str {
        match self {
            Self::Collisions => "collisions",
            Self::AllEffects => "all",
            Self::Reference(tag) => tag,
        }
    }
}

/// The box of the issue: 10 × 2 × 1 mm at ρv = 0.2 with r = 10 µm (about
/// 955,000 spheres), `stack` copies along x for weak scaling [m].
fn box_lengths(stack: usize, smoke: bool) -> [f64; 3] {
    if smoke {
        [0.002 * stack as f64, 0.0005, 0.0003]
    } else {
        [0.01 * stack as f64, 0.002, 0.001]
    }
}

/// The collision workload as a reference workload (its start is written
/// once into the peer cache, byte for byte the file LAMMPS reads).
fn collision_workload(stack: usize, steps: usize, smoke: bool) -> Workload {
    let l = box_lengths(stack, smoke);
    let tag = if smoke {
        format!("3d-mpi-smoke-x{stack}-U0.01")
    } else {
        format!("3d-mpi-box-x{stack}-U0.01")
    };
    Workload {
        tag: Box::leak(tag.into_boxed_str()),
        dim: 3,
        lengths: l,
        u: 0.01,
        steps,
        lammps: (f64::NAN, f64::NAN),
        lammps_skin: 5e-6,
    }
}

/// The all-effects world: `configs/clustering-periodic-2d.toml` made 3D on
/// the benchmark box, walls in y, a mean flow of 0.5 m/s along x.
fn all_effects_world(stack: usize, smoke: bool) -> Result<World<3>, CliError> {
    let path = &ductmix_core::config_file("configs/clustering-periodic-2d.toml");
    let l = box_lengths(stack, smoke);
    let overrides = vec![
        "dimension=3".to_string(),
        format!("domain.length=[{:e},{:e},{:e}]", l[0], l[1], l[2]),
        "domain.faces.y_min=\"wall\"".into(),
        "domain.faces.y_max=\"wall\"".into(),
        "domain.faces.z_min=\"periodic\"".into(),
        "domain.faces.z_max=\"periodic\"".into(),
        "effects.mean_flow.velocity=0.5".into(),
    ];
    let scene = ductmix_scene::load_scene_file(path, &overrides).map_err(CliError::from)?;
    let resolved = ductmix_scene::resolve(&scene, path.parent()).map_err(CliError::from)?;
    let cfg = ductmix_study::build::config_from_scene::<3>(&resolved);
    let mut w = World::<3>::new(cfg).map_err(CliError::Input)?;
    w.fill_random().map_err(CliError::Input)?;
    Ok(w)
}

/// One rank's figures over the timed steps, as sent to rank 0.
const FIELDS: usize = 11;

/// A worker: build, split over `comm` (if more than one rank), warm up,
/// time `steps` steps; rank 0 prints one `mpi-result` line.
pub fn worker(
    case: MpiCase,
    stack: usize,
    steps: usize,
    smoke: bool,
    comm: Option<Arc<dyn Communicator>>,
) -> Result<(), CliError> {
    let threads = rayon::current_num_threads();
    let t_setup = Instant::now();
    let world = match case {
        MpiCase::Collisions => {
            let w = collision_workload(stack, steps, smoke);
            let start = peer_start(&w).ok_or_else(|| {
                CliError::Io("the collision workload's start could not be written".into())
            })?;
            workload_world::<3>(&w, 1.0, Some(&start))
        }
        MpiCase::AllEffects => all_effects_world(stack, smoke)?,
        MpiCase::Reference(tag) => {
            let w = reference_workloads()
                .find(|w| w.tag == tag)
                .expect("a reference workload");
            let start = peer_start(w)
                .ok_or_else(|| CliError::Io(format!("the start of {tag} could not be written")))?;
            workload_world::<3>(w, 1.0, Some(&start))
        }
    };
    let total = world.p.len();
    let ranks = comm.as_ref().map(|c| c.size()).unwrap_or(1);
    let mut world = match &comm {
        Some(c) if c.size() > 1 => world.split(c.clone()).map_err(CliError::Input)?,
        _ => world,
    };
    let setup = t_setup.elapsed().as_secs_f64();
    world.advance(20).map_err(CliError::from)?;
    if let Some(c) = &comm {
        c.barrier();
    }
    let tr0 = world.traffic().unwrap_or_default();
    let b0 = world.nbr.builds;
    world.profile = Some(PhaseTimes::default());
    let t0 = Instant::now();
    world.advance(steps as u64).map_err(CliError::from)?;
    let secs = t0.elapsed().as_secs_f64();
    let tr1 = world.traffic().unwrap_or_default();
    let prof = world.profile.unwrap_or_default();
    let (held, ghosts) = world.slab_counts().unwrap_or((world.p.len(), 0));
    let mine: [f64; FIELDS] = [
        secs,
        tr1.seconds - tr0.seconds,
        (tr1.bytes_sent - tr0.bytes_sent) as f64,
        (tr1.calls - tr0.calls) as f64,
        held as f64,
        ghosts as f64,
        (world.nbr.builds - b0) as f64,
        prof.forces_drift_s,
        (prof.pool_rebuild_s - prof.rebuild_s).max(0.0),
        prof.rebuild_s,
        setup,
    ];
    let all: Vec<[f64; FIELDS]> = match &comm {
        Some(c) if c.size() > 1 => c
            .allgather_fixed(bytemuck::cast_slice(&mine))
            .iter()
            .map(|m| {
                let v = from_bytes::<f64>(m);
                std::array::from_fn(|k| v[k])
            })
            .collect(),
        _ => vec![mine],
    };
    if comm.as_ref().is_none_or(|c| c.rank() == 0) {
        let slowest = all.iter().map(|r| r[0]).fold(0.0, f64::max);
        let fmt = |k: usize| {
            all.iter()
                .map(|r| format!("{}", r[k]))
                .collect::<Vec<_>>()
                .join(",")
        };
        println!(
            "mpi-result case={} stack={stack} ranks={ranks} threads={threads} particles={total} steps={steps} seconds={slowest} rate={} step_s={} comm_s={} bytes={} calls={} held={} ghosts={} builds={} forces_s={} pool_s={} rebuild_s={} setup_s={}",
            case.tag(),
            (total * steps) as f64 / slowest,
            fmt(0),
            fmt(1),
            fmt(2),
            fmt(3),
            fmt(4),
            fmt(5),
            fmt(6),
            fmt(7),
            fmt(8),
            fmt(9),
            fmt(10)
        );
    }
    Ok(())
}

/// One worker's line, parsed.
#[derive(Debug, Clone, Default)]
struct Measured {
    particles: f64,
    rate: f64,
    step_s: Vec<f64>,
    comm_s: Vec<f64>,
    bytes: Vec<f64>,
    calls: Vec<f64>,
    held: Vec<f64>,
    ghosts: Vec<f64>,
    builds: f64,
    forces_s: Vec<f64>,
    pool_s: Vec<f64>,
    rebuild_s: Vec<f64>,
    steps: f64,
}

fn parse_result(out: &str) -> Option<Measured> {
    let line = out.lines().find(|l| l.starts_with("mpi-result "))?;
    let get = |k: &str| {
        line.split_whitespace()
            .find_map(|w| w.strip_prefix(&format!("{k}=")))
            .map(str::to_string)
    };
    let list = |k: &str| -> Option<Vec<f64>> {
        get(k)?.split(',').map(|x| x.parse::<f64>().ok()).collect()
    };
    let num = |k: &str| get(k)?.parse::<f64>().ok();
    Some(Measured {
        particles: num("particles")?,
        rate: num("rate")?,
        step_s: list("step_s")?,
        comm_s: list("comm_s")?,
        bytes: list("bytes")?,
        calls: list("calls")?,
        held: list("held")?,
        ghosts: list("ghosts")?,
        builds: list("builds")?.first().copied()?,
        forces_s: list("forces_s")?,
        pool_s: list("pool_s")?,
        rebuild_s: list("rebuild_s")?,
        steps: num("steps")?,
    })
}

/// The settings of the driver.
#[derive(Debug, Clone)]
pub struct MpiBench {
    pub smoke: bool,
    /// Alternating rounds; the best round of each layout is kept.
    pub rounds: usize,
    /// Timed steps per measurement.
    pub steps: Option<usize>,
    /// Also run LAMMPS at 1 and 2 ranks on the collision workload.
    pub lammps: bool,
    /// The interconnect of the prediction: latency per message [s] and
    /// bandwidth [bytes/s].
    pub latency: f64,
    /// The cost per peer of an all-to-all's message posts [s].
    pub per_peer: f64,
    pub bandwidth: f64,
}

/// A layout: ranks × threads per rank, on `stack` boxes.
#[derive(Debug, Clone, Copy)]
struct Layout {
    ranks: usize,
    threads: usize,
    stack: usize,
}

fn run_child(
    case: MpiCase,
    l: Layout,
    steps: usize,
    smoke: bool,
    oversubscribe: bool,
) -> Result<Measured, CliError> {
    let exe = std::env::current_exe()
        .map_err(|e| CliError::Io(format!("cannot find the ductmix binary: {e}")))?;
    let mut cmd = if l.ranks == 1 {
        std::process::Command::new(&exe)
    } else {
        let mut c = std::process::Command::new("mpirun");
        c.args(["--allow-run-as-root", "-np", &l.ranks.to_string()]);
        if oversubscribe {
            c.args(["--oversubscribe", "--mca", "mpi_yield_when_idle", "1"]);
        } else if l.threads == 1 {
            c.args(["--bind-to", "core"]);
        } else {
            c.args(["--bind-to", "none"]);
        }
        c.arg(&exe);
        c
    };
    cmd.args(["-q", "--threads", &l.threads.to_string(), "bench", "mpi"])
        .args(["--worker", case.tag()])
        .args(["--stack", &l.stack.to_string()])
        .args(["--steps", &steps.to_string()]);
    if smoke {
        cmd.arg("--smoke");
    }
    let out = cmd.output().map_err(|e| {
        CliError::Io(format!(
            "bench mpi: could not start {} ({e}; `mpirun` comes with Debian's openmpi-bin)",
            if l.ranks == 1 { "ductmix" } else { "mpirun" }
        ))
    })?;
    let text = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        return Err(CliError::Io(format!(
            "bench mpi: the worker on {} ranks × {} threads failed ({}): {}",
            l.ranks,
            l.threads,
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    parse_result(&text).ok_or_else(|| {
        CliError::Io(format!(
            "bench mpi: the worker printed no result line: {}",
            text.trim()
        ))
    })
}

fn max(v: &[f64]) -> f64 {
    v.iter().cloned().fold(0.0, f64::max)
}

/// `bench mpi` runs its measurements under mpirun: it needs the MPI build.
fn require_mpi_build(mpi_build: bool) -> Result<(), CliError> {
    if mpi_build {
        return Ok(());
    }
    Err(CliError::Input(
        "bench mpi needs the MPI build of ductmix: cargo build --release -p ductmix-cli --features mpi (with Debian's openmpi-bin, libopenmpi-dev and libclang-dev)".into(),
    ))
}

/// `bench mpi --reference`: the 3D reference workloads of `bench dem` on 1
/// and 2 ranks × 1 thread, alternating with LAMMPS on 1 and 2 ranks from the
/// same start (its decks and skins), `rounds` rounds; the best of each. Each
/// measurement times the workload's own steps (2,000) after 20 of warm-up.
pub fn bench_mpi_reference(o: &MpiBench, mpi_build: bool) -> Result<(), CliError> {
    require_mpi_build(mpi_build)?;
    let works: Vec<&Workload> = reference_workloads().collect();
    // [workload][ranks - 1]: (ductmix, LAMMPS) best rates.
    let mut best = vec![[[0.0f64; 2]; 2]; works.len()];
    let mut per_round = vec![[[Vec::new(), Vec::new()], [Vec::new(), Vec::new()]]; works.len()];
    // The starts the ranks and LAMMPS read, written once.
    for w in &works {
        peer_start(w)
            .ok_or_else(|| CliError::Io(format!("the start of {} could not be written", w.tag)))?;
    }
    for round in 0..o.rounds.max(1) {
        for (wi, w) in works.iter().enumerate() {
            for ranks in [1usize, 2] {
                let l = Layout {
                    ranks,
                    threads: 1,
                    stack: 1,
                };
                // Smoke: a few steps, oversubscribed (that it works).
                let steps = o.steps.unwrap_or(if o.smoke { 20 } else { w.steps });
                let d = run_child(MpiCase::Reference(w.tag), l, steps, false, o.smoke)?.rate;
                let mut lw = (*w).clone();
                lw.steps = steps;
                let m = if o.lammps {
                    lammps_rate(&lw, ranks)?
                } else {
                    [w.lammps.0, w.lammps.1][ranks - 1]
                };
                let b = &mut best[wi][ranks - 1];
                b[0] = b[0].max(d);
                b[1] = b[1].max(m);
                per_round[wi][ranks - 1][0].push(d);
                per_round[wi][ranks - 1][1].push(m);
            }
        }
        eprintln!(
            "bench mpi --reference: round {} of {} done",
            round + 1,
            o.rounds.max(1)
        );
    }
    println!(
        "bench mpi --reference: the 3D reference workloads of bench dem (143,239 spheres), 1 thread per rank; LAMMPS {}; best of {} alternating rounds{}",
        if o.lammps {
            "run in the same sitting (--with-lammps)"
        } else {
            "from its recorded figures"
        },
        o.rounds.max(1),
        if o.smoke {
            " (smoke: 20 steps, oversubscribed; checks that it works, not how fast)"
        } else {
            ""
        }
    );
    println!(
        "{:<16} {:>14} {:>14} {:>6} {:>14} {:>14} {:>6} {:>9}",
        "workload",
        "ductmix 1 rank",
        "LAMMPS 1",
        "ratio",
        "ductmix 2",
        "LAMMPS 2",
        "ratio",
        "2r/1r"
    );
    for (wi, w) in works.iter().enumerate() {
        let [[d1, l1], [d2, l2]] = best[wi];
        println!(
            "{:<16} {:>14.4e} {:>14.4e} {:>6.2} {:>14.4e} {:>14.4e} {:>6.2} {:>9.2}",
            w.tag,
            d1,
            l1,
            d1 / l1,
            d2,
            l2,
            d2 / l2,
            d2 / d1
        );
    }
    for (wi, w) in works.iter().enumerate() {
        let fmt = |v: &[f64]| {
            v.iter()
                .map(|x| format!("{x:.3e}"))
                .collect::<Vec<_>>()
                .join("/")
        };
        println!(
            "(per round, {}: ductmix 1 rank {}, LAMMPS 1 {}, ductmix 2 {}, LAMMPS 2 {})",
            w.tag,
            fmt(&per_round[wi][0][0]),
            fmt(&per_round[wi][0][1]),
            fmt(&per_round[wi][1][0]),
            fmt(&per_round[wi][1][1])
        );
    }
    Ok(())
}

/// The driver: every layout of both workloads in alternating rounds, LAMMPS
/// beside the collision workload, the table, the fit and the prediction.
pub fn bench_mpi(o: &MpiBench, mpi_build: bool) -> Result<(), CliError> {
    require_mpi_build(mpi_build)?;
    let steps = o.steps.unwrap_or(if o.smoke { 30 } else { 200 });
    let oversub = o.smoke;
    let layouts = [
        Layout {
            ranks: 1,
            threads: 1,
            stack: 1,
        },
        Layout {
            ranks: 1,
            threads: 2,
            stack: 1,
        },
        Layout {
            ranks: 2,
            threads: 1,
            stack: 1,
        },
        Layout {
            ranks: 2,
            threads: 1,
            stack: 2,
        },
    ];
    let cases = [MpiCase::Collisions, MpiCase::AllEffects];
    let mut best: Vec<Vec<Option<Measured>>> = vec![vec![None; layouts.len()]; cases.len()];
    let mut lmp = [[0.0f64; 2]; 2]; // [stack-1][ranks-1] best rate
    let mut all_rates: Vec<Vec<Vec<f64>>> = vec![vec![Vec::new(); layouts.len()]; cases.len()];
    for round in 0..o.rounds.max(1) {
        for (ci, &case) in cases.iter().enumerate() {
            for (li, &l) in layouts.iter().enumerate() {
                let m = run_child(case, l, steps, o.smoke, oversub)?;
                all_rates[ci][li].push(m.rate);
                if best[ci][li].as_ref().is_none_or(|b| m.rate > b.rate) {
                    best[ci][li] = Some(m);
                }
            }
            if case == MpiCase::Collisions && o.lammps {
                for (si, stack) in [1usize, 2].into_iter().enumerate() {
                    let w = collision_workload(stack, steps, o.smoke);
                    peer_start(&w).ok_or_else(|| {
                        CliError::Io("the collision workload's start could not be written".into())
                    })?;
                    for ranks in [1usize, 2] {
                        if stack == 2 && ranks == 1 {
                            continue;
                        }
                        let r = lammps_rate(&w, ranks)?;
                        lmp[si][ranks - 1] = lmp[si][ranks - 1].max(r);
                    }
                }
            }
        }
        eprintln!("bench mpi: round {} of {} done", round + 1, o.rounds.max(1));
    }
    let get = |ci: usize, li: usize| best[ci][li].clone().expect("measured");
    let n1 = get(0, 0).particles;
    println!(
        "bench mpi: 3D box {} mm at ρv = 0.2, r = 10 µm ({} spheres; weak scaling: 2 boxes along x, {} spheres), {steps} timed steps after 20; best of {} alternating rounds{}",
        if o.smoke {
            "2 × 0.5 × 0.3"
        } else {
            "10 × 2 × 1"
        },
        n1,
        get(0, 3).particles,
        o.rounds.max(1),
        if o.smoke {
            " (smoke sizes, oversubscribed: checks that it works, not how fast)"
        } else {
            ""
        }
    );
    println!(
        "{:<11} {:<22} {:>14} {:>8} {:>7} {:>12} {:>10} {:>8} {:>8} {:>14} {:>7}",
        "workload",
        "layout",
        "rate [p-st/s]",
        "speedup",
        "eff.",
        "B/step/rank",
        "in comm",
        "ghosts",
        "calls/st",
        "LAMMPS [p-st/s]",
        "ratio"
    );
    for (ci, case) in cases.iter().enumerate() {
        let base = get(ci, 0).rate;
        for (li, l) in layouts.iter().enumerate() {
            let m = get(ci, li);
            // Strong: rate / rate(1×1); weak: the same per box.
            let speedup = m.rate / base;
            let eff = speedup / (l.ranks * l.threads) as f64;
            let (bytes, comm, ghosts, calls) = if l.ranks > 1 {
                (
                    format!("{:.3e}", max(&m.bytes) / m.steps),
                    format!("{:.1} %", 100.0 * max(&m.comm_s) / max(&m.step_s)),
                    format!("{}", max(&m.ghosts)),
                    format!("{:.1}", max(&m.calls) / m.steps),
                )
            } else {
                ("-".into(), "-".into(), "-".into(), "-".into())
            };
            let (lr, ratio) = if *case == MpiCase::Collisions && o.lammps && l.threads == 1 {
                let r = lmp[l.stack - 1][l.ranks - 1];
                (format!("{r:.4e}"), format!("{:.2}", m.rate / r))
            } else {
                ("-".into(), "-".into())
            };
            println!(
                "{:<11} {:<22} {:>14.4e} {:>8.2} {:>7} {:>12} {:>10} {:>8} {:>8} {:>14} {:>7}",
                case.tag(),
                format!(
                    "{} rank{} × {}t{}",
                    l.ranks,
                    if l.ranks > 1 { "s" } else { "" },
                    l.threads,
                    if l.stack > 1 { ", weak (2 boxes)" } else { "" }
                ),
                m.rate,
                speedup,
                format!("{:.0} %", 100.0 * eff),
                bytes,
                comm,
                ghosts,
                calls,
                lr,
                ratio
            );
        }
    }
    println!(
        "(rates: particle-steps per second of the slowest rank's timed steps; eff. = speedup / cores; per round: {})",
        all_rates
            .iter()
            .zip(cases)
            .map(|(c, case)| format!(
                "{}: {}",
                case.tag(),
                c.iter()
                    .map(|v| v
                        .iter()
                        .map(|r| format!("{r:.3e}"))
                        .collect::<Vec<_>>()
                        .join("/"))
                    .collect::<Vec<_>>()
                    .join(" ")
            ))
            .collect::<Vec<_>>()
            .join("; ")
    );
    for (ci, case) in cases.iter().enumerate() {
        let one = get(ci, 0);
        println!(
            "{} on 1 rank: step s {:.3}, forces+drift s {:.3}, tracers s {:.3}, builds s {:.3} ({} builds)",
            case.tag(),
            one.step_s[0],
            one.forces_s[0],
            one.pool_s[0],
            one.rebuild_s[0],
            one.builds
        );
        let two = get(ci, 2);
        println!(
            "{} on 2 ranks, per rank: particles {:?}, ghosts {:?}, step s {:?}, in collectives s {:?}, forces+drift s {:?}, tracers s {:?}, builds s {:?} ({} builds)",
            case.tag(),
            two.held,
            two.ghosts,
            round3(&two.step_s),
            round3(&two.comm_s),
            round3(&two.forces_s),
            round3(&two.pool_s),
            round3(&two.rebuild_s),
            two.builds
        );
    }
    model(o, &get(0, 0), &get(0, 2), &get(1, 0), &get(1, 2));
    Ok(())
}

fn round3(v: &[f64]) -> Vec<f64> {
    v.iter().map(|x| (x * 1000.0).round() / 1000.0).collect()
}

/// The fitted model of one workload: what one rank's step costs, what of
/// it every rank does in full, and what a rank exchanges per step.
#[derive(Debug, Clone, Copy)]
struct Fit {
    /// Divisible work per particle-step at one rank [s]: everything, the
    /// tracer pool included (each rank advances its share of the pool; the
    /// caches' fetches from the other shares are all-to-alls at the pool's
    /// rate, counted with the build calls and the bytes).
    per_particle: f64,
    /// Ghosts per rank at two ranks, per m² of cross-section [1/m²].
    ghosts_per_area: f64,
    /// Bytes a rank sends per ghost and step [B].
    bytes_per_ghost: f64,
    /// Calls per step at a list build's rate (the all-to-alls and
    /// all-gathers of the builds), beyond the four of every step [-].
    build_calls: f64,
    /// Extra work per ghost and step (packing, the force return, the pairs
    /// that cross a cut), fitted so that the model gives the measured
    /// two-rank step [s].
    per_ghost: f64,
}

impl Fit {
    fn new(one: &Measured, two: &Measured, area: f64) -> Self {
        let steps = one.steps;
        let n = one.particles;
        let t1 = one.step_s[0] / steps;
        let ghosts = max(&two.ghosts).max(1.0);
        let t2 = max(&two.step_s) / two.steps;
        let comm2 = max(&two.comm_s) / two.steps;
        let rest = (t2 - t1 / 2.0 - comm2).max(0.0);
        Fit {
            per_particle: t1 / n,
            ghosts_per_area: ghosts / area,
            bytes_per_ghost: max(&two.bytes) / two.steps / ghosts,
            build_calls: (max(&two.calls) / two.steps - STEP_CALLS).max(0.0),
            per_ghost: rest / ghosts,
        }
    }

    /// The time per step of `n` particles on `p` ranks of a box `lx` long
    /// with cross-section `area`, on an interconnect of latency `alpha` [s],
    /// per-peer post cost `o` [s] and bandwidth `beta` [B/s]. Ghosts: one
    /// layer of cells (cutoff + skin) on one side of each cut, as measured;
    /// a slab thinner than the layer reads it from several ranks. Every step
    /// exchanges the ghosts and their forces point to point with the
    /// neighbours (one latency each) and takes three all-reduces (a log P
    /// tree each); a build adds all-to-alls, priced at a log P tree plus a
    /// post per peer.
    fn step(&self, n: f64, p: f64, lx: f64, area: f64, net: (f64, f64, f64)) -> f64 {
        let (alpha, o, beta) = net;
        let width = lx / p;
        let slabs_read = (CELL / width).max(1.0);
        let ghosts = if p > 1.0 {
            self.ghosts_per_area * area * slabs_read
        } else {
            0.0
        };
        let tree = alpha * (p.log2().ceil() + 1.0);
        let latency = if p > 1.0 {
            2.0 * alpha * slabs_read.ceil() + 3.0 * tree + self.build_calls * (tree + o * (p - 1.0))
        } else {
            0.0
        };
        n * self.per_particle / p
            + ghosts * (self.per_ghost + self.bytes_per_ghost / beta)
            + latency
    }
}

/// The calls of every step: the ghosts out, their forces back, the sum and
/// the maximum of the agreement [-].
const STEP_CALLS: f64 = 4.0;

/// The width of the ghost layer: one cell of the list's grid, at least
/// 2r + skin [m] (r = 10 µm, skin 5 µm).
const CELL: f64 = 2.5e-5;

/// The communication model, fitted to the one-rank and two-rank runs, and
/// its prediction for a 1e7-sphere box at 16-256 ranks (docs/PARALLEL.md,
/// "What it costs at scale").
fn model(o: &MpiBench, c1: &Measured, c2: &Measured, a1: &Measured, a2: &Measured) {
    let [_, ly, lz] = box_lengths(1, o.smoke);
    let area_bench = ly * lz;
    println!();
    println!(
        "communication model (docs/PARALLEL.md): T(P) = N·t_div/P + G(P)·(t_ghost + b_ghost/β) + 2α + 3α(⌈log2 P⌉ + 1) + c_build·(α(⌈log2 P⌉ + 1) + o(P − 1))"
    );
    let fits: Vec<(&str, Fit)> = [("collisions", c1, c2), ("all", a1, a2)]
        .into_iter()
        .map(|(tag, one, two)| {
            let f = Fit::new(one, two, area_bench);
            println!(
                "  {tag}: t_div = {:.2} ns per particle-step (the tracer pool's share included); at 2 ranks G = {:.0} ghosts per rank, b_ghost = {:.1} B, c_build = {:.2} all-to-all calls per step (builds, the pool's cache fetches), t_ghost = {:.1} ns (fitted to the measured 2-rank step)",
                f.per_particle * 1e9,
                f.ghosts_per_area * area_bench,
                f.bytes_per_ghost,
                f.build_calls,
                f.per_ghost * 1e9
            );
            (tag, f)
        })
        .collect();
    let net = (o.latency, o.per_peer, o.bandwidth);
    println!(
        "prediction for 1e7 spheres at ρv = 0.2 (r = 10 µm): parallel efficiency T(1)/(P·T(P)), α = {:.1} µs, o = {:.2} µs, β = {:.1} GB/s",
        net.0 * 1e6,
        net.1 * 1e6,
        net.2 * 1e-9
    );
    let ranks = [16usize, 32, 64, 128, 256];
    println!(
        "  {:<34}{}",
        "workload, box",
        ranks
            .iter()
            .map(|p| format!("{:>9}", format!("P={p}")))
            .collect::<String>()
    );
    for (tag, f) in &fits {
        for (shape, lx, area) in [
            ("100 × 2 × 1 mm", 0.1f64, 0.002 * 0.001),
            ("21.5 × 4.3 × 2.15 mm", 0.0215, 0.0043 * 0.00215),
        ] {
            let n = 1e7;
            let t1 = f.step(n, 1.0, lx, area, net);
            let mut cells = String::new();
            let mut thin = None;
            for &p in &ranks {
                let pf = p as f64;
                if thin.is_none() && lx / pf < 4.0 * CELL {
                    thin = Some(p);
                }
                let e = t1 / (pf * f.step(n, pf, lx, area, net));
                cells.push_str(&format!("{:>9}", format!("{:.0} %", 100.0 * e)));
            }
            println!(
                "  {:<34}{cells}{}",
                format!("{tag}, {shape}"),
                match thin {
                    Some(p) => format!("  (slabs under 4 cells from P = {p})"),
                    None => String::new(),
                }
            );
        }
    }
}
