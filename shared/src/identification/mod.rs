//! Identification of the closed loop from the flights (the paper's outlook,
//! Section VIII), and learning with the identified model.
//!
//! Every update of (19) changes the set point by ΔP̄(kΩ0), and the next
//! measurement shows the change of the error ΔE(kΩ0); by the additivity the
//! law rests on, ΔE = G_true(kΩ0) ΔP̄ per axis and harmonic. [`Identifier`]
//! keeps, per axis and physical frequency ω = kλΩ0:
//!
//! - a Bayesian (recursive least-squares) estimate Ĝ(ω) with its precision,
//!   starting from a prior at the model (the nominal G of (18), or the fit
//!   below once there is one) with relative standard deviation
//!   `prior_relative_std`; each observation y = ΔE, x = ΔP̄ with noise of
//!   variance σ_y² = 2σ_e² updates precision p ← f·p + |x|²/σ_y² and mean
//!   Ĝ ← (f·p·Ĝ + x̄·y/σ_y²)/p', f the forgetting factor; the precision never
//!   falls below the prior's. An observation counts only if the change it
//!   should cause, |Ĝ·x|, exceeds `excitation` × σ_y (excitation gating: noise
//!   alone never moves the estimate);
//! - per axis a parametric fit of every estimate so far, G(ω) =
//!   e^{−jωd}/(1 − τ²ω² + 2jζτω) — time constant τ, damping ζ, pure delay d —
//!   by weighted Gauss–Newton (Levenberg–Marquardt), with ±2σ confidence
//!   intervals from the weighted residuals. It extrapolates to frequencies not
//!   yet excited (the next λ), and gives the transfer (29) to the next λ
//!   ([`Identifier::transfer_speed`], [`Identifier::transfer_with_reference`]).
//!
//! Learning with the model ([`Identifier::update`]): (19) with Ĝ in place of G
//! and a step size per axis and harmonic that minimises the expected error of
//! the next iteration, E|e'|² = ((1−γ)² + γ²v)|e|² + γ²σ_e², with v the relative
//! variance of Ĝ and |e|² the error's power above the noise:
//! γ* = |e|²/(|e|²(1+v) + σ_e²), capped at `max_step`. Large errors on a
//! certain model get γ ≈ 1, errors at the noise floor small γ (the noise
//! rejection (30) gets from its decay), uncertain harmonics smaller steps. For
//! any G_true = Ĝ(1 + δ) with |δ| ≤ r = 2√v the iteration contracts by at most
//! |1 − γ| + γr < 1 while r < 1, which the prior bound keeps (r ≤ 2 ×
//! `prior_relative_std`).
//!
//! Pure: no clocks, no I/O; every input is an argument.

use crate::dynamics::AxisDynamics;
use crate::fourier::Spectrum;
use crate::math::Complex;
use crate::validate::{check_ranges, ConfigError};
use serde::{Deserialize, Serialize};

mod state;
pub use state::{chunk_fit, set_chunk_fit, ChunkAssembler, IdentificationState};

/// `[learning.identification]`: the estimator of `learning.model = "identified"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IdentificationConfig {
    /// Relative standard deviation of the prior Ĝ around the model, |δ|/|G|.
    /// 0.3 admits ≈ 35° of phase error at 2σ. Typical 0.1–0.45 (below 0.5, so
    /// that the worst case of the prior still contracts).
    pub prior_relative_std: f64,
    /// Non-repeatable part of one error coefficient, per axis, m: the noise
    /// floor the learnt error settles at (gusts, mocap noise). Typical
    /// 0.001–0.01.
    pub noise_m: f64,
    /// Forgetting factor f of the estimate's precision per observation, 0–1:
    /// 1 keeps every observation, smaller follows changes of the dynamics
    /// (e.g. more saturation at higher λ). Typical 0.7–1.
    pub forgetting: f64,
    /// An observation updates the estimate only if the error change it should
    /// cause exceeds this many noise standard deviations. Typical 2–5.
    pub excitation: f64,
    /// Largest step size of a harmonic, (0, 1]. Typical 1.
    pub max_step: f64,
    /// Relative error of one observation besides the noise, ε: the response
    /// of an axis to its own set-point change is not all of its error change
    /// (the other axes' changes couple in through attitude and drag, and
    /// large changes are not quite linear), so an observation with set-point
    /// change x has noise of variance 2σ_e² + (ε|Ĝx|)². Typical 0.1–0.5.
    pub coupling: f64,
    /// The transfer (29) to the next λ separates the reference's own lag for
    /// the harmonics k = 0..=this ([`Identifier::transfer_with_reference`]);
    /// above, plain (29) with the fitted model. It should cover the harmonics
    /// where the reference has its energy: the figure-eight's x at k = 1, its
    /// y at k = 2. Measured on it (`paper` vehicle, seeds 1–6, ramp with the
    /// trust region): the first iteration after a change of λ is 4.2–7.7 cm
    /// with 1, 1.3–3.7 cm with 2 up to λ = 0.95 (4.2–8.5 cm at λ = 1, where the
    /// thrust saturation grows and no linear transfer predicts it). Without
    /// the trust region, 2 drove the body rates into their bound at λ ≥ 0.9
    /// and the ramp failed on two seeds of three. 0–32, typically 1–3.
    pub reference_harmonics: usize,
    /// Each update is held to a trust region checked against Ĝ's own
    /// prediction ([`crate::trust_region`]): a step after which the error grew
    /// beyond the noise (`excitation` × √2 × `noise_m`) is rejected and the
    /// learner steps again, shorter, from the correction it came from. The
    /// model's test of itself, not the divergence guard (which compares with
    /// the best iteration over a window, whatever the model predicted).
    /// `false`: every step of (19) with Ĝ is flown.
    pub trust_region: bool,
}

impl Default for IdentificationConfig {
    fn default() -> Self {
        Self {
            prior_relative_std: 0.3,
            noise_m: 0.003,
            forgetting: 0.8,
            excitation: 3.0,
            max_step: 1.0,
            coupling: 0.3,
            reference_harmonics: 2,
            trust_region: true,
        }
    }
}

impl IdentificationConfig {
    /// Checks every field against its accepted range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_ranges!(self, "learning.identification", {
            prior_relative_std: 0.01, 0.49;
            noise_m: 1e-6, 1.0;
            forgetting: 0.1, 1.0;
            excitation: 0.0, 100.0;
            max_step: 0.01, 1.0;
            coupling: 0.0, 10.0;
            reference_harmonics: 0.0, 32.0;
        });
        Ok(())
    }
}

/// The closed-loop model of one axis, G(ω) = e^{−jωd}/(1 − τ²ω² + 2jζτω): the
/// identifier's fit, as the status, `summary.json` and the corrections file
/// carry it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FittedAxis {
    /// Time constant τ, s.
    pub tau_s: f64,
    /// Damping ratio ζ.
    pub zeta: f64,
    /// Pure delay d, s.
    pub delay_s: f64,
    /// ±2σ half-widths of (τ s, ζ, d s); 0 while not fitted.
    pub ci: [f64; 3],
    /// Identified estimates the fit used (0: the nominal model, not fitted).
    pub points: u32,
}

impl FittedAxis {
    /// The nominal model (10): no delay, not fitted.
    pub fn nominal(axis: AxisDynamics) -> Self {
        Self {
            tau_s: axis.tau,
            zeta: axis.zeta,
            delay_s: 0.0,
            ci: [0.0; 3],
            points: 0,
        }
    }

    /// G(ω).
    pub fn response(&self, omega: f64) -> Complex {
        response(self.tau_s, self.zeta, self.delay_s, omega)
    }

    /// τ and ζ positive and finite, d finite and ≥ 0, no interval negative or NaN.
    pub fn is_sane(&self) -> bool {
        self.tau_s.is_finite()
            && self.tau_s > 0.0
            && self.zeta.is_finite()
            && self.zeta > 0.0
            && self.delay_s.is_finite()
            && self.delay_s >= 0.0
            && self.ci.iter().all(|c| !c.is_nan() && *c >= 0.0)
    }
}

fn response(tau: f64, zeta: f64, delay: f64, omega: f64) -> Complex {
    let den = Complex::new(1.0 - tau * tau * omega * omega, 2.0 * zeta * tau * omega);
    Complex::from_polar(1.0, -omega * delay) / den
}

/// The estimate Ĝ(ω) of one axis at one frequency.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Frequency ω, rad/s.
    pub omega: f64,
    /// Ĝ(ω).
    pub g: Complex,
    /// Precision 1/E|G − Ĝ|².
    pub precision: f64,
    /// The prior's precision (the floor).
    pub prior_precision: f64,
    /// Observations taken.
    pub observations: u32,
}

impl Estimate {
    /// Relative variance v = E|δ|² of Ĝ, δ = G/Ĝ − 1.
    pub fn relative_variance(&self) -> f64 {
        1.0 / (self.precision * self.g.norm_sqr()).max(f64::MIN_POSITIVE)
    }
}

/// The identification state: estimates per axis and frequency, the fitted models.
#[derive(Debug, Clone, PartialEq)]
pub struct Identifier {
    cfg: IdentificationConfig,
    nominal: [AxisDynamics; 3],
    /// Per axis, the estimates sorted by frequency.
    points: [Vec<Estimate>; 3],
    /// Per axis, the fitted model (the nominal one before a fit).
    models: [FittedAxis; 3],
}

/// Two frequencies are the same estimate if they differ by less than this, relative.
const SAME_FREQUENCY: f64 = 1e-9;

impl Identifier {
    /// A fresh state: no estimates, the models nominal.
    pub fn new(cfg: IdentificationConfig, nominal: [AxisDynamics; 3]) -> Self {
        Self {
            cfg,
            nominal,
            points: [Vec::new(), Vec::new(), Vec::new()],
            models: nominal.map(FittedAxis::nominal),
        }
    }

    /// Starts from the state an earlier run saved (its corrections file):
    /// its estimates, with their precision and observations, and its fitted
    /// models, from which the priors of every other frequency come until
    /// this run's own evidence refits. The state must be valid
    /// ([`IdentificationState::validate`]).
    pub fn start_from(&mut self, state: &IdentificationState) {
        self.models = state.models;
        self.points = state.estimates.clone();
    }

    /// The state: the fitted models and every estimate.
    pub fn state(&self) -> IdentificationState {
        IdentificationState {
            models: self.models,
            estimates: self.points.clone(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &IdentificationConfig {
        &self.cfg
    }

    /// The fitted model of each axis.
    pub fn models(&self) -> &[FittedAxis; 3] {
        &self.models
    }

    /// The estimates of `axis`, by frequency.
    pub fn estimates(&self, axis: usize) -> &[Estimate] {
        &self.points[axis]
    }

    fn find(&self, axis: usize, omega: f64) -> Option<usize> {
        let tol = SAME_FREQUENCY * omega.abs().max(1.0);
        self.points[axis]
            .iter()
            .position(|p| (p.omega - omega).abs() <= tol)
    }

    /// The estimate at `omega`, or a prior from the model if there is none.
    pub fn estimate(&self, axis: usize, omega: f64) -> Estimate {
        if let Some(i) = self.find(axis, omega) {
            return self.points[axis][i];
        }
        let g = self.models[axis].response(omega);
        let s = self.cfg.prior_relative_std * g.norm();
        let precision = 1.0 / (s * s).max(f64::MIN_POSITIVE);
        Estimate {
            omega,
            g,
            precision,
            prior_precision: precision,
            observations: 0,
        }
    }

    /// Ĝ(ω) of `axis`: the estimate there, else the fitted model.
    pub fn response(&self, axis: usize, omega: f64) -> Complex {
        self.estimate(axis, omega).g
    }

    /// Takes one iteration's evidence at fundamental `omega0` (rad/s): the set
    /// point changed by `delta_p` and the error by `delta_e` (same λ, same
    /// frequencies). Returns how many estimates it moved; refits the models.
    pub fn observe(&mut self, omega0: f64, delta_p: &Spectrum, delta_e: &Spectrum) -> u32 {
        let sigma_y2 = 2.0 * self.cfg.noise_m * self.cfg.noise_m;
        let mut moved = 0;
        for (k, (x, y)) in delta_p
            .coefficients
            .iter()
            .zip(&delta_e.coefficients)
            .enumerate()
        {
            let omega = k as f64 * omega0;
            for axis in 0..3 {
                let mut e = self.estimate(axis, omega);
                // Excitation gating: the change the estimate predicts must
                // stand out of the noise of a difference of two measurements.
                if (e.g * x[axis]).norm() <= self.cfg.excitation * sigma_y2.sqrt() {
                    continue;
                }
                let f = self.cfg.forgetting;
                let var = sigma_y2 + (self.cfg.coupling * (e.g * x[axis]).norm()).powi(2);
                let p = (f * e.precision + x[axis].norm_sqr() / var).max(e.prior_precision);
                e.g = (e.g * (f * e.precision) + x[axis].conj() * y[axis] / var) / p;
                e.precision = p;
                e.observations += 1;
                match self.find(axis, omega) {
                    Some(i) => self.points[axis][i] = e,
                    None => {
                        let at = self.points[axis].partition_point(|q| q.omega < omega);
                        self.points[axis].insert(at, e);
                    }
                }
                moved += 1;
            }
        }
        if moved > 0 {
            self.fit();
        }
        moved
    }

    /// Refits the parametric model of every axis to its observed estimates.
    pub fn fit(&mut self) {
        for axis in 0..3 {
            let data: Vec<Estimate> = self.points[axis]
                .iter()
                .filter(|p| p.observations > 0 && p.omega > 0.0)
                .copied()
                .collect();
            if let Some(m) = fit_points(&data, self.nominal[axis]) {
                self.models[axis] = m;
            }
        }
    }

    /// The step size of each harmonic and axis for the measured `error` at
    /// fundamental `omega0`: γ* = |e|²/(|e|²(1+v) + σ_e²), |e|² the power
    /// above the noise, capped at `max_step`.
    pub fn step_sizes(&self, omega0: f64, error: &Spectrum) -> Vec<[f64; 3]> {
        let noise2 = self.cfg.noise_m * self.cfg.noise_m;
        error
            .coefficients
            .iter()
            .enumerate()
            .map(|(k, e)| {
                let omega = k as f64 * omega0;
                let mut out = [0.0; 3];
                for axis in 0..3 {
                    let v = self.estimate(axis, omega).relative_variance();
                    let power = (e[axis].norm_sqr() - noise2).max(0.0);
                    out[axis] = (power / (power * (1.0 + v) + noise2)).min(self.cfg.max_step);
                }
                out
            })
            .collect()
    }

    /// (19) with Ĝ: `correction ← correction − γ_k Ĝ^{-1}(kΩ0) E(kΩ0)` per axis,
    /// γ_k by [`Identifier::step_sizes`] times `scale` (the guard's reduction,
    /// 1 without). Returns the step sizes used.
    pub fn update(
        &self,
        correction: &mut Spectrum,
        error: &Spectrum,
        omega0: f64,
        scale: f64,
    ) -> Vec<[f64; 3]> {
        let gammas = self.step_sizes(omega0, error);
        for (k, (p, e)) in correction
            .coefficients
            .iter_mut()
            .zip(&error.coefficients)
            .enumerate()
        {
            for axis in 0..3 {
                let g = self.response(axis, k as f64 * omega0);
                p[axis] -= e[axis] / g * (gammas[k][axis] * scale);
            }
        }
        gammas
    }

    /// (29) with the fitted models: `P̄2(kλ2Ω0) = Ĝ^{-1}(kλ2Ω0) Ĝ(kλ1Ω0)
    /// P̄1(kλ1Ω0)`, Ω0 the nominal fundamental 2π/T. Both ends come from the
    /// same smooth fit (the estimates at λ1 carry the scatter of single
    /// observations; their ratio to an extrapolation would carry it over).
    pub fn transfer_speed(
        &self,
        correction: &Spectrum,
        lambda1: f64,
        lambda2: f64,
        nominal_period: f64,
    ) -> Spectrum {
        let omega0 = 2.0 * std::f64::consts::PI / nominal_period;
        let mut out = correction.clone();
        for (k, p) in out.coefficients.iter_mut().enumerate() {
            for axis in 0..3 {
                let m = &self.models[axis];
                let g1 = m.response(k as f64 * lambda1 * omega0);
                let g2 = m.response(k as f64 * lambda2 * omega0);
                p[axis] *= g1 / g2;
            }
        }
        out
    }
}

impl Identifier {
    /// (29) with the reference trajectory's own response separated out, for
    /// the harmonics k ≤ `reference_harmonics`. At λ1 the error without
    /// correction is ẽ1 = E1 − Ĝ1 P̄1 (E1 measured while P̄1 was flown): the
    /// reference's lag (Ĝ1 − 1)P* plus what disturbs the loop, D1. (28) takes
    /// all of ẽ as the same at λ2; here only D is: ẽ2 = (Ĝ2 − 1)P* + D1, and
    /// P̄2 = −Ĝ2⁻¹ẽ2 cancels it — the term (Ĝ2 − Ĝ1)P* that (28) leaves out,
    /// predicted by the fitted model. `updated` is the correction after the
    /// last update at λ1 (moved by [`Identifier::transfer_speed`] for the other
    /// harmonics), `flown` the one E1 was measured with, `reference` P*
    /// (the same coefficients at every λ), Ω0 = 2π/T.
    #[allow(clippy::too_many_arguments)]
    pub fn transfer_with_reference(
        &self,
        updated: &Spectrum,
        flown: &Spectrum,
        error: &Spectrum,
        reference: &Spectrum,
        lambda1: f64,
        lambda2: f64,
        nominal_period: f64,
    ) -> Spectrum {
        let omega0 = 2.0 * std::f64::consts::PI / nominal_period;
        let mut out = self.transfer_speed(updated, lambda1, lambda2, nominal_period);
        let harmonics = self.cfg.reference_harmonics;
        for (k, p) in out.coefficients.iter_mut().enumerate().take(harmonics + 1) {
            for axis in 0..3 {
                let m = &self.models[axis];
                let g1 = m.response(k as f64 * lambda1 * omega0);
                let g2 = m.response(k as f64 * lambda2 * omega0);
                let one = Complex::new(1.0, 0.0);
                let r = reference.coefficients[k][axis];
                let uncorrected = error.coefficients[k][axis] - g1 * flown.coefficients[k][axis];
                let disturbance = uncorrected - (g1 - one) * r;
                p[axis] = -((g2 - one) * r + disturbance) / g2;
            }
        }
        out
    }
}

/// Weighted least squares of (τ, ζ, d) to `data` (Levenberg–Marquardt from
/// `nominal`, no delay), with ±2σ intervals; None with fewer than two
/// frequencies. The identifier's fit, also used for a direct frequency sweep
/// (`crate::sweep`).
pub fn fit_points(data: &[Estimate], nominal: AxisDynamics) -> Option<FittedAxis> {
    if data.len() < 2 {
        return None;
    }
    // Residuals relative to each estimate, weighted by its relative precision:
    // r = (G(ω; θ) − Ĝ)/|Ĝ| · sqrt(p |Ĝ|²).
    let residuals = |theta: &[f64; 3]| -> Vec<f64> {
        let mut r = Vec::with_capacity(2 * data.len());
        for e in data {
            let w = e.precision.sqrt();
            let d = (response(theta[0], theta[1], theta[2], e.omega) - e.g) * w;
            r.push(d.re);
            r.push(d.im);
        }
        r
    };
    let cost = |r: &[f64]| r.iter().map(|v| v * v).sum::<f64>();
    let clamp = |t: [f64; 3]| {
        [
            t[0].clamp(1e-3, 10.0),
            t[1].clamp(1e-3, 10.0),
            t[2].clamp(0.0, 1.0),
        ]
    };
    let mut theta = [nominal.tau, nominal.zeta, 0.0];
    let mut r = residuals(&theta);
    let mut c = cost(&r);
    let mut mu = 1e-3;
    let jacobian = |theta: &[f64; 3], r: &[f64]| -> Vec<[f64; 3]> {
        let mut j = vec![[0.0; 3]; r.len()];
        for q in 0..3 {
            let h = 1e-7 * theta[q].abs().max(1e-3);
            let mut t = *theta;
            t[q] += h;
            for (row, (a, b)) in j.iter_mut().zip(residuals(&t).iter().zip(r)) {
                row[q] = (a - b) / h;
            }
        }
        j
    };
    for _ in 0..100 {
        let j = jacobian(&theta, &r);
        let mut jtj = nalgebra::Matrix3::<f64>::zeros();
        let mut jtr = nalgebra::Vector3::<f64>::zeros();
        for (row, ri) in j.iter().zip(&r) {
            let v = nalgebra::Vector3::from(*row);
            jtj += v * v.transpose();
            jtr += v * *ri;
        }
        let mut improved = false;
        for _ in 0..20 {
            let mut a = jtj;
            for q in 0..3 {
                a[(q, q)] += mu * jtj[(q, q)].max(1e-12);
            }
            let Some(step) = a.lu().solve(&(-jtr)) else {
                mu *= 10.0;
                continue;
            };
            let candidate = clamp([theta[0] + step[0], theta[1] + step[1], theta[2] + step[2]]);
            let rc = residuals(&candidate);
            let cc = cost(&rc);
            if cc < c {
                let gain = c - cc;
                theta = candidate;
                r = rc;
                c = cc;
                mu = (mu / 3.0).max(1e-12);
                improved = gain > 1e-12 * c.max(1e-30);
                break;
            }
            mu *= 4.0;
        }
        if !improved {
            break;
        }
    }
    // Covariance s²(JᵀJ)⁻¹ with s² the reduced χ² (at least 1: the stated
    // precisions are the floor of the uncertainty).
    let j = jacobian(&theta, &r);
    let mut jtj = nalgebra::Matrix3::<f64>::zeros();
    for row in &j {
        let v = nalgebra::Vector3::from(*row);
        jtj += v * v.transpose();
    }
    let dof = (r.len() as f64 - 3.0).max(1.0);
    let s2 = (c / dof).max(1.0);
    let ci = jtj.try_inverse().map_or([f64::INFINITY; 3], |cov| {
        [0, 1, 2].map(|q| 2.0 * (s2 * cov[(q, q)]).max(0.0).sqrt())
    });
    Some(FittedAxis {
        tau_s: theta[0],
        zeta: theta[1],
        delay_s: theta[2],
        ci,
        points: data.len() as u32,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    const NOMINAL: AxisDynamics = AxisDynamics {
        tau: 0.35,
        zeta: 0.7,
    };

    fn spectrum(n: usize, mut f: impl FnMut(usize, usize) -> Complex) -> Spectrum {
        let mut s = Spectrum::zeros(n);
        for (k, c) in s.coefficients.iter_mut().enumerate() {
            for axis in 0..3 {
                c[axis] = f(k, axis);
            }
        }
        s
    }

    /// A "true" plant: the nominal loop with a 30 ms delay and τ 10 % slower.
    fn truth(omega: f64) -> Complex {
        response(0.385, 0.7, 0.03, omega)
    }

    #[test]
    fn known_complex_gains_are_recovered_from_noisy_iterations() {
        let cfg = IdentificationConfig {
            forgetting: 1.0,
            ..IdentificationConfig::default()
        };
        let mut id = Identifier::new(cfg.clone(), [NOMINAL; 3]);
        let omega0 = 2.0 * std::f64::consts::PI / 4.7;
        let mut rng = Rng::new(7, 0);
        let n = 10;
        for _ in 0..12 {
            // Set-point changes of 5–20 cm, the error changes G·ΔP̄ plus noise.
            let dp = spectrum(n, |k, a| {
                Complex::from_polar(
                    0.05 + 0.15 * rng.uniform(),
                    6.0 * rng.uniform() + (k + a) as f64,
                )
            });
            let de = spectrum(n, |k, a| {
                // y is a difference of two measurements: E|n|² = 2σ_e².
                let noise = Complex::new(rng.normal(), rng.normal()) * cfg.noise_m;
                truth(k as f64 * omega0) * dp.coefficients[k][a] + noise
            });
            id.observe(omega0, &dp, &de);
        }
        for axis in 0..3 {
            for k in 1..=n {
                let w = k as f64 * omega0;
                let e = id.estimate(axis, w);
                // Within 3σ of its own stated uncertainty, and a few percent
                // where the loop responds most (the fundamental, |G| ≈ 0.9).
                let err = (e.g - truth(w)).norm();
                assert!(
                    err < 3.0 / e.precision.sqrt(),
                    "axis {axis} k {k}: {} against {}, σ {}",
                    e.g,
                    truth(w),
                    1.0 / e.precision.sqrt()
                );
                if k == 1 {
                    assert!(err / truth(w).norm() < 0.03, "axis {axis} k {k}");
                    assert_eq!(e.observations, 12);
                }
                // High harmonics (|G| ≈ 0.02 at k = 10) respond below the
                // excitation gate to most changes: fewer observations, or
                // none, and then the fitted model predicts them.
            }
            let m = id.models()[axis];
            assert!((m.delay_s - 0.03).abs() < m.ci[2].max(2e-3), "{m:?}");
            assert!((m.tau_s - 0.385).abs() < m.ci[0].max(2e-3), "{m:?}");
            assert!(m.ci.iter().all(|c| c.is_finite() && *c > 0.0), "{m:?}");
        }
    }

    #[test]
    fn the_reference_transfer_cancels_the_lag_change_that_29_leaves() {
        // The model is exact (the nominal one) and nothing else disturbs the
        // loop: at λ1 the converged correction is P̄1 = Ĝ1⁻¹(1 − Ĝ1)P*, E1 = 0.
        let cfg = IdentificationConfig {
            reference_harmonics: 2,
            ..IdentificationConfig::default()
        };
        let id = Identifier::new(cfg, [NOMINAL; 3]);
        let period = 3.3;
        let w0 = 2.0 * std::f64::consts::PI / period;
        let (l1, l2) = (0.85, 0.9);
        let one = Complex::new(1.0, 0.0);
        let reference = spectrum(3, |k, a| Complex::new(1.0 + k as f64, 0.5 * a as f64));
        let g = |k: usize, l: f64| id.models()[0].response(k as f64 * l * w0);
        let flown = spectrum(3, |k, a| {
            (one - g(k, l1)) / g(k, l1) * reference.coefficients[k][a]
        });
        let zero = Spectrum::zeros(3);
        let moved = id.transfer_with_reference(&flown, &flown, &zero, &reference, l1, l2, period);
        let plain = id.transfer_speed(&flown, l1, l2, period);
        for k in 0..=3 {
            // The error at λ2: the reference's lag plus the correction's response.
            let e2 = |p: &Spectrum| {
                (g(k, l2) - one) * reference.coefficients[k][1] + g(k, l2) * p.coefficients[k][1]
            };
            if k <= 2 {
                assert!(e2(&moved).norm() < 1e-12, "k {k}: {}", e2(&moved));
            } else {
                assert_eq!(
                    moved.coefficients[k], plain.coefficients[k],
                    "above: plain (29)"
                );
            }
            if k >= 1 {
                // (29) leaves (Ĝ2 − Ĝ1)P*.
                let left = (g(k, l2) - g(k, l1)) * reference.coefficients[k][1];
                assert!((e2(&plain) - left).norm() < 1e-12, "k {k}");
                assert!(left.norm() > 1e-3);
            }
        }
    }

    #[test]
    fn without_excitation_nothing_moves() {
        let cfg = IdentificationConfig::default();
        let mut id = Identifier::new(cfg.clone(), [NOMINAL; 3]);
        let before = id.clone();
        // Set-point changes far below the noise, error changes of pure noise.
        let dp = spectrum(10, |_, _| Complex::new(cfg.noise_m * 0.1, 0.0));
        let de = spectrum(10, |_, _| Complex::new(cfg.noise_m, -cfg.noise_m));
        assert_eq!(id.observe(1.3, &dp, &de), 0);
        assert_eq!(id, before);
    }

    #[test]
    fn a_fresh_identifier_is_the_nominal_law() {
        let id = Identifier::new(IdentificationConfig::default(), [NOMINAL; 3]);
        for k in 0..=10 {
            let w = 1.3 * k as f64;
            let g = id.response(1, w);
            assert!((g - crate::learning::transfer_function(NOMINAL, w)).norm() < 1e-12);
        }
    }

    #[test]
    fn steps_are_large_on_large_errors_and_small_at_the_noise_floor() {
        let cfg = IdentificationConfig::default();
        let id = Identifier::new(cfg.clone(), [NOMINAL; 3]);
        let e = spectrum(2, |k, _| match k {
            0 => Complex::new(0.5, 0.0),
            1 => Complex::new(cfg.noise_m, 0.0),
            _ => Complex::new(0.0, 0.0),
        });
        let g = id.step_sizes(1.0, &e);
        let v = (2.0 * cfg.prior_relative_std).powi(2) / 4.0;
        assert!((g[0][0] - 1.0 / (1.0 + v)).abs() < 1e-3, "{:?}", g[0]);
        assert_eq!(g[1][0], 0.0);
        assert_eq!(g[2][0], 0.0);
    }

    #[test]
    fn the_prior_bound_keeps_the_worst_case_contracting() {
        let cfg = IdentificationConfig::default();
        let id = Identifier::new(cfg.clone(), [NOMINAL; 3]);
        let e = id.estimate(0, 4.0);
        let r = 2.0 * e.relative_variance().sqrt();
        assert!((r - 2.0 * cfg.prior_relative_std).abs() < 1e-9);
        let gamma = id.step_sizes(4.0, &spectrum(1, |_, _| Complex::new(1.0, 0.0)))[1][0];
        assert!((1.0 - gamma).abs() + gamma * r < 1.0);
    }
}
