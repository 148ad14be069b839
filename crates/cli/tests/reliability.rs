//! Long runs survive interruption and lose nothing:
//! * SIGINT at several points, resume with a different thread count: every
//!   output byte equals the uninterrupted run's, except the timing and
//!   thread-count fields (manifest: start_time_unix, end_time_unix,
//!   wall_time_s, threads, git_revision, status history; summary: wall_time_s,
//!   particle_steps_per_second);
//! * a resume with a scene that differs in anything but output settings is
//!   refused with the differing keys named;
//! * SIGKILL at random moments, about twenty times: every file present parses,
//!   and the run still completes from its last checkpoint with the same result.

use ductmix_core::output::CsvTable;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

fn ductmix() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ductmix"))
}

fn scene() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../configs/quickstart.toml")
}

const SETS: [&str; 4] = [
    "--set",
    "domain.length=[0.005, 0.001]",
    "--set",
    "time.transits=5",
];
/// A longer run for the kill loop, so that about twenty kills land before it ends.
const SETS_LONG: [&str; 4] = [
    "--set",
    "domain.length=[0.005, 0.001]",
    "--set",
    "time.transits=10",
];

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ductmix-rel-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// JSON without the fields that vary between identical runs.
fn stable_json(path: &Path) -> serde_json::Value {
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    for k in [
        "start_time_unix",
        "end_time_unix",
        "wall_time_s",
        "threads",
        "git_revision",
        "particle_steps_per_second",
    ] {
        if let Some(o) = v.as_object_mut() {
            o.remove(k);
        }
    }
    v
}

fn compare_dirs(a: &Path, b: &Path) -> usize {
    let mut names: Vec<String> = std::fs::read_dir(a)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    let mut compared = 0;
    for n in names {
        if n == "rate.log" {
            continue; // wall-clock rates differ between identical runs
        }
        let (pa, pb) = (a.join(&n), b.join(&n));
        assert!(pb.is_file(), "{n} missing after resume");
        if n == "manifest.json" || n == "summary.json" {
            assert_eq!(stable_json(&pa), stable_json(&pb), "{n} differs");
        } else {
            assert!(
                std::fs::read(&pa).unwrap() == std::fs::read(&pb).unwrap(),
                "{n} differs byte for byte"
            );
        }
        compared += 1;
    }
    compared
}

fn reference(name: &str, sets: &[&str]) -> PathBuf {
    let dir = tmp(&format!("reference-{name}"));
    let out = ductmix()
        .args(["--threads", "2", "run"])
        .arg(scene())
        .args(sets)
        .arg("--out")
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    dir
}

#[test]
fn interrupt_and_resume_is_bit_identical_at_any_thread_count() {
    let a = reference("interrupt", &SETS);
    for (i, ms) in [300u64, 900, 1600].into_iter().enumerate() {
        let b = tmp(&format!("int{i}"));
        let (t1, t2) = if i % 2 == 0 { ("2", "1") } else { ("1", "2") };
        let mut child = ductmix()
            .args(["--threads", t1, "run"])
            .arg(scene())
            .args(SETS)
            .arg("--out")
            .arg(&b)
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(ms));
        let _ = Command::new("kill")
            .args(["-INT", &child.id().to_string()])
            .status();
        let status = child.wait().unwrap();
        if status.code() == Some(130) {
            assert!(b.join("checkpoint.bin").is_file());
            // The time series streamed so far: whole lines, a prefix of the
            // uninterrupted run's file.
            let part = std::fs::read_to_string(b.join("time_series.csv")).unwrap();
            let whole = std::fs::read_to_string(a.join("time_series.csv")).unwrap();
            assert!(
                part.ends_with('\n') && whole.starts_with(&part) && part.lines().count() > 1,
                "the streamed time series is not a prefix of the whole ({} of {} lines)",
                part.lines().count(),
                whole.lines().count()
            );
            assert!(b.join("rate.log").is_file());
            let m: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(b.join("manifest.json")).unwrap())
                    .unwrap();
            assert_eq!(m["status"], "interrupted");
            let out = ductmix()
                .args(["--threads", t2, "run", "--resume"])
                .arg(&b)
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "resume: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        } else {
            assert!(status.success(), "run ended with {status:?}");
        }
        assert!(
            !b.join("checkpoint.bin").exists(),
            "a finished run keeps no checkpoint"
        );
        let n = compare_dirs(&a, &b);
        assert!(n >= 20, "compared {n} files");
        eprintln!("interrupt after {ms} ms ({status:?}): {n} files identical");
        let _ = std::fs::remove_dir_all(&b);
    }
    let _ = std::fs::remove_dir_all(&a);
}

#[test]
fn resume_with_a_different_scene_is_refused() {
    let b = tmp("differs");
    let mut child = ductmix()
        .arg("run")
        .arg(scene())
        .args(SETS)
        .arg("--out")
        .arg(&b)
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(400));
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    assert_eq!(child.wait().unwrap().code(), Some(130));
    let out = ductmix()
        .args(["run", "--resume"])
        .arg(&b)
        .arg(scene())
        .args(SETS)
        .args(["--set", "flow.r_lambda=900", "--set", "output.snapshots=3"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("flow.r_lambda") && !err.contains("output.snapshots"),
        "{err}"
    );
    // A --set without the scene file applies to the checkpoint's scene:
    // refused the same way (it was silently ignored).
    let out = ductmix()
        .args(["run", "--resume"])
        .arg(&b)
        .args(["--set", "flow.r_lambda=900"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("flow.r_lambda"), "{err}");
    // --out beside --resume is refused, not ignored.
    let elsewhere = tmp("differs-elsewhere");
    let out = ductmix()
        .args(["run", "--resume"])
        .arg(&b)
        .arg("--out")
        .arg(&elsewhere)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("`--out`") && err.contains("own directory"),
        "{err}"
    );
    assert!(!elsewhere.exists());
    // Output settings alone may change, and apply.
    let out = ductmix()
        .args(["run", "--resume"])
        .arg(&b)
        .args(["--set", "output.snapshots=3"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let m = stable_json(&b.join("manifest.json"));
    assert_eq!(m["config"]["output"]["snapshots"], 3, "{}", m["config"]);
    let _ = std::fs::remove_dir_all(&b);
}

fn check_parses(dir: &Path) -> usize {
    let mut n = 0;
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().to_string();
        if name.starts_with('.') {
            continue; // a temporary file being written when the process died
        }
        let bytes = std::fs::read(&p).unwrap();
        if name.ends_with(".json") {
            serde_json::from_slice::<serde_json::Value>(&bytes)
                .unwrap_or_else(|e| panic!("{name}: {e}"));
        } else if name.ends_with(".csv") {
            CsvTable::read(&p).unwrap_or_else(|e| panic!("{name}: {e}"));
        } else if name.ends_with(".svg") {
            let t = String::from_utf8(bytes).unwrap();
            assert!(
                t.starts_with("<svg") && t.trim_end().ends_with("</svg>"),
                "{name} is truncated"
            );
        } else if name == "checkpoint.bin" {
            // The header's length and checksum prove the file whole.
            ductmix_study::checkpoint::verify(&bytes, "checkpoint.bin")
                .unwrap_or_else(|e| panic!("checkpoint damaged: {e}"));
        }
        n += 1;
    }
    n
}

#[test]
fn sigkill_loop_leaves_no_corrupt_file() {
    let a = reference("kill", &SETS_LONG);
    let b = tmp("kill");
    // Frequent checkpoints (every 0.05 s) and snapshots, so kills land during writes.
    let mut seed = 12345u64;
    let mut kills = 0;
    let mut files_checked = 0;
    for round in 0..30 {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let ms = 80 + (seed >> 33) % 400;
        let mut cmd = ductmix();
        if round == 0 || !b.join("checkpoint.bin").exists() {
            cmd.arg("run")
                .arg(scene())
                .args(SETS_LONG)
                .args(["--checkpoint-every", "0.05", "--force", "--out"])
                .arg(&b);
        } else {
            cmd.args(["run", "--checkpoint-every", "0.05", "--resume"])
                .arg(&b);
        }
        let mut child = cmd
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(ms));
        if child.try_wait().unwrap().is_none() {
            child.kill().unwrap();
            kills += 1;
        }
        child.wait().unwrap();
        if b.is_dir() {
            files_checked += check_parses(&b);
        }
        if !b.join("checkpoint.bin").exists() && b.join("summary.json").exists() {
            break; // finished
        }
    }
    // Finish from the last checkpoint and compare with the uninterrupted run.
    if b.join("checkpoint.bin").exists() {
        let out = ductmix()
            .args(["run", "--resume"])
            .arg(&b)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    eprintln!("SIGKILL loop: {kills} kills, {files_checked} file checks, 0 corrupt");
    assert!(kills >= 12, "only {kills} kills landed");
    compare_dirs(&a, &b);
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

/// `ductmix tracers` checkpoints on SIGINT and resumes bit-identically on
/// another thread count (summary: all but tracer_steps_per_second).
#[test]
fn tracers_interrupt_and_resume_is_bit_identical() {
    let args = [
        "tracers",
        "--rl",
        "300",
        "--tracers",
        "30000",
        "--dimension",
        "3",
    ];
    let a = tmp("tracers-a");
    let out = ductmix()
        .args(["--threads", "2"])
        .args(args)
        .arg("--out")
        .arg(&a)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let b = tmp("tracers-b");
    let mut child = ductmix()
        .args(["--threads", "1"])
        .args(args)
        .arg("--out")
        .arg(&b)
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(700));
    let _ = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status();
    let st = child.wait().unwrap();
    if st.code() == Some(130) {
        let out = ductmix()
            .args(["--threads", "2"])
            .args(args)
            .arg("--out")
            .arg(&b)
            .arg("--resume")
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let strip = |p: &Path| {
        let mut v = stable_json(p);
        v.as_object_mut().unwrap().remove("tracer_steps_per_second");
        v
    };
    for e in std::fs::read_dir(&a).unwrap() {
        let n = e.unwrap().file_name().into_string().unwrap();
        if n == "summary.json" {
            assert_eq!(strip(&a.join(&n)), strip(&b.join(&n)));
        } else if n != "manifest.json" {
            assert!(
                std::fs::read(a.join(&n)).unwrap() == std::fs::read(b.join(&n)).unwrap(),
                "{n} differs"
            );
        }
    }
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

/// The multi-rate scheme at Rλ = 100, where most steps are macro steps:
/// interrupted at two points and resumed at the other thread count, every
/// output equals the uninterrupted run's.
#[test]
fn multirate_interrupt_and_resume_is_bit_identical() {
    let sets = [
        "--set",
        "domain.length=[0.005, 0.001]",
        "--set",
        "flow.r_lambda=100",
        "--set",
        "time.transits=1.2",
        "--set",
        "analysis.warmup_transits=0.4",
        "--set",
        "time.scheme=multi-rate",
    ];
    let t0 = std::time::Instant::now();
    let a = reference("multirate", &sets);
    let wall = t0.elapsed().as_millis() as u64;
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("summary.json")).unwrap()).unwrap();
    assert!(
        s["multirate_macro_steps"].as_u64().unwrap() > 100,
        "the run must take macro steps: {}",
        s["multirate_macro_steps"]
    );
    for (i, frac) in [0.35f64, 0.7].into_iter().enumerate() {
        let b = tmp(&format!("mr{i}"));
        let (t1, t2) = if i % 2 == 0 { ("2", "1") } else { ("1", "2") };
        let mut child = ductmix()
            .args(["--threads", t1, "run"])
            .arg(scene())
            .args(sets)
            .arg("--out")
            .arg(&b)
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis((wall as f64 * frac) as u64));
        let _ = Command::new("kill")
            .args(["-INT", &child.id().to_string()])
            .status();
        let status = child.wait().unwrap();
        if status.code() == Some(130) {
            let out = ductmix()
                .args(["--threads", t2, "run", "--resume"])
                .arg(&b)
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "resume: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        } else {
            assert!(status.success(), "run ended with {status:?}");
        }
        let n = compare_dirs(&a, &b);
        assert!(n >= 20, "compared {n} files");
        eprintln!("multi-rate: interrupt at {frac} of the run ({status:?}): {n} files identical");
        let _ = std::fs::remove_dir_all(&b);
    }
    let _ = std::fs::remove_dir_all(&a);
}
