//! The mission composed with the real pipeline stages in process: full plant,
//! simulated mocap, observer, the feedback law (5)–(9) and the learner, wired
//! as the module doc of [`super`] describes. The vehicle starts on the ground
//! (the plant has no ground model, so it is not integrated while the motors are
//! idle) and must end landed; the learning must be as good as the reference run
//! of [`crate::experiment::run_in_process`] on the same schedule.

use super::*;
use crate::config::Config;
use crate::control::PositionController;
use crate::dynamics::Plant;
use crate::experiment::{run_in_process, tick_time, NoMonitor};
use crate::learning::{spectrum_of, Learner};
use crate::maneuver::Maneuver;
use crate::math::Vec3;
use crate::mocap::MocapSim;
use crate::msg::{self, Command, Event, Header, PeriodBoundary, SetpointSample};
use crate::observer::Observer;

const STEP_BOUND_MPS2: f64 = 400.0;

struct Flown {
    rms_m: Vec<f64>,
    /// Largest commanded thrust (m/s²) and horizontal body rate (°/s) in entry,
    /// learning and exit.
    inputs: [(f64, f64); 3],
    outs: Vec<MissionOutput>,
    final_position: Vec3,
    final_speed: f64,
    ground: Vec3,
}

/// Flies the whole mission with `cfg`'s schedule; the vehicle starts at rest on
/// the ground at `ground`.
fn fly(cfg: &Config, ground: Vec3, abort_at_s: Option<f64>) -> Flown {
    let maneuver = Maneuver::design(&cfg.maneuver).unwrap();
    let rate = cfg.experiment.control_rate_hz;
    let dt = 1.0 / rate;
    let axes = cfg.controller.axes();
    let mut plant = Plant::new(cfg.plant.clone(), axes, ground, Vec3::zeros());
    let mut mocap = MocapSim::new(cfg.effective_mocap(), rate, cfg.plant.seed).unwrap();
    let mut observer = Observer::new(cfg.observer.clone(), cfg.mocap.rate_hz, false);
    let law = PositionController::new(cfg.controller.clone());
    let schedule = cfg.experiment.schedule();
    let lambda0 = schedule.levels[0].lambda;
    let mut learner = Learner::new(
        cfg.learning.clone(),
        schedule,
        maneuver.period(),
        axes,
        rate,
    )
    .with_safety(cfg.safety.clone(), maneuver.clone());
    let mut mission = Mission::new(
        MissionConfig::default(),
        &cfg.safety,
        maneuver,
        lambda0,
        None,
    )
    .unwrap();
    let mut rms_m = Vec::new();
    let mut inputs = [(0.0f64, 0.0f64); 3];
    let mut outs = Vec::new();
    for tick in 0..(3000.0 * rate) as u64 {
        let t = tick_time(tick, rate);
        let truth = plant.state_sample(tick, t);
        let est = observer.on_mocap(&mocap.on_truth(&truth));
        let operator = match abort_at_s {
            Some(a) if (t - a).abs() < 0.5 * dt => OperatorCommand::Abort,
            _ => OperatorCommand::None,
        };
        let input = MissionInput {
            learning_finished: learner.finished(),
            operator,
            ..MissionInput::from_estimate(&est)
        };
        let out = mission.step(&input);
        if let Some(b) = out.boundary {
            let verdict = learner.on_period_end(&PeriodBoundary {
                header: Header::new(b.ended_period, tick, t, f64::NAN),
                ended_period: b.ended_period,
                boundary_time_s: b.time_s,
            });
            if verdict.status.has(Event::Measured) {
                rms_m.push(verdict.status.rms_error_m);
            }
            if let Some(c) = verdict.correction {
                let update = CorrectionUpdate {
                    spectrum: spectrum_of(&c),
                    iteration: c.iteration,
                    lambda: c.lambda,
                };
                let check = mission
                    .apply_update(t, update, cfg.learning.settle_periods)
                    .unwrap();
                assert!(check.is_none_or(|c| c.feasible(&Maneuver::design(&cfg.maneuver).unwrap())));
            }
        }
        let position = msg::vec3(est.position);
        let velocity = msg::vec3(est.velocity);
        let r = *msg::quat(est.attitude).to_rotation_matrix().matrix();
        let sp = out.setpoint;
        let ctl = law.compute(&sp.position, &position, &velocity, &r);
        let cmd = Command {
            header: Header::new(tick, tick, t, est.header.capture_time_s),
            thrust_mps2: ctl.thrust,
            body_rates: msg::arr3(&ctl.body_rates),
            setpoint_position: msg::arr3(&sp.position),
            setpoint_velocity: msg::arr3(&sp.velocity),
            fallback: 0,
            reserved: 0,
        };
        if let Some(p) = mission.period_clock(t) {
            learner.on_sample(&SetpointSample {
                header: cmd.header,
                period_index: p.index,
                correction_iteration: p.correction_iteration,
                period_start_s: p.start_s,
                time_in_period_s: p.time_in_period_s,
                lambda: p.lambda,
                nominal_position: msg::arr3(&out.reference.position),
                setpoint_position: cmd.setpoint_position,
                measured_position: est.position,
                measured_valid: u32::from(out.measuring && est.measurement_age_s <= 0.05),
                reserved: 0,
                phase: out.phase.code(),
                correction_weight: out.correction_weight as f32,
            });
        }
        let slot = match out.phase {
            Phase::Entry => Some(0),
            Phase::Learning => Some(1),
            Phase::Exit => Some(2),
            _ => None,
        };
        if let Some(i) = slot {
            let w = ctl.body_rates;
            inputs[i].0 = inputs[i].0.max(ctl.thrust);
            inputs[i].1 = inputs[i].1.max(w.x.hypot(w.y).to_degrees());
        }
        observer.on_command(&cmd);
        outs.push(out);
        if out.phase == Phase::Landed {
            break;
        }
        if !out.motors_idle {
            plant.apply(&cmd);
            plant.advance(dt);
        }
    }
    let last = plant.state_sample(0, 0.0);
    Flown {
        rms_m,
        inputs,
        outs,
        final_position: msg::vec3(last.position),
        final_speed: msg::vec3(last.velocity).norm(),
        ground,
    }
}

impl Flown {
    /// The phases entered, in order.
    fn phases(&self) -> Vec<Phase> {
        self.outs
            .iter()
            .filter_map(|o| o.transition.map(|t| t.to))
            .collect()
    }
}

fn largest_step(outs: &[MissionOutput], dt: f64) -> (f64, usize) {
    let mut worst = (0.0, 0);
    for i in 1..outs.len() - 1 {
        let p = |j: usize| outs[j].setpoint.position;
        let d2 = (p(i + 1) - 2.0 * p(i) + p(i - 1)).norm() / (dt * dt);
        if d2 > worst.0 {
            worst = (d2, i);
        }
    }
    worst
}

#[test]
fn ground_to_ground_with_learning_as_good_as_the_reference_run() {
    let mut cfg = Config::default();
    if let Ok(seed) = std::env::var("MISSION_SEED") {
        cfg.plant.seed = seed.parse().unwrap();
    }
    cfg.experiment.iterations = 4;
    let reference: Vec<f64> = run_in_process(&cfg, None, &mut NoMonitor)
        .unwrap()
        .records
        .iter()
        .map(|r| r.rms_error_m)
        .collect();
    let flown = fly(&cfg, Vec3::new(1.0, -0.5, 0.0), None);
    assert_eq!(
        flown.outs.last().unwrap().outcome,
        Some(Outcome::Completed),
        "{:?}",
        flown.outs.last().unwrap()
    );
    let phases = flown.phases();
    use Phase::*;
    assert_eq!(
        phases,
        [Takeoff, Hover, Entry, Learning, Exit, Hover, Land, Landed]
    );
    // Landed: on the ground and at rest.
    assert!(
        (flown.final_position.z - flown.ground.z).abs() < 0.05,
        "{}",
        flown.final_position
    );
    assert!(flown.final_speed < 0.1, "{}", flown.final_speed);
    // The same number of iterations, each as good as the reference's. The
    // gusts the vehicle meets differ once the take-off has shifted the
    // timeline, and the reference itself varies by about a centimetre between
    // iterations at this error level (1.4, 1.9, 1.2 cm on seed 1): each
    // iteration within 10 % + 1.5 cm, the last within 10 % + 2 mm.
    assert_eq!(
        flown.rms_m.len(),
        reference.len(),
        "{:?} {reference:?}",
        flown.rms_m
    );
    for (i, (got, want)) in flown.rms_m.iter().zip(&reference).enumerate() {
        assert!(
            *got <= want * 1.1 + 0.015,
            "iteration {i}: {got} vs {want} ({:?} vs {reference:?})",
            flown.rms_m
        );
    }
    let (got, want) = (flown.rms_m.last().unwrap(), reference.last().unwrap());
    assert!(*got <= want * 1.1 + 0.002, "{got} vs {want}");
    assert!(flown.rms_m.last().unwrap() < &(0.5 * flown.rms_m[0]));
    // From the take-off on (on the ground the set point is the vehicle's own,
    // unflown position: the estimate's first value and then its noise).
    let first = flown.outs.iter().position(|o| !o.motors_idle).unwrap();
    let flying = &flown.outs[first..flown.outs.len() - 1];
    let (worst, at) = largest_step(flying, 1.0 / cfg.experiment.control_rate_hz);
    let at = at + first;
    assert!(
        worst < STEP_BOUND_MPS2,
        "{worst} at {at} ({})",
        flown.outs[at].phase
    );
    eprintln!(
        "rms {:?} reference {reference:?}; largest second difference {worst:.1} m/s² in {}",
        flown.rms_m, flown.outs[at].phase
    );
}

#[test]
fn the_readme_ramp_flies_ground_to_ground_as_well_as_the_reference() {
    // launch/ramp.toml: λ from 0.7 to 1.0 in steps of 0.05, 8 updates each; every
    // λ change is a ramp of ṡ within a settle period, checked against (3)–(4).
    let cfg: Config = toml::from_str(include_str!("../../../launch/ramp.toml")).unwrap();
    let reference: Vec<f64> = run_in_process(&cfg, None, &mut NoMonitor)
        .unwrap()
        .records
        .iter()
        .map(|r| r.rms_error_m)
        .collect();
    let flown = fly(&cfg, Vec3::new(0.0, 0.0, 0.0), None);
    let last = flown.outs.last().unwrap();
    assert_eq!(last.outcome, Some(Outcome::Completed));
    assert!((flown.final_position.z - flown.ground.z).abs() < 0.05);
    assert!(flown.final_speed < 0.1);
    assert_eq!(flown.rms_m.len(), reference.len());
    // Iteration by iteration within the noise (see the test above); the last
    // eight (λ = 1) on average as good.
    for (i, (got, want)) in flown.rms_m.iter().zip(&reference).enumerate() {
        assert!(*got <= want * 1.1 + 0.015, "iteration {i}: {got} vs {want}");
    }
    let tail = |v: &[f64]| v[v.len() - 8..].iter().sum::<f64>() / 8.0;
    let (got, want) = (tail(&flown.rms_m), tail(&reference));
    assert!(got <= want * 1.1 + 0.002, "{got} vs {want}");
    let first = flown.outs.iter().position(|o| !o.motors_idle).unwrap();
    let flying = &flown.outs[first..flown.outs.len() - 1];
    let (worst, at) = largest_step(flying, 1.0 / cfg.experiment.control_rate_hz);
    assert!(worst < STEP_BOUND_MPS2, "{worst} in {}", flying[at].phase);
    // The commanded inputs (feedback included): the entry from hover within
    // (3)–(4); the exit asks no more than learning at λ = 1 already does (the
    // learnt correction itself commands up to about 19 m/s² there, above the
    // nominal's 17.65 — as in the reference run, not the mission's doing).
    let [entry, learning, exit] = flown.inputs;
    let p = &cfg.maneuver.bounds;
    assert!(
        entry.0 <= p.thrust_max_mps2 && entry.1 <= p.rate_max_dps,
        "{entry:?}"
    );
    assert!(
        exit.0 <= learning.0.max(p.thrust_max_mps2) && exit.1 <= learning.1.max(p.rate_max_dps),
        "exit {exit:?} learning {learning:?}"
    );
    eprintln!("ramp: commanded (thrust m/s², rate °/s) entry {entry:.2?} learning {learning:.2?} exit {exit:.2?}");
    eprintln!(
        "ramp: last-8 rms {got:.4} m (reference {want:.4} m); largest second difference \
         {worst:.1} m/s² in {}; {} iterations",
        flying[at].phase,
        flown.rms_m.len()
    );
}

#[test]
fn an_abort_at_full_speed_decelerates_hovers_and_lands() {
    // launch/ramp.toml, aborted by the operator at 250 s (λ near 1, learning).
    let cfg: Config = toml::from_str(include_str!("../../../launch/ramp.toml")).unwrap();
    let flown = fly(&cfg, Vec3::new(0.0, 0.0, 0.0), Some(250.0));
    let last = flown.outs.last().unwrap();
    assert_eq!(last.outcome, Some(Outcome::Aborted(AbortReason::Operator)));
    assert_eq!(last.outcome.unwrap().to_string(), "aborted: operator abort");
    let phases = flown.phases();
    use Phase::*;
    assert_eq!(
        phases,
        [Takeoff, Hover, Entry, Learning, Abort, Land, Landed]
    );
    let abort = flown.outs.iter().position(|o| o.phase == Abort).unwrap();
    assert!(flown.outs[abort - 1].setpoint.velocity.norm() > 2.0);
    assert!((flown.final_position.z - flown.ground.z).abs() < 0.05);
    assert!(flown.final_speed < 0.1);
    let first = flown.outs.iter().position(|o| !o.motors_idle).unwrap();
    let flying = &flown.outs[first..flown.outs.len() - 1];
    let (worst, at) = largest_step(flying, 1.0 / cfg.experiment.control_rate_hz);
    assert!(worst < STEP_BOUND_MPS2, "{worst} in {}", flying[at].phase);
}
