//! Where the contacts of a dilute particle scene are, and how long they last:
//! a census of the touching pairs every `every` steps (position of the pair
//! along x, partner in the reservoir or not, near a transverse face, age in
//! censuses), the measurement behind the multi-rate stepping design.
//! Run: cargo run --release --example contact_census -- configs/paper-2d.toml \
//!        --set domain.length=[0.005,0.002] --set flow.r_lambda=100
use ductmix::dem::World;
use ductmix::study::{build::world_with_duct, load_resolved};
use std::collections::HashMap;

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
    let mut w: World<2> = world_with_duct(&r, None)?;
    let transit = r.scene.domain.length[0] / r.inflow_velocity;
    let total = (transits * transit / r.dt) as u64;
    let every = (total / 200).max(1);
    println!(
        "dt = {:.3e} s, transit {:.3e} s = {:.0} steps, census every {every} steps",
        r.dt,
        transit,
        transit / r.dt
    );
    let rad = w.cfg.radius;
    let lx = w.cfg.lengths[0];
    let ly = w.cfg.lengths[1];
    let mut ages: HashMap<(u64, u64), u64> = HashMap::new();
    let (mut n_census, mut pairs_total) = (0u64, 0u64);
    let mut by_x = [0u64; 11];
    let (mut with_res, mut near_face) = (0u64, 0u64);
    let mut age_hist = [0u64; 8];
    let mut particles_total = 0u64;
    let mut done = 0u64;
    while done < total {
        w.advance(every)?;
        done += every;
        // Skip the first transit's fill? count everything, bin by x.
        let mut now = HashMap::new();
        let (x, sp, al) = (&w.p.x, &w.p.species, &w.p.alive);
        let box_particles = (0..w.p.len()).filter(|&i| al[i] && sp[i] != 0).count();
        particles_total += box_particles as u64;
        for i in 0..w.p.len() {
            if !al[i] {
                continue;
            }
            let s = w.nbr.start[i] as usize;
            let e = w.nbr.start[i + 1] as usize;
            for &j in &w.nbr.index[s..e] {
                let j = j as usize;
                if !al[j] || (sp[i] == 0 && sp[j] == 0) {
                    continue;
                }
                let d = (x[i] - x[j]).norm();
                if d < 2.0 * rad {
                    let key = (w.p.id[i].min(w.p.id[j]), w.p.id[i].max(w.p.id[j]));
                    let age = ages.get(&key).copied().unwrap_or(0) + 1;
                    now.insert(key, age);
                    pairs_total += 1;
                    let xm = 0.5 * (x[i][0] + x[j][0]);
                    let b = ((xm / lx * 10.0).floor() as i64).clamp(-1, 9) + 1;
                    by_x[b as usize] += 1;
                    if sp[i] == 0 || sp[j] == 0 {
                        with_res += 1;
                    }
                    let ym = 0.5 * (x[i][1] + x[j][1]);
                    if ym < 3.0 * rad || ym > ly - 3.0 * rad {
                        near_face += 1;
                    }
                    age_hist[(64 - age.leading_zeros() as usize).min(7)] += 1;
                }
            }
        }
        ages = now;
        n_census += 1;
    }
    println!(
        "{n_census} censuses; touching pairs per box particle {:.5}",
        pairs_total as f64 / particles_total as f64
    );
    println!("by x (bin 0: x < 0, then tenths of Lx): {by_x:?}");
    println!(
        "with a reservoir partner {:.3}, within 3r of a transverse face {:.3}",
        with_res as f64 / pairs_total as f64,
        near_face as f64 / pairs_total as f64
    );
    println!("age in censuses (bins 1, 2-3, 4-7, ...): {age_hist:?}");
    println!("max overlap δ/r {:.3e}", w.contacts.max_overlap_ratio);
    Ok(())
}
