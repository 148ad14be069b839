//! Running a scene through the study library in a test: a fresh temporary
//! directory, the repository's configs, the summary back, a number from it.

use ductmix_study::{RunControl, RunOptions, run_scene};
use serde_json::Value;
use std::path::PathBuf;

/// An empty directory under the system's temporary one, unique to this
/// test process and `tag`.
pub fn tmp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ductmix-study-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The repository's root (for `configs/…`).
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Run `scene` into `out` with the `--set` overrides; its summary.
pub fn run(scene: PathBuf, out: PathBuf, set: &[&str]) -> Value {
    let o = RunOptions {
        scene: Some(scene),
        out: Some(out),
        set: set.iter().map(|s| s.to_string()).collect(),
        ..Default::default()
    };
    run_scene(&o, &RunControl::unattended())
        .unwrap_or_else(|e| panic!("{e}"))
        .summary
}

/// A number of the summary (the test fails, naming it, if it is missing).
pub fn f(s: &Value, k: &str) -> f64 {
    s[k].as_f64()
        .unwrap_or_else(|| panic!("{k} missing: {}", s[k]))
}
