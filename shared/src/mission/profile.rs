//! Smooth one-dimensional motions: the building blocks of take-off, landing,
//! the time warps of entry and exit, and every stop.
//!
//! A [`RateRamp`] is a quintic Hermite polynomial for a *rate* `r(τ)` (a
//! velocity, or the warp rate `ṡ`) that matches `r`, `ṙ`, `r̈` at both ends, and
//! its integral `x(τ) = x0 + ∫ r`. Matching `ṙ` and `r̈` makes the integral's
//! second and third derivatives continuous where ramps join: a position set
//! point built from them has continuous acceleration and jerk, so the thrust
//! and body rates it asks for (by flatness, `maneuver::Maneuver::inputs`) are
//! continuous too.
//!
//! A [`SmoothMove`] is a rest-to-rest move over a distance with a speed and an
//! acceleration limit: a ramp up (`v = v_c S5(τ/T_a)`, `S5 = 10σ³ − 15σ⁴ + 6σ⁵`),
//! a cruise at `v_c`, and the mirrored ramp down. The peak acceleration of the
//! ramp is `15 v_c / (8 T_a)`, so `T_a = 15 v_c / (8 a_max)`; a move too short to
//! reach `v_max` lowers `v_c` to `sqrt(8 a_max d / 15)`.

/// A value and its first four time derivatives, `[x, ẋ, ẍ, x⃛, x⁗]` (units of
/// `x` per s^k).
pub type Jet = [f64; 5];

/// Largest relative growth of a stop ramp's duration per step of its search.
const STOP_SCAN_RATIO: f64 = 1.05;
/// Samples per candidate stop ramp when its acceleration is checked.
const STOP_SAMPLES: usize = 200;

/// A quintic Hermite rate profile and its integral (module doc).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RateRamp {
    /// Integral at `τ = 0` (position, m, or maneuver time, s).
    pub start: f64,
    /// Duration `D`, s (≥ 0). After it the rate stays at its final value.
    pub duration: f64,
    /// Coefficients of `r(τ) = Σ c_i τ^i`, τ in s.
    coeffs: [f64; 6],
}

impl RateRamp {
    /// The ramp from rate state `from = [r, ṙ, r̈]` to `to` over `duration` s,
    /// starting at integral `start`. A zero duration is a constant rate
    /// `from[0]` (only meaningful when `from == to`).
    pub fn new(start: f64, from: [f64; 3], to: [f64; 3], duration: f64) -> Self {
        let d = duration;
        if d <= 0.0 {
            return Self {
                start,
                duration: 0.0,
                coeffs: [from[0], 0.0, 0.0, 0.0, 0.0, 0.0],
            };
        }
        // In normalised time σ = τ/D (closed-form inverse of the end conditions).
        let c0 = from[0];
        let c1 = d * from[1];
        let c2 = 0.5 * d * d * from[2];
        let h0 = to[0] - (c0 + c1 + c2);
        let h1 = d * to[1] - (c1 + 2.0 * c2);
        let h2 = d * d * to[2] - 2.0 * c2;
        let c = [
            c0,
            c1,
            c2,
            10.0 * h0 - 4.0 * h1 + 0.5 * h2,
            -15.0 * h0 + 7.0 * h1 - h2,
            6.0 * h0 - 3.0 * h1 + 0.5 * h2,
        ];
        let mut coeffs = [0.0; 6];
        let mut scale = 1.0;
        for (out, ci) in coeffs.iter_mut().zip(c) {
            *out = ci / scale;
            scale *= d;
        }
        Self {
            start,
            duration,
            coeffs,
        }
    }

    /// A constant rate `rate` from integral `start`.
    pub fn constant(start: f64, rate: f64) -> Self {
        Self::new(start, [rate, 0.0, 0.0], [rate, 0.0, 0.0], 0.0)
    }

    /// Integral and its derivatives at time `tau` since the ramp's start. Before
    /// the start and after the end the rate is held at its end value (so the end
    /// rate's derivatives should be zero there for continuity).
    pub fn eval(&self, tau: f64) -> Jet {
        let d = self.duration;
        if tau <= 0.0 {
            let r0 = self.coeffs[0];
            return [self.start + r0 * tau, r0, 0.0, 0.0, 0.0];
        }
        if tau >= d {
            let end = self.eval_inside(d);
            return [end[0] + end[1] * (tau - d), end[1], 0.0, 0.0, 0.0];
        }
        self.eval_inside(tau)
    }

    fn eval_inside(&self, tau: f64) -> Jet {
        let c = &self.coeffs;
        // Horner for the integral and each derivative of r.
        let mut x = 0.0;
        for (i, ci) in c.iter().enumerate().rev() {
            x = x * tau + ci / (i + 1) as f64;
        }
        let mut out = [self.start + x * tau, 0.0, 0.0, 0.0, 0.0];
        for (k, o) in out.iter_mut().enumerate().skip(1) {
            // r^(k-1)(τ) = Σ_{i ≥ k-1} i!/(i-k+1)! c_i τ^(i-k+1)
            let m = k - 1;
            let mut acc = 0.0;
            for i in (m..6).rev() {
                let falling: f64 = ((i - m + 1)..=i).map(|q| q as f64).product();
                acc = acc * tau + falling * c[i];
            }
            *o = acc;
        }
        out
    }

    /// The rate state `[r, ṙ, r̈]` at `tau`.
    pub fn rate_state(&self, tau: f64) -> [f64; 3] {
        let j = self.eval(tau);
        [j[1], j[2], j[3]]
    }

    /// Time at which the ramp ends, relative to its start, s.
    pub fn end(&self) -> f64 {
        self.duration
    }

    /// The shortest stop from `state = [x, ẋ, ẍ, x⃛]` to rest whose acceleration
    /// `|ẍ|` stays within `accel_max` and whose rate never changes sign: candidate
    /// durations grow by 5 % from the least a constant deceleration would need
    /// (and at least `min_duration`). Returns the ramp starting at `state[0]`.
    pub fn stop(state: [f64; 4], accel_max: f64, min_duration: f64) -> RateRamp {
        let [x, v, a, j] = state;
        let mut d = (1.875 * v.abs() / accel_max).max(min_duration).max(1e-3);
        loop {
            let ramp = RateRamp::new(x, [v, a, j], [0.0; 3], d);
            let ok = (0..=STOP_SAMPLES).all(|i| {
                let s = ramp.eval(d * i as f64 / STOP_SAMPLES as f64);
                s[2].abs() <= accel_max * (1.0 + 1e-9) && s[1] * v.signum() >= -1e-12
            });
            // A stop exists for every state (its acceleration falls as 1/D); the
            // cap only guards against a non-finite state.
            if ok || d > 1e4 || !d.is_finite() {
                return ramp;
            }
            d *= STOP_SCAN_RATIO;
        }
    }
}

/// A rest-to-rest move over `distance` with speed and acceleration limits
/// (module doc): `x(τ)` from 0 to `distance`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SmoothMove {
    distance: f64,
    ramp_time: f64,
    cruise_time: f64,
    up: RateRamp,
    down: RateRamp,
}

impl SmoothMove {
    /// The move over `distance` m (≥ 0) at most at `speed_max` (> 0) and
    /// `accel_max` (> 0).
    pub fn new(distance: f64, speed_max: f64, accel_max: f64) -> Self {
        let distance = distance.max(0.0);
        let mut v = speed_max;
        if distance < 1.875 * v * v / accel_max {
            v = (distance * accel_max / 1.875).sqrt();
        }
        let ramp_time = 1.875 * v / accel_max;
        let cruise_time = if v > 0.0 {
            ((distance - v * ramp_time) / v).max(0.0)
        } else {
            0.0
        };
        let up = RateRamp::new(0.0, [0.0; 3], [v, 0.0, 0.0], ramp_time);
        let down_start = up.eval(ramp_time)[0] + v * cruise_time;
        let down = RateRamp::new(down_start, [v, 0.0, 0.0], [0.0; 3], ramp_time);
        Self {
            distance,
            ramp_time,
            cruise_time,
            up,
            down,
        }
    }

    /// Total duration, s.
    pub fn duration(&self) -> f64 {
        2.0 * self.ramp_time + self.cruise_time
    }

    /// Distance, m.
    pub fn distance(&self) -> f64 {
        self.distance
    }

    /// Position along the move and its derivatives at `tau` s after its start
    /// (held at the ends outside `[0, duration]`).
    pub fn eval(&self, tau: f64) -> Jet {
        if self.distance == 0.0 || tau <= 0.0 {
            return [0.0; 5];
        }
        let down_start = self.ramp_time + self.cruise_time;
        if tau < down_start {
            // The ramp up holds its final rate: that is the cruise.
            self.up.eval(tau)
        } else if tau < self.duration() {
            self.down.eval(tau - down_start)
        } else {
            [self.distance, 0.0, 0.0, 0.0, 0.0]
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramp_matches_its_end_conditions() {
        let r = RateRamp::new(2.0, [0.5, -1.0, 3.0], [1.5, 0.25, -2.0], 1.7);
        let a = r.eval_inside(0.0);
        assert_eq!(a[0], 2.0);
        for (got, want) in a[1..4].iter().zip([0.5, -1.0, 3.0]) {
            assert!((got - want).abs() < 1e-12, "{a:?}");
        }
        let b = r.eval_inside(1.7);
        for (got, want) in b[1..4].iter().zip([1.5, 0.25, -2.0]) {
            assert!((got - want).abs() < 1e-9, "{b:?}");
        }
        // The integral agrees with a trapezoidal sum of the rate.
        let n = 100_000;
        let h = 1.7 / n as f64;
        let sum: f64 = (0..n)
            .map(|i| 0.5 * h * (r.eval(i as f64 * h)[1] + r.eval((i + 1) as f64 * h)[1]))
            .sum();
        assert!((b[0] - 2.0 - sum).abs() < 1e-8);
    }

    #[test]
    fn ramp_from_rest_is_the_quintic_smoothstep() {
        let r = RateRamp::new(0.0, [0.0; 3], [2.0, 0.0, 0.0], 4.0);
        for sigma in [0.1f64, 0.3, 0.5, 0.9] {
            let s5 = 10.0 * sigma.powi(3) - 15.0 * sigma.powi(4) + 6.0 * sigma.powi(5);
            assert!((r.eval(4.0 * sigma)[1] - 2.0 * s5).abs() < 1e-12);
        }
        // ∫ S5 = 1/2: the ramp covers half the distance of a constant rate.
        assert!((r.eval(4.0)[0] - 4.0).abs() < 1e-12);
        // Held after the end.
        assert_eq!(r.eval(5.0), [6.0, 2.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn move_respects_limits_and_ends_at_rest() {
        for (d, v, a) in [(1.5, 1.0, 2.0), (0.1, 1.0, 2.0), (10.0, 0.5, 1.0)] {
            let m = SmoothMove::new(d, v, a);
            let n = 4000;
            let mut vmax: f64 = 0.0;
            let mut amax: f64 = 0.0;
            for i in 0..=n {
                let s = m.eval(m.duration() * i as f64 / n as f64);
                vmax = vmax.max(s[1].abs());
                amax = amax.max(s[2].abs());
            }
            assert!(
                vmax <= v * (1.0 + 1e-9) && amax <= a * (1.0 + 1e-6),
                "{d}: {vmax} {amax}"
            );
            let end = m.eval(m.duration());
            assert!((end[0] - d).abs() < 1e-9, "{end:?}");
            assert!(end[1].abs() < 1e-12);
        }
        // The long move reaches its speed limit; the short one its acceleration limit.
        let long = SmoothMove::new(10.0, 0.5, 1.0);
        assert!((long.eval(0.5 * long.duration())[1] - 0.5).abs() < 1e-12);
        let short = SmoothMove::new(0.1, 1.0, 2.0);
        let peak = (0..=1000)
            .map(|i| short.eval(short.duration() * i as f64 / 1000.0)[2].abs())
            .fold(0.0, f64::max);
        assert!((peak - 2.0).abs() < 1e-3, "{peak}");
        assert_eq!(SmoothMove::new(0.0, 1.0, 2.0).duration(), 0.0);
    }

    #[test]
    fn move_is_continuous_at_its_joints() {
        let m = SmoothMove::new(1.5, 1.0, 2.0);
        for t in [m.ramp_time, m.ramp_time + m.cruise_time, m.duration()] {
            let (a, b) = (m.eval(t - 1e-9), m.eval(t + 1e-9));
            for k in 0..4 {
                assert!((a[k] - b[k]).abs() < 1e-6, "t={t} k={k}: {a:?} {b:?}");
            }
        }
    }

    #[test]
    fn stop_respects_the_acceleration_limit_and_does_not_reverse() {
        for state in [
            [0.0, 1.0, 0.0, 0.0],
            [1.0, 0.8, 1.9, -3.0],
            [0.0, -0.5, -1.0, 0.0],
        ] {
            let r = RateRamp::stop(state, 2.0, 0.1);
            let d = r.end();
            for i in 0..=1000 {
                let s = r.eval(d * i as f64 / 1000.0);
                assert!(s[2].abs() <= 2.0 * (1.0 + 1e-6), "{state:?}: {s:?}");
                assert!(s[1] * state[1].signum() >= -1e-9, "{state:?}: {s:?}");
            }
            assert!(r.eval(d)[1].abs() < 1e-9);
        }
    }
}
