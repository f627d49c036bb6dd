//! Fault injection in one process: mocap outages, the divergence guard, the
//! bounds on corrections. Each test prints what it measured (detection times).

use quad_ilc_core::config::Config;
use quad_ilc_core::experiment::{run_in_process, Monitor, NoMonitor, TickRecord};
use quad_ilc_core::mission::{AbortReason, Outcome, Phase};
use quad_ilc_core::msg::Event;
use quad_ilc_core::msg::{self, LearnerStatus};

fn config(text: &str) -> Config {
    Config::from_toml(text, "test").expect("valid config")
}

fn max_norm(r: &quad_ilc_core::learning::IterationRecord) -> f64 {
    r.coefficient_norms_m.iter().cloned().fold(0.0, f64::max)
}

/// Records when the estimate first went stale and when the controller fell back.
#[derive(Default)]
struct OutageLog {
    first_stale_s: Option<f64>,
    first_fallback_s: Option<f64>,
    stale_ticks: u64,
    statuses: Vec<LearnerStatus>,
}

impl Monitor for OutageLog {
    fn on_tick(&mut self, t: &TickRecord<'_>) {
        let time = t.estimate.header.time_s;
        if t.estimate.stale == 1 && t.estimate.initialised == 1 {
            self.stale_ticks += 1;
            self.first_stale_s.get_or_insert(time);
        }
        if t.command.fallback == 1 && t.estimate.initialised == 1 {
            self.first_fallback_s.get_or_insert(time);
        }
    }
    fn on_status(&mut self, s: &LearnerStatus) {
        self.statuses.push(*s);
    }
}

#[test]
fn mocap_outages_from_one_sample_to_half_a_second() {
    // The outage starts in the measured period of iteration 1 (periods of 4.694 s
    // from the start of learning: period 0 settles, 1 measures iteration 0, 2
    // settles, 3 measures iteration 1). The mission's own abort on a stale
    // estimate (0.3 s by default) is widened here: what is under test is how
    // the observer, the controller's fallback and the learner ride through an
    // outage (`a_long_outage_aborts_the_mission` covers the abort).
    let base = "[experiment]\niterations = 12\n[learning]\nmax_missing_fraction = 0.02\n[mission]\nestimate_stale_limit_s = 1.0\n[mocap]\ndropout_probability = 0.0\n";
    let learning = learning_start(&config(base));
    let start = learning + 3.0 * 4.694 + 1.0;
    for (duration, expect_stale, expect_discard) in [
        (0.005, false, false),
        (0.05, false, false),
        (0.1, true, false),
        (0.15, true, true),
        (0.5, true, true),
    ] {
        let cfg = config(&format!(
            "{base}outage_start_s = {start}\noutage_duration_s = {duration}\n"
        ));
        let mut log = OutageLog::default();
        let out = run_in_process(&cfg, None, &mut log).unwrap();
        assert!(out.finished);
        let stale_after = log.first_stale_s.map(|t| t - start);
        println!(
            "outage {:.3} s: estimate stale after {:?} s ({} ticks), controller fallback after {:?} s, discarded periods {}",
            duration,
            stale_after,
            log.stale_ticks,
            log.first_fallback_s.map(|t| t - start),
            log.statuses.iter().filter(|s| s.has(Event::Discarded)).count()
        );
        assert_eq!(
            stale_after.is_some(),
            expect_stale,
            "stale flag for a {duration} s outage"
        );
        if let Some(dt) = stale_after {
            // The observer's limit is 0.1 s of missing frames (after the 8 ms latency).
            assert!(dt > 0.09 && dt < 0.13, "stale after {dt} s");
            assert!(
                log.first_fallback_s.is_some(),
                "controller falls back on a stale estimate"
            );
        }
        let discarded = log
            .statuses
            .iter()
            .any(|s| s.has(Event::Discarded) && s.samples_missing > 0);
        assert_eq!(
            discarded, expect_discard,
            "discard for a {duration} s outage"
        );
        // Learning converges all the same, and the mission completes.
        let last = out.records.last().unwrap();
        assert_eq!(last.index, 12);
        assert!(
            max_norm(last) < 0.02,
            "after a {duration} s outage: {:?}",
            last.coefficient_norms_m
        );
        assert_eq!(out.outcome, Some(Outcome::Completed));
    }
}

/// Time at which the learning phase of `cfg`'s mission starts, s.
fn learning_start(cfg: &Config) -> f64 {
    let mut short = cfg.clone();
    short.experiment.iterations = 0;
    let out = run_in_process(&short, None, &mut NoMonitor).unwrap();
    out.transitions
        .iter()
        .find(|t| t.to == Phase::Learning)
        .expect("the mission reaches learning")
        .time_s
}

#[test]
fn a_long_outage_aborts_the_mission() {
    // With the default limit (0.3 s of estimate without a mocap frame), a 0.5 s
    // outage in mid-learning aborts: decelerate, hold, land.
    let base = "[experiment]\niterations = 6\n[mocap]\ndropout_probability = 0.0\n";
    let start = learning_start(&config(base)) + 6.0;
    let cfg = config(&format!(
        "{base}outage_start_s = {start}\noutage_duration_s = 0.5\n"
    ));
    let out = run_in_process(&cfg, None, &mut NoMonitor).unwrap();
    let Some(Outcome::Aborted(AbortReason::EstimateStale { age_s, limit_s })) = out.outcome else {
        panic!("outcome {:?}", out.outcome);
    };
    println!("aborted after {age_s:.3} s of stale estimate (limit {limit_s} s)");
    assert!(age_s > limit_s && age_s < limit_s + 0.02, "{age_s}");
    let phases: Vec<Phase> = out.transitions.iter().map(|t| t.to).collect();
    assert_eq!(
        &phases[phases.len() - 3..],
        [Phase::Abort, Phase::Land, Phase::Landed]
    );
    assert!(!out.finished);
}

#[test]
fn divergence_guard_rolls_back_and_keeps_the_error_bounded() {
    // The `ideal` vehicle made sluggish (60 ms lags, 30 ms latency), on which learning at λ = 1
    // from zero does not converge: the nominal model's phase is wrong at the high harmonics.
    // The mission's abort on a large tracking error is lifted: it would end the
    // unguarded run before the learner's own guard is put to the test.
    let base = "[experiment]\nlambda = 1.0\niterations = 10\n[plant]\nprofile = \"ideal\"\nrate_lag_s = 0.06\nthrust_lag_s = 0.06\ncommand_latency_s = 0.03\n[mission]\nabort_error_m = 100.0\n";
    let off = run_in_process(
        &config(&format!("{base}[safety]\nguard = false\n")),
        None,
        &mut NoMonitor,
    )
    .unwrap();
    let on = run_in_process(
        &config(&format!(
            "{base}[safety]\nguard = true\nguard_peak_error_m = 3.5\n"
        )),
        None,
        &mut NoMonitor,
    )
    .unwrap();
    let peak = |rs: &[quad_ilc_core::learning::IterationRecord]| {
        rs.iter().map(|r| r.peak_error_m).fold(0.0, f64::max)
    };
    let uncorrected = on.records[0].peak_error_m;
    println!(
        "peak error without guard {:.2} m, with guard {:.2} m, uncorrected {:.2} m",
        peak(&off.records),
        peak(&on.records),
        uncorrected
    );
    // With corrections blended in over the settle periods (the mission) the
    // unguarded learning no longer runs away as it did when each correction
    // switched in one tick; it still makes the error worse than uncorrected,
    // above the guard's bound, which is what the guard must catch.
    assert!(
        peak(&off.records) > 3.5 && peak(&off.records) > 1.2 * uncorrected,
        "the unguarded run must exceed the guard's bound for this test to mean anything"
    );
    assert!(
        peak(&on.records) < 1.5 * uncorrected,
        "guarded peak {}",
        peak(&on.records)
    );
    let rollbacks: Vec<_> = on
        .statuses
        .iter()
        .filter(|s| s.has(Event::RolledBack))
        .collect();
    assert!(!rollbacks.is_empty(), "the guard reports its rollbacks");
    // Each rollback halves the step.
    let steps: Vec<f64> = on.records.iter().map(|r| r.step_size).collect();
    assert!(
        steps.windows(2).any(|w| w[1] <= 0.5 * w[0] + 1e-12),
        "{steps:?}"
    );
    // The defaults never trigger on the paper's experiments.
    let normal = run_in_process(
        &config("[experiment]\niterations = 10\n"),
        None,
        &mut NoMonitor,
    )
    .unwrap();
    assert!(normal
        .statuses
        .iter()
        .all(|s| !s.has(Event::RolledBack) && !s.has(Event::Clipped)));
}

/// Tracks the set point's extent.
#[derive(Default)]
struct SetpointBox {
    min: [f64; 3],
    max: [f64; 3],
    seen: bool,
}

impl Monitor for SetpointBox {
    fn on_tick(&mut self, t: &TickRecord<'_>) {
        let p = msg::vec3(t.setpoint.setpoint_position);
        for a in 0..3 {
            if !self.seen {
                self.min[a] = p[a];
                self.max[a] = p[a];
            }
            self.min[a] = self.min[a].min(p[a]);
            self.max[a] = self.max[a].max(p[a]);
        }
        self.seen = true;
    }
}

#[test]
fn corrections_are_clipped_to_the_flight_volume_and_amplitude() {
    // The figure-eight spans x ∈ [−0.75, 4.75]; the learnt set point leads it by
    // more than a metre, so a volume of x ∈ [−1.2, 5.2] must clip.
    let cfg = config("[experiment]\niterations = 4\n[safety]\nvolume_min_m = [-1.2, -2.0, 0.5]\nvolume_max_m = [5.2, 2.0, 3.0]\nmax_correction_m = 1.5\n");
    let mut extent = SetpointBox::default();
    let out = run_in_process(&cfg, None, &mut extent).unwrap();
    let clipped = out
        .statuses
        .iter()
        .filter(|s| s.has(Event::Clipped))
        .count();
    println!(
        "clipped updates: {clipped}; set point x ∈ [{:.3}, {:.3}]",
        extent.min[0], extent.max[0]
    );
    assert!(
        clipped > 0,
        "a correction that breaks the bounds is clipped and reported"
    );
    assert!(extent.min[0] >= -1.2 - 1e-9 && extent.max[0] <= 5.2 + 1e-9);
    let spectrum = quad_ilc_core::learning::spectrum_of(&out.final_correction);
    let period = out.final_correction.period_s;
    let w = 2.0 * std::f64::consts::PI / period;
    for i in 0..200 {
        let p = spectrum.synthesize(period * i as f64 / 200.0, w).0;
        assert!(p.iter().all(|x| x.abs() <= 1.5 + 1e-9), "amplitude {p:?}");
    }
    // Learning still makes progress within the bounds.
    assert!(max_norm(out.records.last().unwrap()) < 0.5 * max_norm(&out.records[0]));
}
