//! Paths given by a truncated Fourier series over the unit period: circles,
//! Lissajous curves, and the fit to one period of samples from a file.
//!
//! `q(σ) = m + Σ_{k} (c_k cos 2πkσ + s_k sin 2πkσ)`, `σ ∈ [0, 1)`; its
//! derivatives are exact, so the path is smooth to every order (snap
//! included) and periodic by construction.

use super::params::{CircleShape, LissajousShape};
use super::ManeuverError;
use crate::math::Vec3;
use nalgebra::{DMatrix, DVector};
use std::f64::consts::TAU;

/// A truncated Fourier series per axis over the unit period.
#[derive(Clone, Debug, PartialEq)]
pub struct FourierPath {
    mean: Vec3,
    /// `(k, c_k, s_k)`: cosine and sine coefficients of harmonic `k`, m.
    terms: Vec<(u32, Vec3, Vec3)>,
}

impl FourierPath {
    /// A circle (see [`CircleShape`]).
    pub fn circle(c: &CircleShape) -> Result<Self, ManeuverError> {
        finite("center_m", &c.center_m)?;
        if !(c.radius_m.is_finite() && c.radius_m > 0.0) {
            return Err(ManeuverError::invalid(
                "radius_m",
                format!("must be a positive finite number (got {})", c.radius_m),
            ));
        }
        let (a, b) = c.plane.axes();
        let (mut cos, mut sin) = (Vec3::zeros(), Vec3::zeros());
        cos[a] = c.radius_m;
        sin[b] = c.radius_m;
        Ok(Self {
            mean: Vec3::from(c.center_m),
            terms: vec![(1, cos, sin)],
        })
    }

    /// A Lissajous curve (see [`LissajousShape`]).
    pub fn lissajous(l: &LissajousShape) -> Result<Self, ManeuverError> {
        finite("center_m", &l.center_m)?;
        finite("phase_deg", &l.phase_deg)?;
        if !l.amplitude_m.iter().all(|a| a.is_finite() && *a >= 0.0) {
            return Err(ManeuverError::invalid(
                "amplitude_m",
                format!("must be finite and ≥ 0 (got {:?})", l.amplitude_m),
            ));
        }
        let moving: Vec<usize> = (0..3).filter(|&i| l.amplitude_m[i] > 0.0).collect();
        if moving.is_empty() {
            return Err(ManeuverError::invalid(
                "amplitude_m",
                "is zero on every axis: the path does not move".into(),
            ));
        }
        if let Some(&i) = moving.iter().find(|&&i| l.frequency[i] == 0) {
            return Err(ManeuverError::invalid(
                "frequency",
                format!("must be ≥ 1 on every moving axis (axis {i} has amplitude {} m and frequency 0)", l.amplitude_m[i]),
            ));
        }
        let common = moving.iter().fold(0, |g, &i| gcd(g, l.frequency[i]));
        if common > 1 {
            return Err(ManeuverError::invalid(
                "frequency",
                format!(
                    "{:?} has the common factor {common}: the path repeats {common} times per period; divide the frequencies by it",
                    l.frequency
                ),
            ));
        }
        let mut terms: Vec<(u32, Vec3, Vec3)> = Vec::new();
        for &i in &moving {
            let k = l.frequency[i];
            let (s, c) = l.phase_deg[i].to_radians().sin_cos();
            // A sin(wσ + φ) = A cos φ sin wσ + A sin φ cos wσ.
            let slot = match terms.iter().position(|t| t.0 == k) {
                Some(j) => j,
                None => {
                    terms.push((k, Vec3::zeros(), Vec3::zeros()));
                    terms.len() - 1
                }
            };
            terms[slot].1[i] = l.amplitude_m[i] * s;
            terms[slot].2[i] = l.amplitude_m[i] * c;
        }
        terms.sort_by_key(|t| t.0);
        Ok(Self {
            mean: Vec3::from(l.center_m),
            terms,
        })
    }

    /// The least-squares fit of order `harmonics` to one period of samples
    /// `t, x, y, z` (the last sample back at the first's point, within
    /// `tolerance_m`; checked by [`parse_csv`]). Refuses too few samples, gaps
    /// wider than a harmonic's half wave, and a fit that misses a sample by
    /// more than `tolerance_m`. Returns the path and the file's own period, s.
    pub fn fit(
        samples: &[[f64; 4]],
        harmonics: u32,
        tolerance_m: f64,
    ) -> Result<(Self, f64), ManeuverError> {
        if !(1..=64).contains(&harmonics) {
            return Err(ManeuverError::invalid(
                "harmonics",
                format!("must be within 1..=64 (got {harmonics})"),
            ));
        }
        if !(tolerance_m.is_finite() && tolerance_m > 0.0) {
            return Err(ManeuverError::invalid(
                "fit_tolerance_m",
                format!("must be a positive finite number (got {tolerance_m})"),
            ));
        }
        if samples.len() < 2 {
            return Err(ManeuverError::invalid(
                "path",
                "holds no period: fewer than two samples".into(),
            ));
        }
        let n = harmonics as usize;
        // The closing sample repeats the first point: fit the others.
        let (t0, period) = (samples[0][0], samples[samples.len() - 1][0] - samples[0][0]);
        let rows = &samples[..samples.len() - 1];
        if rows.len() < 2 * n + 1 {
            return Err(ManeuverError::invalid(
                "path",
                format!(
                    "is too sparse: {} samples per period, harmonics = {n} needs at least {}",
                    rows.len(),
                    2 * n + 1
                ),
            ));
        }
        let widest = samples
            .windows(2)
            .map(|w| w[1][0] - w[0][0])
            .fold(0.0, f64::max);
        if widest > period / (2.0 * n as f64) {
            return Err(ManeuverError::invalid(
                "path",
                format!(
                    "is too sparse: a gap of {widest:.3} s between samples, wider than half a wave of harmonic {n} ({:.3} s); lower harmonics or add samples",
                    period / (2.0 * n as f64)
                ),
            ));
        }
        // Normal equations, accumulated row by row: (2N+1)² memory whatever
        // the number of samples.
        let cols = 2 * n + 1;
        let mut ata = DMatrix::<f64>::zeros(cols, cols);
        let mut atb = DMatrix::<f64>::zeros(cols, 3);
        let mut row = DVector::<f64>::zeros(cols);
        for s in rows {
            let sigma = (s[0] - t0) / period;
            row[0] = 1.0;
            for k in 1..=n {
                let (sn, cs) = (TAU * k as f64 * sigma).sin_cos();
                row[2 * k - 1] = cs;
                row[2 * k] = sn;
            }
            ata.ger(1.0, &row, &row, 1.0);
            for axis in 0..3 {
                for c in 0..cols {
                    atb[(c, axis)] += row[c] * s[axis + 1];
                }
            }
        }
        let solved = ata
            .svd(true, true)
            .solve(&atb, 1e-12)
            .map_err(|e| ManeuverError::invalid("path", format!("cannot be fitted: {e}")))?;
        let coef: [DVector<f64>; 3] = [0, 1, 2].map(|axis| solved.column(axis).into_owned());
        let path = Self {
            mean: Vec3::new(coef[0][0], coef[1][0], coef[2][0]),
            terms: (1..=n)
                .map(|k| {
                    let c = Vec3::new(coef[0][2 * k - 1], coef[1][2 * k - 1], coef[2][2 * k - 1]);
                    let s = Vec3::new(coef[0][2 * k], coef[1][2 * k], coef[2][2 * k]);
                    (k as u32, c, s)
                })
                .collect(),
        };
        let (mut worst, mut at) = (0.0, t0);
        for s in rows {
            let miss = (path.eval((s[0] - t0) / period)[0] - Vec3::new(s[1], s[2], s[3])).norm();
            if miss > worst || miss.is_nan() {
                (worst, at) = (miss, s[0]);
            }
        }
        if worst > tolerance_m || worst.is_nan() {
            return Err(ManeuverError::invalid(
                "path",
                format!(
                    "is not smooth enough for harmonics = {n}: the fit misses the sample at t = {at:.3} s by {:.1} mm (fit_tolerance_m = {:.1} mm); raise harmonics or smooth the samples",
                    worst * 1e3,
                    tolerance_m * 1e3
                ),
            ));
        }
        Ok((path, period))
    }

    /// Position and its first four derivatives with respect to `σ` at `sigma`.
    pub fn eval(&self, sigma: f64) -> [Vec3; 5] {
        let mut d = [
            self.mean,
            Vec3::zeros(),
            Vec3::zeros(),
            Vec3::zeros(),
            Vec3::zeros(),
        ];
        for &(k, c, s) in &self.terms {
            let w = TAU * f64::from(k);
            let (sn, cs) = (w * sigma).sin_cos();
            let (w2, w3) = (w * w, w * w * w);
            d[0] += c * cs + s * sn;
            d[1] += (s * cs - c * sn) * w;
            d[2] -= (c * cs + s * sn) * w2;
            d[3] += (c * sn - s * cs) * w3;
            d[4] += (c * cs + s * sn) * (w2 * w2);
        }
        d
    }
}

fn gcd(a: u32, b: u32) -> u32 {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

fn finite(key: &'static str, v: &[f64; 3]) -> Result<(), ManeuverError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(ManeuverError::invalid(
            key,
            format!("must be finite (got {v:?})"),
        ))
    }
}

/// Largest distance, m, between the last and the first sample for the file to
/// count as one closed period.
pub const CLOSURE_TOLERANCE_M: f64 = 0.01;

/// Parses one period of samples `t, x, y, z` (s, m) from CSV text: comma (or
/// whitespace) separated, an optional header line, `#` comments and blank
/// lines skipped. Times must increase strictly, and the last sample must be
/// back at the first's point (within [`CLOSURE_TOLERANCE_M`]): a file holds one
/// period, closed. `origin` names the file in errors.
pub fn parse_csv(text: &str, origin: &str) -> Result<Vec<[f64; 4]>, ManeuverError> {
    let mut out: Vec<[f64; 4]> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let fields: Vec<&str> = line
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|f| !f.is_empty())
            .collect();
        let values: Result<Vec<f64>, _> = fields.iter().map(|f| f.parse::<f64>()).collect();
        let Ok(values) = values else {
            if out.is_empty() && i == first_content_line(text) {
                continue; // the header
            }
            return Err(ManeuverError::invalid(
                "path",
                format!("{origin}:{}: expected four numbers t, x, y, z", i + 1),
            ));
        };
        if values.len() != 4 || !values.iter().all(|v| v.is_finite()) {
            return Err(ManeuverError::invalid(
                "path",
                format!(
                    "{origin}:{}: expected four finite numbers t, x, y, z",
                    i + 1
                ),
            ));
        }
        if let Some(last) = out.last() {
            if values[0] <= last[0] {
                return Err(ManeuverError::invalid(
                    "path",
                    format!(
                        "{origin}:{}: times must increase (t = {} after {})",
                        i + 1,
                        values[0],
                        last[0]
                    ),
                ));
            }
        }
        out.push([values[0], values[1], values[2], values[3]]);
    }
    let (Some(first), Some(last)) = (out.first(), out.last()) else {
        return Err(ManeuverError::invalid(
            "path",
            format!("{origin}: no samples"),
        ));
    };
    let gap =
        (Vec3::new(last[1], last[2], last[3]) - Vec3::new(first[1], first[2], first[3])).norm();
    if out.len() < 3 || gap > CLOSURE_TOLERANCE_M || gap.is_nan() {
        return Err(ManeuverError::invalid(
            "path",
            format!(
                "{origin}: not periodic: the last sample is {gap:.3} m from the first; a file holds one period and ends where it starts (within {} m)",
                CLOSURE_TOLERANCE_M
            ),
        ));
    }
    Ok(out)
}

fn first_content_line(text: &str) -> usize {
    text.lines()
        .position(|l| !l.split('#').next().unwrap_or("").trim().is_empty())
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Central differences of `eval` match its derivatives.
    fn check_derivatives(p: &FourierPath) {
        let h = 1e-5;
        for i in 0..50 {
            let s = i as f64 / 50.0;
            let (a, b) = (p.eval(s - h), p.eval(s + h));
            let d = p.eval(s);
            for k in 0..4 {
                let fd = (b[k] - a[k]) / (2.0 * h);
                let scale = 1.0 + d[k + 1].norm();
                assert!(
                    (fd - d[k + 1]).norm() < 1e-5 * scale * (1.0 + 40.0 * k as f64),
                    "k {k} at {s}"
                );
            }
        }
    }

    #[test]
    fn circle_and_lissajous_derivatives_are_exact() {
        let c = FourierPath::circle(&CircleShape::default()).unwrap();
        check_derivatives(&c);
        assert!((c.eval(0.0)[0] - Vec3::new(1.0, 0.0, 1.5)).norm() < 1e-12);
        let l = FourierPath::lissajous(&LissajousShape::default()).unwrap();
        check_derivatives(&l);
        assert!((l.eval(0.25)[0] - l.eval(1.25)[0]).norm() < 1e-12);
    }

    #[test]
    fn lissajous_refuses_repeating_or_still_paths() {
        let mut l = LissajousShape {
            frequency: [2, 4, 2],
            ..Default::default()
        };
        let e = FourierPath::lissajous(&l).unwrap_err().to_string();
        assert!(e.contains("common factor 2"), "{e}");
        l.amplitude_m = [0.0; 3];
        assert!(FourierPath::lissajous(&l).is_err());
    }

    #[test]
    fn fit_recovers_a_smooth_path_and_refuses_rough_or_sparse_ones() {
        let truth = FourierPath::lissajous(&LissajousShape::default()).unwrap();
        let n = 200;
        let samples: Vec<[f64; 4]> = (0..=n)
            .map(|i| {
                let s = i as f64 / n as f64;
                let p = truth.eval(s)[0];
                [3.0 * s, p.x, p.y, p.z]
            })
            .collect();
        let (fit, period) = FourierPath::fit(&samples, 6, 1e-6).unwrap();
        assert!((period - 3.0).abs() < 1e-12);
        for i in 0..37 {
            let s = i as f64 / 37.0;
            assert!((fit.eval(s)[2] - truth.eval(s)[2]).norm() < 1e-6);
        }
        assert!(FourierPath::fit(&samples[..12], 6, 1e-3)
            .unwrap_err()
            .to_string()
            .contains("too sparse"));
        let mut rough = samples.clone();
        rough[50][1] += 0.05;
        assert!(FourierPath::fit(&rough, 6, 0.01)
            .unwrap_err()
            .to_string()
            .contains("not smooth enough"));
    }

    #[test]
    fn csv_needs_a_closed_increasing_period() {
        let ok = "# a square-ish loop\nt,x,y,z\n0,1,0,1\n1,0,1,1\n2,-1,0,1\n3,0,-1,1\n4,1,0,1\n";
        assert_eq!(parse_csv(ok, "f.csv").unwrap().len(), 5);
        let open = ok.replace("4,1,0,1", "4,0.5,0,1");
        assert!(parse_csv(&open, "f.csv")
            .unwrap_err()
            .to_string()
            .contains("not periodic"));
        let back = ok.replace("2,-1,0,1", "0.5,-1,0,1");
        assert!(parse_csv(&back, "f.csv")
            .unwrap_err()
            .to_string()
            .contains("f.csv:5: times must increase"));
        let bad = ok.replace("3,0,-1,1", "3,0,x,1");
        assert!(parse_csv(&bad, "f.csv")
            .unwrap_err()
            .to_string()
            .contains("f.csv:6"));
    }
}
