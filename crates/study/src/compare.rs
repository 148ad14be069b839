//! Paired comparison of two values of one sweep axis (for instance
//! `time.scheme` = "fixed" against "multi-rate"): for every combination of
//! the other axes, the cases that differ only in that axis and share a seed
//! are pairs; per quantity, the means of both, their difference and its
//! size in combined standard errors, and an equivalence verdict with the
//! multiple comparisons accounted for (Holm).
//!
//! **The test.** Quantity q of scene s has a relative margin r_q (a few per
//! cent, stated in [`QUANTITIES`]). The difference Δ of the means is
//! equivalent when the part of |Δ| beyond r_q |mean| is explained by chance:
//! e = max(0, |Δ| − r_q |m_base|) / SE with SE the standard error of the
//! mean paired difference (the pairs share a seed: tracers and inflow), p =
//! P(|T| ≥ e) with T a Student t of n − 1 degrees of freedom. The table also
//! gives Δ in combined standard errors √(SE_a² + SE_b²) of the two means. Holm's step-down procedure over every (scene, quantity) at
//! family-wise level α = 0.05 then rejects equivalence only where the excess
//! is significant: identical schemes fail with probability ≤ 5 % whatever
//! the number of comparisons; the effective margin is r_q |m| plus t SE
//! with t from Holm's step (about 6 at the first of 21, 2.8 at the last
//! for five pairs), and never less than 2.5 SE.

use crate::error::StudyError;
use crate::outdir::{RunStatus, run_status};
use crate::sweep::{Plan, case_dir};
use serde_json::Value;
use statrs::distribution::{ContinuousCDF, StudentsT};
use std::collections::BTreeMap;
use std::path::Path;

/// The compared quantities: (name, summary key, relative margin r_q, why).
pub const QUANTITIES: [(&str, &str, f64, &str); 7] = [
    (
        "dΛ/dx",
        "mixing_slope",
        0.03,
        "the paper's headline; below the 3-4 % seed scatter of one case",
    ),
    (
        "x_90 (extrapolated)",
        "x90",
        0.03,
        "as dΛ/dx, of which it is the inverse",
    ),
    (
        "D(0.8 Lx)",
        "dispersion_coefficient",
        0.05,
        "an erf fit at one slice: noisier than the slope",
    ),
    (
        "MSD exponent",
        "msd_exponent",
        0.03,
        "the ballistic-to-diffusive exponent, of order 1-2",
    ),
    (
        "overlap mean δ/r",
        "overlap_ratio_mean",
        0.05,
        "histogram bins of 0.001 r: coarse at δ ≈ 0.0005 r",
    ),
    (
        "overlap p99 δ/r",
        "overlap_ratio_p99",
        0.05,
        "one histogram bin wide at the dilute scenes",
    ),
    (
        "ρv",
        "volume_fraction_measured",
        0.01,
        "set by the inflow: any bias would be a leak",
    ),
];

/// One row of the comparison.
#[derive(Debug, Clone)]
pub struct ComparisonRow {
    pub scene: String,
    pub quantity: &'static str,
    pub pairs: usize,
    pub base_mean: f64,
    pub base_se: f64,
    pub other_mean: f64,
    pub other_se: f64,
    /// Mean of the paired differences other − base.
    pub diff: f64,
    /// Δ in combined standard errors √(SE_a² + SE_b²).
    pub diff_in_se: f64,
    /// Standard error of the mean paired difference.
    pub paired_se: f64,
    pub relative_margin: f64,
    pub p_value: f64,
    pub equivalent: bool,
}

/// The comparison of a sweep folder.
#[derive(Debug, Clone)]
pub struct Comparison {
    pub axis: String,
    pub base: String,
    pub other: String,
    pub rows: Vec<ComparisonRow>,
}

fn mean_se(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    if v.len() < 2 {
        return (m, f64::NAN);
    }
    let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1.0);
    (m, (var / n).sqrt())
}

/// x_90 of a case: where Λ reaches 0.9 n_s, else where the fitted line
/// `lambda_fit` of lambda.csv reaches it.
fn x90(dir: &Path, summary: &Value, boxes: f64) -> f64 {
    if let Some(x) = summary["mixing_length_90"].as_f64() {
        return x;
    }
    if let Some(x) = summary["mixing_length_90_extrapolated"].as_f64() {
        return x;
    }
    let Some(pts) = crate::sweep::lambda_table_columns(dir, "lambda_fit") else {
        return f64::NAN;
    };
    if pts.len() < 2 {
        return f64::NAN;
    }
    let ((x0, y0), (x1, y1)) = (pts[0], pts[pts.len() - 1]);
    let slope = (y1 - y0) / (x1 - x0);
    if slope.is_nan() || slope <= 0.0 {
        return f64::NAN;
    }
    x0 + (0.9 * boxes - y0) / slope
}

/// Compare `base` and `other` of sweep axis `axis` in the sweep folder
/// `dir` (finished cases only; a pair needs both of its cases).
pub fn compare(dir: &Path, axis: &str, base: &str, other: &str) -> Result<Comparison, StudyError> {
    let text = std::fs::read_to_string(dir.join("sweep.json")).map_err(|e| {
        StudyError::Input(format!(
            "invalid value for `DIR` = {}: no sweep.json ({e}); run `ductmix sweep run` first",
            dir.display()
        ))
    })?;
    let p: Plan =
        serde_json::from_str(&text).map_err(|e| StudyError::Input(format!("sweep.json: {e}")))?;
    let strip = |v: &str| v.trim_matches('"').to_string();
    if !p.axes.iter().any(|a| a == axis) {
        return Err(StudyError::Input(format!(
            "invalid value for `--axis` = {axis}: not an axis of this sweep (axes: {})",
            p.axes.join(", ")
        )));
    }
    // scene key (the other axes but the seed) → seed → (base, other) values.
    type Values = BTreeMap<&'static str, f64>;
    let mut scenes: BTreeMap<String, BTreeMap<String, [Option<Values>; 2]>> = BTreeMap::new();
    for c in &p.cases {
        let Some(v) = c
            .axes
            .iter()
            .find(|(k, _)| k == axis)
            .map(|(_, v)| strip(v))
        else {
            continue;
        };
        let side = if v == base {
            0
        } else if v == other {
            1
        } else {
            continue;
        };
        let cd = case_dir(dir, c);
        if run_status(&cd) != RunStatus::Finished {
            continue;
        }
        let s: Value = serde_json::from_str(&std::fs::read_to_string(cd.join("summary.json"))?)
            .map_err(|e| StudyError::Io(e.to_string()))?;
        let manifest: Value =
            serde_json::from_str(&std::fs::read_to_string(cd.join("manifest.json"))?)
                .map_err(|e| StudyError::Io(e.to_string()))?;
        let boxes = manifest["config"]["analysis"]["boxes"]
            .as_f64()
            .unwrap_or(20.0);
        let mut vals = Values::new();
        for (_, key, _, _) in QUANTITIES {
            let x = if key == "x90" {
                x90(&cd, &s, boxes)
            } else {
                s[key].as_f64().unwrap_or(f64::NAN)
            };
            vals.insert(key, x);
        }
        let scene: Vec<String> = c
            .axes
            .iter()
            .filter(|(k, _)| k != axis && k != "seed")
            .map(|(k, v)| format!("{k} = {}", strip(v)))
            .collect();
        let seed = c
            .axes
            .iter()
            .find(|(k, _)| k == "seed")
            .map(|(_, v)| v.clone())
            .unwrap_or_else(|| "1".into());
        scenes
            .entry(scene.join(", "))
            .or_default()
            .entry(seed)
            .or_insert([None, None])[side] = Some(vals);
    }
    let mut rows = Vec::new();
    for (scene, seeds) in &scenes {
        let pairs: Vec<(&Values, &Values)> = seeds
            .values()
            .filter_map(|[a, b]| Some((a.as_ref()?, b.as_ref()?)))
            .collect();
        if pairs.len() < 2 {
            continue;
        }
        for (name, key, rel, _) in QUANTITIES {
            let good: Vec<(f64, f64)> = pairs
                .iter()
                .map(|(a, b)| (a[key], b[key]))
                .filter(|(a, b)| a.is_finite() && b.is_finite())
                .collect();
            if good.len() < 2 {
                continue;
            }
            let a: Vec<f64> = good.iter().map(|g| g.0).collect();
            let b: Vec<f64> = good.iter().map(|g| g.1).collect();
            let d: Vec<f64> = good.iter().map(|g| g.1 - g.0).collect();
            let (ma, sa) = mean_se(&a);
            let (mb, sb) = mean_se(&b);
            let (diff, sd) = mean_se(&d);
            let se_comb = (sa * sa + sb * sb).sqrt();
            // The verdict uses the paired standard error: the same seeds
            // share the tracers and the inflow, so the per-seed differences
            // scatter less than the seeds themselves, and a real difference
            // is found with fewer pairs than the combined error would need.
            let se = sd;
            let excess = (diff.abs() - rel * ma.abs()).max(0.0);
            let dof = good.len() as f64 - 1.0;
            let p_value = if excess == 0.0 {
                1.0
            } else if se > 0.0 {
                let t = StudentsT::new(0.0, 1.0, dof)
                    .map_err(|e| StudyError::Numerical(e.to_string()))?;
                2.0 * (1.0 - t.cdf(excess / se))
            } else {
                0.0
            };
            rows.push(ComparisonRow {
                scene: scene.clone(),
                quantity: name,
                pairs: good.len(),
                base_mean: ma,
                base_se: sa,
                other_mean: mb,
                other_se: sb,
                diff,
                diff_in_se: if se_comb > 0.0 { diff / se_comb } else { 0.0 },
                paired_se: sd,
                relative_margin: rel,
                p_value,
                equivalent: true,
            });
        }
    }
    // Holm's step-down procedure at family-wise α = 0.05.
    let alpha = 0.05;
    let mut order: Vec<usize> = (0..rows.len()).collect();
    order.sort_by(|&i, &j| rows[i].p_value.total_cmp(&rows[j].p_value));
    let m = rows.len();
    for (rank, &i) in order.iter().enumerate() {
        if rows[i].p_value <= alpha / (m - rank) as f64 {
            rows[i].equivalent = false;
        } else {
            break;
        }
    }
    // The margin is never below 2.5 combined standard errors (Holm's last
    // steps alone would allow t_{2(n-1)} at α = 0.05, 2.3 for five pairs).
    for r in &mut rows {
        let excess = (r.diff.abs() - r.relative_margin * r.base_mean.abs()).max(0.0);
        if !r.equivalent && excess <= 2.5 * r.paired_se {
            r.equivalent = true;
        }
    }
    Ok(Comparison {
        axis: axis.to_string(),
        base: base.to_string(),
        other: other.to_string(),
        rows,
    })
}

impl Comparison {
    /// Whether every compared quantity is equivalent.
    pub fn all_equivalent(&self) -> bool {
        self.rows.iter().all(|r| r.equivalent)
    }

    /// The table as Markdown (for the README and the note).
    pub fn markdown(&self) -> String {
        let mut s = format!(
            "| scene | quantity | pairs | {} | {} | difference | in combined SE | in paired SE | margin | Holm verdict |\n|---|---|---|---|---|---|---|---|---|---|\n",
            self.base, self.other
        );
        for r in &self.rows {
            s += &format!(
                "| {} | {} | {} | {:.4e} ± {:.1e} | {:.4e} ± {:.1e} | {:+.2} % | {:+.2} | {:+.2} | {:.0} % | {} |\n",
                r.scene,
                r.quantity,
                r.pairs,
                r.base_mean,
                r.base_se,
                r.other_mean,
                r.other_se,
                100.0 * r.diff / r.base_mean.abs(),
                r.diff_in_se,
                if r.paired_se > 0.0 {
                    r.diff / r.paired_se
                } else {
                    0.0
                },
                100.0 * r.relative_margin,
                if r.equivalent {
                    "equivalent"
                } else {
                    "differs"
                }
            );
        }
        s
    }

    /// The comparison as JSON (one object per row).
    pub fn to_json(&self) -> Value {
        let rows: Vec<Value> = self
            .rows
            .iter()
            .map(|r| {
                serde_json::json!({
                    "scene": r.scene, "quantity": r.quantity, "pairs": r.pairs,
                    "base_mean": r.base_mean, "base_se": r.base_se,
                    "other_mean": r.other_mean, "other_se": r.other_se,
                    "diff": r.diff, "diff_in_combined_se": r.diff_in_se, "paired_se": r.paired_se,
                    "relative_margin": r.relative_margin, "p_value": r.p_value,
                    "equivalent": r.equivalent,
                })
            })
            .collect();
        serde_json::json!({
            "axis": self.axis, "base": self.base, "other": self.other,
            "family_wise_alpha": 0.05, "all_equivalent": self.all_equivalent(), "rows": rows,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sweep::Case;
    use serde_json::json;

    /// A sweep folder of `pairs` seeds × two schemes whose dΛ/dx is drawn
    /// around 250 with seed scatter 8 (a fixed LCG), the other scheme's
    /// shifted by `shift` (relative); the other quantities identical.
    fn folder(name: &str, pairs: usize, shift: f64) -> std::path::PathBuf {
        let dir =
            std::env::temp_dir().join(format!("ductmix-compare-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut cases = Vec::new();
        let mut state = 12345u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for seed in 1..=pairs {
            let base = 250.0 + 8.0 * (next() - 0.5) * 3.46;
            for (k, scheme) in ["fixed", "multi-rate"].iter().enumerate() {
                let id = format!("{seed}{k}");
                let c = Case {
                    index: cases.len(),
                    id: id.clone(),
                    axes: vec![
                        ("time.scheme".into(), format!("\"{scheme}\"")),
                        ("seed".into(), seed.to_string()),
                    ],
                    overrides: vec![],
                    config: Value::Null,
                };
                let cd = case_dir(&dir, &c);
                std::fs::create_dir_all(&cd).unwrap();
                let slope = if k == 0 {
                    base
                } else {
                    base * (1.0 + shift) + 1.0 * (next() - 0.5)
                };
                let s = json!({
                    "mixing_slope": slope, "mixing_length_90": 0.07, "dispersion_coefficient": 4e-7,
                    "msd_exponent": 2.9, "overlap_ratio_mean": 5e-4, "overlap_ratio_p99": 1e-3,
                    "volume_fraction_measured": 0.2,
                });
                std::fs::write(cd.join("summary.json"), s.to_string()).unwrap();
                std::fs::write(
                    cd.join("manifest.json"),
                    json!({"status": "ok", "config": {"analysis": {"boxes": 20}}}).to_string(),
                )
                .unwrap();
                cases.push(c);
            }
        }
        let plan = Plan {
            base: "x.toml".into(),
            axes: vec!["time.scheme".into(), "seed".into()],
            cases,
        };
        std::fs::write(
            dir.join("sweep.json"),
            serde_json::to_string(&plan).unwrap(),
        )
        .unwrap();
        dir
    }

    /// The same numbers in both schemes pass; a 10 % shift of dΛ/dx (three
    /// times its 3 % margin, many standard errors) fails, and only there.
    #[test]
    fn identical_schemes_pass_and_a_real_shift_fails() {
        let same = folder("same", 5, 0.0);
        let c = compare(&same, "time.scheme", "fixed", "multi-rate").unwrap();
        assert_eq!(c.rows.len(), QUANTITIES.len());
        assert!(c.all_equivalent(), "{}", c.markdown());
        let shifted = folder("shifted", 5, 0.10);
        let c = compare(&shifted, "time.scheme", "fixed", "multi-rate").unwrap();
        let bad: Vec<&str> = c
            .rows
            .iter()
            .filter(|r| !r.equivalent)
            .map(|r| r.quantity)
            .collect();
        assert_eq!(bad, vec!["dΛ/dx"], "{}", c.markdown());
        let _ = std::fs::remove_dir_all(&same);
        let _ = std::fs::remove_dir_all(&shifted);
    }
}
