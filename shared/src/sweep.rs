//! The closed loop's frequency response measured directly, as a reference for
//! what the identifier fits from the maneuver's iterations (issue 15): a
//! sinusoidal set point on one axis about hover, one frequency at a time,
//! through the same simulated vehicle, motion capture, observer and law
//! (5)–(9) as a flight, and the complex ratio of the estimated position to the
//! set point at that frequency. The learner measures its error from the same
//! estimates, so this is the response it identifies, Ĝ(ω), obtained without
//! the learner.
//!
//! Each point is averaged over several blocks of whole periods; the spread
//! between the blocks (gusts, mocap noise) gives its precision, so a fit of
//! (τ, ζ, d) to the points ([`fit_sweep`]) has confidence intervals of its own.
//! The sweep flies small motions at hover: the effective values near the
//! operating point of zero speed, not of the maneuver's 4–6 m/s (where drag
//! and saturation add to them). Pure: no clocks, time is the tick count.

use crate::config::Config;
use crate::control::PositionController;
use crate::dynamics::{Plant, PlantModel};
use crate::experiment::{tick_time, ExperimentError};
use crate::identification::{self, Estimate, FittedAxis};
use crate::math::{Complex, Vec3};
use crate::mocap::MocapSim;
use crate::msg::{self, Command, Header};
use crate::observer::Observer;
use crate::validate::ConfigError;
use std::f64::consts::PI;

/// How the sweep excites the loop.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepConfig {
    /// Set-point amplitude at low frequency, m. Typical 0.1–0.5.
    pub amplitude_m: f64,
    /// Largest set-point acceleration A·ω², m/s²: above it the amplitude
    /// shrinks as 1/ω², so the vehicle stays far from its bounds (3)–(4) at
    /// every frequency. Typical 1–3.
    pub max_acceleration_mps2: f64,
    /// Time flown before measuring, s (at least two periods are added): the
    /// transient of the loop dies out. Typical 2–5.
    pub settle_s: f64,
    /// Blocks averaged per frequency (each a whole number of periods, at
    /// least `block_s` long); their spread is the point's uncertainty. ≥ 2.
    pub blocks: usize,
    /// Shortest block, s. Typical 2–5.
    pub block_s: f64,
    /// Hover position, m (world frame, z up).
    pub position_m: [f64; 3],
}

impl Default for SweepConfig {
    fn default() -> Self {
        Self {
            amplitude_m: 0.2,
            max_acceleration_mps2: 2.0,
            settle_s: 3.0,
            blocks: 6,
            block_s: 3.0,
            position_m: [0.0, 0.0, 1.5],
        }
    }
}

/// The response of `axis` (0 x, 1 y, 2 z) of the loop `cfg` describes at each
/// frequency of `omegas` (rad/s), as [`Estimate`]s: Ĝ(ω) and its precision
/// 1/E|G − Ĝ|² from the spread of the blocks.
pub fn frequency_response(
    cfg: &Config,
    axis: usize,
    omegas: &[f64],
    sweep: &SweepConfig,
) -> Result<Vec<Estimate>, ExperimentError> {
    cfg.validate()?;
    let invalid = |key: &str, reason: String| {
        ExperimentError::Config(ConfigError::Invalid {
            key: format!("sweep.{key}"),
            reason,
        })
    };
    if axis > 2 {
        return Err(invalid("axis", format!("must be 0, 1 or 2 (got {axis})")));
    }
    let nyquist = PI * cfg.experiment.control_rate_hz;
    if let Some(&w) = omegas
        .iter()
        .find(|w| !w.is_finite() || **w <= 0.0 || **w >= nyquist)
    {
        return Err(invalid(
            "omega",
            format!("every frequency must be within (0, {nyquist:.1}) rad/s, the control rate's Nyquist limit (got {w})"),
        ));
    }
    for (key, v) in [
        ("amplitude_m", sweep.amplitude_m),
        ("max_acceleration_mps2", sweep.max_acceleration_mps2),
        ("block_s", sweep.block_s),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(invalid(
                key,
                format!("must be positive and finite (got {v})"),
            ));
        }
    }
    if !(sweep.settle_s.is_finite() && sweep.settle_s >= 0.0) {
        return Err(invalid(
            "settle_s",
            format!("must be finite and not negative (got {})", sweep.settle_s),
        ));
    }
    omegas
        .iter()
        .map(|&omega| measure(cfg, axis, omega, sweep))
        .collect()
}

/// (τ, ζ, d) fitted to a sweep's points, with ±2σ intervals; `None` with
/// fewer than two points. The same weighted fit as the identifier's.
pub fn fit_sweep(points: &[Estimate], cfg: &Config, axis: usize) -> Option<FittedAxis> {
    identification::fit_points(points, cfg.controller.axes()[axis])
}

/// One frequency: a fresh vehicle at hover, the set point
/// p̂ = p₀ + A sin(ωt) e_axis, settle, then `blocks` blocks of whole periods.
fn measure(
    cfg: &Config,
    axis: usize,
    omega: f64,
    sweep: &SweepConfig,
) -> Result<Estimate, ExperimentError> {
    let rate = cfg.experiment.control_rate_hz;
    let dt = 1.0 / rate;
    let period = 2.0 * PI / omega;
    let amplitude = sweep
        .amplitude_m
        .min(sweep.max_acceleration_mps2 / (omega * omega));
    let per_block = (sweep.block_s / period).ceil().max(1.0);
    let block_ticks = (per_block * period * rate).round() as u64;
    let settle_ticks = ((sweep.settle_s + 2.0 * period) * rate).round() as u64;
    let blocks = sweep.blocks.max(2);
    let center = Vec3::from(sweep.position_m);
    let axes = cfg.controller.axes();
    let mut plant = Plant::new(cfg.plant.clone(), axes, center, Vec3::zeros());
    let mut mocap = MocapSim::new(cfg.effective_mocap(), rate, cfg.plant.seed)?;
    // As in a flight: the nominal plant (exactly (10)) is measured ideally.
    let mut observer = Observer::new(
        cfg.observer.clone(),
        cfg.mocap.rate_hz,
        cfg.plant.model == PlantModel::Nominal,
    );
    let law = PositionController::new(cfg.controller.clone());
    let mut sums = vec![(Complex::new(0.0, 0.0), Complex::new(0.0, 0.0)); blocks];
    let total = settle_ticks + block_ticks * blocks as u64;
    for tick in 0..total {
        let t = tick_time(tick, rate);
        let truth = plant.state_sample(tick, t);
        let sample = mocap.on_truth(&truth);
        let est = observer.on_mocap(&sample);
        let mut setpoint = center;
        setpoint[axis] += amplitude * (omega * t).sin();
        let mut setpoint_velocity = Vec3::zeros();
        setpoint_velocity[axis] = amplitude * omega * (omega * t).cos();
        let r = *msg::quat(est.attitude).to_rotation_matrix().matrix();
        let out = law.compute(
            &setpoint,
            &msg::vec3(est.position),
            &msg::vec3(est.velocity),
            &r,
        );
        if tick >= settle_ticks {
            let block = ((tick - settle_ticks) / block_ticks) as usize;
            // The phasor e^{−jωt}: the projections onto it of the response
            // and of the excitation (about the hover point).
            let w = Complex::from_polar(1.0, -omega * t);
            sums[block].0 += w * (est.position[axis] - center[axis]);
            sums[block].1 += w * (setpoint[axis] - center[axis]);
        }
        let cmd = Command {
            header: Header::new(tick, tick, t, est.header.capture_time_s),
            thrust_mps2: out.thrust,
            body_rates: msg::arr3(&out.body_rates),
            setpoint_position: msg::arr3(&setpoint),
            setpoint_velocity: msg::arr3(&setpoint_velocity),
            fallback: 0,
            reserved: 0,
        };
        observer.on_command(&cmd);
        plant.apply(&cmd);
        plant.advance(dt);
    }
    let gains: Vec<Complex> = sums.iter().map(|(y, u)| y / u).collect();
    let n = gains.len() as f64;
    let mean = gains.iter().sum::<Complex>() / n;
    // Variance of the mean from the spread of the blocks.
    let spread = gains.iter().map(|g| (g - mean).norm_sqr()).sum::<f64>() / (n - 1.0);
    let variance = (spread / n).max(1e-12 * mean.norm_sqr());
    Ok(Estimate {
        omega,
        g: mean,
        precision: 1.0 / variance,
        prior_precision: 0.0,
        observations: blocks as u32,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quick() -> SweepConfig {
        SweepConfig {
            blocks: 3,
            block_s: 2.0,
            settle_s: 2.0,
            ..SweepConfig::default()
        }
    }

    #[test]
    fn on_the_nominal_plant_the_sweep_measures_eq_18() {
        // The nominal plant is exactly (10) with ideal measurement: the sweep
        // must give G(ω) = 1/(τ²(jω)² + 2ζτ jω + 1) of the controller's axes.
        let cfg = Config::from_toml("[plant]\nmodel = \"nominal\"\n", "t").unwrap();
        assert_eq!(cfg.plant.model, PlantModel::Nominal);
        let axis = cfg.controller.axes()[0];
        for omega in [1.0, 3.0, 8.0] {
            let e = &frequency_response(&cfg, 0, &[omega], &quick()).unwrap()[0];
            let g = FittedAxis::nominal(axis).response(omega);
            assert!(
                (e.g - g).norm() < 0.01 * g.norm(),
                "ω {omega}: {} vs {g}",
                e.g
            );
        }
    }

    #[test]
    fn bad_inputs_are_refused_not_flown() {
        let cfg = Config::default();
        let sweep = quick();
        for omega in [0.0, -1.0, f64::NAN, f64::INFINITY, 1e4] {
            let e = frequency_response(&cfg, 0, &[omega], &sweep).unwrap_err();
            assert!(e.to_string().contains("sweep.omega"), "{e}");
        }
        assert!(frequency_response(&cfg, 3, &[1.0], &sweep).is_err());
        let flat = SweepConfig {
            amplitude_m: 0.0,
            ..quick()
        };
        assert!(frequency_response(&cfg, 0, &[1.0], &flat).is_err());
    }

    #[test]
    fn a_sweep_is_bit_for_bit_repeatable() {
        let cfg = Config::from_toml("[plant]\nprofile = \"paper\"\n", "t").unwrap();
        let a = frequency_response(&cfg, 1, &[2.0, 6.0], &quick()).unwrap();
        let b = frequency_response(&cfg, 1, &[2.0, 6.0], &quick()).unwrap();
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.g.re.to_bits(), y.g.re.to_bits());
            assert_eq!(x.g.im.to_bits(), y.g.im.to_bits());
            assert_eq!(x.precision.to_bits(), y.precision.to_bits());
        }
    }

    #[test]
    fn the_paper_vehicle_lags_the_nominal_model() {
        // Latency and actuator lags add phase: at 6 rad/s the measured
        // response lags (18) by clearly more than the noise.
        let cfg = Config::from_toml("[plant]\nprofile = \"paper\"\n", "t").unwrap();
        let e = &frequency_response(&cfg, 0, &[6.0], &quick()).unwrap()[0];
        let nominal = FittedAxis::nominal(cfg.controller.axes()[0]).response(6.0);
        let lag = (nominal / e.g).arg();
        assert!(lag > 0.1, "extra phase lag {lag} rad");
        assert!(e.precision.is_finite() && e.precision > 0.0);
    }
}
