//! What a path asks of the vehicle, and the fastest period it can be flown at.
//!
//! By differential flatness the inputs along `p*(t)` are the thrust
//! `a = |p̈ + g e3|` and the rotation rate of the thrust direction
//! `|ṅ| = |j − (n·j) n| / a` (see [`super::FigureEight::inputs`]), bounded by (3)
//! and (4). A path of shape `q(σ)` flown at period `T` has `p̈ = q''/T²` and
//! `j = q'''/T³`: the thrust tends to `g` and the rate to 0 as `T` grows, so a
//! long enough period is always feasible when `a_min < g < a_max`.
//!
//! **Fastest period.** The inputs are sampled at 4096 points of the period
//! (and at every joint of a piecewise path). The shortest feasible period is
//! bracketed by halving or doubling from 1 s, then bisected to a relative
//! `1e-10`. Feasibility need not be monotone in `T` (the minimum thrust can
//! first fall, then rise as `T` shrinks), so the result is the boundary the
//! bisection finds, not a proven global minimum; it is then checked with the
//! extremes refined between samples (golden-section search), and lengthened
//! in small steps until that check passes.

use super::figure_eight::{inputs_from, refined_max, BOUND_TOLERANCE};
use super::params::InputBounds;
use super::{ManeuverError, TrajectorySample};
use crate::math::{Vec3, GRAVITY};
use serde::Serialize;

/// Samples per period for the feasibility search and report.
pub const SAMPLES: usize = 4096;
/// Longest period searched, s.
pub const LONGEST_PERIOD_S: f64 = 1e4;

/// An extreme of an input along the path, and where it occurs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Extreme {
    /// The value (m/s² for thrust, °/s for the rate).
    pub value: f64,
    /// Time in the period, s.
    pub time_s: f64,
    /// Position there, m.
    pub position_m: [f64; 3],
}

/// The inputs one period of the path needs, against the bounds (3)–(4).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Feasibility {
    /// Largest mass-normalised thrust, m/s².
    pub max_thrust: Extreme,
    /// Smallest mass-normalised thrust, m/s².
    pub min_thrust: Extreme,
    /// Largest rotation rate of the thrust direction, °/s.
    pub max_rate: Extreme,
    /// True if all three are within the bounds (relative tolerance `1e-9`).
    pub feasible: bool,
}

impl Feasibility {
    /// Measures the inputs of `sample` over `[0, period)`: 4096 samples plus
    /// `joints` (times, s), each extreme refined between samples.
    pub fn measure(
        sample: impl Fn(f64) -> TrajectorySample,
        period: f64,
        joints: &[f64],
        bounds: &InputBounds,
    ) -> Self {
        let inputs = |t: f64| {
            let s = sample(t);
            inputs_from(s.acceleration, s.jerk)
        };
        let mut times: Vec<f64> = (0..SAMPLES)
            .map(|i| period * i as f64 / SAMPLES as f64)
            .chain(joints.iter().copied())
            .collect();
        times.sort_by(f64::total_cmp);
        let extreme = |sign: f64, pick: fn((f64, f64)) -> f64| -> Extreme {
            // The largest sample, refined on the intervals around it.
            let (mut best_t, mut best) = (0.0, f64::NEG_INFINITY);
            for &t in &times {
                let v = sign * pick(inputs(t));
                if v > best || v.is_nan() {
                    (best_t, best) = (t, v);
                }
            }
            let dt = period / SAMPLES as f64;
            let (lo, hi) = (best_t - dt, best_t + dt);
            let f = |s: f64| sign * pick(inputs(lo + (hi - lo) * s));
            let values: Vec<f64> = (0..=8).map(|i| f(i as f64 / 8.0)).collect();
            let refined = refined_max(&values, f).max(best);
            // Where the refined value is (closest sample of a fine grid).
            let (mut at, mut gap) = (best_t, f64::INFINITY);
            for i in 0..=256 {
                let t = lo + (hi - lo) * i as f64 / 256.0;
                let d = (sign * pick(inputs(t)) - refined).abs();
                if d < gap {
                    (at, gap) = (t, d);
                }
            }
            let t = at.rem_euclid(period);
            let p = sample(t).position;
            Extreme {
                value: sign * refined,
                time_s: t,
                position_m: [p.x, p.y, p.z],
            }
        };
        let max_thrust = extreme(1.0, |x| x.0);
        let min_thrust = extreme(-1.0, |x| x.0);
        let mut max_rate = extreme(1.0, |x| x.1);
        max_rate.value = max_rate.value.to_degrees();
        let feasible = max_thrust.value <= bounds.thrust_max_mps2 * (1.0 + BOUND_TOLERANCE)
            && min_thrust.value >= bounds.thrust_min_mps2 * (1.0 - BOUND_TOLERANCE)
            && max_rate.value <= bounds.rate_max_dps * (1.0 + BOUND_TOLERANCE);
        Self {
            max_thrust,
            min_thrust,
            max_rate,
            feasible,
        }
    }

    /// The first bound broken, as `(key, limit, needed, time_s)`.
    pub fn broken(&self, bounds: &InputBounds) -> Option<(&'static str, f64, f64, f64)> {
        let tol = BOUND_TOLERANCE;
        let above = |v: f64, limit: f64| v > limit || v.is_nan();
        if above(self.max_thrust.value, bounds.thrust_max_mps2 * (1.0 + tol)) {
            return Some((
                "thrust_max_mps2",
                bounds.thrust_max_mps2,
                self.max_thrust.value,
                self.max_thrust.time_s,
            ));
        }
        if above(
            -self.min_thrust.value,
            -bounds.thrust_min_mps2 * (1.0 - tol),
        ) {
            return Some((
                "thrust_min_mps2",
                bounds.thrust_min_mps2,
                self.min_thrust.value,
                self.min_thrust.time_s,
            ));
        }
        if above(self.max_rate.value, bounds.rate_max_dps * (1.0 + tol)) {
            return Some((
                "rate_max_dps",
                bounds.rate_max_dps,
                self.max_rate.value,
                self.max_rate.time_s,
            ));
        }
        None
    }
}

/// The bounds every kind needs: finite, `0 ≤ a_min < g < a_max`, `ω_max > 0`.
pub fn check_bounds(b: &InputBounds) -> Result<(), ManeuverError> {
    for (name, value) in [
        ("thrust_max_mps2", b.thrust_max_mps2),
        ("thrust_min_mps2", b.thrust_min_mps2),
        ("rate_max_dps", b.rate_max_dps),
    ] {
        if !value.is_finite() {
            return Err(ManeuverError::NotFinite { name, value });
        }
    }
    if b.rate_max_dps <= 0.0 {
        return Err(ManeuverError::NotPositive {
            name: "rate_max_dps",
            value: b.rate_max_dps,
        });
    }
    if b.thrust_max_mps2 <= GRAVITY {
        return Err(ManeuverError::ThrustMaxBelowGravity {
            value: b.thrust_max_mps2,
        });
    }
    if b.thrust_min_mps2 < 0.0 {
        return Err(ManeuverError::ThrustMinNegative {
            value: b.thrust_min_mps2,
        });
    }
    if b.thrust_min_mps2 >= GRAVITY {
        return Err(ManeuverError::invalid(
            "thrust_min_mps2",
            format!(
                "must be below g = {GRAVITY} m/s² (got {}): no period is slow enough",
                b.thrust_min_mps2
            ),
        ));
    }
    Ok(())
}

/// The shortest period at which the path of shape `q` (position and
/// derivatives with respect to `σ ∈ [0, 1)`) keeps the bounds, s; `joints` in
/// `σ` (see the module documentation).
pub fn fastest_period(
    q: impl Fn(f64) -> [Vec3; 5],
    joints: &[f64],
    bounds: &InputBounds,
) -> Result<f64, ManeuverError> {
    let sigmas: Vec<f64> = (0..SAMPLES)
        .map(|i| i as f64 / SAMPLES as f64)
        .chain(joints.iter().copied())
        .collect();
    let derivs: Vec<(Vec3, Vec3)> = sigmas
        .iter()
        .map(|&s| {
            let d = q(s);
            (d[2], d[3])
        })
        .collect();
    let (a_min, a_max, w_max) = (
        bounds.thrust_min_mps2 * (1.0 - BOUND_TOLERANCE),
        bounds.thrust_max_mps2 * (1.0 + BOUND_TOLERANCE),
        bounds.rate_max_dps.to_radians() * (1.0 + BOUND_TOLERANCE),
    );
    let sampled_ok = |t: f64| {
        let (i2, i3) = (1.0 / (t * t), 1.0 / (t * t * t));
        derivs.iter().all(|&(q2, q3)| {
            let (a, r) = inputs_from(q2 * i2, q3 * i3);
            a >= a_min && a <= a_max && r <= w_max
        })
    };
    let (mut lo, mut hi) = (0.5, 1.0);
    if sampled_ok(hi) {
        while sampled_ok(lo) {
            hi = lo;
            lo *= 0.5;
            if lo < 1e-6 {
                return Err(ManeuverError::invalid(
                    "maneuver",
                    "does not move enough to bound its period".into(),
                ));
            }
        }
    } else {
        lo = hi;
        while !sampled_ok(hi) {
            lo = hi;
            hi *= 2.0;
            if hi > LONGEST_PERIOD_S {
                return Err(ManeuverError::NoFeasiblePeriod {
                    longest_s: LONGEST_PERIOD_S,
                });
            }
        }
    }
    while hi - lo > 1e-10 * hi {
        let mid = 0.5 * (lo + hi);
        if sampled_ok(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    // Between samples the inputs may peak a little higher: lengthen until the
    // refined check passes.
    let sample_at = |period: f64| {
        let q = &q;
        move |t: f64| {
            let s = (t / period).rem_euclid(1.0);
            TrajectorySample::of_unit(&q(if s >= 1.0 { 0.0 } else { s }), period)
        }
    };
    let mut step = 1e-9;
    for _ in 0..64 {
        let joint_times: Vec<f64> = joints.iter().map(|s| s * hi).collect();
        if Feasibility::measure(sample_at(hi), hi, &joint_times, bounds).feasible {
            return Ok(hi);
        }
        hi *= 1.0 + step;
        step *= 2.0;
    }
    Err(ManeuverError::NoFeasiblePeriod { longest_s: hi })
}
