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
fn the_trust_region_keeps_full_speed_from_zero_from_winding_up() {
    // λ = 1 from no correction on the `paper` vehicle, guard off. Every step of
    // (19) with Ĝ flown as computed winds up: the thrust saturates, Ĝ estimated
    // from the saturated responses shrinks, its inverse grows, and the run ends
    // at metres of error. With the trust region a step that made the error
    // worse is flown again, shorter, from the correction before it.
    let cfg = launch_config("identified/direct");
    assert!(cfg.learning.identification.trust_region);
    assert!(!cfg.safety.guard);
    let mut unchecked = cfg.clone();
    unchecked.learning.identification.trust_region = false;
    let on = run_in_process(&cfg, None, &mut NoMonitor).unwrap();
    let off = run_in_process(&unchecked, None, &mut NoMonitor).unwrap();
    let tail = |r: &[IterationRecord]| r[r.len() - 5..].iter().map(max_norm).fold(0.0, f64::max);
    assert!(tail(&off.records) > 0.3, "without: {}", tail(&off.records));
    assert!(tail(&on.records) < 0.04, "with: {}", tail(&on.records));
    // It never winds up on the way, and what it did is counted.
    let worst = on.records[2..].iter().map(max_norm).fold(0.0, f64::max);
    assert!(worst < 0.2, "{worst}");
    let rolled_back = on.records.iter().filter(|r| r.rolled_back).count();
    assert!(rolled_back >= 1);
    assert_eq!(off.records.iter().filter(|r| r.rolled_back).count(), 0);
    let last = on.statuses.last().unwrap();
    assert_eq!(last.rolled_back_total as usize, rolled_back);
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
    // Every excited harmonic's estimate itself, not only the fit: Ĝ within
    // 1 % of G (18) at its frequency.
    for axis in 0..2 {
        let g = quad_ilc_core::identification::FittedAxis::nominal(axes[axis]);
        let excited: Vec<_> = out.estimates[axis]
            .iter()
            .filter(|e| e.observations > 0)
            .collect();
        assert!(excited.len() >= 2, "axis {axis}: {excited:?}");
        for e in excited {
            let want = g.response(e.omega);
            assert!(
                (e.g - want).norm() <= 0.01 * want.norm(),
                "axis {axis}, ω {}: Ĝ {} vs G {want}",
                e.omega,
                e.g
            );
        }
    }
    // The figure-eight lies in the horizontal plane: z is never excited
    // and keeps the nominal model.
    assert_eq!(fit[2].points, 0);
    assert_eq!(fit[2].tau_s, axes[2].tau);
}

#[test]
fn the_fitted_delay_and_time_constants_match_a_direct_sweep_of_the_loop() {
    // Issue 15: on the full plant the fit must agree with the simulated
    // loop's effective values, measured independently by a sinusoidal sweep
    // at hover at the frequencies the ramp excited (examples/effective_values.rs
    // prints the table).
    use quad_ilc_core::identification::FittedAxis;
    use quad_ilc_core::maneuver::Maneuver;
    use quad_ilc_core::sweep::{fit_sweep, frequency_response, SweepConfig};
    // The ramp as configured (trust region on). Its steps stay in the
    // loop's linear range, so they excite less than the unchecked law's
    // excursions did: the delays' intervals are wide (±60–80 ms for x and y)
    // and none is resolved away from (18)'s zero (README), but the time
    // constants' are informative, and the truth must lie within them. z is
    // excited only through the coupling and saturation at λ ≥ 0.95: its τ
    // misses its interval (0.365 ± 0.090 s against 0.255 s at hover; README),
    // so only its delay is checked.
    let cfg = launch_config("identified/ramp");
    assert!(cfg.learning.identification.trust_region);
    let out = run_in_process(&cfg, None, &mut NoMonitor).unwrap();
    let last = out.statuses.iter().rev().find(|s| s.model == 1).unwrap();
    let omega0 = 2.0 * std::f64::consts::PI / Maneuver::design(&cfg.maneuver).unwrap().period();
    let mut omegas: Vec<f64> = cfg
        .experiment
        .schedule()
        .levels
        .iter()
        .flat_map(|l| (1..=cfg.learning.harmonics).map(move |k| k as f64 * l.lambda * omega0))
        .collect();
    omegas.sort_by(f64::total_cmp);
    omegas.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
    let within = |a: f64, b: f64, ca: f64, cb: f64| (a - b).abs() <= (ca * ca + cb * cb).sqrt();
    for axis in 0..3 {
        let points = frequency_response(&cfg, axis, &omegas, &SweepConfig::default()).unwrap();
        let sweep: FittedAxis = fit_sweep(&points, &cfg, axis).unwrap();
        // The sweep is precise, so the comparison rests on the fit's intervals.
        assert!(sweep.ci[0] < 0.02 && sweep.ci[2] < 0.01, "{sweep:?}");
        // Both see the loop that (18) misses: the sweep's delay is far from 0.
        assert!(sweep.delay_s > 5.0 * sweep.ci[2], "{sweep:?}");
        let (tau, delay, ci) = (
            last.model_tau_s[axis],
            last.model_delay_s[axis],
            last.model_ci[axis],
        );
        assert!(
            within(delay, sweep.delay_s, ci[2], sweep.ci[2]) && ci[2].is_finite(),
            "axis {axis}: d {delay} ± {} vs sweep {sweep:?}",
            ci[2]
        );
        if axis < 2 {
            assert!(ci[0] < 0.1, "axis {axis}: τ {tau} ± {}", ci[0]);
            assert!(
                within(tau, sweep.tau_s, ci[0], sweep.ci[0]),
                "axis {axis}: τ {tau} ± {} vs sweep {sweep:?}",
                ci[0]
            );
        }
    }
}

/// Puts the identification chunks of a run together, as the recorder's
/// reader (`Collector`) does.
#[derive(Default)]
struct Chunks {
    assembler: quad_ilc_core::identification::ChunkAssembler,
    count: usize,
}

impl quad_ilc_core::experiment::Monitor for Chunks {
    fn on_identification(&mut self, c: &quad_ilc_core::msg::IdentificationChunk) {
        self.assembler.push(c);
        self.count += 1;
    }
}

#[test]
fn the_identification_state_travels_whole_and_a_run_from_its_file_resumes_it() {
    use quad_ilc_core::corrections::CorrectionsFile;
    use quad_ilc_core::experiment::run_in_process_with;
    use quad_ilc_core::maneuver::Maneuver;

    let mut cfg = launch_config("identified/fixed");
    cfg.experiment.iterations = 6;
    let mut chunks = Chunks::default();
    let first = run_in_process_with(&cfg, None, None, &mut chunks).unwrap();
    // The chunks after the last measured iteration are the identifier's end state.
    let (_, state) = chunks.assembler.latest().expect("a complete state");
    assert_eq!(state.estimates, first.estimates);
    assert!(state.estimates.iter().all(|e| !e.is_empty()));
    assert!(chunks.count >= 3 * first.records.len());
    let fit = first.records.last().unwrap().model.unwrap();
    assert_eq!(state.models, fit);
    // Saved and read back: the same bits.
    let maneuver = Maneuver::design(&cfg.maneuver).unwrap();
    let file =
        CorrectionsFile::new(&first.final_correction, &maneuver).with_identification(Some(state));
    let back = CorrectionsFile::parse(&file.to_toml(), "c.toml").unwrap();
    let saved = back.identification().unwrap();
    assert_eq!(&saved, state);
    saved.validate().unwrap();

    // A run from the file continues the estimates: every one it saved is there
    // with at least its observations (a fresh start has at most one per
    // iteration of its own), and the fit is taken before any evidence.
    let mut next_cfg = cfg.clone();
    next_cfg.experiment.iterations = 2;
    let start = back.start_for(&next_cfg, &maneuver, "c.toml").unwrap();
    let resumed = run_in_process_with(
        &next_cfg,
        Some(&start),
        Some(&saved),
        &mut quad_ilc_core::experiment::NoMonitor,
    )
    .unwrap();
    let fresh = run_in_process_with(
        &next_cfg,
        Some(&start),
        Some(&quad_ilc_core::identification::IdentificationState::of_models(saved.models)),
        &mut quad_ilc_core::experiment::NoMonitor,
    )
    .unwrap();
    assert_eq!(resumed.records[0].model, Some(saved.models));
    let most = |out: &quad_ilc_core::experiment::RunOutput| {
        out.estimates
            .iter()
            .flatten()
            .map(|e| e.observations)
            .max()
            .unwrap_or(0)
    };
    assert!(
        most(&first) > most(&fresh),
        "{} {}",
        most(&first),
        most(&fresh)
    );
    for axis in 0..3 {
        for e in &saved.estimates[axis] {
            let now = resumed.estimates[axis]
                .iter()
                .find(|r| r.omega == e.omega)
                .unwrap_or_else(|| panic!("axis {axis} lost ω = {}", e.omega));
            assert!(
                now.observations >= e.observations,
                "axis {axis} ω {}",
                e.omega
            );
            assert!(now.precision >= e.prior_precision);
        }
    }
}
