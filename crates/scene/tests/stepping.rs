//! `time.scheme = "auto"` (the default): the macro step the scene allows is
//! estimated from its own numbers (docs/MODEL.md §1.1) and the multi-rate
//! scheme runs where it is at least `AUTO_MIN_RATIO` steps.

use ductmix_scene::{AUTO_MIN_RATIO, Resolved, SteppingScheme, load_scene_file, resolve};
use std::path::Path;

fn resolved(config: &str, set: &[&str]) -> Result<Resolved, String> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../configs")
        .join(config);
    let set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
    let scene = load_scene_file(&path, &set).map_err(|e| e.to_string())?;
    resolve(&scene, path.parent()).map_err(|e| e.to_string())
}

#[test]
fn the_estimate_is_half_the_skin_over_sigma_u_at_low_speed_and_falls_as_one_over_r_lambda_squared()
{
    // The paper's 2D scene: skin r with turbulence, σ_u = ⟨u_s⟩ (eq. 16).
    for rl in [100.0, 150.0, 200.0, 300.0] {
        let r = resolved("paper-2d.toml", &[&format!("flow.r_lambda={rl}")]).unwrap();
        let sigma_u = r.params.velocity_variance.sqrt();
        assert!((sigma_u / r.params.mean_velocity - 1.0).abs() < 1e-12);
        let expect = (0.5 * r.scene.particles.radius / (sigma_u * r.dt)).floor();
        assert_eq!(r.stepping.estimated_ratio, expect, "Rλ = {rl}");
        let pick = if expect >= AUTO_MIN_RATIO {
            SteppingScheme::MultiRate
        } else {
            SteppingScheme::Fixed
        };
        assert_eq!(r.stepping.scheme, pick, "Rλ = {rl}: {}", r.stepping.reason);
    }
    let at = |rl: f64| {
        resolved("paper-2d.toml", &[&format!("flow.r_lambda={rl}")])
            .unwrap()
            .stepping
            .estimated_ratio
    };
    // ⟨u_s⟩ ∝ Rλ² (eq. 13): doubling Rλ divides the estimate by 4 (to the floor).
    assert!((at(100.0) / at(200.0) - 4.0).abs() < 4.0 / at(200.0));
    // The bench's anchors: 298 at Rλ = 100 (18× measured), 74 at 200 (7×),
    // 47 at 250 (4.4×), 33 at 300 (parity).
    assert_eq!(at(100.0), 298.0);
    assert_eq!(at(300.0), 33.0);
    // At Rλ = 50 the drag bound (a tenth of the Stokes time) caps it.
    let r = resolved("paper-2d.toml", &["flow.r_lambda=50"]).unwrap();
    assert_eq!(
        r.stepping.estimated_ratio,
        (0.1 * r.stokes_time / r.dt).floor()
    );
    assert_eq!(r.stepping.scheme, SteppingScheme::MultiRate);
}

#[test]
fn an_explicit_scheme_is_kept_and_auto_falls_back_without_collisions_or_below_the_threshold() {
    let r = resolved(
        "paper-2d.toml",
        &["flow.r_lambda=50", "time.scheme=\"fixed\""],
    )
    .unwrap();
    assert_eq!(r.stepping.scheme, SteppingScheme::Fixed);
    let r = resolved(
        "paper-2d.toml",
        &["flow.r_lambda=1000", "time.scheme=\"multi-rate\""],
    )
    .unwrap();
    assert_eq!(r.stepping.scheme, SteppingScheme::MultiRate);
    // The duct scene without collisions: nothing to gain, fixed.
    let r = resolved("duct-wall-2d.toml", &[]).unwrap();
    assert!(r.scene.effects.collisions.is_none());
    assert_eq!(r.stepping.scheme, SteppingScheme::Fixed);
    assert_eq!(r.stepping.estimated_ratio, 0.0);
    // max_step_ratio bounds the estimate: 30 steps cannot pay.
    let r = resolved(
        "paper-2d.toml",
        &["flow.r_lambda=50", "time.max_step_ratio=30"],
    )
    .unwrap();
    assert_eq!(r.stepping.estimated_ratio, 30.0);
    assert_eq!(r.stepping.scheme, SteppingScheme::Fixed);
    assert!(
        r.stepping.reason.contains("below 40"),
        "{}",
        r.stepping.reason
    );
    // … and is refused with an explicit fixed step.
    let e = resolved(
        "paper-2d.toml",
        &["time.scheme=\"fixed\"", "time.max_step_ratio=50"],
    )
    .unwrap_err();
    assert!(
        e.contains("time.max_step_ratio") && e.contains("\"auto\""),
        "{e}"
    );
}

#[test]
fn the_default_is_not_written_so_scenes_written_before_it_keep_their_text() {
    // Sweep case ids hash the serialized scene: "auto" must serialize as
    // nothing (as "fixed" did when it was the default), an explicit scheme
    // as itself.
    let r = resolved("paper-2d.toml", &[]).unwrap();
    assert_eq!(r.scene.time.scheme, SteppingScheme::Auto);
    let v = serde_json::to_value(&r.scene).unwrap();
    assert!(v["time"].get("scheme").is_none(), "{}", v["time"]);
    let r = resolved("paper-2d.toml", &["time.scheme=\"fixed\""]).unwrap();
    let v = serde_json::to_value(&r.scene).unwrap();
    assert_eq!(v["time"]["scheme"], "fixed");
}

/// A size spread: its bounds are checked with the key and the value; the
/// step follows the contact time of the two smallest particles (m_eff of
/// radius r(1 − s), t_c ∝ (1 − s)^{3/2}); ρv counts the mean volume
/// ⟨(r_i/r)²⟩ = 1 + s²/3 of disks; auto keeps the fixed step, and an explicit
/// multi-rate scheme is refused.
#[test]
fn a_size_spread_is_checked_and_shortens_the_step() {
    for bad in ["0.0", "0.6", "-0.1"] {
        let e = resolved("paper-2d.toml", &[&format!("particles.size_spread={bad}")]).unwrap_err();
        assert!(
            e.contains("particles.size_spread") && e.contains("(0, 0.5]"),
            "{e}"
        );
    }
    let equal = resolved("paper-2d.toml", &["flow.r_lambda=300"]).unwrap();
    let s = 0.2;
    let spread = resolved(
        "paper-2d.toml",
        &["flow.r_lambda=300", &format!("particles.size_spread={s}")],
    )
    .unwrap();
    let tc = |r: &Resolved| r.contact_time.unwrap();
    assert!((tc(&spread) / tc(&equal) - (1.0f64 - s).powf(1.5)).abs() < 1e-12);
    assert!((spread.dt / equal.dt - (1.0f64 - s).powf(1.5)).abs() < 1e-12);
    assert!((spread.particle_volume / equal.particle_volume - (1.0 + s * s / 3.0)).abs() < 1e-12);
    assert_eq!(
        spread.stepping.scheme,
        SteppingScheme::Fixed,
        "{}",
        spread.stepping.reason
    );
    let e = resolved(
        "paper-2d.toml",
        &[
            "flow.r_lambda=300",
            "particles.size_spread=0.2",
            "time.scheme=multi-rate",
        ],
    )
    .unwrap_err();
    assert!(
        e.contains("time.scheme") && e.contains("size spread"),
        "{e}"
    );
}
