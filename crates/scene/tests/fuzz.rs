//! Property-based fuzz of the scene parser and validator: mutated versions of
//! the scenes in `configs/` and random `--set` overrides must give a scene or
//! an error, never a panic. Bounded (a few thousand cases, seconds); run longer
//! by hand with PROPTEST_CASES=100000.

use ductmix_scene::{parse_scene, resolve};
use proptest::prelude::*;

fn corpus() -> Vec<String> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
    let mut v: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.extension().and_then(|s| s.to_str()) == Some("toml"))
        .map(|p| std::fs::read_to_string(p).unwrap())
        .collect();
    v.sort();
    v
}

/// Values that stress the validator: zero, negative, huge, tiny, NaN-like,
/// wrong types.
const VALUES: &[&str] = &[
    "0",
    "-1",
    "1e308",
    "1e-308",
    "nan",
    "inf",
    "-inf",
    "\"x\"",
    "[]",
    "[1e6, 1e6]",
    "true",
    "{}",
    "3",
    "1000000",
    "0.64",
    "0.84",
    "2.5",
];

fn run(text: &str, overrides: &[String]) {
    if let Ok(scene) = parse_scene(text, "fuzz", overrides) {
        let _ = resolve(&scene, None);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 20_000, .. ProptestConfig::default() })]

    /// Line-level mutations: delete, duplicate or replace the value of a line.
    #[test]
    fn mutated_scenes_never_panic(which in 0usize..8, ops in prop::collection::vec((0usize..200, 0usize..3, 0usize..VALUES.len()), 1..6)) {
        let c = corpus();
        let mut lines: Vec<String> = c[which % c.len()].lines().map(|s| s.to_string()).collect();
        for (at, op, val) in ops {
            if lines.is_empty() { break; }
            let i = at % lines.len();
            match op {
                0 => { lines.remove(i); }
                1 => { let l = lines[i].clone(); lines.insert(i, l); }
                _ => {
                    if let Some((k, _)) = lines[i].split_once('=') {
                        lines[i] = format!("{k}= {}", VALUES[val]);
                    }
                }
            }
        }
        run(&lines.join("\n"), &[]);
    }

    /// Byte-level noise anywhere in the text.
    #[test]
    fn noisy_bytes_never_panic(which in 0usize..8, noise in prop::collection::vec((0usize..4000, any::<u8>()), 1..8)) {
        let c = corpus();
        let mut bytes = c[which % c.len()].clone().into_bytes();
        for (at, b) in noise {
            let i = at % bytes.len().max(1);
            bytes[i] = b;
        }
        run(&String::from_utf8_lossy(&bytes), &[]);
    }

    /// `--set` with random paths (valid, misspelt, nested into scalars) and values.
    #[test]
    fn random_overrides_never_panic(which in 0usize..8, path in "[a-z_.]{1,30}", val in 0usize..VALUES.len(), valid in any::<bool>()) {
        let c = corpus();
        let paths = ductmix_scene::valid_paths();
        let p = if valid { paths[path.len() % paths.len()].clone() } else { path };
        run(&c[which % c.len()], &[format!("{p}={}", VALUES[val])]);
    }
}
