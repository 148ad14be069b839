//! How the multi-rate scheme fares as a box fills with particles of every
//! age: per tenth of a transit, the share of particle-steps at dt, the mean
//! H/dt and what bounded H, from the fill through `--transits` transits.
//! Run: cargo run --release --example multirate_census -- configs/paper-2d.toml \
//!        --set domain.length=[0.005,0.002] --set flow.r_lambda=100 --transits 1.5
//! (a 3D scene, such as configs/paper-3d.toml, runs in 3D).
use ductmix::dem::World;
use ductmix::dem::world::MultiRate;
use ductmix::study::{build::world_with_duct, load_resolved};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let path = std::path::PathBuf::from(&args[0]);
    let mut set = Vec::new();
    let mut it = args[1..].iter();
    let mut transits = 1.0;
    while let Some(a) = it.next() {
        match a.as_str() {
            "--set" => set.push(it.next().unwrap().clone()),
            "--transits" => transits = it.next().unwrap().parse()?,
            _ => return Err(format!("unknown argument {a}").into()),
        }
    }
    let r = load_resolved(&path, &set)?;
    match r.scene.dimension {
        3 => census::<3>(&r, transits),
        _ => census::<2>(&r, transits),
    }
}

/// The census of a scene in `D` dimensions.
fn census<const D: usize>(
    r: &ductmix::scene::Resolved,
    transits: f64,
) -> Result<(), Box<dyn std::error::Error>> {
    let mut w: World<D> = world_with_duct(r, None)?;
    if w.cfg.multirate.is_none() {
        w.cfg.multirate = Some(MultiRate::default());
    }
    let transit_steps = r.transit_time / r.dt;
    let window = (transit_steps / 10.0).max(1000.0) as u64;
    let total = (transits * transit_steps) as u64;
    println!(
        "transit {:.0} steps, {} box particles; window {window} steps",
        transit_steps,
        w.box_count()
    );
    println!(
        "transits  fine%   H/dt   redone  limited_by[need,tracer,skin,drag,reach,members]  macro%  groups  wall[s]"
    );
    let mut done = 0u64;
    while done < total {
        let before = w.multirate.clone();
        let t = Instant::now();
        let mut left = window.min(total - done);
        while left > 0 {
            let c = left.min(1000);
            w.advance(c)?;
            left -= c;
        }
        done += window.min(total - done);
        let a = &w.multirate;
        let ps = a.particle_steps - before.particle_steps;
        let fine = (a.fine_particle_steps - before.fine_particle_steps) / ps.max(1.0);
        let macros = (a.macro_steps - before.macro_steps) as f64;
        let ratio = (a.macro_dt_steps - before.macro_dt_steps) as f64 / macros.max(1.0);
        let lim: Vec<u64> = (0..6)
            .map(|k| a.limited_by[k] - before.limited_by[k])
            .collect();
        // The share of the window's steps in macro steps, and the groups
        // per macro step.
        let macro_dt = (a.macro_dt_steps - before.macro_dt_steps) as f64;
        let fixed = (a.fixed_steps - before.fixed_steps) as f64;
        println!(
            "{:8.2} {:6.2} {:6.1} {:6}   {:?}  {:6.1}  {:6.1}  {:.2}",
            done as f64 / transit_steps,
            100.0 * fine,
            ratio,
            a.redone - before.redone,
            lim,
            100.0 * macro_dt / (macro_dt + fixed).max(1.0),
            (a.group_sum - before.group_sum) / macros.max(1.0),
            t.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
