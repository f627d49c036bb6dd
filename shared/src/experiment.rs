//! The in-process composition of the five components: the reference run.
//!
//! Each stage here is exactly what one process of the pipeline runs, and
//! [`run_in_process`] calls them in the order the lockstep pipeline imposes:
//!
//! 1. plant → [`VehicleState`] at tick k
//! 2. mocap → [`MocapSample`] (newest delivered frame)
//! 3. observer (after the command of tick k−1) → [`StateEstimate`]
//! 4. controller: at a period boundary, [`PeriodBoundary`] → learner verdict
//!    (status, maybe a [`Correction`]) → installed; then [`Command`] and [`SetpointSample`]
//! 5. learner ← set-point sample; plant ← command; integrate one tick.
//!
//! The multi-process lockstep run reproduces this bit for bit.

use crate::config::Config;
use crate::control::{ControlOutput, ControllerConfig, PositionController};
use crate::dynamics::{Plant, PlantModel};
use crate::learning::{spectrum_of, IterationRecord, Learner};
use crate::maneuver::{Maneuver, ManeuverError};
use crate::math::Mat3;
use crate::math::{Vec3, GRAVITY};
use crate::mission::warp::RampCheck;
use crate::mission::{
    CorrectionUpdate, Mission, MissionError, MissionInput, MissionOutput, OperatorCommand, Outcome,
    Phase, PreflightChecks, Transition,
};
use crate::mocap::MocapSim;
use crate::msg::Event;
use crate::msg::{
    self, Command, Correction, Header, IdentificationChunk, LearnerStatus, MocapSample,
    PeriodBoundary, SetpointSample, StateEstimate, VehicleState,
};
use crate::observer::Observer;
use crate::validate::ConfigError;
use thiserror::Error;

/// Why an experiment could not run.
#[derive(Debug, Error)]
pub enum ExperimentError {
    /// Invalid configuration.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The maneuver cannot be designed.
    #[error(transparent)]
    Maneuver(#[from] ManeuverError),
    /// A corrections file does not fit this experiment.
    #[error("corrections: {0}")]
    Corrections(String),
    /// The mission cannot be planned.
    #[error(transparent)]
    Mission(#[from] MissionError),
}

/// Time of control tick `tick`, s. Computed from the tick, never accumulated.
pub fn tick_time(tick: u64, control_rate_hz: f64) -> f64 {
    tick as f64 / control_rate_hz
}

/// The controller process's logic: the flight [`Mission`] (take-off, hover,
/// entry, learning, exit, landing, abort), the feedback law (5)–(9) on its set
/// point — during learning p̂(t) = p*(λt) + p̄(t) — and the hand-over of the
/// learner's corrections, blended in over the settle periods.
#[derive(Debug, Clone)]
pub struct ControllerStage {
    law: PositionController,
    mission: Mission,
    nominal_period: f64,
    settle_periods: u32,
    /// The mission's output of the tick begun, until it is finished.
    out: Option<MissionOutput>,
    /// The transition of the last tick, if any.
    transition: Option<Transition>,
    preflight: PreflightChecks,
    learning_finished: bool,
    operator: OperatorCommand,
    vehicle: VehicleReport,
    /// Corrections for a later period than the one in progress.
    pending: Vec<Correction>,
    last_period: u64,
    estimate: StateEstimate,
    hold_position: Option<Vec3>,
    safety: crate::learning::SafetyConfig,
    seq: u64,
    /// Commands sent within the last `controller.latency_compensation_s`:
    /// (time, thrust, body rates), oldest first.
    sent: std::collections::VecDeque<(f64, f64, Vec3)>,
}

/// What the vehicle reports of itself (hardware; in simulation: healthy).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VehicleReport {
    /// The link to the vehicle is healthy.
    pub link_healthy: bool,
    /// The vehicle is armed.
    pub armed: bool,
    /// The vehicle is in OFFBOARD mode.
    pub offboard: bool,
}

impl Default for VehicleReport {
    fn default() -> Self {
        Self {
            link_healthy: true,
            armed: false,
            offboard: false,
        }
    }
}

impl ControllerStage {
    /// The controller for `cfg`, flying the mission of `maneuver` at the first λ
    /// of the schedule; the vehicle is on the ground in preflight.
    pub fn new(cfg: &Config, maneuver: Maneuver) -> Result<Self, ExperimentError> {
        let schedule = cfg.experiment.schedule();
        let nominal_period = maneuver.period();
        let (limit_s, from_takeoff) = mission_time_limit(cfg, nominal_period);
        let mission = Mission::new(
            cfg.mission.clone(),
            &cfg.safety,
            maneuver,
            schedule.levels[0].lambda,
            None,
        )?
        .with_time_limit(limit_s, from_takeoff);
        Ok(Self {
            law: PositionController::new(cfg.controller.clone()),
            mission,
            nominal_period,
            settle_periods: cfg.learning.settle_periods,
            out: None,
            transition: None,
            preflight: PreflightChecks::default(),
            learning_finished: false,
            operator: OperatorCommand::None,
            vehicle: VehicleReport::default(),
            pending: Vec::new(),
            last_period: 0,
            estimate: StateEstimate::default(),
            hold_position: None,
            safety: cfg.safety.clone(),
            seq: 0,
            sent: std::collections::VecDeque::new(),
        })
    }

    /// The estimate `d` s ahead: the commands sent in the last `d` act during the
    /// next `d` (they are still in flight), each until the next one.
    fn predict(
        &self,
        t: f64,
        d: f64,
        p: Vec3,
        v: Vec3,
        q: crate::math::Quat,
    ) -> (Vec3, Vec3, Mat3) {
        let (mut p, mut v, mut q) = (p, v, q);
        let mut from = t;
        let mut sent = self.sent.iter().peekable();
        while let Some(&(s, thrust, rates)) = sent.next() {
            let until = sent.peek().map_or(t, |next| next.0) + d;
            let h = (until - from.max(s + d)).min(t + d - from).max(0.0);
            let a = q * Vec3::z() * thrust - Vec3::z() * GRAVITY;
            p += v * h + a * (0.5 * h * h);
            v += a * h;
            q *= crate::math::Quat::from_scaled_axis(rates * h);
            from += h;
        }
        (p, v, *q.to_rotation_matrix().matrix())
    }

    /// Starts from a learnt correction instead of p̄ = 0 (it fades in with the
    /// entry); it counts as iteration 0. Call before the first tick.
    pub fn start_from(&mut self, c: &Correction) -> Result<(), ExperimentError> {
        let update = CorrectionUpdate {
            spectrum: spectrum_of(c),
            iteration: 0,
            lambda: c.lambda,
        };
        self.mission
            .apply_update(self.estimate.header.time_s, update, self.settle_periods)?;
        Ok(())
    }

    /// The mission.
    pub fn mission(&self) -> &Mission {
        &self.mission
    }

    /// The preflight conditions at the last tick begun.
    pub fn preflight(&self) -> PreflightChecks {
        self.preflight
    }

    /// The transition of the last tick begun, if any.
    pub fn transition(&self) -> Option<Transition> {
        self.transition
    }

    /// The operator's command, taken at the next tick.
    pub fn operator(&mut self, command: OperatorCommand) {
        if command != OperatorCommand::None {
            self.operator = command;
        }
    }

    /// What the vehicle reports of itself, from the next tick on.
    pub fn vehicle(&mut self, report: VehicleReport) {
        self.vehicle = report;
    }

    /// Takes the learner's verdict on a period: its end of the schedule.
    pub fn on_status(&mut self, status: &LearnerStatus) {
        if status.has(Event::Finished) {
            self.learning_finished = true;
        }
    }

    /// The correction in force (or being blended in), as a sample applying from
    /// the current learning period.
    pub fn active_correction(&self) -> Correction {
        crate::learning::correction_sample(
            self.mission.corrections().target(),
            self.mission.correction_iteration(),
            self.last_period,
            self.mission.lambda(),
            self.nominal_period,
        )
    }

    /// Accepts the learner's correction: it applies from the learning period in
    /// progress at the tick last begun (blended in within the settle periods),
    /// or, if it names a later period, from that period's boundary. A correction
    /// that comes too late for its settle window, or outside learning, is
    /// refused with the reason.
    pub fn install(&mut self, c: &Correction) -> Result<Option<RampCheck>, MissionError> {
        if c.apply_from_period > self.last_period {
            self.pending.push(*c);
            return Ok(None);
        }
        self.hand_over(c)
    }

    fn hand_over(&mut self, c: &Correction) -> Result<Option<RampCheck>, MissionError> {
        let update = CorrectionUpdate {
            spectrum: spectrum_of(c),
            iteration: c.iteration,
            lambda: c.lambda,
        };
        self.mission
            .apply_update(self.estimate.header.time_s, update, self.settle_periods)
    }

    /// First half of a tick: takes the estimate, steps the mission and reports
    /// the learning period boundary this tick crosses, if any. In lockstep the
    /// learner's verdict for it must be taken ([`ControllerStage::on_status`],
    /// [`ControllerStage::install`]) before [`ControllerStage::finish_tick`].
    pub fn begin_tick(&mut self, est: &StateEstimate) -> Option<PeriodBoundary> {
        self.estimate = *est;
        let input = MissionInput {
            operator: std::mem::take(&mut self.operator),
            learning_finished: self.learning_finished,
            link_healthy: self.vehicle.link_healthy,
            armed: self.vehicle.armed,
            offboard: self.vehicle.offboard,
            ..MissionInput::from_estimate(est)
        };
        let out = self.mission.step(&input);
        self.out = Some(out);
        self.transition = out.transition;
        self.preflight = out.preflight;
        let b = out.boundary?;
        self.last_period = b.ended_period + 1;
        if let Some(pos) = self
            .pending
            .iter()
            .rposition(|c| c.apply_from_period <= self.last_period)
        {
            let c = self.pending[pos];
            self.pending.drain(..=pos);
            // At a boundary in learning the settle window is open: accepted.
            let _ = self.hand_over(&c);
        }
        let mut header = Header::new(
            b.ended_period,
            est.header.tick,
            est.header.time_s,
            est.header.capture_time_s,
        );
        header.origin_mono_ns = est.header.origin_mono_ns;
        Some(PeriodBoundary {
            header,
            ended_period: b.ended_period,
            boundary_time_s: b.time_s,
        })
    }

    /// Second half of a tick: the command and the set-point record.
    pub fn finish_tick(&mut self) -> (Command, SetpointSample) {
        let est = self.estimate;
        let out = match self.out.take() {
            Some(out) => out,
            None => self.mission.step(&MissionInput::from_estimate(&est)),
        };
        let t = est.header.time_s;
        // With latency compensation the command is for the time it acts, t + d.
        let d = self.law.config().latency_compensation_s;
        let ahead = if d > 0.0 {
            self.mission.preview(t + d)
        } else {
            out.setpoint
        };
        // Last line of defence: on the maneuver the set point never leaves the
        // flight volume (take-off and landing legs run below its floor).
        let setpoint = if out.clock.is_some() {
            crate::learning::clamp_to_volume(&ahead.position, &self.safety)
        } else {
            ahead.position
        };
        let setpoint_velocity = ahead.velocity;

        let position = msg::vec3(est.position);
        let velocity = msg::vec3(est.velocity);
        let usable = est.is_usable();
        let mut saturated = 0;
        let (thrust, rates, fallback) = if out.motors_idle {
            // On the ground: motors at idle.
            self.hold_position = None;
            (0.0, Vec3::zeros(), 0)
        } else if usable {
            self.hold_position = None;
            let (position, velocity, r) = if d > 0.0 {
                self.predict(t, d, position, velocity, msg::quat(est.attitude))
            } else {
                let r = *msg::quat(est.attitude).to_rotation_matrix().matrix();
                (position, velocity, r)
            };
            let out = self.law.compute(&setpoint, &position, &velocity, &r);
            saturated = saturation_flags(&out, self.law.config());
            (out.thrust, out.body_rates, 0)
        } else if est.initialised == 1
            && msg::all_finite(&est.position)
            && msg::all_finite(&est.attitude)
        {
            // Stale estimate: hold the last usable position with the same law, on
            // the predicted state, instead of chasing the moving set point.
            let hold = *self.hold_position.get_or_insert(position);
            let r = *msg::quat(est.attitude).to_rotation_matrix().matrix();
            // A non-finite velocity never enters the law: damp on zero instead.
            let velocity = if msg::all_finite(&est.velocity) {
                velocity
            } else {
                Vec3::zeros()
            };
            let out = self.law.compute(&hold, &position, &velocity, &r);
            (out.thrust, out.body_rates, 1)
        } else {
            (GRAVITY, Vec3::zeros(), 1)
        };
        // Whatever happened above, only finite commands leave the controller.
        let (thrust, rates, fallback) = if thrust.is_finite() && rates.iter().all(|w| w.is_finite())
        {
            (thrust, rates, fallback)
        } else {
            (GRAVITY, Vec3::zeros(), 1)
        };
        if d > 0.0 {
            self.sent.push_back((t, thrust, rates));
            while self.sent.front().is_some_and(|c| c.0 < t - d + 1e-9) {
                self.sent.pop_front();
            }
        }
        let mut header = Header::new(self.seq, est.header.tick, t, est.header.capture_time_s);
        header.origin_mono_ns = est.header.origin_mono_ns;
        self.seq += 1;
        let cmd = Command {
            header,
            thrust_mps2: thrust,
            body_rates: msg::arr3(&rates),
            setpoint_position: msg::arr3(&setpoint),
            setpoint_velocity: msg::arr3(&setpoint_velocity),
            fallback,
            reserved: 0,
        };
        // The record of a boundary tick carries the iteration and λ handed over at it.
        let clock = self.mission.period_clock(t);
        let sp = SetpointSample {
            header,
            period_index: clock.map_or(self.last_period, |c| c.index),
            correction_iteration: self.mission.correction_iteration(),
            period_start_s: clock.map_or(0.0, |c| c.start_s),
            time_in_period_s: clock.map_or(0.0, |c| c.time_in_period_s),
            lambda: self.mission.lambda(),
            nominal_position: msg::arr3(&out.reference.position),
            // Before the first estimate the vehicle's position is unknown and
            // there is no set point (the motors idle): NaN in the record.
            setpoint_position: if est.initialised == 1 {
                msg::arr3(&setpoint)
            } else {
                [f64::NAN; 3]
            },
            measured_position: est.position,
            measured_valid: u32::from(out.measuring && usable && est.measurement_age_s <= 0.05),
            reserved: saturated,
            phase: out.phase.code(),
            correction_weight: out.correction_weight as f32,
        };
        (cmd, sp)
    }
}

/// Which bounds (3)–(4) the law's output hit ([`SetpointSample::SATURATED_THRUST`]…).
/// The law clamps to exactly the bound, so equality is the test.
pub fn saturation_flags(out: &ControlOutput, cfg: &ControllerConfig) -> u32 {
    let mut flags = 0;
    if out.thrust >= cfg.thrust_max_mps2 || out.thrust <= cfg.thrust_min_mps2 {
        flags |= SetpointSample::SATURATED_THRUST;
    }
    let a = out.desired_acceleration;
    if (a.x * a.x + a.y * a.y).sqrt() / out.thrust > cfg.tilt_max_deg.to_radians().sin() {
        flags |= SetpointSample::SATURATED_TILT;
    }
    let wmax = cfg.rate_max_dps.to_radians();
    for (i, bit) in [
        SetpointSample::SATURATED_RATE_X,
        SetpointSample::SATURATED_RATE_Y,
        SetpointSample::SATURATED_RATE_Z,
    ]
    .into_iter()
    .enumerate()
    {
        if out.body_rates[i].abs() >= wmax {
            flags |= bit;
        }
    }
    flags
}

/// Everything the components exchanged at one tick, for recorders.
#[derive(Debug, Clone, Copy)]
pub struct TickRecord<'a> {
    /// True vehicle state.
    pub truth: &'a VehicleState,
    /// Mocap sample.
    pub mocap: &'a MocapSample,
    /// Observer estimate.
    pub estimate: &'a StateEstimate,
    /// Command.
    pub command: &'a Command,
    /// Set-point record.
    pub setpoint: &'a SetpointSample,
}

/// Receives what a run produces while it runs (progress displays, recorders).
pub trait Monitor {
    /// Called once per tick.
    fn on_tick(&mut self, _tick: &TickRecord<'_>) {}
    /// Called once per period with the learner's verdict.
    fn on_status(&mut self, _status: &LearnerStatus) {}
    /// Called for every correction the learner publishes.
    fn on_correction(&mut self, _correction: &Correction) {}
    /// Called for every chunk of the identification state the learner
    /// publishes (`learning.model = "identified"`), after the period's
    /// correction and before its status.
    fn on_identification(&mut self, _chunk: &IdentificationChunk) {}
    /// Called at every change of flight phase, before the tick's record.
    fn on_transition(&mut self, _transition: &Transition) {}
    /// Asked before every tick: `true` ends the run there, in the air (the
    /// caller's stop, e.g. a signal; the run's own ends are the mission's).
    fn stop_requested(&mut self) -> bool {
        false
    }
}

/// A monitor that ignores everything.
#[derive(Debug, Default)]
pub struct NoMonitor;
impl Monitor for NoMonitor {}

/// Result of a run.
#[derive(Debug, Clone)]
pub struct RunOutput {
    /// Measured iterations, in order.
    pub records: Vec<IterationRecord>,
    /// Every period's verdict.
    pub statuses: Vec<LearnerStatus>,
    /// The last correction in force or published.
    pub final_correction: Correction,
    /// Ticks run.
    pub ticks: u64,
    /// Simulated time, s.
    pub sim_time_s: f64,
    /// True if the learning schedule completed.
    pub finished: bool,
    /// Every change of flight phase, in order.
    pub transitions: Vec<Transition>,
    /// How the mission ended (`None`: the time limit stopped it in the air,
    /// or on the ground in preflight).
    pub outcome: Option<Outcome>,
    /// The preflight conditions at the last tick (what kept a mission that
    /// never took off on the ground).
    pub preflight: PreflightChecks,
    /// The identifier's estimates Ĝ per axis (x, y, z) at the end, by
    /// frequency; empty unless `learning.model = "identified"`.
    pub estimates: [Vec<crate::identification::Estimate>; 3],
}

/// The vehicle's start: on the floor ([`crate::dynamics::GROUND_Z`]) below the
/// maneuver's start point p*(0), landed.
pub fn initial_position(maneuver: &Maneuver) -> Vec3 {
    let p = maneuver.sample(0.0).position;
    Vec3::new(p.x, p.y, crate::dynamics::GROUND_Z)
}

/// The mission's time limit, the one of every clock and every way to run
/// (`simulate`, `launch` in lockstep and in real time): `launch.max_duration_s`
/// of experiment time when set; otherwise [`schedule_time_limit`] counted
/// from the take-off (a vehicle may wait on the ground for its operator).
/// Returns (limit s, counted from the take-off).
pub fn mission_time_limit(cfg: &Config, nominal_period: f64) -> (f64, bool) {
    if cfg.launch.max_duration_s > 0.0 {
        (cfg.launch.max_duration_s, false)
    } else {
        (schedule_time_limit(cfg, nominal_period), true)
    }
}

/// How long after the mission's time limit the in-process run gives up on
/// the landing, s: the exit, the hovers and the landing take about 20 s with
/// the default `[mission]`.
pub const LANDING_ALLOWANCE_S: f64 = 120.0;

/// Upper bound on the flight time a schedule needs, s: twice the nominal
/// schedule (discarded measurements add periods) plus the flight phases
/// around it. A guard against a mission that never ends, not a target.
pub fn schedule_time_limit(cfg: &Config, nominal_period: f64) -> f64 {
    let s = cfg.experiment.schedule();
    let per_iter = (cfg.learning.settle_periods + cfg.learning.measure_periods) as f64;
    let mut t = (s.initial_settle_periods as f64 + 2.0) * nominal_period / s.levels[0].lambda;
    for l in &s.levels {
        t += (l.updates as f64 + 1.0) * per_iter * nominal_period / l.lambda;
    }
    // Discarded measurements add periods: allow twice the nominal schedule,
    // plus the flight phases around it (take-off, hovers, entry, exit, landing:
    // about 20 s with the default `[mission]`).
    2.0 * t + 120.0
}

/// Runs the whole experiment in one process, deterministically.
pub fn run_in_process(
    cfg: &Config,
    start: Option<&Correction>,
    monitor: &mut dyn Monitor,
) -> Result<RunOutput, ExperimentError> {
    run_in_process_with(cfg, start, None, monitor)
}

/// [`run_in_process`], the identified learner starting from the
/// identification state `model` (saved with the start correction) when given.
pub fn run_in_process_with(
    cfg: &Config,
    start: Option<&Correction>,
    model: Option<&crate::identification::IdentificationState>,
    monitor: &mut dyn Monitor,
) -> Result<RunOutput, ExperimentError> {
    cfg.validate()?;
    let maneuver = Maneuver::design(&cfg.maneuver)?;
    let rate = cfg.experiment.control_rate_hz;
    let dt = 1.0 / rate;
    let axes = cfg.controller.axes();
    let mut plant = Plant::landed(cfg.plant.clone(), axes, initial_position(&maneuver));
    let mut mocap = MocapSim::new(cfg.effective_mocap(), rate, cfg.plant.seed)?;
    let mut observer = Observer::new(
        cfg.observer.clone(),
        cfg.mocap.rate_hz,
        cfg.plant.model == PlantModel::Nominal,
    );
    let mut controller = ControllerStage::new(cfg, maneuver.clone())?;
    let mut learner = Learner::new(
        cfg.learning.clone(),
        cfg.experiment.schedule(),
        maneuver.period(),
        axes,
        rate,
    )
    .with_safety(cfg.safety.clone(), maneuver.clone());
    let start = match start {
        Some(c) => Some(prepare_start(cfg, &maneuver, c)?),
        None => None,
    };
    if let Some(c) = &start {
        controller.start_from(c)?;
        learner.start_from(c);
    }
    if let Some(m) = model {
        learner.start_model(m);
    }
    // The mission ends itself at its time limit (and lands); this bound only
    // stops a run whose landing never completes.
    // (In process the take-off comes within the first second.)
    let limit = mission_time_limit(cfg, maneuver.period()).0 + LANDING_ALLOWANCE_S;
    let mut out = RunOutput {
        records: Vec::new(),
        statuses: Vec::new(),
        final_correction: start.unwrap_or_default(),
        ticks: 0,
        sim_time_s: 0.0,
        finished: false,
        transitions: Vec::new(),
        outcome: None,
        preflight: PreflightChecks::default(),
        estimates: Default::default(),
    };
    let mut tick = 0u64;
    loop {
        let t = tick_time(tick, rate);
        if t > limit || monitor.stop_requested() {
            break;
        }
        let truth = plant.state_sample(tick, t);
        let sample = mocap.on_truth(&truth);
        let est = observer.on_mocap(&sample);
        if let Some(b) = controller.begin_tick(&est) {
            let verdict = learner.on_period_end(&b);
            if let Some(c) = verdict.correction {
                monitor.on_correction(&c);
                controller.install(&c)?;
                out.final_correction = c;
            }
            for chunk in &verdict.identification {
                monitor.on_identification(chunk);
            }
            controller.on_status(&verdict.status);
            monitor.on_status(&verdict.status);
            if verdict.status.has(Event::Measured) {
                out.records
                    .push(IterationRecord::from_status(&verdict.status));
            }
            out.statuses.push(verdict.status);
            out.finished |= verdict.status.has(Event::Finished);
        }
        if let Some(tr) = controller.transition() {
            monitor.on_transition(&tr);
            out.transitions.push(tr);
        }
        let (cmd, sp) = controller.finish_tick();
        learner.on_sample(&sp);
        observer.on_command(&cmd);
        monitor.on_tick(&TickRecord {
            truth: &truth,
            mocap: &sample,
            estimate: &est,
            command: &cmd,
            setpoint: &sp,
        });
        plant.apply(&cmd);
        plant.advance(dt);
        tick += 1;
        if controller.mission().phase() == Phase::Landed {
            out.outcome = controller.mission().outcome();
            break;
        }
    }
    out.ticks = tick;
    out.sim_time_s = tick_time(tick, rate);
    out.preflight = controller.preflight();
    if let Some(id) = learner.identifier() {
        out.estimates = [0, 1, 2].map(|axis| id.estimates(axis).to_vec());
    }
    Ok(out)
}

/// Checks a loaded correction and moves it by (29) to the schedule's first λ.
pub fn prepare_start(
    cfg: &Config,
    maneuver: &Maneuver,
    c: &Correction,
) -> Result<Correction, ExperimentError> {
    check_corrections(cfg, maneuver, c)?;
    let lambda0 = cfg.experiment.schedule().levels[0].lambda;
    let spectrum = crate::learning::transfer_speed(
        &spectrum_of(c),
        c.lambda,
        lambda0,
        maneuver.period(),
        &cfg.controller.axes(),
    );
    // The same bounds as every update of learning: a start the learner could
    // never have produced is refused, not flown clamped at the volume wall.
    cfg.safety
        .check_correction(&spectrum, maneuver, lambda0)
        .map_err(|e| ExperimentError::Corrections(format!("at λ = {lambda0}: {e}")))?;
    let mut out = crate::learning::correction_sample(&spectrum, 0, 0, lambda0, maneuver.period());
    out.header = c.header;
    Ok(out)
}

/// Refuses a corrections sample made for another maneuver period or harmonic count.
pub fn check_corrections(
    cfg: &Config,
    maneuver: &Maneuver,
    c: &Correction,
) -> Result<(), ExperimentError> {
    if c.harmonics as usize != cfg.learning.harmonics {
        return Err(ExperimentError::Corrections(format!(
            "made with {} harmonics, this experiment uses learning.harmonics = {}",
            c.harmonics, cfg.learning.harmonics
        )));
    }
    let expected = maneuver.period() / c.lambda;
    if c.lambda.is_nan() || c.lambda <= 0.0 || (expected - c.period_s).abs() > 1e-6 * expected {
        return Err(ExperimentError::Corrections(format!(
            "made for a maneuver of period {:.6} s at λ = {}, this maneuver's is {:.6} s",
            c.period_s, c.lambda, expected
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Vec3;

    #[test]
    fn latency_compensation_predicts_with_the_commands_in_flight() {
        let cfg = Config::from_toml("[controller]\nlatency_compensation_s = 0.02\n", "t").unwrap();
        let eight = Maneuver::design(&cfg.maneuver).unwrap();
        let mut stage = ControllerStage::new(&cfg, eight).unwrap();
        // Four commands 5 ms apart, sent at 0.98–0.995 s: they act over 1.0–1.02 s.
        let t = 1.0;
        for i in 0..4 {
            let thrust = if i < 2 { GRAVITY } else { GRAVITY + 2.0 };
            stage
                .sent
                .push_back((t - 0.02 + 0.005 * i as f64, thrust, Vec3::zeros()));
        }
        let (p, v, r) = stage.predict(
            t,
            0.02,
            Vec3::new(0.0, 0.0, 1.0),
            Vec3::new(1.0, 0.0, 0.0),
            crate::math::Quat::identity(),
        );
        // 10 ms at hover thrust, then 10 ms at +2 m/s² (the last command lasts until t + d).
        assert!((p.x - 0.02).abs() < 1e-12, "{p:?}");
        assert!(
            (p.z - (1.0 + 0.5 * 2.0 * 0.01 * 0.01)).abs() < 1e-12,
            "{p:?}"
        );
        assert!((v.z - 0.02).abs() < 1e-12 && r == Mat3::identity(), "{v:?}");
    }

    #[test]
    fn saturation_flags_name_the_bounds_hit() {
        let cfg = ControllerConfig::default();
        let free = ControlOutput {
            thrust: 12.0,
            body_rates: Vec3::new(1.0, -1.0, 0.0),
            desired_acceleration: Vec3::new(1.0, 0.0, 2.2),
        };
        assert_eq!(saturation_flags(&free, &cfg), 0);
        let wmax = cfg.rate_max_dps.to_radians();
        let hit = ControlOutput {
            thrust: cfg.thrust_max_mps2,
            body_rates: Vec3::new(0.0, -wmax, 0.0),
            // Horizontal 19.5 of 20 m/s²: sin⁻¹ 0.975 ≈ 77° > 75°.
            desired_acceleration: Vec3::new(19.5, 0.0, 0.0),
        };
        assert_eq!(
            saturation_flags(&hit, &cfg),
            SetpointSample::SATURATED_THRUST
                | SetpointSample::SATURATED_TILT
                | SetpointSample::SATURATED_RATE_Y
        );
    }
}
