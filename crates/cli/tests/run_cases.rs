//! End-to-end runs from LAMMPS data files: a head-on impact at 100 m/s
//! (about 100× the typical relative speed) with the step at its limit t_c/5.
//! At k = 1 N/m the particles would pass through each other (δ_max = 2.5e-4 m
//! = 25 r): the run must stop with exit 3 naming the pair; with k raised so
//! that δ_max < 0.1 r it must complete.

use std::path::{Path, PathBuf};
use std::process::Command;

fn ductmix() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ductmix"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ductmix-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn write_case(dir: &Path, stiffness: f64, step: f64, duration: f64) -> PathBuf {
    let data = "head-on pair\n\n2 atoms\n2 atom types\n\n0 2e-4 xlo xhi\n0 2e-4 ylo yhi\n0 2e-4 zlo zhi\n\nAtoms # sphere\n\n\
1 1 2e-5 3000 8.9e-5 1e-4 1e-4\n2 2 2e-5 3000 1.11e-4 1e-4 1e-4\n\nVelocities\n\n1 50 0 0 0 0 0\n2 -50 0 0 0 0 0\n";
    std::fs::write(dir.join("pair.data"), data).unwrap();
    let scene = format!(
        "version = 1\nname = \"head-on\"\ndimension = 3\nseed = 1\n[domain]\nlength = [2e-4, 2e-4, 2e-4]\n[domain.faces]\n\
x_min = \"periodic\"\nx_max = \"periodic\"\ny_min = \"periodic\"\ny_max = \"periodic\"\nz_min = \"periodic\"\nz_max = \"periodic\"\n\
[particles]\nradius = 1e-5\ndensity = 3000.0\nvolume_fraction = 0.0\ninitial = \"lammps-data\"\ninitial_data = \"pair.data\"\n\
[time]\nstep = {step:e}\nduration = {duration:e}\n[effects.collisions]\nstiffness = {stiffness:e}\ndamping = 1e-6\n[analysis]\nslices = 2\nwarmup_transits = 0.0\n"
    );
    let p = dir.join("scene.toml");
    std::fs::write(&p, scene).unwrap();
    p
}

#[test]
fn soft_contact_at_100x_speed_is_a_reported_failure() {
    let dir = tmp("headon-soft");
    // t_c = π√(m_eff/k) = 7.875e-6 s at k = 1: step t_c/5.
    let scene = write_case(&dir, 1.0, 1.57e-6, 2e-5);
    let out = ductmix()
        .arg("run")
        .arg(&scene)
        .arg("--out")
        .arg(dir.join("out"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{err}");
    assert!(
        err.contains("particles 0 and 1")
            && err.contains("pass through")
            && err.contains("stiffness"),
        "{err}"
    );
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("out/summary.json")).unwrap())
            .unwrap();
    assert!(
        s["failure"]["entity"]
            .as_str()
            .unwrap()
            .contains("particles")
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn stiff_contact_at_100x_speed_completes() {
    let dir = tmp("headon-stiff");
    // k = 1e5 N/m: δ_max = 100 √(m_eff/k) = 0.079 r; t_c = 2.49e-8 s, step t_c/5.
    let scene = write_case(&dir, 1e5, 4.9e-9, 4e-7);
    let out = ductmix()
        .arg("run")
        .arg(&scene)
        .arg("--out")
        .arg(dir.join("out"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("out/summary.json")).unwrap())
            .unwrap();
    let o = s["max_overlap_ratio"].as_f64().unwrap();
    assert!(o > 0.05 && o < 0.1, "max δ/r = {o}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A LAMMPS data file as the initial state: the cross-check start runs.
#[test]
fn lammps_data_initial_state_runs() {
    let dir = tmp("lammps-start");
    let start =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/lammps/start-2d.data");
    std::fs::copy(&start, dir.join("start.data")).unwrap();
    let scene = "version = 1\nname = \"from-lammps\"\ndimension = 2\nseed = 1\n[domain]\nlength = [1.5e-3, 1.0e-3]\n[domain.faces]\n\
x_min = \"periodic\"\nx_max = \"periodic\"\ny_min = \"wall\"\ny_max = \"wall\"\n[particles]\nradius = 1e-5\ndensity = 3000.0\nvolume_fraction = 0.55\n\
initial = \"lammps-data\"\ninitial_data = \"start.data\"\n[time]\nstep = 4e-7\nduration = 4e-5\n[effects.collisions]\n";
    std::fs::write(dir.join("scene.toml"), scene).unwrap();
    let out = ductmix()
        .arg("run")
        .arg(dir.join("scene.toml"))
        .arg("--out")
        .arg(dir.join("out"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("out/summary.json")).unwrap())
            .unwrap();
    assert_eq!(s["steps"].as_u64(), Some(100));
    assert!(
        (s["particles_mean"].as_f64().unwrap() - 2626.0).abs() < 0.5,
        "{}",
        s["particles_mean"]
    );
    assert!(s["contacts_per_particle"].as_f64().unwrap() > 0.3);
    let _ = std::fs::remove_dir_all(&dir);
}
