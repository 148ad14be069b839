//! Multi-rate stepping against the fixed step: wall time per transit on the
//! paper's full 2D box (25 × 2 mm, ρv = 0.2, collisions, the paper's
//! quadratic drag and the turbulence on) at Rλ = 50 … 1000, and on the
//! paper's 3D box (10 × 1 × 0.3 mm, ρv = 0.2) and a dense 3D box (5 × 1 ×
//! 0.3 mm, ρv = 0.5) at low Rλ. A fixed-step transit at Rλ = 50 is 6 million
//! steps (an hour or more here), so both schemes are timed over a window of
//! steps from one warmed-up state and scaled to a transit. The world is
//! advanced in chunks of at most 1000 steps, as a run advances it between
//! its observers' needs. Each row also shows the macro step the scene
//! allows as `time.scheme = "auto"` estimates it, and what auto picks: the
//! benchmark is the evidence for `AUTO_MIN_RATIO`.

use super::{median, summary_row};
use ductmix_dem::World;
use ductmix_dem::world::MultiRate;
use ductmix_scene::SteppingScheme;
use ductmix_study::StudyError as CliError;
use std::time::Instant;

/// Advance `w` by `n` steps in chunks of at most 1000.
fn advance_chunked<const D: usize>(w: &mut World<D>, n: u64) -> Result<(), CliError> {
    let mut left = n;
    while left > 0 {
        let c = left.min(1000);
        w.advance(c).map_err(CliError::from)?;
        left -= c;
    }
    Ok(())
}

/// One benchmark case: a label for `--case`, the scene and its overrides.
struct Case {
    label: &'static str,
    dimension: usize,
    rl: f64,
    overrides: &'static [&'static str],
}

const CASES: &[Case] = &[
    Case {
        label: "rl50",
        dimension: 2,
        rl: 50.0,
        overrides: &[],
    },
    Case {
        label: "rl100",
        dimension: 2,
        rl: 100.0,
        overrides: &[],
    },
    Case {
        label: "rl150",
        dimension: 2,
        rl: 150.0,
        overrides: &[],
    },
    Case {
        label: "rl200",
        dimension: 2,
        rl: 200.0,
        overrides: &[],
    },
    Case {
        label: "rl250",
        dimension: 2,
        rl: 250.0,
        overrides: &[],
    },
    Case {
        label: "rl300",
        dimension: 2,
        rl: 300.0,
        overrides: &[],
    },
    Case {
        label: "rl1000",
        dimension: 2,
        rl: 1000.0,
        overrides: &[],
    },
    Case {
        label: "3d-rl100",
        dimension: 3,
        rl: 100.0,
        overrides: &[],
    },
    Case {
        label: "3d-rl150",
        dimension: 3,
        rl: 150.0,
        overrides: &[],
    },
    Case {
        label: "3d-rl300",
        dimension: 3,
        rl: 300.0,
        overrides: &[],
    },
    Case {
        label: "3d-dense-rl100",
        dimension: 3,
        rl: 100.0,
        overrides: &[
            "domain.length=[0.005, 0.001, 0.0003]",
            "particles.volume_fraction=0.5",
        ],
    },
];

/// The measured row of one case.
struct Row {
    label: &'static str,
    dimension: usize,
    rl: f64,
    transit: f64,
    particles: usize,
    fixed: f64,
    multi: f64,
    fine: f64,
    ratio: f64,
    estimate: f64,
    auto: SteppingScheme,
}

fn time_case<const D: usize>(c: &Case, smoke: bool, rep: usize) -> Result<Row, CliError> {
    let path = if D == 2 {
        "configs/paper-2d.toml"
    } else {
        "configs/paper-3d.toml"
    };
    let path = &ductmix_core::config_file(path);
    let mut overrides = vec![format!("flow.r_lambda={}", c.rl)];
    overrides.extend(c.overrides.iter().map(|o| o.to_string()));
    if smoke {
        overrides.push(if D == 2 {
            "domain.length=[0.004, 0.001]".into()
        } else {
            "domain.length=[0.001, 0.0005, 0.0003]".into()
        });
    }
    let scene = ductmix_scene::load_scene_file(path, &overrides).map_err(CliError::from)?;
    let r = ductmix_scene::resolve(&scene, path.parent()).map_err(CliError::from)?;
    let transit_steps = r.transit_time / r.dt;
    let mut cfg = ductmix_study::build::config_from_scene::<D>(&r);
    cfg.multirate = Some(MultiRate::default());
    let mut w = World::<D>::new(cfg).map_err(CliError::Input)?;
    w.fill_random().map_err(CliError::Input)?;
    // The 3D boxes hold 5-10× the disks of the 2D one: shorter windows.
    let cap = if D == 2 { 10_000 } else { 2_000 };
    // Warm-up with the multi-rate scheme: a whole transit in 2D, so that
    // the box holds inflow particles of every age and the lasting contacts
    // their steady number (they build up with a particle's age: windows
    // right after the fill saw a tenth of the contact-resolved work at
    // Rλ = 300). In 3D a quarter transit (a transit there is half an hour).
    let warm = if smoke {
        200
    } else {
        let share = if D == 2 { 1.0 } else { 0.25 };
        ((share * transit_steps) as u64).max(2000)
    };
    advance_chunked(&mut w, warm)?;
    let n_fixed = if smoke {
        100
    } else {
        ((transit_steps / 4.0) as u64).clamp(1000, cap)
    };
    // The multi-rate window covers as much time as its expected gain allows
    // for the same wall (the auto estimate / 30, 1-10 fixed windows).
    let n_multi = if smoke {
        400
    } else {
        let scale = (r.stepping.estimated_ratio / 30.0).clamp(1.0, 10.0);
        ((n_fixed as f64 * scale) as u64)
            .min((transit_steps / 2.0) as u64)
            .max(n_fixed)
    };
    let (mut tf, mut tm, mut fine, mut ratio) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for round in 0..rep {
        // Alternate which scheme runs first (no order bias).
        for which in [round % 2, 1 - round % 2] {
            let mut c = w.clone();
            if which == 0 {
                c.cfg.multirate = None;
                let t = Instant::now();
                advance_chunked(&mut c, n_fixed)?;
                tf.push(t.elapsed().as_secs_f64() / n_fixed as f64 * transit_steps);
            } else {
                let before = c.multirate.clone();
                let t = Instant::now();
                advance_chunked(&mut c, n_multi)?;
                tm.push(t.elapsed().as_secs_f64() / n_multi as f64 * transit_steps);
                let after = &c.multirate;
                let ps = after.particle_steps - before.particle_steps;
                fine.push((after.fine_particle_steps - before.fine_particle_steps) / ps);
                let macros = (after.macro_steps - before.macro_steps) as f64;
                ratio.push((after.macro_dt_steps - before.macro_dt_steps) as f64 / macros.max(1.0));
            }
        }
    }
    Ok(Row {
        label: c.label,
        dimension: D,
        rl: c.rl,
        transit: r.transit_time,
        particles: w.box_count(),
        fixed: median(tf),
        multi: median(tm),
        fine: median(fine),
        ratio: median(ratio),
        estimate: r.stepping.estimated_ratio,
        auto: r.stepping.scheme,
    })
}

pub(crate) fn bench_multirate(smoke: bool, rep: usize, only: Option<&str>) -> Result<(), CliError> {
    println!(
        "multi-rate stepping (configs/paper-2d.toml and paper-3d.toml{}, all effects on, all threads; median of {rep} windows from one warmed-up state, scaled to one transit; `estimate` is the macro step time.scheme = \"auto\" estimates, `auto` what it picks, at an estimate of at least {}):",
        if smoke {
            " at smoke size"
        } else {
            " at the paper's box sizes"
        },
        ductmix_scene::AUTO_MIN_RATIO
    );
    println!(
        "  {:>15} {:>6} {:>12} {:>10} {:>14} {:>14} {:>8} {:>10} {:>9} {:>9} {:>9} {:>11}",
        "case",
        "Rλ",
        "transit",
        "particles",
        "fixed s/tr",
        "multi s/tr",
        "gain",
        "fine frac",
        "allows",
        "mean H/dt",
        "estimate",
        "auto"
    );
    let smoke_cases = ["rl100", "rl1000", "3d-rl100"];
    let mut rows = Vec::new();
    for c in CASES {
        // `--case rl300` times that case only; the default all of them.
        if only.is_some_and(|o| o != c.label) || (smoke && !smoke_cases.contains(&c.label)) {
            continue;
        }
        let row = if c.dimension == 2 {
            time_case::<2>(c, smoke, rep)?
        } else {
            time_case::<3>(c, smoke, rep)?
        };
        println!(
            "  {:>15} {:>6.0} {:>10.3e} s {:>10} {:>14.4e} {:>14.4e} {:>8.2} {:>10.4} {:>9.1} {:>9.1} {:>9.0} {:>11}",
            row.label,
            row.rl,
            row.transit,
            row.particles,
            row.fixed,
            row.multi,
            row.fixed / row.multi,
            row.fine,
            1.0 / row.fine,
            row.ratio,
            row.estimate,
            row.auto.name()
        );
        rows.push(row);
    }
    if only.is_some() && rows.is_empty() {
        let labels: Vec<_> = CASES.iter().map(|c| c.label).collect();
        return Err(CliError::Input(format!(
            "invalid value for `--case`: {} is not a multi-rate case ({})",
            only.unwrap_or_default(),
            labels.join(", ")
        )));
    }
    // Does auto pick the faster scheme? A wrong pick is one that loses more
    // than the sitting's noise (10 %).
    let wrong: Vec<_> = rows
        .iter()
        .filter(|r| {
            let gain = r.fixed / r.multi;
            (r.auto == SteppingScheme::MultiRate && gain < 0.9)
                || (r.auto == SteppingScheme::Fixed && gain > 1.1)
        })
        .map(|r| r.label)
        .collect();
    if !rows.is_empty() {
        println!(
            "  auto picks the faster scheme (within 10 %) in {} of {} cases{}",
            rows.len() - wrong.len(),
            rows.len(),
            if wrong.is_empty() {
                String::new()
            } else {
                format!("; not in {}", wrong.join(", "))
            }
        );
    }
    let hi = rows.iter().find(|c| c.label == "rl1000");
    let lo = rows
        .iter()
        .find(|c| c.dimension == 2 && c.label != "rl1000");
    if let (Some(hi), Some(lo)) = (hi, lo) {
        println!(
            "  a transit at Rλ = {} costs {:.1}× one at Rλ = 1000 with the multi-rate scheme ({:.0}× with the fixed step)",
            lo.rl,
            lo.multi / hi.multi,
            lo.fixed / hi.fixed
        );
        summary_row(
            "multi-rate",
            format!("{:.2}× at Rλ = {}", lo.fixed / lo.multi, lo.rl),
            format!("{:.2}", hi.fixed / hi.multi),
            "fixed / multi-rate wall per transit (at Rλ = 1000)",
        );
    }
    Ok(())
}
