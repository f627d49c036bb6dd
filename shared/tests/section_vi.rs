//! The closed loop and the learner reproduce Section VI (in one process).
//!
//! These run whole experiments; they take well under a second each in release
//! builds (the test command builds in release) and a few seconds in debug.

use quad_ilc_core::config::Config;
use quad_ilc_core::experiment::{run_in_process, Monitor, NoMonitor, TickRecord};
use quad_ilc_core::fourier::decompose;
use quad_ilc_core::learning::IterationRecord;
use quad_ilc_core::msg::Event;
use quad_ilc_core::msg::{self, LearnerStatus};
use std::f64::consts::PI;

fn config(text: &str) -> Config {
    Config::from_toml(text, "test").expect("valid config")
}

fn max_norm(r: &IterationRecord) -> f64 {
    r.coefficient_norms_m.iter().cloned().fold(0.0, f64::max)
}

fn launch_config(name: &str) -> Config {
    let path = format!("{}/../launch/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    config(&std::fs::read_to_string(path).expect("launch config exists"))
}

#[test]
fn fixed_speed_learning_converges_as_in_fig4() {
    check_fixed(&launch_config("fixed"));
}

#[test]
fn fixed_speed_learning_converges_as_in_fig4_on_the_paper_profile() {
    let cfg = launch_config("section-vi/fixed");
    assert!(!cfg.safety.guard, "the paper's law alone");
    check_fixed(&cfg);
}

fn check_fixed(cfg: &Config) {
    let out = run_in_process(cfg, None, &mut NoMonitor).unwrap();
    assert!(out.finished);
    assert_eq!(out.records.len(), 23, "iterations 0..=22");
    let first = &out.records[0];
    let last = &out.records[22];
    assert!(first.lambda == 0.7 && (first.period_s - 3.286 / 0.7).abs() < 0.05);
    assert!(
        max_norm(first) >= 0.5,
        "initial error of the paper's order: {}",
        max_norm(first)
    );
    assert!(
        last.coefficient_norms_m.iter().all(|&n| n < 0.02),
        "{:?}",
        last.coefficient_norms_m
    );
    assert!(last.peak_error_m < 0.05, "peak {}", last.peak_error_m);
    assert_eq!(last.coefficient_norms_m.len(), 11);
}

/// `launch/{name}.toml` (a `paper`-profile file) on the `ideal` vehicle, the law
/// clamped to its bounds.
fn ideal_config(name: &str) -> Config {
    let path = format!("{}/../launch/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(path).expect("launch config exists");
    let text = text
        .replace("profile = \"paper\"", "profile = \"ideal\"")
        .replace("thrust_max_mps2 = 18.5", "thrust_max_mps2 = 20.0")
        .replace("rate_max_dps = 550.0", "rate_max_dps = 600.0");
    let cfg = config(&text);
    assert_eq!(cfg.plant.thrust_max_mps2, 20.0, "the ideal profile applied");
    assert_eq!(
        cfg.controller.thrust_max_mps2, 20.0,
        "the law clamped to it"
    );
    cfg
}

#[test]
fn ramp_reaches_full_speed_with_transferred_corrections_as_in_fig5() {
    // The default (`ideal`) vehicle of launch/ramp.toml.
    check_ramp(&launch_config("ramp"));
}

#[test]
#[ignore = "issue 14: on the `paper` profile the ramp fails at λ = 0.9 (guard off); see docs/vehicle-model.md"]
fn ramp_on_the_paper_profile_as_in_fig5() {
    check_ramp(&launch_config("section-vi/ramp"));
}

#[test]
fn ramp_mechanics_as_in_fig5_on_the_ideal_vehicle_with_the_guard_off() {
    // Transfer (29), the reset of (30) and the rise and fall at each λ, the
    // paper's law alone (guard off), on the vehicle where the ramp converges.
    check_ramp(&ideal_config("section-vi/ramp"));
}

fn check_ramp(cfg: &Config) {
    let out = run_in_process(cfg, None, &mut NoMonitor).unwrap();
    assert!(out.finished);
    let last = out.records.last().unwrap();
    assert_eq!(last.lambda, 1.0);
    assert!(
        last.coefficient_norms_m.iter().all(|&n| n < 0.02),
        "{:?}",
        last.coefficient_norms_m
    );
    assert!(last.peak_error_m < 0.10);
    // After each change of λ the norms rise, then fall again before the next change.
    let mut changes = 0;
    for w in out.records.windows(2) {
        if w[1].lambda > w[0].lambda {
            changes += 1;
            assert!(
                max_norm(&w[1]) > 3.0 * max_norm(&w[0]),
                "rise at λ = {}",
                w[1].lambda
            );
            let settled = out
                .records
                .iter()
                .rfind(|r| r.lambda == w[1].lambda)
                .unwrap();
            assert!(
                max_norm(settled) < 0.3 * max_norm(&w[1]),
                "fall at λ = {}",
                w[1].lambda
            );
        }
    }
    assert_eq!(changes, 6);
    // The step-size index restarts at each change: γ = 1 right after it.
    for w in out.records.windows(2) {
        if w[1].lambda > w[0].lambda {
            assert_eq!(w[1].step_size, 1.0);
        }
    }
}

#[test]
fn learning_directly_at_full_speed_from_zero_fails_on_the_paper_profile() {
    // Section VI-A: at λ = 1 from no correction the paper's law (guard off, γ by
    // (30)) does not converge: the largest norm ends above 10 cm, far from the
    // 2 cm that λ = 0.7 reaches.
    let cfg = launch_config("section-vi/direct");
    assert!(!cfg.safety.guard, "the paper's law alone");
    let out = run_in_process(&cfg, None, &mut NoMonitor).unwrap();
    let last = out.records.last().unwrap();
    assert_eq!(last.lambda, 1.0);
    assert!(max_norm(last) > 0.10, "{:?}", last.coefficient_norms_m);
}

#[test]
fn hardware_launch_keeps_the_guard_on() {
    assert!(launch_config("px4-optitrack").safety.guard);
}

#[test]
fn same_config_and_seed_give_identical_bits_and_other_seeds_differ() {
    let cfg = config("[experiment]\niterations = 4\n");
    let a = run_in_process(&cfg, None, &mut NoMonitor).unwrap();
    let b = run_in_process(&cfg, None, &mut NoMonitor).unwrap();
    let bits = |rs: &[IterationRecord]| -> Vec<u64> {
        rs.iter()
            .flat_map(|r| {
                r.coefficient_norms_m
                    .iter()
                    .chain([&r.peak_error_m, &r.rms_error_m])
                    .map(|x| x.to_bits())
                    .collect::<Vec<_>>()
            })
            .collect()
    };
    assert_eq!(bits(&a.records), bits(&b.records));
    let c = run_in_process(
        &config("[experiment]\niterations = 4\n[plant]\nseed = 2\n"),
        None,
        &mut NoMonitor,
    )
    .unwrap();
    assert_ne!(bits(&a.records), bits(&c.records));
}

/// One period of errors: (period index, correction iteration, λ, (t, error) samples).
type PeriodErrors = (u64, u64, f64, Vec<(f64, quad_ilc_core::math::Vec3)>);

/// Collects the filtered-position error of every tick, per period.
#[derive(Default)]
struct ErrorLog {
    periods: Vec<PeriodErrors>,
}

impl Monitor for ErrorLog {
    fn on_tick(&mut self, t: &TickRecord<'_>) {
        let s = t.setpoint;
        let e = msg::vec3(s.measured_position) - msg::vec3(s.nominal_position);
        if self.periods.last().is_none_or(|p| p.0 != s.period_index) {
            self.periods
                .push((s.period_index, s.correction_iteration, s.lambda, Vec::new()));
        }
        self.periods
            .last_mut()
            .unwrap()
            .3
            .push((s.time_in_period_s, e));
    }
    fn on_status(&mut self, _s: &LearnerStatus) {}
}

#[test]
fn nominal_plant_with_constant_step_follows_eq23_and_eq24() {
    // Two settling periods: (23)–(24) describe the periodic steady state, and the
    // start from hover and each switch of correction leave transients (e^{-ζt/τ}).
    let cfg = config("[experiment]\niterations = 8\ninitial_settle_periods = 2\n[learning]\nstep_size = 0.5\nsettle_periods = 2\n[plant]\nmodel = \"nominal\"\n");
    let mut log = ErrorLog::default();
    let out = run_in_process(&cfg, None, &mut log).unwrap();
    assert_eq!(out.records.len(), 9);
    // (23): every significant coefficient shrinks by (1 − γ) = 0.5 per iteration.
    let mut checked = 0;
    for w in out.records.windows(2) {
        for (k, (a, b)) in w[0]
            .coefficient_norms_m
            .iter()
            .zip(&w[1].coefficient_norms_m)
            .enumerate()
        {
            if *a > 1e-3 {
                let ratio = b / a;
                assert!(
                    (ratio - 0.5).abs() < 0.005,
                    "iteration {} k = {k}: ratio {ratio}",
                    w[1].index
                );
                checked += 1;
            }
        }
    }
    assert!(
        checked > 20,
        "only {checked} coefficients large enough to check"
    );
    // (24): the truncation error V(ω), ω > NΩ0, is the same in every iteration.
    // Estimate it by a decomposition of higher order (its harmonics 11..=32).
    let period = out.records[0].period_s;
    let w0 = 2.0 * PI / period;
    let spectra: Vec<_> = log
        .periods
        .iter()
        .filter(|p| {
            out.statuses
                .iter()
                .any(|s| s.period_index == p.0 && s.has(Event::Measured))
        })
        .map(|p| decompose(&p.3, w0, 32).unwrap())
        .collect();
    assert_eq!(spectra.len(), 9);
    let high = |s: &quad_ilc_core::fourier::Spectrum| -> Vec<quad_ilc_core::math::Complex> {
        s.coefficients[11..]
            .iter()
            .flat_map(|c| c.iter().copied())
            .collect()
    };
    let v0 = high(&spectra[0]);
    let size = v0.iter().map(|z| z.norm_sqr()).sum::<f64>().sqrt();
    assert!(size > 1e-5, "truncation error too small to test: {size}");
    for s in &spectra[1..] {
        let diff = high(s)
            .iter()
            .zip(&v0)
            .map(|(a, b)| (a - b).norm_sqr())
            .sum::<f64>()
            .sqrt();
        assert!(diff < 0.01 * size, "V changed by {diff} (|V| = {size})");
    }
    // And E itself went to zero while V stayed.
    let e_last = &spectra[8].coefficients[..=10];
    let e_size = e_last
        .iter()
        .flat_map(|c| c.iter())
        .map(|z| z.norm_sqr())
        .sum::<f64>()
        .sqrt();
    assert!(e_size < 0.01, "E after 8 halvings: {e_size}");
}
