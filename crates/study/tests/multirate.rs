//! Multi-rate stepping through the study library, on the scenes where it is
//! hardest: a dense 2D packing (ρv = 0.6, where groups percolate and the
//! scheme must fall back to the fixed step) and a duct scene with a contact
//! wall, the duct inflow and the solved mean flow.

#[path = "common/library_run.rs"]
mod library_run;
use library_run::{f, root, run, tmp};

/// ρv = 0.6 in 2D (reservoir-fed inflow): the multi-rate run holds the
/// volume fraction and the contact statistics of the fixed step, and takes
/// at least the touching particles' share of its particle-steps at dt (a
/// touching particle is always a member; with at most 6 neighbours in 2D,
/// the touching share is at least 2/6 of the pairs per particle).
#[test]
fn a_dense_packing_stays_correct() {
    let dir = tmp("mr-dense");
    let set = |scheme: &'static str| {
        vec![
            "domain.length=[0.003, 0.001]",
            "flow.r_lambda=300",
            "particles.volume_fraction=0.6",
            "time.transits=0.6",
            "analysis.warmup_transits=0.3",
            "analysis.slices=6",
            "analysis.boxes=10",
            scheme,
        ]
    };
    let scene = root().join("configs/paper-2d.toml");
    let a = run(scene.clone(), dir.join("fixed"), &set("time.scheme=fixed"));
    let b = run(scene, dir.join("multi"), &set("time.scheme=multi-rate"));
    assert_eq!(b["stepping_scheme"], "multi-rate");
    let (pa, pb) = (
        f(&a, "volume_fraction_measured"),
        f(&b, "volume_fraction_measured"),
    );
    assert!(
        (pa - 0.6).abs() < 0.01 && (pb - pa).abs() < 0.005,
        "ρv {pa} against {pb}"
    );
    let (ca, cb) = (
        f(&a, "contacts_per_particle"),
        f(&b, "contacts_per_particle"),
    );
    assert!(
        (cb / ca - 1.0).abs() < 0.05,
        "contacts per particle {ca} against {cb}"
    );
    // Collisions begun, counted in the fixed pass and in the groups' fine
    // steps alike (measured: 3599 and 3584 per particle and second).
    let (ra, rb) = (f(&a, "collision_rate"), f(&b, "collision_rate"));
    assert!(
        (rb / ra - 1.0).abs() < 0.05,
        "collision rate {ra} against {rb}"
    );
    let (oa, ob) = (f(&a, "overlap_ratio_mean"), f(&b, "overlap_ratio_mean"));
    assert!(
        (ob / oa - 1.0).abs() < 0.05,
        "mean overlap {oa} against {ob}"
    );
    let fine = f(&b, "multirate_fine_fraction");
    assert!(
        fine >= cb / 3.0 && fine <= 1.0,
        "fine fraction {fine} against the touching share {}",
        cb / 3.0
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A duct scene (mixing-length mean flow, a contact wall at y = 0, entries
/// at the local rate ρv u(y)/V_p): under the multi-rate scheme most
/// particle-steps are macro steps, and the box holds the target count.
#[test]
fn a_duct_scene_with_walls_runs_in_macro_steps() {
    let dir = tmp("mr-duct");
    let text = "version = 1\nname = \"duct-mr\"\ndimension = 2\nseed = 1\n\
[domain]\nlength = [0.004, 0.002]\n\
[domain.faces]\nx_min = \"inflow\"\nx_max = \"outflow\"\ny_min = \"wall\"\ny_max = \"reflecting\"\n\
[particles]\nradius = 1e-5\ndensity = 3000.0\nvolume_fraction = 0.1\ninitial = \"random\"\n\
[flow]\nr_lambda = 200.0\n[time]\ntransits = 0.6\nscheme = \"multi-rate\"\n\
[effects.collisions]\nstiffness = 1.0\ndamping = 1e-6\n\
[effects.drag]\nlaw = \"quadratic\"\ndrag_coefficient = 0.45\n\
[effects.mean_flow]\nmodel = \"mixing-length\"\ncells_y = 50\ncells_z = 80\n\
[analysis]\nslices = 4\nboxes = 10\nwarmup_transits = 0.3\n";
    let scene = dir.join("scene.toml");
    std::fs::write(&scene, text).unwrap();
    let s = run(scene, dir.join("out"), &[]);
    assert!(
        f(&s, "multirate_fine_fraction") < 0.2,
        "fine fraction {}",
        s["multirate_fine_fraction"]
    );
    assert!(f(&s, "multirate_mean_ratio") > 16.0);
    let (n, target) = (f(&s, "particles_mean"), f(&s, "particles_target"));
    assert!(
        (n / target - 1.0).abs() < 0.03,
        "{n} particles against {target}"
    );
    assert!(f(&s, "max_overlap_ratio") < 0.01);
    let _ = std::fs::remove_dir_all(&dir);
}
