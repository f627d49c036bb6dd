//! The identified learner (`learning.model = "identified"`, issue 15) in one
//! process, on the `paper` vehicle with the guard off: it learns the speed
//! ramp to λ = 1, which the paper's law (nominal G, γ by (30)) does not learn
//! on this vehicle (scripts/identified.sh prints both), and its runs are
//! deterministic to the bit.

use quad_ilc_core::config::Config;
use quad_ilc_core::experiment::{run_in_process, NoMonitor};
use quad_ilc_core::learning::{IterationRecord, LearningModel};

fn launch_config(name: &str) -> Config {
    let path = format!("{}/../launch/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    Config::from_toml(&std::fs::read_to_string(path).expect("config"), name).expect("valid")
}

fn max_norm(r: &IterationRecord) -> f64 {
    r.coefficient_norms_m.iter().cloned().fold(0.0, f64::max)
}

#[test]
fn the_identified_learner_learns_the_ramp_on_the_paper_vehicle() {
    let cfg = launch_config("identified/ramp");
    assert_eq!(cfg.learning.model, LearningModel::Identified);
    assert!(!cfg.safety.guard);
    let out = run_in_process(&cfg, None, &mut NoMonitor).unwrap();
    assert!(out.finished);
    let last = out.records.last().unwrap();
    assert_eq!(last.lambda, 1.0);
    assert!(
        max_norm(last) < 0.05,
        "last largest norm {}",
        max_norm(last)
    );
    assert!(last.peak_error_m < 0.10, "last peak {}", last.peak_error_m);
    // Never near divergence on the way (the paper's law reaches metres here).
    let worst_after_start = out.records[1..].iter().map(max_norm).fold(0.0, f64::max);
    assert!(worst_after_start < 0.5, "{worst_after_start}");
}

#[test]
fn identified_runs_are_bit_for_bit_repeatable() {
    let cfg = launch_config("identified/lambda09");
    let a = run_in_process(&cfg, None, &mut NoMonitor).unwrap();
    let b = run_in_process(&cfg, None, &mut NoMonitor).unwrap();
    assert_eq!(a.records.len(), b.records.len());
    for (x, y) in a.records.iter().zip(&b.records) {
        let bits = |r: &IterationRecord| {
            let mut v: Vec<u64> = r.coefficient_norms_m.iter().map(|n| n.to_bits()).collect();
            v.push(r.peak_error_m.to_bits());
            v.push(r.step_size.to_bits());
            v
        };
        assert_eq!(bits(x), bits(y));
    }
}
