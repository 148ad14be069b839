//! `ductmix paper [SET] --out DIR`: the paper's Figs. 2-6 and the
//! displacement figure, from the sweeps of a paper set, in one command.
//!
//! A paper set (TOML, `configs/paper/reduced.toml`) names three sweeps: the
//! 2D one over Rλ × ρv, the 3D one over Rλ at the paper's ρv = 0.2 and
//! (optionally) a denser 3D one, and states the scale they run at. The
//! command runs every sweep into DIR/<role>/ (finished cases are skipped and
//! interrupted ones resumed, so it can be re-run or the sweeps run on a job
//! array beforehand), merges them, and writes the figures with their CSVs and
//! `.fig.json` sidecars in DIR (so `ductmix figures DIR` re-renders them).

use crate::control::RunControl;
use crate::error::StudyError;
use crate::outdir::{RunStatus, run_status};
use crate::sweep::{self, Plan};
use ductmix_core::output::{CsvTable, write_json_atomic};
use ductmix_figures::FigureSpec;
use ductmix_scene::load_scene_file;
use serde::Deserialize;
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone)]
pub struct PaperOptions {
    /// The paper set: which sweeps make the figures, and at what scale.
    pub set: PathBuf,
    pub out: PathBuf,
    /// Only merge and draw from the sweeps already in DIR (run nothing).
    pub figures_only: bool,
}

/// The paper set file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct PaperSet {
    /// One line stating the scale, drawn on every figure.
    scale: String,
    /// 2D sweep(s) over `flow.r_lambda` × `particles.volume_fraction`.
    two_d: SweepRefs,
    /// 3D sweep(s) over `flow.r_lambda`.
    three_d: SweepRefs,
    /// 3D sweep(s) over `flow.r_lambda` at a second density.
    #[serde(default)]
    three_d_dense: Option<SweepRefs>,
}

/// The sweeps of one role: a sweep file (run into DIR/<role>), or a list of
/// `{ sweep = FILE, dir = NAME }` run into DIR/NAME each, whose cases are
/// drawn together (a case that two sweeps share, the same Rλ, ρv, seed and
/// box, counts once).
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
enum SweepRefs {
    One(String),
    Many(Vec<SweepRef>),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepRef {
    sweep: String,
    dir: String,
}

impl SweepRefs {
    /// (folder name under DIR, sweep file relative to the set).
    fn entries(&self, role: &str) -> Vec<(String, String)> {
        match self {
            SweepRefs::One(f) => vec![(role.to_string(), f.clone())],
            SweepRefs::Many(v) => v.iter().map(|r| (r.dir.clone(), r.sweep.clone())).collect(),
        }
    }
}

/// The cases of several sweeps as one: duplicates (the same Rλ, ρv, seed
/// and box) kept once, the first sweep's.
fn join_sweeps(mut parts: Vec<SweepData>) -> Option<SweepData> {
    let mut first = if parts.is_empty() {
        return None;
    } else {
        parts.remove(0)
    };
    for p in parts {
        for c in p.cases {
            let dup = first.cases.iter().any(|d| {
                d.r_lambda == c.r_lambda
                    && d.volume_fraction == c.volume_fraction
                    && d.seed == c.seed
                    && d.lengths == c.lengths
            });
            if !dup {
                first.cases.push(c);
            }
        }
        first.sweep_name = format!("{} + {}", first.sweep_name, p.sweep_name);
    }
    first.cases.sort_by(|a, b| {
        (a.volume_fraction, a.r_lambda)
            .partial_cmp(&(b.volume_fraction, b.r_lambda))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    Some(first)
}

/// One finished case: its axis values, summary and folder.
struct CaseData {
    r_lambda: f64,
    /// The case's seed (scene seed after the sweep's overrides).
    seed: u64,
    /// Box lengths [m].
    lengths: Vec<f64>,
    volume_fraction: f64,
    summary: Value,
    dir: PathBuf,
}

/// A merged sweep: its cases and the names for the caption.
struct SweepData {
    cases: Vec<CaseData>,
    sweep_name: String,
    scene_name: String,
    dimension: usize,
    seed: u64,
    lx: f64,
}

fn read_sweep(dir: &Path, sweep_file: &Path) -> Result<SweepData, StudyError> {
    let text = std::fs::read_to_string(dir.join("sweep.json")).map_err(|e| {
        StudyError::Input(format!(
            "{}: no sweep.json ({e}); run the sweep first (or drop --figures-only)",
            dir.display()
        ))
    })?;
    let plan: Plan =
        serde_json::from_str(&text).map_err(|e| StudyError::Input(format!("sweep.json: {e}")))?;
    let load =
        |o: &[String]| load_scene_file(&plan.base, o).map_err(|e| StudyError::Input(e.to_string()));
    let scene = load(&[])?;
    let mut cases = Vec::new();
    for c in &plan.cases {
        let cd = sweep::case_dir(dir, c);
        if run_status(&cd) != RunStatus::Finished {
            continue;
        }
        let summary: Value =
            serde_json::from_str(&std::fs::read_to_string(cd.join("summary.json"))?)
                .map_err(|e| StudyError::Io(e.to_string()))?;
        let axis = |k: &str| {
            c.axes
                .iter()
                .find(|(p, _)| p == k)
                .and_then(|(_, v)| v.parse::<f64>().ok())
        };
        let case_scene = load(&c.overrides)?;
        cases.push(CaseData {
            r_lambda: axis("flow.r_lambda")
                .or(case_scene.flow.r_lambda)
                .unwrap_or(f64::NAN),
            seed: case_scene.seed,
            lengths: case_scene.domain.length.clone(),
            volume_fraction: case_scene.particles.volume_fraction,
            summary,
            dir: cd,
        });
    }
    cases.sort_by(|a, b| {
        (a.volume_fraction, a.r_lambda)
            .partial_cmp(&(b.volume_fraction, b.r_lambda))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    let lx = cases
        .first()
        .map(|c| c.lengths[0])
        .unwrap_or(scene.domain.length[0]);
    Ok(SweepData {
        cases,
        sweep_name: sweep_file
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("sweep")
            .to_string(),
        scene_name: scene.name.clone(),
        dimension: scene.dimension,
        seed: scene.seed,
        lx,
    })
}

/// A table of named columns of different lengths, the short ones padded
/// with NaN (which the figures skip), so that curves on different x grids
/// share one CSV.
fn padded(cols: &[(String, Vec<f64>)]) -> CsvTable {
    let names: Vec<&str> = cols.iter().map(|(n, _)| n.as_str()).collect();
    let mut t = CsvTable::new(&names);
    let rows = cols.iter().map(|(_, v)| v.len()).max().unwrap_or(0);
    for r in 0..rows {
        t.push(
            cols.iter()
                .map(|(_, v)| v.get(r).copied().unwrap_or(f64::NAN))
                .collect(),
        );
    }
    t
}

fn column(dir: &Path, csv: &str, name: &str) -> Vec<f64> {
    CsvTable::read(&dir.join(csv))
        .ok()
        .and_then(|t| t.column(name))
        .unwrap_or_default()
}

fn fmt_g(v: f64) -> String {
    if v.fract() == 0.0 {
        format!("{v:.0}")
    } else {
        format!("{v}")
    }
}

/// The seeds of one (Rλ, ρv): a figure draws their mean with the standard
/// error of that mean (the scatter between seeds), or a single seed's own
/// batch standard error.
struct Agg<'a> {
    r_lambda: f64,
    volume_fraction: f64,
    members: Vec<&'a CaseData>,
}

impl Agg<'_> {
    /// Mean and standard error of a summary value (`stderr_key`: the case's
    /// own standard error, used when there is one seed).
    fn stat(&self, key: &str, stderr_key: Option<&str>) -> (f64, f64) {
        let v: Vec<f64> = self
            .members
            .iter()
            .map(|c| c.summary[key].as_f64().unwrap_or(f64::NAN))
            .collect();
        let (m, se) = sweep::mean_and_stderr(&v);
        match (self.members.len(), stderr_key) {
            (1, Some(k)) => (m, self.members[0].summary[k].as_f64().unwrap_or(f64::NAN)),
            _ => (m, se),
        }
    }

    /// Per-row mean and standard error of a CSV column over the seeds
    /// (`stderr_col`: the single seed's own error column).
    fn column(&self, csv: &str, col: &str, stderr_col: Option<&str>) -> (Vec<f64>, Vec<f64>) {
        let cols: Vec<Vec<f64>> = self
            .members
            .iter()
            .map(|c| column(&c.dir, csv, col))
            .collect();
        let n = cols.iter().map(|c| c.len()).min().unwrap_or(0);
        if self.members.len() == 1 {
            let e = stderr_col
                .map(|k| column(&self.members[0].dir, csv, k))
                .unwrap_or_default();
            let e = (0..n)
                .map(|i| e.get(i).copied().unwrap_or(f64::NAN))
                .collect();
            return (cols[0][..n].to_vec(), e);
        }
        (0..n)
            .map(|i| sweep::mean_and_stderr(&cols.iter().map(|c| c[i]).collect::<Vec<_>>()))
            .unzip()
    }

    fn seeds(&self) -> String {
        match self.members.len() {
            1 => format!("seed {}", self.members[0].seed),
            n => format!("{n} seeds"),
        }
    }
}

/// The cases of a sweep at one ρv, seeds grouped, in Rλ order.
fn at_rho(s: &SweepData, rho: f64) -> Vec<Agg<'_>> {
    let mut out: Vec<Agg<'_>> = Vec::new();
    for c in s
        .cases
        .iter()
        .filter(|c| (c.volume_fraction - rho).abs() < 1e-12)
    {
        match out.iter_mut().find(|a| a.r_lambda == c.r_lambda) {
            Some(a) => a.members.push(c),
            None => out.push(Agg {
                r_lambda: c.r_lambda,
                volume_fraction: c.volume_fraction,
                members: vec![c],
            }),
        }
    }
    out.sort_by(|a, b| a.r_lambda.total_cmp(&b.r_lambda));
    out
}

/// What the error bars of a sweep's figures are.
fn errors_of(s: &SweepData) -> &'static str {
    let mut seeds: Vec<u64> = s.cases.iter().map(|c| c.seed).collect();
    seeds.sort();
    seeds.dedup();
    if seeds.len() > 1 {
        "mean over seeds ± standard error of the mean (scatter between seeds)"
    } else {
        "one seed ± its batch standard error"
    }
}

/// The cases of a sweep at one Rλ, seeds grouped, in ρv order.
fn at_rl(s: &SweepData, rl: f64) -> Vec<Agg<'_>> {
    let mut rs: Vec<f64> = s.cases.iter().map(|c| c.volume_fraction).collect();
    rs.sort_by(f64::total_cmp);
    rs.dedup();
    let mut v = Vec::new();
    for rho in rs {
        v.extend(at_rho(s, rho).into_iter().filter(|g| g.r_lambda == rl));
    }
    v
}

/// Run (unless `figures_only`), merge and draw a paper set; returns the
/// one-line report.
pub fn paper(a: &PaperOptions, ctl: &RunControl) -> Result<String, StudyError> {
    let text = std::fs::read_to_string(&a.set).map_err(|e| {
        StudyError::Input(format!("cannot read paper set {}: {e}", a.set.display()))
    })?;
    let set: PaperSet = toml::from_str(&text)
        .map_err(|e| StudyError::Input(format!("{}: {e}", a.set.display())))?;
    let here = a.set.parent().unwrap_or(Path::new("."));
    let mut roles: Vec<(&str, &SweepRefs)> = vec![("2d", &set.two_d), ("3d", &set.three_d)];
    if let Some(d) = &set.three_d_dense {
        roles.push(("3d-dense", d));
    }
    std::fs::create_dir_all(&a.out).map_err(|e| ductmix_core::output::named(&a.out, e))?;
    let mut data: Vec<Option<SweepData>> = Vec::new();
    for (role, refs) in &roles {
        let mut parts = Vec::new();
        for (name, file) in refs.entries(role) {
            let (dir, file) = (a.out.join(&name), here.join(&file));
            if !a.figures_only {
                log::info!("paper: sweep {} into {}", file.display(), dir.display());
                sweep::run_shard(&file, &dir, (0, 1), ctl)?;
            }
            let merged = sweep::merge(&dir)?;
            log::info!("{merged}");
            parts.push(read_sweep(&dir, &file)?);
        }
        data.push(join_sweeps(parts));
    }
    let mut data = data.into_iter();
    let missing = |r: &str| StudyError::Input(format!("the paper set names no {r} sweep"));
    let d2 = data.next().flatten().ok_or_else(|| missing("2D"))?;
    let d3 = data.next().flatten().ok_or_else(|| missing("3D"))?;
    let d3b = data.next().flatten();
    let n = draw(&a.out, &set.scale, &d2, &d3, d3b.as_ref())?;
    Ok(format!("paper: {n} figures in {}", a.out.display()))
}

/// The figures; returns how many were written.
fn draw(
    out: &Path,
    scale: &str,
    d2: &SweepData,
    d3: &SweepData,
    d3b: Option<&SweepData>,
) -> Result<usize, StudyError> {
    let version = ductmix_core::VERSION;
    let caption = |s: &SweepData, what: &str| {
        format!(
            "ductmix {version} — scene {} (seed {}), sweep {} — {what}\nscale: {scale}",
            s.scene_name, s.seed, s.sweep_name
        )
    };
    let e = |e: String| StudyError::Io(e);
    let rhos: Vec<f64> = {
        let mut v: Vec<f64> = d2.cases.iter().map(|c| c.volume_fraction).collect();
        v.dedup();
        v
    };
    // The density with the most Rλ (the lowest of equals) draws the Rλ
    // figures, the Rλ with the most densities (the highest of equals) the ρv
    // ones: in a grid sweep the lowest ρv and the highest Rλ, in the full
    // set the paper's ρv = 0.2 and the density sweep's Rλ = 800.
    let rho_main = rhos.iter().copied().max_by(|a, b| {
        at_rho(d2, *a)
            .len()
            .cmp(&at_rho(d2, *b).len())
            .then(b.total_cmp(a))
    });
    let rl_main = {
        let mut rls: Vec<f64> = d2.cases.iter().map(|c| c.r_lambda).collect();
        rls.sort_by(f64::total_cmp);
        rls.dedup();
        rls.into_iter().max_by(|a, b| {
            at_rl(d2, *a)
                .len()
                .cmp(&at_rl(d2, *b).len())
                .then(a.total_cmp(b))
        })
    };
    let (Some(rho_lo), Some(rl_max)) = (rho_main, rl_main) else {
        return Err(StudyError::Input(
            "the 2D sweep has no finished case: nothing to draw".into(),
        ));
    };
    let reference = d2
        .cases
        .iter()
        .find(|c| c.r_lambda == rl_max && (c.volume_fraction - rho_lo).abs() < 1e-12)
        .ok_or_else(|| StudyError::Input("no 2D case at the main Rλ and ρv".into()))?;
    let ref_what = format!(
        "Rλ = {}, ρv = {}",
        fmt_g(reference.r_lambda),
        fmt_g(reference.volume_fraction)
    );
    let mut n = 0;
    let mut warnings: Vec<String> = Vec::new();

    // Fig. 2: µ_i across two slices, ρ_i,k at the centre slice below.
    let mu = CsvTable::read(&reference.dir.join("mu.csv"))?;
    let panel = |title: &str, y_label: &str, curves: &[(&str, &str, bool)]| {
        FigureSpec::xy("fig2_mu.csv", title, "", "y", "y [mm]", y_label, curves).x_in_mm()
    };
    FigureSpec::panels(
        "fig2_mu.csv",
        "Fig. 2",
        &caption(d2, &ref_what),
        vec![
            panel(
                "(a) µ_i across the centre and the last slice",
                "µ_i",
                &[
                    ("mu_mid", "µ (centre slice)", true),
                    ("mu_last", "µ (last slice)", true),
                ],
            ),
            panel(
                "(b) relative densities ρ_i,k at the centre slice",
                "ρ_i,k",
                &[
                    ("rho1_mid", "species 1", false),
                    ("rho2_mid", "species 2", false),
                ],
            ),
        ],
    )
    .write_all(out, "fig2_mu", &mu)
    .map_err(e)?;
    n += 1;

    // Figs. 3 and 6: Λ(x) with the linear fits, over Rλ and over ρv; the
    // points are the mean over seeds ± its standard error, each fit drawn in
    // the colour of its points.
    let lambda_fig = |stem: &str,
                      title: &str,
                      what: &str,
                      sets: &[(&SweepData, Vec<Agg<'_>>)],
                      label: &dyn Fn(&Agg<'_>) -> String|
     -> Result<(), StudyError> {
        let mut cols: Vec<(String, Vec<f64>)> = Vec::new();
        let mut panels = Vec::new();
        for (k, (s, aggs)) in sets.iter().enumerate() {
            let xname = format!("x_{k}");
            let mut curves: Vec<(String, String, bool)> = Vec::new();
            let mut errors: Vec<(String, String)> = Vec::new();
            let mut groups: Vec<(String, String)> = Vec::new();
            if let Some(c0) = aggs.first() {
                cols.push((xname.clone(), column(&c0.members[0].dir, "lambda.csv", "x")));
            }
            for g in aggs {
                let tag = format!("{}_{}", k, label(g).replace([' ', '=', ','], ""));
                let (l, le) = g.column("lambda.csv", "lambda", Some("lambda_stderr"));
                let (fit, _) = g.column("lambda.csv", "lambda_fit", None);
                cols.push((format!("lambda_{tag}"), l));
                cols.push((format!("lambda_stderr_{tag}"), le));
                cols.push((format!("fit_{tag}"), fit));
                let (slope, slope_se) = g.stat("mixing_slope", Some("mixing_slope_stderr"));
                curves.push((
                    format!("lambda_{tag}"),
                    format!("{} ({})", label(g), g.seeds()),
                    true,
                ));
                curves.push((
                    format!("fit_{tag}"),
                    format!("fit: dΛ/dx = {slope:.0} ± {slope_se:.0} 1/m"),
                    false,
                ));
                errors.push((format!("lambda_{tag}"), format!("lambda_stderr_{tag}")));
                groups.push((format!("lambda_{tag}"), tag.clone()));
                groups.push((format!("fit_{tag}"), tag.clone()));
            }
            let curves_ref: Vec<(&str, &str, bool)> = curves
                .iter()
                .map(|(a, b, c)| (a.as_str(), b.as_str(), *c))
                .collect();
            let mut spec = FigureSpec::xy(
                &format!("{stem}.csv"),
                &format!("({}) {}D", (b'a' + k as u8) as char, s.dimension),
                "",
                &xname,
                "x [mm]",
                "Λ",
                &curves_ref,
            )
            .x_in_mm();
            spec.errors.extend(errors);
            spec.groups.extend(groups);
            panels.push(spec);
        }
        let table = padded(&cols);
        let cap = caption(sets[0].0, what);
        let spec = if panels.len() == 1 {
            FigureSpec {
                title: title.into(),
                caption: cap,
                ..panels.remove(0)
            }
        } else {
            FigureSpec::panels(&format!("{stem}.csv"), title, &cap, panels)
        };
        spec.write_all(out, stem, &table).map_err(e)
    };
    lambda_fig(
        "fig3_lambda_rl",
        "Fig. 3: Λ(x) for several Rλ",
        &format!("ρv = {}; {}", fmt_g(rho_lo), errors_of(d2)),
        &[(d2, at_rho(d2, rho_lo))],
        &|c| format!("Rλ = {}", fmt_g(c.r_lambda)),
    )?;
    n += 1;
    let rl_of = |s: &SweepData| s.cases.iter().map(|c| c.r_lambda).reduce(f64::max);
    let mut sets6: Vec<(&SweepData, Vec<Agg<'_>>)> = vec![(d2, at_rl(d2, rl_max))];
    if let Some(b) = d3b {
        if let (Some(r3), Some(rb)) = (rl_of(d3), rl_of(b)) {
            let both = r3.min(rb);
            let mut v = at_rl(d3, both);
            v.extend(at_rl(b, both));
            // Both 3D sweeps have the same box: one x grid serves.
            sets6.push((d3, v));
        }
    }
    lambda_fig(
        "fig6_lambda_rho",
        "Fig. 6: Λ(x) for several ρv",
        &format!("Rλ = {} (2D); {}", fmt_g(rl_max), errors_of(d2)),
        &sets6,
        &|c| {
            format!(
                "ρv = {}, Rλ = {}",
                fmt_g(c.volume_fraction),
                fmt_g(c.r_lambda)
            )
        },
    )?;
    n += 1;

    // Fig. 4: dΛ/dx against Rλ, 2D and 3D, two densities each.
    let mut groups: Vec<(String, Vec<Agg<'_>>)> = Vec::new();
    // A density with a single Rλ (the density sweep's) is no curve in Rλ.
    for &rho in &rhos {
        let g = at_rho(d2, rho);
        if g.len() >= 2 || rho == rho_lo {
            groups.push((format!("2D, ρv = {}", fmt_g(rho)), g));
        }
    }
    for s in std::iter::once(d3).chain(d3b) {
        let mut rs: Vec<f64> = s.cases.iter().map(|c| c.volume_fraction).collect();
        rs.sort_by(f64::total_cmp);
        rs.dedup();
        for rho in rs {
            groups.push((format!("3D, ρv = {}", fmt_g(rho)), at_rho(s, rho)));
        }
    }
    let mut rls: Vec<f64> = groups
        .iter()
        .flat_map(|(_, cs)| cs.iter().map(|c| c.r_lambda))
        .collect();
    rls.sort_by(f64::total_cmp);
    rls.dedup();
    let mut cols = vec![("r_lambda".to_string(), rls.clone())];
    let mut curves = Vec::new();
    let mut errors = Vec::new();
    let mut seeds_max = 0;
    for (k, (name, cs)) in groups.iter().enumerate() {
        let val = |f: &dyn Fn(&Agg<'_>) -> f64| -> Vec<f64> {
            rls.iter()
                .map(|r| {
                    cs.iter()
                        .find(|c| c.r_lambda == *r)
                        .map(f)
                        .unwrap_or(f64::NAN)
                })
                .collect()
        };
        cols.push((
            format!("slope_{k}"),
            val(&|g| g.stat("mixing_slope", Some("mixing_slope_stderr")).0),
        ));
        cols.push((
            format!("stderr_{k}"),
            val(&|g| g.stat("mixing_slope", Some("mixing_slope_stderr")).1),
        ));
        cols.push((format!("seeds_{k}"), val(&|g| g.members.len() as f64)));
        cols.push((format!("r2_{k}"), val(&|g| g.stat("mixing_fit_r2", None).0)));
        seeds_max = seeds_max.max(cs.iter().map(|g| g.members.len()).max().unwrap_or(0));
        curves.push((format!("slope_{k}"), name.clone(), true));
        errors.push((format!("slope_{k}"), format!("stderr_{k}")));
    }
    let curves_ref: Vec<(&str, &str, bool)> = curves
        .iter()
        .map(|(a, b, c)| (a.as_str(), b.as_str(), *c))
        .collect();
    let errors_ref: Vec<(&str, &str)> = errors
        .iter()
        .map(|(a, b)| (a.as_str(), b.as_str()))
        .collect();
    let how = if seeds_max > 1 {
        "mean over seeds ± standard error of the mean (scatter between seeds)"
    } else {
        "one seed ± its batch standard error"
    };
    let cap4 = format!(
        "ductmix {version} — sweeps {}, {}{} — {how}\nscale: {scale}",
        d2.sweep_name,
        d3.sweep_name,
        d3b.map(|b| format!(", {}", b.sweep_name))
            .unwrap_or_default(),
    );
    FigureSpec::xy(
        "fig4_slope.csv",
        "Fig. 4: dΛ/dx against Rλ",
        &cap4,
        "r_lambda",
        "Rλ",
        "dΛ/dx [1/m]",
        &curves_ref,
    )
    .with_errors(&errors_ref)
    .write_all(out, "fig4_slope", &padded(&cols))
    .map_err(e)?;
    n += 1;

    // Fig. 5a: D(x)/D(x_ref) for several Rλ (x_ref = 0.8 Lx), the mean of
    // the seeds' ratios ± its standard error.
    let mut cols = Vec::new();
    let mut curves = Vec::new();
    let lows = at_rho(d2, rho_lo);
    for (k, g) in lows.iter().enumerate() {
        let mut ratios: Vec<Vec<f64>> = Vec::new();
        let mut x0 = Vec::new();
        for c in &g.members {
            let x = column(&c.dir, "lambda.csv", "x");
            let d = column(&c.dir, "lambda.csv", "dispersion");
            let Some(iref) = (0..x.len()).min_by(|&a, &b| {
                (x[a] - 0.8 * d2.lx)
                    .abs()
                    .total_cmp(&(x[b] - 0.8 * d2.lx).abs())
            }) else {
                continue;
            };
            let dref = d[iref];
            ratios.push(d.iter().map(|v| v / dref).collect());
            x0 = x;
        }
        let n_rows = ratios.iter().map(|r| r.len()).min().unwrap_or(0);
        if n_rows == 0 {
            continue;
        }
        let (m, se): (Vec<f64>, Vec<f64>) = (0..n_rows)
            .map(|i| sweep::mean_and_stderr(&ratios.iter().map(|r| r[i]).collect::<Vec<_>>()))
            .unzip();
        cols.push((
            format!("x_over_lx_{k}"),
            x0.iter().take(n_rows).map(|v| v / d2.lx).collect(),
        ));
        cols.push((format!("ratio_{k}"), m));
        cols.push((format!("ratio_stderr_{k}"), se));
        curves.push((k, format!("Rλ = {} ({})", fmt_g(g.r_lambda), g.seeds())));
    }
    if !curves.is_empty() {
        // All cases share the slices: one x column serves.
        let mut spec = FigureSpec::xy(
            "fig5a_dispersion_profiles.csv",
            "Fig. 5a: D(x)/D(x_ref), x_ref = 0.8 Lx",
            &caption(
                d2,
                &format!("ρv = {}, D from the erf fits (eq. 31)", fmt_g(rho_lo)),
            ),
            "x_over_lx_0",
            "x / Lx",
            "D(x)/D(x_ref)",
            &[],
        );
        spec.curves = curves
            .iter()
            .map(|(k, name)| (format!("ratio_{k}"), name.clone(), true))
            .collect();
        spec.errors = curves
            .iter()
            .map(|(k, _)| (format!("ratio_{k}"), format!("ratio_stderr_{k}")))
            .collect();
        spec.write_all(out, "fig5a_dispersion_profiles", &padded(&cols))
            .map_err(e)?;
        n += 1;
    }

    // Fig. 5b: D(x_ref) against Rλ with a quadratic fit, and D_E.
    let mut grid: Vec<f64> = rls.clone();
    let (lo, hi) = (
        rls.first().copied().unwrap_or(0.0),
        rls.last().copied().unwrap_or(1.0),
    );
    grid.extend((0..=24).map(|i| lo + (hi - lo) * i as f64 / 24.0));
    grid.sort_by(f64::total_cmp);
    grid.dedup();
    let mut cols = vec![("r_lambda".to_string(), grid.clone())];
    let mut curves: Vec<(String, String, bool)> = Vec::new();
    let mut errors: Vec<(String, String)> = Vec::new();
    let mut colour: Vec<(String, String)> = Vec::new();
    let mut fits = Vec::new();
    for (k, &rho) in rhos.iter().enumerate() {
        let cs = at_rho(d2, rho);
        if cs.len() < 2 && rho != rho_lo {
            continue;
        }
        let pts: Vec<(f64, f64, f64)> = cs
            .iter()
            .map(|g| {
                let (m, se) = g.stat("dispersion_coefficient", None);
                (g.r_lambda, m, se)
            })
            .collect();
        let on_grid = |f: &dyn Fn(f64) -> f64| -> Vec<f64> { grid.iter().map(|&r| f(r)).collect() };
        let at = |r: f64, j: usize| {
            pts.iter()
                .find(|p| p.0 == r)
                .map(|p| if j == 1 { p.1 } else { p.2 })
                .unwrap_or(f64::NAN)
        };
        cols.push((format!("d_ref_{k}"), on_grid(&|r| at(r, 1))));
        cols.push((format!("d_ref_stderr_{k}"), on_grid(&|r| at(r, 2))));
        curves.push((
            format!("d_ref_{k}"),
            format!("D(0.8 Lx), 2D, ρv = {}", fmt_g(rho)),
            true,
        ));
        errors.push((format!("d_ref_{k}"), format!("d_ref_stderr_{k}")));
        colour.push((format!("d_ref_{k}"), format!("rho{k}")));
        let xy: Vec<(f64, f64)> = pts.iter().map(|p| (p.0, p.1)).collect();
        if let Some(c2) = ductmix_analysis::quadratic_through_origin(&xy) {
            cols.push((format!("fit_{k}"), on_grid(&|r| c2 * r * r)));
            curves.push((
                format!("fit_{k}"),
                format!("{c2:.3e} Rλ², ρv = {}", fmt_g(rho)),
                false,
            ));
            colour.push((format!("fit_{k}"), format!("rho{k}")));
            fits.push(json!({"volume_fraction": rho, "coefficient": c2}));
        }
    }
    let de: Vec<(f64, f64)> = d2
        .cases
        .iter()
        .map(|c| {
            (
                c.r_lambda,
                c.summary["taylor_diffusivity"].as_f64().unwrap_or(f64::NAN),
            )
        })
        .collect();
    cols.push((
        "taylor".into(),
        grid.iter()
            .map(|r| {
                de.iter()
                    .find(|p| p.0 == *r)
                    .map(|p| p.1)
                    .unwrap_or(f64::NAN)
            })
            .collect(),
    ));
    curves.push(("taylor".into(), "D_E (Taylor, eq. 33)".into(), true));
    let curves_ref: Vec<(&str, &str, bool)> = curves
        .iter()
        .map(|(a, b, c)| (a.as_str(), b.as_str(), *c))
        .collect();
    let mut spec = FigureSpec::xy(
        "fig5b_dispersion_ref.csv",
        "Fig. 5b: D(x_ref) against Rλ, quadratic fit, D_E",
        &caption(d2, &format!("x_ref = 0.8 Lx; {}", errors_of(d2))),
        "r_lambda",
        "Rλ",
        "D [m²/s]",
        &curves_ref,
    );
    spec.errors = errors.into_iter().collect();
    spec.groups = colour.into_iter().collect();
    spec.log_y = true;
    spec.write_all(out, "fig5b_dispersion_ref", &padded(&cols))
        .map_err(e)?;
    n += 1;

    // The lateral mean-squared displacement since entry, log axes, with the
    // ballistic (t²) and diffusive (t) slopes through its last point.
    let t = column(&reference.dir, "msd.csv", "t");
    let m = column(&reference.dir, "msd.csv", "msd");
    let b = column(&reference.dir, "msd.csv", "ballistic");
    let tr = column(&reference.dir, "msd.csv", "tracers");
    if let (Some(&tl), Some(&ml)) = (t.last(), m.last()) {
        let slope2: Vec<f64> = t.iter().map(|v| ml * (v / tl).powi(2)).collect();
        let slope1: Vec<f64> = t.iter().map(|v| ml * v / tl).collect();
        let table = padded(&[
            ("t".into(), t.clone()),
            ("msd".into(), m),
            ("ballistic_fluid".into(), b),
            ("tracers".into(), tr),
            ("slope_2".into(), slope2),
            ("slope_1".into(), slope1),
        ]);
        let mut spec = FigureSpec::xy(
            "fig_msd.csv",
            "Lateral MSD of particles since entry",
            &caption(
                d2,
                &format!(
                    "{ref_what}; fitted exponent {:.2}",
                    reference.summary["msd_exponent"]
                        .as_f64()
                        .unwrap_or(f64::NAN)
                ),
            ),
            "t",
            "t [s]",
            "⟨Δy²⟩ [m²]",
            &[
                ("msd", "particles", true),
                ("tracers", "fluid tracers (same model and transit)", false),
                ("slope_2", "∝ t² (ballistic)", false),
                ("slope_1", "∝ t (diffusive)", false),
                ("ballistic_fluid", "σ_u² t² (fluid, ballistic)", false),
            ],
        );
        spec.log_x = true;
        spec.log_y = true;
        spec.write_all(out, "fig_msd", &table).map_err(e)?;
        n += 1;
    }
    // Fig. 1 (a snapshot from above) is the reference case's own snapshot;
    // sweep cases do not commit theirs (`.gitignore`), so a redraw from a
    // clone falls back to the figure's own CSV, and says when neither is
    // there.
    let own = reference.dir.join("snapshot.csv");
    let kept = out.join("fig1_snapshot.csv");
    let (lx, ly) = (reference.lengths[0], reference.lengths[1]);
    match CsvTable::read(&own).or_else(|_| CsvTable::read(&kept)) {
        Ok(snap) if ly.is_finite() => {
            FigureSpec::snapshot(
                "fig1_snapshot.csv",
                "Fig. 1: particles seen from above, by species",
                &caption(d2, &ref_what),
                lx,
                ly,
            )
            .write_all(out, "fig1_snapshot", &snap)
            .map_err(e)?;
            n += 1;
        }
        _ => warnings.push(format!(
            "Fig. 1 not drawn: neither {} nor {} exists (case snapshots are not committed; rerun the reference case, {ref_what}, to draw it)",
            own.display(),
            kept.display()
        )),
    }
    for w in &warnings {
        log::warn!("paper: {w}");
    }
    let mut index = BTreeMap::new();
    index.insert("warnings", json!(warnings));
    index.insert("scale", json!(scale));
    index.insert("reference_case", json!(reference.dir.display().to_string()));
    index.insert("quadratic_fits", json!(fits));
    write_json_atomic(&out.join("paper.json"), &index)?;
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quadratic_fit_recovers_the_coefficient() {
        let pts: Vec<(f64, f64)> = [300.0, 500.0, 1000.0]
            .iter()
            .map(|&r| (r, 4.0e-12 * r * r))
            .collect();
        let c = ductmix_analysis::quadratic_through_origin(&pts).unwrap();
        assert!((c / 4.0e-12 - 1.0).abs() < 1e-12, "{c}");
        // NaN and non-positive values are left out; one point is not a fit.
        assert!(
            ductmix_analysis::quadratic_through_origin(&[(300.0, f64::NAN), (500.0, 1.0e-6)])
                .is_none()
        );
    }

    #[test]
    fn padded_table_fills_short_columns_with_nan() {
        let t = padded(&[("a".into(), vec![1.0, 2.0, 3.0]), ("b".into(), vec![5.0])]);
        let b = t.column("b").unwrap();
        assert_eq!(b.len(), 3);
        assert_eq!(b[0], 5.0);
        assert!(b[1].is_nan() && b[2].is_nan());
        assert_eq!(t.column("a").unwrap(), vec![1.0, 2.0, 3.0]);
    }
}
