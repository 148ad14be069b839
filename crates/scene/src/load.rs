//! Reading a scene: TOML text, `--set` overrides, and error messages that name
//! the key, the value and the reason (with line and column from the parser).

use crate::schema::Scene;
use ductmix_core::InputError;
use serde::Deserialize;
use std::fmt;
use std::path::{Path, PathBuf};

/// Why a scene could not be read.
#[derive(Debug, Clone)]
pub enum SceneError {
    /// The file could not be read.
    Io { path: PathBuf, message: String },
    /// TOML syntax, unknown key or wrong type (the parser's message, with
    /// line and column, plus a suggestion for a misspelt key).
    Parse {
        source_name: String,
        message: String,
    },
    /// A value that parses but is not acceptable.
    Invalid(InputError),
}

impl fmt::Display for SceneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SceneError::Io { path, message } => {
                write!(f, "cannot read scene file {}: {message}", path.display())
            }
            SceneError::Parse {
                source_name,
                message,
            } => write!(f, "{source_name}: {message}"),
            SceneError::Invalid(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for SceneError {}

impl From<InputError> for SceneError {
    fn from(e: InputError) -> Self {
        SceneError::Invalid(e)
    }
}

/// Levenshtein distance, for "did you mean" hints.
pub fn edit_distance(a: &str, b: &str) -> usize {
    let a: Vec<char> = a.chars().collect();
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for i in 1..=a.len() {
        let mut cur = vec![i; b.len() + 1];
        for j in 1..=b.len() {
            let sub = prev[j - 1] + usize::from(a[i - 1] != b[j - 1]);
            cur[j] = sub.min(prev[j] + 1).min(cur[j - 1] + 1);
        }
        prev = cur;
    }
    prev[b.len()]
}

/// The candidate closest to `word`, if it is close enough to be a typo.
pub fn closest<'a>(word: &str, candidates: impl IntoIterator<Item = &'a str>) -> Option<&'a str> {
    let (best, d) = candidates
        .into_iter()
        .map(|c| (c, edit_distance(word, c)))
        .min_by_key(|&(_, d)| d)?;
    (d <= (word.len() / 2).max(2)).then_some(best)
}

/// Add "did you mean" to serde's `unknown field` message.
fn enrich(message: &str) -> String {
    let mut out = message.trim_end().to_string();
    if let Some(start) = message.find("unknown field `") {
        let rest = &message[start + 15..];
        if let Some(end) = rest.find('`') {
            let word = &rest[..end];
            let expected: Vec<&str> = rest[end..].split('`').skip(2).step_by(2).collect();
            if let Some(s) = closest(word, expected.iter().copied()) {
                out.push_str(&format!("\nhint: did you mean `{s}`?"));
            }
        }
    }
    out
}

/// Every valid dotted path of the scene format (for `--set` checking).
pub fn valid_paths() -> Vec<String> {
    let value = toml::Value::try_from(Scene::fully_populated()).expect("scene serialises");
    let mut out = Vec::new();
    fn walk(prefix: &str, v: &toml::Value, out: &mut Vec<String>) {
        if let toml::Value::Table(t) = v {
            for (k, v) in t {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                walk(&p, v, out);
            }
        } else {
            out.push(prefix.to_string());
        }
    }
    walk("", &value, &mut out);
    // The duct variants of the mean flow.
    let duct = crate::schema::MeanFlow::KEpsilon(crate::schema::DuctFlow {
        bulk_velocity: Some(1.0),
        box_origin: Some([0.0, 0.0]),
        ..Default::default()
    });
    walk(
        "effects.mean_flow",
        &toml::Value::try_from(duct).expect("duct flow serialises"),
        &mut out,
    );
    out.dedup();
    // Fields of enum variants that the fully populated scene does not show.
    for extra in ["effects.drag.law", "effects.mean_flow.model"] {
        if !out.iter().any(|p| p == extra) {
            out.push(extra.to_string());
        }
    }
    out.sort();
    out.dedup();
    out
}

/// Apply one `key.path=value` override to a parsed TOML table. The value is
/// read as TOML (number, boolean, array, quoted string, inline table) or,
/// failing that, as a bare string. A table path takes an inline table and
/// replaces the whole table (so that `--set 'effects.drag={law="stokes"}'`
/// switches a variant without leaving its old fields behind). An effect
/// set to `false` or `"off"` is switched off (`--set effects.turbulence=off`),
/// one set to `true` or `"on"` is switched on with its defaults; `time.duration`
/// and `time.transits` replace each other (a scene gives one of them). Paths
/// that do not exist are errors naming the closest one.
pub fn apply_override(table: &mut toml::Table, assignment: &str) -> Result<(), SceneError> {
    let (path, raw) = assignment.split_once('=').ok_or_else(|| {
        InputError::new(
            "--set",
            assignment,
            "expected key.path=value, e.g. --set flow.r_lambda=300",
        )
    })?;
    let path = path.trim();
    let raw = raw.trim();
    if let Some(effect) = path
        .strip_prefix("effects.")
        .filter(|e| EFFECTS.contains(e))
    {
        let on = match raw.trim_matches('"') {
            "false" | "off" => false,
            "true" | "on" => true,
            _ => return apply_value(table, path, raw),
        };
        let effects = table
            .entry("effects")
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        let Some(effects) = effects.as_table_mut() else {
            return Err(
                InputError::new("--set", path, "`effects` is not a table in the scene").into(),
            );
        };
        if on {
            effects
                .entry(effect)
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        } else {
            effects.remove(effect);
        }
        return Ok(());
    }
    if let Some(other) = match path {
        "time.duration" => Some("transits"),
        "time.transits" => Some("duration"),
        _ => None,
    } {
        if let Some(t) = table.get_mut("time").and_then(|t| t.as_table_mut()) {
            t.remove(other);
        }
    }
    apply_value(table, path, raw)
}

/// The effects a scene may switch on and off by name.
const EFFECTS: [&str; 5] = ["collisions", "drag", "turbulence", "mean_flow", "gravity"];

/// Set `path` to the TOML value `raw` (a bare string where it is not TOML).
fn apply_value(table: &mut toml::Table, path: &str, raw: &str) -> Result<(), SceneError> {
    let paths = valid_paths();
    let table_path =
        raw.starts_with('{') && paths.iter().any(|p| p.starts_with(&format!("{path}.")));
    if !table_path && !paths.iter().any(|p| p == path) {
        let hint = closest(path, paths.iter().map(|s| s.as_str()))
            .map(|c| format!("; the closest valid path is `{c}`"))
            .unwrap_or_default();
        return Err(InputError::new(
            "--set",
            path,
            format!("no such key in the scene format{hint}"),
        )
        .into());
    }
    let value = match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
        Ok(mut t) => t.remove("v").expect("key v"),
        Err(_) => toml::Value::String(raw.to_string()),
    };
    let mut cur = table;
    let parts: Vec<&str> = path.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        if i + 1 == parts.len() {
            cur.insert(part.to_string(), value);
            break;
        }
        let entry = cur
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cur = match entry {
            toml::Value::Table(t) => t,
            other => {
                return Err(InputError::new(
                    "--set",
                    path,
                    format!(
                        "`{}` is a {} in the scene, not a table",
                        parts[..=i].join("."),
                        other.type_str()
                    ),
                )
                .into());
            }
        };
    }
    Ok(())
}

/// Parse scene text with overrides applied. `source_name` is used in messages.
pub fn parse_scene(
    text: &str,
    source_name: &str,
    overrides: &[String],
) -> Result<Scene, SceneError> {
    let parse_err = |e: toml::de::Error| SceneError::Parse {
        source_name: source_name.to_string(),
        message: enrich(&e.to_string()),
    };
    if overrides.is_empty() {
        return toml::from_str::<Scene>(text).map_err(parse_err);
    }
    let mut table: toml::Table = toml::from_str(text).map_err(parse_err)?;
    for o in overrides {
        apply_override(&mut table, o)?;
    }
    let source_name = format!("{source_name} (after --set)");
    Scene::deserialize(toml::Value::Table(table.clone())).map_err(|e| {
        // A value has no position once set: the table written out and read
        // again gives the error its line, and so the key it concerns.
        let located = toml::to_string(&table)
            .ok()
            .and_then(|t| toml::from_str::<Scene>(&t).err());
        SceneError::Parse {
            source_name,
            message: enrich(&located.map_or_else(|| e.to_string(), |l| l.to_string())),
        }
    })
}

/// Read and parse a scene file.
pub fn load_scene_file(path: &Path, overrides: &[String]) -> Result<Scene, SceneError> {
    let text = std::fs::read_to_string(path).map_err(|e| SceneError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    parse_scene(&text, &path.display().to_string(), overrides)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn effects_switch_off_and_on_and_duration_replaces_transits() {
        let mut t: toml::Table = toml::from_str(
            "[time]\ntransits = 3.0\n[effects.drag]\nlaw = \"quadratic\"\n[effects.turbulence]\n",
        )
        .unwrap();
        apply_override(&mut t, "effects.turbulence=off").unwrap();
        apply_override(&mut t, "effects.drag=\"off\"").unwrap();
        apply_override(&mut t, "effects.collisions=on").unwrap();
        let e = t["effects"].as_table().unwrap();
        assert!(!e.contains_key("turbulence") && !e.contains_key("drag"));
        assert!(e["collisions"].as_table().unwrap().is_empty());
        apply_override(&mut t, "time.duration=1e-3").unwrap();
        assert!(!t["time"].as_table().unwrap().contains_key("transits"));
        apply_override(&mut t, "time.transits=2").unwrap();
        assert!(!t["time"].as_table().unwrap().contains_key("duration"));
        assert!(apply_override(&mut t, "effects.turbulance=off").is_err());
    }

    #[test]
    fn typo_hint() {
        assert_eq!(closest("sede", ["seed", "name", "version"]), Some("seed"));
        assert_eq!(closest("zzzzzzzz", ["seed"]), None);
    }

    #[test]
    fn a_table_path_takes_an_inline_table_and_replaces_the_table() {
        let mut t: toml::Table =
            toml::from_str("[effects.drag]\nlaw = \"quadratic\"\ndrag_coefficient = 0.45\n")
                .unwrap();
        apply_override(&mut t, "effects.drag={law = \"stokes\"}").unwrap();
        let drag = t["effects"]["drag"].as_table().unwrap();
        assert_eq!(drag.len(), 1);
        assert_eq!(drag["law"].as_str(), Some("stokes"));
        // Not a table path: still refused with the closest valid one.
        assert!(apply_override(&mut t, "effects.dragg={law = \"stokes\"}").is_err());
    }

    #[test]
    fn paths_cover_nested_keys() {
        let p = valid_paths();
        for k in [
            "flow.r_lambda",
            "particles.radius",
            "effects.collisions.stiffness",
            "effects.drag.law",
        ] {
            assert!(p.iter().any(|x| x == k), "{k} missing from {p:?}");
        }
    }

    #[test]
    fn override_unknown_path_names_closest() {
        let mut t = toml::Table::new();
        let e = apply_override(&mut t, "flow.r_lamda=3")
            .unwrap_err()
            .to_string();
        assert!(e.contains("flow.r_lambda"), "{e}");
    }
}
