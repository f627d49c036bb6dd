//! Learning converges on maneuvers other than the paper's figure-eight
//! (issue 17): a circle at the thrust bound, a 3-D Lissajous curve that moves
//! in z, and a waypoint slalom, each from no correction at λ = 0.7 on the
//! default vehicle (`launch/maneuvers/*.toml`, run in one process).

use quad_ilc_core::config::Config;
use quad_ilc_core::corrections::CorrectionsFile;
use quad_ilc_core::experiment::{run_in_process, NoMonitor, RunOutput};
use quad_ilc_core::maneuver::Maneuver;

fn launch_config(name: &str) -> Config {
    let path = format!(
        "{}/../launch/maneuvers/{name}.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let text = std::fs::read_to_string(&path).expect("launch config exists");
    Config::from_toml(&text, &path).expect("valid config")
}

fn learn(name: &str) -> RunOutput {
    let cfg = launch_config(name);
    let out = run_in_process(&cfg, None, &mut NoMonitor).unwrap();
    assert!(out.finished, "{name}");
    assert_eq!(out.records.len(), 16, "{name}: iterations 0..=15");
    out
}

fn check_converges(name: &str) {
    let out = learn(name);
    let first = &out.records[0];
    let last = out.records.last().unwrap();
    let largest = |r: &quad_ilc_core::learning::IterationRecord| {
        r.coefficient_norms_m.iter().copied().fold(0.0, f64::max)
    };
    // Without a correction the closed loop's lag leaves decimetres of error.
    assert!(largest(first) > 0.3, "{name}: first {}", largest(first));
    assert!(
        last.coefficient_norms_m.iter().all(|&n| n < 0.02),
        "{name}: iteration 15 {:?}",
        last.coefficient_norms_m
    );
    assert!(
        out.records.iter().all(|r| !r.rolled_back),
        "{name}: no roll-back"
    );
}

#[test]
fn learning_converges_on_a_circle() {
    check_converges("circle");
}

#[test]
fn learning_converges_on_a_3d_lissajous() {
    let cfg = launch_config("lissajous");
    let m = Maneuver::design(&cfg.maneuver).unwrap();
    let z: Vec<f64> = (0..50)
        .map(|i| m.sample(m.period() * i as f64 / 50.0).position.z)
        .collect();
    assert!(
        z.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
            - z.iter().cloned().fold(f64::INFINITY, f64::min)
            > 0.5,
        "the path moves in z"
    );
    check_converges("lissajous");
}

#[test]
fn learning_converges_on_a_waypoint_slalom() {
    check_converges("slalom");
}

#[test]
fn a_correction_learnt_on_one_maneuver_is_refused_for_another() {
    let circle = launch_config("circle");
    let out = run_in_process(
        &Config {
            experiment: quad_ilc_core::config::ExperimentConfig {
                iterations: 2,
                ..circle.experiment.clone()
            },
            ..circle.clone()
        },
        None,
        &mut NoMonitor,
    )
    .unwrap();
    let m = Maneuver::design(&circle.maneuver).unwrap();
    let file = CorrectionsFile::new(&out.final_correction, &m);
    let back = CorrectionsFile::parse(&file.to_toml(), "circle/corrections.toml").unwrap();
    back.check(&circle, &m, "circle/corrections.toml").unwrap();
    let slalom = launch_config("slalom");
    let s = Maneuver::design(&slalom.maneuver).unwrap();
    let e = back
        .check(&slalom, &s, "circle/corrections.toml")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("made for another maneuver")
            && e.contains("circle (")
            && e.contains("waypoints ("),
        "{e}"
    );
}
