//! The flight mission: from the ground into the periodic maneuver and back down.
//!
//! One pure state machine ([`Mission`], time as an argument) with the phases
//!
//! ```text
//! preflight → takeoff → hover → entry → learning → exit → hover → land → landed
//!                └──────┴───────┴────────┴─────────┴───────┴──────┴→ abort → land → landed
//! ```
//!
//! - **preflight**: waits until the mocap body is tracked and fresh, the estimate
//!   is initialised, the maneuver fits the flight volume, the vehicle link is
//!   healthy and (on hardware, [`MissionConfig::require_armed_offboard`]) the
//!   vehicle is armed in OFFBOARD and (with [`MissionConfig::require_operator_start`])
//!   the operator said start. The set point holds the vehicle's position.
//! - **takeoff**: a vertical climb to the maneuver's height over the take-off
//!   point, then (if the take-off point is not below it) a straight move to the
//!   start point `p*(0)`, each a [`profile::SmoothMove`] with speed and
//!   acceleration limits and continuous acceleration and jerk.
//! - **hover**: holds its point until the position error and speed stay below
//!   their thresholds for the dwell time.
//! - **entry**: the time warp `p*(s(t))` with `ṡ` ramping from 0 to λ
//!   ([`warp`]), checked against (3)–(4) and lengthened until feasible; the
//!   learnt correction fades in with weight `ṡ/λ`. The entry continues at λ up to
//!   the next period boundary of the maneuver (`s` a multiple of `T`), where
//!   **learning** starts: its first full period is iteration 0.
//! - **exit**: the mirror (`ṡ` → 0, the correction fades out), designed from
//!   wherever the maneuver is; then hover at the stop point, then **land**:
//!   a vertical descent to the take-off height, touchdown when height and
//!   vertical speed stay below their thresholds for a dwell; **landed** idles
//!   the motors and asks for a disarm.
//! - **abort** (operator abort, tracking error above its bound, set point
//!   outside the flight volume, estimate stale beyond its limit, hover not
//!   settling): from any airborne phase, a feasible stop (on the maneuver: a
//!   warp ramp `ṡ → 0`; on a take-off or landing leg: a velocity ramp to rest),
//!   a timed hold at the stop point, then land. The first reason is kept and
//!   reported in the [`Outcome`].
//!
//! Corrections are blended ([`blend`]) at every switch. Each tick the
//! controller calls [`Mission::step`]; at a learning period boundary
//! ([`MissionOutput::boundary`]) it concludes the period in the learner and hands
//! its correction to [`Mission::apply_update`], which blends it in (and ramps
//! `ṡ` to a new λ) within the learner's settle periods, so the measured periods
//! (19) fly the new correction at constant `ṡ = λ` exactly as before.
//!
//! # One tick of the controller
//!
//! ```text
//! let out = mission.step(&MissionInput { operator, learning_finished, armed, offboard,
//!                                        ..MissionInput::from_estimate(&estimate) });
//! if let Some(b) = out.boundary {             // learning only
//!     let verdict = learner.on_period_end(&PeriodBoundary { ended_period: b.ended_period,
//!                                                           boundary_time_s: b.time_s, .. });
//!     if let Some(c) = verdict.correction {   // at this tick or, in real time, later
//!         mission.apply_update(t, CorrectionUpdate { spectrum: spectrum_of(&c),
//!             iteration: c.iteration, lambda: c.lambda }, learning.settle_periods)?;
//!     }
//! }
//! // fly out.setpoint.position (zero thrust while out.motors_idle); record
//! // out.phase; SetpointSample from mission.period_clock(t) (index, start_s,
//! // time_in_period_s, lambda, correction_iteration), nominal_position =
//! // out.reference.position, measured_valid only while out.measuring.
//! ```
//!
//! The take-off and landing legs run below the flight volume's floor (the
//! ground is outside it); the volume abort applies on the maneuver (entry,
//! learning, exit), where the set point must stay inside.

pub mod blend;
#[cfg(test)]
mod composition_tests;
mod phase;
pub mod profile;
#[cfg(test)]
mod scenario_tests;
mod status;
pub mod warp;

pub use phase::{
    AbortReason, Boundary, CorrectionUpdate, Mission, MissionInput, MissionOutput, OperatorCommand,
    Outcome, PeriodClock, Phase, PreflightChecks, Transition, TransitionReason,
};

use crate::validate::{check_ranges, ConfigError};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Why a mission could not be planned.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum MissionError {
    /// Invalid configuration.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// No ramp duration in the allowed range keeps the inputs within (3)–(4).
    #[error(
        "no feasible {what} ramp between {from_s:.3} s and {to_s:.3} s (the longest asks for \
         {max_thrust_mps2:.3} m/s² and {max_rate_dps:.1} °/s)"
    )]
    RampInfeasible {
        /// Which ramp ("entry", "exit", "abort", "speed change").
        what: &'static str,
        /// Shortest duration tried, s.
        from_s: f64,
        /// Longest duration allowed, s.
        to_s: f64,
        /// Largest thrust along the longest candidate, m/s².
        max_thrust_mps2: f64,
        /// Largest rate along the longest candidate, °/s.
        max_rate_dps: f64,
    },
    /// The request does not fit the phase the mission is in.
    #[error("{0}")]
    WrongPhase(&'static str),
}

/// `[mission]`: limits and thresholds of the flight phases.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MissionConfig {
    /// Largest climb speed during take-off, m/s (0.05–5; typically 0.5–1.5).
    pub takeoff_speed_mps: f64,
    /// Largest acceleration during take-off, m/s² (0.1–10; typically 1–3).
    pub takeoff_accel_mps2: f64,
    /// Largest descent speed during landing, m/s (0.05–3; typically 0.3–1).
    pub land_speed_mps: f64,
    /// Largest acceleration during landing, m/s² (0.1–10; typically 0.5–2).
    pub land_accel_mps2: f64,
    /// Hover counts as settled within this distance of its point, m (0.005–1;
    /// typically 0.05–0.2).
    pub hover_position_tolerance_m: f64,
    /// ... and below this speed, m/s (0.005–1; typically 0.05–0.2).
    pub hover_speed_tolerance_mps: f64,
    /// Time the hover must stay settled before the next phase, s (0–30; typically 1–3).
    pub hover_dwell_s: f64,
    /// A hover that has not settled after this long aborts, s (1–600; typically 10–30).
    pub hover_timeout_s: f64,
    /// Shortest entry ramp (ṡ from 0 to λ), s (0.1–60; typically 1–4). Lengthened
    /// until feasible.
    pub entry_duration_s: f64,
    /// Shortest exit ramp (ṡ from λ to 0), s (0.1–60; typically 1–4).
    pub exit_duration_s: f64,
    /// Shortest abort stop (ṡ to 0, or a leg's speed to 0), s (0.05–60; typically 0.5–2).
    pub abort_duration_s: f64,
    /// Longest ramp the feasibility search may choose, s (0.1–600; at least each
    /// of the shortest durations above; typically 10–30).
    pub max_ramp_duration_s: f64,
    /// Hold at the stop point after an abort before landing, s (0–60; typically 1–3).
    pub abort_hold_s: f64,
    /// Fraction of the learner's settle window (from the hand-over of a
    /// correction to the first period it measures) over which the correction is
    /// blended in and a change of λ ramped; the rest lets the closed loop settle
    /// on the final set point before (19) measures (0.1–1; typically 0.5–0.8).
    pub settle_blend_fraction: f64,
    /// Touchdown: height above the take-off point below this, m (0.005–0.5;
    /// typically 0.03–0.1).
    pub touchdown_height_m: f64,
    /// ... and vertical speed below this, m/s (0.01–1; typically 0.05–0.2).
    pub touchdown_speed_mps: f64,
    /// ... for this long, s (0–10; typically 0.2–1).
    pub touchdown_dwell_s: f64,
    /// Abort when the tracking error (estimate − nominal reference) exceeds this, m
    /// (0.05–100; above the maneuver's uncorrected peak error: about 2 m for
    /// the figure-eight at λ = 0.7, so typically 3).
    pub abort_error_m: f64,
    /// Abort in flight (and do not start) when the estimate has had no mocap frame
    /// for longer than this, s (0.005–5; typically 0.2–0.5; the controller's own
    /// fallback covers shorter gaps).
    pub estimate_stale_limit_s: f64,
    /// Preflight waits for the operator's start (real time); false: start implicit.
    pub require_operator_start: bool,
    /// Preflight waits for the vehicle to report armed and OFFBOARD (hardware).
    pub require_armed_offboard: bool,
}

impl Default for MissionConfig {
    fn default() -> Self {
        Self {
            takeoff_speed_mps: 1.0,
            takeoff_accel_mps2: 2.0,
            land_speed_mps: 0.5,
            land_accel_mps2: 1.0,
            hover_position_tolerance_m: 0.1,
            hover_speed_tolerance_mps: 0.1,
            hover_dwell_s: 1.0,
            hover_timeout_s: 20.0,
            entry_duration_s: 2.0,
            exit_duration_s: 2.0,
            abort_duration_s: 1.0,
            max_ramp_duration_s: 20.0,
            abort_hold_s: 2.0,
            settle_blend_fraction: 0.5,
            touchdown_height_m: 0.05,
            touchdown_speed_mps: 0.1,
            touchdown_dwell_s: 0.5,
            abort_error_m: 3.0,
            estimate_stale_limit_s: 0.3,
            require_operator_start: false,
            require_armed_offboard: false,
        }
    }
}

impl MissionConfig {
    /// Checks every field against its accepted range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_ranges!(self, "mission", {
            takeoff_speed_mps: 0.05, 5.0;
            takeoff_accel_mps2: 0.1, 10.0;
            land_speed_mps: 0.05, 3.0;
            land_accel_mps2: 0.1, 10.0;
            hover_position_tolerance_m: 0.005, 1.0;
            hover_speed_tolerance_mps: 0.005, 1.0;
            hover_dwell_s: 0.0, 30.0;
            hover_timeout_s: 1.0, 600.0;
            entry_duration_s: 0.1, 60.0;
            exit_duration_s: 0.1, 60.0;
            abort_duration_s: 0.05, 60.0;
            max_ramp_duration_s: 0.1, 600.0;
            abort_hold_s: 0.0, 60.0;
            settle_blend_fraction: 0.1, 1.0;
            touchdown_height_m: 0.005, 0.5;
            touchdown_speed_mps: 0.01, 1.0;
            touchdown_dwell_s: 0.0, 10.0;
            abort_error_m: 0.05, 100.0;
            estimate_stale_limit_s: 0.005, 5.0;
        });
        let shortest = self
            .entry_duration_s
            .max(self.exit_duration_s)
            .max(self.abort_duration_s);
        if self.max_ramp_duration_s < shortest {
            return Err(ConfigError::Invalid {
                key: "mission.max_ramp_duration_s".into(),
                reason: format!(
                    "must be at least the longest of entry_duration_s, exit_duration_s and \
                     abort_duration_s ({shortest} s)"
                ),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_unknown_keys_are_rejected() {
        MissionConfig::default().validate().unwrap();
        let c: MissionConfig = toml::from_str("takeoff_speed_mps = 0.5").unwrap();
        assert_eq!(c.takeoff_speed_mps, 0.5);
        assert_eq!(c.land_speed_mps, MissionConfig::default().land_speed_mps);
        assert!(toml::from_str::<MissionConfig>("takeof_speed_mps = 0.5").is_err());
    }

    #[test]
    fn out_of_range_values_name_their_key() {
        let c = MissionConfig {
            takeoff_accel_mps2: 0.0,
            ..Default::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.starts_with("mission.takeoff_accel_mps2 = 0 is out of range"),
            "{e}"
        );
        let c = MissionConfig {
            max_ramp_duration_s: 1.5,
            ..Default::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.starts_with("mission.max_ramp_duration_s must be at least"),
            "{e}"
        );
    }
}
