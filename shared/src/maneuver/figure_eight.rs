//! The minimum-time figure-eight of Section V-A ("Nominal Maneuver Design").
//!
//! The maneuver flies around two obstacle points in the horizontal plane at a
//! constant height. It consists of two semicircles about the obstacle points and
//! two seventh-order polynomial splines connecting them, and it is executed as fast
//! as the input bounds (3) `a_min ≤ a ≤ a_max` and (4) `|ω| ≤ ω_max` allow.
//!
//! # Geometry and time origin
//!
//! The obstacle points lie at `(0, 0)` and `(L, 0)` (`L` = [`FigureEightParams::length_m`],
//! `Rs` = [`FigureEightParams::radius_m`]); `z` is constant at
//! [`FigureEightParams::height_m`]. One period of length `T = 2·T_c + 2·T_s` is made of
//! four segments, in this order:
//!
//! | time                    | segment                                                               |
//! |-------------------------|-----------------------------------------------------------------------|
//! | `[0, T_c)`              | left semicircle, counter-clockwise about `(0, 0)`, from `(0, Rs)` through `(−Rs, 0)` to `(0, −Rs)` |
//! | `[T_c, T_c + T_s)`      | spline A from `(0, −Rs)` to `(L, Rs)`                                  |
//! | `[T_c + T_s, 2T_c + T_s)` | right semicircle, clockwise about `(L, 0)`, from `(L, Rs)` through `(L + Rs, 0)` to `(L, −Rs)` |
//! | `[2T_c + T_s, T)`       | spline B from `(L, −Rs)` back to `(0, Rs)`                             |
//!
//! **The time origin `t = 0` is the start of the left semicircle, at `(0, Rs, height)`,
//! flying in the `−x` direction.** The two splines cross at `(L/2, 0)` (at
//! `t = T_c + T_s/2` and `t = 2T_c + 3T_s/2`), which makes the path a figure-eight
//! rather than an oval.
//!
//! # Design
//!
//! * **Semicircles.** At constant speed `v` on a circle of radius `Rs` the
//!   mass-normalised thrust is `sqrt((v²/Rs)² + g²)`, so the thrust bound (3) gives
//!   `v = sqrt(Rs·sqrt(a_max² − g²))`. The rotation rate of the thrust direction on the
//!   circle is `v³ / (Rs²·a)`; if that exceeds `ω_max` (4), `v` is lowered until it
//!   does not.
//! * **Splines.** Each spline is a seventh-order polynomial per axis that matches
//!   position, velocity, acceleration and jerk of the semicircles at both ends, so
//!   that the inputs (thrust and body rates) are continuous. Its duration is the
//!   shortest for which (3) and (4) hold everywhere along it. Feasibility is not
//!   monotone in the duration, so there is no bisection over the whole range:
//!   candidate durations are scanned upwards in steps of 0.2 % from a provable
//!   lower bound (the chord flown at full horizontal acceleration) to 100 times
//!   that bound. A candidate is rejected as soon as one of 257 samples violates a
//!   bound; otherwise it is accepted only if the extremes of the inputs, taken
//!   over 4097 samples and refined between samples by golden-section search, are
//!   within the bounds. Only the first feasible 0.2 % bracket is then refined by
//!   bisection, to a relative `1e-9`. At the junctions the thrust (or, when the
//!   semicircle is rate-limited, the rate) sits exactly at its bound, so the
//!   bounds are compared with a relative tolerance of `1e-9`.
//!
//! The design is the paper's: the fastest semicircle first, then the fastest
//! spline for it. It is not a joint optimum. For a few bounds no spline fits the
//! fastest semicircle although a slower one would (e.g. `rate_max_dps` = 211 with
//! the other defaults: the circle alone needs 210.9 °/s), and a lower `a_max` can
//! give a shorter period (with `L` = 3 m, `Rs` = 0.5 m, `a_max` = 15 m/s² flies
//! faster than 17.65 m/s²). In such cases the design reports the error, or the
//! slower maneuver, rather than searching for a slower semicircle.
//!
//! The body-rate bound is applied to the rotation rate of the thrust direction,
//! `|ṅ| = |j − (n·j) n| / a` with `n` the unit thrust direction and `j` the jerk, which
//! is the magnitude of the body rates about the two horizontal body axes when the
//! vehicle does not yaw. It bounds each of `|ω_x|`, `|ω_y|` from above, so
//! enforcing it is conservative with respect to (4).
//!
//! # Time scaling
//!
//! [`FigureEight::sample_scaled`] evaluates the time-scaled trajectory of
//! eqs. (25)–(27): `p*_λ(t) = p*(λ t)` with period `T/λ`.
//!
//! ```
//! use quad_ilc_core::maneuver::{FigureEight, FigureEightParams};
//!
//! let eight = FigureEight::design(&FigureEightParams::default()).unwrap();
//! assert!((eight.period() - 3.286).abs() < 0.01);
//! let s = eight.sample(0.0);
//! assert!((s.position.y - 0.75).abs() < 1e-12);
//! let (thrust, _rate) = eight.inputs(&s);
//! assert!((thrust - 17.65).abs() < 1e-9);
//! ```

use super::{ManeuverError, ManeuverSummary, TrajectorySample};
use crate::math::{Vec3, GRAVITY};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Relative tolerance when comparing the inputs with their bounds. The thrust
/// sits exactly at `a_max` at the spline junctions; without a tolerance the search
/// would depend on rounding.
pub(super) const BOUND_TOLERANCE: f64 = 1e-9;
/// Relative step between candidate spline durations in the upward scan.
const SCAN_RATIO: f64 = 1.002;
/// The scan gives up at this multiple of the lower bound on the spline duration.
const SCAN_SPAN: f64 = 100.0;
/// Samples per spline for the quick rejection of a candidate (a power of two).
const COARSE_SAMPLES: usize = 256;
/// Samples per spline for accepting a candidate (a power of two).
const DENSE_SAMPLES: usize = 4096;
/// Samples per spline for the summary figures (a power of two).
const SUMMARY_SAMPLES: usize = 8192;

/// Design parameters of the figure-eight (Section V-A).
///
/// The defaults are the paper's example: `L = 4 m`, `Rs = 0.75 m`,
/// `a_max = 1.8 g = 17.65 m/s²`, `ω_max = 500 °/s`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FigureEightParams {
    /// Distance `L` between the two obstacle points, m (> 0; typically 2–6 m).
    pub length_m: f64,
    /// Radius `Rs` of the semicircles about the obstacle points, m (> 0; typically
    /// 0.5–1.5 m).
    pub radius_m: f64,
    /// Upper thrust bound `a_max` of (3), mass-normalised, m/s² (> g = 9.81; typically
    /// 13–20 m/s², the paper uses 1.8 g = 17.65 m/s²).
    pub thrust_max_mps2: f64,
    /// Lower thrust bound `a_min` of (3), mass-normalised, m/s² (≥ 0 and below
    /// `thrust_max_mps2`). The default of 1.0 m/s² stands for the minimum propeller
    /// speed; it never binds on a level maneuver, whose thrust is at least g.
    pub thrust_min_mps2: f64,
    /// Body-rate bound `ω_max` of (4), °/s (> 0; typically 200–1000 °/s, the paper
    /// uses 500 °/s, the range of the gyroscopes).
    pub rate_max_dps: f64,
    /// Constant flight height `z` of the maneuver, m (any finite value; typically
    /// 1–2 m).
    pub height_m: f64,
}

impl Default for FigureEightParams {
    fn default() -> Self {
        Self {
            length_m: 4.0,
            radius_m: 0.75,
            thrust_max_mps2: 17.65,
            thrust_min_mps2: 1.0,
            rate_max_dps: 500.0,
            height_m: 1.5,
        }
    }
}

/// Planar kinematic state (x, y) of a boundary point.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Boundary {
    p: [f64; 2],
    v: [f64; 2],
    a: [f64; 2],
    j: [f64; 2],
}

/// A seventh-order polynomial per horizontal axis.
///
/// Stored as polynomials in the normalised time `σ = τ / duration ∈ [0, 1]`: entry
/// `[k][axis][i]` is the coefficient of `σ^i` of the `k`-th time derivative, already
/// divided by `duration^k`, so that each derivative is one Horner evaluation.
#[derive(Clone, Debug, PartialEq)]
struct Spline7 {
    duration: f64,
    derivs: [[[f64; 8]; 2]; 5],
}

impl Spline7 {
    /// The polynomial matching position, velocity, acceleration and jerk at both ends.
    ///
    /// With `σ = τ/D`, the coefficients `c0..c3` follow from the start, and
    /// `c4..c7` from the closed-form inverse of the 4×4 end-condition matrix.
    fn new(start: &Boundary, end: &Boundary, duration: f64) -> Self {
        let d = duration;
        let (d2, d3) = (d * d, d * d * d);
        let mut derivs = [[[0.0; 8]; 2]; 5];
        for axis in 0..2 {
            let c0 = start.p[axis];
            let c1 = d * start.v[axis];
            let c2 = 0.5 * d2 * start.a[axis];
            let c3 = d3 * start.j[axis] / 6.0;
            let r0 = end.p[axis] - (c0 + c1 + c2 + c3);
            let r1 = d * end.v[axis] - (c1 + 2.0 * c2 + 3.0 * c3);
            let r2 = d2 * end.a[axis] - (2.0 * c2 + 6.0 * c3);
            let r3 = d3 * end.j[axis] - 6.0 * c3;
            let c = [
                c0,
                c1,
                c2,
                c3,
                35.0 * r0 - 15.0 * r1 + 2.5 * r2 - r3 / 6.0,
                -84.0 * r0 + 39.0 * r1 - 7.0 * r2 + 0.5 * r3,
                70.0 * r0 - 34.0 * r1 + 6.5 * r2 - 0.5 * r3,
                -20.0 * r0 + 10.0 * r1 - 2.0 * r2 + r3 / 6.0,
            ];
            let mut scale = 1.0;
            for (k, deriv) in derivs.iter_mut().enumerate() {
                for i in k..8 {
                    let falling: f64 = ((i - k + 1)..=i).map(|m| m as f64).product();
                    deriv[axis][i - k] = falling * c[i] / scale;
                }
                scale *= d;
            }
        }
        Self { duration, derivs }
    }

    /// The `k`-th derivative (x, y) at normalised time `sigma`.
    #[inline]
    fn eval(&self, k: usize, sigma: f64) -> [f64; 2] {
        let mut out = [0.0; 2];
        for (axis, o) in out.iter_mut().enumerate() {
            let c = &self.derivs[k][axis];
            let mut acc = 0.0;
            for &ci in c[..8 - k].iter().rev() {
                acc = acc * sigma + ci;
            }
            *o = acc;
        }
        out
    }

    /// Full sample at time `tau` into the spline, at height `z`.
    fn sample(&self, tau: f64, z: f64) -> TrajectorySample {
        let sigma = tau / self.duration;
        let [p, v, a, j] = [0, 1, 2, 3].map(|k| self.eval(k, sigma));
        TrajectorySample {
            position: Vec3::new(p[0], p[1], z),
            velocity: Vec3::new(v[0], v[1], 0.0),
            acceleration: Vec3::new(a[0], a[1], 0.0),
            jerk: Vec3::new(j[0], j[1], 0.0),
        }
    }

    /// Snap (x, y) at time `tau` into the spline, m/s⁴.
    fn snap(&self, tau: f64) -> [f64; 2] {
        self.eval(4, tau / self.duration)
    }

    /// Thrust and thrust-direction rate at normalised time `sigma`.
    #[inline]
    fn inputs_at(&self, sigma: f64) -> (f64, f64) {
        let a = self.eval(2, sigma);
        let j = self.eval(3, sigma);
        planar_inputs(a, j)
    }

    /// Whether the inputs satisfy the bounds at `n + 1` evenly spaced points
    /// (`n` a power of two). A quick, sound rejection test: a violation at a sample
    /// is a violation. The points are visited coarse-to-fine (ends, middle,
    /// quarters, …) so that an infeasible candidate is rejected early.
    fn satisfies_sampled(&self, bounds: &Bounds, n: usize) -> bool {
        let ok = |i: usize| {
            let (a, r) = self.inputs_at(i as f64 / n as f64);
            bounds.admits(a, r)
        };
        if !ok(0) || !ok(n) {
            return false;
        }
        let mut step = n / 2;
        while step >= 1 {
            let mut i = step;
            while i < n {
                if !ok(i) {
                    return false;
                }
                i += 2 * step;
            }
            step /= 2;
        }
        true
    }

    /// Whether the inputs satisfy the bounds everywhere on the spline, judged by
    /// the refined extremes of [`Spline7::input_extremes`].
    fn satisfies(&self, bounds: &Bounds, n: usize) -> bool {
        let (thrust_min, thrust_max, rate_max) = self.input_extremes(n);
        thrust_min >= bounds.thrust_min
            && thrust_max <= bounds.thrust_max
            && rate_max <= bounds.rate_max
    }

    /// Extremes of the inputs on the spline: (min thrust, max thrust, max rate).
    ///
    /// The inputs are sampled at `n + 1` evenly spaced points, then every sampled
    /// local extremum close to the sampled global one (the ends included) is
    /// refined by a golden-section search over its two neighbouring intervals. This
    /// finds peaks between samples, in particular those right next to a junction,
    /// where an input sits exactly at its bound and the spline may leave the
    /// admissible set within the first sampling interval. A NaN anywhere makes the
    /// result NaN-free but infeasible (infinite extremes).
    fn input_extremes(&self, n: usize) -> (f64, f64, f64) {
        let mut thrust = Vec::with_capacity(n + 1);
        let mut rate = Vec::with_capacity(n + 1);
        for i in 0..=n {
            let (a, r) = self.inputs_at(i as f64 / n as f64);
            if a.is_nan() || r.is_nan() {
                return (f64::NEG_INFINITY, f64::INFINITY, f64::INFINITY);
            }
            thrust.push(a);
            rate.push(r);
        }
        let thrust_max = refined_max(&thrust, |s| self.inputs_at(s).0);
        let neg_thrust: Vec<f64> = thrust.iter().map(|a| -a).collect();
        let thrust_min = -refined_max(&neg_thrust, |s| -self.inputs_at(s).0);
        let rate_max = refined_max(&rate, |s| self.inputs_at(s).1);
        (thrust_min, thrust_max, rate_max)
    }
}

/// Maximum on `[0, 1]` of a smooth function `f`, given its values at `n + 1`
/// evenly spaced points (`values[i] = f(i/n)`).
///
/// Each sampled local maximum (ends included) within a relative `1e-3` of the
/// largest sample is refined by a golden-section search over the intervals on
/// either side of it.
pub(super) fn refined_max(values: &[f64], f: impl Fn(f64) -> f64) -> f64 {
    let Some(n) = values.len().checked_sub(1).filter(|&n| n > 0) else {
        return values.first().copied().unwrap_or(f64::NEG_INFINITY);
    };
    let sampled = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let window = 1e-3 * sampled.abs() + f64::MIN_POSITIVE;
    let mut best = sampled;
    for i in 0..=n {
        let v = values[i];
        let left_ok = i == 0 || values[i - 1] <= v;
        let right_ok = i == n || values[i + 1] <= v;
        if !(left_ok && right_ok && v >= sampled - window) {
            continue;
        }
        let lo = i.saturating_sub(1) as f64 / n as f64;
        let hi = (i + 1).min(n) as f64 / n as f64;
        best = best.max(golden_max(&f, lo, hi));
    }
    best
}

/// Golden-section search for the maximum of `f` on `[lo, hi]` (ends included).
fn golden_max(f: &impl Fn(f64) -> f64, mut lo: f64, mut hi: f64) -> f64 {
    const INV_PHI: f64 = 0.618_033_988_749_894_9;
    let mut best = f(lo).max(f(hi));
    let mut x1 = hi - INV_PHI * (hi - lo);
    let mut x2 = lo + INV_PHI * (hi - lo);
    let (mut f1, mut f2) = (f(x1), f(x2));
    for _ in 0..48 {
        if f1 >= f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - INV_PHI * (hi - lo);
            f1 = f(x1);
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + INV_PHI * (hi - lo);
            f2 = f(x2);
        }
    }
    best = best.max(f1).max(f2);
    best
}

/// Thrust `|acc + g e3|` and thrust-direction rate `|j − (n·j)n| / a` for a planar
/// acceleration and jerk (vertical components zero).
#[inline]
fn planar_inputs(acc: [f64; 2], jerk: [f64; 2]) -> (f64, f64) {
    // Scalar arithmetic (the same formula as `inputs_from`): this is the inner loop
    // of the design search.
    let (fx, fy, fz) = (acc[0], acc[1], GRAVITY);
    let a = (fx * fx + fy * fy + fz * fz).sqrt();
    let (nx, ny, nz) = (fx / a, fy / a, fz / a);
    let nj = nx * jerk[0] + ny * jerk[1];
    let (px, py, pz) = (jerk[0] - nj * nx, jerk[1] - nj * ny, -nj * nz);
    (a, (px * px + py * py + pz * pz).sqrt() / a)
}

/// Thrust and thrust-direction rate from acceleration and jerk (see
/// [`FigureEight::inputs`]).
#[inline]
pub(super) fn inputs_from(acc: Vec3, jerk: Vec3) -> (f64, f64) {
    let f = acc + Vec3::new(0.0, 0.0, GRAVITY);
    let a = f.norm();
    if a == 0.0 {
        let rate = if jerk.norm() == 0.0 {
            0.0
        } else {
            f64::INFINITY
        };
        return (0.0, rate);
    }
    let n = f / a;
    let perp = jerk - n * n.dot(&jerk);
    (a, perp.norm() / a)
}

/// The input bounds (3)–(4) with the comparison tolerance applied.
#[derive(Clone, Copy, Debug)]
struct Bounds {
    thrust_min: f64,
    thrust_max: f64,
    rate_max: f64,
}

impl Bounds {
    fn new(params: &FigureEightParams) -> Self {
        Self {
            thrust_min: params.thrust_min_mps2 * (1.0 - BOUND_TOLERANCE),
            thrust_max: params.thrust_max_mps2 * (1.0 + BOUND_TOLERANCE),
            rate_max: params.rate_max_dps.to_radians() * (1.0 + BOUND_TOLERANCE),
        }
    }

    /// Written so that NaN is never admitted.
    #[inline]
    fn admits(&self, thrust: f64, rate: f64) -> bool {
        thrust >= self.thrust_min && thrust <= self.thrust_max && rate <= self.rate_max
    }
}

/// A semicircle at constant speed: centre `(cx, 0)`, starting at `(cx, Rs)`,
/// turning counter-clockwise (`dir = +1`) or clockwise (`dir = −1`).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Semicircle {
    cx: f64,
    radius: f64,
    omega: f64,
    dir: f64,
}

impl Semicircle {
    /// Planar state at time `tau` into the semicircle; angle
    /// `θ = π/2 + dir·ω·τ`.
    fn boundary(&self, tau: f64) -> Boundary {
        let (r, w, dir) = (self.radius, self.omega, self.dir);
        let (s, c) = (PI / 2.0 + dir * w * tau).sin_cos();
        Boundary {
            p: [self.cx + r * c, r * s],
            v: [-dir * r * w * s, dir * r * w * c],
            a: [-r * w * w * c, -r * w * w * s],
            j: [dir * r * w * w * w * s, -dir * r * w * w * w * c],
        }
    }

    /// Snap (x, y) at time `tau` into the semicircle, m/s⁴: `ω⁴` times the
    /// offset from the centre.
    fn snap(&self, tau: f64) -> [f64; 2] {
        let (r, w) = (self.radius, self.omega);
        let (s, c) = (PI / 2.0 + self.dir * w * tau).sin_cos();
        let w4 = w * w * w * w;
        [r * w4 * c, r * w4 * s]
    }

    fn sample(&self, tau: f64, z: f64) -> TrajectorySample {
        let b = self.boundary(tau);
        TrajectorySample {
            position: Vec3::new(b.p[0], b.p[1], z),
            velocity: Vec3::new(b.v[0], b.v[1], 0.0),
            acceleration: Vec3::new(b.a[0], b.a[1], 0.0),
            jerk: Vec3::new(b.j[0], b.j[1], 0.0),
        }
    }
}

/// The designed periodic figure-eight maneuver `p*(t)`.
///
/// See the [module documentation](self) for the geometry and the time origin.
#[derive(Clone, Debug, PartialEq)]
pub struct FigureEight {
    params: FigureEightParams,
    circle_speed: f64,
    circle_time: f64,
    spline_time: f64,
    left: Semicircle,
    right: Semicircle,
    spline_a: Spline7,
    spline_b: Spline7,
    summary: ManeuverSummary,
}

/// Checks the parameters, in the order of the fields.
fn validate(p: &FigureEightParams) -> Result<(), ManeuverError> {
    let fields = [
        ("length_m", p.length_m),
        ("radius_m", p.radius_m),
        ("thrust_max_mps2", p.thrust_max_mps2),
        ("thrust_min_mps2", p.thrust_min_mps2),
        ("rate_max_dps", p.rate_max_dps),
        ("height_m", p.height_m),
    ];
    for (name, value) in fields {
        if !value.is_finite() {
            return Err(ManeuverError::NotFinite { name, value });
        }
    }
    for (name, value) in [
        ("length_m", p.length_m),
        ("radius_m", p.radius_m),
        ("rate_max_dps", p.rate_max_dps),
    ] {
        if value <= 0.0 {
            return Err(ManeuverError::NotPositive { name, value });
        }
    }
    if p.thrust_max_mps2 <= GRAVITY {
        return Err(ManeuverError::ThrustMaxBelowGravity {
            value: p.thrust_max_mps2,
        });
    }
    if p.thrust_min_mps2 < 0.0 {
        return Err(ManeuverError::ThrustMinNegative {
            value: p.thrust_min_mps2,
        });
    }
    if p.thrust_min_mps2 >= p.thrust_max_mps2 {
        return Err(ManeuverError::ThrustMinNotBelowMax {
            value: p.thrust_min_mps2,
            thrust_max: p.thrust_max_mps2,
        });
    }
    Ok(())
}

/// Rotation rate of the thrust direction on a circle of radius `rs` at speed `v`:
/// `|j| / a = (v³/Rs²) / sqrt((v²/Rs)² + g²)` (the jerk is perpendicular to `n`).
fn circle_rate(v: f64, rs: f64) -> f64 {
    let centripetal = v * v / rs;
    (v * centripetal / rs) / centripetal.hypot(GRAVITY)
}

/// Fastest semicircle speed satisfying (3)–(4); see the module documentation.
fn circle_speed(p: &FigureEightParams) -> Result<f64, ManeuverError> {
    let rs = p.radius_m;
    let horizontal = (p.thrust_max_mps2.powi(2) - GRAVITY * GRAVITY).sqrt();
    let v_thrust = (rs * horizontal).sqrt();
    let rate_max = p.rate_max_dps.to_radians();
    let v = if circle_rate(v_thrust, rs) <= rate_max {
        v_thrust
    } else {
        // The rate grows monotonically with v: bisect, keeping the feasible side.
        let (mut lo, mut hi) = (0.0, v_thrust);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if mid <= lo || mid >= hi {
                break;
            }
            if circle_rate(mid, rs) <= rate_max {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        lo
    };
    let thrust = (v * v / rs).hypot(GRAVITY);
    if !(v > 0.0 && thrust >= p.thrust_min_mps2 * (1.0 - BOUND_TOLERANCE)) {
        return Err(ManeuverError::NoCircleSpeed {
            thrust_min: p.thrust_min_mps2,
            rate_max_dps: p.rate_max_dps,
        });
    }
    Ok(v)
}

impl FigureEight {
    /// Designs the fastest figure-eight for `params` that satisfies the input
    /// bounds (3)–(4) (thrust in `[thrust_min, thrust_max]`, thrust-direction rate
    /// at most `rate_max`).
    ///
    /// # Errors
    ///
    /// Non-finite, non-positive or inconsistent parameters, and bounds that no
    /// semicircle speed or no spline duration up to 100 times its lower bound can
    /// meet. Never panics.
    pub fn design(params: &FigureEightParams) -> Result<FigureEight, ManeuverError> {
        validate(params)?;
        let v = circle_speed(params)?;
        let rs = params.radius_m;
        let omega = v / rs;
        let circle_time = PI * rs / v;
        let left = Semicircle {
            cx: 0.0,
            radius: rs,
            omega,
            dir: 1.0,
        };
        let right = Semicircle {
            cx: params.length_m,
            radius: rs,
            omega,
            dir: -1.0,
        };
        let a_start = left.boundary(circle_time);
        let a_end = right.boundary(0.0);
        let b_start = right.boundary(circle_time);
        let b_end = left.boundary(0.0);
        let bounds = Bounds::new(params);
        let make = |ts: f64| {
            (
                Spline7::new(&a_start, &a_end, ts),
                Spline7::new(&b_start, &b_end, ts),
            )
        };
        // Dense acceptance checks both splines (they are mirror images of each other
        // in exact arithmetic, so the coarse rejection looks at A only).
        let coarse_ok =
            |ts: f64| Spline7::new(&a_start, &a_end, ts).satisfies_sampled(&bounds, COARSE_SAMPLES);
        let dense_ok = |ts: f64| {
            let (a, b) = make(ts);
            a.satisfies(&bounds, DENSE_SAMPLES) && b.satisfies(&bounds, DENSE_SAMPLES)
        };
        let feasible = |ts: f64| coarse_ok(ts) && dense_ok(ts);

        // Lower bound: the spline covers at least the chord D between its ends; the
        // horizontal acceleration is at most h = sqrt(a_max² − g²), so the distance
        // flown in time Ts starting and ending at speed v is at most v·Ts + h·Ts²/4.
        let chord = params.length_m.hypot(2.0 * rs);
        let horizontal = (params.thrust_max_mps2.powi(2) - GRAVITY * GRAVITY).sqrt();
        let lower = 2.0 * chord / (v + (v * v + horizontal * chord).sqrt());
        let upper = SCAN_SPAN * lower;
        let steps = (SCAN_SPAN.ln() / SCAN_RATIO.ln()).ceil() as usize;

        let mut found = None;
        if lower.is_finite() && lower > 0.0 {
            let mut prev = lower;
            for k in 1..=steps {
                let ts = lower * SCAN_RATIO.powi(k as i32);
                if feasible(ts) {
                    found = Some((prev, ts));
                    break;
                }
                prev = ts;
            }
        }
        let Some((mut lo, mut hi)) = found else {
            return Err(Self::blame(params, lower, upper, steps, &make));
        };
        // Refine the first feasible bracket; `hi` stays feasible throughout.
        for _ in 0..64 {
            if hi - lo <= BOUND_TOLERANCE * hi {
                break;
            }
            let mid = 0.5 * (lo + hi);
            if feasible(mid) {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        let spline_time = hi;
        let (spline_a, spline_b) = make(spline_time);
        let mut eight = FigureEight {
            params: *params,
            circle_speed: v,
            circle_time,
            spline_time,
            left,
            right,
            spline_a,
            spline_b,
            summary: ManeuverSummary {
                period_s: 0.0,
                mean_speed_mps: 0.0,
                max_speed_mps: 0.0,
                circle_time_s: Some(0.0),
                spline_time_s: Some(0.0),
                max_thrust_mps2: 0.0,
                max_rate_dps: 0.0,
                path_length_m: 0.0,
            },
        };
        eight.summary = eight.compute_summary();
        Ok(eight)
    }

    /// Names the bound that defeated the spline search: one that no candidate
    /// duration met, or all of them jointly.
    fn blame(
        params: &FigureEightParams,
        lower: f64,
        upper: f64,
        steps: usize,
        make: &dyn Fn(f64) -> (Spline7, Spline7),
    ) -> ManeuverError {
        let (mut rate_met, mut min_met, mut max_met) = (false, false, false);
        if lower.is_finite() && lower > 0.0 {
            let bounds = Bounds::new(params);
            for k in 1..=steps {
                let (a, _) = make(lower * SCAN_RATIO.powi(k as i32));
                let (tmin, tmax, rmax) = a.input_extremes(COARSE_SAMPLES);
                rate_met |= rmax <= bounds.rate_max;
                min_met |= tmin >= bounds.thrust_min;
                max_met |= tmax <= bounds.thrust_max;
                if rate_met && min_met && max_met {
                    break;
                }
            }
        }
        let (from_s, to_s) = (lower, upper);
        let single = |name, value| ManeuverError::NoSplineDuration {
            name,
            value,
            from_s,
            to_s,
        };
        if !rate_met {
            single("rate_max_dps", params.rate_max_dps)
        } else if !min_met {
            single("thrust_min_mps2", params.thrust_min_mps2)
        } else if !max_met {
            single("thrust_max_mps2", params.thrust_max_mps2)
        } else {
            ManeuverError::NoSplineDurationJointly {
                rate_max_dps: params.rate_max_dps,
                thrust_max: params.thrust_max_mps2,
                thrust_min: params.thrust_min_mps2,
                from_s,
                to_s,
            }
        }
    }

    /// Figures of merit by dense sampling with refined peaks; the arc length of
    /// the splines by the composite Simpson rule.
    fn compute_summary(&self) -> ManeuverSummary {
        let z = self.params.height_m;
        let n = SUMMARY_SAMPLES;
        let mut max_speed = self.circle_speed;
        let (mut max_thrust, mut max_rate) = self.inputs(&self.left.sample(0.0, z));
        let mut path_length = 2.0 * PI * self.params.radius_m;
        for spline in [&self.spline_a, &self.spline_b] {
            let speed_at = |sigma: f64| {
                let v = spline.eval(1, sigma);
                v[0].hypot(v[1])
            };
            let speeds: Vec<f64> = (0..=n).map(|i| speed_at(i as f64 / n as f64)).collect();
            let simpson: f64 = speeds
                .iter()
                .enumerate()
                .map(|(i, v)| {
                    let weight = if i == 0 || i == n {
                        1.0
                    } else if i % 2 == 1 {
                        4.0
                    } else {
                        2.0
                    };
                    weight * v
                })
                .sum();
            path_length += simpson * spline.duration / (3.0 * n as f64);
            max_speed = max_speed.max(refined_max(&speeds, speed_at));
            let (_, thrust, rate) = spline.input_extremes(n);
            max_thrust = max_thrust.max(thrust);
            max_rate = max_rate.max(rate);
        }
        let period = self.period();
        ManeuverSummary {
            period_s: period,
            mean_speed_mps: path_length / period,
            max_speed_mps: max_speed,
            circle_time_s: Some(self.circle_time),
            spline_time_s: Some(self.spline_time),
            max_thrust_mps2: max_thrust,
            max_rate_dps: max_rate.to_degrees(),
            path_length_m: path_length,
        }
    }

    /// The parameters the maneuver was designed for.
    pub fn params(&self) -> &FigureEightParams {
        &self.params
    }

    /// Period `T = 2·T_c + 2·T_s`, s.
    pub fn period(&self) -> f64 {
        2.0 * (self.circle_time + self.spline_time)
    }

    /// Duration `T_c` of one semicircle, s.
    pub fn circle_time(&self) -> f64 {
        self.circle_time
    }

    /// Duration `T_s` of one spline, s.
    pub fn spline_time(&self) -> f64 {
        self.spline_time
    }

    /// Constant speed on the semicircles, m/s.
    pub fn circle_speed(&self) -> f64 {
        self.circle_speed
    }

    /// The nominal trajectory `p*(t)` and its first three derivatives.
    ///
    /// `t` is in seconds from the start of the left semicircle and is wrapped into
    /// `[0, T)`, so negative times and times of many periods are fine. A NaN `t`
    /// gives a NaN sample.
    pub fn sample(&self, t: f64) -> TrajectorySample {
        let tau = self.wrap(t);
        let (tc, ts, z) = (self.circle_time, self.spline_time, self.params.height_m);
        if tau < tc {
            self.left.sample(tau, z)
        } else if tau < tc + ts {
            self.spline_a.sample(tau - tc, z)
        } else if tau < 2.0 * tc + ts {
            self.right.sample(tau - tc - ts, z)
        } else {
            self.spline_b.sample(tau - 2.0 * tc - ts, z)
        }
    }

    /// `t` wrapped into `[0, T)`.
    fn wrap(&self, t: f64) -> f64 {
        let period = self.period();
        let tau = t.rem_euclid(period);
        if tau >= period {
            // rem_euclid of a tiny negative number can round up to the period.
            0.0
        } else {
            tau
        }
    }

    /// The snap (fourth derivative) of `p*(t)`, m/s⁴. The splines match position
    /// to jerk at their ends, so the snap jumps at the four junctions; it is
    /// finite everywhere.
    pub fn snap(&self, t: f64) -> Vec3 {
        let tau = self.wrap(t);
        let (tc, ts) = (self.circle_time, self.spline_time);
        let s = if tau < tc {
            self.left.snap(tau)
        } else if tau < tc + ts {
            self.spline_a.snap(tau - tc)
        } else if tau < 2.0 * tc + ts {
            self.right.snap(tau - tc - ts)
        } else {
            self.spline_b.snap(tau - 2.0 * tc - ts)
        };
        Vec3::new(s[0], s[1], 0.0)
    }

    /// The times of the four junctions in `[0, T)`: semicircle to spline A,
    /// spline A to the right semicircle, and so on, s.
    pub fn joints(&self) -> [f64; 4] {
        let (tc, ts) = (self.circle_time, self.spline_time);
        [0.0, tc, tc + ts, 2.0 * tc + ts]
    }

    /// The time-scaled trajectory of eqs. (25)–(27): `p*_λ(t) = p*(λ t)`, whose
    /// period is `T/λ`. By the chain rule the velocity is scaled by `λ`, the
    /// acceleration by `λ²` and the jerk by `λ³`. `λ = 1` is the nominal speed; the
    /// paper learns at `λ < 1` first.
    pub fn sample_scaled(&self, t: f64, lambda: f64) -> TrajectorySample {
        self.sample(lambda * t).time_scaled(lambda)
    }

    /// The inputs needed to fly a sample, by differential flatness of (1)–(2):
    /// `(a, |ṅ|)` where the mass-normalised thrust is `a = |p̈ + g e3|` in m/s², the
    /// thrust direction `n = (p̈ + g e3)/a`, and its rotation rate
    /// `|ṅ| = |j − (n·j) n| / a` in rad/s (the body-rate magnitude about the
    /// horizontal body axes, without yaw). These are the quantities bounded by (3)
    /// and (4). For zero thrust the rate is reported as infinite (zero if the jerk
    /// is zero too).
    pub fn inputs(&self, s: &TrajectorySample) -> (f64, f64) {
        inputs_from(s.acceleration, s.jerk)
    }

    /// Figures of merit (computed once at design time, by dense sampling).
    pub fn summary(&self) -> ManeuverSummary {
        self.summary
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn default_eight() -> FigureEight {
        FigureEight::design(&FigureEightParams::default()).expect("default design")
    }

    #[test]
    fn default_matches_reference_numbers() {
        let e = default_eight();
        let s = e.summary();
        // Paper: T = 3.3 s, mean speed 4 m/s, top speed 6 m/s; notes: 3.286 s,
        // 4.05 m/s, 6.02 m/s, spline 0.933 s, semicircle 0.710 s.
        assert!((s.period_s - 3.286).abs() < 0.005, "{s:?}");
        assert!((s.mean_speed_mps - 4.05).abs() < 0.01, "{s:?}");
        assert!((s.max_speed_mps - 6.02).abs() < 0.01, "{s:?}");
        assert!((s.spline_time_s.unwrap() - 0.933).abs() < 0.001, "{s:?}");
        assert!((s.circle_time_s.unwrap() - 0.710).abs() < 0.001, "{s:?}");
        assert!((s.max_thrust_mps2 - 17.65).abs() < 1e-6, "{s:?}");
        // The rate bound binds on the splines.
        assert!(s.max_rate_dps <= 500.0 * (1.0 + 1e-6), "{s:?}");
        assert!(s.max_rate_dps > 499.9, "{s:?}");
        assert_eq!(s.period_s, e.period());
        assert_eq!(e.params(), &FigureEightParams::default());
    }

    #[test]
    fn circle_speed_is_thrust_limited_by_default() {
        let e = default_eight();
        let v = (0.75 * (17.65f64.powi(2) - GRAVITY * GRAVITY).sqrt()).sqrt();
        assert!((e.circle_speed() - v).abs() < 1e-12);
        assert!((e.circle_time() - PI * 0.75 / v).abs() < 1e-12);
    }

    #[test]
    fn circle_speed_reduced_when_rate_binds() {
        // On the default circle the thrust direction turns at about 211 °/s.
        let p = FigureEightParams {
            rate_max_dps: 150.0,
            ..Default::default()
        };
        let v = circle_speed(&p).unwrap();
        assert!(v < 3.3);
        assert!((circle_rate(v, 0.75).to_degrees() - 150.0).abs() < 1e-6);
    }

    #[test]
    fn spline_is_shortest_feasible() {
        let e = default_eight();
        let bounds = Bounds::new(e.params());
        assert!(e.spline_a.satisfies(&bounds, 16384));
        assert!(e.spline_b.satisfies(&bounds, 16384));
        let a_start = e.left.boundary(e.circle_time);
        let a_end = e.right.boundary(0.0);
        let shorter = Spline7::new(&a_start, &a_end, e.spline_time * (1.0 - 1e-6));
        assert!(!shorter.satisfies(&bounds, 16384));
    }

    #[test]
    fn spline_matches_boundary_conditions() {
        let e = default_eight();
        let start = e.left.boundary(e.circle_time);
        let end = e.right.boundary(0.0);
        let sp = &e.spline_a;
        for (sigma, b) in [(0.0, start), (1.0, end)] {
            let got = [0, 1, 2, 3].map(|k| sp.eval(k, sigma));
            let want = [b.p, b.v, b.a, b.j];
            for k in 0..4 {
                for axis in 0..2 {
                    let scale = 1.0 + want[k][axis].abs();
                    assert!(
                        (got[k][axis] - want[k][axis]).abs() < 1e-10 * scale,
                        "k={k} axis={axis} sigma={sigma}: {} vs {}",
                        got[k][axis],
                        want[k][axis]
                    );
                }
            }
        }
    }

    #[test]
    fn segment_endpoints() {
        let e = default_eight();
        let (tc, ts) = (e.circle_time(), e.spline_time());
        let cases = [
            (0.0, [0.0, 0.75]),
            (tc / 2.0, [-0.75, 0.0]),
            (tc, [0.0, -0.75]),
            (tc + ts / 2.0, [2.0, 0.0]),
            (tc + ts, [4.0, 0.75]),
            (1.5 * tc + ts, [4.75, 0.0]),
            (2.0 * tc + ts, [4.0, -0.75]),
            (2.0 * tc + 1.5 * ts, [2.0, 0.0]),
        ];
        for (t, [x, y]) in cases {
            let p = e.sample(t).position;
            assert!(
                (p.x - x).abs() < 1e-9 && (p.y - y).abs() < 1e-9,
                "t={t}: {p:?}"
            );
            assert_eq!(p.z, 1.5);
        }
    }

    #[test]
    fn sample_wraps_time() {
        let e = default_eight();
        let t_period = e.period();
        for &t in &[0.1, 1.0, 2.5, 3.2] {
            let a = e.sample(t).position;
            let b = e.sample(t - 3.0 * t_period).position;
            let c = e.sample(t + 1000.0 * t_period).position;
            assert!((a - b).norm() < 1e-9 && (a - c).norm() < 1e-8);
        }
        let tiny = e.sample(-1e-300).position;
        assert!((tiny - e.sample(0.0).position).norm() < 1e-12);
        assert!(e.sample(f64::NAN).position.x.is_nan());
    }

    #[test]
    fn scaled_sample_scales_derivatives() {
        let e = default_eight();
        let lambda = 0.7;
        let t = 1.234;
        let s = e.sample(lambda * t);
        let sl = e.sample_scaled(t, lambda);
        assert_eq!(sl.position, s.position);
        assert!((sl.velocity - s.velocity * lambda).norm() < 1e-12);
        assert!((sl.acceleration - s.acceleration * lambda.powi(2)).norm() < 1e-12);
        assert!((sl.jerk - s.jerk * lambda.powi(3)).norm() < 1e-12);
    }

    #[test]
    fn inputs_hover_and_circle() {
        let e = default_eight();
        let hover = TrajectorySample {
            position: Vec3::zeros(),
            velocity: Vec3::zeros(),
            acceleration: Vec3::zeros(),
            jerk: Vec3::zeros(),
        };
        assert_eq!(e.inputs(&hover), (GRAVITY, 0.0));
        let free_fall = TrajectorySample {
            acceleration: Vec3::new(0.0, 0.0, -GRAVITY),
            ..hover
        };
        assert_eq!(e.inputs(&free_fall), (0.0, 0.0));
        let (thrust, rate) = e.inputs(&e.sample(0.3));
        assert!((thrust - 17.65).abs() < 1e-9);
        let v = e.circle_speed();
        assert!((rate - v.powi(3) / (0.75f64.powi(2) * 17.65)).abs() < 1e-9);
    }

    fn err(p: FigureEightParams) -> String {
        let e = FigureEight::design(&p).expect_err("should be rejected");
        let msg = e.to_string();
        assert!(!msg.contains('\n'), "{msg}");
        msg
    }

    /// `err` of the default parameters with `change` applied.
    fn err_with(change: impl FnOnce(&mut FigureEightParams)) -> String {
        let mut p = FigureEightParams::default();
        change(&mut p);
        err(p)
    }

    #[test]
    fn invalid_parameters_are_rejected_with_their_name() {
        let d = FigureEightParams::default();
        assert_eq!(
            err(FigureEightParams {
                length_m: -1.0,
                ..d
            }),
            "length_m must be positive (got -1)"
        );
        assert_eq!(
            err(FigureEightParams {
                thrust_max_mps2: 9.0,
                ..d
            }),
            "thrust_max_mps2 must exceed g = 9.81 m/s² (got 9)"
        );
        assert!(
            err(FigureEightParams { radius_m: 0.0, ..d }).starts_with("radius_m must be positive")
        );
        assert!(err(FigureEightParams {
            rate_max_dps: -3.0,
            ..d
        })
        .starts_with("rate_max_dps must be positive"));
        assert!(err(FigureEightParams {
            length_m: f64::NAN,
            ..d
        })
        .starts_with("length_m must be a finite number"));
        assert!(err(FigureEightParams {
            height_m: f64::INFINITY,
            ..d
        })
        .starts_with("height_m must be a finite number"));
        assert!(err(FigureEightParams {
            thrust_min_mps2: -0.1,
            ..d
        })
        .starts_with("thrust_min_mps2 must not be negative"));
        assert!(err(FigureEightParams {
            thrust_min_mps2: 17.65,
            ..d
        })
        .starts_with("thrust_min_mps2 must be below thrust_max_mps2"));
        assert!(err(FigureEightParams {
            thrust_max_mps2: GRAVITY,
            ..d
        })
        .starts_with("thrust_max_mps2 must exceed g"));
    }

    #[test]
    fn infeasible_bounds_are_rejected_with_their_name() {
        // Just above the rate on the thrust-limited circle (about 210.9 °/s) the
        // circle keeps its full speed, and every spline that keeps the rate below
        // the bound pushes the thrust above a_max right after a junction.
        let msg = err_with(|p| p.rate_max_dps = 211.0);
        assert!(
            msg.starts_with("no spline duration satisfies rate_max_dps = 211, thrust_max_mps2"),
            "{msg}"
        );
        // A level maneuver needs only g at the crossing of the splines.
        let msg = err_with(|p| p.thrust_min_mps2 = 10.0);
        assert!(
            msg.starts_with("no spline duration satisfies thrust_min_mps2 = 10"),
            "{msg}"
        );
        // A rate bound that reduces the circle speed below what thrust_min allows.
        let msg = err_with(|p| {
            p.thrust_min_mps2 = 15.0;
            p.rate_max_dps = 100.0;
        });
        assert!(msg.starts_with("no semicircle speed satisfies thrust_min_mps2 = 15"));
    }

    #[test]
    fn low_rate_bounds_give_slow_maneuvers() {
        // Below the circle's rate the circle slows down and a slow spline exists.
        for rate in [5.0, 100.0, 200.0] {
            let p = FigureEightParams {
                rate_max_dps: rate,
                ..Default::default()
            };
            let e = FigureEight::design(&p).unwrap();
            let s = e.summary();
            assert!(s.max_rate_dps <= rate * (1.0 + 1e-9), "{s:?}");
            assert!(s.period_s > 3.3, "{s:?}");
        }
    }

    #[test]
    fn extreme_parameters_do_not_panic() {
        let d = FigureEightParams::default();
        for p in [
            FigureEightParams {
                length_m: 1e300,
                ..d
            },
            FigureEightParams {
                length_m: 1e-300,
                ..d
            },
            FigureEightParams {
                radius_m: 1e300,
                ..d
            },
            FigureEightParams {
                radius_m: 1e-300,
                ..d
            },
            FigureEightParams {
                thrust_max_mps2: 1e300,
                ..d
            },
            FigureEightParams {
                thrust_max_mps2: 9.810000001,
                ..d
            },
            FigureEightParams {
                rate_max_dps: 1e300,
                ..d
            },
            FigureEightParams {
                rate_max_dps: 1e-300,
                ..d
            },
            FigureEightParams {
                thrust_min_mps2: 17.649,
                ..d
            },
        ] {
            if let Ok(e) = FigureEight::design(&p) {
                let s = e.summary();
                assert!(s.period_s.is_finite() && s.period_s > 0.0, "{p:?}: {s:?}");
                let _ = e.sample(0.5 * s.period_s);
            }
        }
    }

    #[test]
    fn params_serde() {
        let p: FigureEightParams = serde_json::from_str(r#"{"length_m": 3.0}"#).unwrap();
        assert_eq!(
            p,
            FigureEightParams {
                length_m: 3.0,
                ..Default::default()
            }
        );
        assert!(serde_json::from_str::<FigureEightParams>(r#"{"lenght_m": 3.0}"#).is_err());
        let p: FigureEightParams = toml::from_str("radius_m = 0.5\nrate_max_dps = 400.0").unwrap();
        assert_eq!(p.radius_m, 0.5);
        assert_eq!(p.rate_max_dps, 400.0);
        let back: FigureEightParams =
            serde_json::from_str(&serde_json::to_string(&p).unwrap()).unwrap();
        assert_eq!(back, p);
    }

    #[test]
    fn summary_serialises_with_expected_keys() {
        let json = serde_json::to_value(default_eight().summary()).unwrap();
        let obj = json.as_object().unwrap();
        let mut keys: Vec<&str> = obj.keys().map(String::as_str).collect();
        keys.sort_unstable();
        assert_eq!(
            keys,
            [
                "circle_time_s",
                "max_rate_dps",
                "max_speed_mps",
                "max_thrust_mps2",
                "mean_speed_mps",
                "path_length_m",
                "period_s",
                "spline_time_s"
            ]
        );
    }
}
