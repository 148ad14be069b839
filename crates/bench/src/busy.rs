//! `ductmix bench busy`: what threads cost on a machine that is busy with
//! other work. Whole `ductmix run` processes of a short quickstart scene are
//! timed alone and two at once, with one and with two threads each; on a
//! 2-core machine two runs of two threads each oversubscribe the cores 2:1,
//! as on a shared workstation or an oversubscribed node. With `--binary` an
//! other build runs the same rounds, alternated with this one, so that two
//! builds are compared in one sitting.

use ductmix_study::StudyError as CliError;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

/// The quickstart scene (`configs/quickstart.toml`) without its PDE and at
/// 0.6 transits: long enough (a few seconds) that process start and output
/// do not dominate, short enough for rounds.
const SCENE: &str = r#"
version = 1
name = "busy-bench"
dimension = 2
seed = 1
[domain]
length = [0.01, 0.002]
[particles]
radius = 1e-5
density = 3000.0
volume_fraction = 0.2
initial = "random"
[flow]
r_lambda = 1000.0
[time]
transits = 0.6
[effects.collisions]
stiffness = 1.0
damping = 1e-6
[effects.drag]
law = "quadratic"
drag_coefficient = 0.45
[effects.turbulence]
integrator = "exact"
[effects.mean_flow]
model = "uniform"
[analysis]
slices = 20
boxes = 20
warmup_transits = 0.2
"#;

/// Smoke size: a tenth of the transits.
const SMOKE_TRANSITS: &str = "time.transits=0.06";

fn io_err(p: &Path, e: std::io::Error) -> CliError {
    CliError::Io(format!("{}: {e}", p.display()))
}

/// One timed configuration: `copies` runs at once with `threads` each.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Config {
    threads: usize,
    copies: usize,
}

const CONFIGS: [Config; 4] = [
    Config {
        threads: 1,
        copies: 1,
    },
    Config {
        threads: 2,
        copies: 1,
    },
    Config {
        threads: 1,
        copies: 2,
    },
    Config {
        threads: 2,
        copies: 2,
    },
];

/// Starts `c.copies` runs of `exe` at once and returns the wall time until
/// the last has finished [s].
fn time_config(
    exe: &Path,
    scene: &Path,
    dir: &Path,
    c: Config,
    smoke: bool,
) -> Result<f64, CliError> {
    let t = Instant::now();
    let mut children = Vec::new();
    for k in 0..c.copies {
        let out = dir.join(format!("run-{k}"));
        let mut cmd = Command::new(exe);
        cmd.arg("--threads")
            .arg(c.threads.to_string())
            .arg("run")
            .arg(scene)
            .arg("--out")
            .arg(&out)
            .arg("--force")
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        if smoke {
            cmd.arg("--set").arg(SMOKE_TRANSITS);
        }
        children.push(cmd.spawn().map_err(|e| io_err(exe, e))?);
    }
    for ch in children {
        let o = ch.wait_with_output().map_err(|e| io_err(exe, e))?;
        if !o.status.success() {
            return Err(CliError::Input(format!(
                "bench busy: {} failed ({}): {}",
                exe.display(),
                o.status,
                String::from_utf8_lossy(&o.stderr)
            )));
        }
    }
    Ok(t.elapsed().as_secs_f64())
}

/// The oversubscription benchmark: `rounds` rounds, each timing the four
/// configurations for this binary and then for `other` (if given); prints
/// the best of the rounds of each (interference only ever slows a run
/// down) and the ratios the issue's target is stated in.
pub fn bench_busy(smoke: bool, rounds: usize, other: Option<&Path>) -> Result<(), CliError> {
    let me = std::env::current_exe().map_err(|e| io_err(Path::new("the running executable"), e))?;
    let dir = std::env::temp_dir().join(format!("ductmix-busy-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| io_err(&dir, e))?;
    let scene = dir.join("scene.toml");
    std::fs::write(&scene, SCENE).map_err(|e| io_err(&scene, e))?;
    let mut exes: Vec<(String, PathBuf)> = vec![("this build".into(), me)];
    if let Some(o) = other {
        exes.push((format!("other ({})", o.display()), o.to_path_buf()));
    }
    // times[e][c] = one wall time per round.
    let mut times = vec![vec![Vec::new(); CONFIGS.len()]; exes.len()];
    let result = (|| {
        for _ in 0..rounds.max(1) {
            for (e, (_, exe)) in exes.iter().enumerate() {
                for (c, cfg) in CONFIGS.iter().enumerate() {
                    times[e][c].push(time_config(exe, &scene, &dir, *cfg, smoke)?);
                }
            }
        }
        Ok::<(), CliError>(())
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result?;
    let best = |v: &Vec<f64>| v.iter().cloned().fold(f64::INFINITY, f64::min);
    println!(
        "busy machine: {} quickstart runs (2D, 12,700 disks, {} transits, no PDE), wall time until the last of the runs started at once has finished; best of {} alternated rounds; {} cores",
        if smoke { "smoke-size" } else { "short" },
        if smoke { "0.06" } else { "0.6" },
        rounds.max(1),
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    );
    println!(
        "{:<44} {:>10} {:>10} {:>10} {:>10} {:>12} {:>12}",
        "build", "1×1t [s]", "1×2t [s]", "2×1t [s]", "2×2t [s]", "alone 1t/2t", "busy 2t/1t"
    );
    for (e, (name, _)) in exes.iter().enumerate() {
        let b: Vec<f64> = times[e].iter().map(best).collect();
        println!(
            "{:<44} {:>10.3} {:>10.3} {:>10.3} {:>10.3} {:>12.2} {:>12.2}",
            name,
            b[0],
            b[1],
            b[2],
            b[3],
            b[0] / b[1],
            b[3] / b[2]
        );
    }
    if exes.len() == 2 {
        let alone2 = |e: usize| best(&times[e][1]);
        println!(
            "alone with 2 threads, other / this build: {:.3} (> 1: this build is faster)",
            alone2(1) / alone2(0)
        );
    }
    println!(
        "target: busy 2t/1t ≤ 1.10 (two runs of two threads each on the cores no slower than two runs of one thread each)"
    );
    super::summary_row(
        "threads on a busy machine",
        format!(
            "{:.2}× alone (2t/1t speed-up)",
            best(&times[0][0]) / best(&times[0][1])
        ),
        format!("{:.2}", best(&times[0][3]) / best(&times[0][2])),
        "two runs at once: 2 threads each / 1 thread each (target ≤ 1.10)",
    );
    Ok(())
}
