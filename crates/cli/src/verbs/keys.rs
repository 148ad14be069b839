//! `ductmix schema` (the JSON Schema of the scene format, generated from the
//! schema types) and `ductmix keys` (every key with its type, default,
//! allowed values and doc line, read off that schema).

use crate::common::CliError;
use ductmix_scene::Scene;
use serde_json::Value;

/// The JSON Schema of a scene (draft 2020-12), from the schema types and
/// their doc comments.
pub fn scene_schema() -> Value {
    serde_json::to_value(schemars::schema_for!(Scene)).unwrap_or(Value::Null)
}

pub fn schema() -> Result<(), CliError> {
    let s =
        serde_json::to_string_pretty(&scene_schema()).map_err(|e| CliError::Io(e.to_string()))?;
    say!("{s}");
    Ok(())
}

/// One scene key as `keys` lists it.
#[derive(Debug, Clone, PartialEq)]
pub struct Key {
    pub path: String,
    pub kind: String,
    pub default: Option<Value>,
    /// Allowed values of a choice; the range of a number.
    pub allowed: Option<String>,
    pub doc: String,
}

fn resolve<'a>(root: &'a Value, s: &'a Value) -> &'a Value {
    match s.get("$ref").and_then(Value::as_str) {
        Some(r) => r
            .strip_prefix("#/$defs/")
            .and_then(|n| root["$defs"].get(n))
            .map(|d| resolve(root, d))
            .unwrap_or(s),
        None => s,
    }
}

/// The schemas a value may take, `null` dropped (an optional key).
fn alternatives<'a>(root: &'a Value, s: &'a Value) -> Vec<&'a Value> {
    let s = resolve(root, s);
    for k in ["anyOf", "oneOf"] {
        if let Some(v) = s.get(k).and_then(Value::as_array) {
            return v
                .iter()
                .flat_map(|x| alternatives(root, x))
                .filter(|x| x.get("type").and_then(Value::as_str) != Some("null"))
                .collect();
        }
    }
    vec![s]
}

/// The doc comment's first sentence (a full stop before a capital; "eq. 12"
/// does not end one).
fn first_sentence(d: &str) -> String {
    let d = d.split_whitespace().collect::<Vec<_>>().join(" ");
    let b = d.as_bytes();
    for i in 0..b.len().saturating_sub(2) {
        if b[i] == b'.' && b[i + 1] == b' ' && b[i + 2].is_ascii_uppercase() {
            return d[..=i].to_string();
        }
    }
    d
}

fn type_name(s: &Value) -> String {
    match &s["type"] {
        Value::String(t) => t.clone(),
        Value::Array(a) => a
            .iter()
            .filter_map(Value::as_str)
            .filter(|t| *t != "null")
            .collect::<Vec<_>>()
            .join("|"),
        _ if s.get("enum").is_some() || s.get("const").is_some() => "string".into(),
        _ => "value".into(),
    }
}

/// Walk the schema below `prefix`.
fn walk(
    root: &Value,
    s: &Value,
    prefix: &str,
    doc: &str,
    default: Option<&Value>,
    out: &mut Vec<Key>,
) {
    let alts = alternatives(root, s);
    let objects: Vec<&Value> = alts
        .iter()
        .copied()
        .filter(|a| a.get("properties").is_some())
        .collect();
    if !objects.is_empty() {
        // A table (or a tagged choice of tables: their keys merged).
        let mut seen: Vec<String> = Vec::new();
        for o in objects {
            let props = o["properties"].as_object().cloned().unwrap_or_default();
            for (k, v) in props {
                let path = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                if seen.contains(&path) {
                    // A tag (`law`, `model`): collect its values.
                    if let Some(key) = out.iter_mut().find(|x| x.path == path) {
                        if let Some(c) = v.get("const").and_then(Value::as_str) {
                            let a = key.allowed.get_or_insert_with(String::new);
                            if !a.split(" | ").any(|x| x == c) {
                                a.push_str(&format!(" | {c}"));
                            }
                        }
                    }
                    continue;
                }
                seen.push(path.clone());
                let d = v
                    .get("description")
                    .and_then(Value::as_str)
                    .unwrap_or("")
                    .to_string();
                walk(root, &v, &path, &d, v.get("default"), out);
            }
        }
        return;
    }
    let s1 = alts.first().copied().unwrap_or(s);
    let mut values: Vec<String> = Vec::new();
    for a in &alts {
        if let Some(e) = a.get("enum").and_then(Value::as_array) {
            values.extend(e.iter().filter_map(Value::as_str).map(String::from));
        }
        if let Some(c) = a.get("const").and_then(Value::as_str) {
            values.push(c.to_string());
        }
    }
    // The range the schema states (inclusive or exclusive bounds).
    let lower = s1
        .get("exclusiveMinimum")
        .map(|a| format!("> {a}"))
        .or_else(|| s1.get("minimum").map(|a| format!(">= {a}")));
    let upper = s1
        .get("exclusiveMaximum")
        .map(|b| format!("< {b}"))
        .or_else(|| s1.get("maximum").map(|b| format!("<= {b}")));
    let range = match (lower, upper) {
        (Some(a), Some(b)) => Some(format!("{a}, {b}")),
        (a, b) => a.or(b),
    };
    // The key's own doc, else its type's (not a variant's).
    let doc = if doc.is_empty() {
        resolve(root, s)
            .get("description")
            .and_then(Value::as_str)
            .unwrap_or("")
            .to_string()
    } else {
        doc.to_string()
    };
    out.push(Key {
        path: prefix.to_string(),
        kind: if s1.get("items").is_some() {
            format!("array of {}", type_name(resolve(root, &s1["items"])))
        } else {
            type_name(s1)
        },
        default: default.cloned().or_else(|| s1.get("default").cloned()),
        allowed: if values.is_empty() {
            range
        } else {
            Some(values.join(" | "))
        },
        doc: first_sentence(&doc),
    });
}

/// Every key of the scene format.
pub fn scene_keys() -> Vec<Key> {
    let root = scene_schema();
    let mut out = Vec::new();
    walk(&root, &root, "", "", None, &mut out);
    out
}

pub fn keys(prefix: Option<&str>) -> Result<(), CliError> {
    let all = scene_keys();
    let shown: Vec<&Key> = all
        .iter()
        .filter(|k| prefix.is_none_or(|p| k.path == p || k.path.starts_with(&format!("{p}."))))
        .collect();
    if shown.is_empty() {
        return Err(CliError::Input(format!(
            "invalid value for `PREFIX` = {}: no scene key starts with it (top-level tables: {})",
            prefix.unwrap_or(""),
            {
                let mut t: Vec<&str> = all
                    .iter()
                    .map(|k| k.path.split('.').next().unwrap_or(""))
                    .collect();
                t.dedup();
                t.join(", ")
            }
        )));
    }
    for k in shown {
        let mut line = format!("{}  ({})", k.path, k.kind);
        if let Some(d) = &k.default {
            line.push_str(&format!("  default {d}"));
        }
        if let Some(a) = &k.allowed {
            line.push_str(&format!("  [{a}]"));
        }
        say!("{line}");
        if !k.doc.is_empty() {
            say!("    {}", k.doc);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_valid_key_path_is_listed() {
        let keys = scene_keys();
        let listed: Vec<&str> = keys.iter().map(|k| k.path.as_str()).collect();
        for p in ductmix_scene::valid_paths() {
            assert!(
                listed
                    .iter()
                    .any(|k| *k == p || k.starts_with(&format!("{p}."))),
                "{p} is a valid path but `keys` does not list it"
            );
        }
        let ow = keys
            .iter()
            .find(|k| k.path == "output.overlap_warning")
            .unwrap();
        assert_eq!(ow.default, Some(serde_json::json!(0.05)));
        assert!(ow.doc.contains("overlap"), "{}", ow.doc);
        let r = keys.iter().find(|k| k.path == "particles.radius").unwrap();
        assert_eq!(r.allowed.as_deref(), Some("> 0"), "{r:?}");
        let v = keys
            .iter()
            .find(|k| k.path == "particles.volume_fraction")
            .unwrap();
        assert_eq!(v.allowed.as_deref(), Some(">= 0.0, < 0.84"), "{v:?}");
        let scheme = keys.iter().find(|k| k.path == "time.scheme").unwrap();
        assert!(
            scheme
                .allowed
                .as_deref()
                .unwrap_or("")
                .contains("multi-rate"),
            "{scheme:?}"
        );
    }
}

#[cfg(test)]
mod committed {
    /// docs/scene.schema.json is the schema the types generate (regenerate
    /// with `ductmix schema > docs/scene.schema.json`).
    #[test]
    fn the_committed_schema_is_current() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/scene.schema.json");
        let committed: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert_eq!(
            committed,
            super::scene_schema(),
            "docs/scene.schema.json is stale: ductmix schema > docs/scene.schema.json"
        );
    }
}
