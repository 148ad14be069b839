//! Atomic output: every file is written under a temporary name in the same
//! directory, synced, then renamed over the target. A reader (or a run killed
//! with SIGKILL at any moment) sees either the previous complete file or the new
//! complete file, never a truncated one.

use std::fs;
use std::io::{self, Write};
use std::path::Path;

/// Write `bytes` to `path` atomically. An error names the path, and the
/// temporary file is removed (a full disk leaves no `.NAME.tmpPID` behind).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("out");
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    let attempt = || -> io::Result<()> {
        fs::create_dir_all(dir)?;
        let mut f = fs::File::create(&tmp)?;
        if injected_fault(name) {
            return Err(io::Error::new(
                io::ErrorKind::StorageFull,
                format!("no space left on device (injected by {FAULT_VARIABLE})"),
            ));
        }
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        fs::rename(&tmp, path)
    };
    attempt().map_err(|e| {
        let _ = fs::remove_file(&tmp);
        named(path, e)
    })
}

/// An I/O error with the path it concerns (the bare error names none).
pub fn named(path: &Path, e: io::Error) -> io::Error {
    io::Error::new(e.kind(), format!("{}: {e}", path.display()))
}

/// The environment variable that makes [`write_atomic`] fail, as a full
/// disk would, for the files whose name it gives (comma-separated): how the
/// tests check what a run does when a write fails, without filling a disk.
pub const FAULT_VARIABLE: &str = "DUCTMIX_FAULT_WRITE";

fn injected_fault(name: &str) -> bool {
    static NAMES: std::sync::OnceLock<Vec<String>> = std::sync::OnceLock::new();
    NAMES
        .get_or_init(|| {
            std::env::var(FAULT_VARIABLE)
                .map(|v| v.split(',').map(|s| s.trim().to_string()).collect())
                .unwrap_or_default()
        })
        .iter()
        .any(|n| n == name)
}

/// Serialise `value` as pretty JSON and write it atomically.
pub fn write_json_atomic<T: serde::Serialize>(path: &Path, value: &T) -> io::Result<()> {
    let mut s = serde_json::to_string_pretty(value).map_err(io::Error::other)?;
    s.push('\n');
    write_atomic(path, s.as_bytes())
}

/// A CSV table built in memory and written atomically.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CsvTable {
    pub header: Vec<String>,
    pub rows: Vec<Vec<f64>>,
}

impl CsvTable {
    pub fn new(header: &[&str]) -> Self {
        Self {
            header: header.iter().map(|s| s.to_string()).collect(),
            rows: Vec::new(),
        }
    }
    pub fn push(&mut self, row: Vec<f64>) {
        debug_assert_eq!(row.len(), self.header.len());
        self.rows.push(row);
    }
    pub fn to_text(&self) -> String {
        let mut s = self.header_line();
        for r in &self.rows {
            s.push_str(&Self::row_line(r));
        }
        s
    }
    /// The header line (with its newline), as [`CsvTable::to_text`] writes it.
    pub fn header_line(&self) -> String {
        let mut s = self.header.join(",");
        s.push('\n');
        s
    }
    /// One row as a line (with its newline), as [`CsvTable::to_text`]
    /// writes it (shortest round-trip `{:e}` of every cell).
    pub fn row_line(r: &[f64]) -> String {
        let cells: Vec<String> = r.iter().map(|v| format!("{v:e}")).collect();
        let mut s = cells.join(",");
        s.push('\n');
        s
    }
    pub fn write(&self, path: &Path) -> io::Result<()> {
        write_atomic(path, self.to_text().as_bytes())
    }
    /// Read back a table written by [`CsvTable::write`].
    pub fn read(path: &Path) -> io::Result<Self> {
        let text = fs::read_to_string(path)?;
        let mut lines = text.lines();
        let header = lines
            .next()
            .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidData, "empty CSV"))?
            .split(',')
            .map(|s| s.to_string())
            .collect::<Vec<_>>();
        let mut rows = Vec::new();
        for (i, l) in lines.enumerate() {
            let row: Result<Vec<f64>, _> = l.split(',').map(|c| c.trim().parse::<f64>()).collect();
            let row = row.map_err(|e| {
                io::Error::new(
                    io::ErrorKind::InvalidData,
                    format!("{}: row {}: {e}", path.display(), i + 2),
                )
            })?;
            if row.len() != header.len() {
                return Err(io::Error::new(
                    io::ErrorKind::InvalidData,
                    format!(
                        "{}: row {} has {} cells, header {}",
                        path.display(),
                        i + 2,
                        row.len(),
                        header.len()
                    ),
                ));
            }
            rows.push(row);
        }
        Ok(Self { header, rows })
    }
    /// The column named `name`.
    pub fn column(&self, name: &str) -> Option<Vec<f64>> {
        let j = self.header.iter().position(|h| h == name)?;
        Some(self.rows.iter().map(|r| r[j]).collect())
    }
}
