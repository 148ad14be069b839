//! Multi-rate stepping against the fixed step on the paper's full 2D box
//! (25 × 2 mm, ρv = 0.2, collisions, the paper's quadratic drag and the
//! turbulence on): wall time per transit at Rλ = 50, 100, 300 and 1000. A
//! fixed-step transit at Rλ = 50 is 6 million steps (an hour or more here),
//! so both schemes are timed over a window of steps from one warmed-up state
//! and scaled to a transit. The world is advanced in chunks of at most 1000
//! steps, as a run advances it between its observers' needs.

use super::{median, summary_row};
use ductmix_dem::World;
use ductmix_dem::world::MultiRate;
use ductmix_study::StudyError as CliError;
use std::time::Instant;

/// Advance `w` by `n` steps in chunks of at most 1000.
fn advance_chunked(w: &mut World<2>, n: u64) -> Result<(), CliError> {
    let mut left = n;
    while left > 0 {
        let c = left.min(1000);
        w.advance(c).map_err(CliError::from)?;
        left -= c;
    }
    Ok(())
}

pub(crate) fn bench_multirate(smoke: bool, rep: usize, only: Option<&str>) -> Result<(), CliError> {
    let path = std::path::Path::new("configs/paper-2d.toml");
    let cases: &[f64] = if smoke {
        &[100.0, 1000.0]
    } else {
        &[50.0, 100.0, 300.0, 1000.0]
    };
    println!(
        "multi-rate stepping (configs/paper-2d.toml{}: ρv = 0.2, all effects on, all threads; median of {rep} windows from one warmed-up state, scaled to one transit):",
        if smoke {
            " at smoke size 4 × 1 mm"
        } else {
            ", the paper's 25 × 2 mm box"
        }
    );
    println!(
        "  {:>6} {:>12} {:>10} {:>14} {:>14} {:>8} {:>10} {:>9} {:>9}",
        "Rλ",
        "transit",
        "particles",
        "fixed s/tr",
        "multi s/tr",
        "gain",
        "fine frac",
        "allows",
        "mean H/dt"
    );
    let mut per_transit = Vec::new();
    for &rl in cases {
        // `--case rl300` times Rλ = 300 only.
        if only.is_some_and(|c| c != format!("rl{rl}")) {
            continue;
        }
        let mut overrides = vec![format!("flow.r_lambda={rl}")];
        if smoke {
            overrides.push("domain.length=[0.004, 0.001]".into());
        }
        let scene = ductmix_scene::load_scene_file(path, &overrides).map_err(CliError::from)?;
        let r = ductmix_scene::resolve(&scene, path.parent()).map_err(CliError::from)?;
        let transit_steps = r.transit_time / r.dt;
        let mut cfg = ductmix_study::build::config_from_scene::<2>(&r);
        cfg.multirate = Some(MultiRate::default());
        let mut w = World::<2>::new(cfg).map_err(CliError::Input)?;
        w.fill_random().map_err(CliError::Input)?;
        // Warm-up with the multi-rate scheme: the inflow and the drag settle
        // the velocities, contacts form.
        let warm = if smoke {
            200
        } else {
            ((0.02 * transit_steps) as u64).clamp(2000, 120_000)
        };
        advance_chunked(&mut w, warm)?;
        let n_fixed = if smoke {
            100
        } else {
            ((transit_steps / 4.0) as u64).clamp(1000, 10_000)
        };
        let n_multi = if smoke {
            400
        } else {
            (n_fixed * 10)
                .min((transit_steps / 2.0) as u64)
                .max(n_fixed)
        };
        let (mut tf, mut tm, mut fine, mut ratio) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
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
                    ratio.push(
                        (after.macro_dt_steps - before.macro_dt_steps) as f64 / macros.max(1.0),
                    );
                }
            }
        }
        let (tf, tm, fine, ratio) = (median(tf), median(tm), median(fine), median(ratio));
        println!(
            "  {:>6.0} {:>10.3e} s {:>10} {:>14.4e} {:>14.4e} {:>8.2} {:>10.4} {:>9.1} {:>9.1}",
            rl,
            r.transit_time,
            w.box_count(),
            tf,
            tm,
            tf / tm,
            fine,
            1.0 / fine,
            ratio
        );
        per_transit.push((rl, tf, tm));
    }
    let hi = per_transit.iter().find(|c| c.0 == 1000.0).copied();
    let lo = per_transit.iter().find(|c| c.0 == cases[0]).copied();
    if let (Some(hi), Some(lo)) = (hi, lo) {
        println!(
            "  a transit at Rλ = {} costs {:.1}× one at Rλ = 1000 with the multi-rate scheme ({:.0}× with the fixed step)",
            lo.0,
            lo.2 / hi.2,
            lo.1 / hi.1
        );
        summary_row(
            "multi-rate",
            format!("{:.2}× at Rλ = {}", lo.1 / lo.2, lo.0),
            format!("{:.2}", hi.1 / hi.2),
            "fixed / multi-rate wall per transit (at Rλ = 1000)",
        );
    }
    Ok(())
}
