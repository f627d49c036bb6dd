//! The samples exchanged between the processes, defined once.
//!
//! Every message is `#[repr(C)]`, fixed size, heap free and [`ZeroCopySend`], so
//! iceoryx2 can hand it from one process to the next without copying. Each type
//! name carries a version (`….v1`): two builds with different layouts refuse to
//! connect instead of misreading each other's memory.
//!
//! Conventions: the world frame is right-handed with z up (m); the body frame
//! has z along the thrust axis; quaternions are `[w, x, y, z]`, body to world.
//! Every sample starts with a [`Header`] that carries the capture time of the
//! motion-capture sample it derives from, so latency can be measured end to end.
// The derive emits `unsafe impl ZeroCopySend`; this is the one place it is allowed.
#![allow(unsafe_code)]

use crate::math::{Quat, Vec3};
use iceoryx2::prelude::ZeroCopySend;

/// Largest Fourier order N a [`Correction`] or [`LearnerStatus`] can carry.
pub const MAX_HARMONICS: usize = 32;

/// Common header of every sample.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct Header {
    /// Sequence number of this sample on its service, from 0.
    pub seq: u64,
    /// Control tick this sample belongs to (tick k is at `k / control_rate_hz` s).
    pub tick: u64,
    /// Experiment time of the sample, s (simulated time in lockstep, time since
    /// start in real time).
    pub time_s: f64,
    /// Experiment time at which the motion-capture frame this sample derives
    /// from was captured, s; `NaN` if none.
    pub capture_time_s: f64,
    /// Monotonic clock (`CLOCK_MONOTONIC`, ns) when the originating mocap sample
    /// was published; 0 when unknown (lockstep runs).
    pub origin_mono_ns: u64,
    /// Monotonic clock (ns) when this sample was published; 0 in lockstep runs.
    pub publish_mono_ns: u64,
}

impl Header {
    /// A header for tick `tick` at experiment time `time_s`, derived from the
    /// mocap frame captured at `capture_time_s`.
    pub fn new(seq: u64, tick: u64, time_s: f64, capture_time_s: f64) -> Self {
        Self {
            seq,
            tick,
            time_s,
            capture_time_s,
            origin_mono_ns: 0,
            publish_mono_ns: 0,
        }
    }
}

/// Converts a `[f64; 3]` field to a vector.
pub fn vec3(a: [f64; 3]) -> Vec3 {
    Vec3::new(a[0], a[1], a[2])
}

/// Converts a vector to a `[f64; 3]` field.
pub fn arr3(v: &Vec3) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// Converts a `[w, x, y, z]` field to a unit quaternion (renormalised).
pub fn quat(a: [f64; 4]) -> Quat {
    Quat::from_quaternion(nalgebra::Quaternion::new(a[0], a[1], a[2], a[3]))
}

/// Converts a unit quaternion to a `[w, x, y, z]` field.
pub fn arr4(q: &Quat) -> [f64; 4] {
    [q.w, q.i, q.j, q.k]
}

/// True when every value is finite.
pub fn all_finite(values: &[f64]) -> bool {
    values.iter().all(|v| v.is_finite())
}

/// Ground truth of the simulated vehicle (published by `plant-sim`), or the
/// vehicle's own report (hardware bridge).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quad_ilc::VehicleState.v1")]
pub struct VehicleState {
    /// Header; `time_s` is the time of this state.
    pub header: Header,
    /// Position in the world frame, m.
    pub position: [f64; 3],
    /// Velocity in the world frame, m/s.
    pub velocity: [f64; 3],
    /// Attitude, body to world, `[w, x, y, z]`.
    pub attitude: [f64; 4],
    /// Actual body rates, rad/s.
    pub body_rates: [f64; 3],
    /// Actual mass-normalised collective thrust, m/s².
    pub thrust_mps2: f64,
    /// 1 while the vehicle runs its own failsafe (stale commands), else 0.
    pub failsafe: u32,
    /// Reserved, 0.
    pub reserved: u32,
}

/// A sample whose contents a consumer must not use, and why.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct Malformed(pub &'static str);

/// One motion-capture frame (published by `mocap-feed`).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quad_ilc::MocapSample.v1")]
pub struct MocapSample {
    /// Header; `capture_time_s` is when the cameras captured this frame, and
    /// `time_s` when it was delivered.
    pub header: Header,
    /// Frame number of the motion-capture system.
    pub frame: u64,
    /// Measured position in the world frame, m.
    pub position: [f64; 3],
    /// Measured attitude, body to world, `[w, x, y, z]`.
    pub attitude: [f64; 4],
    /// 1 if the rigid body was tracked in this frame, 0 if tracking was lost.
    pub tracked: u32,
    /// Reserved, 0.
    pub reserved: u32,
}

impl MocapSample {
    /// Position and attitude are finite (whether tracked or not).
    pub fn is_finite(&self) -> bool {
        all_finite(&self.position) && all_finite(&self.attitude)
    }

    /// A tracked frame with a finite pose: a measurement to incorporate.
    pub fn is_usable(&self) -> bool {
        self.tracked == 1 && self.is_finite()
    }
}

/// Output of the Luenberger observer (published by `observer`).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quad_ilc::StateEstimate.v1")]
pub struct StateEstimate {
    /// Header; `time_s` is the time the estimate refers to.
    pub header: Header,
    /// Estimated position, world frame, m.
    pub position: [f64; 3],
    /// Estimated velocity, world frame, m/s.
    pub velocity: [f64; 3],
    /// Estimated attitude, body to world, `[w, x, y, z]`.
    pub attitude: [f64; 4],
    /// Time since the last mocap frame was incorporated, s.
    pub measurement_age_s: f64,
    /// 1 when the estimate is older than the observer's staleness limit.
    pub stale: u32,
    /// 1 once at least one measurement has been incorporated.
    pub initialised: u32,
}

impl StateEstimate {
    /// Position, velocity and attitude are finite.
    pub fn is_finite(&self) -> bool {
        all_finite(&self.position) && all_finite(&self.velocity) && all_finite(&self.attitude)
    }

    /// Initialised, fresh and finite: good enough to control on.
    pub fn is_usable(&self) -> bool {
        self.initialised == 1 && self.stale == 0 && self.is_finite()
    }
}

/// Command to the vehicle (published by `controller`).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quad_ilc::Command.v1")]
pub struct Command {
    /// Header; `time_s` is the tick the command is for.
    pub header: Header,
    /// Mass-normalised collective thrust, m/s² (eq. 6, clamped to eq. 3).
    pub thrust_mps2: f64,
    /// Body rates ω_x, ω_y, ω_z, rad/s (eq. 9 and the heading loop, clamped to eq. 4).
    pub body_rates: [f64; 3],
    /// Position set point p̂ this command tracks, m (used by the `nominal` plant).
    pub setpoint_position: [f64; 3],
    /// Time derivative of the set point, m/s (used by the `nominal` plant).
    pub setpoint_velocity: [f64; 3],
    /// 1 when the controller runs its fallback (stale estimate), else 0.
    pub fallback: u32,
    /// Reserved, 0.
    pub reserved: u32,
}

impl Command {
    /// Thrust, body rates and set point (position and velocity) are finite.
    /// A consumer applies no part of a command that is not.
    pub fn is_finite(&self) -> bool {
        self.thrust_mps2.is_finite()
            && all_finite(&self.body_rates)
            && all_finite(&self.setpoint_position)
            && all_finite(&self.setpoint_velocity)
    }
}

/// What the controller flew at one tick, for the learner (published by `controller`).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quad_ilc::SetpointSample.v2")]
pub struct SetpointSample {
    /// Header; `time_s` is the tick time.
    pub header: Header,
    /// Index of the maneuver period this tick belongs to, from 0.
    pub period_index: u64,
    /// Iteration of the correction in force (0: none).
    pub correction_iteration: u64,
    /// Start time of the current period, s.
    pub period_start_s: f64,
    /// Time since the start of the period, s, in `[0, T/λ)`.
    pub time_in_period_s: f64,
    /// Speed factor λ of this period (eqs. 25–27), typically 0.5–1.
    pub lambda: f64,
    /// Nominal trajectory p*(λt), m.
    pub nominal_position: [f64; 3],
    /// Set point p̂ = p*(λt) + p̄(t), m.
    pub setpoint_position: [f64; 3],
    /// Filtered (observer) position used by the controller at this tick, m.
    pub measured_position: [f64; 3],
    /// 1 if `measured_position` is backed by a recent mocap frame.
    pub measured_valid: u32,
    /// Which bounds (3)–(4) the command of this tick hit: a bit set of
    /// [`SetpointSample::SATURATED_THRUST`] and friends; 0 when none. (Was
    /// reserved: senders that do not know it send 0.)
    pub reserved: u32,
    /// Flight phase of this tick, [`crate::mission::Phase::code`] (4: learning,
    /// the only phase the learner measures; the period fields count learning
    /// periods and hold their last values outside it).
    pub phase: u32,
    /// Weight of the learnt correction in the set point, 0–1 (it fades in with
    /// the entry and out with the exit).
    pub correction_weight: f32,
}

impl SetpointSample {
    /// The thrust command was clamped to a_max or a_min of (3).
    pub const SATURATED_THRUST: u32 = 1;
    /// The commanded tilt was limited (`controller.tilt_max_deg`).
    pub const SATURATED_TILT: u32 = 2;
    /// ω_x was clamped to ω_max of (4).
    pub const SATURATED_RATE_X: u32 = 4;
    /// ω_y was clamped to ω_max of (4).
    pub const SATURATED_RATE_Y: u32 = 8;
    /// ω_z was clamped to ω_max of (4).
    pub const SATURATED_RATE_Z: u32 = 16;

    /// `measured_position` is backed by a recent mocap frame and finite.
    pub fn has_measurement(&self) -> bool {
        self.measured_valid == 1 && all_finite(&self.measured_position)
    }
}

/// A change of flight phase (published by `controller` on `mission/status` at
/// each transition; a run starts in preflight).
///
/// Codes: `phase`/`from_phase` are [`crate::mission::Phase::code`]s, `reason` a
/// [`crate::mission::TransitionReason`] code and `abort` an
/// [`crate::mission::AbortReason`] code (0: none); [`crate::mission`] converts.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quad_ilc::MissionStatus.v1")]
pub struct MissionStatus {
    /// Header; `time_s` is the tick of the transition.
    pub header: Header,
    /// Phase entered.
    pub phase: u32,
    /// Phase left (equal to `phase` in the first status of a run).
    pub from_phase: u32,
    /// Why: a transition-reason code.
    pub reason: u32,
    /// The mission's (first) abort reason so far, an abort-reason code; 0: none.
    pub abort: u32,
    /// The abort's measured value (error m, coordinate m, age s, timeout s).
    pub abort_value: f64,
    /// The abort's bound (m or s), or the axis (0 x, 1 y, 2 z) of a volume
    /// abort; with outcome 3, the time limit, s.
    pub abort_limit: f64,
    /// 0 while flying, 1 landed after the whole mission, 2 landed after an
    /// abort, 3 ended by the run's time limit (landed, or never took off).
    pub outcome: u32,
    /// Always 0.
    pub reserved: u32,
}

/// An operator's request to the mission (published by the launcher or
/// `quad-ilc ctl` on `operator/command`).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quad_ilc::OperatorRequest.v1")]
pub struct OperatorRequest {
    /// Header; `time_s` is the sender's wall-clock time since its start, s.
    pub header: Header,
    /// 1 start, 2 abort, 3 land ([`OperatorRequest::START`] …).
    pub command: u32,
    /// Always 0.
    pub reserved: u32,
}

impl OperatorRequest {
    /// Start the mission.
    pub const START: u32 = 1;
    /// Abort: stop, hold, land.
    pub const ABORT: u32 = 2;
    /// Leave the maneuver and land.
    pub const LAND: u32 = 3;
}

/// Marks the end of a maneuver period (published by `controller` at the boundary).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quad_ilc::PeriodBoundary.v1")]
pub struct PeriodBoundary {
    /// Header; `time_s` is the first tick of the new period.
    pub header: Header,
    /// Index of the period that just ended.
    pub ended_period: u64,
    /// Exact end time of that period, s.
    pub boundary_time_s: f64,
}

/// A learnt set-point correction p̄ as Fourier coefficients (published by `learner`).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quad_ilc::Correction.v1")]
pub struct Correction {
    /// Header.
    pub header: Header,
    /// Learning iteration that produced it (1 for the first update).
    pub iteration: u64,
    /// First period index at which it applies.
    pub apply_from_period: u64,
    /// Speed factor λ of the periods it applies to.
    pub lambda: f64,
    /// Period T/λ of those periods, s.
    pub period_s: f64,
    /// Fourier order N (coefficients 0..=N are meaningful).
    pub harmonics: u32,
    /// Reserved, 0.
    pub reserved: u32,
    /// Real parts of P̄(kΩ0), per harmonic k and axis, m.
    pub coefficients_re: [[f64; 3]; MAX_HARMONICS + 1],
    /// Imaginary parts of P̄(kΩ0), per harmonic k and axis, m.
    pub coefficients_im: [[f64; 3]; MAX_HARMONICS + 1],
}

impl Correction {
    /// Checks what a consumer relies on: at most [`MAX_HARMONICS`] harmonics,
    /// λ finite and positive, every coefficient finite.
    pub fn validate(&self) -> Result<(), Malformed> {
        if self.harmonics as usize > MAX_HARMONICS {
            return Err(Malformed("more harmonics than MAX_HARMONICS"));
        }
        if !(self.lambda.is_finite() && self.lambda > 0.0) {
            return Err(Malformed("lambda is not a positive finite number"));
        }
        let finite = self
            .coefficients_re
            .iter()
            .chain(self.coefficients_im.iter())
            .all(|k| all_finite(k));
        if !finite {
            return Err(Malformed("a coefficient is not finite"));
        }
        Ok(())
    }
}

impl Default for Correction {
    fn default() -> Self {
        Self {
            header: Header::default(),
            iteration: 0,
            apply_from_period: 0,
            lambda: 1.0,
            period_s: 0.0,
            harmonics: 0,
            reserved: 0,
            coefficients_re: [[0.0; 3]; MAX_HARMONICS + 1],
            coefficients_im: [[0.0; 3]; MAX_HARMONICS + 1],
        }
    }
}

/// Estimates Ĝ(ω) one [`IdentificationChunk`] carries at most.
pub const IDENTIFICATION_CHUNK: usize = 32;

/// Part of the identified closed loop of one axis (`learning.model =
/// "identified"`, [`crate::identification`]), published by `learner` after
/// each measured iteration, before that period's [`LearnerStatus`].
///
/// An axis's estimates, sorted by frequency, travel in chunks of at most
/// [`IDENTIFICATION_CHUNK`]: estimates `first .. first + count` of `total`
/// (one chunk with `total = 0` for an axis without any). The chunks of x, y
/// and z with the same `iteration` are the whole identification state, with
/// the axis's fit repeated in each; the run's `corrections.toml` saves the
/// last complete one (`[[estimate]]` tables).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quad_ilc::IdentificationChunk.v1")]
pub struct IdentificationChunk {
    /// Header; `tick` is the period boundary's (that of the status after it).
    pub header: Header,
    /// Learning iteration whose measurement the estimates include.
    pub iteration: u64,
    /// Axis: 0 x, 1 y, 2 z.
    pub axis: u32,
    /// Index of this chunk's first estimate among the axis's.
    pub first: u32,
    /// Estimates in this chunk, 0..=[`IDENTIFICATION_CHUNK`].
    pub count: u32,
    /// Estimates of the axis in all chunks of this iteration.
    pub total: u32,
    /// Frequency ω of each estimate, rad/s (0: the DC term), increasing.
    pub omega_radps: [f64; IDENTIFICATION_CHUNK],
    /// Real part of Ĝ(ω) (set point to position, dimensionless; ≈ 1 at low ω).
    pub g_re: [f64; IDENTIFICATION_CHUNK],
    /// Imaginary part of Ĝ(ω).
    pub g_im: [f64; IDENTIFICATION_CHUNK],
    /// Precision of Ĝ(ω), 1/E|G − Ĝ|² (dimensionless; ≈ 10–10⁴).
    pub precision: [f64; IDENTIFICATION_CHUNK],
    /// The prior's precision at ω, the floor of `precision`.
    pub prior_precision: [f64; IDENTIFICATION_CHUNK],
    /// Observations the estimate took.
    pub observations: [u32; IDENTIFICATION_CHUNK],
    /// The axis's fitted time constant τ, s (nominal before a fit; ≈ 0.2–0.5).
    pub model_tau_s: f64,
    /// The axis's fitted damping ratio ζ (≈ 0.5–1.2).
    pub model_zeta: f64,
    /// The axis's fitted pure delay d, s (≈ 0–0.1).
    pub model_delay_s: f64,
    /// ±2σ half-widths of (τ s, ζ, d s); 0 while not fitted.
    pub model_ci: [f64; 3],
    /// Estimates the fit used (0: the nominal model, not fitted).
    pub model_points: u32,
    /// Reserved, 0.
    pub reserved: u32,
}

impl Default for IdentificationChunk {
    fn default() -> Self {
        Self {
            header: Header::default(),
            iteration: 0,
            axis: 0,
            first: 0,
            count: 0,
            total: 0,
            omega_radps: [0.0; IDENTIFICATION_CHUNK],
            g_re: [0.0; IDENTIFICATION_CHUNK],
            g_im: [0.0; IDENTIFICATION_CHUNK],
            precision: [0.0; IDENTIFICATION_CHUNK],
            prior_precision: [0.0; IDENTIFICATION_CHUNK],
            observations: [0; IDENTIFICATION_CHUNK],
            model_tau_s: 0.0,
            model_zeta: 0.0,
            model_delay_s: 0.0,
            model_ci: [0.0; 3],
            model_points: 0,
            reserved: 0,
        }
    }
}

impl IdentificationChunk {
    /// Checks what a consumer relies on: axis 0–2, `count` within the chunk
    /// and `first + count` within `total`.
    pub fn validate(&self) -> Result<(), Malformed> {
        if self.axis > 2 {
            return Err(Malformed("axis is not 0, 1 or 2"));
        }
        if self.count as usize > IDENTIFICATION_CHUNK {
            return Err(Malformed("count exceeds IDENTIFICATION_CHUNK"));
        }
        if self.first as u64 + self.count as u64 > self.total as u64 {
            return Err(Malformed("first + count exceeds total"));
        }
        Ok(())
    }
}

/// Something that happened in a period, as reported by a [`LearnerStatus`].
///
/// On the wire the events of a period are the bit set `LearnerStatus::events`
/// (a `u32`); the discriminant of each variant is its bit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum Event {
    /// A measurement of an iteration completed with this period.
    Measured = 1,
    /// A new correction was published with this period.
    Updated = 2,
    /// The measurement was discarded (too many missing samples).
    Discarded = 4,
    /// λ changed and the correction was transferred by eq. (29).
    SpeedChanged = 8,
    /// The experiment's schedule is complete.
    Finished = 16,
    /// The divergence guard rolled back to the last good correction and reduced
    /// the step, or the identified learner's trust region rejected the step
    /// just flown and stepped again, shorter, from the correction before it.
    RolledBack = 32,
    /// An update was clipped to the correction and flight-volume bounds.
    Clipped = 64,
    /// Saturation dominated the measured error: `saturated_error_share` above
    /// `learning.saturation_dominated_share`; the LTI model (10) did not hold.
    Saturated = 128,
}

impl Event {
    /// Every event, in bit order.
    pub const ALL: [Event; 8] = [
        Event::Measured,
        Event::Updated,
        Event::Discarded,
        Event::SpeedChanged,
        Event::Finished,
        Event::RolledBack,
        Event::Clipped,
        Event::Saturated,
    ];

    /// The event's bit in `LearnerStatus::events`.
    pub const fn bit(self) -> u32 {
        self as u32
    }
}

/// What the learner concluded about one period (published by `learner`, one per period).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quad_ilc::LearnerStatus.v3")]
pub struct LearnerStatus {
    /// Header.
    pub header: Header,
    /// The period this verdict is about.
    pub period_index: u64,
    /// Index of the measured iteration (0: no correction), valid when `measured` is 1.
    pub iteration: u64,
    /// What happened: a bit set of [`Event`]s (test with [`LearnerStatus::has`]).
    pub events: u32,
    /// Fourier order N.
    pub harmonics: u32,
    /// Speed factor λ of the measured iteration.
    pub lambda: f64,
    /// Period T/λ, s.
    pub period_s: f64,
    /// Step size γ applied to this iteration's error (eq. 30 or constant).
    pub step_size: f64,
    /// Norm over the three axes of |E(kΩ0)|, k = 0..=N, m.
    pub coefficient_norms: [f64; MAX_HARMONICS + 1],
    /// Peak position error norm over the measured period(s), m.
    pub peak_error_m: f64,
    /// RMS position error norm over the measured period(s), m.
    pub rms_error_m: f64,
    /// Samples used in the measurement.
    pub samples_used: u32,
    /// Samples missing (dropouts) in the measurement.
    pub samples_missing: u32,
    /// Samples of the measurement whose thrust command saturated (3).
    pub saturated_thrust: u32,
    /// Samples of the measurement whose commanded tilt was limited.
    pub saturated_tilt: u32,
    /// Samples of the measurement whose ω_x, ω_y, ω_z command saturated (4).
    pub saturated_rates: [u32; 3],
    /// Updates clipped to the correction and flight-volume bounds so far (this run).
    pub clipped_total: u32,
    /// Rollbacks so far (this run): of the divergence guard, and of the
    /// identified learner's trust region (a step it rejected, flown again
    /// shorter from the correction before it; `learning.identification.trust_region`).
    pub rolled_back_total: u32,
    /// 1 if the z-axis update of this iteration was withheld because thrust
    /// saturation dominated its error (`learning.saturation_rule = "hold-z"`).
    pub z_update_held: u32,
    /// Share of the squared position error of the measurement accumulated while
    /// (or within `learning.saturation_hold_s` after) any command saturated, 0–1.
    pub saturated_error_share: f64,
    /// The same share for thrust saturation alone, 0–1.
    pub thrust_saturated_error_share: f64,
    /// The model (19) inverted: 0 the nominal G of (18), 1 identified
    /// (`learning.model = "identified"`; the fields below are then its fit).
    pub model: u32,
    /// Identified estimates the fit of each axis used (0: not fitted yet).
    pub model_points: [u32; 3],
    /// Fitted closed-loop time constant τ per axis, s (typically 0.2–0.5).
    pub model_tau_s: [f64; 3],
    /// Fitted damping ratio ζ per axis (typically 0.5–1).
    pub model_zeta: [f64; 3],
    /// Fitted pure delay d per axis, s (typically 0–0.1).
    pub model_delay_s: [f64; 3],
    /// ±2σ half-widths of (τ s, ζ, d s) per axis: `model_ci[axis]`.
    pub model_ci: [[f64; 3]; 3],
}

impl LearnerStatus {
    /// True if `event` happened in this period.
    pub fn has(&self, event: Event) -> bool {
        self.events & event.bit() != 0
    }

    /// Records that `event` happened in this period.
    pub fn insert(&mut self, event: Event) {
        self.events |= event.bit();
    }

    /// The events of this period, in [`Event::ALL`] order.
    pub fn event_list(&self) -> impl Iterator<Item = Event> + '_ {
        Event::ALL.into_iter().filter(|e| self.has(*e))
    }
}

impl Default for LearnerStatus {
    fn default() -> Self {
        Self {
            header: Header::default(),
            period_index: 0,
            iteration: 0,
            events: 0,
            harmonics: 0,
            lambda: 1.0,
            period_s: 0.0,
            step_size: 0.0,
            coefficient_norms: [0.0; MAX_HARMONICS + 1],
            peak_error_m: 0.0,
            rms_error_m: 0.0,
            samples_used: 0,
            samples_missing: 0,
            saturated_thrust: 0,
            saturated_tilt: 0,
            saturated_rates: [0; 3],
            clipped_total: 0,
            rolled_back_total: 0,
            z_update_held: 0,
            saturated_error_share: 0.0,
            thrust_saturated_error_share: 0.0,
            model: 0,
            model_points: [0; 3],
            model_tau_s: [0.0; 3],
            model_zeta: [0.0; 3],
            model_delay_s: [0.0; 3],
            model_ci: [[0.0; 3]; 3],
        }
    }
}

/// The state of the link to a real vehicle (published by `mavlink-bridge` on
/// `vehicle/link`, at every state change and at least at 10 Hz).
///
/// Counters count from the bridge's start. Attitude and rates are the vehicle's
/// own report converted to the project's frames (world z up, body FLU).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quad_ilc::VehicleLink.v1")]
pub struct VehicleLink {
    /// Header; `time_s` is the time since the bridge started, s.
    pub header: Header,
    /// Heartbeats received from the vehicle (its system and component id only).
    pub heartbeats: u64,
    /// Controller commands received.
    pub commands_received: u64,
    /// `SET_ATTITUDE_TARGET` setpoints sent.
    pub setpoints_sent: u64,
    /// Messages ignored because of their sender's system or component id.
    pub ignored_messages: u64,
    /// Times the bridge entered its failsafe (stale commands).
    pub failsafe_count: u64,
    /// Time since the last vehicle heartbeat, s; −1 before the first.
    pub heartbeat_age_s: f64,
    /// Age of the latest controller command, s; −1 before the first.
    pub command_age_s: f64,
    /// Attitude reported by the vehicle, body to world, `[w, x, y, z]`.
    pub attitude: [f64; 4],
    /// Body rates reported by the vehicle, rad/s (FLU).
    pub body_rates: [f64; 3],
    /// PX4 custom mode of the last heartbeat (main mode in bits 16–23, sub mode in 24–31).
    pub custom_mode: u32,
    /// MAVLink base-mode flags of the last heartbeat.
    pub base_mode: u32,
    /// `MAV_STATE` of the last heartbeat.
    pub system_status: u32,
    /// 1 if the vehicle reports itself armed.
    pub armed: u32,
    /// 1 if the vehicle reports PX4's OFFBOARD mode.
    pub offboard: u32,
    /// What the bridge is doing: one of [`VehicleLink::STATE_WAITING`] and friends.
    pub state: u32,
    /// Command id of the last `COMMAND_ACK` received (0: none).
    pub last_ack_command: u32,
    /// `MAV_RESULT` of the last `COMMAND_ACK` received.
    pub last_ack_result: u32,
}

impl VehicleLink {
    /// Waiting for the vehicle's first heartbeat.
    pub const STATE_WAITING: u32 = 0;
    /// Link up, no fresh controller command: nothing streamed.
    pub const STATE_IDLE: u32 = 1;
    /// Streaming setpoints from fresh controller commands.
    pub const STATE_STREAMING: u32 = 2;
    /// Commands went stale: streaming stopped, safe mode commanded.
    pub const STATE_FAILSAFE: u32 = 3;
    /// The vehicle's heartbeat was lost: the bridge stops (exit status 3).
    pub const STATE_LINK_LOST: u32 = 4;
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, offset_of, size_of};

    #[test]
    fn learner_status_v3_has_no_padding() {
        // The v2 fields follow `samples_missing` as eight u32 and two f64, the
        // v3 fields (the identified model) as four u32 and eighteen f64; a
        // reader of the type name can rely on this layout (no implicit padding).
        assert_eq!(align_of::<LearnerStatus>(), 8);
        let after = offset_of!(LearnerStatus, samples_missing) + 4;
        assert_eq!(offset_of!(LearnerStatus, saturated_thrust), after);
        assert_eq!(offset_of!(LearnerStatus, saturated_error_share), after + 32);
        let v3 = offset_of!(LearnerStatus, thrust_saturated_error_share) + 8;
        assert_eq!(offset_of!(LearnerStatus, model), v3);
        assert_eq!(offset_of!(LearnerStatus, model_tau_s), v3 + 16);
        assert_eq!(size_of::<LearnerStatus>(), v3 + 16 + 18 * 8);
        assert_eq!(size_of::<SetpointSample>() % 8, 0);
    }

    #[test]
    fn identification_chunk_has_no_padding() {
        let arrays = offset_of!(IdentificationChunk, omega_radps);
        assert_eq!(arrays, size_of::<Header>() + 8 + 16);
        let fit = offset_of!(IdentificationChunk, model_tau_s);
        assert_eq!(fit, arrays + IDENTIFICATION_CHUNK * (5 * 8 + 4));
        assert_eq!(size_of::<IdentificationChunk>(), fit + 6 * 8 + 8);
        let bad = IdentificationChunk {
            first: 30,
            count: 3,
            total: 32,
            ..IdentificationChunk::default()
        };
        assert!(bad.validate().unwrap_err().0.contains("total"));
        let axis = IdentificationChunk {
            axis: 3,
            ..IdentificationChunk::default()
        };
        assert!(axis.validate().is_err());
        assert_eq!(IdentificationChunk::default().validate(), Ok(()));
    }

    #[test]
    fn events_are_bits_of_the_wire_field() {
        let mut s = LearnerStatus::default();
        assert!(Event::ALL.iter().all(|e| !s.has(*e)));
        s.insert(Event::Measured);
        s.insert(Event::Finished);
        assert_eq!(s.events, 1 | 16);
        assert!(s.has(Event::Measured) && s.has(Event::Finished));
        assert!(!s.has(Event::Updated));
        let list: Vec<Event> = s.event_list().collect();
        assert_eq!(list, [Event::Measured, Event::Finished]);
        // Distinct single bits, in order.
        for (i, e) in Event::ALL.iter().enumerate() {
            assert_eq!(e.bit(), 1 << i);
        }
    }

    #[test]
    fn command_checks_every_float() {
        let good = Command::default();
        assert!(good.is_finite());
        let mut c = good;
        c.thrust_mps2 = f64::NAN;
        assert!(!c.is_finite());
        let mut c = good;
        c.body_rates[2] = f64::INFINITY;
        assert!(!c.is_finite());
        let mut c = good;
        c.setpoint_position[0] = f64::NAN;
        assert!(!c.is_finite());
        let mut c = good;
        c.setpoint_velocity[1] = f64::NEG_INFINITY;
        assert!(!c.is_finite());
    }

    #[test]
    fn estimate_usable_needs_initialised_fresh_and_finite() {
        let good = StateEstimate {
            initialised: 1,
            ..StateEstimate::default()
        };
        assert!(good.is_usable());
        assert!(!StateEstimate::default().is_usable(), "not initialised");
        let stale = StateEstimate { stale: 1, ..good };
        assert!(stale.is_finite() && !stale.is_usable());
        let mut bad = good;
        bad.velocity[0] = f64::NAN;
        assert!(!bad.is_finite() && !bad.is_usable());
        let mut bad = good;
        bad.attitude[3] = f64::NAN;
        assert!(!bad.is_usable());
    }

    #[test]
    fn mocap_usable_needs_tracking_and_a_finite_pose() {
        let good = MocapSample {
            tracked: 1,
            attitude: [1.0, 0.0, 0.0, 0.0],
            ..MocapSample::default()
        };
        assert!(good.is_usable());
        let lost = MocapSample { tracked: 0, ..good };
        assert!(lost.is_finite() && !lost.is_usable());
        let mut bad = good;
        bad.position[1] = f64::NAN;
        assert!(!bad.is_finite() && !bad.is_usable());
    }

    #[test]
    fn setpoint_measurement_needs_the_flag_and_finite_values() {
        let good = SetpointSample {
            measured_valid: 1,
            ..SetpointSample::default()
        };
        assert!(good.has_measurement());
        assert!(!SetpointSample::default().has_measurement());
        let mut bad = good;
        bad.measured_position[0] = f64::INFINITY;
        assert!(!bad.has_measurement());
    }

    #[test]
    fn correction_validate_names_the_problem() {
        let good = Correction {
            harmonics: MAX_HARMONICS as u32,
            ..Correction::default()
        };
        assert_eq!(good.validate(), Ok(()));
        let many = Correction {
            harmonics: MAX_HARMONICS as u32 + 1,
            ..good
        };
        assert!(many.validate().unwrap_err().0.contains("harmonics"));
        for lambda in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let c = Correction { lambda, ..good };
            assert!(c.validate().unwrap_err().0.contains("lambda"), "{lambda}");
        }
        let mut c = good;
        c.coefficients_im[MAX_HARMONICS][2] = f64::NAN;
        assert!(c.validate().unwrap_err().0.contains("coefficient"));
    }
}
