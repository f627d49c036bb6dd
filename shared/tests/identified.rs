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

#[test]
fn on_the_nominal_plant_the_identified_loop_is_g_of_eq_18() {
    // The nominal plant is exactly (10): what the learner identifies must be
    // (18) with the controller's τ and ζ and no delay.
    let text = "[experiment]\niterations = 8\ninitial_settle_periods = 2\n[learning]\nmodel = \"identified\"\nsettle_periods = 2\n[plant]\nmodel = \"nominal\"\n";
    let cfg = Config::from_toml(text, "test").unwrap();
    let out = run_in_process(&cfg, None, &mut NoMonitor).unwrap();
    let fit = out
        .records
        .last()
        .unwrap()
        .model
        .expect("the identified model");
    let axes = cfg.controller.axes();
    for axis in 0..2 {
        let f = fit[axis];
        assert!(f.points >= 2, "axis {axis}: {f:?}");
        assert!(
            (f.tau_s / axes[axis].tau - 1.0).abs() < 0.01,
            "axis {axis}: {f:?}"
        );
        assert!(
            (f.zeta / axes[axis].zeta - 1.0).abs() < 0.01,
            "axis {axis}: {f:?}"
        );
        assert!(f.delay_s.abs() < 1e-3, "axis {axis}: {f:?}");
        // Within its own confidence interval, which is finite.
        assert!((f.tau_s - axes[axis].tau).abs() <= f.ci[0] && f.ci[0].is_finite());
    }
    // The figure-eight lies in the horizontal plane: z is never excited
    // and keeps the nominal model.
    assert_eq!(fit[2].points, 0);
    assert_eq!(fit[2].tau_s, axes[2].tau);
}
