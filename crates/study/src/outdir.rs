//! The output directory of a study: its manifest (written at the start with
//! status "running" and closed at the end), the "finished with this
//! configuration?" check that sweeps and ladders use to skip work, and no
//! silent overwrite of another configuration's results. Also scene loading.

use crate::error::StudyError;
use ductmix_core::output::write_json_atomic;
use ductmix_scene::{Resolved, load_scene_file, resolve};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

/// Load, override and validate a scene file.
pub fn load_resolved(path: &Path, set: &[String]) -> Result<Resolved, StudyError> {
    let scene = load_scene_file(path, set)?;
    let base = path.parent();
    Ok(resolve(&scene, base)?)
}

/// The git revision of ductmix's own source, recorded when it was built
/// (`build.rs`); `None` for a build outside a git checkout. Not taken from
/// the working directory, which may be any repository of the user's.
pub fn git_revision() -> Option<String> {
    option_env!("DUCTMIX_GIT_REVISION").map(str::to_string)
}

/// A configuration without its `[output]` table (which does not change the
/// results).
pub(crate) fn without_output(c: &Value) -> Value {
    let mut c = c.clone();
    if let Some(m) = c.as_object_mut() {
        m.remove("output");
    }
    c
}

/// The files of a run directory, relative names, one level of folders
/// (`flow/…`) included; the lock and temporary files excluded.
fn run_files(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    let walk = |d: &Path, prefix: &str, out: &mut Vec<String>| -> Vec<PathBuf> {
        let mut sub = Vec::new();
        if let Ok(rd) = std::fs::read_dir(d) {
            for e in rd.filter_map(|e| e.ok()) {
                let name = e.file_name().to_string_lossy().into_owned();
                if name == LOCK_FILE || name.starts_with('.') || name == "manifest.json" {
                    continue;
                }
                let p = e.path();
                if p.is_dir() {
                    sub.push(p);
                } else {
                    out.push(format!("{prefix}{name}"));
                }
            }
        }
        sub
    };
    for s in walk(dir, "", &mut out) {
        let name = s
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        walk(&s, &format!("{name}/"), &mut out);
    }
    out.sort();
    out
}

/// Remove the files the previous run in `dir` listed in its manifest (older
/// manifests without a list: the files ductmix writes, by their kinds).
fn clear_previous(dir: &Path) -> Result<(), StudyError> {
    let old: Value = std::fs::read_to_string(dir.join("manifest.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(Value::Null);
    let listed: Vec<String> = match old.get("files").and_then(Value::as_array) {
        Some(a) => a
            .iter()
            .filter_map(|v| v.as_str().map(String::from))
            .collect(),
        None => run_files(dir)
            .into_iter()
            .filter(|n| {
                [
                    ".csv",
                    ".svg",
                    ".json",
                    ".vtk",
                    ".vtp",
                    ".pvd",
                    ".lammpstrj",
                    ".data",
                    ".log",
                    ".bin",
                ]
                .iter()
                .any(|x| n.ends_with(x))
            })
            .collect(),
    };
    for n in listed {
        // Only plain names inside the directory.
        if n.split('/').any(|c| c == ".." || c.is_empty()) {
            continue;
        }
        let p = dir.join(&n);
        if p.is_file() {
            std::fs::remove_file(&p).map_err(|e| ductmix_core::output::named(&p, e))?;
        }
    }
    Ok(())
}

fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// The `--out DIR` of one run: the manifest is written at the start (status
/// "running") and at the end; every file goes through an atomic write; the
/// directory is held exclusively while the run writes into it.
pub struct OutDir {
    pub dir: PathBuf,
    started: Instant,
    start_unix: f64,
    manifest: Value,
    _lock: DirLock,
}

/// The file that marks a directory as taken by a running ductmix.
pub const LOCK_FILE: &str = ".ductmix.lock";

fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_string())
        .or_else(|_| std::env::var("HOSTNAME"))
        .unwrap_or_else(|_| "unknown".into())
}

/// An exclusive hold on a run directory: `LOCK_FILE` created with
/// create-new (atomic, also on NFS v3+), holding the process id and host;
/// removed when the run ends. A lock left by a process of this host that
/// no longer exists (killed) is taken over; one of another host is
/// refused, naming it.
struct DirLock {
    path: PathBuf,
}

impl DirLock {
    fn take(dir: &Path) -> Result<Self, StudyError> {
        let path = dir.join(LOCK_FILE);
        let me = format!("{} {}\n", std::process::id(), host_name());
        for _ in 0..2 {
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(mut f) => {
                    use std::io::Write;
                    f.write_all(me.as_bytes())?;
                    return Ok(Self { path });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let held = std::fs::read_to_string(&path).unwrap_or_default();
                    let mut it = held.split_whitespace();
                    let (pid, host) = (it.next().unwrap_or(""), it.next().unwrap_or(""));
                    let gone = host == host_name()
                        && pid.parse::<u32>().is_ok()
                        && !Path::new("/proc").join(pid).exists()
                        && Path::new("/proc/self").exists();
                    if gone {
                        // Killed before it could clean up: take it over.
                        let _ = std::fs::remove_file(&path);
                        continue;
                    }
                    return Err(StudyError::Input(format!(
                        "invalid value for `--out` = {}: another ductmix (process {pid} on {host}) is writing into it; wait for it to end or choose another directory (if that process is gone, remove {})",
                        dir.display(),
                        path.display()
                    )));
                }
                Err(e) => {
                    return Err(StudyError::Io(format!(
                        "cannot create {}: {e}",
                        path.display()
                    )));
                }
            }
        }
        Err(StudyError::Io(format!("cannot take {}", path.display())))
    }
}

impl Drop for DirLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// The nearest enclosing directory of `dir` (not `dir` itself) that is a
/// single run's (a manifest of a `run`, `flow`, `pde` or `tracers` verb),
/// with its verb. Studies that hold runs of their own (`accuracy`, sweep
/// folders) are not single runs.
pub(crate) fn enclosing_run(dir: &Path) -> Option<(PathBuf, String)> {
    let abs = if dir.is_absolute() {
        dir.to_path_buf()
    } else {
        std::env::current_dir().ok()?.join(dir)
    };
    abs.ancestors().skip(1).find_map(|a| {
        let text = std::fs::read_to_string(a.join("manifest.json")).ok()?;
        let m: Value = serde_json::from_str(&text).ok()?;
        let verb = m.get("verb")?.as_str()?.to_string();
        ["run", "flow", "pde", "tracers"]
            .contains(&verb.as_str())
            .then(|| (a.to_path_buf(), verb))
    })
}

impl OutDir {
    /// Prepare `dir` for a run of `verb` whose canonical configuration is
    /// `config`. An existing directory with a manifest of a different
    /// configuration is refused unless `force` is set.
    ///
    /// With `clear` (a fresh run, not a resume) the files the previous run
    /// in `dir` wrote (its manifest's `files`) are removed first, so that a
    /// directory never mixes two runs' files (stale snapshots of a run with
    /// more of them, figures of another configuration). A change in
    /// `[output]` only is the same configuration: no `--force` is needed.
    pub fn prepare(
        dir: &Path,
        verb: &str,
        name: &str,
        config: &Value,
        effects: &[String],
        force: bool,
        clear: bool,
    ) -> Result<Self, StudyError> {
        if dir.symlink_metadata().is_ok() && !dir.exists() {
            let to = std::fs::read_link(dir).unwrap_or_default();
            return Err(StudyError::Io(format!(
                "I/O error: {}: a dangling symlink (to {}, which does not exist); create its target or choose another --out",
                dir.display(),
                to.display()
            )));
        }
        if dir.exists() && !dir.is_dir() {
            return Err(StudyError::Input(format!(
                "invalid value for `--out` = {}: exists and is not a directory",
                dir.display()
            )));
        }
        if let Some((owner, v)) = enclosing_run(dir) {
            return Err(StudyError::Input(format!(
                "invalid value for `--out` = {}: it lies inside {}, the directory of a `{v}` run, whose own outputs would mix with this one's; choose a directory outside it",
                dir.display(),
                owner.display()
            )));
        }
        let mpath = dir.join("manifest.json");
        if dir.is_dir() && !mpath.exists() && !force {
            // A user's own files: never overwritten without --force.
            let foreign: Vec<String> = std::fs::read_dir(dir)?
                .filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n != LOCK_FILE)
                .take(3)
                .collect();
            if !foreign.is_empty() {
                return Err(StudyError::Input(format!(
                    "invalid value for `--out` = {}: the directory holds files that are not a ductmix run's ({}{}); choose an empty or new directory, or pass --force to write into it",
                    dir.display(),
                    foreign.join(", "),
                    if foreign.len() == 3 { ", …" } else { "" }
                )));
            }
        }
        if mpath.exists() && !force {
            let old: Value = std::fs::read_to_string(&mpath)
                .ok()
                .and_then(|t| serde_json::from_str(&t).ok())
                .unwrap_or(Value::Null);
            if old.get("config").map(without_output) != Some(without_output(config))
                || old.get("verb").and_then(|v| v.as_str()) != Some(verb)
            {
                return Err(StudyError::Input(format!(
                    "invalid value for `--out` = {}: it holds the results of another {} configuration; choose another directory or pass --force to overwrite",
                    dir.display(),
                    old.get("verb")
                        .and_then(|v| v.as_str())
                        .unwrap_or("(unknown)")
                )));
            }
        }
        std::fs::create_dir_all(dir).map_err(|e| ductmix_core::output::named(dir, e))?;
        let lock = DirLock::take(dir)?;
        if clear && mpath.exists() {
            clear_previous(dir)?;
        }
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
            _lock: lock,
        };
        me.write_manifest()?;
        Ok(me)
    }

    fn write_manifest(&self) -> Result<(), StudyError> {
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
    pub fn mark(&mut self, status: &str) -> Result<(), StudyError> {
        self.manifest["status"] = json!(status);
        self.write_manifest()
    }

    /// Write `summary.json` and close the manifest with the given status
    /// and the list of the files in the directory (what `--force` removes).
    pub fn finish(mut self, summary: &Value, status: &str) -> Result<(), StudyError> {
        write_json_atomic(&self.dir.join("summary.json"), summary)?;
        self.manifest["files"] = json!(run_files(&self.dir));
        self.manifest["status"] = json!(status);
        self.manifest["start_time_unix"] = json!(self.start_unix);
        self.manifest["end_time_unix"] = json!(unix_now());
        self.manifest["wall_time_s"] = json!(self.started.elapsed().as_secs_f64());
        self.write_manifest()
    }
}

/// The manifest of `dir`, if it has a readable one.
pub fn read_manifest(dir: &Path) -> Option<Value> {
    serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).ok()?).ok()
}

/// The state of a run directory, from its manifest and files.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunStatus {
    /// Finished (manifest "ok" and a summary).
    Finished,
    /// Stopped by a numerical failure (manifest "failed").
    Failed,
    /// Stopped with a checkpoint to resume from.
    Interrupted,
    /// A manifest without a result or checkpoint (killed before either).
    Incomplete,
    /// No manifest.
    Missing,
}

impl RunStatus {
    /// The word used in merge reports.
    pub fn as_str(self) -> &'static str {
        match self {
            RunStatus::Finished => "ok",
            RunStatus::Failed => "failed",
            RunStatus::Interrupted => "interrupted",
            RunStatus::Incomplete => "incomplete",
            RunStatus::Missing => "missing",
        }
    }
}

/// The state of the run in `dir`.
pub fn run_status(dir: &Path) -> RunStatus {
    let m = read_manifest(dir);
    match m.as_ref().and_then(|m| m["status"].as_str()) {
        Some("ok") if dir.join("summary.json").is_file() => RunStatus::Finished,
        Some("failed") => RunStatus::Failed,
        _ if dir.join(crate::checkpoint::CHECKPOINT_FILE).is_file() => RunStatus::Interrupted,
        Some(_) => RunStatus::Incomplete,
        None => RunStatus::Missing,
    }
}

/// If `dir` holds a finished run of exactly `config`, its wall time [s].
pub fn finished_with(dir: &Path, config: &Value) -> Option<f64> {
    let m = read_manifest(dir)?;
    (m["status"] == "ok" && m.get("config") == Some(config))
        .then(|| m["wall_time_s"].as_f64().unwrap_or(f64::NAN))
}
