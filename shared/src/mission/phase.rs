//! The mission's state machine (see the module doc of [`super`]).

use super::blend::{add, scale, CorrectionBlend, VecJet};
use super::profile::{Jet, RateRamp, SmoothMove};
use super::warp::{design_ramp, warped_sample, RampCheck, Warp};
use super::{MissionConfig, MissionError};
use crate::fourier::Spectrum;
use crate::learning::SafetyConfig;
use crate::maneuver::{Maneuver, TrajectorySample};
use crate::math::Vec3;
use crate::msg::{self, StateEstimate};
use std::fmt;

/// Samples per period when checking that the maneuver fits the flight volume.
const VOLUME_SAMPLES: usize = 1024;

/// A flight phase.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Phase {
    /// On the ground, waiting for the start conditions.
    Preflight,
    /// Climbing to the start point.
    Takeoff,
    /// Holding a point until settled.
    Hover,
    /// Ramping into the maneuver.
    Entry,
    /// Flying the maneuver; the learner measures.
    Learning,
    /// Ramping out of the maneuver.
    Exit,
    /// Descending to the ground.
    Land,
    /// On the ground, motors idle.
    Landed,
    /// Stopping after an abort, then holding.
    Abort,
}

impl Phase {
    /// Every phase, in the order of the numeric codes.
    pub const ALL: [Phase; 9] = [
        Phase::Preflight,
        Phase::Takeoff,
        Phase::Hover,
        Phase::Entry,
        Phase::Learning,
        Phase::Exit,
        Phase::Land,
        Phase::Landed,
        Phase::Abort,
    ];

    /// The name used in summaries and records ("preflight", "takeoff", …).
    pub fn name(self) -> &'static str {
        match self {
            Phase::Preflight => "preflight",
            Phase::Takeoff => "takeoff",
            Phase::Hover => "hover",
            Phase::Entry => "entry",
            Phase::Learning => "learning",
            Phase::Exit => "exit",
            Phase::Land => "land",
            Phase::Landed => "landed",
            Phase::Abort => "abort",
        }
    }

    /// A numeric code for message fields (the index in [`Phase::ALL`]).
    pub fn code(self) -> u32 {
        Phase::ALL.iter().position(|p| *p == self).unwrap_or(0) as u32
    }

    /// The phase of a numeric code.
    pub fn from_code(code: u32) -> Option<Phase> {
        Phase::ALL.get(code as usize).copied()
    }

    /// True in every phase in which the vehicle may be off the ground.
    pub fn airborne(self) -> bool {
        !matches!(self, Phase::Preflight | Phase::Landed)
    }
}

impl fmt::Display for Phase {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Why the mission aborted.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum AbortReason {
    /// The operator said abort.
    Operator,
    /// The tracking error exceeded [`MissionConfig::abort_error_m`].
    TrackingError {
        /// Error, m.
        error_m: f64,
        /// Bound, m.
        limit_m: f64,
    },
    /// The set point left the flight volume.
    OutsideVolume {
        /// Axis (0 x, 1 y, 2 z).
        axis: usize,
        /// Set point coordinate, m.
        value_m: f64,
    },
    /// The estimate had no mocap frame for longer than its limit (or none yet).
    EstimateStale {
        /// Age of the estimate's last frame, s.
        age_s: f64,
        /// Limit, s.
        limit_s: f64,
    },
    /// The hover did not settle in time.
    HoverTimeout {
        /// The timeout, s.
        after_s: f64,
    },
}

impl fmt::Display for AbortReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            AbortReason::Operator => f.write_str("operator abort"),
            AbortReason::TrackingError { error_m, limit_m } => write!(
                f,
                "tracking error {error_m:.2} m above the safety bound {limit_m} m"
            ),
            AbortReason::OutsideVolume { axis, value_m } => write!(
                f,
                "set point left the flight volume ({} = {value_m:.2} m)",
                ["x", "y", "z"][axis.min(2)]
            ),
            AbortReason::EstimateStale { age_s, limit_s } => {
                write!(f, "estimate stale for {age_s:.2} s (limit {limit_s} s)")
            }
            AbortReason::HoverTimeout { after_s } => {
                write!(f, "hover did not settle within {after_s} s")
            }
        }
    }
}

/// How the mission ended.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Outcome {
    /// Landed after the whole mission.
    Completed,
    /// Landed after an abort.
    Aborted(AbortReason),
    /// Landed (or stayed on the ground) because the run's time limit came
    /// before the end of the schedule.
    TimeLimit {
        /// The limit, s of experiment time.
        limit_s: f64,
    },
}

impl fmt::Display for Outcome {
    /// `"completed"` or `"aborted: <reason>"`, as in `summary.json`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Outcome::Completed => f.write_str("completed"),
            Outcome::Aborted(r) => write!(f, "aborted: {r}"),
            Outcome::TimeLimit { limit_s } => {
                write!(f, "time limit: stopped after {limit_s} s")
            }
        }
    }
}

/// The operator's command at one tick.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum OperatorCommand {
    /// Nothing.
    #[default]
    None,
    /// Start the mission (latched until the take-off).
    Start,
    /// Abort: stop, hold, land.
    Abort,
    /// Finish: leave the maneuver (exit), or land from a hover.
    Land,
}

/// What the mission sees at one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MissionInput {
    /// Time of the tick, s.
    pub time_s: f64,
    /// Estimated position, world frame, m.
    pub position: Vec3,
    /// Estimated velocity, world frame, m/s.
    pub velocity: Vec3,
    /// The estimate has incorporated at least one measurement.
    pub estimate_initialised: bool,
    /// Time since the estimate's last mocap frame, s.
    pub estimate_age_s: f64,
    /// The mocap system tracks the rigid body.
    pub mocap_tracked: bool,
    /// The vehicle link is healthy (always true in simulation).
    pub link_healthy: bool,
    /// The vehicle reports itself armed (hardware).
    pub armed: bool,
    /// The vehicle reports OFFBOARD (hardware).
    pub offboard: bool,
    /// The operator's command this tick.
    pub operator: OperatorCommand,
    /// The learner's schedule is complete.
    pub learning_finished: bool,
}

impl MissionInput {
    /// The input for an estimate, with the link healthy, the vehicle neither
    /// armed nor in OFFBOARD, no operator command and learning unfinished. The
    /// mocap counts as tracked when the estimate is not stale.
    pub fn from_estimate(est: &StateEstimate) -> Self {
        Self {
            time_s: est.header.time_s,
            position: msg::vec3(est.position),
            velocity: msg::vec3(est.velocity),
            estimate_initialised: est.initialised == 1,
            estimate_age_s: est.measurement_age_s,
            mocap_tracked: est.stale == 0,
            link_healthy: true,
            armed: false,
            offboard: false,
            operator: OperatorCommand::None,
            learning_finished: false,
        }
    }
}

/// The preflight conditions, each true when met.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PreflightChecks {
    /// Mocap tracked and its last frame fresh.
    pub mocap: bool,
    /// Estimate initialised and finite.
    pub estimate: bool,
    /// The maneuver (with its correction) and the take-off column fit the volume.
    pub volume: bool,
    /// Vehicle link healthy.
    pub link: bool,
    /// Armed and OFFBOARD (or not required).
    pub vehicle: bool,
    /// The operator said start (or not required).
    pub start: bool,
}

impl PreflightChecks {
    /// True when every condition is met.
    pub fn all(&self) -> bool {
        self.mocap && self.estimate && self.volume && self.link && self.vehicle && self.start
    }

    /// What is still missing, in words (empty when all are met).
    pub fn missing(&self) -> Vec<&'static str> {
        [
            (self.mocap, "mocap tracked and fresh"),
            (self.estimate, "state estimate"),
            (
                self.volume,
                "maneuver and take-off point inside the flight volume (safety.volume_*_m)",
            ),
            (self.link, "vehicle link"),
            (self.vehicle, "vehicle armed and in OFFBOARD"),
            (self.start, "operator start"),
        ]
        .into_iter()
        .filter(|(met, _)| !met)
        .map(|(_, what)| what)
        .collect()
    }
}

/// Why a phase ended.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TransitionReason {
    /// Preflight conditions met.
    Ready,
    /// Take-off reached the start point.
    AtStart,
    /// The hover settled for its dwell time.
    Settled,
    /// Entry reached the first period boundary at full speed.
    OnManeuver,
    /// The learner's schedule is complete.
    LearningFinished,
    /// The operator said land.
    OperatorLand,
    /// The exit ramp came to rest.
    Stopped,
    /// Touchdown detected.
    Touchdown,
    /// An abort.
    Abort(AbortReason),
    /// The hold after an abort is over.
    HoldDone,
    /// The run's time limit ([`Mission::with_time_limit`]) was reached.
    TimeLimit,
}

impl fmt::Display for TransitionReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TransitionReason::Ready => f.write_str("preflight checks passed"),
            TransitionReason::AtStart => f.write_str("at the start point"),
            TransitionReason::Settled => f.write_str("hover settled"),
            TransitionReason::OnManeuver => f.write_str("on the maneuver"),
            TransitionReason::LearningFinished => f.write_str("learning finished"),
            TransitionReason::OperatorLand => f.write_str("operator land"),
            TransitionReason::Stopped => f.write_str("stopped"),
            TransitionReason::Touchdown => f.write_str("touchdown"),
            TransitionReason::Abort(r) => write!(f, "abort: {r}"),
            TransitionReason::HoldDone => f.write_str("hold done"),
            TransitionReason::TimeLimit => f.write_str("time limit"),
        }
    }
}

/// A change of phase.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transition {
    /// Tick at which it happened, s.
    pub time_s: f64,
    /// Phase left.
    pub from: Phase,
    /// Phase entered.
    pub to: Phase,
    /// Why.
    pub reason: TransitionReason,
}

/// A learnt correction handed over by the learner (a `msg::Correction` decoded
/// with `learning::spectrum_of`).
#[derive(Clone, Debug, PartialEq)]
pub struct CorrectionUpdate {
    /// The series P̄ (12), at speed `lambda` (coefficients of `kλΩ0`).
    pub spectrum: Spectrum,
    /// Iteration the correction belongs to (reported back in [`PeriodClock`]).
    pub iteration: u64,
    /// Speed factor λ the correction is for; a change of λ ramps `ṡ` to it.
    pub lambda: f64,
}

/// The learning period in progress: what the controller reports to the learner
/// in its `SetpointSample`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PeriodClock {
    /// Index of the period; 0 is the first full period after the entry.
    pub index: u64,
    /// Time at which it began (the maneuver clock `s` crossed a multiple of `T`), s.
    pub start_s: f64,
    /// Time since its start, s (`(s − kT)/λ` while `ṡ = λ`).
    pub time_in_period_s: f64,
    /// λ of the schedule level being flown (the target of a speed ramp).
    pub lambda: f64,
    /// Iteration of the correction being blended in or in force.
    pub correction_iteration: u64,
}

/// A learning period boundary crossed at this tick (the learner's
/// `PeriodBoundary`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Boundary {
    /// The period that ended.
    pub ended_period: u64,
    /// Exact time at which `s` reached the boundary, s (at or before the tick).
    pub time_s: f64,
}

/// What the mission asks for at one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MissionOutput {
    /// Phase after this tick's transition (if any).
    pub phase: Phase,
    /// The transition of this tick.
    pub transition: Option<Transition>,
    /// The set point to fly: reference plus the weighted, blended correction
    /// (m, m/s, m/s², m/s³). While [`MissionOutput::motors_idle`] it is the
    /// vehicle's estimated position (not flown): it is smooth from the take-off on.
    pub setpoint: TrajectorySample,
    /// The nominal reference without correction; the tracking error is measured
    /// against it.
    pub reference: TrajectorySample,
    /// Maneuver clock `[s, ṡ, s̈, s⃛, s⁗]` while on the maneuver (entry,
    /// learning, exit, and an abort stop from them); `s` is in nominal maneuver
    /// seconds, a multiple of the period at each learning period boundary.
    pub clock: Option<Jet>,
    /// Weight of the correction in the set point, 0–1 (fades with entry and exit).
    pub correction_weight: f64,
    /// The learning period in progress (learning phase only), as of this step:
    /// after an [`Mission::apply_update`] at the same tick, take
    /// [`Mission::period_clock`] for the tick's record instead.
    pub period: Option<PeriodClock>,
    /// The period boundary this tick crossed (learning phase only): conclude the
    /// ended period in the learner, then hand its correction, if any, to
    /// [`Mission::apply_update`] at the same tick.
    pub boundary: Option<Boundary>,
    /// True in the learning phase once the latest correction blend and speed
    /// ramp are complete: the samples may be measured. (The learner's settle
    /// periods cover the blends; samples outside should be marked invalid.)
    pub measuring: bool,
    /// True on the ground before take-off and after touchdown: no thrust (sim)
    /// / idle.
    pub motors_idle: bool,
    /// True once landed: ask the vehicle to disarm.
    pub request_disarm: bool,
    /// The preflight conditions at this tick.
    pub preflight: PreflightChecks,
    /// Set once landed.
    pub outcome: Option<Outcome>,
}

/// One straight segment of a path: `origin + dir x(τ)`.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Segment {
    Move {
        origin: Vec3,
        dir: Vec3,
        motion: SmoothMove,
    },
    Stop {
        origin: Vec3,
        dir: Vec3,
        ramp: RateRamp,
    },
}

impl Segment {
    fn between(from: Vec3, to: Vec3, speed: f64, accel: f64) -> Self {
        let d = to - from;
        let n = d.norm();
        let dir = if n > 0.0 { d / n } else { Vec3::z() };
        Segment::Move {
            origin: from,
            dir,
            motion: SmoothMove::new(n, speed, accel),
        }
    }

    fn duration(&self) -> f64 {
        match self {
            Segment::Move { motion, .. } => motion.duration(),
            Segment::Stop { ramp, .. } => ramp.end(),
        }
    }

    fn jet(&self, tau: f64) -> (Vec3, Vec3, Jet) {
        match self {
            Segment::Move {
                origin,
                dir,
                motion,
            } => (*origin, *dir, motion.eval(tau)),
            Segment::Stop { origin, dir, ramp } => (*origin, *dir, ramp.eval(tau)),
        }
    }
}

/// How the correction weight follows the clock.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Fade {
    /// Weight 1.
    Full,
    /// Weight `ṡ / r`.
    Rate(f64),
}

/// What the set point does.
#[derive(Clone, Debug, PartialEq)]
enum Motion {
    Hold(Vec3),
    Path { t0: f64, segments: Vec<Segment> },
    Maneuver { warp: Warp, fade: Fade },
}

/// A motion's sample: reference, clock, correction weight jet, and the path
/// segment's axis state (for stops).
struct MotionSample {
    reference: TrajectorySample,
    clock: Option<Jet>,
    weight: [f64; 4],
    axis: Option<(Vec3, [f64; 4])>,
}

fn at_rest(p: Vec3) -> TrajectorySample {
    TrajectorySample {
        position: p,
        velocity: Vec3::zeros(),
        acceleration: Vec3::zeros(),
        jerk: Vec3::zeros(),
    }
}

impl Motion {
    fn sample(&self, t: f64, maneuver: &Maneuver) -> MotionSample {
        match self {
            Motion::Hold(p) => MotionSample {
                reference: at_rest(*p),
                clock: None,
                weight: [0.0; 4],
                axis: None,
            },
            Motion::Path { t0, segments } => {
                let mut tau = t - t0;
                let mut chosen = segments.len() - 1;
                for (i, s) in segments.iter().enumerate() {
                    if tau < s.duration() || i + 1 == segments.len() {
                        chosen = i;
                        break;
                    }
                    tau -= s.duration();
                }
                let (origin, dir, x) = segments[chosen].jet(tau);
                MotionSample {
                    reference: TrajectorySample {
                        position: origin + dir * x[0],
                        velocity: dir * x[1],
                        acceleration: dir * x[2],
                        jerk: dir * x[3],
                    },
                    clock: None,
                    weight: [0.0; 4],
                    axis: Some((dir, [x[0], x[1], x[2], x[3]])),
                }
            }
            Motion::Maneuver { warp, fade } => {
                let clock = warp.clock(t);
                let weight = match *fade {
                    Fade::Full => [1.0, 0.0, 0.0, 0.0],
                    Fade::Rate(r) if r > 0.0 => {
                        [clock[1] / r, clock[2] / r, clock[3] / r, clock[4] / r]
                    }
                    Fade::Rate(_) => [0.0; 4],
                };
                MotionSample {
                    reference: warped_sample(maneuver, &clock),
                    clock: Some(clock),
                    weight,
                    axis: None,
                }
            }
        }
    }

    /// True once the motion has come to its final state (rest, or constant ṡ).
    fn done(&self, t: f64) -> bool {
        match self {
            Motion::Hold(_) => true,
            Motion::Path { t0, segments } => {
                t >= t0 + segments.iter().map(Segment::duration).sum::<f64>()
            }
            Motion::Maneuver { warp, .. } => t >= warp.end_time(),
        }
    }
}

/// The ramp of the clock from state `c` (`[s, ṡ, s̈, s⃛, …]`) to the constant
/// rate `target` that, followed by `tail` times its own duration at `target`,
/// advances `s` by exactly `distance` (bisection on its duration `D`; at a
/// constant start rate `D = distance / ((ṡ + target)/2 + tail target)`).
fn ramp_covering(c: Jet, target: f64, distance: f64, tail: f64) -> RateRamp {
    let from = [c[1], c[2], c[3]];
    let covered =
        |d: f64| RateRamp::new(0.0, from, [target, 0.0, 0.0], d).eval(d)[0] + tail * target * d;
    let guess = distance / (0.5 * (c[1] + target) + tail * target).max(1e-9);
    let (mut lo, mut hi) = (0.0, guess);
    while covered(hi) < distance && hi < 1e6 {
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if covered(mid) < distance {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo < 1e-12 * hi {
            break;
        }
    }
    RateRamp::new(c[0], from, [target, 0.0, 0.0], hi)
}

/// The flight mission (module doc of [`super`]).
#[derive(Clone, Debug)]
pub struct Mission {
    cfg: MissionConfig,
    volume_min: [f64; 3],
    volume_max: [f64; 3],
    maneuver: Maneuver,
    period: f64,
    lambda: f64,
    entry: RateRamp,
    entry_check: RampCheck,
    maneuver_fits: bool,
    phase: Phase,
    phase_since: f64,
    motion: Motion,
    hover_next: Phase,
    settled_since: Option<f64>,
    touchdown_since: Option<f64>,
    stopped_since: Option<f64>,
    ground: Vec3,
    start_latched: bool,
    /// Why the mission is to land early (operator, time limit), once asked.
    land_requested: Option<TransitionReason>,
    /// The time limit: (limit, s; counted from the take-off, not from 0).
    time_limit: Option<(f64, bool)>,
    /// Set when the time limit cut the mission short.
    time_limited: bool,
    takeoff_time: f64,
    abort: Option<AbortReason>,
    outcome: Option<Outcome>,
    learning_start: Option<f64>,
    learning_s0: f64,
    period_index: u64,
    period_start: f64,
    iteration: u64,
    corrections: CorrectionBlend,
}

impl Mission {
    /// Plans a mission flying `maneuver` at speed `lambda` (the schedule's first
    /// λ) inside the flight volume of `safety`, starting with `correction` in
    /// force (p̄ = 0 if `None`). Designs the entry ramp (refused if no duration up
    /// to `max_ramp_duration_s` is feasible).
    pub fn new(
        cfg: MissionConfig,
        safety: &SafetyConfig,
        maneuver: Maneuver,
        lambda: f64,
        correction: Option<Spectrum>,
    ) -> Result<Self, MissionError> {
        cfg.validate()?;
        crate::validate::check_range("mission lambda", lambda, 0.01, 10.0)?;
        let (warp, entry_check) = design_ramp(
            &maneuver,
            "entry",
            0.0,
            [0.0; 4],
            lambda,
            cfg.entry_duration_s,
            cfg.max_ramp_duration_s,
        )?;
        let period = maneuver.period();
        let correction = correction.unwrap_or_else(|| Spectrum::zeros(0));
        let corrections = CorrectionBlend::new(correction, period);
        let mut m = Self {
            cfg,
            volume_min: safety.volume_min_m,
            volume_max: safety.volume_max_m,
            maneuver,
            period,
            lambda,
            entry: warp.ramp,
            entry_check,
            maneuver_fits: false,
            phase: Phase::Preflight,
            phase_since: f64::NEG_INFINITY,
            motion: Motion::Hold(Vec3::zeros()),
            hover_next: Phase::Entry,
            settled_since: None,
            touchdown_since: None,
            stopped_since: None,
            ground: Vec3::zeros(),
            start_latched: false,
            land_requested: None,
            time_limit: None,
            time_limited: false,
            takeoff_time: f64::NAN,
            abort: None,
            outcome: None,
            learning_start: None,
            learning_s0: 0.0,
            period_index: 0,
            period_start: f64::NAN,
            iteration: 0,
            corrections,
        };
        m.maneuver_fits = m.fits(m.corrections.target());
        Ok(m)
    }

    /// Ends the mission at `limit_s` of experiment time (counted from the
    /// take-off if `from_takeoff`): on the ground in preflight it goes straight
    /// to landed; airborne, before or during learning, it leaves the maneuver
    /// as a land request does (exit, hover, land). The outcome is then
    /// [`Outcome::TimeLimit`]. A limit reached after learning finished, or
    /// during an abort, changes nothing.
    pub fn with_time_limit(mut self, limit_s: f64, from_takeoff: bool) -> Self {
        self.time_limit = Some((limit_s, from_takeoff));
        self
    }

    /// The phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The outcome, once landed.
    pub fn outcome(&self) -> Option<Outcome> {
        self.outcome
    }

    /// The first abort reason, if any.
    pub fn abort_reason(&self) -> Option<AbortReason> {
        self.abort
    }

    /// What the feasibility check measured along the entry ramp.
    pub fn entry_check(&self) -> &RampCheck {
        &self.entry_check
    }

    /// λ flown on the maneuver (the entry's target, then the latest speed change).
    pub fn lambda(&self) -> f64 {
        self.lambda
    }

    /// Nominal period `T` of the maneuver, s.
    pub fn nominal_period(&self) -> f64 {
        self.period
    }

    /// Exact time at which learning starts (the first period boundary after the
    /// entry ramp), s; known once the entry has begun.
    pub fn learning_start_s(&self) -> Option<f64> {
        self.learning_start
    }

    /// The learning period in progress at `t` (the tick of the last
    /// [`Mission::step`]), as [`MissionOutput::period`] but after any
    /// [`Mission::apply_update`] since: the record of a boundary tick carries the
    /// iteration and λ handed over at it, as the learner expects.
    pub fn period_clock(&self, t: f64) -> Option<PeriodClock> {
        (self.phase == Phase::Learning).then_some(PeriodClock {
            index: self.period_index,
            start_s: self.period_start,
            time_in_period_s: t - self.period_start,
            lambda: self.lambda,
            correction_iteration: self.iteration,
        })
    }

    /// Iteration of the correction being blended in or in force.
    pub fn correction_iteration(&self) -> u64 {
        self.iteration
    }

    /// The corrections in force and being blended in.
    pub fn corrections(&self) -> &CorrectionBlend {
        &self.corrections
    }

    /// True if the nominal maneuver plus the correction in force stays inside the
    /// flight volume over a whole period.
    pub fn maneuver_fits(&self) -> bool {
        self.maneuver_fits
    }

    fn fits(&self, correction: &Spectrum) -> bool {
        let clock_at = |s: f64| [s, 0.0, 0.0, 0.0, 0.0];
        (0..VOLUME_SAMPLES).all(|i| {
            let s = self.period * i as f64 / VOLUME_SAMPLES as f64;
            let offset = super::blend::series(correction, s, self.period)[0];
            let p = warped_sample(&self.maneuver, &clock_at(s)).position + offset;
            self.inside(&p).is_none()
        })
    }

    /// The first axis on which `p` lies outside the volume, with its coordinate.
    fn inside(&self, p: &Vec3) -> Option<(usize, f64)> {
        (0..3)
            .find(|&a| !(p[a] >= self.volume_min[a] && p[a] <= self.volume_max[a]))
            .map(|a| (a, p[a]))
    }

    /// Blends the correction in force into `target` over `[t0, t0 + duration_s]`
    /// (the settle period after an update, a change of λ by (29), or a correction
    /// loaded from a file). `duration_s = 0` switches at once.
    pub fn set_correction(&mut self, target: Spectrum, t0: f64, duration_s: f64) {
        if self.phase == Phase::Preflight {
            self.maneuver_fits = self.fits(&target);
        }
        self.corrections.switch(target, t0, duration_s.max(0.0));
    }

    /// Hands over the learner's correction `update` at time `t` (the tick of the
    /// boundary that produced it, or later). It applies from the period in
    /// progress, whose first `settle_periods` periods the learner does not
    /// measure: the correction in force is blended into it over the first
    /// [`MissionConfig::settle_blend_fraction`] of what is left of them, and if
    /// `update.lambda` differs from the λ flown, `ṡ` ramps to it over the same
    /// time and then holds it, so that `s` reaches the boundary where measuring
    /// starts exactly at `ṡ = λ` (the correction is then the transfer (29) of
    /// the old one). Returns the
    /// feasibility check of that ramp; a ramp over (3)–(4) is flown anyway (it is
    /// no worse than the step it replaces) and it is for the caller to report.
    ///
    /// Before the entry the correction simply replaces the one in force (it
    /// fades in with the entry); during the entry, exit or an abort it is
    /// refused.
    pub fn apply_update(
        &mut self,
        t: f64,
        update: CorrectionUpdate,
        settle_periods: u32,
    ) -> Result<Option<RampCheck>, MissionError> {
        crate::validate::check_range("mission lambda", update.lambda, 0.01, 10.0)?;
        match self.phase {
            Phase::Preflight | Phase::Takeoff | Phase::Hover if self.abort.is_none() => {
                if update.lambda != self.lambda {
                    let (warp, check) = design_ramp(
                        &self.maneuver,
                        "entry",
                        0.0,
                        [0.0; 4],
                        update.lambda,
                        self.cfg.entry_duration_s,
                        self.cfg.max_ramp_duration_s,
                    )?;
                    self.entry = warp.ramp;
                    self.entry_check = check;
                    self.lambda = update.lambda;
                }
                self.iteration = update.iteration;
                self.set_correction(update.spectrum, t, 0.0);
                return Ok(None);
            }
            Phase::Learning => {}
            _ => {
                return Err(MissionError::WrongPhase(
                    "a correction is handed over before the entry or while learning",
                ))
            }
        }
        let Motion::Maneuver { warp, .. } = self.motion else {
            return Err(MissionError::WrongPhase("learning without the maneuver"));
        };
        let s_end = self.learning_s0
            + (self.period_index + u64::from(settle_periods.max(1))) as f64 * self.period;
        let c = warp.clock(t);
        if s_end.partial_cmp(&c[0]) != Some(std::cmp::Ordering::Greater) || c[1] <= 0.0 {
            return Err(MissionError::WrongPhase(
                "the settle window is already over",
            ));
        }
        let mut check = None;
        let f = self.cfg.settle_blend_fraction;
        let blend_end = if update.lambda != self.lambda {
            let ramp = ramp_covering(c, update.lambda, s_end - c[0], (1.0 - f) / f);
            let found = super::warp::check_ramp(&self.maneuver, &ramp);
            check = Some(found);
            let new = Warp { t0: t, ramp };
            self.motion = Motion::Maneuver {
                warp: new,
                fade: Fade::Full,
            };
            self.lambda = update.lambda;
            new.end_time()
        } else {
            t + f * (warp.time_at(s_end, t + (s_end - c[0]) / c[1]) - t)
        };
        self.iteration = update.iteration;
        self.corrections
            .switch(update.spectrum, t, (blend_end - t).max(0.0));
        Ok(check)
    }

    /// One tick: checks, transitions, and the set point at `input.time_s`.
    pub fn step(&mut self, input: &MissionInput) -> MissionOutput {
        let t = input.time_s;
        let cfg = &self.cfg;
        let finite = msg::all_finite(&msg::arr3(&input.position))
            && msg::all_finite(&msg::arr3(&input.velocity));
        let estimate_ok = input.estimate_initialised && finite;
        let fresh = estimate_ok && input.estimate_age_s <= cfg.estimate_stale_limit_s;
        match input.operator {
            OperatorCommand::Start if self.phase == Phase::Preflight => self.start_latched = true,
            OperatorCommand::Abort if self.phase == Phase::Preflight => self.start_latched = false,
            OperatorCommand::Land if self.phase.airborne() => {
                self.land_requested
                    .get_or_insert(TransitionReason::OperatorLand);
            }
            _ => {}
        }
        if let Some((limit, from_takeoff)) = self.time_limit {
            let since = if from_takeoff { self.takeoff_time } else { 0.0 };
            // NaN (no take-off yet) compares false: a limit from the take-off
            // does not run on the ground.
            let cuts_short = matches!(
                self.phase,
                Phase::Preflight | Phase::Takeoff | Phase::Hover | Phase::Entry | Phase::Learning
            ) && !(self.phase == Phase::Hover && self.hover_next == Phase::Land);
            if t - since >= limit && cuts_short && self.land_requested.is_none() {
                self.land_requested = Some(TransitionReason::TimeLimit);
                self.time_limited = true;
            }
        }
        let ground_xy_inside = (0..2).all(|a| {
            input.position[a] >= self.volume_min[a] && input.position[a] <= self.volume_max[a]
        });
        let preflight = PreflightChecks {
            mocap: input.mocap_tracked && fresh,
            estimate: estimate_ok,
            volume: self.maneuver_fits && ground_xy_inside,
            link: input.link_healthy,
            vehicle: !cfg.require_armed_offboard || (input.armed && input.offboard),
            start: !cfg.require_operator_start || self.start_latched,
        };
        if self.phase == Phase::Preflight && estimate_ok {
            self.motion = Motion::Hold(input.position);
        }

        let now = self.motion.sample(t, &self.maneuver);
        let setpoint = self.setpoint(t, &now);
        let mut transition = None;
        if self.phase.airborne() && self.abort.is_none() {
            let error = (input.position - now.reference.position).norm();
            let reason = if input.operator == OperatorCommand::Abort {
                Some(AbortReason::Operator)
            } else if !fresh {
                Some(AbortReason::EstimateStale {
                    age_s: if input.estimate_initialised {
                        input.estimate_age_s
                    } else {
                        f64::INFINITY
                    },
                    limit_s: cfg.estimate_stale_limit_s,
                })
            } else if error > cfg.abort_error_m {
                Some(AbortReason::TrackingError {
                    error_m: error,
                    limit_m: cfg.abort_error_m,
                })
            } else if matches!(self.phase, Phase::Entry | Phase::Learning | Phase::Exit) {
                self.inside(&setpoint.position)
                    .map(|(axis, value_m)| AbortReason::OutsideVolume { axis, value_m })
            } else {
                None
            };
            if let Some(reason) = reason {
                transition = Some(self.begin_abort(t, reason, &now));
            }
        }
        if transition.is_none() {
            transition = self.advance(t, input, fresh, &preflight, &now);
        }
        let (now, setpoint) = if transition.is_some() {
            let s = self.motion.sample(t, &self.maneuver);
            let sp = self.setpoint(t, &s);
            (s, sp)
        } else {
            (now, setpoint)
        };
        let boundary = match (self.phase, &self.motion) {
            (Phase::Learning, Motion::Maneuver { warp, .. }) => {
                let next = self.learning_s0 + (self.period_index + 1) as f64 * self.period;
                let s = now.clock.map_or(f64::NEG_INFINITY, |c| c[0]);
                if s + 1e-9 * self.period >= next {
                    let time_s = warp.time_at(next, t).min(t);
                    let b = Boundary {
                        ended_period: self.period_index,
                        time_s,
                    };
                    self.period_index += 1;
                    self.period_start = time_s;
                    Some(b)
                } else {
                    None
                }
            }
            _ => None,
        };
        let period = self.period_clock(t);
        MissionOutput {
            phase: self.phase,
            transition,
            setpoint,
            reference: now.reference,
            clock: now.clock,
            correction_weight: now.weight[0],
            period,
            boundary,
            measuring: self.phase == Phase::Learning
                && self.corrections.settled(t + 1e-9)
                && self.motion.done(t + 1e-9),
            motors_idle: matches!(self.phase, Phase::Preflight | Phase::Landed),
            request_disarm: self.phase == Phase::Landed,
            preflight,
            outcome: self.outcome,
        }
    }

    /// The set point the motion in force gives at `t`, without checks or
    /// transitions: a look-ahead (latency compensation flies the set point of
    /// the time its command acts).
    pub fn preview(&self, t: f64) -> TrajectorySample {
        let s = self.motion.sample(t, &self.maneuver);
        self.setpoint(t, &s)
    }

    /// The set point: reference plus the weighted correction.
    fn setpoint(&self, t: f64, s: &MotionSample) -> TrajectorySample {
        let Some(clock) = s.clock else {
            return s.reference;
        };
        if s.weight == [0.0; 4] {
            return s.reference;
        }
        let offset = scale(&s.weight, &self.corrections.offset(t, &clock));
        let r = &s.reference;
        let base: VecJet = [r.position, r.velocity, r.acceleration, r.jerk];
        let [position, velocity, acceleration, jerk] = add(&base, &offset);
        TrajectorySample {
            position,
            velocity,
            acceleration,
            jerk,
        }
    }

    fn enter(&mut self, t: f64, to: Phase, reason: TransitionReason) -> Transition {
        let from = self.phase;
        self.phase = to;
        self.phase_since = t;
        self.settled_since = None;
        self.touchdown_since = None;
        self.stopped_since = None;
        Transition {
            time_s: t,
            from,
            to,
            reason,
        }
    }

    /// A stop of the maneuver clock from its state at `t` (at least
    /// `min_duration` s), keeping the correction's fade continuous.
    fn stop_maneuver(&mut self, t: f64, what: &'static str, min_duration: f64) {
        let Motion::Maneuver { warp, fade } = &self.motion else {
            return;
        };
        let c = warp.clock(t);
        let fade = match *fade {
            Fade::Full => Fade::Rate(c[1]),
            f => f,
        };
        let from = [c[0], c[1], c[2], c[3]];
        let max = self.cfg.max_ramp_duration_s;
        let warp = match design_ramp(&self.maneuver, what, t, from, 0.0, min_duration, max) {
            Ok((w, _)) => w,
            // Stop anyway, as gently as allowed.
            Err(_) => Warp {
                t0: t,
                ramp: RateRamp::new(c[0], [c[1], c[2], c[3]], [0.0; 3], max),
            },
        };
        self.motion = Motion::Maneuver { warp, fade };
    }

    fn begin_abort(&mut self, t: f64, reason: AbortReason, now: &MotionSample) -> Transition {
        self.abort = Some(reason);
        match &self.motion {
            Motion::Maneuver { .. } => {
                self.stop_maneuver(t, "abort", self.cfg.abort_duration_s);
            }
            Motion::Path { .. } => {
                let (dir, x) = now.axis.unwrap_or((Vec3::z(), [0.0; 4]));
                let accel = if self.phase == Phase::Land {
                    self.cfg.land_accel_mps2
                } else {
                    self.cfg.takeoff_accel_mps2
                };
                let ramp = RateRamp::stop([0.0, x[1], x[2], x[3]], accel, 0.0);
                self.motion = Motion::Path {
                    t0: t,
                    segments: vec![Segment::Stop {
                        origin: now.reference.position,
                        dir,
                        ramp,
                    }],
                };
            }
            Motion::Hold(_) => {}
        }
        self.enter(t, Phase::Abort, TransitionReason::Abort(reason))
    }

    fn hover_at(&mut self, t: f64, p: Vec3, next: Phase, reason: TransitionReason) -> Transition {
        self.motion = Motion::Hold(p);
        self.hover_next = next;
        self.enter(t, Phase::Hover, reason)
    }

    fn land_from(&mut self, t: f64, p: Vec3, reason: TransitionReason) -> Transition {
        let ground = Vec3::new(p.x, p.y, self.ground.z.min(p.z));
        self.motion = Motion::Path {
            t0: t,
            segments: vec![Segment::between(
                p,
                ground,
                self.cfg.land_speed_mps,
                self.cfg.land_accel_mps2,
            )],
        };
        self.enter(t, Phase::Land, reason)
    }

    fn exit(&mut self, t: f64, reason: TransitionReason) -> Transition {
        self.stop_maneuver(t, "exit", self.cfg.exit_duration_s);
        self.enter(t, Phase::Exit, reason)
    }

    /// The transitions other than aborts.
    fn advance(
        &mut self,
        t: f64,
        input: &MissionInput,
        fresh: bool,
        preflight: &PreflightChecks,
        now: &MotionSample,
    ) -> Option<Transition> {
        let cfg = self.cfg.clone();
        let here = now.reference.position;
        match self.phase {
            Phase::Preflight if self.land_requested == Some(TransitionReason::TimeLimit) => {
                self.outcome = Some(Outcome::TimeLimit {
                    limit_s: self.time_limit.map_or(0.0, |l| l.0),
                });
                Some(self.enter(t, Phase::Landed, TransitionReason::TimeLimit))
            }
            Phase::Preflight if preflight.all() => {
                let g = input.position;
                self.ground = g;
                let start = self.maneuver.sample(0.0).position;
                let top = Vec3::new(g.x, g.y, start.z);
                let (v, a) = (cfg.takeoff_speed_mps, cfg.takeoff_accel_mps2);
                let mut segments = vec![Segment::between(g, top, v, a)];
                if (start - top).norm() > 1e-6 {
                    segments.push(Segment::between(top, start, v, a));
                }
                self.motion = Motion::Path { t0: t, segments };
                self.takeoff_time = t;
                Some(self.enter(t, Phase::Takeoff, TransitionReason::Ready))
            }
            Phase::Takeoff if self.motion.done(t) => {
                if let Some(reason) = self.land_requested {
                    Some(self.land_from(t, here, reason))
                } else {
                    Some(self.hover_at(t, here, Phase::Entry, TransitionReason::AtStart))
                }
            }
            Phase::Hover => {
                if let (Some(reason), Phase::Entry) = (self.land_requested, self.hover_next) {
                    return Some(self.land_from(t, here, reason));
                }
                let settled = fresh
                    && (input.position - here).norm() < cfg.hover_position_tolerance_m
                    && input.velocity.norm() < cfg.hover_speed_tolerance_mps;
                if !settled {
                    self.settled_since = None;
                    if t - self.phase_since > cfg.hover_timeout_s {
                        let reason = AbortReason::HoverTimeout {
                            after_s: cfg.hover_timeout_s,
                        };
                        return Some(self.begin_abort(t, reason, now));
                    }
                    return None;
                }
                let since = *self.settled_since.get_or_insert(t);
                if t - since < cfg.hover_dwell_s {
                    return None;
                }
                if self.hover_next == Phase::Land {
                    return Some(self.land_from(t, here, TransitionReason::Settled));
                }
                let warp = Warp {
                    t0: t,
                    ramp: self.entry,
                };
                // Learning starts at the first period boundary after the ramp.
                let end = warp.clock(warp.end_time());
                let k = (end[0] / self.period - 1e-9).ceil().max(1.0);
                self.learning_s0 = k * self.period;
                self.learning_start = Some(warp.end_time() + (k * self.period - end[0]) / end[1]);
                self.motion = Motion::Maneuver {
                    warp,
                    fade: Fade::Rate(self.lambda),
                };
                Some(self.enter(t, Phase::Entry, TransitionReason::Settled))
            }
            Phase::Entry => {
                if let Some(reason) = self.land_requested {
                    return Some(self.exit(t, reason));
                }
                if t + 1e-9 < self.learning_start.unwrap_or(f64::INFINITY) {
                    return None;
                }
                if let Motion::Maneuver { fade, .. } = &mut self.motion {
                    *fade = Fade::Full;
                }
                self.period_index = 0;
                self.period_start = self.learning_start.unwrap_or(t);
                Some(self.enter(t, Phase::Learning, TransitionReason::OnManeuver))
            }
            Phase::Learning if input.learning_finished => {
                Some(self.exit(t, TransitionReason::LearningFinished))
            }
            Phase::Learning if self.land_requested.is_some() => {
                let reason = self
                    .land_requested
                    .unwrap_or(TransitionReason::OperatorLand);
                Some(self.exit(t, reason))
            }
            Phase::Exit if self.motion.done(t) => {
                Some(self.hover_at(t, here, Phase::Land, TransitionReason::Stopped))
            }
            Phase::Abort if self.motion.done(t) => {
                let since = *self.stopped_since.get_or_insert(t);
                if t - since >= cfg.abort_hold_s {
                    Some(self.land_from(t, here, TransitionReason::HoldDone))
                } else {
                    None
                }
            }
            Phase::Land => {
                let down = fresh
                    && (input.position.z - self.ground.z).abs() < cfg.touchdown_height_m
                    && input.velocity.z.abs() < cfg.touchdown_speed_mps;
                if !down {
                    self.touchdown_since = None;
                    return None;
                }
                let since = *self.touchdown_since.get_or_insert(t);
                if t - since < cfg.touchdown_dwell_s {
                    return None;
                }
                self.outcome = Some(match (self.abort, self.time_limit) {
                    (Some(r), _) => Outcome::Aborted(r),
                    (None, Some((limit_s, _))) if self.time_limited => {
                        Outcome::TimeLimit { limit_s }
                    }
                    _ => Outcome::Completed,
                });
                self.motion = Motion::Hold(Vec3::new(here.x, here.y, self.ground.z));
                Some(self.enter(t, Phase::Landed, TransitionReason::Touchdown))
            }
            _ => None,
        }
    }
}
