//! Truncated Fourier series of eqs. (11)–(17).
//!
//! A periodic vector signal over one period is written
//! `e(t) = a0 + Σ_{k=1..N} a_k cos(kΩ0 t) + b_k sin(kΩ0 t)` (12), with complex
//! coefficients `E(0) = a0` (14) and `E(kΩ0) = a_k − j b_k` (15), so that each
//! term is `Re(E(kΩ0) e^{jkΩ0 t})`.
//!
//! [`decompose`] estimates the coefficients by least squares over the samples it
//! is given. With uniformly spaced samples covering a whole number of periods this
//! equals the discrete Fourier projection. It recovers the coefficients exactly
//! for a band-limited signal (no content above NΩ0), also when a period holds a
//! non-integer number of samples or samples are missing, as happens at a speed
//! factor λ ≠ 1 and with motion-capture dropouts. Not in general: content above
//! NΩ0 (V of eq. 24) leaks into the estimates, the more so the less uniform the
//! sampling. It needs at least 2N + 1 samples ([`crate::config::Config`] checks
//! the control rate for that).

use crate::math::{Complex, Vec3};
use nalgebra::{DMatrix, DVector};
use thiserror::Error;

/// Why a decomposition failed.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FourierError {
    /// Fewer samples than the 2N+1 unknowns, or samples that do not span the period.
    #[error("{samples} samples cannot determine {unknowns} Fourier coefficients")]
    TooFewSamples {
        /// Samples given.
        samples: usize,
        /// Unknowns (2N+1).
        unknowns: usize,
    },
}

/// Coefficients `E(kΩ0)`, k = 0..=N, per axis (eqs. 14–15), m.
#[derive(Debug, Clone, PartialEq)]
pub struct Spectrum {
    /// `coefficients[k][axis]`.
    pub coefficients: Vec<[Complex; 3]>,
}

impl Spectrum {
    /// All-zero spectrum of order `harmonics`.
    pub fn zeros(harmonics: usize) -> Self {
        Self {
            coefficients: vec![[Complex::new(0.0, 0.0); 3]; harmonics + 1],
        }
    }

    /// Order N.
    pub fn harmonics(&self) -> usize {
        self.coefficients.len() - 1
    }

    /// `self − other`, coefficient by coefficient (same order N).
    pub fn minus(&self, other: &Spectrum) -> Spectrum {
        let mut out = self.clone();
        for (o, q) in out.coefficients.iter_mut().zip(&other.coefficients) {
            for axis in 0..3 {
                o[axis] -= q[axis];
            }
        }
        out
    }

    /// Euclidean norm over every coefficient and axis, m.
    pub fn norm(&self) -> f64 {
        self.coefficients
            .iter()
            .flat_map(|c| c.iter())
            .map(|z| z.norm_sqr())
            .sum::<f64>()
            .sqrt()
    }

    /// Euclidean norm over the three axes of |E(kΩ0)|, per harmonic k, m.
    pub fn norms(&self) -> Vec<f64> {
        self.coefficients
            .iter()
            .map(|c| c.iter().map(|z| z.norm_sqr()).sum::<f64>().sqrt())
            .collect()
    }

    /// Evaluates the series (12) and its time derivative at `t` for fundamental `omega0`.
    pub fn synthesize(&self, t: f64, omega0: f64) -> (Vec3, Vec3) {
        let mut p = Vec3::zeros();
        let mut v = Vec3::zeros();
        let (s1, c1) = (omega0 * t).sin_cos();
        let (mut s, mut c) = (0.0, 1.0);
        for (k, coeffs) in self.coefficients.iter().enumerate() {
            if k > 0 {
                // Angle addition: (cos, sin)(kθ) from ((k−1)θ).
                let cn = c * c1 - s * s1;
                s = s * c1 + c * s1;
                c = cn;
            }
            let w = k as f64 * omega0;
            for axis in 0..3 {
                // Re((a − jb)(cos + j sin)) = a cos + b sin with a = Re, b = −Im.
                let (a, b) = (coeffs[axis].re, -coeffs[axis].im);
                p[axis] += a * c + b * s;
                v[axis] += w * (b * c - a * s);
            }
        }
        (p, v)
    }

    /// Average of several spectra of equal order.
    pub fn mean(spectra: &[Spectrum]) -> Option<Spectrum> {
        let first = spectra.first()?;
        let mut out = Spectrum::zeros(first.harmonics());
        for s in spectra {
            for (o, c) in out.coefficients.iter_mut().zip(&s.coefficients) {
                for axis in 0..3 {
                    o[axis] += c[axis];
                }
            }
        }
        let n = spectra.len() as f64;
        for o in out.coefficients.iter_mut() {
            for z in o.iter_mut() {
                *z /= n;
            }
        }
        Some(out)
    }
}

/// Least-squares decomposition of samples `(t, value)` into the truncated series
/// of order `harmonics` with fundamental `omega0` (rad/s). Times are relative to
/// the period start.
pub fn decompose(
    samples: &[(f64, Vec3)],
    omega0: f64,
    harmonics: usize,
) -> Result<Spectrum, FourierError> {
    let m = 2 * harmonics + 1;
    if samples.len() < m {
        return Err(FourierError::TooFewSamples {
            samples: samples.len(),
            unknowns: m,
        });
    }
    // Normal equations AᵀA x = Aᵀy, accumulated row by row (no n×m matrix).
    let mut ata = DMatrix::<f64>::zeros(m, m);
    let mut aty = [
        DVector::<f64>::zeros(m),
        DVector::<f64>::zeros(m),
        DVector::<f64>::zeros(m),
    ];
    let mut phi = DVector::<f64>::zeros(m);
    for (t, y) in samples {
        basis(*t, omega0, harmonics, phi.as_mut_slice());
        ata.ger(1.0, &phi, &phi, 1.0);
        for axis in 0..3 {
            aty[axis].axpy(y[axis], &phi, 1.0);
        }
    }
    let chol = ata.cholesky().ok_or(FourierError::TooFewSamples {
        samples: samples.len(),
        unknowns: m,
    })?;
    let mut out = Spectrum::zeros(harmonics);
    for axis in 0..3 {
        let x = chol.solve(&aty[axis]);
        out.coefficients[0][axis] = Complex::new(x[0], 0.0);
        for k in 1..=harmonics {
            // (15): E = a − jb.
            out.coefficients[k][axis] = Complex::new(x[2 * k - 1], -x[2 * k]);
        }
    }
    Ok(out)
}

/// Basis row `[1, cos θ, sin θ, cos 2θ, sin 2θ, …]` at θ = Ω0 t.
fn basis(t: f64, omega0: f64, harmonics: usize, out: &mut [f64]) {
    let (s1, c1) = (omega0 * t).sin_cos();
    let (mut s, mut c) = (0.0, 1.0);
    out[0] = 1.0;
    for k in 1..=harmonics {
        let cn = c * c1 - s * s1;
        s = s * c1 + c * s1;
        c = cn;
        out[2 * k - 1] = c;
        out[2 * k] = s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    #[test]
    fn recovers_a_cosine_and_a_sine_by_hand() {
        // x(t) = 0.3 + 2 cos(Ω t) + 0.5 sin(3Ω t) → E(0) = 0.3, E(Ω) = 2, E(3Ω) = −0.5j.
        let period = 4.7;
        let w = 2.0 * PI / period;
        let samples: Vec<(f64, Vec3)> = (0..940)
            .map(|i| {
                let t = i as f64 * 0.005;
                (
                    t,
                    Vec3::new(
                        0.3 + 2.0 * (w * t).cos() + 0.5 * (3.0 * w * t).sin(),
                        0.0,
                        0.0,
                    ),
                )
            })
            .collect();
        let s = decompose(&samples, w, 10).unwrap();
        assert!((s.coefficients[0][0] - Complex::new(0.3, 0.0)).norm() < 1e-9);
        assert!((s.coefficients[1][0] - Complex::new(2.0, 0.0)).norm() < 1e-9);
        assert!((s.coefficients[3][0] - Complex::new(0.0, -0.5)).norm() < 1e-9);
        assert!(s.coefficients[2][0].norm() < 1e-9);
    }

    #[test]
    fn truncation_part_is_orthogonal_eq16_eq17() {
        // A harmonic above N must not leak into E when the period is sampled densely.
        let w = 2.0 * PI / 3.3;
        let n = 3300;
        let samples: Vec<(f64, Vec3)> = (0..n)
            .map(|i| {
                let t = i as f64 * 3.3 / n as f64;
                (t, Vec3::new((12.0 * w * t).cos(), 0.0, (w * t).sin()))
            })
            .collect();
        let s = decompose(&samples, w, 10).unwrap();
        assert!(s.norms().iter().enumerate().all(|(k, &x)| if k == 1 {
            (x - 1.0).abs() < 1e-9
        } else {
            x < 1e-9
        }));
    }

    #[test]
    fn too_few_samples_is_an_error() {
        let samples = vec![(0.0, Vec3::zeros()); 5];
        assert!(matches!(
            decompose(&samples, 1.0, 10),
            Err(FourierError::TooFewSamples { .. })
        ));
    }

    proptest! {
        #[test]
        fn decompose_then_synthesize_is_identity_on_band_limited_signals(
            coeffs in proptest::collection::vec(-1.0f64..1.0, 66),
            period in 2.0f64..8.0,
            dt in 0.003f64..0.011,
            drop_every in 3usize..50,
        ) {
            let n = 10;
            let w = 2.0 * PI / period;
            let mut truth = Spectrum::zeros(n);
            for k in 0..=n {
                for axis in 0..3 {
                    let i = (k * 3 + axis) * 2;
                    let im = if k == 0 { 0.0 } else { coeffs[i + 1] };
                    truth.coefficients[k][axis] = Complex::new(coeffs[i], im);
                }
            }
            // Non-integer number of samples per period, some samples missing.
            let samples: Vec<(f64, Vec3)> = (0..)
                .map(|i| i as f64 * dt)
                .take_while(|t| *t < period)
                .enumerate()
                .filter(|(i, _)| i % drop_every != 1)
                .map(|(_, t)| (t, truth.synthesize(t, w).0))
                .collect();
            let est = decompose(&samples, w, n).unwrap();
            for k in 0..=n {
                for axis in 0..3 {
                    prop_assert!((est.coefficients[k][axis] - truth.coefficients[k][axis]).norm() < 1e-8);
                }
            }
            for &(t, y) in samples.iter().step_by(17) {
                prop_assert!((est.synthesize(t, w).0 - y).norm() < 1e-8);
            }
        }
    }

    #[test]
    fn derivative_matches_finite_difference() {
        let mut s = Spectrum::zeros(3);
        s.coefficients[2][1] = Complex::new(0.4, -0.7);
        s.coefficients[3][0] = Complex::new(-0.2, 0.1);
        let w = 1.3;
        let (t, h) = (0.77, 1e-6);
        let fd = (s.synthesize(t + h, w).0 - s.synthesize(t - h, w).0) / (2.0 * h);
        assert!((fd - s.synthesize(t, w).1).norm() < 1e-6);
    }
}
