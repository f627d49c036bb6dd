//! Simulated motion capture: the vehicle's pose sampled at the mocap frame rate,
//! delivered after a latency, with noise and occasional tracking dropouts.
//!
//! One [`MocapSample`] is produced per control tick: the newest frame that has
//! been delivered by then. Between frames (mocap slower than control) and while
//! nothing new has arrived, the last frame is repeated with its frame number;
//! consumers act only on new frame numbers. A frame lost to a dropout is
//! delivered with `tracked = 0`, as a real system reports an occluded body.

use crate::math::{Quat, Vec3};
use crate::msg::{self, Header, MocapSample, VehicleState};
use crate::rng::Rng;
use crate::validate::{check_ranges, ConfigError};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Parameters of the simulated motion-capture system.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MocapConfig {
    /// Frame rate, Hz; the control rate must be an integer multiple of it. Typical 100–360.
    pub rate_hz: f64,
    /// Capture-to-delivery latency, s. Typical 0.002–0.02.
    pub latency_s: f64,
    /// Standard deviation of the position noise per axis, m. Typical 0.0001–0.002.
    pub position_noise_m: f64,
    /// Standard deviation of the attitude noise per axis, rad. Typical 0.0005–0.005.
    pub attitude_noise_rad: f64,
    /// Probability per frame that a dropout starts. Typical 0–0.01.
    pub dropout_probability: f64,
    /// Mean length of a dropout, s (exponentially distributed). Typical 0.005–0.1.
    pub dropout_mean_s: f64,
    /// Seed offset; the stream is seeded from `plant.seed` and this.
    pub seed_offset: u64,
    /// Fault injection: start of a forced tracking outage, s; negative: none.
    pub outage_start_s: f64,
    /// Fault injection: length of the forced outage, s.
    pub outage_duration_s: f64,
}

impl Default for MocapConfig {
    fn default() -> Self {
        Self {
            rate_hz: 200.0,
            latency_s: 0.008,
            position_noise_m: 0.0005,
            attitude_noise_rad: 0.001,
            dropout_probability: 0.002,
            dropout_mean_s: 0.02,
            seed_offset: 0,
            outage_start_s: -1.0,
            outage_duration_s: 0.0,
        }
    }
}

impl MocapConfig {
    /// Checks every field against its accepted range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_ranges!(self, "mocap", {
            rate_hz: 1.0, 10_000.0;
            latency_s: 0.0, 1.0;
            position_noise_m: 0.0, 1.0;
            attitude_noise_rad: 0.0, 1.0;
            dropout_probability: 0.0, 1.0;
            dropout_mean_s: 0.0, 10.0;
            outage_start_s: -1.0, 1e7;
            outage_duration_s: 0.0, 1e4;
        });
        Ok(())
    }

    /// An ideal measurement: no latency, noise or dropouts.
    pub fn ideal(&self) -> Self {
        Self {
            latency_s: 0.0,
            position_noise_m: 0.0,
            attitude_noise_rad: 0.0,
            dropout_probability: 0.0,
            ..self.clone()
        }
    }
}

/// Frame number of the placeholder sample sent before any frame has arrived.
pub const NO_FRAME: u64 = u64::MAX;

#[derive(Debug, Clone, PartialEq)]
struct Frame {
    deliver_at: f64,
    sample: MocapSample,
}

/// The simulated motion-capture system.
#[derive(Debug, Clone)]
pub struct MocapSim {
    cfg: MocapConfig,
    ticks_per_frame: u64,
    rng: Rng,
    in_flight: VecDeque<Frame>,
    last: Option<MocapSample>,
    frame: u64,
    dropout_until: f64,
    seq: u64,
}

impl MocapSim {
    /// A mocap system for a control loop at `control_rate_hz`, seeded with `seed`.
    pub fn new(cfg: MocapConfig, control_rate_hz: f64, seed: u64) -> Result<Self, ConfigError> {
        let ratio = control_rate_hz / cfg.rate_hz;
        if (ratio - ratio.round()).abs() > 1e-9 || ratio < 0.5 {
            return Err(ConfigError::Invalid {
                key: "mocap.rate_hz".into(),
                reason: format!(
                    "must divide the control rate {control_rate_hz} Hz (got {})",
                    cfg.rate_hz
                ),
            });
        }
        Ok(Self {
            rng: Rng::new(seed.wrapping_add(cfg.seed_offset), 2),
            ticks_per_frame: ratio.round() as u64,
            cfg,
            in_flight: VecDeque::new(),
            last: None,
            frame: 0,
            dropout_until: f64::NEG_INFINITY,
            seq: 0,
        })
    }

    /// Observes the true state at control tick `truth.header.tick` and returns the
    /// sample the mocap system delivers at that instant. Before the first frame
    /// arrives it is a placeholder with `frame = NO_FRAME` and `tracked = 0`.
    pub fn on_truth(&mut self, truth: &VehicleState) -> MocapSample {
        let t = truth.header.time_s;
        let tick = truth.header.tick;
        if tick.is_multiple_of(self.ticks_per_frame) {
            self.capture(truth);
        }
        while self
            .in_flight
            .front()
            .is_some_and(|f| f.deliver_at <= t + 1e-9)
        {
            self.last = self.in_flight.pop_front().map(|f| f.sample);
        }
        let mut out = self.last.unwrap_or(MocapSample {
            header: Header::new(0, tick, t, f64::NAN),
            frame: NO_FRAME,
            position: [0.0; 3],
            attitude: [1.0, 0.0, 0.0, 0.0],
            tracked: 0,
            reserved: 0,
        });
        out.header.seq = self.seq;
        out.header.tick = tick;
        out.header.time_s = t;
        self.seq += 1;
        out
    }

    fn capture(&mut self, truth: &VehicleState) {
        let t = truth.header.time_s;
        if self.cfg.dropout_probability > 0.0
            && t >= self.dropout_until
            && self.rng.uniform() < self.cfg.dropout_probability
        {
            let u = 1.0 - self.rng.uniform();
            self.dropout_until = t + (-u.ln()) * self.cfg.dropout_mean_s;
        }
        let in_outage = self.cfg.outage_start_s >= 0.0
            && t >= self.cfg.outage_start_s
            && t < self.cfg.outage_start_s + self.cfg.outage_duration_s;
        let tracked = t >= self.dropout_until && !in_outage;
        let n = self.cfg.position_noise_m;
        let noise = Vec3::new(self.rng.normal(), self.rng.normal(), self.rng.normal()) * n;
        let a = self.cfg.attitude_noise_rad;
        let rot = Vec3::new(self.rng.normal(), self.rng.normal(), self.rng.normal()) * a;
        let q = msg::quat(truth.attitude) * Quat::from_scaled_axis(rot);
        let p = msg::vec3(truth.position) + noise;
        let sample = MocapSample {
            header: Header::new(0, truth.header.tick, t, t),
            frame: self.frame,
            position: if tracked { msg::arr3(&p) } else { [0.0; 3] },
            attitude: if tracked {
                msg::arr4(&q)
            } else {
                [1.0, 0.0, 0.0, 0.0]
            },
            tracked: u32::from(tracked),
            reserved: 0,
        };
        self.frame += 1;
        self.in_flight.push_back(Frame {
            deliver_at: t + self.cfg.latency_s,
            sample,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth(tick: u64, x: f64) -> VehicleState {
        VehicleState {
            header: Header::new(tick, tick, tick as f64 * 0.005, f64::NAN),
            position: [x, 0.0, 0.0],
            attitude: [1.0, 0.0, 0.0, 0.0],
            ..VehicleState::default()
        }
    }

    #[test]
    fn latency_delays_delivery_by_whole_frames() {
        let cfg = MocapConfig {
            latency_s: 0.008,
            ..MocapConfig::default().ideal()
        };
        let mut m = MocapSim::new(cfg, 200.0, 1).unwrap();
        assert_eq!(m.on_truth(&truth(0, 0.0)).frame, NO_FRAME);
        assert_eq!(m.on_truth(&truth(1, 1.0)).tracked, 0);
        // Frame 0 (captured at 0 s) arrives at 8 ms, seen at the 10 ms tick.
        let s = m.on_truth(&truth(2, 2.0));
        assert_eq!(s.frame, 0);
        assert_eq!(s.position[0], 0.0);
        assert_eq!(s.header.capture_time_s, 0.0);
        assert_eq!(s.header.time_s, 0.01);
    }

    #[test]
    fn slower_mocap_repeats_frames() {
        let mut m = MocapSim::new(MocapConfig::default().ideal(), 400.0, 1).unwrap();
        let frames: Vec<u64> = (0..6)
            .map(|k| m.on_truth(&truth(k, k as f64)).frame)
            .collect();
        assert_eq!(frames, vec![0, 0, 1, 1, 2, 2]);
    }

    #[test]
    fn rate_must_divide_control_rate() {
        let cfg = MocapConfig {
            rate_hz: 300.0,
            ..MocapConfig::default()
        };
        assert!(MocapSim::new(cfg, 200.0, 1).is_err());
    }

    #[test]
    fn dropouts_are_seeded_and_reported() {
        let cfg = MocapConfig {
            dropout_probability: 0.05,
            ..MocapConfig::default()
        };
        let run = || {
            let mut m = MocapSim::new(cfg.clone(), 200.0, 9).unwrap();
            (0..2000)
                .map(|k| m.on_truth(&truth(k, 0.0)))
                .map(|s| (s.frame, s.tracked, s.position[0].to_bits()))
                .collect::<Vec<_>>()
        };
        let a = run();
        assert_eq!(a, run());
        let lost = a.iter().filter(|s| s.1 == 0).count();
        assert!(lost > 10 && lost < 1000, "lost {lost}");
    }
}
