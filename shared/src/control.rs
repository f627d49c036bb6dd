//! The cascaded feedback controller of Section II-B, eqs. (5)–(9), with the
//! heading P-controller, its output clamped to (3)–(4).
//!
//! Position loop (5): each axis is shaped to a second-order system with time
//! constant τ_i and damping ζ_i. Note that (5) damps the vehicle's velocity, not
//! the velocity error: at speed the vehicle lags its set point, which is exactly
//! the repeatable error the learner removes. Thrust (6) enforces the vertical
//! acceleration; the reduced attitude loop (7)–(8) drives R13, R23 like a
//! first-order system with time constant τ_rp; (9) inverts the kinematics (2).

use crate::dynamics::AxisDynamics;
use crate::math::{Mat3, Vec3, GRAVITY};
use crate::validate::{check_ranges, ConfigError};
use serde::{Deserialize, Serialize};

/// Controller parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    /// Horizontal time constant τ_1 = τ_2, s. Typical 0.2–0.6.
    pub tau_xy_s: f64,
    /// Horizontal damping ratio ζ_1 = ζ_2. Typical 0.5–1.
    pub zeta_xy: f64,
    /// Vertical time constant τ_3, s. Typical 0.2–0.6.
    pub tau_z_s: f64,
    /// Vertical damping ratio ζ_3. Typical 0.5–1.
    pub zeta_z: f64,
    /// Attitude time constant τ_rp of (8), s; τ_rp ≪ τ_xy. Typical 0.02–0.1.
    pub tau_rp_s: f64,
    /// Heading P-gain, 1/s (ω_z = −k·ψ). Typical 1–5.
    pub yaw_gain_per_s: f64,
    /// Upper thrust bound a_max of (3) that commands are clamped to, m/s².
    pub thrust_max_mps2: f64,
    /// Lower thrust bound a_min of (3), m/s².
    pub thrust_min_mps2: f64,
    /// Body-rate bound ω_max of (4), °/s.
    pub rate_max_dps: f64,
    /// Largest commanded tilt, °: (R̂13, R̂23) of (7) is limited to sin of it.
    pub tilt_max_deg: f64,
    /// Command-latency compensation, s; 0: none (the default). With d > 0 the
    /// controller predicts the estimate d ahead with the commands it sent in the
    /// last d (eqs. 1–2 as a double integrator with the commanded thrust along
    /// the body z axis, attitude by the commanded rates) and evaluates the set
    /// point at t + d, so a command acts on the state and reference of the time
    /// it takes effect — a Smith predictor, as motion-capture labs use to hide
    /// their radio latency. Set it to the vehicle's command latency (the `paper`
    /// profile: 0.02). The learner still measures p(t) − p*(t). Typical 0–0.05.
    pub latency_compensation_s: f64,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            tau_xy_s: 0.35,
            zeta_xy: 0.7,
            tau_z_s: 0.3,
            zeta_z: 0.8,
            tau_rp_s: 0.04,
            yaw_gain_per_s: 2.0,
            thrust_max_mps2: 20.0,
            thrust_min_mps2: 0.5,
            rate_max_dps: 600.0,
            tilt_max_deg: 75.0,
            latency_compensation_s: 0.0,
        }
    }
}

impl ControllerConfig {
    /// Checks every field against its accepted range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_ranges!(self, "controller", {
            tau_xy_s: 0.01, 10.0;
            zeta_xy: 0.05, 5.0;
            tau_z_s: 0.01, 10.0;
            zeta_z: 0.05, 5.0;
            tau_rp_s: 0.001, 1.0;
            yaw_gain_per_s: 0.0, 100.0;
            thrust_max_mps2: GRAVITY, 200.0;
            thrust_min_mps2: 0.0, GRAVITY;
            rate_max_dps: 1.0, 10_000.0;
            tilt_max_deg: 1.0, 89.0;
            latency_compensation_s: 0.0, 0.5;
        });
        Ok(())
    }

    /// The nominal closed-loop parameters (τ_i, ζ_i) per axis, as used by (10) and (18).
    pub fn axes(&self) -> [AxisDynamics; 3] {
        let xy = AxisDynamics {
            tau: self.tau_xy_s,
            zeta: self.zeta_xy,
        };
        [
            xy,
            xy,
            AxisDynamics {
                tau: self.tau_z_s,
                zeta: self.zeta_z,
            },
        ]
    }
}

/// Output of one controller evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    /// Mass-normalised thrust, m/s².
    pub thrust: f64,
    /// Body rates ω_x, ω_y, ω_z, rad/s.
    pub body_rates: Vec3,
    /// Desired acceleration of (5), m/s² (for logging).
    pub desired_acceleration: Vec3,
}

/// The feedback law (5)–(9). Stateless: every call is a pure function of its inputs.
#[derive(Debug, Clone, PartialEq)]
pub struct PositionController {
    cfg: ControllerConfig,
}

impl PositionController {
    /// A controller with `cfg`.
    pub fn new(cfg: ControllerConfig) -> Self {
        Self { cfg }
    }

    /// The configuration.
    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }

    /// Commands for set point `setpoint` given the estimated position, velocity
    /// and rotation matrix R = ᴼ_V R (columns: body axes in the world frame).
    pub fn compute(
        &self,
        setpoint: &Vec3,
        position: &Vec3,
        velocity: &Vec3,
        r: &Mat3,
    ) -> ControlOutput {
        let c = &self.cfg;
        let axes = c.axes();
        // (5)
        let mut acc = Vec3::zeros();
        for i in 0..3 {
            let AxisDynamics { tau, zeta } = axes[i];
            acc[i] = (setpoint[i] - position[i]) / (tau * tau) - 2.0 * zeta / tau * velocity[i];
        }
        // (6), with R33 kept away from zero for robustness when far from level.
        let r33 = r[(2, 2)].max(0.1);
        let thrust = ((acc.z + GRAVITY) / r33).clamp(c.thrust_min_mps2, c.thrust_max_mps2);
        // (7), the tilt limited to tilt_max.
        let mut r13_hat = acc.x / thrust;
        let mut r23_hat = acc.y / thrust;
        let tilt = (r13_hat * r13_hat + r23_hat * r23_hat).sqrt();
        let tilt_max = c.tilt_max_deg.to_radians().sin();
        if tilt > tilt_max {
            r13_hat *= tilt_max / tilt;
            r23_hat *= tilt_max / tilt;
        }
        // (8)
        let r13_dot = (r13_hat - r[(0, 2)]) / c.tau_rp_s;
        let r23_dot = (r23_hat - r[(1, 2)]) / c.tau_rp_s;
        // (9): R_xy is the x-th element of the y-th column, i.e. r[(x-1, y-1)].
        let wx = (r[(1, 0)] * r13_dot - r[(0, 0)] * r23_dot) / r33;
        let wy = (r[(1, 1)] * r13_dot - r[(0, 1)] * r23_dot) / r33;
        // Heading: P-control of the yaw Euler angle towards 0.
        let yaw = r[(1, 0)].atan2(r[(0, 0)]);
        let wz = -c.yaw_gain_per_s * yaw;
        let wmax = c.rate_max_dps.to_radians();
        ControlOutput {
            thrust,
            body_rates: Vec3::new(wx, wy, wz).map(|w| w.clamp(-wmax, wmax)),
            desired_acceleration: acc,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Quat;

    fn ctl() -> PositionController {
        PositionController::new(ControllerConfig::default())
    }

    /// The output for a level vehicle at rest at the origin, set point `setpoint`.
    fn level_at_rest(setpoint: Vec3) -> ControlOutput {
        ctl().compute(&setpoint, &Vec3::zeros(), &Vec3::zeros(), &Mat3::identity())
    }

    #[test]
    fn hover_at_set_point_commands_g_and_no_rates() {
        let out = ctl().compute(
            &Vec3::new(1.0, 2.0, 3.0),
            &Vec3::new(1.0, 2.0, 3.0),
            &Vec3::zeros(),
            &Mat3::identity(),
        );
        assert!((out.thrust - GRAVITY).abs() < 1e-12);
        assert!(out.body_rates.norm() < 1e-12);
    }

    #[test]
    fn eq5_and_eq6_by_hand() {
        // 0.1 m below the set point, rising at 0.2 m/s, level:
        // p̈̂3 = 0.1/0.09 − 2·0.8/0.3·0.2 = 1.1111 − 1.0667 = 0.04444; a = g + that.
        let out = ctl().compute(
            &Vec3::new(0.0, 0.0, 1.0),
            &Vec3::new(0.0, 0.0, 0.9),
            &Vec3::new(0.0, 0.0, 0.2),
            &Mat3::identity(),
        );
        let expected = 0.1 / 0.09 - 2.0 * 0.8 / 0.3 * 0.2;
        assert!((out.desired_acceleration.z - expected).abs() < 1e-12);
        assert!((out.thrust - (GRAVITY + expected)).abs() < 1e-12);
    }

    #[test]
    fn eq7_to_eq9_by_hand_level() {
        // 0.1225 m behind in x at rest: p̈̂1 = 0.1225/0.1225 = 1 m/s²; level R = I,
        // a = g; R̂13 = 1/g; Ṙ13 = (1/g)/0.04; (9) with R = I: ω_y = −(−R11)·… :
        // ω_x = R21·Ṙ13 − R11·Ṙ23 = 0, ω_y = R22·Ṙ13 − R12·Ṙ23 = Ṙ13.
        let out = level_at_rest(Vec3::new(0.1225, 0.0, 0.0));
        assert!((out.desired_acceleration.x - 1.0).abs() < 1e-12);
        let r13_dot = (1.0 / GRAVITY) / 0.04;
        assert!(out.body_rates.x.abs() < 1e-12);
        assert!((out.body_rates.y - r13_dot).abs() < 1e-12);
    }

    #[test]
    fn eq9_inverts_the_kinematics_eq2() {
        // Any attitude: the commanded rates must produce the requested Ṙ13, Ṙ23 via (2).
        let q = Quat::from_euler_angles(0.2, -0.3, 0.4);
        let r = *q.to_rotation_matrix().matrix();
        let out = ctl().compute(
            &Vec3::new(0.3, -0.2, 0.1),
            &Vec3::zeros(),
            &Vec3::new(0.1, 0.2, 0.0),
            &r,
        );
        let w = out.body_rates;
        let skew = Mat3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0);
        let r_dot = r * skew;
        let thrust = out.thrust;
        let r13_hat = out.desired_acceleration.x / thrust;
        let r23_hat = out.desired_acceleration.y / thrust;
        assert!((r_dot[(0, 2)] - (r13_hat - r[(0, 2)]) / 0.04).abs() < 1e-9);
        assert!((r_dot[(1, 2)] - (r23_hat - r[(1, 2)]) / 0.04).abs() < 1e-9);
    }

    #[test]
    fn outputs_are_clamped_to_eq3_eq4() {
        let out = level_at_rest(Vec3::new(50.0, 0.0, 50.0));
        assert_eq!(out.thrust, 20.0);
        assert!(out
            .body_rates
            .iter()
            .all(|w| w.abs() <= 600f64.to_radians() + 1e-12));
    }
}
