//! Every file in `configs/bad/` is rejected by `ductmix check` with exit code 2
//! and the messages on its `# expect:` lines; every scene directly under
//! `configs/` passes.

use std::path::PathBuf;
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn ductmix() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ductmix"))
}

#[test]
fn bad_configs_are_rejected_with_their_message() {
    let dir = root().join("configs/bad");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().and_then(|s| s.to_str()) != Some("toml") {
            continue;
        }
        let text = std::fs::read_to_string(&p).unwrap();
        let expects: Vec<&str> = text
            .lines()
            .filter_map(|l| l.strip_prefix("# expect: "))
            .collect();
        assert!(
            !expects.is_empty(),
            "{} has no `# expect:` line",
            p.display()
        );
        let out = ductmix().arg("check").arg(&p).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(
            out.status.code(),
            Some(2),
            "{}: exit {:?}, stderr {err}",
            p.display(),
            out.status.code()
        );
        for x in expects {
            assert!(
                err.contains(x),
                "{}: expected `{x}` in:\n{err}",
                p.display()
            );
        }
        assert!(!err.contains("panicked"), "{}: {err}", p.display());
        n += 1;
    }
    assert!(n >= 14, "only {n} bad configs");
}

#[test]
fn good_configs_pass_check() {
    for e in std::fs::read_dir(root().join("configs")).unwrap() {
        let p = e.unwrap().path();
        if p.extension().and_then(|s| s.to_str()) != Some("toml") {
            continue;
        }
        let out = ductmix().arg("check").arg(&p).output().unwrap();
        assert!(
            out.status.success(),
            "{}: {}",
            p.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        let so = String::from_utf8_lossy(&out.stdout);
        assert!(so.contains("effects on:"), "{so}");
    }
}

#[test]
fn missing_file_and_bad_set_path_are_input_errors() {
    let out = ductmix()
        .args(["check", "no/such/scene.toml"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot read scene file"));
    let q = root().join("configs/quickstart.toml");
    let out = ductmix()
        .arg("check")
        .arg(&q)
        .args(["--set", "flow.r_lamda=300"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("flow.r_lambda"));
    let out = ductmix()
        .arg("check")
        .arg(&q)
        .args(["--set", "flow.r_lambda=300"])
        .output()
        .unwrap();
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("Rλ = 300"));
}

/// `ductmix params --json` gives the 12 rows of Table I.
#[test]
fn params_json_has_table_one() {
    let out = ductmix().args(["params", "--json"]).output().unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let rows = v.as_array().unwrap();
    assert_eq!(rows.len(), 12);
    for k in [
        "r_lambda",
        "mean_velocity",
        "mean_dissipation",
        "velocity_variance",
        "stokes_number",
        "lagrangian_time",
        "kolmogorov_time",
        "model_t_eta",
        "taylor_diffusivity",
    ] {
        assert!(rows[0].get(k).is_some(), "missing {k}");
    }
}

/// Euler far above t_η is detected during the run: exit 3 with the advice.
#[test]
fn tracers_euler_failure_exits_3() {
    let dir = std::env::temp_dir().join(format!("ductmix-euler-{}", std::process::id()));
    let out = ductmix()
        .args([
            "tracers",
            "--rl",
            "1000",
            "--tracers",
            "20000",
            "--integrator",
            "euler-ito",
            "--step",
            "1.2e-4",
            "--duration",
            "0.0086",
            "--out",
        ])
        .arg(&dir)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{err}");
    assert!(err.contains("tracer") && err.contains("exact"), "{err}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert!(s["failure"].is_object());
    let _ = std::fs::remove_dir_all(&dir);
}

/// A small run writes the manifest, the summary and the snapshot, and refuses
/// to overwrite another scene's results without --force.
#[test]
fn small_run_writes_results_and_protects_out() {
    let dir = std::env::temp_dir().join(format!("ductmix-run-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let q = root().join("configs/quickstart.toml");
    let out = ductmix()
        .arg("run")
        .arg(&q)
        .args([
            "--set",
            "domain.length=[0.002, 0.0005]",
            "--set",
            "time.transits=1.5",
            "--out",
        ])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for f in [
        "manifest.json",
        "summary.json",
        "snapshot.svg",
        "snapshot.csv",
        "lambda.svg",
        "time_series.csv",
    ] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    for k in [
        "particles_mean",
        "volume_fraction_measured",
        "steps",
        "simulated_time",
        "particle_steps_per_second",
        "contacts_per_particle",
        "max_overlap_ratio",
        "nonfinite_count",
        "mixing_slope",
    ] {
        assert!(s.get(k).is_some(), "summary lacks {k}");
    }
    let phi = s["volume_fraction_measured"].as_f64().unwrap();
    assert!((phi / 0.2 - 1.0).abs() < 0.05, "ρv = {phi}");
    let out = ductmix()
        .arg("run")
        .arg(&q)
        .args(["--set", "time.transits=1.2", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--force"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// Extreme but legal values either work or are refused with a reason, never
/// a crash or a hang: Rλ = 1e6, a box of one particle diameter, a million slices.
#[test]
fn extreme_values_work_or_are_refused() {
    let q = root().join("configs/quickstart.toml");
    let out = ductmix()
        .arg("check")
        .arg(&q)
        .args(["--set", "flow.r_lambda=1e6"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("fewer than 10 steps"));
    let out = ductmix()
        .arg("check")
        .arg(&q)
        .args(["--set", "analysis.slices=1000000"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("analysis.slices"));
    let dir = std::env::temp_dir().join(format!("ductmix-tiny-{}", std::process::id()));
    let out = ductmix()
        .arg("run")
        .arg(&q)
        .args(["--set", "domain.length=[2e-5, 2e-5]", "--force", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let _ = std::fs::remove_dir_all(&dir);
}
