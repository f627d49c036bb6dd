//! The motor-level vehicle: the rigid body of [`crate::dynamics::Plant`]
//! driven by four motor commands instead of collective thrust and body rates,
//! for flight firmware in the loop (Betaflight SITL runs the rate loop and
//! the mixer; this model turns its motor outputs into forces and torques).
//!
//! Geometry and order are Betaflight's quad-X (`mixer_init.c`): motor 1 rear
//! right, 2 front right, 3 rear left, 4 front left, with the default "props
//! in" directions (1 and 4 spin clockwise seen from above, 2 and 3
//! counter-clockwise). Frames: body FLU (x forward, y left, z up, the
//! thrust axis), world z up, as everywhere in this crate.
//!
//! Each motor's normalised speed n follows its command (the firmware's output
//! in 0–1, which an ESC turns into speed) through the propeller model of
//! `[plant]` (`thrust_lag_s`, rate-limited by `rotor_slew_per_s`); its
//! mass-normalised thrust is `thrust_max_mps2 / 4 · n²` and its drag torque
//! `torque_per_thrust_m` times its thrust. The angular rates come from
//! Euler's equations with the inertia below, not from a modelled rate loop.

use crate::math::Vec3;
use crate::validate::{check_ranges, ConfigError};
use serde::{Deserialize, Serialize};

/// Number of motors.
pub const MOTORS: usize = 4;

/// Airframe parameters of the motor-level vehicle (`[rotors]`). The defaults
/// describe a Hummingbird-class quadrocopter like the paper's (the same
/// estimates as `[plant] angular_accel_max_radps2`): see
/// `docs/vehicle-model.md`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RotorConfig {
    /// Distance from the centre of mass to each motor axis, m. Typical
    /// 0.1–0.25 (Hummingbird: 0.17).
    pub arm_length_m: f64,
    /// Take-off mass, kg. Typical 0.3–1.5 (Hummingbird with markers and
    /// radio: ≈ 0.5).
    pub mass_kg: f64,
    /// Principal moments of inertia about body x, y, z, kg m². Hummingbird:
    /// ≈ [3.5, 3.5, 7.0]·10⁻³ (four 60 g motor-propeller units at 0.17 m plus
    /// the centre body).
    pub inertia_kgm2: [f64; 3],
    /// Drag torque of a propeller per unit of its thrust, c_Q / c_T, m.
    /// Typical 0.01–0.03 for 8–10-inch propellers (0.016: yaw authority about
    /// a tenth of roll's, as on such frames).
    pub torque_per_thrust_m: f64,
}

impl Default for RotorConfig {
    fn default() -> Self {
        Self {
            arm_length_m: 0.17,
            mass_kg: 0.5,
            inertia_kgm2: [3.5e-3, 3.5e-3, 7.0e-3],
            torque_per_thrust_m: 0.016,
        }
    }
}

impl RotorConfig {
    /// Checks every field against its accepted range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_ranges!(self, "rotors", {
            arm_length_m: 0.02, 2.0;
            mass_kg: 0.01, 50.0;
            torque_per_thrust_m: 0.0, 0.2;
        });
        for (i, j) in self.inertia_kgm2.iter().enumerate() {
            crate::validate::check_range(
                [
                    "rotors.inertia_kgm2[0]",
                    "rotors.inertia_kgm2[1]",
                    "rotors.inertia_kgm2[2]",
                ][i],
                *j,
                1e-6,
                10.0,
            )?;
        }
        Ok(())
    }

    /// Where motor `i` (0 = Betaflight's motor 1) sits in the body frame, m,
    /// and which way it spins: +1 counter-clockwise seen from above.
    pub fn motor(&self, i: usize) -> (Vec3, f64) {
        let d = self.arm_length_m * std::f64::consts::FRAC_1_SQRT_2;
        // (forward, left) signs and spin of motors 1–4: RR, FR, RL, FL.
        const LAYOUT: [(f64, f64, f64); MOTORS] = [
            (-1.0, -1.0, -1.0),
            (1.0, -1.0, 1.0),
            (-1.0, 1.0, 1.0),
            (1.0, 1.0, -1.0),
        ];
        let (fx, fy, spin) = LAYOUT[i];
        (Vec3::new(fx * d, fy * d, 0.0), spin)
    }

    /// The body torque, N m, of the motors' mass-normalised thrusts, m/s²:
    /// each thrust's moment about the centre of mass plus the reaction to its
    /// propeller's drag torque (opposite to its spin).
    pub fn torque(&self, thrusts_mps2: &[f64; MOTORS]) -> Vec3 {
        let mut tau = Vec3::zeros();
        for (i, a) in thrusts_mps2.iter().enumerate() {
            let force = self.mass_kg * a;
            let (r, spin) = self.motor(i);
            tau += r.cross(&Vec3::new(0.0, 0.0, force));
            tau.z -= spin * self.torque_per_thrust_m * force;
        }
        tau
    }

    /// ω̇ of the rigid body, rad/s²: Euler's equations I ω̇ = τ − ω × I ω.
    pub fn angular_acceleration(&self, rates: &Vec3, torque: &Vec3) -> Vec3 {
        let i = Vec3::from(self.inertia_kgm2);
        let momentum = rates.component_mul(&i);
        (torque - rates.cross(&momentum)).component_div(&i)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn thrusts(f: [f64; 4]) -> Vec3 {
        RotorConfig::default().torque(&f)
    }

    #[test]
    fn equal_thrusts_give_no_roll_or_pitch_and_balanced_yaw() {
        let tau = thrusts([2.45; 4]);
        assert!(tau.norm() < 1e-15, "{tau}");
    }

    #[test]
    fn the_left_motors_roll_right_and_the_rear_motors_pitch_the_nose_down() {
        // Motors 3 and 4 (left) stronger: positive roll about body x (FLU),
        // the right side goes down, as Betaflight's roll column (+1 for 3, 4).
        let roll = thrusts([2.0, 2.0, 3.0, 3.0]);
        assert!(
            roll.x > 0.0 && roll.y.abs() < 1e-12 && roll.z.abs() < 1e-12,
            "{roll}"
        );
        // Motors 1 and 3 (rear) stronger: positive pitch about y, nose down,
        // as Betaflight's pitch column (+1 for 1, 3).
        let pitch = thrusts([3.0, 2.0, 3.0, 2.0]);
        assert!(pitch.y > 0.0 && pitch.x.abs() < 1e-12, "{pitch}");
        // The clockwise motors (1, 4) stronger: their reaction turns the body
        // counter-clockwise (positive yaw), as Betaflight's yaw column with
        // its sign reversal for props-in (−1 for 1, 4, negated).
        let yaw = thrusts([3.0, 2.0, 2.0, 3.0]);
        assert!(
            yaw.z > 0.0 && yaw.x.abs() < 1e-12 && yaw.y.abs() < 1e-12,
            "{yaw}"
        );
    }

    #[test]
    fn one_newton_metre_of_roll_accelerates_by_the_inverse_inertia() {
        let c = RotorConfig::default();
        let w = c.angular_acceleration(&Vec3::zeros(), &Vec3::new(1.0, 0.0, 0.0));
        assert!((w.x - 1.0 / 3.5e-3).abs() < 1e-9, "{w}");
        // A spin about a principal axis needs no torque to keep.
        let spin = c.angular_acceleration(&Vec3::new(0.0, 0.0, 3.0), &Vec3::zeros());
        assert_eq!(spin, Vec3::zeros());
    }

    use crate::dynamics::{Plant, PlantConfig, Profile};
    use crate::math::GRAVITY;

    fn still_air() -> PlantConfig {
        PlantConfig {
            gust_std_mps: 0.0,
            gust_vertical_std_mps: 0.0,
            ..PlantConfig::profile(Profile::Paper)
        }
    }

    /// The speed at which four motors carry the vehicle.
    fn hover_speed(cfg: &PlantConfig) -> f64 {
        (GRAVITY / cfg.thrust_max_mps2).sqrt()
    }

    /// Lifts off for 1 s a little above hover speed, then hovers.
    fn airborne() -> Plant {
        let cfg = still_air();
        let n = hover_speed(&cfg);
        let mut plant = Plant::with_motors(cfg, RotorConfig::default(), Vec3::zeros());
        plant.apply_motors([n * 1.05; 4]);
        plant.advance(1.0);
        plant.apply_motors([n; 4]);
        plant
    }

    #[test]
    fn stopped_motors_stay_on_the_floor_and_equal_speeds_lift_off_level() {
        let cfg = still_air();
        let mut plant = Plant::with_motors(cfg.clone(), RotorConfig::default(), Vec3::zeros());
        plant.advance(0.5);
        assert!(plant.on_ground());
        let (rates, specific) = plant.imu();
        assert_eq!(rates, Vec3::zeros());
        assert!(
            (specific - Vec3::z() * GRAVITY).norm() < 1e-12,
            "{specific}"
        );
        let mut plant = airborne();
        plant.advance(0.5);
        let s = plant.state_sample(0, 1.5);
        assert!(s.position[2] > 0.05, "{:?}", s.position);
        // Props-in balances the drag torques: no rotation at all.
        assert_eq!(s.body_rates, [0.0; 3]);
        assert_eq!(s.attitude, [1.0, 0.0, 0.0, 0.0]);
        assert!((s.thrust_mps2 - GRAVITY).abs() < 1e-6, "{}", s.thrust_mps2);
    }

    #[test]
    fn faster_left_motors_roll_the_body_right_and_faster_clockwise_ones_yaw_it_left() {
        let n = hover_speed(&still_air());
        let mut roll = airborne();
        roll.apply_motors([n * 0.98, n * 0.98, n * 1.02, n * 1.02]);
        roll.advance(0.05);
        let (w, _) = roll.imu();
        assert!(w.x > 0.1 && w.y.abs() < 1e-9 && w.z.abs() < 1e-9, "{w}");
        let mut yaw = airborne();
        yaw.apply_motors([n * 1.02, n * 0.98, n * 0.98, n * 1.02]);
        yaw.advance(0.05);
        let (w, _) = yaw.imu();
        assert!(w.z > 0.01 && w.x.abs() < 1e-9 && w.y.abs() < 1e-9, "{w}");
    }

    #[test]
    fn the_motor_level_vehicle_repeats_bit_for_bit() {
        let run = || {
            let n = hover_speed(&still_air());
            let mut plant = Plant::with_motors(
                PlantConfig::profile(Profile::Paper),
                RotorConfig::default(),
                Vec3::new(1.0, -2.0, 0.0),
            );
            let mut out = Vec::new();
            for k in 0..2000u64 {
                let wobble = 0.03 * (k as f64 * 0.01).sin();
                plant.apply_motors([n * 1.04 + wobble, n * 1.04, n * 1.04 - wobble, n * 1.04]);
                plant.advance(0.001);
                let s = plant.state_sample(k, 0.0);
                out.extend(s.position.map(f64::to_bits));
                out.extend(s.attitude.map(f64::to_bits));
            }
            out
        };
        assert_eq!(run(), run());
    }

    #[test]
    fn a_bad_inertia_is_refused_by_name() {
        let c = RotorConfig {
            inertia_kgm2: [3.5e-3, 0.0, 7e-3],
            ..RotorConfig::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("rotors.inertia_kgm2[1]"), "{e}");
    }
}
