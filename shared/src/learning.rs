//! The iteration-domain learning law of Sections III–IV and its schedule (V-B).
//!
//! - [`transfer_function`]: the nominal closed loop G(ω) of (18).
//! - [`max_norm`]: the largest ‖E(kΩ0)‖ of an iteration.
//! - [`update`]: P̄^{i+1}(kΩ0) = P̄^i(kΩ0) − γ^i G^{-1}(kΩ0) E^i(kΩ0), eq. (19).
//! - [`StepSize`]: γ^i of (30), or a constant.
//! - [`transfer_speed`]: eq. (29), the correction moved from speed λ1 to λ2.
//! - [`Learner`]: the schedule of Section V-B — settle at least one period after
//!   each update, then measure (optionally averaging several periods), then update.
//!   It consumes the controller's [`SetpointSample`]s and, at each
//!   [`PeriodBoundary`], returns a verdict: a [`LearnerStatus`] and possibly a new
//!   [`Correction`] applying from the next period. With `model = "identified"`
//!   (19) and (29) invert the model [`crate::identification::Identifier`]
//!   learns from the flights instead of G.

use crate::dynamics::AxisDynamics;
use crate::fourier::{decompose, Spectrum};
use crate::identification::{IdentificationConfig, IdentificationState, Identifier};
use crate::maneuver::Maneuver;
use crate::math::{Complex, Vec3};
use crate::msg::Event;
use crate::msg::{
    self, Correction, Header, IdentificationChunk, LearnerStatus, PeriodBoundary, SetpointSample,
    MAX_HARMONICS,
};
use crate::trust_region::{Judgement, TrustRegion};
use crate::validate::{check_range, check_ranges, ConfigError};
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::f64::consts::PI;

/// The largest of some norms ‖E(kΩ0)‖ (0 for none): the figure the learner
/// logs and the recordings carry as `max_coefficient_norm_m`.
pub fn max_norm(norms: &[f64]) -> f64 {
    norms.iter().cloned().fold(0.0, f64::max)
}

/// G(ω) of eq. (18) for one axis: `1 / (1 − τ²ω² + 2jζτω)`.
pub fn transfer_function(axis: AxisDynamics, omega: f64) -> Complex {
    Complex::new(1.0, 0.0) / inverse_transfer_function(axis, omega)
}

/// G^{-1}(ω) = 1 − τ²ω² + 2jζτω.
pub fn inverse_transfer_function(axis: AxisDynamics, omega: f64) -> Complex {
    let AxisDynamics { tau, zeta } = axis;
    Complex::new(1.0 - tau * tau * omega * omega, 2.0 * zeta * tau * omega)
}

/// Eq. (19) in place: `correction ← correction − γ G^{-1}(kΩ0) E(kΩ0)` per axis.
pub fn update(
    correction: &mut Spectrum,
    error: &Spectrum,
    gamma: f64,
    omega0: f64,
    axes: &[AxisDynamics; 3],
) {
    for (k, (p, e)) in correction
        .coefficients
        .iter_mut()
        .zip(&error.coefficients)
        .enumerate()
    {
        for axis in 0..3 {
            p[axis] -= inverse_transfer_function(axes[axis], k as f64 * omega0) * e[axis] * gamma;
        }
    }
}

/// Eq. (29): `P̄2(kλ2Ω0) = G^{-1}(kλ2Ω0) G(kλ1Ω0) P̄1(kλ1Ω0)`, with Ω0 = 2π/T the
/// nominal fundamental.
pub fn transfer_speed(
    correction: &Spectrum,
    lambda1: f64,
    lambda2: f64,
    nominal_period: f64,
    axes: &[AxisDynamics; 3],
) -> Spectrum {
    let omega0 = 2.0 * PI / nominal_period;
    let mut out = correction.clone();
    for (k, p) in out.coefficients.iter_mut().enumerate() {
        for axis in 0..3 {
            let w1 = k as f64 * lambda1 * omega0;
            let w2 = k as f64 * lambda2 * omega0;
            p[axis] *=
                inverse_transfer_function(axes[axis], w2) * transfer_function(axes[axis], w1);
        }
    }
    out
}

/// The learning step size γ^i.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StepSize {
    /// Eq. (30): γ^i = 1 for i ∈ {1, 2}, 3/i otherwise.
    Paper,
    /// A constant γ; (23) converges for 0 < γ < 2.
    Constant(f64),
}

impl StepSize {
    /// γ^i for the paper's 1-based iteration index `i`.
    pub fn gamma(&self, i: u32) -> f64 {
        match *self {
            StepSize::Paper if i <= 2 => 1.0,
            StepSize::Paper => 3.0 / i as f64,
            StepSize::Constant(g) => g,
        }
    }
}

impl Serialize for StepSize {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            StepSize::Paper => s.serialize_str("paper"),
            StepSize::Constant(g) => s.serialize_f64(*g),
        }
    }
}

impl<'de> Deserialize<'de> for StepSize {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Name(String),
            Number(f64),
        }
        match Raw::deserialize(d)
            .map_err(|_| serde::de::Error::custom("expected \"paper\" or a number"))?
        {
            Raw::Name(n) if n == "paper" => Ok(StepSize::Paper),
            Raw::Name(n) => Err(serde::de::Error::custom(format!(
                "expected \"paper\" or a number, got \"{n}\""
            ))),
            Raw::Number(g) => Ok(StepSize::Constant(g)),
        }
    }
}

/// Parameters of the learner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearningConfig {
    /// Order N of the truncated series (12). Typical 5–20; at most 32.
    pub harmonics: usize,
    /// `"paper"` for eq. (30) or a constant γ in (0, 2).
    pub step_size: StepSize,
    /// Periods flown after each update before measuring (Section V-B step 3), ≥ 1.
    pub settle_periods: u32,
    /// Periods whose coefficients are averaged per measurement (Section V-B step 1), ≥ 1.
    pub measure_periods: u32,
    /// A measured period missing more than this fraction of its samples is discarded.
    pub max_missing_fraction: f64,
    /// How long after a saturated command the error still counts as caused by
    /// it, s: about the closed loop's time constant τ (0.3–0.35 s), the time the
    /// loop needs to recover once the command is back within (3)–(4). Typical 0.1–0.5.
    pub saturation_hold_s: f64,
    /// An iteration whose squared error lies above this share in saturated
    /// stretches is reported as saturation-dominated ([`Event::Saturated`]).
    /// Typical 0.3–0.7.
    pub saturation_dominated_share: f64,
    /// What the learner does about saturation; `"none"` (the paper's law) by default.
    pub saturation_rule: SaturationRule,
    /// The model (19) and (29) invert: `"nominal"`, the paper's G of (18) with
    /// the step size `step_size` (the default), or `"identified"`, the closed
    /// loop identified from the flights with a step size per harmonic
    /// ([`crate::identification`]; `step_size` is then not used).
    pub model: LearningModel,
    /// The estimator of `model = "identified"`.
    pub identification: IdentificationConfig,
}

/// The closed-loop model the learner inverts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LearningModel {
    /// G of (18) with the controller's τ and ζ: the paper's algorithm.
    Nominal,
    /// Ĝ identified per axis and harmonic from the flights.
    Identified,
}

/// What the learner does when the command saturated during a measurement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SaturationRule {
    /// Apply (19) to every axis regardless (the paper's law).
    None,
    /// Withhold the z-axis update of an iteration whose error is dominated by
    /// thrust saturation (conditional integration, the usual anti-windup): (19)
    /// inverts G_z, which assumes the vertical loop responds, and while the
    /// thrust sits at its bound it does not — integrating that error only winds
    /// the z correction up. x and y keep learning: they are steered by tilt,
    /// which stays available while the thrust saturates.
    HoldZ,
}

impl Default for LearningConfig {
    fn default() -> Self {
        Self {
            harmonics: 10,
            step_size: StepSize::Paper,
            settle_periods: 1,
            measure_periods: 1,
            max_missing_fraction: 0.2,
            saturation_hold_s: 0.3,
            saturation_dominated_share: 0.5,
            saturation_rule: SaturationRule::None,
            model: LearningModel::Nominal,
            identification: IdentificationConfig::default(),
        }
    }
}

impl LearningConfig {
    /// Checks every field against its accepted range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(1..=MAX_HARMONICS).contains(&self.harmonics) {
            return Err(ConfigError::OutOfRange {
                key: "learning.harmonics".into(),
                value: self.harmonics.to_string(),
                range: format!("1..={MAX_HARMONICS}"),
            });
        }
        if let StepSize::Constant(g) = self.step_size {
            if !(g > 0.0 && g < 2.0) {
                return Err(ConfigError::OutOfRange {
                    key: "learning.step_size".into(),
                    value: g.to_string(),
                    range: "\"paper\" or a number in (0, 2)".into(),
                });
            }
        }
        check_ranges!(self, "learning", {
            settle_periods: 1.0, 100.0;
            measure_periods: 1.0, 100.0;
            max_missing_fraction: 0.0, 0.9;
            saturation_hold_s: 0.0, 10.0;
            saturation_dominated_share: 0.0, 1.0;
        });
        self.identification.validate()?;
        Ok(())
    }
}

/// `[safety]`: the divergence guard and the bounds on corrections.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Roll back to the last good correction when the error grows or passes the bound.
    pub guard: bool,
    /// Growth that counts as divergence: largest coefficient norm more than this
    /// factor × the best (smallest) of the last `guard_window` iterations at the
    /// same λ. Typical 1.5–3.
    pub guard_growth_factor: f64,
    /// How many measured iterations at the current λ the best is taken over; 0:
    /// all of them since λ last changed. Typical 4–10.
    pub guard_window: u32,
    /// Peak position error that counts as divergence, m. Typical 0.5–5.
    pub guard_peak_error_m: f64,
    /// Growth below this largest coefficient norm is noise, not divergence, m.
    pub guard_floor_m: f64,
    /// Factor applied to the step size at each rollback, in (0, 1); the step is
    /// restored when λ changes, so (30)'s reset holds.
    pub guard_step_reduction: f64,
    /// Largest amplitude of the correction p̄ per axis, m.
    pub max_correction_m: f64,
    /// Lower corner of the flight volume the set point must stay in, m.
    pub volume_min_m: [f64; 3],
    /// Upper corner of the flight volume, m.
    pub volume_max_m: [f64; 3],
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            guard: true,
            guard_growth_factor: 2.0,
            guard_window: 8,
            guard_peak_error_m: 3.0,
            guard_floor_m: 0.05,
            guard_step_reduction: 0.5,
            max_correction_m: 5.0,
            volume_min_m: [-5.0, -5.0, 0.2],
            volume_max_m: [9.0, 5.0, 5.0],
        }
    }
}

impl SafetyConfig {
    /// Checks every field against its accepted range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_ranges!(self, "safety", {
            guard_growth_factor: 1.0, 100.0;
            guard_peak_error_m: 0.001, 1000.0;
            guard_floor_m: 0.0, 100.0;
            guard_window: 0.0, 10_000.0;
            guard_step_reduction: 0.01, 0.99;
            max_correction_m: 0.0, 1000.0;
        });
        for i in 0..3 {
            let key = [
                "safety.volume_max_m[0]",
                "safety.volume_max_m[1]",
                "safety.volume_max_m[2]",
            ][i];
            check_range(key, self.volume_max_m[i], self.volume_min_m[i], 1e6)?;
        }
        Ok(())
    }

    /// True if the set point `nominal + correction` stays within the bounds over a period.
    fn admits(&self, correction: &Spectrum, maneuver: &Maneuver, lambda: f64) -> bool {
        self.check_correction(correction, maneuver, lambda).is_ok()
    }

    /// The bounds of learning applied to a correction from elsewhere (a
    /// corrections file): `Ok` if `nominal + correction` at `lambda` keeps
    /// `|p̄| ≤ max_correction_m` and stays in the flight volume over a period
    /// (256 points, as at every update); else one line naming the axis, the
    /// value, the limit and the largest coefficient of that axis.
    pub fn check_correction(
        &self,
        correction: &Spectrum,
        maneuver: &Maneuver,
        lambda: f64,
    ) -> Result<(), String> {
        const AXES: [&str; 3] = ["x", "y", "z"];
        let period = maneuver.period() / lambda;
        let omega0 = 2.0 * PI / period;
        const SAMPLES: usize = 256;
        let largest = |a: usize| {
            let (k, c) = correction
                .coefficients
                .iter()
                .enumerate()
                .map(|(k, c)| (k, c[a].norm()))
                .fold((0, 0.0), |best, kc| if kc.1 > best.1 { kc } else { best });
            format!(
                "its largest {} coefficient: harmonic {k}, |c| = {c} m",
                AXES[a]
            )
        };
        for i in 0..SAMPLES {
            let t = period * i as f64 / SAMPLES as f64;
            let p_bar = correction.synthesize(t, omega0).0;
            let p_hat = maneuver.sample_scaled(t, lambda).position + p_bar;
            for a in 0..3 {
                // NaN fails too.
                let within = p_bar[a].abs() <= self.max_correction_m;
                if !within {
                    return Err(format!(
                        "the correction reaches {} m on {} (safety.max_correction_m = {} m; {})",
                        p_bar[a],
                        AXES[a],
                        self.max_correction_m,
                        largest(a)
                    ));
                }
                let inside = p_hat[a] >= self.volume_min_m[a] && p_hat[a] <= self.volume_max_m[a];
                if !inside {
                    return Err(format!(
                        "the corrected set point reaches {} = {} m, outside the flight volume {}..{} m (safety.volume_*_m; {})",
                        AXES[a],
                        p_hat[a],
                        self.volume_min_m[a],
                        self.volume_max_m[a],
                        largest(a)
                    ));
                }
            }
        }
        Ok(())
    }
}

/// Clamps a set point into the flight volume (the controller's last line of defence).
pub fn clamp_to_volume(p: &Vec3, safety: &SafetyConfig) -> Vec3 {
    Vec3::new(
        p.x.clamp(safety.volume_min_m[0], safety.volume_max_m[0]),
        p.y.clamp(safety.volume_min_m[1], safety.volume_max_m[1]),
        p.z.clamp(safety.volume_min_m[2], safety.volume_max_m[2]),
    )
}

/// One speed level of the schedule: fly at `lambda` for `updates` updates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Level {
    /// Speed factor λ.
    pub lambda: f64,
    /// Number of updates (19) at this speed.
    pub updates: u32,
}

/// The speeds at which the learner iterates; after the last level's updates one
/// final measurement ends the experiment.
#[derive(Debug, Clone, PartialEq)]
pub struct Schedule {
    /// Levels in order.
    pub levels: Vec<Level>,
    /// Periods flown before the first measurement.
    pub initial_settle_periods: u32,
}

/// One measured iteration, as written to `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IterationRecord {
    /// Iteration index; 0 is the run without correction.
    pub index: u64,
    /// Speed factor λ.
    pub lambda: f64,
    /// Period T/λ, s.
    pub period_s: f64,
    /// Step size γ applied to this iteration's error.
    pub step_size: f64,
    /// ‖E(kΩ0)‖ over the three axes, k = 0..=N, m.
    pub coefficient_norms_m: Vec<f64>,
    /// Peak position error over the measured period(s), m.
    pub peak_error_m: f64,
    /// RMS position error over the measured period(s), m.
    pub rms_error_m: f64,
    /// This iteration's correction was rolled back: by the divergence guard,
    /// or by the identified learner's trust region (it made the error worse
    /// than the correction before it).
    #[serde(default)]
    pub rolled_back: bool,
    /// The update after this iteration was clipped to the bounds.
    #[serde(default)]
    pub clipped: bool,
    /// Saturation dominated this iteration's error ([`Event::Saturated`]).
    #[serde(default)]
    pub saturation_dominated: bool,
    /// Samples with the thrust, tilt, ω_x, ω_y, ω_z command saturated.
    #[serde(default)]
    pub saturated_samples: [u32; 5],
    /// Share of the squared error in saturated stretches, 0–1.
    #[serde(default)]
    pub saturated_error_share: f64,
    /// `learning.model = "identified"`: the fitted closed loop per axis after
    /// this iteration's evidence (absent for the nominal model).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<[FittedAxis; 3]>,
}

pub use crate::identification::FittedAxis;

impl IterationRecord {
    /// The record carried by a status sample with [`Event::Measured`].
    pub fn from_status(s: &LearnerStatus) -> Self {
        Self {
            index: s.iteration,
            lambda: s.lambda,
            period_s: s.period_s,
            step_size: s.step_size,
            coefficient_norms_m: s.coefficient_norms[..=s.harmonics as usize].to_vec(),
            peak_error_m: s.peak_error_m,
            rms_error_m: s.rms_error_m,
            rolled_back: s.has(Event::RolledBack),
            clipped: s.has(Event::Clipped),
            saturation_dominated: s.has(Event::Saturated),
            saturated_samples: [
                s.saturated_thrust,
                s.saturated_tilt,
                s.saturated_rates[0],
                s.saturated_rates[1],
                s.saturated_rates[2],
            ],
            saturated_error_share: s.saturated_error_share,
            model: (s.model == 1).then(|| {
                [0, 1, 2].map(|axis| FittedAxis {
                    tau_s: s.model_tau_s[axis],
                    zeta: s.model_zeta[axis],
                    delay_s: s.model_delay_s[axis],
                    ci: s.model_ci[axis],
                    points: s.model_points[axis],
                })
            }),
        }
    }
}

/// What the learner concluded at a period boundary.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    /// Status of the ended period.
    pub status: LearnerStatus,
    /// A new correction, applying from the next period.
    pub correction: Option<Correction>,
    /// `learning.model = "identified"`, a measured period: the identification
    /// state after its evidence, to publish before the status (else empty).
    pub identification: Vec<IdentificationChunk>,
}

#[derive(Debug, Clone, Default)]
struct PeriodAccumulator {
    period: Option<u64>,
    iteration: u64,
    lambda: f64,
    foreign: bool,
    received: u32,
    invalid: u32,
    errors: Vec<(f64, Vec3)>,
    /// Saturation flags of each entry of `errors` ([`SetpointSample::reserved`]).
    flags: Vec<u32>,
    /// The reference p*(λt) at each entry of `errors` (identified model only).
    nominal: Vec<(f64, Vec3)>,
}

/// Saturation statistics of a measurement (one or more periods).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct SaturationTally {
    /// Samples with thrust, tilt, ω_x, ω_y, ω_z saturated.
    samples: [u32; 5],
    /// Σ|e|² over all samples, over saturated stretches, over thrust-saturated stretches.
    sum_sq: f64,
    sum_sq_any: f64,
    sum_sq_thrust: f64,
}

impl SaturationTally {
    /// Adds one period: a sample counts as saturated while its command saturated
    /// and for `hold` s after (the loop's recovery).
    fn add(&mut self, errors: &[(f64, Vec3)], flags: &[u32], hold: f64) {
        const BITS: [u32; 5] = [
            SetpointSample::SATURATED_THRUST,
            SetpointSample::SATURATED_TILT,
            SetpointSample::SATURATED_RATE_X,
            SetpointSample::SATURATED_RATE_Y,
            SetpointSample::SATURATED_RATE_Z,
        ];
        let (mut last_any, mut last_thrust) = (f64::NEG_INFINITY, f64::NEG_INFINITY);
        for ((t, e), &f) in errors.iter().zip(flags) {
            for (n, bit) in self.samples.iter_mut().zip(BITS) {
                *n += u32::from(f & bit != 0);
            }
            if f != 0 {
                last_any = *t;
            }
            if f & SetpointSample::SATURATED_THRUST != 0 {
                last_thrust = *t;
            }
            let sq = e.norm_squared();
            self.sum_sq += sq;
            if *t - last_any <= hold {
                self.sum_sq_any += sq;
            }
            if *t - last_thrust <= hold {
                self.sum_sq_thrust += sq;
            }
        }
    }

    fn share(part: f64, all: f64) -> f64 {
        if all > 0.0 {
            part / all
        } else {
            0.0
        }
    }
}

/// The learner of Section V-B.
#[derive(Debug, Clone)]
pub struct Learner {
    cfg: LearningConfig,
    schedule: Schedule,
    nominal_period: f64,
    axes: [AxisDynamics; 3],
    control_rate_hz: f64,
    correction: Spectrum,
    iteration: u64,
    periods_flown: u32,
    level: usize,
    updates_at_level: u32,
    acc: PeriodAccumulator,
    /// The period before `acc`: in real time the first samples of the next
    /// period may arrive before the boundary of this one is processed.
    previous: PeriodAccumulator,
    measured: Vec<Spectrum>,
    peak: f64,
    sum_sq: f64,
    count: u32,
    missing: u32,
    finished: bool,
    seq: u64,
    safety: Option<(SafetyConfig, Maneuver)>,
    /// Factor on γ after rollbacks at the current λ (1 after each change of λ).
    step_scale: f64,
    /// The corrections flown at the current λ and their largest coefficient
    /// norms, newest last: the guard's reference and rollback targets.
    level_history: Vec<(Spectrum, f64)>,
    /// Where to roll back to before the first measurement at a new λ: the
    /// previous level's best correction, transferred by (29).
    anchor: Option<Spectrum>,
    saturation: SaturationTally,
    clipped_total: u32,
    rolled_back_total: u32,
    /// `model = "identified"`: the estimator.
    identifier: Option<Identifier>,
    /// The last measurement at the current λ: its error and the correction
    /// flown (the identifier's evidence is the change to the next).
    last_measured: Option<(Spectrum, Spectrum, f64)>,
    /// P*, the Fourier coefficients of the reference (identified model only).
    reference: Option<Spectrum>,
    /// The identified learner's trust region (`identification.trust_region`).
    trust: Option<TrustRegion>,
}

impl Learner {
    /// The identifier (`learning.model = "identified"`), if any.
    pub fn identifier(&self) -> Option<&Identifier> {
        self.identifier.as_ref()
    }

    /// Enables the divergence guard and the bounds of `safety` for `maneuver`.
    pub fn with_safety(mut self, safety: SafetyConfig, maneuver: Maneuver) -> Self {
        self.safety = Some((safety, maneuver));
        self
    }

    /// A learner for a maneuver of nominal period `nominal_period` (s), flown by a
    /// controller with closed-loop parameters `axes` at `control_rate_hz`.
    pub fn new(
        cfg: LearningConfig,
        schedule: Schedule,
        nominal_period: f64,
        axes: [AxisDynamics; 3],
        control_rate_hz: f64,
    ) -> Self {
        let n = cfg.harmonics;
        let cfg_model = cfg.model;
        let identification = cfg.identification.clone();
        let trust_region = identification.trust_region;
        Self {
            cfg,
            schedule,
            nominal_period,
            axes,
            control_rate_hz,
            correction: Spectrum::zeros(n),
            iteration: 0,
            periods_flown: 0,
            level: 0,
            updates_at_level: 0,
            acc: PeriodAccumulator::default(),
            previous: PeriodAccumulator::default(),
            measured: Vec::new(),
            peak: 0.0,
            sum_sq: 0.0,
            count: 0,
            missing: 0,
            finished: false,
            seq: 0,
            safety: None,
            step_scale: 1.0,
            level_history: Vec::new(),
            anchor: None,
            saturation: SaturationTally::default(),
            clipped_total: 0,
            rolled_back_total: 0,
            identifier: (cfg_model == LearningModel::Identified)
                .then(|| Identifier::new(identification, axes)),
            last_measured: None,
            reference: None,
            trust: (cfg_model == LearningModel::Identified && trust_region)
                .then(TrustRegion::default),
        }
    }

    /// (29) with the learner's model.
    fn transfer(&self, c: &Spectrum, lambda1: f64, lambda2: f64) -> Spectrum {
        match &self.identifier {
            Some(id) => id.transfer_speed(c, lambda1, lambda2, self.nominal_period),
            None => transfer_speed(c, lambda1, lambda2, self.nominal_period, &self.axes),
        }
    }

    /// λ of the current level.
    pub fn lambda(&self) -> f64 {
        self.schedule.levels[self.level].lambda
    }

    /// True once the schedule is complete.
    pub fn finished(&self) -> bool {
        self.finished
    }

    /// The current correction P̄.
    pub fn correction(&self) -> &Spectrum {
        &self.correction
    }

    /// Accepts the controller's record of one tick.
    pub fn on_sample(&mut self, s: &SetpointSample) {
        // Only the learning phase counts periods; take-off, entry, exit are not measured.
        if s.phase != crate::mission::Phase::Learning.code() {
            return;
        }
        if self.acc.period != Some(s.period_index) {
            let next = PeriodAccumulator {
                period: Some(s.period_index),
                iteration: s.correction_iteration,
                lambda: s.lambda,
                foreign: false,
                received: 0,
                invalid: 0,
                errors: Vec::with_capacity(self.acc.errors.capacity()),
                flags: Vec::with_capacity(self.acc.flags.capacity()),
                nominal: Vec::with_capacity(self.acc.nominal.capacity()),
            };
            self.previous = std::mem::replace(&mut self.acc, next);
        }
        if s.correction_iteration != self.iteration || s.correction_iteration != self.acc.iteration
        {
            self.acc.foreign = true;
            return;
        }
        self.acc.received += 1;
        let measured = msg::vec3(s.measured_position);
        if !s.has_measurement() {
            self.acc.invalid += 1;
            return;
        }
        let nominal = msg::vec3(s.nominal_position);
        self.acc
            .errors
            .push((s.time_in_period_s, measured - nominal));
        self.acc.flags.push(s.reserved);
        if self.identifier.is_some() {
            self.acc.nominal.push((s.time_in_period_s, nominal));
        }
    }

    fn status(&mut self, period: u64, time_s: f64) -> LearnerStatus {
        let mut s = LearnerStatus {
            header: Header::new(self.seq, 0, time_s, f64::NAN),
            period_index: period,
            iteration: self.iteration,
            harmonics: self.cfg.harmonics as u32,
            lambda: self.lambda(),
            period_s: self.nominal_period / self.lambda(),
            step_size: self.cfg.step_size.gamma(self.updates_at_level + 1),
            clipped_total: self.clipped_total,
            rolled_back_total: self.rolled_back_total,
            ..LearnerStatus::default()
        };
        s.header.tick = 0;
        self.seq += 1;
        s
    }

    /// Concludes the period that ended at `b`.
    pub fn on_period_end(&mut self, b: &PeriodBoundary) -> Verdict {
        let mut verdict = self.period_end(b);
        if let Some(id) = &self.identifier {
            if verdict.status.has(Event::Measured) {
                let s = &verdict.status;
                verdict.identification = id.state().chunks(s.iteration, s.header);
            }
        }
        verdict
    }

    fn period_end(&mut self, b: &PeriodBoundary) -> Verdict {
        let mut status = self.status(b.ended_period, b.boundary_time_s);
        status.header.tick = b.header.tick;
        let acc = if self.acc.period == Some(b.ended_period) {
            std::mem::take(&mut self.acc)
        } else if self.previous.period == Some(b.ended_period) {
            std::mem::take(&mut self.previous)
        } else {
            PeriodAccumulator::default()
        };
        let ours =
            acc.period == Some(b.ended_period) && !acc.foreign && acc.iteration == self.iteration;
        if self.finished || !ours {
            if self.finished {
                status.insert(Event::Finished);
            }
            return Verdict {
                status,
                correction: None,
                identification: Vec::new(),
            };
        }
        self.periods_flown += 1;
        let settle = if self.iteration == 0 {
            self.schedule.initial_settle_periods.max(1)
        } else {
            self.cfg.settle_periods
        };
        if self.periods_flown <= settle {
            return Verdict {
                status,
                correction: None,
                identification: Vec::new(),
            };
        }
        // Measure this period.
        let lambda = acc.lambda;
        let period_s = self.nominal_period / lambda;
        let expected = (period_s * self.control_rate_hz).floor() as u32;
        let missing = acc.invalid + expected.saturating_sub(acc.received);
        let omega0 = 2.0 * PI / period_s;
        let spectrum = if missing as f64 > self.cfg.max_missing_fraction * expected as f64 {
            None
        } else {
            decompose(&acc.errors, omega0, self.cfg.harmonics).ok()
        };
        let Some(spectrum) = spectrum else {
            status.insert(Event::Discarded);
            // Whatever caused the loss (a dropout, a fallback) also disturbed the
            // flight: settle again before the next measurement.
            self.periods_flown = 0;
            self.measured.clear();
            status.samples_used = acc.errors.len() as u32;
            status.samples_missing = missing;
            return Verdict {
                status,
                correction: None,
                identification: Vec::new(),
            };
        };
        for (_, e) in &acc.errors {
            let n = e.norm();
            self.peak = self.peak.max(n);
            self.sum_sq += n * n;
        }
        self.saturation
            .add(&acc.errors, &acc.flags, self.cfg.saturation_hold_s);
        self.count += acc.errors.len() as u32;
        self.missing += missing;
        self.measured.push(spectrum);
        if self.measured.len() < self.cfg.measure_periods as usize {
            return Verdict {
                status,
                correction: None,
                identification: Vec::new(),
            };
        }
        // A complete measurement of iteration `self.iteration`.
        let mut error = Spectrum::mean(&self.measured).expect("at least one period measured");
        let gamma = self.cfg.step_size.gamma(self.updates_at_level + 1) * self.step_scale;
        status.insert(Event::Measured);
        for (k, n) in error.norms().iter().enumerate() {
            status.coefficient_norms[k] = *n;
        }
        status.lambda = lambda;
        status.period_s = period_s;
        status.step_size = gamma;
        status.peak_error_m = self.peak;
        status.rms_error_m = (self.sum_sq / self.count.max(1) as f64).sqrt();
        status.samples_used = self.count;
        status.samples_missing = self.missing;
        let tally = std::mem::take(&mut self.saturation);
        status.saturated_thrust = tally.samples[0];
        status.saturated_tilt = tally.samples[1];
        status.saturated_rates = [tally.samples[2], tally.samples[3], tally.samples[4]];
        status.saturated_error_share = SaturationTally::share(tally.sum_sq_any, tally.sum_sq);
        status.thrust_saturated_error_share =
            SaturationTally::share(tally.sum_sq_thrust, tally.sum_sq);
        if status.saturated_error_share > self.cfg.saturation_dominated_share {
            status.insert(Event::Saturated);
        }
        self.measured.clear();
        self.peak = 0.0;
        self.sum_sq = 0.0;
        self.count = 0;
        self.missing = 0;
        if self.identifier.is_some() {
            if let Ok(r) = decompose(&acc.nominal, omega0, self.cfg.harmonics) {
                self.reference = Some(r);
            }
        }
        // The trust region judges the step just flown by what Ĝ predicted of it.
        let judgement = match (&mut self.trust, &self.identifier) {
            (Some(tr), Some(id)) => {
                let c = id.config();
                let allowance = c.excitation * std::f64::consts::SQRT_2 * c.noise_m;
                tr.judge(&self.correction, &error, allowance)
            }
            _ => Judgement::Accepted,
        };
        if let Some(id) = &mut self.identifier {
            // The evidence: what the last change of the set point did to the
            // error, a rejected step's too (measured: leaving it out, λ = 1
            // from zero ends at 5–7 cm instead of 2 cm on two seeds of three;
            // the estimate needs to see that large steps get less response).
            if let Some((e0, p0, l0)) = &self.last_measured {
                if *l0 == lambda {
                    let dp = self.correction.minus(p0);
                    let de = error.minus(e0);
                    id.observe(omega0, &dp, &de);
                }
            }
            self.last_measured = Some((error.clone(), self.correction.clone(), lambda));
            status.model = 1;
            for (axis, m) in id.models().iter().enumerate() {
                status.model_points[axis] = m.points;
                status.model_tau_s[axis] = m.tau_s;
                status.model_zeta[axis] = m.zeta;
                status.model_delay_s[axis] = m.delay_s;
                status.model_ci[axis] = m.ci;
            }
        }

        let level = self.schedule.levels[self.level];
        let last_level = self.level + 1 == self.schedule.levels.len();
        if last_level && self.updates_at_level >= level.updates {
            self.finished = true;
            status.insert(Event::Finished);
            return Verdict {
                status,
                correction: None,
                identification: Vec::new(),
            };
        }
        let metric = max_norm(&error.norms());
        if let Some(target) = self.divergence(metric, status.peak_error_m) {
            self.correction = target;
            self.step_scale *= self
                .safety
                .as_ref()
                .map_or(1.0, |(s, _)| s.guard_step_reduction);
            self.rolled_back_total += 1;
            status.rolled_back_total = self.rolled_back_total;
            if let Some(tr) = &mut self.trust {
                // Its accepted point is not where the guard goes back to.
                tr.reset();
            }
            self.iteration += 1;
            self.periods_flown = 0;
            status.insert(Event::RolledBack);
            status.insert(Event::Updated);
            let correction = self.correction_sample(b.ended_period + 1, b);
            return Verdict {
                status,
                correction: Some(correction),
                identification: Vec::new(),
            };
        }
        self.level_history.push((self.correction.clone(), metric));
        if let Judgement::Rejected {
            correction,
            error: from,
        } = judgement
        {
            // Fly the step again from where it started, shorter.
            self.correction = correction;
            error = from;
            self.last_measured = Some((error.clone(), self.correction.clone(), lambda));
            self.rolled_back_total += 1;
            status.rolled_back_total = self.rolled_back_total;
            status.insert(Event::RolledBack);
        }
        let measured_error = error.clone();
        if self.cfg.saturation_rule == SaturationRule::HoldZ
            && status.thrust_saturated_error_share > self.cfg.saturation_dominated_share
        {
            for c in &mut error.coefficients {
                c[2] = Complex::new(0.0, 0.0);
            }
            status.z_update_held = 1;
        }
        let before = self.correction.clone();
        match &self.identifier {
            Some(id) => {
                let gammas = id.update(&mut self.correction, &error, omega0, self.step_scale);
                status.step_size = gammas.iter().flatten().cloned().fold(0.0, f64::max);
                if let Some(tr) = &mut self.trust {
                    tr.limit(&before, &mut self.correction, &measured_error, |axis, k| {
                        id.response(axis, k as f64 * omega0)
                    });
                }
            }
            None => update(&mut self.correction, &error, gamma, omega0, &self.axes),
        }
        let mut clipped = self.clip(&before, lambda);
        self.updates_at_level += 1;
        if self.updates_at_level >= level.updates && !last_level {
            let next = self.schedule.levels[self.level + 1].lambda;
            self.correction = match (&self.identifier, &self.reference, &self.last_measured) {
                (Some(id), Some(r), Some((e1, p1, l1))) if *l1 == lambda => id
                    .transfer_with_reference(
                        &self.correction,
                        p1,
                        e1,
                        r,
                        lambda,
                        next,
                        self.nominal_period,
                    ),
                _ => self.transfer(&self.correction, lambda, next),
            };
            // Errors at the new speed are not comparable with the old ones: the
            // best correction so far, moved by (29), is the rollback target, and
            // only the absolute bound applies until the first measurement there.
            self.anchor = self
                .best_in_window()
                .map(|(c, _)| self.transfer(&c, lambda, next));
            self.level_history.clear();
            // (30)'s index restarts at the new λ, and so does the step.
            self.step_scale = 1.0;
            if let Some(tr) = &mut self.trust {
                tr.reset();
            }
            self.level += 1;
            self.updates_at_level = 0;
            clipped |= self.clip(&self.transfer(&before, lambda, next), next);
            status.insert(Event::SpeedChanged);
        }
        if clipped {
            self.clipped_total += 1;
            status.clipped_total = self.clipped_total;
            status.insert(Event::Clipped);
        }
        self.iteration += 1;
        self.periods_flown = 0;
        status.insert(Event::Updated);
        let correction = self.correction_sample(b.ended_period + 1, b);
        Verdict {
            status,
            correction: Some(correction),
            identification: Vec::new(),
        }
    }

    /// The best (smallest largest-norm) correction among the last
    /// `guard_window` measured at the current λ.
    fn best_in_window(&self) -> Option<(Spectrum, f64)> {
        let window = self
            .safety
            .as_ref()
            .map_or(0, |(s, _)| s.guard_window as usize);
        let from = if window == 0 {
            0
        } else {
            self.level_history.len().saturating_sub(window)
        };
        self.level_history[from..]
            .iter()
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .cloned()
    }

    /// The divergence guard: if the iteration just measured (largest norm
    /// `metric`, peak error `peak`) diverges, the correction to roll back to.
    /// Growth is judged against the best iteration at the current λ over the
    /// window, so slow steady growth (any factor per iteration) trips it once
    /// the compound growth passes `guard_growth_factor`.
    fn divergence(&self, metric: f64, peak: f64) -> Option<Spectrum> {
        let (safety, _) = self.safety.as_ref().filter(|(s, _)| s.guard)?;
        match self.best_in_window() {
            Some((good, best)) => {
                let grew =
                    metric > safety.guard_floor_m && metric > safety.guard_growth_factor * best;
                (grew || peak > safety.guard_peak_error_m).then_some(good)
            }
            None => self
                .anchor
                .clone()
                .filter(|_| peak > safety.guard_peak_error_m),
        }
    }

    /// Scales the change from `before` to the current correction back until the
    /// bounds hold (bisection on the step). Returns true if it had to.
    fn clip(&mut self, before: &Spectrum, lambda: f64) -> bool {
        let Some((safety, maneuver)) = &self.safety else {
            return false;
        };
        if safety.admits(&self.correction, maneuver, lambda) {
            return false;
        }
        let after = self.correction.clone();
        let blend = |s: f64| {
            let mut out = before.clone();
            for (o, a) in out.coefficients.iter_mut().zip(&after.coefficients) {
                for axis in 0..3 {
                    o[axis] += (a[axis] - o[axis]) * s;
                }
            }
            out
        };
        let (mut lo, mut hi) = (0.0, 1.0);
        for _ in 0..20 {
            let mid = 0.5 * (lo + hi);
            if safety.admits(&blend(mid), maneuver, lambda) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        self.correction = blend(lo);
        true
    }

    fn correction_sample(&self, apply_from: u64, b: &PeriodBoundary) -> Correction {
        let mut c = correction_sample(
            &self.correction,
            self.iteration,
            apply_from,
            self.lambda(),
            self.nominal_period,
        );
        c.header = Header::new(self.iteration, b.header.tick, b.boundary_time_s, f64::NAN);
        c
    }

    /// Resumes after a restart from the correction the controller is flying
    /// (iteration `c.iteration` at speed `c.lambda`): keeps it, continues the
    /// iteration count and the schedule from there, and settles before measuring.
    /// Does nothing unless this learner is fresh and `c` is a learnt correction.
    /// Returns true if it resumed.
    pub fn resume(&mut self, c: &Correction) -> bool {
        if self.iteration != 0 || c.iteration == 0 || c.harmonics as usize != self.cfg.harmonics {
            return false;
        }
        self.correction = spectrum_of(c);
        self.iteration = c.iteration;
        let levels = &self.schedule.levels;
        self.level = (0..levels.len())
            .min_by(|&a, &b| {
                (levels[a].lambda - c.lambda)
                    .abs()
                    .total_cmp(&(levels[b].lambda - c.lambda).abs())
            })
            .unwrap_or(0);
        let before: u64 = levels[..self.level].iter().map(|l| l.updates as u64).sum();
        self.updates_at_level =
            (c.iteration.saturating_sub(before) as u32).min(levels[self.level].updates);
        self.periods_flown = 0;
        self.measured.clear();
        true
    }

    /// Starts from a learnt correction (already at the schedule's first λ); it
    /// counts as iteration 0.
    pub fn start_from(&mut self, c: &Correction) {
        self.correction = spectrum_of(c);
    }

    /// Starts the identified model from the state saved with a correction
    /// (the corrections file's `[[model]]` and `[[estimate]]`; it must be
    /// valid, [`IdentificationState::validate`]). Nothing happens for the
    /// nominal model.
    pub fn start_model(&mut self, state: &IdentificationState) {
        if let Some(id) = &mut self.identifier {
            id.start_from(state);
        }
    }
}

/// A correction sample carrying `spectrum` for periods at speed `lambda`.
pub fn correction_sample(
    spectrum: &Spectrum,
    iteration: u64,
    apply_from: u64,
    lambda: f64,
    nominal_period: f64,
) -> Correction {
    let mut c = Correction {
        iteration,
        apply_from_period: apply_from,
        lambda,
        period_s: nominal_period / lambda,
        harmonics: spectrum.harmonics() as u32,
        ..Correction::default()
    };
    for (k, p) in spectrum
        .coefficients
        .iter()
        .enumerate()
        .take(MAX_HARMONICS + 1)
    {
        for axis in 0..3 {
            c.coefficients_re[k][axis] = p[axis].re;
            c.coefficients_im[k][axis] = p[axis].im;
        }
    }
    c
}

/// The spectrum carried by a correction sample.
pub fn spectrum_of(c: &Correction) -> Spectrum {
    let n = (c.harmonics as usize).min(MAX_HARMONICS);
    let mut s = Spectrum::zeros(n);
    for k in 0..=n {
        for axis in 0..3 {
            s.coefficients[k][axis] =
                Complex::new(c.coefficients_re[k][axis], c.coefficients_im[k][axis]);
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    const XY: AxisDynamics = AxisDynamics {
        tau: 0.35,
        zeta: 0.7,
    };

    #[test]
    fn eq18_by_hand() {
        // ω = 1/τ: G = 1/(2jζ) = −j/(2·0.7).
        let g = transfer_function(XY, 1.0 / 0.35);
        assert!((g - Complex::new(0.0, -1.0 / 1.4)).norm() < 1e-12);
        assert_eq!(transfer_function(XY, 0.0), Complex::new(1.0, 0.0));
    }

    #[test]
    fn eq30_step_sizes() {
        let s = StepSize::Paper;
        let g: Vec<f64> = (1..=6).map(|i| s.gamma(i)).collect();
        assert_eq!(g, vec![1.0, 1.0, 1.0, 0.75, 0.6, 0.5]);
        assert_eq!(StepSize::Constant(0.3).gamma(9), 0.3);
    }

    #[test]
    fn eq19_cancels_the_error_of_the_nominal_loop_in_one_step() {
        // With γ = 1 the new correction's response through G is exactly −E.
        let axes = [
            XY,
            XY,
            AxisDynamics {
                tau: 0.3,
                zeta: 0.8,
            },
        ];
        let mut e = Spectrum::zeros(3);
        e.coefficients[2][0] = Complex::new(0.1, -0.2);
        e.coefficients[1][2] = Complex::new(-0.05, 0.3);
        let mut p = Spectrum::zeros(3);
        let w = 1.7;
        update(&mut p, &e, 1.0, w, &axes);
        for k in 0..=3 {
            for a in 0..3 {
                let response = transfer_function(axes[a], k as f64 * w) * p.coefficients[k][a];
                assert!((response + e.coefficients[k][a]).norm() < 1e-12);
            }
        }
    }

    #[test]
    fn eq29_preserves_the_response_of_the_correction() {
        // G(kλ2Ω0)·P̄2 = G(kλ1Ω0)·P̄1: the correction's effect on the error is kept.
        let axes = [XY; 3];
        let mut p1 = Spectrum::zeros(4);
        p1.coefficients[3][1] = Complex::new(0.2, 0.1);
        let p2 = transfer_speed(&p1, 0.7, 0.75, 3.3, &axes);
        let w0 = 2.0 * PI / 3.3;
        let lhs = transfer_function(XY, 3.0 * 0.75 * w0) * p2.coefficients[3][1];
        let rhs = transfer_function(XY, 3.0 * 0.7 * w0) * p1.coefficients[3][1];
        assert!((lhs - rhs).norm() < 1e-12);
        // And by hand for k = 1: G^{-1}(ω2) G(ω1).
        let w1 = 0.7 * w0;
        let w2 = 0.75 * w0;
        let f = Complex::new(1.0 - 0.1225 * w2 * w2, 0.49 * w2)
            / Complex::new(1.0 - 0.1225 * w1 * w1, 0.49 * w1);
        let mut q = Spectrum::zeros(1);
        q.coefficients[1][0] = Complex::new(1.0, 0.0);
        assert!((transfer_speed(&q, 0.7, 0.75, 3.3, &axes).coefficients[1][0] - f).norm() < 1e-12);
    }

    /// Flies `learner` against a synthetic vehicle whose error in period p is
    /// `amplitude(λ, iteration) · sin(Ω0 t)` along x, whatever the correction;
    /// returns the statuses of the measured periods.
    fn fly(
        learner: &mut Learner,
        period: f64,
        measured: usize,
        amplitude: impl Fn(f64, u64) -> f64,
    ) -> Vec<LearnerStatus> {
        fly_flagged(learner, period, measured, amplitude, 0)
    }

    /// [`fly`] with the error along x and z and every sample carrying `flags`.
    fn fly_flagged(
        learner: &mut Learner,
        period: f64,
        measured: usize,
        amplitude: impl Fn(f64, u64) -> f64,
        flags: u32,
    ) -> Vec<LearnerStatus> {
        let rate = 50.0;
        let (mut out, mut start) = (Vec::new(), 0.0);
        for p in 0..10 * measured as u64 {
            let lambda = learner.lambda();
            let t_p = period / lambda;
            let a = amplitude(lambda, learner.iteration);
            let ticks = (t_p * rate).floor() as u32;
            for n in 0..ticks {
                let t = n as f64 / rate;
                learner.on_sample(&SetpointSample {
                    period_index: p,
                    correction_iteration: learner.iteration,
                    period_start_s: start,
                    time_in_period_s: t,
                    lambda,
                    measured_position: [
                        a * (2.0 * PI * t / t_p).sin(),
                        0.0,
                        if flags == 0 {
                            0.0
                        } else {
                            a * (2.0 * PI * t / t_p).cos()
                        },
                    ],
                    measured_valid: 1,
                    reserved: flags,
                    phase: crate::mission::Phase::Learning.code(),
                    ..SetpointSample::default()
                });
            }
            start += t_p;
            let v = learner.on_period_end(&PeriodBoundary {
                ended_period: p,
                boundary_time_s: start,
                ..PeriodBoundary::default()
            });
            if v.status.has(Event::Measured) {
                out.push(v.status);
                if out.len() == measured {
                    break;
                }
            }
        }
        out
    }

    fn guarded(levels: &[(f64, u32)], step: f64) -> (Learner, f64) {
        let eight = Maneuver::design(&Default::default()).expect("default design");
        let period = eight.period();
        let cfg = LearningConfig {
            harmonics: 3,
            step_size: StepSize::Constant(step),
            ..LearningConfig::default()
        };
        let schedule = Schedule {
            levels: levels
                .iter()
                .map(|&(lambda, updates)| Level { lambda, updates })
                .collect(),
            initial_settle_periods: 1,
        };
        let safety = SafetyConfig {
            guard: true,
            guard_peak_error_m: 100.0,
            max_correction_m: 100.0,
            ..SafetyConfig::default()
        };
        let learner = Learner::new(cfg, schedule, period, [XY; 3], 50.0).with_safety(safety, eight);
        (learner, period)
    }

    fn rolled_back(s: &LearnerStatus) -> bool {
        s.has(Event::RolledBack)
    }

    #[test]
    fn guard_catches_slow_growth_of_one_and_a_half_per_iteration() {
        // The ratcheting guard compared each iteration with the one before it, so
        // 1.5× (< 2×) per iteration never tripped it. Against the best in the
        // window, 1.5² = 2.25 > 2 trips it at the second growth.
        let (mut learner, period) = guarded(&[(1.0, 10)], 0.5);
        let statuses = fly(&mut learner, period, 6, |_, i| 0.1 * 1.5f64.powi(i as i32));
        let first = statuses.iter().position(rolled_back);
        assert!(
            first.is_some_and(|i| i <= 3),
            "first rollback at measured iteration {first:?}"
        );
        assert!(statuses[first.unwrap()].rolled_back_total >= 1);
        // Shrinking errors never trip it (the test can fail).
        let (mut learner, period) = guarded(&[(1.0, 10)], 0.5);
        let statuses = fly(&mut learner, period, 8, |_, i| 0.3 * 0.9f64.powi(i as i32));
        assert!(!statuses.iter().any(rolled_back));
    }

    #[test]
    fn guard_step_reduction_resets_at_the_next_speed() {
        // Level λ = 0.8: growth 1.5× per iteration until the first rollback, then
        // steady. Level λ = 1.0: steady. The rollback halves γ = 0.5 at λ = 0.8;
        // at λ = 1.0 the step is 0.5 again, as (30)'s reset requires.
        let (mut learner, period) = guarded(&[(0.8, 4), (1.0, 4)], 0.5);
        let statuses = fly(&mut learner, period, 8, |lambda, i| {
            if lambda < 0.9 && i <= 2 {
                0.1 * 1.5f64.powi(i as i32)
            } else {
                0.1
            }
        });
        let at = statuses.iter().position(rolled_back).expect("a rollback");
        assert!(statuses[at].lambda == 0.8);
        let after = &statuses[at + 1];
        assert_eq!(after.lambda, 0.8);
        assert!(
            (after.step_size - 0.25).abs() < 1e-12,
            "{}",
            after.step_size
        );
        let next = statuses
            .iter()
            .find(|s| s.lambda == 1.0)
            .expect("λ = 1 reached");
        assert!((next.step_size - 0.5).abs() < 1e-12, "{}", next.step_size);
        assert_eq!(statuses.iter().filter(|s| rolled_back(s)).count(), 1);
    }

    #[test]
    fn saturation_is_counted_per_axis_and_held_for_the_recovery() {
        let t = |i: usize| i as f64 * 0.1;
        let errors: Vec<_> = (0..10).map(|i| (t(i), Vec3::new(1.0, 0.0, 0.0))).collect();
        let mut flags = vec![0; 10];
        flags[2] = SetpointSample::SATURATED_THRUST | SetpointSample::SATURATED_RATE_Y;
        flags[3] = SetpointSample::SATURATED_TILT;
        let mut tally = SaturationTally::default();
        tally.add(&errors, &flags, 0.25);
        assert_eq!(tally.samples, [1, 1, 0, 1, 0]);
        // Saturated at 0.2 s and 0.3 s, held 0.25 s: samples 2..=5 (0.2–0.5 s) of 10.
        assert!((SaturationTally::share(tally.sum_sq_any, tally.sum_sq) - 0.4).abs() < 1e-12);
        // Thrust alone at 0.2 s: samples 2..=4.
        assert!((SaturationTally::share(tally.sum_sq_thrust, tally.sum_sq) - 0.3).abs() < 1e-12);
    }

    #[test]
    fn hold_z_withholds_only_the_z_update_under_thrust_saturation() {
        let run = |rule: SaturationRule| {
            let eight = Maneuver::design(&Default::default()).expect("default design");
            let period = eight.period();
            let cfg = LearningConfig {
                harmonics: 3,
                step_size: StepSize::Constant(0.5),
                saturation_rule: rule,
                ..LearningConfig::default()
            };
            let schedule = Schedule {
                levels: vec![Level {
                    lambda: 1.0,
                    updates: 3,
                }],
                initial_settle_periods: 1,
            };
            let mut learner = Learner::new(cfg, schedule, period, [XY; 3], 50.0);
            let statuses = fly_flagged(
                &mut learner,
                period,
                2,
                |_, _| 0.1,
                SetpointSample::SATURATED_THRUST,
            );
            (learner.correction().clone(), statuses)
        };
        let (paper, s) = run(SaturationRule::None);
        assert!(s.iter().all(|s| s.has(Event::Saturated)));
        assert!(s
            .iter()
            .all(|s| s.saturated_thrust > 0 && s.z_update_held == 0));
        let (held, s) = run(SaturationRule::HoldZ);
        assert!(s.iter().all(|s| s.z_update_held == 1));
        let z = |c: &Spectrum| c.coefficients[1][2].norm();
        let x = |c: &Spectrum| c.coefficients[1][0].norm();
        assert!(
            z(&paper) > 0.01 && z(&held) == 0.0,
            "{} {}",
            z(&paper),
            z(&held)
        );
        assert!(x(&held) > 0.01 && (x(&held) - x(&paper)).abs() < 1e-12);
    }

    #[test]
    fn step_size_parses_paper_or_number() {
        #[derive(Deserialize)]
        struct W {
            s: StepSize,
        }
        assert_eq!(
            toml::from_str::<W>("s = \"paper\"").unwrap().s,
            StepSize::Paper
        );
        assert_eq!(
            toml::from_str::<W>("s = 0.5").unwrap().s,
            StepSize::Constant(0.5)
        );
        assert!(toml::from_str::<W>("s = \"fast\"").is_err());
    }
}
