//! Sweeps: a stable plan, shards that together run every case once, finished
//! cases skipped, and a merge that is byte-identical for any number of shards.

use std::path::{Path, PathBuf};
use std::process::Command;

fn ductmix() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ductmix"))
}

fn sweep_file(dir: &Path) -> PathBuf {
    let base = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../configs/quickstart.toml");
    let text = format!(
        "base = {:?}\n[axes]\n\"particles.volume_fraction\" = [0.1, 0.2]\nseed = [1, 2]\n[set]\n\"domain.length\" = [0.002, 0.0005]\n\"time.transits\" = 1.5\n",
        base.display().to_string()
    );
    std::fs::create_dir_all(dir).unwrap();
    let p = dir.join("sweep.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn ok(c: &mut Command) -> String {
    let out = c.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).to_string()
}

#[test]
fn merge_is_shard_count_independent() {
    let root = std::env::temp_dir().join(format!("ductmix-sweep-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let sweep = sweep_file(&root);
    let plan = ok(ductmix().args(["sweep", "plan"]).arg(&sweep));
    assert!(plan.contains("4 cases"), "{plan}");
    assert_eq!(
        plan,
        ok(ductmix().args(["sweep", "plan"]).arg(&sweep)),
        "the plan is stable"
    );
    let (a, b) = (root.join("one"), root.join("two"));
    ok(ductmix()
        .args(["sweep", "run"])
        .arg(&sweep)
        .arg("--out")
        .arg(&a));
    ok(ductmix()
        .args(["sweep", "run"])
        .arg(&sweep)
        .arg("--out")
        .arg(&b)
        .args(["--shard", "1/2"]));
    // Before the second shard, merge lists the missing cases.
    ok(ductmix().args(["sweep", "merge"]).arg(&b));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(b.join("merge.json")).unwrap()).unwrap();
    assert_eq!(m["missing"].as_array().unwrap().len(), 2);
    // Slurm variables choose the shard.
    ok(ductmix()
        .args(["sweep", "run"])
        .arg(&sweep)
        .arg("--out")
        .arg(&b)
        .env("SLURM_ARRAY_TASK_ID", "5")
        .env("SLURM_ARRAY_TASK_MIN", "5")
        .env("SLURM_ARRAY_TASK_COUNT", "2"));
    // A rerun skips finished cases.
    let out = ductmix()
        .args(["sweep", "run"])
        .arg(&sweep)
        .arg("--out")
        .arg(&b)
        .args(["--shard", "0/2"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("finished, skipped"));
    ok(ductmix().args(["sweep", "merge"]).arg(&a));
    ok(ductmix().args(["sweep", "merge"]).arg(&b));
    for f in ["sweep.csv", "merge.json", "mixing_slope.svg"] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f} differs between 1 and 2 shards"
        );
    }
    let csv = std::fs::read_to_string(a.join("sweep.csv")).unwrap();
    assert_eq!(csv.lines().count(), 5, "{csv}");
    let _ = std::fs::remove_dir_all(&root);
}
