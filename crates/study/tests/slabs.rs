//! A run split into slabs along x over 2 and 3 ranks (in-process ranks,
//! `ThreadComm`; the same engine code runs under MPI) gives the state of one
//! process bit for bit: every particle's position and velocity in the same
//! global order, the neighbour list, the contact statistics — with
//! collisions, drag, the tracer pool, a streaming mean flow and walls, in 2D
//! and 3D, at 1 and 2 threads per rank.

use ductmix_core::comm::{Communicator, ThreadComm};
use ductmix_dem::world::World;
use ductmix_scene::{load_scene_file, resolve};
use ductmix_study::build::world_with_duct;
use std::path::PathBuf;
use std::sync::Arc;

#[path = "common/duct_scene.rs"]
mod duct_scene;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The world of the periodic clustering scene with `set` applied.
fn world<const D: usize>(set: &[&str]) -> World<D> {
    scene_world("configs/clustering-periodic-2d.toml", set)
}

/// The world of the scene file `rel` (from the repository's root) with
/// `set` applied.
fn scene_world<const D: usize>(rel: &str, set: &[&str]) -> World<D> {
    let path = root().join(rel);
    let overrides: Vec<String> = set.iter().map(|s| s.to_string()).collect();
    let scene = load_scene_file(&path, &overrides).unwrap_or_else(|e| panic!("{e}"));
    let r = resolve(&scene, path.parent()).unwrap_or_else(|e| panic!("{e}"));
    world_with_duct::<D>(&r, None).unwrap()
}

/// Everything one process holds that the slabs must reproduce, as bits.
fn fingerprint<const D: usize>(w: &World<D>) -> Vec<u64> {
    let mut v = vec![w.step, w.time.to_bits(), w.nbr.builds, w.p.len() as u64];
    for i in 0..w.p.len() {
        v.push(w.p.id[i]);
        v.extend(w.p.x[i].iter().map(|c| c.to_bits()));
        v.extend(w.p.v[i].iter().map(|c| c.to_bits()));
        v.push(w.p.tracer[i] as u64);
        v.push(w.p.binds[i] as u64);
    }
    v.extend(w.nbr.start.iter().map(|&s| s as u64));
    v.extend(w.nbr.index.iter().map(|&s| s as u64));
    let c = &w.contacts;
    v.extend([
        c.contact_sum.to_bits(),
        c.particle_sum.to_bits(),
        c.max_overlap_ratio.to_bits(),
        c.onsets.count.to_bits(),
        c.onsets.normal_speed_sum.to_bits(),
        c.onsets.speed_sum.to_bits(),
    ]);
    v.extend(c.overlap_hist.iter().copied());
    v
}

/// `steps` steps on `ranks` in-process ranks of `threads` threads each;
/// the gathered world's fingerprint.
fn split_run<const D: usize>(set: &[&str], steps: u64, ranks: usize, threads: usize) -> Vec<u64> {
    let comms = ThreadComm::group(ranks);
    let out = std::thread::scope(|s| {
        let hs: Vec<_> = comms
            .into_iter()
            .map(|c| {
                s.spawn(move || {
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .build()
                        .unwrap();
                    pool.install(|| {
                        let comm: Arc<dyn Communicator> = Arc::new(c);
                        let mut w = world::<D>(set).split(comm).unwrap();
                        w.advance(steps).unwrap();
                        let (owned, ghosts) = w.slab_counts().unwrap();
                        let (rank, ranks) = w.rank_of();
                        // Every rank holds a share; all but the last read
                        // ghosts (the pairs across the cuts are computed).
                        assert!(owned > 0, "rank {rank} holds nothing");
                        assert!(
                            rank + 1 == ranks || ghosts > 0,
                            "rank {rank} of {ranks} reads no ghosts"
                        );
                        eprintln!("{D}D rank {rank}/{ranks}: {owned} particles, {ghosts} ghosts");
                        // Without entries and exits every share keeps its
                        // count: the cuts follow the particles at every build.
                        let b = w.balance().unwrap();
                        assert!(b.builds >= 3 && b.rebalances == 0, "{b:?}");
                        w.gather().map(|g| fingerprint(&g))
                    })
                })
            })
            .collect();
        hs.into_iter()
            .map(|h| h.join().unwrap())
            .collect::<Vec<_>>()
    });
    out.into_iter().flatten().next().expect("rank 0 gathers")
}

fn serial<const D: usize>(set: &[&str], steps: u64) -> Vec<u64> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    pool.install(|| {
        let mut w = world::<D>(set);
        w.advance(steps).unwrap();
        fingerprint(&w)
    })
}

fn check<const D: usize>(set: &[&str], steps: u64) {
    let reference = serial::<D>(set, steps);
    let builds = reference[2];
    assert!(
        builds >= 3,
        "{D}D: the test needs several list builds ({builds})"
    );
    for (ranks, threads) in [(2, 1), (3, 1), (2, 2)] {
        let got = split_run::<D>(set, steps, ranks, threads);
        assert_eq!(
            got.len(),
            reference.len(),
            "{D}D, {ranks} ranks × {threads} threads: sizes"
        );
        let first = got.iter().zip(&reference).position(|(a, b)| a != b);
        assert!(
            first.is_none(),
            "{D}D, {ranks} ranks × {threads} threads: the state differs from one process at word {first:?}"
        );
    }
}

#[test]
fn two_and_three_ranks_give_the_state_of_one_process_2d() {
    // All effects, the particles streaming at 0.5 m/s past walls in y.
    check::<2>(
        &[
            "effects.mean_flow.velocity=0.5",
            "domain.faces.y_min=\"wall\"",
            "domain.faces.y_max=\"wall\"",
        ],
        1500,
    );
}

#[test]
fn two_and_three_ranks_give_the_state_of_one_process_3d() {
    check::<3>(
        &[
            "dimension=3",
            "domain.length=[0.0012, 0.0004, 0.00025]",
            "domain.faces.z_min=\"periodic\"",
            "domain.faces.z_max=\"periodic\"",
            "effects.mean_flow.velocity=0.5",
        ],
        800,
    );
}

/// The whole `run` pipeline (observers, analysis, files) on 2 and 3
/// in-process ranks writes the summary and every table that one process
/// writes, byte for byte (bar the wall-clock figures).
#[test]
fn a_split_run_writes_the_files_of_one_process() {
    use ductmix_study::{RunControl, RunOptions, run_scene};
    let scene = root().join("configs/clustering-periodic-2d.toml");
    let set = vec![
        "time.duration=0.0015".to_string(),
        "effects.mean_flow.velocity=0.5".to_string(),
        "output.snapshots=1".to_string(),
    ];
    let base = std::env::temp_dir().join(format!("ductmix-slabs-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    let opts = |dir: &str| RunOptions {
        scene: Some(scene.clone()),
        out: Some(base.join(dir)),
        set: set.clone(),
        ..Default::default()
    };
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    one.install(|| run_scene(&opts("one"), &RunControl::unattended()).unwrap());
    for ranks in [2, 3] {
        let name = format!("ranks{ranks}");
        run_split(ranks, &opts(&name));
        let files = compared_files(&base.join("one"));
        assert!(files.len() >= 5, "{files:?}");
        same_files(
            &base.join("one"),
            &base.join(&name),
            &format!("{ranks} ranks"),
        );
        // The manifest says what each rank held and exchanged: the shares
        // add up to the particles, every rank sent messages.
        let m: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(base.join(&name).join("manifest.json")).unwrap(),
        )
        .unwrap();
        let per = m["ranks"]["per_rank"].as_array().expect("per-rank figures");
        assert_eq!(per.len(), ranks);
        let held: f64 = per.iter().map(|r| r["particles"].as_f64().unwrap()).sum();
        let summary: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(base.join("one").join("summary.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(held, summary["particles_mean"].as_f64().unwrap(), "{m}");
        assert!(
            per.iter().all(|r| r["bytes_sent"].as_f64().unwrap() > 0.0),
            "{m}"
        );
        assert_eq!(
            per[ranks - 1]["ghosts"].as_f64(),
            Some(0.0),
            "the last rank reads none"
        );
    }
    let _ = std::fs::remove_dir_all(&base);
}

/// The paper's channel: particles enter from the reservoir through the
/// inflow face (on the first ranks, the reservoir refilled by the last) and
/// leave through the outflow face (on the last). On 2 and 3 ranks the run
/// writes the tables and summary of one process, with the entries and exits
/// counted once.
#[test]
fn a_split_channel_with_inflow_and_outflow_writes_the_files_of_one_process() {
    use ductmix_study::{RunControl, RunOptions, run_scene};
    let scene = root().join("configs/quickstart.toml");
    let set = vec![
        "domain.length=[0.004, 0.002]".to_string(),
        "time.transits=0.8".to_string(),
        "time.scheme=\"fixed\"".to_string(),
        "analysis.warmup_transits=0.3".to_string(),
        "analysis.slices=8".to_string(),
    ];
    let base = std::env::temp_dir().join(format!("ductmix-slabs-channel-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    let opts = |dir: &str| RunOptions {
        scene: Some(scene.clone()),
        out: Some(base.join(dir)),
        set: set.clone(),
        ..Default::default()
    };
    one_thread(|| run_scene(&opts("one"), &RunControl::unattended()).unwrap());
    let summary = |dir: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(base.join(dir).join("summary.json")).unwrap())
            .unwrap()
    };
    let s1 = summary("one");
    // The run is a channel: particles entered and left.
    assert!(
        s1["inserted"].as_f64().unwrap() > 100.0,
        "{}",
        s1["inserted"]
    );
    assert!(s1["removed"].as_f64().unwrap() > 100.0, "{}", s1["removed"]);
    on_two_and_three_ranks_as_one_process(&base, opts, "channel");
}

/// The cuts of a channel follow its particles (a rank keeps what it held;
/// the entries, exits and face crossings migrate) until the counts drift
/// beyond the threshold: rank 0 gains the particles that enter, the last rank
/// loses those that leave, and the cuts are then balanced anew. The split run
/// stays the state of one process throughout.
#[test]
fn the_cuts_of_a_channel_follow_its_particles_until_the_counts_drift() {
    let set = ["domain.length=[0.004, 0.002]", "time.scheme=\"fixed\""];
    let steps = 6000;
    let reference = one_thread(|| {
        let mut w = scene_world::<2>("configs/quickstart.toml", &set);
        w.advance(steps).unwrap();
        fingerprint(&w)
    });
    let got = on_world_ranks(2, |comm| {
        let mut w = scene_world::<2>("configs/quickstart.toml", &set)
            .split(comm)
            .unwrap();
        w.advance(steps).unwrap();
        let b = w.balance().unwrap();
        let (owned, _) = w.slab_counts().unwrap();
        eprintln!("rank {:?}: {b:?}, {owned} particles", w.rank_of());
        (b, owned, w.gather().map(|g| fingerprint(&g)))
    });
    assert_eq!(got[0].0.builds, got[1].0.builds);
    assert_eq!(got[0].0.rebalances, got[1].0.rebalances);
    let b = got[0].0;
    assert!(
        b.builds >= 10 && b.rebalances >= 1 && b.rebalances < b.builds,
        "the cuts should mostly follow the particles and move now and then: {b:?}"
    );
    let first = got[0]
        .2
        .as_ref()
        .unwrap()
        .iter()
        .zip(&reference)
        .position(|(a, b)| a != b);
    assert!(
        first.is_none(),
        "the state differs from one process at word {first:?}"
    );
}

/// A sweep whose cases each take all the ranks (`mpirun -np N ductmix sweep
/// run ...`): every case is split, rank 0 writes the folder, and the cases
/// hold the files of the same sweep run by one process.
#[test]
fn a_sweep_over_ranks_writes_the_cases_of_one_process() {
    use ductmix_study::{RunControl, sweep};
    let base = std::env::temp_dir().join(format!("ductmix-slabs-sweep-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    std::fs::create_dir_all(&base).unwrap();
    let file = base.join("sweep.toml");
    std::fs::write(
        &file,
        format!(
            "base = {:?}\n[axes]\nseed = [1, 2]\n[set]\n\"time.duration\" = 0.001\n\"effects.mean_flow.velocity\" = 0.5\n",
            root().join("configs/clustering-periodic-2d.toml").display().to_string()
        ),
    )
    .unwrap();
    one_thread(|| sweep::run_shard(&file, &base.join("one"), (0, 1), &RunControl::unattended()))
        .unwrap();
    let comms = ThreadComm::group(2);
    std::thread::scope(|s| {
        let hs: Vec<_> = comms
            .into_iter()
            .map(|c| {
                let (file, out) = (file.clone(), base.join("two"));
                s.spawn(move || {
                    let comm: Arc<dyn Communicator> = Arc::new(c);
                    let ctl = RunControl {
                        ranks: Some(&comm),
                        ..RunControl::unattended()
                    };
                    one_thread(|| sweep::run_shard(&file, &out, (0, 1), &ctl)).unwrap()
                })
            })
            .collect();
        for h in hs {
            h.join().unwrap();
        }
    });
    let cases = |d: &str| -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(base.join(d).join("cases"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    };
    assert_eq!(cases("one").len(), 2);
    assert_eq!(cases("one"), cases("two"));
    for c in cases("one") {
        let (a, b) = (
            base.join("one/cases").join(&c),
            base.join("two/cases").join(&c),
        );
        same_files(&a, &b, &format!("sweep case {c} on 2 ranks"));
        let m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(b.join("manifest.json")).unwrap())
                .unwrap();
        assert_eq!(
            m["ranks"]["per_rank"].as_array().map(|v| v.len()),
            Some(2),
            "{c}: split over 2 ranks"
        );
    }
    let _ = std::fs::remove_dir_all(&base);
}

/// `run_scene(o)` on `ranks` in-process ranks of one thread each; it must
/// finish on every rank.
fn run_split(ranks: usize, o: &ductmix_study::RunOptions) {
    if let Err(e) = on_ranks(ranks, o, u64::MAX) {
        panic!("{ranks} ranks: {e}");
    }
}

/// Raises its flag once the run reaches step `.0` (a stop request).
struct StopAt<'a>(u64, &'a std::sync::atomic::AtomicBool);

impl ductmix_study::ProgressSink for StopAt<'_> {
    fn tick(&self, phase: &str, done: u64, _total: u64) {
        if phase == "run" && done >= self.0 {
            self.1.store(true, std::sync::atomic::Ordering::Relaxed);
        }
    }
}

/// `run_scene(o)` on `ranks` in-process ranks of one thread each (one
/// process for 1), every rank asked to stop once it reaches step `stop_at`
/// (`u64::MAX`: never); the first rank's error, if any rank failed.
fn on_ranks(ranks: usize, o: &ductmix_study::RunOptions, stop_at: u64) -> Result<(), String> {
    use ductmix_study::{RunControl, run_scene};
    let comms = ThreadComm::group(ranks);
    std::thread::scope(|s| {
        let hs: Vec<_> = comms
            .into_iter()
            .map(|c| {
                let o = o.clone();
                s.spawn(move || {
                    let flag = std::sync::atomic::AtomicBool::new(false);
                    let sink = StopAt(stop_at, &flag);
                    let comm: Arc<dyn Communicator> = Arc::new(c);
                    let ctl = RunControl {
                        stop: &flag,
                        progress: &sink,
                        ranks: (ranks > 1).then_some(&comm),
                        ..RunControl::unattended()
                    };
                    one_thread(|| run_scene(&o, &ctl).map(|_| ()).map_err(|e| e.to_string()))
                })
            })
            .collect();
        hs.into_iter()
            .map(|h| h.join().unwrap())
            .collect::<Vec<_>>()
            .into_iter()
            .collect::<Result<(), String>>()
    })
}

/// `f` on `ranks` in-process ranks of one thread each; their results in
/// rank order.
fn on_world_ranks<R: Send>(ranks: usize, f: impl Fn(Arc<dyn Communicator>) -> R + Sync) -> Vec<R> {
    let comms = ThreadComm::group(ranks);
    std::thread::scope(|s| {
        let hs: Vec<_> = comms
            .into_iter()
            .map(|c| {
                let f = &f;
                s.spawn(move || one_thread(|| f(Arc::new(c))))
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    })
}

fn one_thread<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(f)
}

/// Every table and the summary of run directory `b` equal those of `a`
/// (the summary bar its wall-clock figures).
fn same_files(a: &std::path::Path, b: &std::path::Path, what: &str) {
    for f in compared_files(a) {
        let x = std::fs::read_to_string(a.join(&f)).unwrap();
        let y = std::fs::read_to_string(b.join(&f)).unwrap_or_else(|e| panic!("{what}: {f}: {e}"));
        if f == "summary.json" {
            let strip = |t: &str| {
                let mut v: serde_json::Value = serde_json::from_str(t).unwrap();
                for k in [
                    "wall_time_s",
                    "particle_steps_per_second",
                    "tracer_wall_time_s",
                ] {
                    v.as_object_mut().unwrap().remove(k);
                }
                // The mean flow's share of its time in factorisations.
                if let Some(f) = v.get_mut("mean_flow").and_then(|f| f.as_object_mut()) {
                    f.remove("factorisation_share");
                }
                v
            };
            assert_eq!(strip(&x), strip(&y), "{what}: summary.json differs");
        } else {
            assert!(x == y, "{what}: {f} differs");
        }
    }
}

/// The CSV tables and the summary of a run directory.
fn compared_files(dir: &std::path::Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".csv") || n == "summary.json")
        .collect();
    v.sort();
    v
}

/// A duct scene: the k-ε mean flow with a wall, particle-bound tracers,
/// collisions, insertion at the local rate through the inflow face (the
/// ranks agree on where, the last one stores) and the outflow flux
/// (counted by each rank, added up). On 2 and 3 ranks it writes the tables
/// and summary of one process.
#[test]
fn a_split_duct_writes_the_files_of_one_process() {
    use ductmix_study::{RunControl, RunOptions, run_scene};
    let base = std::env::temp_dir().join(format!("ductmix-slabs-duct-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    std::fs::create_dir_all(&base).unwrap();
    let scene = duct_scene::scene(&base, "k-epsilon", true);
    let set: Vec<String> = [
        "time.transits=1.5",
        "time.scheme=\"fixed\"",
        "analysis.warmup_transits=0.5",
        "particles.volume_fraction=0.05",
        "effects.collisions.stiffness=1.0",
        "effects.collisions.damping=1e-6",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let opts = |dir: &str| RunOptions {
        scene: Some(scene.clone()),
        out: Some(base.join(dir)),
        set: set.clone(),
        ..Default::default()
    };
    one_thread(|| run_scene(&opts("one"), &RunControl::unattended()).unwrap());
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(base.join("one").join("summary.json")).unwrap(),
    )
    .unwrap();
    assert!(summary["inserted"].as_u64().unwrap() > 50, "{summary}");
    assert!(
        summary["outflow_flux_ratio"].as_f64().unwrap() > 0.5,
        "{summary}"
    );
    on_two_and_three_ranks_as_one_process(&base, opts, "duct");
}

/// The run `opts(name)` on 2 and 3 ranks writes the files of the one
/// process in `base/one`; `base` is removed after.
fn on_two_and_three_ranks_as_one_process(
    base: &std::path::Path,
    opts: impl Fn(&str) -> ductmix_study::RunOptions,
    tag: &str,
) {
    for ranks in [2, 3] {
        let name = format!("ranks{ranks}");
        run_split(ranks, &opts(&name));
        same_files(
            &base.join("one"),
            &base.join(&name),
            &format!("{tag}, {ranks} ranks"),
        );
    }
    let _ = std::fs::remove_dir_all(base);
}

/// A world split between two list builds (as a checkpoint resumed at
/// another rank count is) keeps its list and goes on as one process would.
#[test]
fn a_world_split_between_builds_goes_on_as_one_process() {
    let set = [
        "effects.mean_flow.velocity=0.5",
        "domain.faces.y_min=\"wall\"",
        "domain.faces.y_max=\"wall\"",
    ];
    let start = one_thread(|| {
        let mut w = world::<2>(&set);
        w.advance(700).unwrap();
        w
    });
    let reference = one_thread(|| {
        let mut w = start.clone();
        w.advance(900).unwrap();
        fingerprint(&w)
    });
    for ranks in [2, 3] {
        let comms = ThreadComm::group(ranks);
        let got = std::thread::scope(|s| {
            let hs: Vec<_> = comms
                .into_iter()
                .map(|c| {
                    let w = start.clone();
                    s.spawn(move || {
                        one_thread(|| {
                            let comm: Arc<dyn Communicator> = Arc::new(c);
                            let builds = w.nbr.builds;
                            let mut w = w.split(comm).unwrap();
                            w.advance(900).unwrap();
                            assert!(
                                w.nbr.builds > builds,
                                "the test needs builds after the split"
                            );
                            w.gather().map(|g| fingerprint(&g))
                        })
                    })
                })
                .collect();
            hs.into_iter()
                .filter_map(|h| h.join().unwrap())
                .next()
                .unwrap()
        });
        let first = got.iter().zip(&reference).position(|(a, b)| a != b);
        assert!(
            got.len() == reference.len() && first.is_none(),
            "{ranks} ranks: the state differs from one process at word {first:?}"
        );
    }
}

/// A run stopped on 2 ranks and resumed from its checkpoint on 3 (and one
/// stopped in one process and resumed on 2) ends with the files of the run
/// that never stopped.
#[test]
fn a_run_resumes_at_another_rank_count() {
    let scene = root().join("configs/clustering-periodic-2d.toml");
    let set = vec![
        "time.duration=0.0015".to_string(),
        "effects.mean_flow.velocity=0.5".to_string(),
    ];
    resumes_at_another_rank_count(&scene, &set, 1500, "box");
}

/// The same for the paper's channel: its checkpoint holds particles removed
/// at the outflow since the last build, and the reservoir's state.
#[test]
fn a_channel_resumes_at_another_rank_count() {
    let scene = root().join("configs/quickstart.toml");
    let set = vec![
        "domain.length=[0.004, 0.002]".to_string(),
        "time.transits=0.5".to_string(),
        "time.scheme=\"fixed\"".to_string(),
        "analysis.warmup_transits=0.2".to_string(),
        "analysis.slices=8".to_string(),
    ];
    resumes_at_another_rank_count(&scene, &set, 700, "channel");
}

/// A run stopped at step `stop_at` on 2 ranks and resumed on 3, and one
/// stopped in one process and resumed on 2, end with the files of the run
/// that never stopped.
fn resumes_at_another_rank_count(scene: &std::path::Path, set: &[String], stop_at: u64, tag: &str) {
    use ductmix_study::{RunControl, RunOptions, run_scene};
    let base = std::env::temp_dir().join(format!("ductmix-resume-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    let fresh = |dir: &str| RunOptions {
        scene: Some(scene.to_path_buf()),
        out: Some(base.join(dir)),
        set: set.to_vec(),
        ..Default::default()
    };
    let resumed = |dir: &str| RunOptions {
        resume: Some(base.join(dir)),
        ..Default::default()
    };
    one_thread(|| run_scene(&fresh("whole"), &RunControl::unattended()).unwrap());
    for (first, second, dir) in [(2, 3, "two-then-three"), (1, 2, "one-then-two")] {
        assert!(
            on_ranks(first, &fresh(dir), stop_at).is_err(),
            "{tag}, {dir}: the first part must stop"
        );
        assert!(
            base.join(dir).join("checkpoint.bin").exists(),
            "{tag}, {dir}: no checkpoint"
        );
        let parts = checkpoint_parts(&base.join(dir));
        if first > 1 {
            // One part per rank, named by the index (kind 3).
            assert_eq!(parts.len(), first, "{tag}, {dir}: {parts:?}");
            let index = std::fs::read(base.join(dir).join("checkpoint.bin")).unwrap();
            assert_eq!(index[12], 3, "{tag}, {dir}: the checkpoint is an index");
            incomplete_checkpoints_are_refused(&base.join(dir), &parts, tag);
        } else {
            assert!(parts.is_empty(), "{tag}, {dir}: {parts:?}");
        }
        assert!(
            on_ranks(second, &resumed(dir), u64::MAX).is_ok(),
            "{tag}, {dir}: the resumed part must finish"
        );
        same_files(
            &base.join("whole"),
            &base.join(dir),
            &format!("{tag}, {dir}"),
        );
        assert!(
            checkpoint_parts(&base.join(dir)).is_empty()
                && !base.join(dir).join("checkpoint.bin").exists(),
            "{tag}, {dir}: a finished run keeps no checkpoint"
        );
    }
    let _ = std::fs::remove_dir_all(&base);
}

/// The part files of a run directory's checkpoint.
fn checkpoint_parts(dir: &std::path::Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("checkpoint.") && n.ends_with(".part"))
        .collect();
    v.sort();
    v
}

/// A split checkpoint with a part missing, damaged or taken from another
/// checkpoint is refused with the part named, never resumed (on copies of
/// the run directory `dir`).
fn incomplete_checkpoints_are_refused(dir: &std::path::Path, parts: &[String], tag: &str) {
    use ductmix_study::{RunControl, RunOptions, run_scene};
    let copy = |name: &str| {
        let c = dir.with_file_name(format!(
            "{name}-{}",
            dir.file_name().unwrap().to_string_lossy()
        ));
        let _ = std::fs::remove_dir_all(&c);
        std::fs::create_dir_all(&c).unwrap();
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            if e.path().is_file() {
                std::fs::copy(e.path(), c.join(e.file_name())).unwrap();
            }
        }
        c
    };
    let last = parts.last().unwrap();
    let missing = copy("missing");
    std::fs::remove_file(missing.join(last)).unwrap();
    let damaged = copy("damaged");
    let mut b = std::fs::read(damaged.join(last)).unwrap();
    let k = b.len() / 2;
    b[k] ^= 1;
    std::fs::write(damaged.join(last), &b).unwrap();
    // The other part of the same checkpoint under this part's name: a
    // whole file, but not the one the index names.
    let swapped = copy("swapped");
    std::fs::copy(dir.join(&parts[0]), swapped.join(last)).unwrap();
    for (d, why) in [
        (&missing, "cannot be read"),
        (&damaged, "is damaged"),
        (&swapped, "is not the one the index names"),
    ] {
        let o = RunOptions {
            resume: Some(d.clone()),
            ..Default::default()
        };
        let e = run_scene(&o, &RunControl::unattended()).unwrap_err();
        let m = e.to_string();
        assert!(
            m.contains(&format!("part {} of the checkpoint", parts.len() - 1))
                && m.contains(why)
                && m.contains("incomplete"),
            "{tag}: {m}"
        );
        assert_eq!(e.code(), 2, "{tag}: {m}");
        let _ = std::fs::remove_dir_all(d);
    }
}

/// A numerical failure on one rank stops every rank with the report one
/// process gives (the same step, time and quantity; the entity names the
/// rank), instead of leaving the others waiting.
#[test]
fn a_failure_on_one_rank_stops_every_rank_with_the_same_report() {
    let set = [
        "effects.mean_flow.velocity=0.5",
        "domain.faces.y_min=\"wall\"",
        "domain.faces.y_max=\"wall\"",
    ];
    // One particle thrown at 40 m/s (the list's approach check stops it,
    // on every rank alike) and one with a non-finite velocity (found by the
    // drift of the rank that holds it, then agreed).
    for (case, v) in [("thrown", [0.0, 40.0]), ("non-finite", [f64::NAN, 0.0])] {
        let start = || {
            let mut w = world::<2>(&set);
            let k = w.p.len() / 2;
            w.p.v[k] = ductmix_core::space::Vect::<2>::from(v);
            w
        };
        let serial = one_thread(|| start().advance(3000).expect_err("the run must fail"));
        for ranks in [2, 3] {
            let errs = on_world_ranks(ranks, |comm| {
                start()
                    .split(comm)
                    .unwrap()
                    .advance(3000)
                    .expect_err("split")
            });
            for e in &errs {
                assert_eq!(e, &errs[0], "{ranks} ranks: the ranks report differently");
                assert_eq!(
                    (e.step, e.time.to_bits()),
                    (serial.step, serial.time.to_bits())
                );
                assert_eq!(e.quantity, serial.quantity, "{ranks} ranks");
                let named = e.entity.starts_with(&serial.entity) && e.entity.contains("(on rank ");
                assert!(
                    e.entity == serial.entity || named,
                    "{case}, {ranks} ranks: {} against {}",
                    e.entity,
                    serial.entity
                );
                if case == "non-finite" {
                    assert!(named, "{case}: the rank is not named: {}", e.entity);
                }
            }
        }
    }
}
