//! Sweeps on the study library: a stable plan, shards that together run
//! every case once, finished cases skipped, a merge that is byte-identical
//! for any number of shards, and the paper set drawn from its sweeps.

use ductmix_study::RunControl;
use ductmix_study::paper::{PaperOptions, paper};
use ductmix_study::sweep::{merge, plan, run_shard};
use std::path::{Path, PathBuf};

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

fn ctl() -> RunControl<'static> {
    RunControl::unattended()
}

#[test]
fn merge_is_shard_count_independent() {
    let root = std::env::temp_dir().join(format!("ductmix-sweep-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let sweep = sweep_file(&root);
    let p = plan(&sweep).unwrap();
    assert_eq!(p.cases.len(), 4);
    assert_eq!(p, plan(&sweep).unwrap(), "the plan is stable");
    let (a, b) = (root.join("one"), root.join("two"));
    run_shard(&sweep, &a, (0, 1), &ctl()).unwrap();
    run_shard(&sweep, &b, (1, 2), &ctl()).unwrap();
    // Before the second shard, merge lists the missing cases.
    let report = merge(&b).unwrap();
    assert!(
        report.contains("merged 2 of 4") && report.contains("missing 2"),
        "{report}"
    );
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(b.join("merge.json")).unwrap()).unwrap();
    assert_eq!(m["missing"].as_array().unwrap().len(), 2);
    run_shard(&sweep, &b, (0, 2), &ctl()).unwrap();
    // A rerun skips finished cases: nothing is rewritten.
    let case = b.join("cases").join(format!("case-{}", p.cases[0].id));
    let before = std::fs::read(case.join("manifest.json")).unwrap();
    run_shard(&sweep, &b, (0, 2), &ctl()).unwrap();
    assert_eq!(std::fs::read(case.join("manifest.json")).unwrap(), before);
    // A finished case under another name (an id of an earlier version, which
    // hashed the [output] table too) is kept, not run again; a directory
    // with other physics is not taken for it.
    let cases = b.join("cases");
    let old_name = cases.join("case-00000000000000aa");
    std::fs::rename(&case, &old_name).unwrap();
    let other = cases.join("case-00000000000000bb");
    let other_case = cases.join(format!("case-{}", p.cases[1].id));
    std::fs::rename(&other_case, &other).unwrap();
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(other.join("manifest.json")).unwrap())
            .unwrap();
    m["config"]["seed"] = serde_json::json!(77);
    std::fs::write(other.join("manifest.json"), m.to_string()).unwrap();
    let other_manifest = std::fs::read(other.join("manifest.json")).unwrap();
    // Only shard 1/2 here (case 1 is in it): case 0 is renamed back by
    // every shard, before any case runs.
    run_shard(&sweep, &b, (1, 2), &ctl()).unwrap();
    assert!(!old_name.exists(), "the old directory is renamed");
    assert_eq!(std::fs::read(case.join("manifest.json")).unwrap(), before);
    assert_eq!(
        std::fs::read(other.join("manifest.json")).unwrap(),
        other_manifest,
        "a case with another seed is left alone"
    );
    assert!(
        other_case.join("summary.json").is_file(),
        "case 1 ran afresh"
    );
    std::fs::remove_dir_all(&other).unwrap();
    merge(&a).unwrap();
    merge(&b).unwrap();
    for f in ["sweep.csv", "merge.json", "mixing_slope.svg"] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f} differs between 1 and 2 shards"
        );
    }
    let csv = std::fs::read_to_string(a.join("sweep.csv")).unwrap();
    assert_eq!(csv.lines().count(), 5, "{csv}");
    // A case whose summary cannot be read is listed as failed, with the
    // file and the reason; the merge goes on with the others.
    let broken = a.join("cases").join(format!("case-{}", p.cases[1].id));
    std::fs::write(broken.join("summary.json"), "{ not json").unwrap();
    let report = merge(&a).unwrap();
    assert!(report.contains("merged 3 of 4"), "{report}");
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("merge.json")).unwrap()).unwrap();
    let failed = m["failed"].as_array().unwrap();
    assert_eq!(failed.len(), 1, "{m}");
    assert!(
        failed[0]["unreadable"]
            .as_str()
            .unwrap()
            .ends_with("summary.json")
    );
    // Another sweep (other axes) into this folder is refused before it runs.
    let other = root.join("other.toml");
    std::fs::write(
        &other,
        std::fs::read_to_string(&sweep)
            .unwrap()
            .replace("seed = [1, 2]", "\"analysis.boxes\" = [10, 12]"),
    )
    .unwrap();
    let e = run_shard(&other, &a, (0, 1), &ctl()).unwrap_err();
    assert!(e.to_string().contains("another sweep's cases"), "{e}");
    let _ = std::fs::remove_dir_all(&root);
}

/// The paper study on a micro paper set: every figure is drawn from the
/// sweeps with its CSV and sidecar, the caption states the scale, Fig. 4
/// plots the cases' own slopes, and re-rendering gives the same
/// SVGs from the CSVs.
#[test]
fn paper_set_draws_every_figure_from_its_sweeps() {
    let root = std::env::temp_dir().join(format!("ductmix-paper-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).unwrap();
    let base = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../configs/quickstart.toml");
    let common = "[set]\n\"domain.length\" = [0.002, 0.0005]\n\"time.transits\" = 1.5\n";
    std::fs::write(
        root.join("s2d.toml"),
        format!(
            "base = {:?}\n[axes]\n\"flow.r_lambda\" = [500.0, 1000.0]\n\"particles.volume_fraction\" = [0.1, 0.2]\n{common}",
            base.display().to_string()
        ),
    )
    .unwrap();
    // The assembly does not look at the dimension: a second 2D sweep stands
    // in for the 3D one, which keeps the test short.
    std::fs::write(
        root.join("s3d.toml"),
        format!(
            "base = {:?}\n[axes]\n\"flow.r_lambda\" = [500.0, 1000.0]\n{common}",
            base.display().to_string()
        ),
    )
    .unwrap();
    std::fs::write(
        root.join("set.toml"),
        "scale = \"micro test scale\"\ntwo_d = \"s2d.toml\"\nthree_d = \"s3d.toml\"\n",
    )
    .unwrap();
    let out = root.join("out");
    let o = PaperOptions {
        set: root.join("set.toml"),
        out: out.clone(),
        figures_only: false,
    };
    let report = paper(&o, &ctl()).unwrap();
    assert!(report.contains("figures in"), "{report}");
    let stems = [
        "fig1_snapshot",
        "fig2_mu",
        "fig3_lambda_rl",
        "fig4_slope",
        "fig5a_dispersion_profiles",
        "fig5b_dispersion_ref",
        "fig6_lambda_rho",
        "fig_msd",
    ];
    let mut svgs = Vec::new();
    for s in stems {
        let svg = std::fs::read_to_string(out.join(format!("{s}.svg")))
            .unwrap_or_else(|e| panic!("{s}.svg: {e}"));
        assert!(svg.contains("micro test scale"), "{s}: no scale line");
        assert!(svg.contains("seed"), "{s}: no seed in the caption");
        assert!(
            out.join(format!("{s}.fig.json")).is_file(),
            "{s}: no sidecar"
        );
        svgs.push(svg);
    }
    // Fig. 4 holds the 2D cases' own slopes, in Rλ order per density.
    let table = std::fs::read_to_string(out.join("2d/sweep.csv")).unwrap();
    let mut lines = table.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| head.iter().position(|h| *h == n).unwrap();
    let (ir, irho, islope) = (
        col("flow.r_lambda"),
        col("particles.volume_fraction"),
        col("mixing_slope"),
    );
    let rows: Vec<Vec<f64>> = lines
        .map(|l| {
            l.split(',')
                .map(|v| v.parse::<f64>().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    let fig4 = std::fs::read_to_string(out.join("fig4_slope.csv")).unwrap();
    let mut f4 = fig4.lines();
    let h4: Vec<&str> = f4.next().unwrap().split(',').collect();
    let r4: Vec<Vec<f64>> = f4
        .map(|l| {
            l.split(',')
                .map(|v| v.parse::<f64>().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    for (k, rho) in [0.1, 0.2].iter().enumerate() {
        let c = h4.iter().position(|h| *h == format!("slope_{k}")).unwrap();
        for row in rows.iter().filter(|r| r[irho] == *rho) {
            let at = r4.iter().find(|r| r[0] == row[ir]).unwrap();
            assert_eq!(
                at[c].to_bits(),
                row[islope].to_bits(),
                "ρv {rho}, Rλ {}",
                row[ir]
            );
        }
    }
    // Re-rendering from the CSVs gives the same figures, for the paper's
    // folder and for a sweep's (redrawn from its cases).
    let slope_svg = std::fs::read(out.join("2d/mixing_slope.svg")).unwrap();
    merge(&out.join("2d")).unwrap();
    assert_eq!(
        std::fs::read(out.join("2d/mixing_slope.svg")).unwrap(),
        slope_svg
    );
    let n = ductmix_figures::rerender(&out).unwrap();
    assert!(n >= stems.len(), "{n} figures re-rendered");
    for (s, before) in stems.iter().zip(&svgs) {
        let after = std::fs::read_to_string(out.join(format!("{s}.svg"))).unwrap();
        assert_eq!(&after, before, "{s} re-rendered differently");
    }
    let _ = std::fs::remove_dir_all(&root);
}
