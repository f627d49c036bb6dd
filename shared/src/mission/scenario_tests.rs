//! Every transition of the mission, flown through its public API at 200 Hz.
//!
//! The vehicle here is an ideal tracker (it is where the previous tick's set
//! point was, with its velocity): the state machine and the set point are under
//! test, not the controller. Faults (mocap loss, a lagging vehicle) are injected
//! into the estimate.

use super::*;
use crate::fourier::Spectrum;
use crate::learning::SafetyConfig;
use crate::maneuver::{FigureEightParams, Maneuver};
use crate::math::{Complex, Vec3};

const RATE_HZ: f64 = 200.0;
/// Bound of the issue on the set point's second difference over a tick / dt².
const STEP_BOUND_MPS2: f64 = 400.0;

fn eight() -> Maneuver {
    Maneuver::figure_eight(&FigureEightParams::default()).unwrap()
}

/// A correction of a plausible shape: harmonics falling off as 1/k².
fn correction(seed: f64, amplitude: f64) -> Spectrum {
    let mut s = Spectrum::zeros(10);
    for (k, c) in s.coefficients.iter_mut().enumerate().skip(1) {
        for (axis, z) in c.iter_mut().enumerate() {
            let x = seed * (1.0 + k as f64) + axis as f64;
            let a = amplitude / (k * k) as f64;
            *z = Complex::new(a * x.cos(), a * x.sin());
        }
    }
    s
}

struct Flight {
    m: Mission,
    tick: u64,
    /// Where the ideal vehicle is (the last set point) and how fast it moves.
    pos: Vec3,
    vel: Vec3,
    /// Added to the estimated position (a lagging vehicle).
    offset: Vec3,
    /// The estimate's age, s (mocap loss when above the limit).
    age_s: f64,
    tracked: bool,
    armed: bool,
    offboard: bool,
    operator: OperatorCommand,
    finished: bool,
    outs: Vec<MissionOutput>,
}

impl Flight {
    fn new(cfg: MissionConfig, lambda: f64, initial: Option<Spectrum>) -> Self {
        let m = Mission::new(cfg, &SafetyConfig::default(), eight(), lambda, initial).unwrap();
        Self {
            m,
            tick: 0,
            pos: Vec3::new(0.5, -0.4, 0.0),
            vel: Vec3::zeros(),
            offset: Vec3::zeros(),
            age_s: 0.0,
            tracked: true,
            armed: false,
            offboard: false,
            operator: OperatorCommand::None,
            finished: false,
            outs: Vec::new(),
        }
    }

    fn default() -> Self {
        Self::new(MissionConfig::default(), 0.7, None)
    }

    fn t(&self) -> f64 {
        self.tick as f64 / RATE_HZ
    }

    fn step(&mut self) -> MissionOutput {
        let input = MissionInput {
            time_s: self.t(),
            position: self.pos + self.offset,
            velocity: self.vel,
            estimate_initialised: true,
            estimate_age_s: self.age_s,
            mocap_tracked: self.tracked,
            link_healthy: true,
            armed: self.armed,
            offboard: self.offboard,
            operator: std::mem::take(&mut self.operator),
            learning_finished: self.finished,
        };
        let out = self.m.step(&input);
        if !out.motors_idle {
            self.pos = out.setpoint.position;
            self.vel = out.setpoint.velocity;
        }
        self.tick += 1;
        self.outs.push(out);
        out
    }

    /// Steps until `phase` is entered (at most `limit_s`), returning that output.
    fn until(&mut self, phase: Phase, limit_s: f64) -> MissionOutput {
        let end = self.t() + limit_s;
        while self.t() <= end {
            let out = self.step();
            if out.phase == phase {
                return out;
            }
        }
        panic!(
            "no {phase} within {limit_s} s; in {} at {:.3} s",
            self.m.phase(),
            self.t()
        );
    }

    /// Steps until the next learning period boundary.
    fn next_boundary(&mut self) -> (MissionOutput, Boundary) {
        for _ in 0..10_000 {
            let out = self.step();
            if let Some(b) = out.boundary {
                return (out, b);
            }
        }
        panic!("no boundary");
    }

    fn run_for(&mut self, seconds: f64) {
        let n = (seconds * RATE_HZ).round() as u64;
        for _ in 0..n {
            self.step();
        }
    }

    /// Transitions seen, in order.
    fn transitions(&self) -> Vec<Transition> {
        self.outs.iter().filter_map(|o| o.transition).collect()
    }

    /// Largest second difference of the set point over a tick, divided by dt²,
    /// over outputs `from..` (m/s²), with where it happened.
    fn largest_step(&self, from: usize) -> (f64, usize) {
        let dt = 1.0 / RATE_HZ;
        let p: Vec<Vec3> = self.outs[from..]
            .iter()
            .map(|o| o.setpoint.position)
            .collect();
        let mut worst = (0.0, from);
        for i in 1..p.len().saturating_sub(1) {
            let d2 = (p[i + 1] - 2.0 * p[i] + p[i - 1]).norm() / (dt * dt);
            if d2 > worst.0 {
                worst = (d2, from + i);
            }
        }
        worst
    }

    /// Flies from the ground into the learning phase.
    fn fly_to_learning(&mut self) -> MissionOutput {
        self.until(Phase::Learning, 60.0)
    }
}

fn reasons(f: &Flight) -> Vec<(Phase, Phase)> {
    f.transitions().iter().map(|t| (t.from, t.to)).collect()
}

fn assert_aborts_and_lands(f: &mut Flight, want: fn(&AbortReason) -> bool) {
    let out = f.outs.last().copied().unwrap();
    assert_eq!(out.phase, Phase::Abort);
    let reason = f.m.abort_reason().expect("abort reason");
    assert!(want(&reason), "{reason:?}");
    assert!(!out.measuring && out.period.is_none());
    let abort_at = f.outs.len() - 1;
    let landed = f.until(Phase::Landed, 120.0);
    assert_eq!(landed.outcome, Some(Outcome::Aborted(reason)));
    assert!(landed.motors_idle && landed.request_disarm);
    assert!(landed.outcome.unwrap().to_string().starts_with("aborted: "));
    // Abort → land → landed, nothing else.
    let after: Vec<_> = f
        .transitions()
        .iter()
        .filter(|t| t.time_s >= f.outs[abort_at].transition.unwrap().time_s)
        .map(|t| t.to)
        .collect();
    assert_eq!(after, [Phase::Abort, Phase::Land, Phase::Landed]);
    // The stop is a deceleration, not a step.
    let (worst, at) = f.largest_step(abort_at.saturating_sub(2));
    assert!(worst < STEP_BOUND_MPS2, "{worst} m/s² at output {at}");
    assert!(f.pos.z.abs() < 0.05, "{}", f.pos);
}

#[test]
fn the_time_limit_ends_learning_with_an_exit_and_a_landing() {
    let mut f = Flight::default();
    f.m = f.m.clone().with_time_limit(30.0, false);
    let out = f.until(Phase::Landed, 200.0);
    let limit = Outcome::TimeLimit { limit_s: 30.0 };
    assert_eq!(out.outcome, Some(limit));
    assert_eq!(limit.to_string(), "time limit: stopped after 30 s");
    let tr = f.transitions();
    let cut = tr
        .iter()
        .find(|t| t.reason == TransitionReason::TimeLimit)
        .expect("a time-limit transition");
    assert_eq!((cut.from, cut.to), (Phase::Learning, Phase::Exit));
    assert!(
        (30.0..30.0 + 1.0 / RATE_HZ + 1e-9).contains(&cut.time_s),
        "{}",
        cut.time_s
    );
    assert!(f.pos.z.abs() < 1e-9, "{}", f.pos);
    // The exit is a deceleration, as an operator's land.
    let at = f
        .outs
        .iter()
        .position(|o| o.transition == Some(*cut))
        .unwrap();
    let (worst, _) = f.largest_step(at.saturating_sub(2));
    assert!(worst < STEP_BOUND_MPS2, "{worst} m/s²");
}

#[test]
fn the_time_limit_on_the_ground_ends_the_mission_without_a_take_off() {
    let cfg = MissionConfig {
        require_operator_start: true,
        ..MissionConfig::default()
    };
    let mut f = Flight::new(cfg.clone(), 0.7, None);
    f.m = f.m.clone().with_time_limit(5.0, false);
    let out = f.until(Phase::Landed, 10.0);
    assert_eq!(out.outcome, Some(Outcome::TimeLimit { limit_s: 5.0 }));
    assert_eq!(reasons(&f), [(Phase::Preflight, Phase::Landed)]);
    // Counted from the take-off, the limit does not run while on the ground.
    let mut f = Flight::new(cfg, 0.7, None);
    f.m = f.m.clone().with_time_limit(5.0, true);
    f.run_for(20.0);
    assert_eq!(f.m.phase(), Phase::Preflight);
}

#[test]
fn a_time_limit_after_learning_finished_changes_nothing() {
    let mut f = Flight::default();
    f.fly_to_learning();
    f.finished = true;
    let t = f.t();
    f.m = f.m.clone().with_time_limit(t + 0.5, false);
    let out = f.until(Phase::Landed, 120.0);
    assert_eq!(out.outcome, Some(Outcome::Completed));
}

#[test]
fn whole_mission_visits_every_phase_in_order_and_completes() {
    let mut f = Flight::default();
    f.fly_to_learning();
    f.run_for(8.0);
    f.finished = true;
    let out = f.until(Phase::Landed, 120.0);
    assert_eq!(out.outcome, Some(Outcome::Completed));
    assert_eq!(out.outcome.unwrap().to_string(), "completed");
    use Phase::*;
    assert_eq!(
        reasons(&f),
        [
            (Preflight, Takeoff),
            (Takeoff, Hover),
            (Hover, Entry),
            (Entry, Learning),
            (Learning, Exit),
            (Exit, Hover),
            (Hover, Land),
            (Land, Landed),
        ]
    );
    let why: Vec<_> = f.transitions().iter().map(|t| t.reason).collect();
    assert_eq!(
        why,
        [
            TransitionReason::Ready,
            TransitionReason::AtStart,
            TransitionReason::Settled,
            TransitionReason::OnManeuver,
            TransitionReason::LearningFinished,
            TransitionReason::Stopped,
            TransitionReason::Settled,
            TransitionReason::Touchdown,
        ]
    );
    // Landed on the ground (below the point where the exit stopped).
    assert!(f.pos.z.abs() < 1e-9, "{}", f.pos);
    // Measuring only in learning.
    assert!(f
        .outs
        .iter()
        .all(|o| !o.measuring || o.phase == Phase::Learning));
}

#[test]
fn preflight_holds_the_ground_until_every_check_passes() {
    let cfg = MissionConfig {
        require_operator_start: true,
        require_armed_offboard: true,
        ..Default::default()
    };
    let mut f = Flight::new(cfg, 0.7, None);
    let ground = f.pos;
    let stays = |f: &mut Flight, what: &str| {
        for _ in 0..50 {
            let out = f.step();
            assert_eq!(out.phase, Phase::Preflight, "{what}");
            assert!(out.motors_idle);
            assert_eq!(out.setpoint.position, ground, "{what}");
            assert_eq!(out.setpoint.velocity, Vec3::zeros());
        }
    };
    stays(&mut f, "nothing");
    assert!(!f.outs.last().unwrap().preflight.vehicle);
    f.armed = true;
    stays(&mut f, "armed only");
    f.offboard = true;
    stays(&mut f, "no operator start");
    assert!(f.outs.last().unwrap().preflight.vehicle);
    assert!(!f.outs.last().unwrap().preflight.start);
    // A start while the mocap is stale is latched, not acted on.
    f.age_s = 1.0;
    f.operator = OperatorCommand::Start;
    stays(&mut f, "stale mocap");
    assert!(!f.outs.last().unwrap().preflight.mocap);
    f.age_s = 0.0;
    f.tracked = false;
    stays(&mut f, "untracked");
    // An abort in preflight cancels the latched start.
    f.tracked = true;
    f.operator = OperatorCommand::Abort;
    stays(&mut f, "start cancelled");
    f.operator = OperatorCommand::Start;
    let out = f.step();
    assert_eq!(out.phase, Phase::Takeoff);
    assert_eq!(out.transition.unwrap().reason, TransitionReason::Ready);
    assert!(out.preflight.all());
    assert!(!out.motors_idle);
}

#[test]
fn preflight_refuses_a_maneuver_outside_the_flight_volume() {
    let safety = SafetyConfig {
        volume_max_m: [1.0, 5.0, 5.0],
        ..Default::default()
    };
    let mut m = Mission::new(MissionConfig::default(), &safety, eight(), 0.7, None).unwrap();
    assert!(!m.maneuver_fits());
    let mut input = MissionInput {
        time_s: 0.0,
        position: Vec3::new(0.0, 0.0, 0.0),
        velocity: Vec3::zeros(),
        estimate_initialised: true,
        estimate_age_s: 0.0,
        mocap_tracked: true,
        link_healthy: true,
        armed: false,
        offboard: false,
        operator: OperatorCommand::None,
        learning_finished: false,
    };
    for i in 0..100 {
        input.time_s = i as f64 / RATE_HZ;
        let out = m.step(&input);
        assert_eq!(out.phase, Phase::Preflight);
        assert!(!out.preflight.volume);
    }
    // An unhealthy link blocks the start too.
    let mut m = Mission::new(
        MissionConfig::default(),
        &SafetyConfig::default(),
        eight(),
        0.7,
        None,
    )
    .unwrap();
    input.link_healthy = false;
    let out = m.step(&input);
    assert_eq!(out.phase, Phase::Preflight);
    assert!(!out.preflight.link && out.preflight.volume);
    input.link_healthy = true;
    assert_eq!(m.step(&input).phase, Phase::Takeoff);
}

#[test]
fn takeoff_climbs_vertically_within_its_limits_then_hovers_at_the_start() {
    let mut f = Flight::default();
    let ground = f.pos;
    f.until(Phase::Takeoff, 1.0);
    let from = f.outs.len() - 1;
    let hover = f.until(Phase::Hover, 30.0);
    assert_eq!(hover.transition.unwrap().reason, TransitionReason::AtStart);
    let start = eight().sample(0.0).position;
    assert!((hover.setpoint.position - start).norm() < 1e-9);
    let cfg = MissionConfig::default();
    let climb = &f.outs[from..];
    for o in climb {
        assert!(o.setpoint.velocity.norm() <= cfg.takeoff_speed_mps * (1.0 + 1e-9));
        assert!(o.setpoint.acceleration.norm() <= cfg.takeoff_accel_mps2 * (1.0 + 1e-6));
    }
    // Vertical until the maneuver's height: no horizontal motion below it.
    for o in climb
        .iter()
        .filter(|o| o.setpoint.position.z < start.z - 1e-9)
    {
        assert!((o.setpoint.position.xy() - ground.xy()).norm() < 1e-12);
    }
    // Continuous acceleration: the acceleration changes little per tick.
    for w in climb.windows(2) {
        let da = (w[1].setpoint.acceleration - w[0].setpoint.acceleration).norm();
        assert!(da < 0.1, "{da}");
    }
    let (worst, _) = f.largest_step(from);
    assert!(worst < STEP_BOUND_MPS2);
}

#[test]
fn hover_waits_for_the_dwell_within_its_thresholds() {
    let mut f = Flight::default();
    f.until(Phase::Hover, 30.0);
    // The vehicle is 0.2 m off (above the 0.1 m tolerance): no entry.
    f.offset = Vec3::new(0.2, 0.0, 0.0);
    for _ in 0..(5.0 * RATE_HZ) as usize {
        assert_eq!(f.step().phase, Phase::Hover);
    }
    f.offset = Vec3::new(0.05, 0.0, 0.0);
    let t_ok = f.t();
    let entry = f.until(Phase::Entry, 5.0);
    let dwell = MissionConfig::default().hover_dwell_s;
    let waited = entry.transition.unwrap().time_s - t_ok;
    assert!(
        waited >= dwell - 1e-9 && waited < dwell + 2.0 / RATE_HZ,
        "{waited}"
    );
}

#[test]
fn a_hover_that_does_not_settle_aborts_on_its_timeout() {
    let mut f = Flight::default();
    f.until(Phase::Hover, 30.0);
    f.offset = Vec3::new(0.5, 0.0, 0.0);
    f.until(Phase::Abort, 25.0);
    assert!(matches!(
        f.m.abort_reason(),
        Some(AbortReason::HoverTimeout { .. })
    ));
    f.offset = Vec3::zeros();
    assert_aborts_and_lands(&mut f, |r| matches!(r, AbortReason::HoverTimeout { .. }));
}

#[test]
fn entry_ramps_into_the_maneuver_at_a_period_boundary_within_the_input_bounds() {
    let mut f = Flight::new(MissionConfig::default(), 1.0, Some(correction(0.3, 0.2)));
    let entry = f.until(Phase::Entry, 30.0);
    let from = f.outs.len() - 1;
    assert_eq!(entry.correction_weight, 0.0);
    assert!(!entry.measuring && entry.period.is_none());
    let learning = f.fly_to_learning();
    let t0 = f.m.learning_start_s().unwrap();
    assert!(learning.transition.unwrap().time_s >= t0 - 1e-9);
    assert!(learning.transition.unwrap().time_s < t0 + 1.0 / RATE_HZ);
    let period = learning.period.unwrap();
    assert_eq!(period.index, 0);
    assert_eq!(period.start_s, t0);
    assert!(learning.measuring);
    assert_eq!(learning.correction_weight, 1.0);
    // The clock is at full speed and on a whole period.
    let c = learning.clock.unwrap();
    let t_nom = f.m.nominal_period();
    let s_at_start = c[0] - c[1] * (learning.transition.unwrap().time_s - t0);
    assert!((s_at_start / t_nom - (s_at_start / t_nom).round()).abs() < 1e-9);
    assert!((c[1] - 1.0).abs() < 1e-12 && c[2].abs() < 1e-12);
    // ṡ rises monotonically from 0 to λ, the correction fades in with it.
    let e8 = eight();
    let bounds = e8.bounds();
    let mut last = -1.0;
    for o in &f.outs[from..f.outs.len() - 1] {
        let c = o.clock.unwrap();
        assert!(c[1] >= last - 1e-12);
        last = c[1];
        assert!((o.correction_weight - c[1]).abs() < 1e-12);
        // (3)–(4) along the nominal warped reference.
        let (thrust, rate) = e8.inputs(&o.reference);
        assert!(thrust <= bounds.thrust_max_mps2 * (1.0 + 1e-6), "{thrust}");
        assert!(thrust >= bounds.thrust_min_mps2 * (1.0 - 1e-6));
        assert!(rate.to_degrees() <= bounds.rate_max_dps * (1.0 + 1e-6));
    }
    let (worst, at) = f.largest_step(from.saturating_sub(10));
    assert!(worst < STEP_BOUND_MPS2, "{worst} at {at}");
}

#[test]
fn a_too_short_entry_is_lengthened_until_feasible() {
    let cfg = MissionConfig {
        entry_duration_s: 0.3,
        ..Default::default()
    };
    let m = Mission::new(cfg, &SafetyConfig::default(), eight(), 1.0, None).unwrap();
    let check = m.entry_check();
    assert!(check.lengthened && check.duration_s > 0.3, "{check:?}");
    assert!(check.feasible(&eight()));
    // ... and refused when it may not be lengthened enough.
    let cfg = MissionConfig {
        entry_duration_s: 0.3,
        exit_duration_s: 0.3,
        abort_duration_s: 0.3,
        max_ramp_duration_s: 0.35,
        ..Default::default()
    };
    let e = Mission::new(cfg, &SafetyConfig::default(), eight(), 1.0, None).unwrap_err();
    assert!(matches!(e, MissionError::RampInfeasible { .. }), "{e}");
}

#[test]
fn learning_periods_are_whole_periods_of_the_maneuver_clock() {
    let mut f = Flight::default();
    f.fly_to_learning();
    let t_nom = f.m.nominal_period();
    let mut last = f.m.learning_start_s().unwrap();
    for k in 0..3u64 {
        let (out, b) = f.next_boundary();
        assert_eq!(b.ended_period, k);
        assert!(
            (b.time_s - last - t_nom / 0.7).abs() < 1e-9,
            "{}",
            b.time_s - last
        );
        assert!(b.time_s <= f.t() && b.time_s > f.t() - 2.0 / RATE_HZ);
        let p = out.period.unwrap();
        assert_eq!(p.index, k + 1);
        assert_eq!(p.start_s, b.time_s);
        assert_eq!(p.lambda, 0.7);
        // The time in the period is the nominal phase over λ.
        let c = out.clock.unwrap();
        let phase = c[0].rem_euclid(t_nom);
        assert!((p.time_in_period_s - phase / 0.7).abs() < 1e-9);
        last = b.time_s;
    }
}

/// Flies into learning and hands over an update at the next boundary.
fn learning_with_update(update_lambda: f64) -> (Flight, usize) {
    let mut f = Flight::default();
    f.fly_to_learning();
    let (_, b) = f.next_boundary();
    let at = f.outs.len() - 1;
    let update = CorrectionUpdate {
        spectrum: correction(1.1, 0.3),
        iteration: 1,
        lambda: update_lambda,
    };
    let check = f.m.apply_update(f.t() - 1.0 / RATE_HZ, update, 1).unwrap();
    assert_eq!(check.is_some(), update_lambda != 0.7);
    if let Some(c) = check {
        assert!(c.feasible(&eight()), "{c:?}");
    }
    assert_eq!(b.ended_period, 0);
    (f, at)
}

#[test]
fn a_correction_update_is_blended_over_the_settle_period_without_a_step() {
    let (mut f, at) = learning_with_update(0.7);
    // Not measured while blending (the first settle_blend_fraction of the
    // settle period), then the closed loop settles until the next boundary.
    let (mut blending, mut settling) = (0, 0);
    loop {
        let out = f.step();
        if out.boundary.is_some() {
            assert!(out.measuring);
            assert_eq!(out.period.unwrap().correction_iteration, 1);
            break;
        }
        if out.measuring {
            settling += 1;
        } else {
            assert_eq!(settling, 0, "blending again after it ended");
            blending += 1;
        }
    }
    let window = f.m.nominal_period() / 0.7;
    let fraction = MissionConfig::default().settle_blend_fraction;
    assert!(((blending + settling) as f64 / RATE_HZ - window).abs() < 2.0 / RATE_HZ);
    assert!((blending as f64 / RATE_HZ - fraction * window).abs() < 2.0 / RATE_HZ);
    // The new correction is fully in force at the boundary.
    assert!(f.m.corrections().settled(f.t()));
    let (worst, i) = f.largest_step(at - 2);
    assert!(worst < STEP_BOUND_MPS2, "{worst} at {i}");
}

#[test]
fn a_speed_change_ramps_the_clock_in_the_settle_period_and_lands_on_a_boundary() {
    let (mut f, at) = learning_with_update(0.75);
    let (out, b) = f.next_boundary();
    let c = out.clock.unwrap();
    // At the boundary: s on a whole period, ṡ at the new λ, s̈ = 0.
    let t_nom = f.m.nominal_period();
    let s_b = c[0] - c[1] * (f.t() - 1.0 / RATE_HZ - b.time_s);
    assert!((s_b / t_nom - (s_b / t_nom).round()).abs() < 1e-9, "{s_b}");
    assert!((c[1] - 0.75).abs() < 1e-12 && c[2].abs() < 1e-12);
    assert!(out.measuring);
    assert_eq!(out.period.unwrap().lambda, 0.75);
    assert_eq!(f.m.lambda(), 0.75);
    // The next period lasts T/λ2.
    let (_, b2) = f.next_boundary();
    assert!((b2.time_s - b.time_s - t_nom / 0.75).abs() < 1e-9);
    let (worst, i) = f.largest_step(at - 2);
    assert!(worst < STEP_BOUND_MPS2, "{worst} at {i}");
}

#[test]
fn an_update_is_refused_in_entry_and_replaces_the_correction_before_it() {
    let mut f = Flight::default();
    f.until(Phase::Hover, 30.0);
    let u = CorrectionUpdate {
        spectrum: correction(0.5, 0.2),
        iteration: 4,
        lambda: 0.8,
    };
    assert_eq!(f.m.apply_update(f.t(), u.clone(), 1).unwrap(), None);
    assert_eq!(f.m.lambda(), 0.8);
    assert_eq!(f.m.correction_iteration(), 4);
    f.until(Phase::Entry, 10.0);
    assert!(matches!(
        f.m.apply_update(f.t(), u, 1),
        Err(MissionError::WrongPhase(_))
    ));
    let out = f.fly_to_learning();
    assert_eq!(out.period.unwrap().correction_iteration, 4);
    assert!((out.clock.unwrap()[1] - 0.8).abs() < 1e-12);
}

#[test]
fn set_point_is_smooth_through_takeoff_entry_a_switch_a_speed_change_and_exit() {
    // The criterion: largest second difference over a tick / dt² below
    // 400 m/s² at 200 Hz, over the whole mission.
    let mut f = Flight::new(MissionConfig::default(), 0.7, Some(correction(0.2, 0.3)));
    f.fly_to_learning();
    let t_nom = f.m.nominal_period();
    f.next_boundary();
    let u = CorrectionUpdate {
        spectrum: correction(0.9, 0.3),
        iteration: 1,
        lambda: 0.7,
    };
    f.m.apply_update(f.t() - 1.0 / RATE_HZ, u, 1).unwrap();
    f.next_boundary();
    f.next_boundary();
    let u = CorrectionUpdate {
        spectrum: correction(1.7, 0.3),
        iteration: 2,
        lambda: 1.0,
    };
    let check = f.m.apply_update(f.t() - 1.0 / RATE_HZ, u, 1).unwrap();
    assert!(check.unwrap().feasible(&eight()));
    f.next_boundary();
    f.run_for(t_nom);
    f.finished = true;
    f.until(Phase::Landed, 120.0);
    let (worst, i) = f.largest_step(0);
    assert!(
        worst < STEP_BOUND_MPS2,
        "{worst} m/s² at {i} in {}",
        f.outs[i].phase
    );
    // Exit: ṡ falls to 0, the correction fades out, (3)–(4) hold along it.
    let e8 = eight();
    let p = e8.bounds();
    let exits: Vec<_> = f.outs.iter().filter(|o| o.phase == Phase::Exit).collect();
    assert!(!exits.is_empty());
    for o in &exits {
        let (thrust, rate) = e8.inputs(&o.reference);
        assert!(thrust <= p.thrust_max_mps2 * (1.0 + 1e-6));
        assert!(rate.to_degrees() <= p.rate_max_dps * (1.0 + 1e-6));
    }
    let last = exits.last().unwrap();
    assert!(last.clock.unwrap()[1] < 0.05 && last.correction_weight < 0.05);
}

#[test]
fn operator_land_leaves_each_phase_the_gentle_way() {
    // From learning: exit, hover, land.
    let mut f = Flight::default();
    f.fly_to_learning();
    f.run_for(1.0);
    f.operator = OperatorCommand::Land;
    let out = f.step();
    assert_eq!(out.phase, Phase::Exit);
    assert_eq!(
        out.transition.unwrap().reason,
        TransitionReason::OperatorLand
    );
    assert_eq!(
        f.until(Phase::Landed, 60.0).outcome,
        Some(Outcome::Completed)
    );
    // From the entry: exit at once.
    let mut f = Flight::default();
    f.until(Phase::Entry, 30.0);
    f.run_for(0.5);
    f.operator = OperatorCommand::Land;
    assert_eq!(f.step().phase, Phase::Exit);
    f.until(Phase::Landed, 60.0);
    // From the hover before the entry: land.
    let mut f = Flight::default();
    f.until(Phase::Hover, 30.0);
    f.operator = OperatorCommand::Land;
    let out = f.step();
    assert_eq!(out.phase, Phase::Land);
    assert_eq!(
        out.transition.unwrap().reason,
        TransitionReason::OperatorLand
    );
    f.until(Phase::Landed, 60.0);
    // From the take-off: climb to the top, then land without entering.
    let mut f = Flight::default();
    f.until(Phase::Takeoff, 1.0);
    f.run_for(0.5);
    f.operator = OperatorCommand::Land;
    f.until(Phase::Land, 30.0);
    f.until(Phase::Landed, 60.0);
    assert!(!f.outs.iter().any(|o| o.phase == Phase::Entry));
    use Phase::*;
    assert_eq!(
        reasons(&f),
        [(Preflight, Takeoff), (Takeoff, Land), (Land, Landed)]
    );
    assert!(f.largest_step(0).0 < STEP_BOUND_MPS2);
}

#[test]
fn touchdown_needs_height_and_vertical_speed_for_the_dwell() {
    let mut f = Flight::default();
    f.until(Phase::Hover, 30.0);
    f.operator = OperatorCommand::Land;
    f.until(Phase::Land, 1.0);
    // The vehicle hangs 0.1 m above the ground (above the 0.05 m threshold).
    f.offset = Vec3::new(0.0, 0.0, 0.1);
    f.run_for(20.0);
    assert_eq!(f.m.phase(), Phase::Land);
    f.offset = Vec3::zeros();
    let t_down = f.t();
    let out = f.until(Phase::Landed, 2.0);
    let dwell = MissionConfig::default().touchdown_dwell_s;
    assert!(out.transition.unwrap().time_s - t_down >= dwell - 1e-9);
    assert_eq!(out.transition.unwrap().reason, TransitionReason::Touchdown);
    // Landed stays landed.
    f.run_for(1.0);
    assert_eq!(f.m.phase(), Phase::Landed);
}

#[test]
fn operator_abort_during_takeoff() {
    let mut f = Flight::default();
    f.until(Phase::Takeoff, 1.0);
    f.run_for(1.0);
    f.operator = OperatorCommand::Abort;
    f.step();
    assert_aborts_and_lands(&mut f, |r| *r == AbortReason::Operator);
}

#[test]
fn mocap_loss_during_takeoff_aborts_and_lands_once_it_returns() {
    let mut f = Flight::default();
    f.until(Phase::Takeoff, 1.0);
    f.run_for(1.0);
    let climbing = f.outs.last().unwrap().setpoint.velocity.z;
    assert!(climbing > 0.3, "{climbing}");
    f.age_s = 0.5;
    f.tracked = false;
    let out = f.step();
    assert_eq!(out.phase, Phase::Abort);
    // The climb is stopped within the take-off acceleration, not at once.
    let n = f.outs.len();
    f.run_for(3.0);
    let a = MissionConfig::default().takeoff_accel_mps2;
    for o in &f.outs[n - 1..] {
        assert!(o.setpoint.acceleration.norm() <= a * (1.0 + 1e-6));
    }
    // Without mocap the set point still stops, holds and descends, but no
    // touchdown can be detected.
    assert_eq!(f.m.phase(), Phase::Land);
    f.run_for(10.0);
    assert_eq!(f.m.phase(), Phase::Land);
    f.age_s = 0.0;
    f.tracked = true;
    let landed = f.until(Phase::Landed, 30.0);
    let reason = f.m.abort_reason().unwrap();
    assert!(matches!(reason, AbortReason::EstimateStale { .. }));
    assert_eq!(landed.outcome, Some(Outcome::Aborted(reason)));
    assert!(landed
        .outcome
        .unwrap()
        .to_string()
        .starts_with("aborted: estimate stale"));
    use Phase::*;
    assert_eq!(
        reasons(&f),
        [
            (Preflight, Takeoff),
            (Takeoff, Abort),
            (Abort, Land),
            (Land, Landed)
        ]
    );
    assert!(f.largest_step(0).0 < STEP_BOUND_MPS2);
}

#[test]
fn the_step_criterion_sees_an_unblended_switch() {
    // A correction switched within one tick (as today) breaks the bound: the
    // criterion used above detects what it is meant to.
    let mut f = Flight::default();
    f.fly_to_learning();
    f.next_boundary();
    let from = f.outs.len() - 3;
    f.m.set_correction(correction(1.1, 0.3), f.t() - 1.0 / RATE_HZ, 0.0);
    f.run_for(1.0);
    assert!(f.largest_step(from).0 > STEP_BOUND_MPS2);
}

#[test]
fn operator_abort_during_hover() {
    let mut f = Flight::default();
    f.until(Phase::Hover, 30.0);
    f.operator = OperatorCommand::Abort;
    f.step();
    assert_aborts_and_lands(&mut f, |r| *r == AbortReason::Operator);
}

#[test]
fn operator_abort_during_entry() {
    let mut f = Flight::new(MissionConfig::default(), 1.0, Some(correction(0.3, 0.2)));
    f.until(Phase::Entry, 30.0);
    f.run_for(1.0);
    f.operator = OperatorCommand::Abort;
    f.step();
    assert_aborts_and_lands(&mut f, |r| *r == AbortReason::Operator);
}

#[test]
fn operator_abort_in_the_first_settle_period_of_learning() {
    let mut f = Flight::default();
    f.fly_to_learning();
    f.run_for(1.0);
    f.operator = OperatorCommand::Abort;
    f.step();
    assert_aborts_and_lands(&mut f, |r| *r == AbortReason::Operator);
}

#[test]
fn operator_abort_while_measuring() {
    let mut f = Flight::default();
    f.fly_to_learning();
    f.next_boundary();
    f.run_for(1.0);
    assert!(f.outs.last().unwrap().measuring);
    f.operator = OperatorCommand::Abort;
    f.step();
    assert_aborts_and_lands(&mut f, |r| *r == AbortReason::Operator);
}

#[test]
fn operator_abort_while_blending_a_correction() {
    let (mut f, _) = learning_with_update(0.7);
    f.run_for(1.0);
    assert!(!f.m.corrections().settled(f.t()));
    f.operator = OperatorCommand::Abort;
    f.step();
    assert_aborts_and_lands(&mut f, |r| *r == AbortReason::Operator);
}

#[test]
fn operator_abort_during_a_speed_change() {
    let (mut f, _) = learning_with_update(0.8);
    f.run_for(1.5);
    let c = f.outs.last().unwrap().clock.unwrap();
    assert!(c[1] > 0.7 && c[1] < 0.8, "{c:?}");
    f.operator = OperatorCommand::Abort;
    f.step();
    assert_aborts_and_lands(&mut f, |r| *r == AbortReason::Operator);
}

#[test]
fn stale_estimate_while_learning_aborts() {
    let mut f = Flight::default();
    f.fly_to_learning();
    f.run_for(2.0);
    f.age_s = 0.25;
    assert_eq!(f.step().phase, Phase::Learning, "within the limit");
    f.age_s = 0.35;
    f.step();
    let reason = f.m.abort_reason().unwrap();
    assert!(matches!(reason, AbortReason::EstimateStale { .. }));
    f.age_s = 0.0;
    assert_aborts_and_lands(&mut f, |r| matches!(r, AbortReason::EstimateStale { .. }));
}

#[test]
fn tracking_error_above_the_safety_bound_aborts() {
    let mut f = Flight::default();
    f.fly_to_learning();
    f.run_for(1.0);
    f.offset = Vec3::new(0.0, 2.5, 0.0);
    assert_eq!(f.step().phase, Phase::Learning);
    f.offset = Vec3::new(0.0, 3.5, 0.0);
    f.step();
    f.offset = Vec3::zeros();
    assert_aborts_and_lands(&mut f, |r| matches!(r, AbortReason::TrackingError { .. }));
}

#[test]
fn a_set_point_leaving_the_flight_volume_aborts() {
    let mut f = Flight::default();
    f.fly_to_learning();
    f.next_boundary();
    // A correction that would lower the whole maneuver by 1.5 m, below the
    // volume's floor at 0.2 m: blended in, it crosses the floor and aborts.
    let mut low = Spectrum::zeros(10);
    low.coefficients[0][2] = Complex::new(-1.5, 0.0);
    let u = CorrectionUpdate {
        spectrum: low,
        iteration: 1,
        lambda: 0.7,
    };
    f.m.apply_update(f.t() - 1.0 / RATE_HZ, u, 1).unwrap();
    f.until(Phase::Abort, 10.0);
    let reason = f.m.abort_reason().unwrap();
    assert!(
        matches!(reason, AbortReason::OutsideVolume { axis: 2, value_m } if value_m < 0.2),
        "{reason:?}"
    );
    assert!(reason.to_string().contains("flight volume"));
    assert_aborts_and_lands(&mut f, |r| matches!(r, AbortReason::OutsideVolume { .. }));
}

#[test]
fn operator_abort_during_exit() {
    let mut f = Flight::default();
    f.fly_to_learning();
    f.finished = true;
    f.until(Phase::Exit, 1.0);
    f.run_for(0.7);
    f.operator = OperatorCommand::Abort;
    f.step();
    assert_aborts_and_lands(&mut f, |r| *r == AbortReason::Operator);
}

#[test]
fn operator_abort_during_the_hover_after_exit() {
    let mut f = Flight::default();
    f.fly_to_learning();
    f.finished = true;
    f.until(Phase::Exit, 1.0);
    f.until(Phase::Hover, 30.0);
    f.operator = OperatorCommand::Abort;
    f.step();
    assert_aborts_and_lands(&mut f, |r| *r == AbortReason::Operator);
}

#[test]
fn operator_abort_during_landing_stops_the_descent_then_lands() {
    let mut f = Flight::default();
    f.until(Phase::Hover, 30.0);
    f.operator = OperatorCommand::Land;
    f.until(Phase::Land, 1.0);
    f.run_for(1.0);
    f.operator = OperatorCommand::Abort;
    f.step();
    assert_aborts_and_lands(&mut f, |r| *r == AbortReason::Operator);
}

#[test]
fn no_abort_on_the_ground() {
    let mut f = Flight::default();
    f.age_s = 5.0;
    f.operator = OperatorCommand::Abort;
    f.run_for(1.0);
    assert_eq!(f.m.phase(), Phase::Preflight);
    assert!(f.m.abort_reason().is_none());
    f.age_s = 0.0;
    f.fly_to_learning();
    f.finished = true;
    f.until(Phase::Landed, 120.0);
    f.operator = OperatorCommand::Abort;
    f.step();
    assert_eq!(f.m.phase(), Phase::Landed);
    assert_eq!(f.m.outcome(), Some(Outcome::Completed));
}

#[test]
fn phase_names_and_codes_round_trip() {
    for p in Phase::ALL {
        assert_eq!(Phase::from_code(p.code()), Some(p));
        assert_eq!(p.to_string(), p.name());
    }
    assert_eq!(Phase::from_code(99), None);
    let names: Vec<_> = Phase::ALL.iter().map(|p| p.name()).collect();
    assert_eq!(
        names,
        [
            "preflight",
            "takeoff",
            "hover",
            "entry",
            "learning",
            "exit",
            "land",
            "landed",
            "abort"
        ]
    );
}

#[test]
fn the_mission_is_deterministic_to_the_bit() {
    let run = || {
        let mut f = Flight::new(MissionConfig::default(), 0.7, Some(correction(0.2, 0.3)));
        f.fly_to_learning();
        f.next_boundary();
        let u = CorrectionUpdate {
            spectrum: correction(0.9, 0.3),
            iteration: 1,
            lambda: 0.75,
        };
        f.m.apply_update(f.t() - 1.0 / RATE_HZ, u, 1).unwrap();
        f.run_for(6.0);
        f.finished = true;
        f.until(Phase::Landed, 120.0);
        f.outs
            .iter()
            .flat_map(|o| {
                let p = o.setpoint.position;
                [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()]
            })
            .collect::<Vec<u64>>()
    };
    assert_eq!(run(), run());
}

#[test]
fn a_late_update_blends_over_what_is_left_of_the_window_and_a_too_late_one_is_refused() {
    // In real time the learner's verdict may arrive some ticks after the boundary.
    let mut f = Flight::default();
    f.fly_to_learning();
    f.next_boundary();
    f.run_for(0.1);
    let from = f.outs.len() - 3;
    let u = CorrectionUpdate {
        spectrum: correction(1.1, 0.3),
        iteration: 1,
        lambda: 0.75,
    };
    f.m.apply_update(f.t() - 1.0 / RATE_HZ, u.clone(), 1)
        .unwrap();
    let (out, _) = f.next_boundary();
    assert!(out.measuring && (out.clock.unwrap()[1] - 0.75).abs() < 1e-12);
    assert!(f.largest_step(from).0 < STEP_BOUND_MPS2);
    // Past the end of the settle window there is nothing left to blend over.
    let late = f.m.apply_update(f.t() + 100.0, u, 1);
    assert!(matches!(late, Err(MissionError::WrongPhase(_))), "{late:?}");
}

#[test]
fn input_from_an_estimate() {
    let mut est = crate::msg::StateEstimate::default();
    est.header.time_s = 2.5;
    est.position = [1.0, 2.0, 3.0];
    est.velocity = [0.1, 0.2, 0.3];
    est.initialised = 1;
    est.stale = 1;
    est.measurement_age_s = 0.4;
    let i = MissionInput::from_estimate(&est);
    assert_eq!(i.time_s, 2.5);
    assert_eq!(i.position, Vec3::new(1.0, 2.0, 3.0));
    assert_eq!(i.velocity, Vec3::new(0.1, 0.2, 0.3));
    assert!(i.estimate_initialised && !i.mocap_tracked);
    assert_eq!(i.estimate_age_s, 0.4);
    assert!(i.link_healthy && !i.armed && !i.offboard && !i.learning_finished);
    assert_eq!(i.operator, OperatorCommand::None);
}
