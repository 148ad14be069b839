//! What every verb shares: error kinds with their exit codes, scene loading,
//! the output directory contract (manifest, summary, atomic writes, no silent
//! overwrite of another scene's results).

use ductmix_core::error::exit;
use ductmix_core::output::write_json_atomic;
use ductmix_core::{InputError, NumericalFailure};
use ductmix_scene::{Resolved, SceneError, load_scene_file, resolve};
use serde_json::{Value, json};
use std::fmt;
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

/// An error of a verb, carrying its exit code.
#[derive(Debug)]
pub enum CliError {
    Input(String),
    Numerical(String),
    Io(String),
    /// Stopped by SIGINT or SIGTERM after writing a checkpoint.
    Interrupted(String),
}

impl CliError {
    pub fn code(&self) -> i32 {
        match self {
            CliError::Input(_) => exit::BAD_INPUT,
            CliError::Numerical(_) => exit::NUMERICAL,
            CliError::Io(_) => 1,
            CliError::Interrupted(_) => 130,
        }
    }
}

impl fmt::Display for CliError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CliError::Input(s)
            | CliError::Numerical(s)
            | CliError::Io(s)
            | CliError::Interrupted(s) => f.write_str(s),
        }
    }
}

impl From<SceneError> for CliError {
    fn from(e: SceneError) -> Self {
        CliError::Input(e.to_string())
    }
}
impl From<InputError> for CliError {
    fn from(e: InputError) -> Self {
        CliError::Input(e.to_string())
    }
}
impl From<NumericalFailure> for CliError {
    fn from(e: NumericalFailure) -> Self {
        CliError::Numerical(e.to_string())
    }
}
impl From<std::io::Error> for CliError {
    fn from(e: std::io::Error) -> Self {
        CliError::Io(format!("I/O error: {e}"))
    }
}

/// Load, override and validate a scene file.
pub fn load_resolved(path: &Path, set: &[String]) -> Result<Resolved, CliError> {
    let scene = load_scene_file(path, set)?;
    let base = path.parent();
    Ok(resolve(&scene, base)?)
}

/// The git revision of the source tree, when known at build time or run time.
pub fn git_revision() -> Option<String> {
    let out = std::process::Command::new("git")
        .args(["rev-parse", "--short=12", "HEAD"])
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// The `--out DIR` of one run: the manifest is written at the start (status
/// "running") and at the end; every file goes through an atomic write.
pub struct OutDir {
    pub dir: PathBuf,
    started: Instant,
    start_unix: f64,
    manifest: Value,
}

impl OutDir {
    /// Prepare `dir` for a run of `verb` whose canonical configuration is
    /// `config`. An existing directory with a manifest of a different
    /// configuration is refused unless `force` is set.
    pub fn prepare(
        dir: &Path,
        verb: &str,
        name: &str,
        config: &Value,
        effects: &[String],
        force: bool,
    ) -> Result<Self, CliError> {
        if dir.exists() && !dir.is_dir() {
            return Err(CliError::Input(format!(
                "invalid value for `--out` = {}: exists and is not a directory",
                dir.display()
            )));
        }
        let mpath = dir.join("manifest.json");
        if mpath.exists() && !force {
            let old: Value = std::fs::read_to_string(&mpath)
                .ok()
                .and_then(|t| serde_json::from_str(&t).ok())
                .unwrap_or(Value::Null);
            if old.get("config") != Some(config)
                || old.get("verb").and_then(|v| v.as_str()) != Some(verb)
            {
                return Err(CliError::Input(format!(
                    "invalid value for `--out` = {}: it holds the results of another {} configuration; choose another directory or pass --force to overwrite",
                    dir.display(),
                    old.get("verb")
                        .and_then(|v| v.as_str())
                        .unwrap_or("(unknown)")
                )));
            }
        }
        std::fs::create_dir_all(dir)?;
        let manifest = json!({
            "program": "ductmix",
            "version": ductmix_core::VERSION,
            "git_revision": git_revision(),
            "verb": verb,
            "name": name,
            "config": config,
            "effects_on": effects,
            "threads": rayon::current_num_threads(),
            "status": "running",
            "start_time_unix": unix_now(),
        });
        let me = Self {
            dir: dir.to_path_buf(),
            started: Instant::now(),
            start_unix: unix_now(),
            manifest,
        };
        me.write_manifest()?;
        Ok(me)
    }

    fn write_manifest(&self) -> Result<(), CliError> {
        write_json_atomic(&self.dir.join("manifest.json"), &self.manifest)?;
        Ok(())
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// Extra manifest fields (e.g. resolved parameters).
    pub fn annotate(&mut self, key: &str, value: Value) {
        self.manifest[key] = value;
    }

    /// Record a status in the manifest without finishing (e.g. "interrupted").
    pub fn mark(&mut self, status: &str) -> Result<(), CliError> {
        self.manifest["status"] = json!(status);
        self.write_manifest()
    }

    /// Write `summary.json` and close the manifest with the given status.
    pub fn finish(mut self, summary: &Value, status: &str) -> Result<(), CliError> {
        write_json_atomic(&self.dir.join("summary.json"), summary)?;
        self.manifest["status"] = json!(status);
        self.manifest["start_time_unix"] = json!(self.start_unix);
        self.manifest["end_time_unix"] = json!(unix_now());
        self.manifest["wall_time_s"] = json!(self.started.elapsed().as_secs_f64());
        self.write_manifest()
    }
}

/// Progress: a bar redrawn in place when stderr is a terminal, plain log lines
/// (at most every 5 s) otherwise (CI, job arrays, redirected output).
pub struct Progress {
    last: Instant,
    label: String,
    tty: bool,
}

impl Progress {
    pub fn new(label: &str) -> Self {
        use std::io::IsTerminal;
        Self {
            last: Instant::now(),
            label: label.to_string(),
            tty: std::io::stderr().is_terminal(),
        }
    }
    pub fn tick(&mut self, done: u64, total: u64) {
        let frac = done as f64 / total.max(1) as f64;
        if self.tty {
            if self.last.elapsed().as_secs_f64() > 0.2 || done == total {
                self.last = Instant::now();
                let n = (frac * 40.0) as usize;
                eprint!(
                    "\r{} [{}{}] {:5.1} %",
                    self.label,
                    "#".repeat(n),
                    " ".repeat(40 - n.min(40)),
                    100.0 * frac
                );
                if done == total {
                    eprintln!();
                }
            }
        } else if self.last.elapsed().as_secs_f64() > 5.0 {
            self.last = Instant::now();
            eprintln!("{}: {:.1} % ({done}/{total})", self.label, 100.0 * frac);
        }
    }
}
