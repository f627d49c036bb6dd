//! The vehicle: rigid-body dynamics (1)–(2) with input saturation (3)–(4), and
//! the effects that make a real vehicle differ from the controller's model.
//!
//! Two models share one interface ([`Plant`]):
//! - [`PlantModel::Full`]: eq. (1)–(2) driven by collective mass-normalised thrust
//!   and body rates, plus first-order actuator lags, linear rotor drag in the body
//!   frame, a thrust-gain miscalibration, command latency and Ornstein–Uhlenbeck
//!   wind gusts. Each effect can be switched off (set it to zero / one).
//! - [`PlantModel::Nominal`]: exactly the linear closed loop (10) from the set
//!   point to the position, so that (23)–(24) can be verified.
//!
//! Integration is classical fourth-order Runge–Kutta at a fixed step
//! ([`PlantConfig::rate_hz`], 1 kHz by default); commands are held between
//! control ticks (zero-order hold, the nominal model's set point first-order hold).

use crate::math::{Quat, Vec3, GRAVITY};
use crate::msg::{self, Command, Header, VehicleState};
use crate::rng::Rng;
use crate::rotors::{RotorConfig, MOTORS};
use crate::validate::{check_ranges, ConfigError};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Which vehicle model the plant integrates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlantModel {
    /// Rigid body with lags, drag, miscalibration, latency and gusts.
    Full,
    /// Exactly the nominal closed loop (10); ignores thrust and rates.
    Nominal,
}

/// A named set of vehicle parameters (`[plant] profile`); explicit keys override it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Profile {
    /// A vehicle like the paper's (a modified AscTec Hummingbird in the ETH Flying
    /// Machine Arena): thrust a few percent above the design bound, rate-limited
    /// motors, rotor and body drag, ≈ 30 ms loop latency. Selected explicitly
    /// (`launch/section-vi/*.toml`); it does not reproduce the paper's ramp
    /// outcome (Fig. 5). See `docs/vehicle-model.md` for the reasoning behind each
    /// value and what it does and does not reproduce.
    Paper,
    /// A generous vehicle (13 % thrust margin, 2 ms latency, first-order lags
    /// only): the default, on which fixed-speed and ramp learning converge as in
    /// Figs. 4 and 5.
    Ideal,
}

/// Parameters of the simulated vehicle.
///
/// Every field defaults to the value of [`Profile::Ideal`]; in a TOML file
/// `profile = "paper"` selects the other set and any key given explicitly
/// overrides the profile's value ([`deserialize_profiled`]). The reasons and
/// sources of the `paper` values are in each field's doc and in
/// `docs/vehicle-model.md`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantConfig {
    /// Which parameter set the unspecified keys come from.
    pub profile: Profile,
    /// Vehicle model.
    pub model: PlantModel,
    /// Seed of the gust process (and, offset, of every other noise source).
    pub seed: u64,
    /// Integration rate, Hz; an integer multiple of the control rate. Typical 1000–4000.
    pub rate_hz: f64,
    /// Maximum mass-normalised thrust the vehicle produces (propellers at full
    /// speed), m/s²: a limit on the actual thrust, after `thrust_gain`. Typical:
    /// 2–10 % above the maneuver's design bound. `paper` 18.5 (design 17.65 = 1.8 g:
    /// +4.8 %, the margin left once the maneuver is "executed as fast as possible,
    /// limited by (3)–(4)"); `ideal` 20. A law that is to reach this limit clamps
    /// at `thrust_max_mps2 / thrust_gain` in its own (miscalibrated) units.
    pub thrust_max_mps2: f64,
    /// Minimum mass-normalised thrust of the vehicle (motors at idle), m/s². Typical 0.5–2.
    pub thrust_min_mps2: f64,
    /// Body-rate limit of the vehicle (its rate controller's range), °/s. `paper` 550
    /// (design 500, +10 %); `ideal` 600.
    pub rate_max_dps: f64,
    /// Time constant of the thrust response, s; 0 disables. With
    /// `rotor_slew_per_s > 0` it is the time constant of the propeller speed, whose
    /// square is the thrust. Typical 0.02–0.05 for 8–10-inch propellers on brushless motors (estimate)
    /// (`paper` 0.03); `ideal` 0.015 on the thrust itself.
    pub thrust_lag_s: f64,
    /// Largest rate of change of the normalised propeller speed n/n_max, 1/s, both
    /// ways; 0 disables the propeller model (thrust is then a first-order lag of the
    /// command). Speeding up is bounded by the motor's current limit, slowing down by
    /// aerodynamic braking alone (no active braking). `paper` 5 (idle → full ≈ 0.2 s).
    pub rotor_slew_per_s: f64,
    /// Time constant of the body-rate response (on-board rate loop), s; 0 disables.
    /// Typical 0.01–0.03 (`paper` 0.02: ≈ 8 Hz rate-loop bandwidth).
    pub rate_lag_s: f64,
    /// Largest angular acceleration about the body x and y axes, rad/s²; 0:
    /// unbounded. The differential thrust of one motor pair bounds it: arm 0.17 m,
    /// motor thrust ≈ 2.3 N, I_xx ≈ 3.5·10⁻³ kg m² give ≈ 110–220 rad/s²; `paper`
    /// 150. A constant bound: that this authority shrinks near the thrust limits
    /// is `torque_authority_per_m`'s model (off in both profiles).
    pub angular_accel_max_radps2: f64,
    /// Roll/pitch authority of a motor pair, m·l/I_xx, 1/m: the angular acceleration,
    /// rad/s², per m/s² of mass-normalised thrust difference between the two motors
    /// of a pair (+ configuration: motors 2, 4 roll, 1, 3 pitch); 0 disables (the
    /// rate response is then a pure first-order lag). The differential thrust comes
    /// out of the same motor limits as the collective thrust: each motor stays in
    /// [a_min/4, a_max/4] and the mixer keeps the torque, so near full collective
    /// thrust rotating costs collective thrust, and the largest rotation leaves
    /// less thrust than (3) — the actuator saturation the paper blames for the
    /// failures at large errors.
    /// A Hummingbird-class estimate is 24 (m ≈ 0.5 kg, arm l ≈ 0.17 m,
    /// I_xx ≈ 3.5·10⁻³ kg m²; about 100 rad/s² at hover), but with it the `paper`
    /// vehicle cannot hold altitude at λ ≥ 0.85 even on the ramp (the rate loop's
    /// torque demands eat the collective thrust; see `docs/vehicle-model.md`),
    /// which contradicts the paper's ramp result: 0 (off) in both profiles. When
    /// set, it replaces `angular_accel_max_radps2`. Needs the propeller model
    /// (`rotor_slew_per_s > 0`) and `rate_lag_s > 0`.
    pub torque_authority_per_m: f64,
    /// Linear rotor drag along the body x and y axes, mass-normalised, 1/s, at hover
    /// thrust; it scales with thrust ÷ g when `rotor_slew_per_s > 0` (blade flapping
    /// and induced drag grow with rotor speed). Typical 0.3–0.5.
    pub drag_horizontal_per_s: f64,
    /// Linear drag along the body z axis, mass-normalised, 1/s. Typical 0–0.2.
    pub drag_vertical_per_s: f64,
    /// Quadratic (parasitic) drag of the airframe, mass-normalised, 1/m:
    /// a = −c·|v|·v with v the airspeed. ½ρC_dA/m; `paper` 0.03 (A ≈ 0.025 m²,
    /// C_d ≈ 1, m = 0.5 kg): 1.1 m/s² at 6 m/s. `ideal` 0.
    pub drag_quadratic_per_m: f64,
    /// Actual thrust ÷ commanded thrust (miscalibration of the thrust mapping): the
    /// vehicle makes `thrust_gain` × the command, within
    /// [`thrust_min_mps2`, `thrust_max_mps2`]. Typical 0.95–1.05; 1 disables.
    pub thrust_gain: f64,
    /// Delay from command to actuation, s; rounded to the integration step. Typical
    /// 0–0.03. `paper` 0.02: control computer → radio (≈ 10 ms frame and air time)
    /// → on-board processing; with the 8 ms motion-capture latency of `[mocap]` and
    /// the 5 ms control tick the loop totals ≈ 30 ms, the order reported for the
    /// Flying Machine Arena (Lupashin et al. 2011). `ideal` 0.002.
    pub command_latency_s: f64,
    /// Standard deviation of the horizontal wind gusts, m/s; 0 disables. Typical 0–0.5.
    pub gust_std_mps: f64,
    /// Standard deviation of the vertical wind gusts, m/s.
    pub gust_vertical_std_mps: f64,
    /// Correlation time of the gusts (Ornstein–Uhlenbeck), s. Typical 0.5–3.
    pub gust_time_constant_s: f64,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self::profile(Profile::Ideal)
    }
}

impl PlantConfig {
    /// The parameter set of `profile`.
    pub fn profile(profile: Profile) -> Self {
        let ideal = Self {
            profile: Profile::Ideal,
            model: PlantModel::Full,
            seed: 1,
            rate_hz: 1000.0,
            thrust_max_mps2: 20.0,
            thrust_min_mps2: 0.5,
            rate_max_dps: 600.0,
            thrust_lag_s: 0.015,
            rotor_slew_per_s: 0.0,
            rate_lag_s: 0.015,
            angular_accel_max_radps2: 0.0,
            torque_authority_per_m: 0.0,
            drag_horizontal_per_s: 0.4,
            drag_vertical_per_s: 0.1,
            drag_quadratic_per_m: 0.0,
            thrust_gain: 0.97,
            command_latency_s: 0.002,
            gust_std_mps: 0.15,
            gust_vertical_std_mps: 0.05,
            gust_time_constant_s: 1.0,
        };
        match profile {
            Profile::Ideal => ideal,
            Profile::Paper => Self {
                profile: Profile::Paper,
                thrust_max_mps2: 18.5,
                rate_max_dps: 550.0,
                thrust_lag_s: 0.03,
                rotor_slew_per_s: 5.0,
                rate_lag_s: 0.02,
                angular_accel_max_radps2: 150.0,
                drag_quadratic_per_m: 0.03,
                command_latency_s: 0.02,
                ..ideal
            },
        }
    }

    /// Checks every field against its accepted range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_ranges!(self, "plant", {
            rate_hz: 100.0, 100_000.0;
            thrust_max_mps2: GRAVITY, 200.0;
            thrust_min_mps2: 0.0, GRAVITY;
            rate_max_dps: 1.0, 10_000.0;
            thrust_lag_s: 0.0, 1.0;
            rotor_slew_per_s: 0.0, 1000.0;
            rate_lag_s: 0.0, 1.0;
            angular_accel_max_radps2: 0.0, 1e5;
            torque_authority_per_m: 0.0, 1000.0;
            drag_horizontal_per_s: 0.0, 10.0;
            drag_vertical_per_s: 0.0, 10.0;
            drag_quadratic_per_m: 0.0, 1.0;
            thrust_gain: 0.5, 2.0;
            command_latency_s: 0.0, 0.5;
            gust_std_mps: 0.0, 20.0;
            gust_vertical_std_mps: 0.0, 20.0;
            gust_time_constant_s: 0.01, 1000.0;
        });
        if self.rotor_slew_per_s > 0.0 && self.thrust_min_mps2 >= self.thrust_max_mps2 {
            return Err(ConfigError::Invalid {
                key: "plant.thrust_min_mps2".into(),
                reason: "must be below plant.thrust_max_mps2".into(),
            });
        }
        Ok(())
    }
}

impl PlantConfig {
    /// The actual thrust, m/s², with which this vehicle (in still air)
    /// accelerates by `acc` while flying at `vel` (the command that gives it
    /// is this ÷ `thrust_gain`; compare it with `thrust_max_mps2`): the
    /// inverse of the translational part of [`Plant`]'s model, (1) with drag.
    /// Rotor drag acts perpendicular to the thrust direction n (body x–y, yaw
    /// free) and along it, scaled by the propeller speed as in the plant;
    /// solved by fixed-point iteration on n and the thrust. Used to say how
    /// much of the thrust limit a maneuver needs at a speed λ on this vehicle.
    /// Returns the thrust and the thrust direction n (unit).
    pub fn thrust_needed(&self, acc: Vec3, vel: Vec3) -> (f64, Vec3) {
        let mut n = Vec3::z();
        let mut thrust = GRAVITY;
        for _ in 0..50 {
            let along = n * vel.dot(&n);
            let scale = if self.rotor_slew_per_s > 0.0 {
                (thrust / GRAVITY).sqrt()
            } else {
                1.0
            };
            let drag = (vel - along) * (self.drag_horizontal_per_s * scale)
                + along * (self.drag_vertical_per_s * scale)
                + vel * (self.drag_quadratic_per_m * vel.norm());
            let f = acc + Vec3::z() * GRAVITY + drag;
            thrust = f.norm();
            n = f / f.norm();
        }
        (thrust, n)
    }
}

/// Deserialises a `[plant]` table: the keys it leaves out come from its
/// `profile` (default [`Profile::Ideal`]), the keys it gives override them.
pub fn deserialize_profiled<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<PlantConfig, D::Error> {
    use serde::de::Error;
    let given = toml::Table::deserialize(d)?;
    let profile = match given.get("profile") {
        None => Profile::Ideal,
        Some(v) => v
            .clone()
            .try_into::<Profile>()
            .map_err(|e| D::Error::custom(format!("plant.profile: {}", e.message())))?,
    };
    let mut merged =
        toml::Table::try_from(PlantConfig::profile(profile)).map_err(D::Error::custom)?;
    merged.extend(given);
    toml::Value::Table(merged)
        .try_into::<PlantConfig>()
        .map_err(|e| D::Error::custom(e.message()))
}

/// Per-axis parameters (τ_i, ζ_i) of the nominal closed loop (10), also used
/// by the learner's transfer function (18).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisDynamics {
    /// Time constant τ_i, s.
    pub tau: f64,
    /// Damping ratio ζ_i.
    pub zeta: f64,
}

/// Continuous state of the full model.
#[derive(Debug, Clone, Copy, PartialEq)]
struct RigidState {
    p: Vec3,
    v: Vec3,
    /// Quaternion components `[w, x, y, z]` (normalised after each step).
    q: nalgebra::Vector4<f64>,
    thrust: f64,
    /// Normalised propeller speed n/n_max (propeller model only).
    rotor: f64,
    rates: Vec3,
    /// Normalised speed of each motor, Betaflight's order (motor-level
    /// vehicle only; zeros otherwise).
    motors: [f64; MOTORS],
}

impl RigidState {
    fn axpy(&self, h: f64, d: &RigidState) -> RigidState {
        RigidState {
            p: self.p + d.p * h,
            v: self.v + d.v * h,
            q: self.q + d.q * h,
            thrust: self.thrust + d.thrust * h,
            rotor: self.rotor + d.rotor * h,
            rates: self.rates + d.rates * h,
            motors: std::array::from_fn(|i| self.motors[i] + d.motors[i] * h),
        }
    }
}

/// Actuator inputs held over one integration step.
#[derive(Debug, Clone, Copy, PartialEq)]
struct HeldCommand {
    /// Time from which the command acts (after latency), s.
    active_from: f64,
    thrust: f64,
    rates: Vec3,
    setpoint: Vec3,
    setpoint_velocity: Vec3,
    /// Time at which `setpoint` was valid.
    setpoint_time: f64,
    /// Motor commands in 0–1 (motor-level vehicle only).
    motors: [f64; MOTORS],
}

/// Height of the floor of the flight arena in the world (motion-capture) frame, m.
pub const GROUND_Z: f64 = 0.0;

/// The simulated vehicle.
#[derive(Debug, Clone)]
pub struct Plant {
    cfg: PlantConfig,
    axes: [AxisDynamics; 3],
    state: RigidState,
    wind: Vec3,
    rng: Rng,
    time: f64,
    pending: VecDeque<HeldCommand>,
    active: HeldCommand,
    seq: u64,
    /// The airframe when four motor commands drive the vehicle
    /// ([`Plant::with_motors`]); `None`: collective thrust and body rates.
    rotors: Option<RotorConfig>,
}

impl Plant {
    /// A vehicle at `position` with `velocity`, level, at hover thrust, at time 0.
    /// `axes` are the nominal closed-loop parameters (only used by the nominal model).
    pub fn new(cfg: PlantConfig, axes: [AxisDynamics; 3], position: Vec3, velocity: Vec3) -> Self {
        let hover = GRAVITY;
        let rotor = (hover / cfg.thrust_max_mps2).sqrt();
        let active = HeldCommand {
            active_from: 0.0,
            thrust: hover,
            rates: Vec3::zeros(),
            setpoint: position,
            setpoint_velocity: velocity,
            setpoint_time: 0.0,
            motors: [0.0; MOTORS],
        };
        Self {
            rng: Rng::new(cfg.seed, 1),
            cfg,
            axes,
            state: RigidState {
                p: position,
                v: velocity,
                q: nalgebra::Vector4::new(1.0, 0.0, 0.0, 0.0),
                thrust: hover,
                rotor,
                rates: Vec3::zeros(),
                motors: [0.0; MOTORS],
            },
            wind: Vec3::zeros(),
            time: 0.0,
            pending: VecDeque::new(),
            active,
            seq: 0,
            rotors: None,
        }
    }

    /// The motor-level vehicle ([`crate::rotors`]) standing on the floor at
    /// `position`, motors stopped: four motor commands
    /// ([`Plant::apply_motors`]) drive it, with `cfg`'s thrust limit,
    /// propeller lag and slew, drag, gusts and floor; its rate limits, rate
    /// lag and command latency do not apply (the firmware in the loop has its
    /// own rate loop, and its link's latency is real). Needs the propeller
    /// model (`rotor_slew_per_s > 0`, the `paper` profile's).
    pub fn with_motors(cfg: PlantConfig, rotors: RotorConfig, position: Vec3) -> Self {
        let axes = [AxisDynamics {
            tau: 1.0,
            zeta: 1.0,
        }; 3];
        let mut plant = Self::landed(cfg, axes, position);
        plant.state.thrust = 0.0;
        plant.state.rotor = 0.0;
        plant.active.thrust = 0.0;
        plant.rotors = Some(rotors);
        plant
    }

    /// Takes the motor commands (0–1, Betaflight's motor order 1–4) of the
    /// firmware; they act from the next integration step.
    pub fn apply_motors(&mut self, outputs: [f64; MOTORS]) {
        self.active.motors = outputs.map(|u| {
            if u.is_finite() {
                u.clamp(0.0, 1.0)
            } else {
                0.0
            }
        });
    }

    /// The true body rates, rad/s (body FLU), and the specific force the
    /// vehicle's accelerometer measures, m/s² (body FLU: +g along z when it
    /// hovers or stands level).
    pub fn imu(&self) -> (Vec3, Vec3) {
        let s = &self.state;
        let d = self.derivative(s);
        let r = *self.attitude().to_rotation_matrix().matrix();
        let specific = r.transpose() * (d.v + Vec3::z() * GRAVITY);
        let specific = if self.on_ground() {
            // The floor carries the weight.
            r.transpose() * (Vec3::z() * GRAVITY)
        } else {
            specific
        };
        (s.rates, specific)
    }

    /// A vehicle standing on the floor at `position` (its `z` is taken as the
    /// floor, normally 0), level, motors at idle, at time 0: the start of a
    /// flight mission.
    pub fn landed(cfg: PlantConfig, axes: [AxisDynamics; 3], position: Vec3) -> Self {
        let mut plant = Self::new(
            cfg,
            axes,
            Vec3::new(position.x, position.y, GROUND_Z),
            Vec3::zeros(),
        );
        let idle = plant.cfg.thrust_min_mps2;
        plant.state.thrust = idle;
        plant.state.rotor = (idle / plant.cfg.thrust_max_mps2).sqrt();
        plant.active.thrust = idle;
        plant
    }

    /// True while the vehicle rests on the floor.
    pub fn on_ground(&self) -> bool {
        self.state.p.z <= GROUND_Z && self.state.v == Vec3::zeros()
    }

    /// The configuration.
    pub fn config(&self) -> &PlantConfig {
        &self.cfg
    }

    /// Current simulated time, s.
    pub fn time(&self) -> f64 {
        self.time
    }

    /// Current true position, m.
    pub fn position(&self) -> Vec3 {
        self.state.p
    }

    /// Current true attitude.
    pub fn attitude(&self) -> Quat {
        msg::quat([
            self.state.q[0],
            self.state.q[1],
            self.state.q[2],
            self.state.q[3],
        ])
    }

    /// The true state as a sample for tick `tick` at experiment time `time_s`.
    pub fn state_sample(&mut self, tick: u64, time_s: f64) -> VehicleState {
        let s = &self.state;
        let sample = VehicleState {
            header: Header::new(self.seq, tick, time_s, f64::NAN),
            position: msg::arr3(&s.p),
            velocity: msg::arr3(&s.v),
            attitude: [s.q[0], s.q[1], s.q[2], s.q[3]],
            body_rates: msg::arr3(&s.rates),
            thrust_mps2: s.thrust,
            failsafe: 0,
            reserved: 0,
        };
        self.seq += 1;
        sample
    }

    /// Accepts a command issued at the current time; it acts after the command latency.
    pub fn apply(&mut self, cmd: &Command) {
        let max_rate = self.cfg.rate_max_dps.to_radians();
        let rates = msg::vec3(cmd.body_rates).map(|w| w.clamp(-max_rate, max_rate));
        let held = HeldCommand {
            active_from: self.time + self.latency_steps() as f64 * self.step(),
            thrust: (self.cfg.thrust_gain * cmd.thrust_mps2)
                .clamp(self.cfg.thrust_min_mps2, self.cfg.thrust_max_mps2),
            rates,
            setpoint: msg::vec3(cmd.setpoint_position),
            setpoint_velocity: msg::vec3(cmd.setpoint_velocity),
            setpoint_time: self.time,
            motors: self.active.motors,
        };
        self.pending.push_back(held);
    }

    fn step(&self) -> f64 {
        1.0 / self.cfg.rate_hz
    }

    fn latency_steps(&self) -> u64 {
        if self.cfg.model == PlantModel::Nominal {
            // The nominal model is exactly (10): no latency.
            return 0;
        }
        (self.cfg.command_latency_s * self.cfg.rate_hz).round() as u64
    }

    /// Integrates over `duration` s (a whole number of integration steps).
    pub fn advance(&mut self, duration: f64) {
        let h = self.step();
        let steps = (duration / h).round() as u64;
        let t0 = self.time;
        if self.cfg.model == PlantModel::Full {
            // The gusts change on a time scale of about a second: one exact
            // Ornstein–Uhlenbeck update per call is plenty and keeps RNG cost low.
            self.update_wind(steps as f64 * h);
        }
        for n in 0..steps {
            let t = t0 + n as f64 * h;
            // Half a step of slack: command times and step times are both multiples of h.
            while self
                .pending
                .front()
                .is_some_and(|c| c.active_from <= t + 0.5 * h)
            {
                self.active = self.pending.pop_front().expect("front checked");
            }
            self.integrate(t, h);
        }
        self.time = t0 + steps as f64 * h;
    }

    fn integrate(&mut self, t: f64, h: f64) {
        let before = self.state.p;
        match self.cfg.model {
            PlantModel::Full => {
                let s = self.state;
                let k1 = self.derivative(&s);
                let k2 = self.derivative(&s.axpy(0.5 * h, &k1));
                let k3 = self.derivative(&s.axpy(0.5 * h, &k2));
                let k4 = self.derivative(&s.axpy(h, &k3));
                let mut next = s;
                next.p += (k1.p + 2.0 * k2.p + 2.0 * k3.p + k4.p) * (h / 6.0);
                next.v += (k1.v + 2.0 * k2.v + 2.0 * k3.v + k4.v) * (h / 6.0);
                next.q += (k1.q + 2.0 * k2.q + 2.0 * k3.q + k4.q) * (h / 6.0);
                next.thrust +=
                    (k1.thrust + 2.0 * k2.thrust + 2.0 * k3.thrust + k4.thrust) * (h / 6.0);
                next.rotor += (k1.rotor + 2.0 * k2.rotor + 2.0 * k3.rotor + k4.rotor) * (h / 6.0);
                if self.cfg.rotor_slew_per_s > 0.0 {
                    // Thrust is the square of the propeller speed.
                    next.rotor = next.rotor.clamp(0.0, 1.0);
                    next.thrust = self.cfg.thrust_max_mps2 * next.rotor * next.rotor;
                }
                next.rates += (k1.rates + 2.0 * k2.rates + 2.0 * k3.rates + k4.rates) * (h / 6.0);
                if self.rotors.is_some() {
                    for i in 0..MOTORS {
                        next.motors[i] +=
                            (k1.motors[i] + 2.0 * k2.motors[i] + 2.0 * k3.motors[i] + k4.motors[i])
                                * (h / 6.0);
                        next.motors[i] = next.motors[i].clamp(0.0, 1.0);
                    }
                    next.thrust = self.motor_thrusts(&next).iter().sum();
                }
                next.q /= next.q.norm();
                self.state = next;
                self.settle_unlagged();
            }
            PlantModel::Nominal => self.integrate_nominal(t, h),
        }
        self.touch_ground(before);
    }

    /// The floor: a rigid plane at [`GROUND_Z`]. Contact is inelastic and the
    /// landing gear's friction and footprint hold the vehicle: once it is pushed
    /// into the floor it stands still and level (its heading kept), until the
    /// thrust lifts it off again (the next step's upward acceleration). `before`
    /// is the position at the start of the step: a vehicle held by the floor
    /// does not slide.
    fn touch_ground(&mut self, before: Vec3) {
        let s = &mut self.state;
        if s.p.z > GROUND_Z {
            return;
        }
        s.p.z = GROUND_Z;
        if s.v.z > 0.0 {
            return;
        }
        s.v = Vec3::zeros();
        s.p = Vec3::new(before.x, before.y, GROUND_Z);
        let (w, x, y, z) = (s.q[0], s.q[1], s.q[2], s.q[3]);
        let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
        s.q = nalgebra::Vector4::new((0.5 * yaw).cos(), 0.0, 0.0, (0.5 * yaw).sin());
        s.rates = Vec3::zeros();
    }

    /// Mass-normalised thrust of each motor in state `s`, m/s².
    fn motor_thrusts(&self, s: &RigidState) -> [f64; MOTORS] {
        s.motors.map(|n| 0.25 * self.cfg.thrust_max_mps2 * n * n)
    }

    /// Without a lag the actual input is the command itself.
    fn settle_unlagged(&mut self) {
        if self.rotors.is_some() {
            return;
        }
        if self.cfg.thrust_lag_s == 0.0 && self.cfg.rotor_slew_per_s == 0.0 {
            self.state.thrust = self.active.thrust;
        }
        if self.cfg.rate_lag_s == 0.0 {
            self.state.rates = self.active.rates;
        }
    }

    /// Actual thrust and rates in state `s`: the lag states, or the command when unlagged.
    fn actual_inputs(&self, s: &RigidState) -> (f64, Vec3) {
        if self.rotors.is_some() {
            return (self.motor_thrusts(s).iter().sum(), s.rates);
        }
        let thrust = if self.cfg.rotor_slew_per_s > 0.0 {
            self.cfg.thrust_max_mps2 * s.rotor * s.rotor
        } else if self.cfg.thrust_lag_s > 0.0 {
            s.thrust
        } else {
            self.active.thrust
        };
        let rates = if self.cfg.rate_lag_s > 0.0 {
            s.rates
        } else {
            self.active.rates
        };
        (thrust, rates)
    }

    fn update_wind(&mut self, h: f64) {
        if self.cfg.gust_std_mps == 0.0 && self.cfg.gust_vertical_std_mps == 0.0 {
            return;
        }
        let a = (-h / self.cfg.gust_time_constant_s).exp();
        let b = (1.0 - a * a).sqrt();
        let std = [
            self.cfg.gust_std_mps,
            self.cfg.gust_std_mps,
            self.cfg.gust_vertical_std_mps,
        ];
        for (i, s) in std.iter().enumerate() {
            self.wind[i] = a * self.wind[i] + b * s * self.rng.normal();
        }
    }

    /// Eq. (1)–(2) with drag and miscalibration; thrust and rates follow the
    /// command through first-order lags.
    fn derivative(&self, s: &RigidState) -> RigidState {
        let (thrust, w) = self.actual_inputs(s);
        let (rates_dot, thrust) = self.rate_response(s, thrust);
        let q = nalgebra::Quaternion::new(s.q[0], s.q[1], s.q[2], s.q[3]);
        // Rotation matrix of the (unit, up to integration error) quaternion, written
        // out: this is the hot path of every simulation.
        let (qw, qx, qy, qz) = (q.w, q.i, q.j, q.k);
        let r = crate::math::Mat3::new(
            1.0 - 2.0 * (qy * qy + qz * qz),
            2.0 * (qx * qy - qw * qz),
            2.0 * (qx * qz + qw * qy),
            2.0 * (qx * qy + qw * qz),
            1.0 - 2.0 * (qx * qx + qz * qz),
            2.0 * (qy * qz - qw * qx),
            2.0 * (qx * qz - qw * qy),
            2.0 * (qy * qz + qw * qx),
            1.0 - 2.0 * (qx * qx + qy * qy),
        );
        let thrust_dir = r.column(2).into_owned();
        let drag = Vec3::new(
            self.cfg.drag_horizontal_per_s,
            self.cfg.drag_horizontal_per_s,
            self.cfg.drag_vertical_per_s,
        );
        let airspeed = s.v - self.wind;
        let v_rel_body = r.transpose() * airspeed;
        // Rotor drag grows with the propeller speed (blade flapping, induced drag):
        // scaled by n/n_hover when the propellers are modelled.
        let rotor_scale = if self.cfg.rotor_slew_per_s > 0.0 {
            (thrust / GRAVITY).sqrt()
        } else {
            1.0
        };
        let drag_acc = r * v_rel_body.component_mul(&drag) * rotor_scale
            + airspeed * (self.cfg.drag_quadratic_per_m * airspeed.norm());
        let acc = thrust_dir * thrust - Vec3::z() * GRAVITY - drag_acc;
        // q̇ = ½ q ⊗ (0, ω), the quaternion form of (2).
        let qd = nalgebra::Vector4::new(
            -0.5 * (q.i * w.x + q.j * w.y + q.k * w.z),
            0.5 * (q.w * w.x + q.j * w.z - q.k * w.y),
            0.5 * (q.w * w.y + q.k * w.x - q.i * w.z),
            0.5 * (q.w * w.z + q.i * w.y - q.j * w.x),
        );
        RigidState {
            p: s.v,
            v: acc,
            q: qd,
            thrust: if self.cfg.thrust_lag_s > 0.0 && self.cfg.rotor_slew_per_s == 0.0 {
                (self.active.thrust - s.thrust) / self.cfg.thrust_lag_s
            } else {
                0.0
            },
            rotor: self.rotor_derivative(s),
            rates: rates_dot,
            motors: self.motors_derivative(s),
        }
    }

    /// ω̇ of the on-board rate loop (a first-order response to the commanded rates)
    /// and the collective thrust that remains: with `torque_authority_per_m` = κ
    /// the angular acceleration about x (y) is κ·(u_up − u_down) = 2κδ of its
    /// motor pair, each motor's mass-normalised thrust u = a/4 ± δ within
    /// [a_min/4, a_max/4]. The mixer gives attitude priority: near the bounds it
    /// shifts the collective thrust, not the torque (a mixer that clipped each
    /// motor instead lost attitude control at full thrust in our runs — errors
    /// of hundreds of metres — which the paper's vehicle did not report).
    fn rate_response(&self, s: &RigidState, thrust: f64) -> (Vec3, f64) {
        if let Some(rotors) = &self.rotors {
            let torque = rotors.torque(&self.motor_thrusts(s));
            return (rotors.angular_acceleration(&s.rates, &torque), thrust);
        }
        if self.cfg.rate_lag_s == 0.0 {
            return (Vec3::zeros(), thrust);
        }
        let mut d = (self.active.rates - s.rates) / self.cfg.rate_lag_s;
        let kappa = self.cfg.torque_authority_per_m;
        if kappa == 0.0 || self.cfg.rotor_slew_per_s == 0.0 {
            let alpha = self.cfg.angular_accel_max_radps2;
            if alpha > 0.0 {
                // Yaw is left free: the heading loop barely acts in this maneuver.
                d.x = d.x.clamp(-alpha, alpha);
                d.y = d.y.clamp(-alpha, alpha);
            }
            return (d, thrust);
        }
        let (lo, hi) = (
            0.25 * self.cfg.thrust_min_mps2,
            0.25 * self.cfg.thrust_max_mps2,
        );
        // The differential δ = |α|/(2κ) of each pair fits between the bounds at
        // most; all four motors then shift together so the larger δ fits
        // (attitude before collective thrust, yaw balance kept).
        let delta = [0, 1].map(|i| (d[i].abs() / (2.0 * kappa)).min(0.5 * (hi - lo)));
        let widest = delta[0].max(delta[1]);
        let mean = (0.25 * thrust).clamp(lo + widest, hi - widest);
        for i in 0..2 {
            d[i] = d[i].signum() * 2.0 * kappa * delta[i];
        }
        let collective = 4.0 * mean;
        (d, collective)
    }

    /// ṅ of each motor of the motor-level vehicle: the propeller model of
    /// [`Plant::rotor_derivative`] per motor, towards its command.
    fn motors_derivative(&self, s: &RigidState) -> [f64; MOTORS] {
        if self.rotors.is_none() {
            return [0.0; MOTORS];
        }
        let slew = self.cfg.rotor_slew_per_s;
        let tau = self.cfg.thrust_lag_s.max(1e-3);
        std::array::from_fn(|i| ((self.active.motors[i] - s.motors[i]) / tau).clamp(-slew, slew))
    }

    /// ṅ of the propeller model: a first-order approach to the speed whose thrust
    /// is the command, rate-limited (motor current limit, aerodynamic braking).
    fn rotor_derivative(&self, s: &RigidState) -> f64 {
        let slew = self.cfg.rotor_slew_per_s;
        if slew == 0.0 || self.rotors.is_some() {
            return 0.0;
        }
        let target = (self.active.thrust / self.cfg.thrust_max_mps2).sqrt();
        let tau = self.cfg.thrust_lag_s.max(1e-3);
        ((target - s.rotor) / tau).clamp(-slew, slew)
    }

    /// Eq. (10) per axis, set point first-order held from the last command.
    fn integrate_nominal(&mut self, t: f64, h: f64) {
        let c = self.active;
        let setpoint = |time: f64| c.setpoint + c.setpoint_velocity * (time - c.setpoint_time);
        for i in 0..3 {
            let AxisDynamics { tau, zeta } = self.axes[i];
            let f = |time: f64, p: f64, v: f64| -> (f64, f64) {
                (
                    v,
                    (setpoint(time)[i] - p) / (tau * tau) - 2.0 * zeta / tau * v,
                )
            };
            let (p, v) = (self.state.p[i], self.state.v[i]);
            let (a1, b1) = f(t, p, v);
            let (a2, b2) = f(t + 0.5 * h, p + 0.5 * h * a1, v + 0.5 * h * b1);
            let (a3, b3) = f(t + 0.5 * h, p + 0.5 * h * a2, v + 0.5 * h * b2);
            let (a4, b4) = f(t + h, p + h * a3, v + h * b3);
            self.state.p[i] = p + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
            self.state.v[i] = v + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Far above the floor.
    const AIR: Vec3 = Vec3::new(0.0, 0.0, 100.0);

    #[test]
    fn the_floor_holds_a_landed_vehicle_until_the_thrust_lifts_it() {
        for profile in [Profile::Ideal, Profile::Paper] {
            let cfg = PlantConfig::profile(profile);
            let mut p = Plant::landed(cfg, axes(), Vec3::new(1.0, 2.0, 0.3));
            assert!(p.on_ground() && p.position() == Vec3::new(1.0, 2.0, GROUND_Z));
            // Idle thrust and a roll command: it stays where it stands, level.
            p.apply(&cmd(0.0, [2.0, 0.0, 0.0]));
            p.advance(1.0);
            assert!(p.on_ground(), "{profile:?}");
            assert_eq!(p.position(), Vec3::new(1.0, 2.0, GROUND_Z));
            assert!(p.attitude().angle() < 1e-12);
            // Full thrust lifts it off.
            p.apply(&cmd(19.0, [0.0; 3]));
            p.advance(1.0);
            assert!(!p.on_ground() && p.position().z > 0.5, "{profile:?}");
            // Idle again: it falls back and comes to rest on the floor.
            p.apply(&cmd(0.0, [0.0; 3]));
            p.advance(3.0);
            assert!(p.on_ground(), "{profile:?}");
            assert_eq!(p.state_sample(0, 0.0).velocity, [0.0; 3]);
        }
    }

    fn ideal() -> PlantConfig {
        PlantConfig {
            thrust_lag_s: 0.0,
            rate_lag_s: 0.0,
            drag_horizontal_per_s: 0.0,
            drag_vertical_per_s: 0.0,
            thrust_gain: 1.0,
            command_latency_s: 0.0,
            gust_std_mps: 0.0,
            gust_vertical_std_mps: 0.0,
            ..PlantConfig::profile(Profile::Ideal)
        }
    }

    fn axes() -> [AxisDynamics; 3] {
        [AxisDynamics {
            tau: 0.35,
            zeta: 0.7,
        }; 3]
    }

    fn cmd(thrust: f64, rates: [f64; 3]) -> Command {
        Command {
            thrust_mps2: thrust,
            body_rates: rates,
            ..Command::default()
        }
    }

    #[test]
    fn hover_thrust_holds_position() {
        let mut p = Plant::new(ideal(), axes(), Vec3::new(1.0, 2.0, 3.0), Vec3::zeros());
        p.apply(&cmd(GRAVITY, [0.0; 3]));
        p.advance(1.0);
        assert!((p.position() - Vec3::new(1.0, 2.0, 3.0)).norm() < 1e-12);
    }

    #[test]
    fn free_fall_with_extra_thrust_matches_eq1() {
        // a = g + 2 → p̈3 = 2 m/s² (eq. 1 with R = I): p3(1 s) = 1 m.
        let mut p = Plant::new(ideal(), axes(), Vec3::zeros(), Vec3::zeros());
        p.apply(&cmd(GRAVITY + 2.0, [0.0; 3]));
        p.advance(1.0);
        assert!((p.position().z - 1.0).abs() < 1e-9);
    }

    #[test]
    fn body_rate_rotates_as_eq2() {
        // ω_x = 0.5 rad/s for 1 s: rotation by 0.5 rad about x.
        let mut p = Plant::new(ideal(), axes(), AIR, Vec3::zeros());
        p.apply(&cmd(GRAVITY, [0.5, 0.0, 0.0]));
        p.advance(1.0);
        let expected = Quat::from_axis_angle(&Vec3::x_axis(), 0.5);
        assert!(p.attitude().angle_to(&expected) < 1e-9);
    }

    #[test]
    fn saturation_eq3_eq4() {
        let mut p = Plant::new(ideal(), axes(), Vec3::zeros(), Vec3::zeros());
        p.apply(&cmd(1000.0, [100.0, 0.0, 0.0]));
        p.advance(0.01);
        let s = p.state_sample(0, 0.0);
        assert_eq!(s.thrust_mps2, 20.0);
        assert!((s.body_rates[0] - 600f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn thrust_lag_is_first_order() {
        let cfg = PlantConfig {
            thrust_lag_s: 0.02,
            ..ideal()
        };
        let mut p = Plant::new(cfg, axes(), Vec3::zeros(), Vec3::zeros());
        p.apply(&cmd(GRAVITY + 5.0, [0.0; 3]));
        p.advance(0.02);
        let s = p.state_sample(0, 0.0);
        let expected = GRAVITY + 5.0 * (1.0 - (-1.0f64).exp());
        assert!((s.thrust_mps2 - expected).abs() < 1e-6, "{}", s.thrust_mps2);
    }

    #[test]
    fn command_latency_delays_actuation() {
        let cfg = PlantConfig {
            command_latency_s: 0.01,
            ..ideal()
        };
        let mut p = Plant::new(cfg, axes(), Vec3::zeros(), Vec3::zeros());
        p.apply(&cmd(GRAVITY + 2.0, [0.0; 3]));
        p.advance(0.01);
        assert!(p.position().z.abs() < 1e-12);
        p.advance(0.01);
        assert!(p.position().z > 0.0);
    }

    #[test]
    fn drag_decelerates_horizontal_motion() {
        let cfg = PlantConfig {
            drag_horizontal_per_s: 0.4,
            ..ideal()
        };
        let mut p = Plant::new(cfg, axes(), AIR, Vec3::new(1.0, 0.0, 0.0));
        p.apply(&cmd(GRAVITY, [0.0; 3]));
        p.advance(1.0);
        let v = p.state_sample(0, 0.0).velocity[0];
        assert!((v - (-0.4f64).exp()).abs() < 1e-9, "{v}");
    }

    #[test]
    fn nominal_model_is_eq10_step_response() {
        // Step of 1 m in x: second-order response with τ = 0.35, ζ = 0.7.
        let cfg = PlantConfig {
            model: PlantModel::Nominal,
            ..ideal()
        };
        let mut p = Plant::new(cfg, axes(), AIR, Vec3::zeros());
        let mut c = cmd(GRAVITY, [0.0; 3]);
        c.setpoint_position = [1.0, 0.0, AIR.z];
        p.apply(&c);
        p.advance(1.0);
        // Closed form for the underdamped step response.
        let (tau, zeta, t): (f64, f64, f64) = (0.35, 0.7, 1.0);
        let wn = 1.0 / tau;
        let wd = wn * (1.0 - zeta * zeta).sqrt();
        let y = 1.0
            - (-zeta * wn * t).exp()
                * ((wd * t).cos() + zeta / (1.0 - zeta * zeta).sqrt() * (wd * t).sin());
        assert!(
            (p.position().x - y).abs() < 1e-9,
            "{} vs {y}",
            p.position().x
        );
    }

    #[test]
    fn thrust_needed_inverts_the_plant() {
        let cfg = PlantConfig {
            gust_std_mps: 0.0,
            gust_vertical_std_mps: 0.0,
            command_latency_s: 0.0,
            rate_lag_s: 0.0,
            ..PlantConfig::profile(Profile::Paper)
        };
        let (hover, up) = cfg.thrust_needed(Vec3::zeros(), Vec3::zeros());
        assert!((hover - GRAVITY).abs() < 1e-12 && up == Vec3::z());
        // A turn at 5 m/s: the plant, tilted to n at that thrust (propellers at the
        // matching speed), accelerates by what was asked.
        let (v, a) = (Vec3::new(4.0, 3.0, 0.5), Vec3::new(-6.0, 8.0, 1.0));
        let (thrust, n) = cfg.thrust_needed(a, v);
        let mut p = Plant::new(cfg.clone(), axes(), Vec3::zeros(), v);
        let q = Quat::rotation_between(&Vec3::z(), &n).expect("not antiparallel");
        p.state.q = nalgebra::Vector4::new(q.w, q.i, q.j, q.k);
        p.state.rotor = (thrust / cfg.thrust_max_mps2).sqrt();
        // The command that gives that thrust through the miscalibration.
        p.apply(&cmd(thrust / cfg.thrust_gain, [0.0; 3]));
        let h = 1e-3;
        p.advance(h);
        let got = (msg::vec3(p.state_sample(0, 0.0).velocity) - v) / h;
        assert!((got - a).norm() < 0.02, "{got:?} vs {a:?}");
    }

    #[test]
    fn shared_motor_limits_trade_collective_thrust_for_torque() {
        let cfg = PlantConfig {
            torque_authority_per_m: 24.0,
            ..PlantConfig::profile(Profile::Paper)
        };
        let mut p = Plant::new(cfg.clone(), axes(), Vec3::zeros(), Vec3::zeros());
        // Asking 1 rad/s about x within 20 ms: α = 50 rad/s², δ = 50/48 m/s².
        p.active.rates = Vec3::new(1.0, 0.0, 0.0);
        let (d, a) = p.rate_response(&p.state, GRAVITY);
        assert!((d.x - 50.0).abs() < 1e-9 && a == GRAVITY, "{d:?} {a}");
        // At full collective thrust the torque is kept and the collective gives way:
        // 4·(a_max/4 − δ).
        let (d, a) = p.rate_response(&p.state, cfg.thrust_max_mps2);
        let delta = 50.0 / 48.0;
        assert!((d.x - 50.0).abs() < 1e-9);
        assert!(
            (a - (cfg.thrust_max_mps2 - 4.0 * delta)).abs() < 1e-9,
            "{a}"
        );
        // Off (κ = 0): only the constant bound applies.
        let mut q = Plant::new(
            PlantConfig::profile(Profile::Paper),
            axes(),
            Vec3::zeros(),
            Vec3::zeros(),
        );
        q.active.rates = Vec3::new(10.0, 0.0, 0.0);
        let (d, a) = q.rate_response(&q.state, cfg.thrust_max_mps2);
        assert_eq!((d.x, a), (150.0, cfg.thrust_max_mps2));
    }

    #[test]
    fn halving_the_step_changes_little() {
        let run = |rate: f64| {
            let cfg = PlantConfig {
                rate_hz: rate,
                gust_std_mps: 0.0,
                gust_vertical_std_mps: 0.0,
                ..PlantConfig::profile(Profile::Paper)
            };
            let mut p = Plant::new(cfg, axes(), AIR, Vec3::new(3.0, 0.0, 0.0));
            for k in 0..400 {
                let t = k as f64 * 0.005;
                p.apply(&cmd(GRAVITY + 3.0 * t.sin(), [0.5 * t.cos(), 0.3, 0.1]));
                p.advance(0.005);
            }
            p.position()
        };
        let d = (run(1000.0) - run(2000.0)).norm();
        assert!(d < 1e-6, "difference {d} m");
    }
}
