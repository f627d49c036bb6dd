//! The periodic minimum-snap spline through a closed list of waypoints.
//!
//! One polynomial of degree 7 per segment between consecutive points (the last
//! point joins the first), meeting its neighbours with continuous derivatives
//! up to the sixth. That periodic spline of degree `2m − 1 = 7` is the one
//! path through the points, at the given times, with the least `∫|p⁽ᵐ⁾|² dt`
//! for `m = 4`: the least snap (the classical extremal property of
//! interpolating splines). Velocity, acceleration, jerk and snap, and so the
//! thrust and body rates of (3)–(4), are continuous everywhere.
//!
//! The time between points is proportional to their distance (over the mean
//! of the two speed hints, if given); the whole is then scaled to the period.

use super::params::WaypointsShape;
use super::ManeuverError;
use crate::math::Vec3;
use nalgebra::DMatrix;

/// Points closer than this to their predecessor count as repeated, m.
pub const MIN_SEGMENT_M: f64 = 1e-3;

/// Most points a list may have (the spline is solved as one dense system of
/// 8 unknowns per point).
pub const MAX_POINTS: usize = 256;

/// Degree 7: eight coefficients per segment and axis.
const COEFFS: usize = 8;

/// A periodic spline of degree 7 over the unit period.
#[derive(Clone, Debug, PartialEq)]
pub struct PeriodicSpline {
    /// Start of each segment in `σ`, and `1.0` at the end (`n + 1` entries).
    knots: Vec<f64>,
    /// Per segment, per axis, the coefficients of `s^j` in the local
    /// `s = (σ − knot_i)/h_i ∈ [0, 1]`.
    coeffs: Vec<[[f64; COEFFS]; 3]>,
}

/// `j!/(j − k)!`, the factor of the `k`-th derivative of `s^j`.
fn falling(j: usize, k: usize) -> f64 {
    ((j + 1 - k)..=j).map(|m| m as f64).product()
}

impl PeriodicSpline {
    /// The spline through `shape`'s points (see the module documentation).
    pub fn through(shape: &WaypointsShape) -> Result<Self, ManeuverError> {
        let pts = &shape.points_m;
        let n = pts.len();
        if n < 3 {
            return Err(ManeuverError::invalid(
                "points_m",
                format!("needs at least 3 points (got {n})"),
            ));
        }
        if n > MAX_POINTS {
            return Err(ManeuverError::invalid(
                "points_m",
                format!(
                    "has {n} points, more than {MAX_POINTS}: use kind = \"file\" for a dense path"
                ),
            ));
        }
        if let Some(i) = pts.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(ManeuverError::invalid(
                format!("points_m[{i}]"),
                format!("must be finite (got {:?})", pts[i]),
            ));
        }
        let speeds = &shape.speed_mps;
        if !speeds.is_empty() {
            if speeds.len() != n {
                return Err(ManeuverError::invalid(
                    "speed_mps",
                    format!(
                        "needs one hint per point ({n}), or none (got {})",
                        speeds.len()
                    ),
                ));
            }
            if let Some(i) = speeds.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(ManeuverError::invalid(
                    format!("speed_mps[{i}]"),
                    format!("must be a positive finite speed (got {})", speeds[i]),
                ));
            }
        }
        let point = |i: usize| Vec3::from(pts[i % n]);
        let mut durations = Vec::with_capacity(n);
        for i in 0..n {
            let chord = (point(i + 1) - point(i)).norm();
            if chord < MIN_SEGMENT_M {
                let (a, b) = (i, (i + 1) % n);
                return Err(if b == 0 {
                    ManeuverError::invalid(
                        format!("points_m[{a}]"),
                        "repeats points_m[0]: the list is closed by itself, do not repeat the first point at the end".into(),
                    )
                } else {
                    ManeuverError::invalid(
                        format!("points_m[{b}]"),
                        format!("repeats points_m[{a}] (closer than {MIN_SEGMENT_M} m)"),
                    )
                });
            }
            let speed = if speeds.is_empty() {
                1.0
            } else {
                0.5 * (speeds[i] + speeds[(i + 1) % n])
            };
            durations.push(chord / speed);
        }
        let total: f64 = durations.iter().sum();
        let h: Vec<f64> = durations.iter().map(|d| d / total).collect();
        let mut knots = vec![0.0];
        for (i, hi) in h.iter().enumerate() {
            knots.push(if i + 1 == n { 1.0 } else { knots[i] + hi });
        }

        // Unknown (segment i, coefficient j) at 8i + j. Per segment: its two
        // end points, and derivatives 1..=6 equal at its end and the next
        // segment's start (scaled by h_i^k to keep the rows comparable).
        let size = COEFFS * n;
        let mut m = DMatrix::<f64>::zeros(size, size);
        let mut rhs = DMatrix::<f64>::zeros(size, 3);
        for i in 0..n {
            let row = COEFFS * i;
            let next = (i + 1) % n;
            m[(row, COEFFS * i)] = 1.0;
            for j in 0..COEFFS {
                m[(row + 1, COEFFS * i + j)] = 1.0;
            }
            for axis in 0..3 {
                rhs[(row, axis)] = point(i)[axis];
                rhs[(row + 1, axis)] = point(i + 1)[axis];
            }
            for k in 1..=6 {
                let r = row + 1 + k;
                for j in k..COEFFS {
                    m[(r, COEFFS * i + j)] += falling(j, k);
                }
                m[(r, COEFFS * next + k)] -= (h[i] / h[next]).powi(k as i32) * falling(k, k);
            }
        }
        let x = m.lu().solve(&rhs).ok_or_else(|| {
            ManeuverError::invalid("points_m", "admit no spline (singular system)".into())
        })?;
        if !x.iter().all(|v| v.is_finite()) {
            return Err(ManeuverError::invalid(
                "points_m",
                "admit no finite spline".into(),
            ));
        }
        let coeffs = (0..n)
            .map(|i| {
                let mut c = [[0.0; COEFFS]; 3];
                for (axis, ca) in c.iter_mut().enumerate() {
                    for (j, cj) in ca.iter_mut().enumerate() {
                        *cj = x[(COEFFS * i + j, axis)];
                    }
                }
                c
            })
            .collect();
        let spline = Self { knots, coeffs };
        // A badly conditioned system (very unequal neighbouring segments)
        // can miss its own points: refuse rather than fly it.
        for i in 0..n {
            let miss = (spline.eval(spline.knots[i])[0] - point(i)).norm();
            if miss >= 1e-6 || miss.is_nan() {
                return Err(ManeuverError::invalid(
                    "points_m",
                    format!("admit no accurate spline (it misses point {i} by {miss:.2e} m): make neighbouring distances (or speed_mps hints) less unequal"),
                ));
            }
        }
        Ok(spline)
    }

    /// Start of each segment in `σ` (the waypoints' times over the period).
    pub fn joints(&self) -> &[f64] {
        &self.knots[..self.knots.len() - 1]
    }

    /// Position and its first four derivatives with respect to `σ` at `sigma`
    /// (in `[0, 1)`).
    pub fn eval(&self, sigma: f64) -> [Vec3; 5] {
        let n = self.coeffs.len();
        let i = self.knots[..n]
            .partition_point(|&k| k <= sigma)
            .saturating_sub(1);
        let h = self.knots[i + 1] - self.knots[i];
        let s = (sigma - self.knots[i]) / h;
        let mut out = [Vec3::zeros(); 5];
        let mut scale = 1.0;
        for (k, o) in out.iter_mut().enumerate() {
            for axis in 0..3 {
                let c = &self.coeffs[i][axis];
                let mut acc = 0.0;
                for j in (k..COEFFS).rev() {
                    acc = acc * s + falling(j, k) * c[j];
                }
                o[axis] = acc / scale;
            }
            scale *= h;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passes_through_the_points_with_six_continuous_derivatives() {
        let shape = WaypointsShape {
            speed_mps: vec![1.0, 2.0, 1.0, 2.0, 1.5, 1.0, 1.0, 1.2],
            ..WaypointsShape::default()
        };
        let sp = PeriodicSpline::through(&shape).unwrap();
        for (i, &k) in sp.joints().iter().enumerate() {
            let at = sp.eval(k);
            assert!(
                (at[0] - Vec3::from(shape.points_m[i])).norm() < 1e-9,
                "point {i}"
            );
            // Just before the joint (the previous segment at its end).
            let prev = if i == 0 { 1.0 - 1e-12 } else { k - 1e-12 };
            let before = sp.eval(prev);
            for d in 0..5 {
                let tol = 1e-6 * (1.0 + at[d].norm());
                assert!(
                    (before[d] - at[d]).norm() < tol,
                    "derivative {d} at joint {i}"
                );
            }
        }
    }

    #[test]
    fn refuses_too_few_and_repeated_points() {
        let few = WaypointsShape {
            points_m: vec![[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]],
            speed_mps: vec![],
        };
        assert!(PeriodicSpline::through(&few)
            .unwrap_err()
            .to_string()
            .contains("at least 3"));
        let many = WaypointsShape {
            points_m: (0..300)
                .map(|i| {
                    let a = i as f64 * std::f64::consts::TAU / 300.0;
                    [a.cos(), a.sin(), 1.5]
                })
                .collect(),
            speed_mps: vec![],
        };
        assert!(PeriodicSpline::through(&many)
            .unwrap_err()
            .to_string()
            .contains("more than 256"));
        let mut closed = WaypointsShape::default();
        closed.points_m.push(closed.points_m[0]);
        let e = PeriodicSpline::through(&closed).unwrap_err().to_string();
        assert!(e.contains("do not repeat the first point"), "{e}");
        let mut twice = WaypointsShape::default();
        twice.points_m.insert(2, twice.points_m[1]);
        let e = PeriodicSpline::through(&twice).unwrap_err().to_string();
        assert!(e.contains("points_m[2] repeats points_m[1]"), "{e}");
    }
}
