//! The structure along the channel through the study library: a dense
//! inflow (ρv = 0.8, beyond the square lattice's π/4) enters as a triangular
//! crystal, and the run's structure.csv sees it (ψ6 ≈ 1 in the first bin);
//! elastic and inelastic contacts in a periodic box without mean flow give
//! the equilibrium contact value and clustering.

#[path = "common/library_run.rs"]
mod library_run;
use library_run::{f, root, run, tmp};

/// ρv = 0.8 runs (the simple lattice stops at 0.785): the inflow and the
/// initial fill are a triangular crystal, whose hexatic order is 1 up to the
/// jitter of ±0.04 r, and ρv is held.
#[test]
fn a_close_packed_inflow_enters_as_a_crystal() {
    let dir = tmp("st-dense");
    let s = run(
        root().join("configs/paper-2d.toml"),
        dir.clone(),
        &[
            "domain.length=[0.002, 0.001]",
            "flow.r_lambda=800",
            "particles.volume_fraction=0.8",
            "time.transits=0.5",
            "analysis.warmup_transits=0.1",
            "analysis.slices=4",
            "analysis.boxes=10",
        ],
    );
    assert!(f(&s, "structure_samples") >= 1.0);
    let psi = f(&s, "psi6_local_entry");
    assert!(psi > 0.95, "ψ6 at the inflow {psi}");
    assert!(f(&s, "psi6_global_entry") > 0.9);
    let rv = f(&s, "volume_fraction_measured");
    assert!((rv / 0.8 - 1.0).abs() < 0.03, "ρv {rv}");
    let csv = std::fs::read_to_string(dir.join("structure.csv")).unwrap();
    assert!(csv.starts_with("x,particles,g_contact,psi6_local,psi6_global"));
    assert!(dir.join("structure.svg").is_file());
}

/// A periodic box without mean flow: with elastic contacts g(σ) stays near
/// the hard-disk value at ρv = 0.2 (Henderson's 1.41 at contact; the shell
/// average over [0.98, 1.1] σ is lower), while the paper's inelastic
/// contacts (e = 0.53) cluster the gas: g(σ) well above it. 0.03 s at
/// Rλ = 1000 is a few drag relaxation times 1/(K σ_u) ≈ 0.04 s.
#[test]
fn inelastic_contacts_cluster_and_elastic_ones_do_not() {
    let dir = tmp("st-cluster");
    let set = |damping: &'static str| {
        vec![
            "domain.length=[0.001, 0.001]",
            "time.duration=0.03",
            "analysis.slices=1",
            damping,
        ]
    };
    let elastic = run(
        root().join("configs/clustering-periodic-2d.toml"),
        dir.join("elastic"),
        &set("effects.collisions.damping=0.0"),
    );
    let inelastic = run(
        root().join("configs/clustering-periodic-2d.toml"),
        dir.join("inelastic"),
        &set("effects.collisions.damping=1e-6"),
    );
    let (ge, gi) = (
        f(&elastic, "g_contact_exit"),
        f(&inelastic, "g_contact_exit"),
    );
    assert!(ge > 1.0 && ge < 1.5, "elastic g(σ) = {ge}");
    assert!(gi > 2.0, "inelastic g(σ) = {gi} (elastic {ge})");
    // Collisions are counted in both (measured: about 1.5e4 and 1.1e4 per
    // particle and second; the clustered gas collides more slowly).
    assert!(f(&elastic, "collision_rate") > 0.0 && f(&inelastic, "collision_rate") > 0.0);
}
