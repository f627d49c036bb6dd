//! The time warp `p*(s(t))` that carries the vehicle from rest into the
//! periodic maneuver and back to rest, with its feasibility check against the
//! input bounds (3)–(4).
//!
//! The maneuver time `s` advances at a rate `ṡ` given by a [`RateRamp`]: entry
//! ramps `ṡ` from 0 to λ, exit from λ to 0, a stop (abort) from wherever the
//! warp is to 0, and a change of speed from λ1 to λ2. By the chain rule the set
//! point `p = q(s)` of the nominal trajectory `q = p*` has
//!
//! ```text
//! ṗ = q′ ṡ
//! p̈ = q″ ṡ² + q′ s̈
//! p⃛ = q‴ ṡ³ + 3 q″ ṡ s̈ + q′ s⃛
//! ```
//!
//! With `ṡ, s̈, s⃛` continuous (the ramp is a quintic Hermite in `ṡ`) the set
//! point's acceleration and jerk are continuous, and so are the thrust and
//! body rates asked of the vehicle. For `ṡ = λ` constant this is exactly the
//! time scaling (25)–(27).
//!
//! # Feasibility
//!
//! Along a ramp the thrust `|p̈ + g e3|` and the rotation rate of the thrust
//! direction (see [`Maneuver::inputs`]) are sampled at least every
//! millisecond (and at 500 points) and compared with the maneuver's own bounds
//! (3)–(4); `ṡ` must not become negative. [`design_ramp`] starts from the
//! shortest duration allowed and lengthens the ramp in steps of 2 % until it is
//! feasible, and refuses it beyond the longest. At λ = 1 the figure-eight sits
//! on its thrust bound on the semicircles and on its rate bound on the splines,
//! so the bounds are compared with a relative tolerance of
//! [`RAMP_TOLERANCE`] (10⁻⁶, i.e. 0.0005 °/s at 500 °/s): where a ramp ends on a
//! binding point, the rate term `q′ s⃛` vanishes only linearly while the
//! shortfall of `q‴ ṡ³` vanishes cubically, which leaves an excess far below
//! any sensor's resolution in a short interval before the end.

use super::profile::{Jet, RateRamp};
use super::MissionError;
use crate::maneuver::{Maneuver, TrajectorySample};
use crate::math::Vec3;

/// Relative tolerance on the input bounds along a ramp (module doc).
pub const RAMP_TOLERANCE: f64 = 1e-6;
/// Relative step between candidate ramp durations.
const RAMP_SCAN_RATIO: f64 = 1.02;
/// Longest spacing of the feasibility samples along a ramp, s.
const CHECK_SPACING_S: f64 = 1e-3;
/// Fewest feasibility samples along a ramp.
const CHECK_MIN_SAMPLES: usize = 500;

/// The maneuver clock `s(t)` from a start time: `s(t) = ramp(t − t0)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Warp {
    /// Time at which the ramp starts, s.
    pub t0: f64,
    /// The rate profile of `s`.
    pub ramp: RateRamp,
}

impl Warp {
    /// `[s, ṡ, s̈, s⃛, s⁗]` at time `t` (s, dimensionless, 1/s, 1/s², 1/s³).
    pub fn clock(&self, t: f64) -> Jet {
        self.ramp.eval(t - self.t0)
    }

    /// Time at which the ramp reaches its final rate, s.
    pub fn end_time(&self) -> f64 {
        self.t0 + self.ramp.end()
    }

    /// The time near `guess` at which the clock reads `s` (Newton's method on
    /// `s(t)`; needs `ṡ > 0` there). Returns `guess` if the rate vanishes.
    pub fn time_at(&self, s: f64, guess: f64) -> f64 {
        let mut t = guess;
        for _ in 0..8 {
            let c = self.clock(t);
            if c[1] <= 0.0 {
                return t;
            }
            let dt = (c[0] - s) / c[1];
            t -= dt;
            if dt.abs() < 1e-13 {
                break;
            }
        }
        t
    }
}

/// Composes a function of `s` (value and three derivatives with respect to `s`)
/// with the clock `s(t)`: its value and three time derivatives (chain rule,
/// module doc).
pub fn compose(q: [Vec3; 4], s: &Jet) -> [Vec3; 4] {
    let (sd, sdd, sddd) = (s[1], s[2], s[3]);
    [
        q[0],
        q[1] * sd,
        q[2] * (sd * sd) + q[1] * sdd,
        q[3] * (sd * sd * sd) + q[2] * (3.0 * sd * sdd) + q[1] * sddd,
    ]
}

/// The nominal set point `p*(s(t))` and its derivatives for clock state `s`.
pub fn warped_sample(maneuver: &Maneuver, s: &Jet) -> TrajectorySample {
    let q = maneuver.sample(s[0]);
    let [position, velocity, acceleration, jerk] =
        compose([q.position, q.velocity, q.acceleration, q.jerk], s);
    TrajectorySample {
        position,
        velocity,
        acceleration,
        jerk,
    }
}

/// What the feasibility check measured along a ramp.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RampCheck {
    /// Duration of the ramp, s.
    pub duration_s: f64,
    /// True if the ramp is longer than the shortest allowed one.
    pub lengthened: bool,
    /// Largest mass-normalised thrust along the ramp, m/s².
    pub max_thrust_mps2: f64,
    /// Smallest mass-normalised thrust along the ramp, m/s².
    pub min_thrust_mps2: f64,
    /// Largest rotation rate of the thrust direction along the ramp, °/s.
    pub max_rate_dps: f64,
    /// Smallest warp rate `ṡ` along the ramp (must not be negative).
    pub min_rate: f64,
}

impl RampCheck {
    /// True if the ramp keeps the maneuver's bounds (3)–(4) and never runs backwards.
    pub fn feasible(&self, maneuver: &Maneuver) -> bool {
        let p = maneuver.bounds();
        self.max_thrust_mps2 <= p.thrust_max_mps2 * (1.0 + RAMP_TOLERANCE)
            && self.min_thrust_mps2 >= p.thrust_min_mps2 * (1.0 - RAMP_TOLERANCE)
            && self.max_rate_dps <= p.rate_max_dps * (1.0 + RAMP_TOLERANCE)
            && self.min_rate >= -1e-12
    }
}

/// Samples the inputs along `ramp` (module doc).
pub fn check_ramp(maneuver: &Maneuver, ramp: &RateRamp) -> RampCheck {
    let d = ramp.end();
    let n = ((d / CHECK_SPACING_S).ceil() as usize).max(CHECK_MIN_SAMPLES);
    let mut out = RampCheck {
        duration_s: d,
        lengthened: false,
        max_thrust_mps2: f64::NEG_INFINITY,
        min_thrust_mps2: f64::INFINITY,
        max_rate_dps: 0.0,
        min_rate: f64::INFINITY,
    };
    for i in 0..=n {
        let s = ramp.eval(d * i as f64 / n as f64);
        let (thrust, rate) = maneuver.inputs(&warped_sample(maneuver, &s));
        out.max_thrust_mps2 = out.max_thrust_mps2.max(thrust);
        out.min_thrust_mps2 = out.min_thrust_mps2.min(thrust);
        out.max_rate_dps = out.max_rate_dps.max(rate.to_degrees());
        out.min_rate = out.min_rate.min(s[1]);
    }
    out
}

/// The shortest feasible ramp of the clock from state `from = [s, ṡ, s̈, s⃛]` at
/// time `t0` to the constant rate `target`, between `min_duration_s` and
/// `max_duration_s` (module doc). `what` names the ramp in the error.
pub fn design_ramp(
    maneuver: &Maneuver,
    what: &'static str,
    t0: f64,
    from: [f64; 4],
    target: f64,
    min_duration_s: f64,
    max_duration_s: f64,
) -> Result<(Warp, RampCheck), MissionError> {
    let mut d = min_duration_s;
    let mut last = None;
    while d <= max_duration_s * (1.0 + 1e-12) {
        let ramp = RateRamp::new(from[0], [from[1], from[2], from[3]], [target, 0.0, 0.0], d);
        let mut check = check_ramp(maneuver, &ramp);
        if check.feasible(maneuver) {
            check.lengthened = d > min_duration_s;
            return Ok((Warp { t0, ramp }, check));
        }
        last = Some(check);
        d *= RAMP_SCAN_RATIO;
    }
    let check = last.unwrap_or(RampCheck {
        duration_s: min_duration_s,
        lengthened: false,
        max_thrust_mps2: f64::NAN,
        min_thrust_mps2: f64::NAN,
        max_rate_dps: f64::NAN,
        min_rate: f64::NAN,
    });
    Err(MissionError::RampInfeasible {
        what,
        from_s: min_duration_s,
        to_s: max_duration_s,
        max_thrust_mps2: check.max_thrust_mps2,
        max_rate_dps: check.max_rate_dps,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maneuver::FigureEightParams;

    fn eight() -> Maneuver {
        Maneuver::figure_eight(&FigureEightParams::default()).unwrap()
    }

    #[test]
    fn constant_rate_is_the_time_scaling() {
        let e = eight();
        let w = Warp {
            t0: 0.0,
            ramp: RateRamp::constant(0.0, 0.7),
        };
        for t in [0.1, 1.3, 2.9] {
            let a = warped_sample(&e, &w.clock(t));
            let b = e.sample_scaled(t, 0.7);
            assert!((a.position - b.position).norm() < 1e-12);
            assert!((a.velocity - b.velocity).norm() < 1e-12);
            assert!((a.acceleration - b.acceleration).norm() < 1e-10);
            assert!((a.jerk - b.jerk).norm() < 1e-9);
        }
    }

    #[test]
    fn composed_derivatives_match_finite_differences() {
        let e = eight();
        let ramp = RateRamp::new(0.2, [0.1, 0.4, -0.3], [0.9, 0.0, 0.0], 2.0);
        let w = Warp { t0: 1.0, ramp };
        let h = 1e-4;
        for t in [1.3, 2.0, 2.7] {
            let at = |t: f64| warped_sample(&e, &w.clock(t));
            let (m, c, p) = (at(t - h), at(t), at(t + h));
            let v = (p.position - m.position) / (2.0 * h);
            let a = (p.velocity - m.velocity) / (2.0 * h);
            let j = (p.acceleration - m.acceleration) / (2.0 * h);
            assert!((v - c.velocity).norm() < 1e-6, "{v} {}", c.velocity);
            assert!((a - c.acceleration).norm() < 1e-5);
            assert!((j - c.jerk).norm() < 1e-3, "{j} {}", c.jerk);
        }
    }

    #[test]
    fn entry_at_full_speed_is_feasible_and_a_short_one_is_lengthened() {
        let e = eight();
        let (warp, check) = design_ramp(&e, "entry", 0.0, [0.0; 4], 1.0, 2.0, 20.0).unwrap();
        assert!(check.feasible(&e));
        // An independent check of the bounds along the chosen ramp.
        let p = e.bounds();
        for i in 0..=4000 {
            let t = warp.end_time() * i as f64 / 4000.0;
            let (thrust, rate) = e.inputs(&warped_sample(&e, &warp.clock(t)));
            assert!(
                thrust <= p.thrust_max_mps2 * (1.0 + RAMP_TOLERANCE),
                "t={t}: {thrust}"
            );
            assert!(
                rate.to_degrees() <= p.rate_max_dps * (1.0 + RAMP_TOLERANCE),
                "t={t}"
            );
        }
        // A 0.3 s ramp to full speed asks for more than the vehicle has ...
        let short = RateRamp::new(0.0, [0.0; 3], [1.0, 0.0, 0.0], 0.3);
        assert!(!check_ramp(&e, &short).feasible(&e));
        // ... so the design lengthens it.
        let (_, long) = design_ramp(&e, "entry", 0.0, [0.0; 4], 1.0, 0.3, 20.0).unwrap();
        assert!(long.lengthened && long.duration_s > 0.3, "{long:?}");
        assert!(long.feasible(&e));
        // And refuses it when it may not be lengthened enough.
        let err = design_ramp(&e, "entry", 0.0, [0.0; 4], 1.0, 0.3, 0.35).unwrap_err();
        assert!(
            err.to_string().starts_with("no feasible entry ramp"),
            "{err}"
        );
    }
}
