//! What a researcher takes away, read back by other tools: the ParaView
//! files (`.vtp` + `.pvd`) by VTK's own reader and the LAMMPS dumps by a
//! plain parser (`tests/readers/read_particles.py`, Python's `vtk`, which
//! `.ci/run` installs), and the LAMMPS round trip ductmix → `read_data` /
//! `write_data` in LAMMPS (the committed fixture `tests/fixtures/roundtrip`)
//! → ductmix.

use std::path::{Path, PathBuf};
use std::process::Command;

fn ductmix() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ductmix"))
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ductmix-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Whether Python's `vtk` can read the files back. CI installs it
/// (`.ci/run`) and sets DUCTMIX_REQUIRE_READERS, where its absence fails
/// the test; elsewhere the reader check is skipped with a note.
fn vtk_reader_available() -> bool {
    let have = Command::new("python3")
        .args(["-c", "import vtk"])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    if !have {
        assert!(
            std::env::var_os("DUCTMIX_REQUIRE_READERS").is_none(),
            "Python's vtk is required here: python3 -m pip install vtk"
        );
        eprintln!(
            "Python's vtk is not installed: the VTK reader check is skipped (python3 -m pip install vtk)"
        );
    }
    have
}

/// Rows of a CSV (header excluded).
fn csv_rows(p: &Path) -> usize {
    std::fs::read_to_string(p).unwrap().lines().count() - 1
}

#[test]
fn paraview_and_ovito_files_read_back_with_independent_readers() {
    let dir = tmp("particle-files");
    let out = dir.join("run");
    let o = ductmix()
        .args(["--threads", "2", "run"])
        .arg(root().join("configs/quickstart.toml"))
        .arg("--out")
        .arg(&out)
        .args([
            "--set",
            "time.transits=0.4",
            "--set",
            "output.snapshots=3",
            "--set",
            "output.vtk=true",
            "--set",
            "output.lammps_dump=true",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // Two snapshots during the run and the final state, in both formats.
    for stem in ["001", "002", "final"] {
        assert!(
            out.join(format!("particles_{stem}.vtp")).is_file(),
            "{stem}"
        );
        assert!(out.join(format!("particles_{stem}.lammpstrj")).is_file());
    }
    if !vtk_reader_available() {
        return;
    }
    let r = Command::new("python3")
        .arg(root().join("tests/readers/read_particles.py"))
        .arg(&out)
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let v: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    assert_eq!(v["pvd_datasets"], 3);
    let mut last_time = 0.0;
    for stem in ["001", "002", "final"] {
        let f = &v["vtp"][format!("particles_{stem}.vtp")];
        let n = f["points"].as_u64().unwrap() as usize;
        // As many particles as the snapshot's own CSV, one vertex cell each.
        let csv = if stem == "final" {
            "snapshot.csv".to_string()
        } else {
            format!("snapshot_{stem}.csv")
        };
        assert_eq!(n, csv_rows(&out.join(&csv)), "{stem}");
        assert!(n > 1000);
        assert_eq!(f["verts"].as_u64().unwrap() as usize, n);
        assert_eq!(f["cells"].as_u64().unwrap() as usize, n);
        for (name, comps) in [
            ("id", 1),
            ("species", 1),
            ("radius", 1),
            ("velocity", 3),
            ("seen_fluid_velocity", 3),
            ("contacts", 1),
        ] {
            assert_eq!(f["arrays"][name], comps, "{stem}: {name}");
        }
        let t = f["time"].as_f64().unwrap();
        assert!(t > last_time, "the collection is in time order");
        last_time = t;
        assert!(f["x_max"].as_f64().unwrap() <= 0.01);
        let d = &v["dump"][format!("particles_{stem}.lammpstrj")];
        assert_eq!(d["atoms"].as_u64().unwrap() as usize, n);
        assert_eq!(
            d["columns"],
            serde_json::json!(["id", "type", "x", "y", "z", "vx", "vy", "vz", "radius"])
        );
    }
}

/// (id order aside) positions and velocities of an `atom_style sphere`
/// data file, by the ductmix parser.
fn atoms(p: &Path) -> Vec<([f64; 3], [f64; 3])> {
    let f = ductmix_dem::lammps::parse(&std::fs::read_to_string(p).unwrap()).unwrap();
    f.atoms.iter().map(|a| (a.x, a.v)).collect()
}

#[test]
fn a_state_goes_to_lammps_and_back() {
    // ductmix's state → LAMMPS read_data/write_data (committed fixture) →
    // ductmix reads it as a scene's start and flies one free step of dt.
    let fx = root().join("tests/fixtures/roundtrip");
    let dir = tmp("roundtrip");
    for f in ["scene-back.toml", "lammps-state.data"] {
        std::fs::copy(fx.join(f), dir.join(f)).unwrap();
    }
    let o = ductmix()
        .arg("run")
        .arg(dir.join("scene-back.toml"))
        .arg("--out")
        .arg(dir.join("out"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mine = atoms(&fx.join("ductmix-state.data"));
    let lammps = atoms(&fx.join("lammps-state.data"));
    let back = atoms(&dir.join("out/state.data"));
    assert_eq!(mine.len(), 477);
    assert_eq!(lammps.len(), mine.len());
    assert_eq!(back.len(), mine.len());
    // LAMMPS keeps ductmix's order and writes 17 significant digits.
    let (lx, ly, dt) = (1e-3, 5e-4, 1e-7);
    let mut worst: f64 = 0.0;
    let mut worst_v: f64 = 0.0;
    for (a, l) in mine.iter().zip(&lammps) {
        for k in 0..3 {
            worst = worst.max((a.0[k] - l.0[k]).abs());
            worst_v = worst_v.max((a.1[k] - l.1[k]).abs());
        }
    }
    assert!(
        worst < 1e-18 && worst_v < 1e-15,
        "LAMMPS changed the state: {worst:e} m, {worst_v:e} m/s"
    );
    // Back in ductmix: the same particles, moved by v dt (periodic box).
    // Match them by position (ductmix numbers its particles afresh).
    let mut worst_back: f64 = 0.0;
    for (x, v) in &mine {
        let want = [x[0] + v[0] * dt, x[1] + v[1] * dt];
        let d = back
            .iter()
            .map(|(y, _)| {
                let mut dx = (y[0] - want[0]).abs();
                let mut dy = (y[1] - want[1]).abs();
                dx = dx.min(lx - dx);
                dy = dy.min(ly - dy);
                dx.max(dy)
            })
            .fold(f64::MAX, f64::min);
        worst_back = worst_back.max(d);
    }
    assert!(
        worst_back < 1e-15,
        "largest position difference {worst_back:e} m"
    );
    eprintln!(
        "round trip: {} particles, LAMMPS's file differs by {worst:e} m, ductmix's step after it by {worst_back:e} m",
        mine.len()
    );
}

#[test]
fn check_opens_the_data_file_and_refuses_another_atom_style_by_name() {
    let fx = root().join("tests/fixtures/roundtrip");
    let dir = tmp("atom-style");
    std::fs::copy(fx.join("scene-back.toml"), dir.join("scene-back.toml")).unwrap();
    let text = std::fs::read_to_string(fx.join("lammps-state.data")).unwrap();
    std::fs::write(dir.join("lammps-state.data"), &text).unwrap();
    let ok = ductmix()
        .arg("check")
        .arg(dir.join("scene-back.toml"))
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&ok.stdout);
    assert!(ok.status.success() && out.contains("477 atoms"), "{out}");
    std::fs::write(
        dir.join("lammps-state.data"),
        text.replace("Atoms # sphere", "Atoms # atomic"),
    )
    .unwrap();
    let bad = ductmix()
        .arg("check")
        .arg(dir.join("scene-back.toml"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(bad.status.code(), Some(2), "{err}");
    assert!(
        err.contains("particles.initial_data") && err.contains("atom_style atomic"),
        "{err}"
    );
}

#[test]
fn force_removes_the_previous_runs_files_and_an_output_change_needs_none() {
    let dir = tmp("force");
    let out = dir.join("run");
    let run = |sets: &[&str], force: bool| {
        let mut c = ductmix();
        c.args(["run"])
            .arg(root().join("configs/quickstart.toml"))
            .arg("--out")
            .arg(&out)
            .args([
                "--set",
                "time.transits=0.2",
                "--set",
                "analysis.warmup_transits=0.1",
            ]);
        for s in sets {
            c.args(["--set", s]);
        }
        if force {
            c.arg("--force");
        }
        c.output().unwrap()
    };
    let a = run(&["output.snapshots=3", "output.vtk=true"], false);
    assert!(a.status.success(), "{}", String::from_utf8_lossy(&a.stderr));
    assert!(out.join("snapshot_002.csv").is_file() && out.join("particles_002.vtp").is_file());
    // Only [output] changed: the same configuration, no --force needed, and
    // the first run's extra snapshots are gone.
    let b = run(&["output.snapshots=1"], false);
    assert!(b.status.success(), "{}", String::from_utf8_lossy(&b.stderr));
    assert!(!out.join("snapshot_002.csv").exists() && !out.join("particles.pvd").exists());
    // Another configuration: refused without --force, cleared with it.
    let c = run(&["output.snapshots=2", "flow.r_lambda=900"], false);
    assert_eq!(c.status.code(), Some(2));
    let d = run(&["output.snapshots=2", "flow.r_lambda=900"], true);
    assert!(d.status.success(), "{}", String::from_utf8_lossy(&d.stderr));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    let files: Vec<&str> = m["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert!(files.contains(&"snapshot_001.csv") && files.contains(&"summary.json"));
    for f in std::fs::read_dir(&out).unwrap() {
        let n = f.unwrap().file_name().to_string_lossy().into_owned();
        assert!(
            n == "manifest.json" || n.starts_with('.') || files.contains(&n.as_str()),
            "{n} is not this run's"
        );
    }
}

#[test]
fn every_option_of_every_verb_has_help_text() {
    let verbs: &[&[&str]] = &[
        &["check"],
        &["params"],
        &["tracers"],
        &["run"],
        &["pde"],
        &["flow"],
        &["sweep", "plan"],
        &["sweep", "run"],
        &["sweep", "merge"],
        &["sweep", "compare"],
        &["paper"],
        &["figures"],
        &["accuracy"],
        &["bench"],
        &["keys"],
        &["schema"],
        &["completions"],
        &["man"],
    ];
    for v in verbs {
        let o = ductmix().args(*v).arg("--help").output().unwrap();
        assert!(o.status.success(), "{v:?}");
        let text = String::from_utf8_lossy(&o.stdout).into_owned();
        let lines: Vec<&str> = text.lines().collect();
        for (i, l) in lines.iter().enumerate() {
            let t = l.trim_start();
            if !t.starts_with("--") && !(t.starts_with('-') && t.chars().nth(2) == Some(',')) {
                continue;
            }
            // The help is on the line itself (after two spaces) or the next.
            let own = t
                .split_once("  ")
                .map(|(_, h)| !h.trim().is_empty())
                .unwrap_or(false);
            let next = lines
                .get(i + 1)
                .map(|n| {
                    let n = n.trim_start();
                    !n.is_empty() && !n.starts_with('-')
                })
                .unwrap_or(false);
            assert!(own || next, "{v:?}: option without help: {l}");
        }
    }
}

#[test]
fn the_duct_flows_fields_read_back_with_vtks_reader() {
    let dir = tmp("fields");
    let out = dir.join("flow");
    let o = ductmix()
        .args(["flow"])
        .arg(root().join("configs/duct-wall-2d.toml"))
        .arg("--out")
        .arg(&out)
        .arg("--vtk")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    if !vtk_reader_available() {
        return;
    }
    let r = Command::new("python3")
        .arg(root().join("tests/readers/read_particles.py"))
        .arg("--fields")
        .arg(out.join("fields.vtk"))
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let v: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    // The whole duct's cells (the CSV has one row per cell), u as a vector
    // along x.
    let rows = csv_rows(&out.join("fields.csv"));
    assert_eq!(v["cells"].as_u64().unwrap() as usize, rows);
    assert_eq!(v["arrays"]["velocity"], 3);
    for a in ["u", "k", "epsilon", "nu_t", "sigma_u"] {
        assert_eq!(v["arrays"][a], 1, "{a}");
    }
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let ub = s["bulk_velocity"].as_f64().unwrap();
    let umax = v["u_max"].as_f64().unwrap();
    assert!(
        umax > ub && umax < 1.5 * ub,
        "u_max {umax} against u_b {ub}"
    );
    assert_eq!(v["v_max"].as_f64().unwrap(), 0.0);
}
