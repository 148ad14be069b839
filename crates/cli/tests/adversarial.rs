//! The adversarial campaign's classes (bad values, environment, sweeps) as a
//! table: what is given, the exit code it must end with, the words its
//! message must hold, and how long it may take (a hang is a failure, not a
//! slow test: every row is refused before any work, in well under a
//! second). New classes are added as rows.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn configs() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../configs")
}

/// One trial.
struct Trial {
    what: &'static str,
    args: Vec<String>,
    env: Vec<(&'static str, &'static str)>,
    code: i32,
    words: &'static [&'static str],
    seconds: f64,
}

/// A trial with no environment of its own and ten seconds to end.
fn refused(what: &'static str, args: Vec<String>, words: &'static [&'static str]) -> Trial {
    Trial {
        what,
        args,
        env: vec![],
        code: 2,
        words,
        seconds: 10.0,
    }
}

fn run(t: &Trial) -> (Option<i32>, String, f64) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_ductmix"));
    c.args(&t.args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    c.env_remove("SLURM_ARRAY_TASK_ID")
        .env_remove("SLURM_ARRAY_TASK_COUNT")
        .env_remove("SLURM_ARRAY_TASK_MIN");
    for (k, v) in &t.env {
        c.env(k, v);
    }
    let start = Instant::now();
    let mut child = c.spawn().unwrap();
    // The pipes are drained while the child runs (a full pipe would block it).
    let drain = |mut r: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut b = Vec::new();
            let _ = r.read_to_end(&mut b);
            String::from_utf8_lossy(&b).into_owned()
        })
    };
    let out = drain(Box::new(child.stdout.take().unwrap()));
    let err = drain(Box::new(child.stderr.take().unwrap()));
    let limit = Duration::from_secs_f64(t.seconds);
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let text = out.join().unwrap() + &err.join().unwrap();
            return (status.code(), text, start.elapsed().as_secs_f64());
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            return (
                None,
                "(killed: over its time)".into(),
                start.elapsed().as_secs_f64(),
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn check_scene(set: &[&str]) -> Vec<String> {
    let mut a = vec![
        "check".to_string(),
        configs().join("quickstart.toml").display().to_string(),
    ];
    for s in set {
        a.push("--set".into());
        a.push(s.to_string());
    }
    a
}

fn write(dir: &Path, name: &str, text: &str) -> String {
    std::fs::create_dir_all(dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.display().to_string()
}

#[test]
fn every_class_ends_with_its_exit_code_and_words_in_time() {
    let dir = std::env::temp_dir().join(format!("ductmix-adversarial-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let base = configs().join("quickstart.toml").display().to_string();
    let sweep = |axes: &str| {
        format!("base = {base:?}\n[axes]\n{axes}\n[set]\n\"domain.length\" = [0.002, 0.0005]\n")
    };
    // 16 axes of 16 values: 2^64 cases, which wrapped to 0.
    let many: String = (0..16)
        .map(|k| {
            format!(
                "\"analysis.boxes_{k}\" = [{}]\n",
                (1..=16)
                    .map(|v| v.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })
        .collect();
    let huge = write(&dir, "huge.toml", &sweep(&many));
    let rejected = write(
        &dir,
        "rejected.toml",
        &sweep("\"particles.volume_fraction\" = [0.2, 0.95]"),
    );
    let plain = write(&dir, "plain.toml", &sweep("seed = [1, 2]"));
    let out = dir.join("out").display().to_string();
    let sweep_run = |file: &str| {
        vec![
            "sweep".into(),
            "run".into(),
            file.to_string(),
            "--out".into(),
            out.clone(),
        ]
    };
    let long_name = format!("name=\"{}\"", "n".repeat(50_000));
    let trials = vec![
        refused(
            "a dashpot far above its stability limit",
            check_scene(&["effects.collisions.damping=1e3"]),
            &["effects.collisions.damping", "stability limit", "1.5859e-5"],
        ),
        refused(
            "a warm-up of 1e308 transits (spun at step 4 forever)",
            check_scene(&["analysis.warmup_transits=1e308"]),
            &["analysis.warmup_transits", "beyond what one run can do"],
        ),
        Trial {
            what: "a warm-up as long as the run (0 ± 0 with R² = 1): a warning, no statistic",
            args: vec![
                "run".into(),
                base.clone(),
                "--out".into(),
                dir.join("no-samples").display().to_string(),
                "--set".into(),
                "domain.length=[0.002, 0.0005]".into(),
                "--set".into(),
                "analysis.warmup_transits=1".into(),
                "--set".into(),
                "time.transits=0.5".into(),
            ],
            env: vec![],
            code: 0,
            words: &[
                "no analysis sample will be taken",
                "dΛ/dx: no data (0 samples",
            ],
            seconds: 60.0,
        },
        refused(
            "a control character in the name (SVG not well-formed)",
            check_scene(&["name=\"a\\u0007b\""]),
            &["`name`", "control character U+0007"],
        ),
        refused(
            "a 50 kB name (copied into every figure)",
            check_scene(&[&long_name]),
            &["`name`", "more than 200"],
        ),
        refused(
            "flow.r_lambda = 1e9 (blamed on time.step, which the user did not set)",
            check_scene(&["flow.r_lambda=1e9"]),
            &["`flow.r_lambda` = 1e9", "crosses the box"],
        ),
        Trial {
            what: "time.duration on a scene with transits (refused: both given)",
            args: check_scene(&["time.duration=1e-3"]),
            env: vec![],
            code: 0,
            words: &["duration 1.0000e-3 s = 2540 steps"],
            seconds: 10.0,
        },
        Trial {
            what: "an effect switched off by --set (no such key)",
            args: check_scene(&["effects.turbulence=off", "effects.collisions=false"]),
            env: vec![],
            code: 0,
            words: &["effects on:\n  - drag: quadratic, C_D = 0.45\n  - mean flow: uniform"],
            seconds: 10.0,
        },
        refused(
            "a max_step_ratio with the fixed scheme",
            check_scene(&["time.scheme=\"fixed\"", "time.max_step_ratio=10"]),
            &["time.max_step_ratio", "\"auto\" only"],
        ),
        refused(
            "16 axes of 16 values (wrapped to 0 cases, exit 0)",
            vec!["sweep".into(), "plan".into(), huge.clone()],
            &["more than 100,000", "16 × 16"],
        ),
        Trial {
            what: "an axis value the scene refuses (found at run time, exit 3)",
            args: vec!["sweep".into(), "plan".into(), rejected.clone()],
            env: vec![],
            code: 2,
            words: &[
                "case 1",
                "particles.volume_fraction=0.95",
                "particles.volume_fraction",
            ],
            seconds: 10.0,
        },
        Trial {
            what: "SLURM_ARRAY_TASK_ID = garbage (fell back to shard 0/1)",
            args: sweep_run(&plain),
            env: vec![
                ("SLURM_ARRAY_TASK_ID", "garbage"),
                ("SLURM_ARRAY_TASK_COUNT", "2"),
            ],
            code: 2,
            words: &["SLURM_ARRAY_TASK_ID", "garbage"],
            seconds: 10.0,
        },
        Trial {
            what: "SLURM_ARRAY_TASK_ID without a count (fell back to shard 0/1)",
            args: sweep_run(&plain),
            env: vec![("SLURM_ARRAY_TASK_ID", "1")],
            code: 2,
            words: &["SLURM_ARRAY_TASK_COUNT is not"],
            seconds: 10.0,
        },
        Trial {
            what: "SLURM_ARRAY_TASK_COUNT = 0",
            args: sweep_run(&plain),
            env: vec![
                ("SLURM_ARRAY_TASK_ID", "0"),
                ("SLURM_ARRAY_TASK_COUNT", "0"),
            ],
            code: 2,
            words: &["SLURM_ARRAY_TASK_COUNT = 0"],
            seconds: 10.0,
        },
    ];
    // LAMMPS data files: a good one, and one fault each.
    let atoms = |lines: &[&str]| {
        format!(
            "LAMMPS data\n\n{} atoms\n2 atom types\n\n0 1e-3 xlo xhi\n0 5e-4 ylo yhi\n-1e-5 1e-5 zlo zhi\n\nAtoms # sphere\n\n{}\n",
            lines.len(),
            lines.join("\n")
        )
    };
    let a1 = "1 1 2e-5 3000 2e-4 2e-4 0";
    let a2 = "2 2 2e-5 3000 6e-4 3e-4 0";
    let data_files: Vec<(&str, String, &[&str])> = vec![
        ("good", atoms(&[a1, a2]), &[]),
        (
            "an atom outside the box",
            atoms(&[a1, "2 2 2e-5 3000 2e-3 3e-4 0"]),
            &["atom 2 is outside the box"],
        ),
        (
            "a header box unlike the scene's",
            atoms(&[a1, a2]).replace("0 1e-3 xlo", "0 2e-3 xlo"),
            &["header box", "domain.length"],
        ),
        (
            "a duplicate id",
            atoms(&[a1, "1 2 2e-5 3000 6e-4 3e-4 0"]),
            &["atom id 1 appears twice"],
        ),
        (
            "a density unlike the scene's",
            atoms(&[a1, "2 2 2e-5 2500 6e-4 3e-4 0"]),
            &["atom 2 has density", "particles.density"],
        ),
        ("an empty file", String::new(), &["no atoms"]),
        (
            "a NaN coordinate",
            atoms(&[a1, "2 2 2e-5 3000 nan 3e-4 0"]),
            &["not a finite number", "line"],
        ),
        (
            "coincident atoms",
            atoms(&[a1, "2 2 2e-5 3000 2e-4 2e-4 0"]),
            &["atoms 1 and 2", "less than one radius"],
        ),
    ];
    let mut data_trials = Vec::new();
    for (k, (what, text, words)) in data_files.iter().enumerate() {
        let data = write(&dir, &format!("data-{k}.lmp"), text);
        let scene = write(
            &dir,
            &format!("data-{k}.toml"),
            &format!(
                "version = 1\ndimension = 2\nseed = 1\n[domain]\nlength = [1e-3, 5e-4]\n[domain.faces]\nx_min = \"periodic\"\nx_max = \"periodic\"\n[particles]\nradius = 1e-5\ndensity = 3000.0\nvolume_fraction = 0.01\ninitial = \"lammps-data\"\ninitial_data = {data:?}\n[time]\nduration = 4e-6\n[analysis]\nwarmup_transits = 0.0\n[effects.collisions]\n"
            ),
        );
        data_trials.push(Trial {
            what,
            args: vec![
                "run".into(),
                scene,
                "--out".into(),
                dir.join(format!("data-run-{k}")).display().to_string(),
            ],
            env: vec![],
            code: if words.is_empty() { 0 } else { 2 },
            words,
            seconds: 30.0,
        });
    }
    // Late failures, checked before the run now.
    let duct = configs().join("duct-wall-2d.toml").display().to_string();
    let check_duct = |set: &str| {
        vec![
            "check".into(),
            duct.clone(),
            "--set".into(),
            set.to_string(),
        ]
    };
    // Output directories: one held by a live process (this test's), one
    // left by a process that is gone, one with a user's own files.
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_string())
        .unwrap_or_else(|_| "unknown".into());
    let held = dir.join("held");
    write(
        &held,
        ".ductmix.lock",
        &format!("{} {host}\n", std::process::id()),
    );
    let stale = dir.join("stale");
    write(&stale, ".ductmix.lock", &format!("4000000000 {host}\n"));
    let foreign = dir.join("foreign");
    write(&foreign, "summary.json", "{\"mine\": true}");
    let small_run = |out: &Path| -> Vec<String> {
        vec![
            "run".into(),
            base.clone(),
            "--out".into(),
            out.display().to_string(),
            "--set".into(),
            "domain.length=[0.002, 0.0005]".into(),
            "--set".into(),
            "time.transits=0.3".into(),
        ]
    };
    let more = vec![
        refused(
            "pde.turbulent_schmidt = 0 (failed after the particle run)",
            check_duct("pde.turbulent_schmidt=0"),
            &["pde.turbulent_schmidt", "> 0"],
        ),
        refused(
            "a 2D duct box on the wall (failed after the particle run)",
            check_duct("effects.mean_flow.box_origin=[0, 0]"),
            &["effects.mean_flow.box_origin", "not on a wall"],
        ),
        refused(
            "an --out another ductmix is writing into",
            small_run(&held),
            &["another ductmix", "is writing into it"],
        ),
        Trial {
            what: "an --out whose lock was left by a killed run: taken over",
            args: small_run(&stale),
            env: vec![],
            code: 0,
            words: &["run `quickstart`"],
            seconds: 60.0,
        },
        refused(
            "an --out with a user's own files",
            small_run(&foreign),
            &["not a ductmix run's", "summary.json", "--force"],
        ),
    ];
    // Work and memory admitted before they are spent.
    let dilute = dir.join("dilute");
    let mut admitted = vec![
        refused(
            "flow.a0 = 1e308 (t_η = 0: a tracer step that never ends)",
            check_scene(&["flow.a0=1e308"]),
            &["flow.a0", "beyond what one run can do"],
        ),
        refused(
            "analysis bins of 1.6 TB (slices = boxes = 10000, batches = 1000)",
            check_scene(&[
                "analysis.slices=10000",
                "analysis.boxes=10000",
                "analysis.batches=1000",
            ]),
            &["analysis.batches", "1.6 TB", "--max-memory"],
        ),
        refused(
            "a scene above --max-memory",
            [
                vec!["--max-memory".to_string(), "10M".to_string()],
                check_scene(&[]),
            ]
            .concat(),
            &[
                "particles.volume_fraction",
                "limit of 10.0 MB (--max-memory)",
            ],
        ),
        refused(
            "--max-memory that is not a size",
            [
                vec!["--max-memory".to_string(), "lots".to_string()],
                check_scene(&[]),
            ]
            .concat(),
            &["--max-memory", "not a size"],
        ),
        Trial {
            what: "a 1 m × 1 m box at ρv = 1e-5 (grew to 4.4 GB and aborted in the neighbour grid)",
            args: vec![
                "run".into(),
                base.clone(),
                "--out".into(),
                dilute.display().to_string(),
                "--set".into(),
                "domain.length=[1.0, 1.0]".into(),
                "--set".into(),
                "particles.volume_fraction=1e-5".into(),
                "--set".into(),
                "time.transits=1e-5".into(),
            ],
            env: vec![],
            code: 0,
            words: &["run `quickstart`", "31831 particles"],
            seconds: 60.0,
        },
    ];
    // Directories that belong to another run or sweep.
    let a_run = dir.join("a-run");
    write(
        &a_run,
        "manifest.json",
        "{\"program\": \"ductmix\", \"verb\": \"run\", \"status\": \"ok\"}",
    );
    let other_sweep = dir.join("other-sweep");
    write(
        &other_sweep,
        "sweep.json",
        &format!("{{\"base\": {base:?}, \"axes\": [\"analysis.boxes\"], \"cases\": []}}"),
    );
    let sweep_into = |out: &Path| {
        vec![
            "sweep".to_string(),
            "run".into(),
            plain.clone(),
            "--out".into(),
            out.display().to_string(),
        ]
    };
    admitted.extend([
        refused(
            "a run inside another run's flow/",
            small_run(&a_run.join("flow").join("mine")),
            &["lies inside", "a-run", "`run` run"],
        ),
        refused(
            "a sweep into a single run's directory",
            sweep_into(&a_run),
            &["single run's directory"],
        ),
        refused(
            "a sweep into another sweep's folder",
            sweep_into(&other_sweep),
            &["another sweep's cases", "analysis.boxes"],
        ),
    ]);
    // I/O faults (a full disk, injected): a periodic checkpoint that cannot
    // be written does not end the run; a result that cannot be written is
    // exit 1 naming the path, and no temporary is left.
    let faults = dir.join("faults");
    let summary_fault = dir.join("summary-fault");
    let with = |out: &Path, extra: &[&str]| {
        let mut a = small_run(out);
        for e in extra {
            a.push("--set".into());
            a.push(e.to_string());
        }
        a
    };
    admitted.extend([
        Trial {
            what: "a full disk at every periodic checkpoint (killed the run)",
            args: with(&faults, &["output.checkpoint_interval=1e-6"]),
            env: vec![("DUCTMIX_FAULT_WRITE", "checkpoint.bin")],
            code: 0,
            words: &[
                "periodic checkpoint could not be written",
                "the run goes on",
                "run `quickstart`",
            ],
            seconds: 60.0,
        },
        Trial {
            what: "a full disk at summary.json (exit 1 without the path, temporaries left)",
            args: small_run(&summary_fault),
            env: vec![("DUCTMIX_FAULT_WRITE", "summary.json")],
            code: 1,
            words: &["summary.json", "no space left on device"],
            seconds: 60.0,
        },
    ]);
    // An --out that cannot be made: a dangling symlink, a read-only file
    // system (/proc, read-only even for root, as CI runs).
    let dangling = dir.join("dangling");
    let _ = std::os::unix::fs::symlink(dir.join("nowhere").join("deeper"), &dangling);
    admitted.extend([
        Trial {
            what: "an --out that is a dangling symlink (exit 1 without the path)",
            args: small_run(&dangling),
            env: vec![],
            code: 1,
            words: &["dangling"],
            seconds: 10.0,
        },
        Trial {
            what: "an --out on a read-only file system (exit 1 without the path)",
            args: small_run(Path::new("/proc/ductmix-out")),
            env: vec![],
            code: 1,
            words: &["/proc/ductmix-out"],
            seconds: 10.0,
        },
    ]);
    let trials: Vec<Trial> = trials
        .into_iter()
        .chain(data_trials)
        .chain(more)
        .chain(admitted)
        .collect();
    let mut failures = Vec::new();
    for t in &trials {
        let (code, text, secs) = run(t);
        let missing: Vec<_> = t.words.iter().filter(|w| !text.contains(*w)).collect();
        // One row per trial (`-- --nocapture` prints the campaign's table).
        eprintln!(
            "| {} | {} | exit {} | {secs:.2} s |",
            t.what,
            t.code,
            code.map_or("none (killed)".to_string(), |c| c.to_string())
        );
        if code != Some(t.code) || !missing.is_empty() || secs > t.seconds {
            failures.push(format!(
                "{}: exit {code:?} (want {}), {secs:.1} s (at most {}), missing {missing:?} in:\n{}",
                t.what,
                t.code,
                t.seconds,
                text.chars().take(600).collect::<String>()
            ));
        }
    }
    // Nothing was run into the sweep folder; the user's file is untouched;
    // the held lock is still the holder's, the stale one is gone.
    assert!(!dir.join("out").join("cases").exists());
    assert_eq!(
        std::fs::read_to_string(foreign.join("summary.json")).unwrap(),
        "{\"mine\": true}"
    );
    assert!(held.join(".ductmix.lock").exists() && !held.join("manifest.json").exists());
    assert!(!stale.join(".ductmix.lock").exists() && stale.join("summary.json").exists());
    // Nothing was written into the other run's or sweep's directory, no
    // temporary was left by the failed writes.
    assert!(!a_run.join("flow").exists() && !a_run.join("cases").exists());
    assert!(!other_sweep.join("cases").exists());
    for d in [&faults, &summary_fault] {
        let tmp: Vec<_> = std::fs::read_dir(d)
            .map(|r| {
                r.filter_map(|e| e.ok())
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .filter(|n| n.contains(".tmp"))
                    .collect()
            })
            .unwrap_or_default();
        assert!(tmp.is_empty(), "{}: temporaries left: {tmp:?}", d.display());
    }
    let _ = std::fs::remove_dir_all(&dir);
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}

/// Send SIGTERM to a running `ductmix` after `after` seconds; returns its
/// exit code, the seconds from the signal to its end, and its output.
fn terminate_after(args: &[String], after: f64) -> (Option<i32>, f64, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_ductmix"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut b = Vec::new();
        let _ = err.read_to_end(&mut b);
        String::from_utf8_lossy(&b).into_owned()
    });
    std::thread::sleep(Duration::from_secs_f64(after));
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let t0 = Instant::now();
    let limit = Duration::from_secs(60);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s.code();
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    (status, t0.elapsed().as_secs_f64(), reader.join().unwrap())
}

/// SIGTERM in the phases where it was swallowed or killed the process:
/// inside a long stretch of steps of a large run (up to 1000 steps of
/// 200,000 disks, ~20 s), the PDE's march on a fine grid, the duct flow
/// solve. Each ends with exit 130 and the manifest `interrupted` within a
/// few seconds (the run's time includes writing its checkpoint). The run's
/// checkpoint then has one byte flipped: the resume refuses it (exit 2).
#[test]
fn a_stop_is_honoured_in_every_phase() {
    let dir = std::env::temp_dir().join(format!("ductmix-signals-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cfg = |f: &str| configs().join(f).display().to_string();
    let out = |n: &str| dir.join(n).display().to_string();
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    let cases: Vec<(&str, Vec<String>, f64, f64)> = vec![
        (
            "a stretch of 1000 steps of 200,000 disks",
            [
                s(&["--threads", "2", "run"]),
                vec![cfg("quickstart.toml"), "--out".into(), out("big")],
                s(&["--set", "domain.length=[0.04, 0.008]"]),
            ]
            .concat(),
            // After the packing (about 2 s here), inside the first stretches.
            6.0,
            8.0,
        ),
        (
            "the PDE's march on a 300 × 100 cross-section",
            [
                s(&["pde"]),
                vec![cfg("paper-3d.toml"), "--out".into(), out("pde")],
                s(&[
                    "--set",
                    "pde.dimension=2",
                    "--set",
                    "pde.cells_y=300",
                    "--set",
                    "pde.cells_z=100",
                    "--set",
                    "pde.steps=100000",
                ]),
            ]
            .concat(),
            3.0,
            5.0,
        ),
        (
            "the duct k-ε solve on 200 × 300 cells",
            [
                s(&["flow"]),
                vec![cfg("duct-wall-2d.toml"), "--out".into(), out("flow")],
                s(&[
                    "--set",
                    "effects.mean_flow.cells_y=200",
                    "--set",
                    "effects.mean_flow.cells_z=300",
                ]),
            ]
            .concat(),
            2.0,
            5.0,
        ),
    ];
    let mut failures = Vec::new();
    for (what, args, after, within) in &cases {
        let (code, secs, text) = terminate_after(args, *after);
        let out_dir = &args[args.iter().position(|a| a == "--out").unwrap() + 1];
        let status =
            std::fs::read_to_string(Path::new(out_dir).join("manifest.json")).unwrap_or_default();
        if code != Some(130) || secs > *within || !status.contains("\"interrupted\"") {
            failures.push(format!(
                "{what}: exit {code:?} after {secs:.2} s (at most {within}), manifest {}: {}",
                status.contains("\"interrupted\""),
                text.chars()
                    .rev()
                    .take(400)
                    .collect::<String>()
                    .chars()
                    .rev()
                    .collect::<String>()
            ));
        } else {
            eprintln!("{what}: exit 130, {secs:.2} s after SIGTERM");
        }
    }
    // One byte of the run's checkpoint flipped: refused, not resumed.
    let ck = dir.join("big").join("checkpoint.bin");
    let mut b = std::fs::read(&ck).expect("the interrupted run's checkpoint");
    let i = b.len() / 3;
    b[i] ^= 0x10;
    std::fs::write(&ck, &b).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_ductmix"))
        .args(["run", "--resume"])
        .arg(dir.join("big"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stderr);
    if o.status.code() != Some(2) || !text.contains("damaged") {
        failures.push(format!(
            "a flipped checkpoint byte: exit {:?}: {text}",
            o.status.code()
        ));
    }
    let _ = std::fs::remove_dir_all(&dir);
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}

/// Whole short runs of a small scene with one to three physics values
/// changed at random (seeded): each ends in time with exit 0 (a finished
/// run whose manifest says `ok`), 2 (refused, naming a key) or 3 (a
/// numerical failure that names its cause) — never a panic, an abort or a
/// hang. The parser's own fuzz is `crates/scene/tests/fuzz.rs`.
#[test]
fn random_physics_values_end_in_a_result_or_a_clear_error() {
    const CHOICES: &[(&str, &[&str])] = &[
        ("flow.r_lambda", &["30", "100", "1000", "3000", "1e4"]),
        (
            "particles.volume_fraction",
            &["1e-4", "0.05", "0.4", "0.6", "0.7"],
        ),
        ("particles.radius", &["1e-5", "3e-5"]),
        ("particles.density", &["1.0", "3000.0", "1e5"]),
        ("effects.collisions.stiffness", &["1e-3", "1.0", "100.0"]),
        (
            "effects.collisions.damping",
            &["0.0", "1e-6", "1e-4", "1e-2"],
        ),
        ("time.scheme", &["\"fixed\"", "\"multi-rate\"", "\"auto\""]),
        ("effects.turbulence.step_ratio", &["0.01", "0.2", "5.0"]),
        ("analysis.slices", &["1", "2", "50"]),
        ("analysis.boxes", &["1", "3", "100"]),
        ("flow.c0", &["0.1", "7.0", "50.0"]),
        ("effects.drag.drag_coefficient", &["0.01", "0.45", "10.0"]),
        ("seed", &["0", "7", "18446744073709551615"]),
    ];
    // splitmix64: a seeded stream without a dependency.
    let mut state = 0x5eed_2026_u64;
    let mut next = move || {
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    };
    let dir = std::env::temp_dir().join(format!("ductmix-fuzz-runs-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    // The quickstart with a fixed duration (a fixed amount of work at any Rλ).
    let text = std::fs::read_to_string(configs().join("quickstart.toml")).unwrap();
    let text: String = text
        .lines()
        .map(|l| {
            if l.trim_start().starts_with("transits") {
                "duration = 2e-4".to_string()
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    let base = write(&dir, "scene.toml", &text);
    let mut failures = Vec::new();
    let mut codes = [0usize; 4];
    for trial in 0..30 {
        let out = dir.join(format!("t{trial}"));
        let mut args = vec![
            "--threads".to_string(),
            "2".into(),
            "run".into(),
            base.clone(),
            "--out".into(),
            out.display().to_string(),
            "--set".into(),
            "domain.length=[0.002, 0.0005]".into(),
            "--set".into(),
            "analysis.warmup_transits=0".into(),
        ];
        let mut picks = Vec::new();
        for _ in 0..1 + next() % 3 {
            let (k, vs) = CHOICES[(next() % CHOICES.len() as u64) as usize];
            let v = vs[(next() % vs.len() as u64) as usize];
            picks.push(format!("{k}={v}"));
        }
        for p in &picks {
            args.push("--set".into());
            args.push(p.clone());
        }
        let t = Trial {
            what: "fuzz",
            args,
            env: vec![],
            code: 0,
            words: &[],
            seconds: 90.0,
        };
        let (code, text, secs) = run(&t);
        let tail: String = text
            .chars()
            .rev()
            .take(300)
            .collect::<String>()
            .chars()
            .rev()
            .collect();
        match code {
            Some(0) => {
                codes[0] += 1;
                let m = std::fs::read_to_string(out.join("manifest.json")).unwrap_or_default();
                let s = std::fs::read_to_string(out.join("summary.json")).unwrap_or_default();
                if !m.contains("\"ok\"") || serde_json::from_str::<serde_json::Value>(&s).is_err() {
                    failures.push(format!(
                        "{picks:?}: exit 0 without an ok manifest and a summary"
                    ));
                }
            }
            Some(2)
                if text.contains("invalid value for") || text.contains("parse error at line") =>
            {
                codes[2] += 1
            }
            Some(3) if text.contains("error:") => codes[3] += 1,
            _ => failures.push(format!(
                "{picks:?}: exit {code:?} after {secs:.1} s: {tail}"
            )),
        }
        let _ = std::fs::remove_dir_all(&out);
    }
    eprintln!(
        "fuzzed runs: {} ok, {} refused, {} numerical failures",
        codes[0], codes[2], codes[3]
    );
    let _ = std::fs::remove_dir_all(&dir);
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    assert!(
        codes[0] >= 5 && codes[2] >= 1,
        "the trials must reach both outcomes: {codes:?}"
    );
}

/// A reader that closes the pipe after one line (`ductmix check … | head -1`)
/// ends the command quietly: exit 0, no panic (it panicked with exit 101 in
/// 6 of 30 tries). The plan of a sweep of 3,000 cases prints far more than
/// a pipe holds, so its writes after the close always fail.
#[test]
fn a_closed_pipe_ends_quietly() {
    use std::io::BufRead;
    let dir = std::env::temp_dir().join(format!("ductmix-pipe-{}", std::process::id()));
    let base = configs().join("quickstart.toml").display().to_string();
    let seeds: Vec<String> = (1..=3000).map(|k| k.to_string()).collect();
    let sweep = write(
        &dir,
        "many.toml",
        &format!("base = {base:?}\n[axes]\nseed = [{}]\n", seeds.join(", ")),
    );
    for args in [
        vec!["check".to_string(), base.clone()],
        vec!["sweep".to_string(), "plan".into(), sweep.clone()],
    ] {
        let mut child = Command::new(env!("CARGO_BIN_EXE_ductmix"))
            .args(&args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut first = String::new();
        std::io::BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut first)
            .unwrap();
        assert!(!first.is_empty());
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(0), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The manifest's `git_revision` is ductmix's own (recorded at build time),
/// not that of the repository the user runs in.
#[test]
fn the_git_revision_is_ductmixs_own() {
    let git = |dir: &Path, args: &[&str]| {
        Command::new("git")
            .args([
                "-c",
                "user.name=t",
                "-c",
                "user.email=t@t",
                "-c",
                "commit.gpgsign=false",
            ])
            .args(args)
            .current_dir(dir)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let Some(own) = git(root, &["rev-parse", "--short=12", "HEAD"]) else {
        eprintln!("not a git checkout: nothing to compare");
        return;
    };
    let user = std::env::temp_dir().join(format!("ductmix-user-repo-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&user);
    std::fs::create_dir_all(&user).unwrap();
    git(&user, &["init", "-q"]).expect("git init");
    git(&user, &["commit", "-q", "--allow-empty", "-m", "user's"]).expect("git commit");
    let theirs = git(&user, &["rev-parse", "--short=12", "HEAD"]).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_ductmix"))
        .args(["run"])
        .arg(configs().join("quickstart.toml"))
        .args([
            "--out",
            "out",
            "--set",
            "domain.length=[0.002, 0.0005]",
            "--set",
            "time.transits=0.2",
        ])
        .current_dir(&user)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(user.join("out/manifest.json")).unwrap())
            .unwrap();
    assert_eq!(
        m["git_revision"],
        own.as_str(),
        "the user's repository is at {theirs}"
    );
    let _ = std::fs::remove_dir_all(&user);
}
