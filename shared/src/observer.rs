//! The Luenberger observer of Section V: position, velocity and attitude from
//! motion-capture frames.
//!
//! Per axis the model is a double integrator driven by the acceleration the
//! commanded thrust produces along the measured thrust axis, eq. (1):
//! `p̈ = R e3 a − g e3`. Between frames the estimate is propagated with that
//! model; at each frame the innovation — measurement minus the estimate at the
//! frame's *capture* time (kept in a short history) — corrects the current
//! estimate with gains that place both discrete poles at `exp(−ω_o·h)` (h the
//! frame interval, ω_o the bandwidth). Attitude is the latest measured attitude
//! propagated with the commanded body rates. The estimate is marked stale when
//! no frame has been incorporated for longer than a limit.

use crate::math::{Quat, Vec3, GRAVITY};
use crate::msg::{self, Command, Header, MocapSample, StateEstimate};
use crate::validate::{check_ranges, ConfigError};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Observer parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObserverConfig {
    /// Bandwidth ω_o of the position/velocity observer, rad/s. Typical 10–60.
    pub bandwidth_rad_s: f64,
    /// Beyond this time without a tracked frame the estimate is stale, s. Typical 0.05–0.3.
    pub stale_after_s: f64,
    /// Use the commanded thrust as model input (else a constant-velocity model).
    pub use_thrust_input: bool,
}

impl Default for ObserverConfig {
    fn default() -> Self {
        Self {
            bandwidth_rad_s: 25.0,
            stale_after_s: 0.1,
            use_thrust_input: true,
        }
    }
}

impl ObserverConfig {
    /// Checks every field against its accepted range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_ranges!(self, "observer", {
            bandwidth_rad_s: 0.1, 1000.0;
            stale_after_s: 0.001, 10.0;
        });
        Ok(())
    }
}

/// Luenberger gains for a frame interval `h` and bandwidth `w`: both poles of the
/// corrected double integrator at z = exp(−w·h). Returns (k_p, k_v) with k_v in 1/s.
pub fn luenberger_gains(w: f64, h: f64) -> (f64, f64) {
    let z = (-w * h).exp();
    (1.0 - z * z, (1.0 - z) * (1.0 - z) / h)
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Past {
    time: f64,
    position: Vec3,
}

/// The observer.
#[derive(Debug, Clone)]
pub struct Observer {
    cfg: ObserverConfig,
    gains: (f64, f64),
    passthrough: bool,
    time: f64,
    p: Vec3,
    v: Vec3,
    q: Quat,
    thrust: f64,
    rates: Vec3,
    history: VecDeque<Past>,
    last_frame: Option<u64>,
    last_capture: f64,
    last_origin_ns: u64,
    initialised: bool,
    seq: u64,
}

impl Observer {
    /// An observer for frames at `frame_rate_hz`. With `passthrough`, position is
    /// the latest measurement (gain 1): the ideal measurement of the nominal check.
    pub fn new(cfg: ObserverConfig, frame_rate_hz: f64, passthrough: bool) -> Self {
        let gains = luenberger_gains(cfg.bandwidth_rad_s, 1.0 / frame_rate_hz);
        Self {
            gains: if passthrough { (1.0, gains.1) } else { gains },
            cfg,
            passthrough,
            time: 0.0,
            p: Vec3::zeros(),
            v: Vec3::zeros(),
            q: Quat::identity(),
            thrust: GRAVITY,
            rates: Vec3::zeros(),
            history: VecDeque::new(),
            last_frame: None,
            last_capture: f64::NAN,
            last_origin_ns: 0,
            initialised: false,
            seq: 0,
        }
    }

    /// Takes the latest command as model input.
    pub fn on_command(&mut self, cmd: &Command) {
        self.thrust = cmd.thrust_mps2;
        self.rates = msg::vec3(cmd.body_rates);
    }

    /// Propagates the estimate to time `t`.
    fn predict(&mut self, t: f64) {
        let h = t - self.time;
        if h > 0.0 && self.initialised {
            let acc = if self.cfg.use_thrust_input {
                self.q * Vec3::z() * self.thrust - Vec3::z() * GRAVITY
            } else {
                Vec3::zeros()
            };
            self.p += self.v * h + acc * (0.5 * h * h);
            self.v += acc * h;
            self.q *= Quat::from_scaled_axis(self.rates * h);
        }
        self.time = t;
    }

    /// Estimated position at an earlier time, from the history (linear interpolation).
    fn position_at(&self, t: f64) -> Vec3 {
        let mut prev: Option<&Past> = None;
        for h in self.history.iter().rev() {
            if h.time <= t + 1e-12 {
                return match prev {
                    Some(n) if n.time > h.time => {
                        let s = (t - h.time) / (n.time - h.time);
                        h.position + (n.position - h.position) * s
                    }
                    _ => h.position,
                };
            }
            prev = Some(h);
        }
        self.history.front().map_or(self.p, |h| h.position)
    }

    /// Processes the mocap sample of one tick (possibly a repeat of an old frame)
    /// and returns the estimate at the tick time.
    pub fn on_mocap(&mut self, sample: &MocapSample) -> StateEstimate {
        let t = sample.header.time_s;
        self.predict(t);
        // The prediction for `t` enters the history first, so an undelayed frame
        // is compared with it; it is replaced by the corrected estimate below.
        self.history.push_back(Past {
            time: t,
            position: self.p,
        });
        let fresh = sample.frame != crate::mocap::NO_FRAME
            && self.last_frame.is_none_or(|f| sample.frame > f);
        if fresh {
            self.last_frame = Some(sample.frame);
        }
        if fresh && sample.is_usable() {
            let y = msg::vec3(sample.position);
            let capture = sample.header.capture_time_s;
            let q_meas = msg::quat(sample.attitude);
            let age = (t - capture).max(0.0);
            if self.initialised {
                let innovation = y - self.position_at(capture);
                self.p += innovation * self.gains.0;
                self.v += innovation * self.gains.1;
            } else {
                self.p = y;
                self.v = Vec3::zeros();
                self.initialised = true;
                // Estimates from before the first frame mean nothing.
                self.history.clear();
                self.history.push_back(Past {
                    time: t,
                    position: self.p,
                });
            }
            self.q = q_meas * Quat::from_scaled_axis(self.rates * age);
            self.last_capture = capture;
            self.last_origin_ns = sample.header.origin_mono_ns;
        }
        if let Some(last) = self.history.back_mut() {
            last.position = self.p;
        }
        while self.history.len() > 256 {
            self.history.pop_front();
        }
        let age = if self.last_capture.is_finite() {
            t - self.last_capture
        } else {
            f64::INFINITY
        };
        let mut header = Header::new(self.seq, sample.header.tick, t, self.last_capture);
        header.origin_mono_ns = sample.header.origin_mono_ns;
        self.seq += 1;
        StateEstimate {
            header,
            position: msg::arr3(&self.p),
            velocity: msg::arr3(&self.v),
            attitude: msg::arr4(&self.q),
            measurement_age_s: if age.is_finite() { age } else { f64::MAX },
            stale: u32::from(!self.initialised || age > self.cfg.stale_after_s),
            initialised: u32::from(self.initialised),
        }
    }

    /// True if built with a pass-through position gain.
    pub fn is_passthrough(&self) -> bool {
        self.passthrough
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(tick: u64, t: f64, capture: f64, frame: u64, x: f64) -> MocapSample {
        MocapSample {
            header: Header::new(tick, tick, t, capture),
            frame,
            position: [x, 0.0, 1.0],
            attitude: [1.0, 0.0, 0.0, 0.0],
            tracked: 1,
            reserved: 0,
        }
    }

    #[test]
    fn gains_place_poles_by_hand() {
        // w = 25 rad/s, h = 5 ms: z = e^−0.125 = 0.882497; k_p = 1 − z² = 0.221199,
        // k_v = (1 − z)²/h = 2.76140.
        let (kp, kv) = luenberger_gains(25.0, 0.005);
        assert!((kp - 0.221199).abs() < 1e-6, "{kp}");
        assert!((kv - 2.76140).abs() < 1e-4, "{kv}");
    }

    #[test]
    fn converges_to_a_constant_velocity_track() {
        let mut o = Observer::new(
            ObserverConfig {
                use_thrust_input: true,
                ..ObserverConfig::default()
            },
            200.0,
            false,
        );
        let mut est = None;
        for k in 0..400u64 {
            let t = k as f64 * 0.005;
            // 2 m/s along x, measured with 10 ms latency.
            let capture = (t - 0.01).max(0.0);
            est = Some(o.on_mocap(&frame(k, t, capture, k, 2.0 * capture)));
        }
        let e = est.unwrap();
        assert!(
            (e.position[0] - 2.0 * 1.995).abs() < 1e-3,
            "{:?}",
            e.position
        );
        assert!((e.velocity[0] - 2.0).abs() < 1e-3, "{:?}", e.velocity);
        assert_eq!(e.stale, 0);
    }

    #[test]
    fn repeated_frames_are_not_reused_and_staleness_is_flagged() {
        let mut o = Observer::new(ObserverConfig::default(), 200.0, false);
        let mut e = o.on_mocap(&frame(0, 0.0, 0.0, 0, 1.0));
        assert_eq!(e.stale, 0);
        for k in 1..40u64 {
            e = o.on_mocap(&frame(k, k as f64 * 0.005, 0.0, 0, 5.0));
        }
        // The repeated frame 0 carried x = 5 after the first time: must be ignored.
        assert!((e.position[0] - 1.0).abs() < 1e-9);
        assert_eq!(e.stale, 1);
        assert!((e.measurement_age_s - 0.195).abs() < 1e-9);
    }

    #[test]
    fn passthrough_reproduces_the_measurement() {
        let mut o = Observer::new(ObserverConfig::default(), 200.0, true);
        for k in 0..10u64 {
            let t = k as f64 * 0.005;
            let e = o.on_mocap(&frame(k, t, t, k, (3.0 * t).sin()));
            assert!((e.position[0] - (3.0 * t).sin()).abs() < 1e-12);
        }
    }
}
