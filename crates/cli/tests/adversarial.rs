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
    let limit = Duration::from_secs_f64(t.seconds);
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let mut text = String::new();
            child
                .stdout
                .take()
                .unwrap()
                .read_to_string(&mut text)
                .unwrap();
            child
                .stderr
                .take()
                .unwrap()
                .read_to_string(&mut text)
                .unwrap();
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
    let trials: Vec<Trial> = trials.into_iter().chain(data_trials).chain(more).collect();
    let mut failures = Vec::new();
    for t in &trials {
        let (code, text, secs) = run(t);
        let missing: Vec<_> = t.words.iter().filter(|w| !text.contains(*w)).collect();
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
    let _ = std::fs::remove_dir_all(&dir);
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}
