//! The corrections file: a learnt correction p̄ saved so a later run can start
//! from it (`--corrections FILE`).
//!
//! TOML, versioned by `format` and `version`:
//!
//! ```toml
//! format = "quad-ilc corrections"
//! version = 1                # 2 with [[estimate]] tables (below)
//! generator = "quad-ilc 0.1.0"
//! iteration = 22             # learning iteration that produced it
//! lambda = 0.7               # speed factor λ it was learnt at
//! period_s = 4.694…          # T/λ, s
//! nominal_period_s = 3.286…  # T, s
//! harmonics = 10             # Fourier order N
//!
//! maneuver_id = "6c1d…"      # identity of the maneuver (ManeuverParams::identity)
//!
//! [maneuver]                 # the [maneuver] section it was learnt on
//! kind = "figure-eight"
//! length_m = 4.0
//! …
//!
//! [[coefficients]]           # P̄(kΩ0), k = 0..=N, per axis x, y, z, m
//! k = 0
//! re = [0.0, 0.0, 0.0]
//! im = [0.0, 0.0, 0.0]
//!
//! # learning.model = "identified" only: the identification state
//! [[model]]                  # the fitted closed loop, x, y, z
//! tau_s = 0.31
//! zeta = 0.82
//! delay_s = 0.047
//! ci = [0.02, 0.05, 0.01]    # ±2σ of tau_s, zeta, delay_s
//! points = 41
//!
//! [[estimate]]               # Ĝ(ω) per axis and frequency, by axis then ω
//! axis = 0                   # 0 x, 1 y, 2 z
//! omega_radps = 1.34
//! re = 0.97
//! im = -0.21
//! precision = 180.2          # 1/E|G − Ĝ|²
//! prior_precision = 11.6
//! observations = 5
//! ```
//!
//! A file is refused, with a one-line reason naming both maneuvers, when it
//! was made for another maneuver (another kind, other keys, other samples of a
//! file maneuver, or another period) or another harmonic count; a correction
//! learnt at another λ is moved to the run's first λ by eq. (29)
//! ([`crate::experiment::prepare_start`]).
//!
//! Only the format lives here (text in, text out); reading and writing the
//! file is the services' job (`quad_ilc_kit::corrections`).

use crate::config::Config;
use crate::experiment::{check_corrections, prepare_start};
use crate::identification::{Estimate, IdentificationState};
use crate::maneuver::{Maneuver, ManeuverParams};
use crate::math::Complex;
use crate::msg::{Correction, MAX_HARMONICS};
use crate::validate::ConfigError;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Value of the `format` key.
pub const FORMAT: &str = "quad-ilc corrections";
/// The newest version this build reads (it reads versions 1 to this).
pub const VERSION: u32 = 2;
/// The version of a file with `[[estimate]]` tables (the estimates of the
/// identified learner); every other file is written as version 1, which
/// builds that know only version 1 read as well.
pub const VERSION_ESTIMATES: u32 = 2;
/// File name of the corrections file in a run's folder.
pub const FILE: &str = "corrections.toml";

/// Why a corrections file cannot be used.
#[derive(Debug, Error)]
pub enum CorrectionsError {
    /// The file cannot be read or written (reported by the caller that does the I/O).
    #[error("{path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        message: String,
    },
    /// The file is not a corrections file of this version.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// The correction was made for another experiment.
    #[error("{path}: {message}")]
    Mismatch {
        /// The file.
        path: String,
        /// What differs.
        message: String,
    },
}

impl CorrectionsError {
    /// As a configuration error, so the services exit with code 2.
    pub fn into_config_error(self) -> ConfigError {
        ConfigError::Invalid {
            key: "--corrections".into(),
            reason: self.to_string(),
        }
    }
}

/// One coefficient P̄(kΩ0).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Coefficient {
    /// Harmonic k.
    pub k: u32,
    /// Real parts per axis, m.
    pub re: [f64; 3],
    /// Imaginary parts per axis, m.
    pub im: [f64; 3],
}

/// The contents of a corrections file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CorrectionsFile {
    /// Always [`FORMAT`].
    pub format: String,
    /// 1, or [`VERSION_ESTIMATES`] with `[[estimate]]` tables.
    pub version: u32,
    /// What wrote it.
    #[serde(default)]
    pub generator: String,
    /// Learning iteration that produced the correction (0: the start of the run).
    pub iteration: u64,
    /// Speed factor λ it applies at.
    pub lambda: f64,
    /// Period T/λ at that speed, s.
    pub period_s: f64,
    /// Nominal period T of the maneuver, s.
    pub nominal_period_s: f64,
    /// Fourier order N.
    pub harmonics: u32,
    /// Identity of the maneuver it was learnt on ([`ManeuverParams::identity`];
    /// files of version 1 before it existed: computed from `maneuver`).
    #[serde(default)]
    pub maneuver_id: String,
    /// The maneuver it was learnt on.
    pub maneuver: ManeuverParams,
    /// P̄(kΩ0) for k = 0..=N.
    pub coefficients: Vec<Coefficient>,
    /// `learning.model = "identified"`: the closed loop fitted by the run that
    /// learnt the correction, x, y, z (`[[model]]` tables). A run of the
    /// identified learner started from the file starts from this fit instead
    /// of the nominal model. Absent for the nominal learner.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<Vec<crate::learning::FittedAxis>>,
    /// `learning.model = "identified"`: the estimates Ĝ(ω) of that run
    /// (`[[estimate]]` tables, by axis, then frequency). A run started from
    /// the file resumes them, with their precision and observations. Empty
    /// for the nominal learner (and in files that saved only the fit).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub estimate: Vec<SavedEstimate>,
}

/// One estimate Ĝ(ω) of the identification state (`[[estimate]]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SavedEstimate {
    /// Axis: 0 x, 1 y, 2 z.
    pub axis: u32,
    /// Frequency ω, rad/s.
    pub omega_radps: f64,
    /// Real part of Ĝ(ω).
    pub re: f64,
    /// Imaginary part of Ĝ(ω).
    pub im: f64,
    /// Precision 1/E|G − Ĝ|².
    pub precision: f64,
    /// The prior's precision (the floor of `precision`).
    pub prior_precision: f64,
    /// Observations the estimate took.
    pub observations: u32,
}

impl CorrectionsFile {
    /// The file for correction `c`, learnt on `maneuver`.
    pub fn new(c: &Correction, maneuver: &Maneuver) -> Self {
        let n = (c.harmonics as usize).min(MAX_HARMONICS);
        Self {
            format: FORMAT.into(),
            version: 1,
            generator: format!("quad-ilc {}", env!("CARGO_PKG_VERSION")),
            iteration: c.iteration,
            lambda: c.lambda,
            period_s: c.period_s,
            nominal_period_s: maneuver.period(),
            harmonics: c.harmonics,
            maneuver_id: maneuver.identity().to_string(),
            maneuver: maneuver.params().clone(),
            coefficients: (0..=n)
                .map(|k| Coefficient {
                    k: k as u32,
                    re: c.coefficients_re[k],
                    im: c.coefficients_im[k],
                })
                .collect(),
            model: None,
            estimate: Vec::new(),
        }
    }

    /// The same file with the identification state `state` (the fitted
    /// closed loop and the estimates).
    pub fn with_identification(mut self, state: Option<&IdentificationState>) -> Self {
        self.model = state.map(|s| s.models.to_vec());
        self.estimate = state.map_or_else(Vec::new, |s| {
            (0..3)
                .flat_map(|axis| {
                    s.estimates[axis].iter().map(move |e| SavedEstimate {
                        axis: axis as u32,
                        omega_radps: e.omega,
                        re: e.g.re,
                        im: e.g.im,
                        precision: e.precision,
                        prior_precision: e.prior_precision,
                        observations: e.observations,
                    })
                })
                .collect()
        });
        self.version = if self.estimate.is_empty() {
            1
        } else {
            VERSION_ESTIMATES
        };
        self
    }

    /// The identification state it carries, if any (a file with `[[model]]`
    /// and no `[[estimate]]` gives the fit without estimates).
    pub fn identification(&self) -> Option<IdentificationState> {
        let m = self.model.as_ref()?;
        let mut state = IdentificationState::of_models([m[0], m[1], m[2]]);
        for e in &self.estimate {
            state.estimates[e.axis as usize].push(Estimate {
                omega: e.omega_radps,
                g: Complex::new(e.re, e.im),
                precision: e.precision,
                prior_precision: e.prior_precision,
                observations: e.observations,
            });
        }
        Some(state)
    }

    /// The correction sample it holds.
    pub fn correction(&self) -> Correction {
        let mut c = Correction {
            iteration: self.iteration,
            lambda: self.lambda,
            period_s: self.period_s,
            harmonics: self.harmonics,
            ..Correction::default()
        };
        for p in &self.coefficients {
            let k = p.k as usize;
            c.coefficients_re[k] = p.re;
            c.coefficients_im[k] = p.im;
        }
        c
    }

    /// The TOML text.
    pub fn to_toml(&self) -> String {
        let body = toml::to_string(self).expect("a corrections file always serialises");
        format!("# Learnt set-point correction of quad-ilc: Fourier coefficients of p̄, m.\n# Start a run from it with `--corrections FILE`.\n{body}")
    }

    /// Parses TOML text; `origin` (the file name) names the source in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, CorrectionsError> {
        let format_error = |message: String| CorrectionsError::Format {
            path: origin.to_string(),
            message,
        };
        // The format and version first, so a future version is named as such.
        #[derive(Deserialize)]
        struct Probe {
            format: Option<String>,
            version: Option<u32>,
        }
        let probe: Probe = toml::from_str(text).map_err(|e| {
            format_error(format!(
                "not a corrections file: {}",
                e.message().lines().next().unwrap_or("invalid TOML")
            ))
        })?;
        if probe.format.as_deref() != Some(FORMAT) {
            return Err(format_error(format!(
                "not a corrections file (expected format = \"{FORMAT}\")"
            )));
        }
        if !probe.version.is_some_and(|v| (1..=VERSION).contains(&v)) {
            return Err(format_error(format!(
                "corrections file version {} is not supported (this build reads versions 1 to {VERSION})",
                probe
                    .version
                    .map_or("(missing)".to_string(), |v| v.to_string())
            )));
        }
        let file: CorrectionsFile = toml::from_str(text).map_err(|e| {
            format_error(e.message().lines().next().unwrap_or("invalid").to_string())
        })?;
        let n = file.harmonics as usize;
        if n > MAX_HARMONICS
            || file.coefficients.len() != n + 1
            || file
                .coefficients
                .iter()
                .enumerate()
                .any(|(k, p)| p.k as usize != k)
        {
            return Err(format_error(format!(
                "expected coefficients k = 0..={n}, one each, in order"
            )));
        }
        let finite = file
            .coefficients
            .iter()
            .all(|p| p.re.iter().chain(&p.im).all(|v| v.is_finite()));
        if !(finite && file.lambda.is_finite() && file.lambda > 0.0) {
            return Err(format_error("non-finite coefficient or λ".into()));
        }
        if let Some(model) = &file.model {
            if model.len() != 3 || !model.iter().all(|m| m.is_sane()) {
                return Err(format_error(
                    "expected three [[model]] tables (x, y, z) with positive finite tau_s and zeta and a delay_s ≥ 0".into(),
                ));
            }
        }
        if !file.estimate.is_empty() {
            if file.version < VERSION_ESTIMATES {
                return Err(format_error(format!(
                    "[[estimate]] tables need version = {VERSION_ESTIMATES}"
                )));
            }
            if file.model.is_none() {
                return Err(format_error(
                    "[[estimate]] tables without the three [[model]] tables".into(),
                ));
            }
            if file.estimate.iter().any(|e| e.axis > 2)
                || file.estimate.windows(2).any(|w| w[1].axis < w[0].axis)
            {
                return Err(format_error(
                    "[[estimate]] axis must be 0, 1 or 2, in order".into(),
                ));
            }
            if let Some(Err(reason)) = file.identification().map(|s| s.validate()) {
                return Err(format_error(format!("[[estimate]]: {reason}")));
            }
        }
        Ok(file)
    }

    /// Refuses a file made for another maneuver or harmonic count than `cfg`'s.
    pub fn check(
        &self,
        cfg: &Config,
        maneuver: &Maneuver,
        origin: &str,
    ) -> Result<(), CorrectionsError> {
        let mismatch = |message: String| CorrectionsError::Mismatch {
            path: origin.to_string(),
            message,
        };
        let theirs = if self.maneuver_id.is_empty() {
            self.maneuver.identity()
        } else {
            self.maneuver_id.clone()
        };
        if theirs != maneuver.identity() {
            return Err(mismatch(format!(
                "made for another maneuver: the file's is {} [{theirs}], this experiment flies {} [{}]",
                self.maneuver.describe(),
                maneuver.params().describe(),
                maneuver.identity()
            )));
        }
        check_corrections(cfg, maneuver, &self.correction()).map_err(|e| {
            let text = e.to_string();
            mismatch(
                text.strip_prefix("corrections: ")
                    .unwrap_or(&text)
                    .to_string(),
            )
        })
    }

    /// Checks the file against `cfg` and returns the correction moved to the
    /// schedule's first λ (what `ControllerStage::start_from` and
    /// `Learner::start_from` take).
    pub fn start_for(
        &self,
        cfg: &Config,
        maneuver: &Maneuver,
        origin: &str,
    ) -> Result<Correction, CorrectionsError> {
        self.check(cfg, maneuver, origin)?;
        prepare_start(cfg, maneuver, &self.correction()).map_err(|e| CorrectionsError::Mismatch {
            path: origin.to_string(),
            message: e.to_string(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learning::correction_sample;

    fn sample(cfg: &Config, maneuver: &Maneuver) -> Correction {
        let mut s = crate::fourier::Spectrum::zeros(cfg.learning.harmonics);
        s.coefficients[1][0] = crate::math::Complex::new(0.1 / 3.0, -0.25);
        s.coefficients[3][2] = crate::math::Complex::new(1e-9 / 7.0, 0.0);
        correction_sample(&s, 7, 15, 0.7, maneuver.period())
    }

    #[test]
    fn a_saved_file_reads_back_exactly_and_fits_its_experiment() {
        let cfg = Config::default();
        let maneuver = Maneuver::design(&cfg.maneuver).unwrap();
        let c = sample(&cfg, &maneuver);
        let file = CorrectionsFile::new(&c, &maneuver);
        let path = "c.toml";
        let back = CorrectionsFile::parse(&file.to_toml(), path).unwrap();
        assert_eq!(back, file);
        let got = back.correction();
        assert_eq!(got.coefficients_re, c.coefficients_re);
        assert_eq!(got.coefficients_im, c.coefficients_im);
        assert_eq!(got.lambda, 0.7);
        back.start_for(&cfg, &maneuver, path).unwrap();
    }

    #[test]
    fn a_fitted_model_reads_back_exactly_and_a_broken_one_is_refused() {
        let cfg = Config::default();
        let maneuver = Maneuver::design(&cfg.maneuver).unwrap();
        let axis = |d: f64| crate::learning::FittedAxis {
            tau_s: 0.31 + d,
            zeta: 0.8,
            delay_s: 0.048 / 3.0,
            ci: [0.02, 0.05, 0.017],
            points: 11,
        };
        let model = [axis(0.0), axis(0.01), axis(0.02)];
        let state = IdentificationState::of_models(model);
        let file = CorrectionsFile::new(&sample(&cfg, &maneuver), &maneuver)
            .with_identification(Some(&state));
        let text = file.to_toml();
        assert!(!text.contains("[[estimate]]") && text.contains("\nversion = 1\n"));
        let back = CorrectionsFile::parse(&text, "c.toml").unwrap();
        assert_eq!(back.identification(), Some(state));
        // Two tables, or a negative delay: refused in one line.
        let first = text.find("[[model]]").unwrap();
        let (_, rest) = text[first..].split_once("\n[[model]]").unwrap();
        let two = format!("{}[[model]]{rest}", &text[..first]);
        let e = CorrectionsFile::parse(&two, "c.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("three [[model]] tables") && !e.contains('\n'),
            "{e}"
        );
        let negative = text.replacen("delay_s = 0.016", "delay_s = -0.016", 1);
        assert_ne!(negative, text);
        assert!(CorrectionsFile::parse(&negative, "c.toml").is_err());
        // Without a model the file has none.
        let plain = CorrectionsFile::new(&sample(&cfg, &maneuver), &maneuver);
        assert!(!plain.to_toml().contains("[[model]]"));
        assert_eq!(plain.identification(), None);
    }

    #[test]
    fn the_estimates_read_back_exactly_and_broken_ones_are_refused() {
        let cfg = Config::default();
        let maneuver = Maneuver::design(&cfg.maneuver).unwrap();
        let nominal = crate::learning::FittedAxis::nominal(cfg.controller.axes()[0]);
        let mut state = IdentificationState::of_models([nominal; 3]);
        for (axis, list) in state.estimates.iter_mut().enumerate() {
            for i in 0..(5 + axis) {
                list.push(Estimate {
                    omega: 1.913 / 3.0 * i as f64,
                    g: Complex::new(1.0 / (1.0 + i as f64 / 7.0), -0.1 * i as f64 / 3.0),
                    precision: 100.0 / 3.0 + i as f64,
                    prior_precision: 100.0 / 3.0,
                    observations: i as u32,
                });
            }
        }
        let file = CorrectionsFile::new(&sample(&cfg, &maneuver), &maneuver)
            .with_identification(Some(&state));
        let text = file.to_toml();
        assert_eq!(text.matches("[[estimate]]").count(), 5 + 6 + 7);
        // Version 2: a build that reads only version 1 names the version.
        assert!(text.contains("\nversion = 2\n"), "{text}");
        let old = text.replacen("\nversion = 2\n", "\nversion = 1\n", 1);
        let e = CorrectionsFile::parse(&old, "c.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("need version = 2"), "{e}");
        let back = CorrectionsFile::parse(&text, "c.toml").unwrap();
        assert_eq!(back, file);
        assert_eq!(back.identification(), Some(state));
        // A precision below the prior's: refused in one line, naming the estimate.
        let broken = text.replacen("precision = 33.333333333333336", "precision = 3.0", 1);
        assert_ne!(broken, text);
        let e = CorrectionsFile::parse(&broken, "c.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("estimate of x") && !e.contains('\n'), "{e}");
        // Estimates without the model they belong to.
        let start = text.find("[[model]]").unwrap();
        let end = text.find("[[estimate]]").unwrap();
        let orphan = format!("{}{}", &text[..start], &text[end..]);
        let e = CorrectionsFile::parse(&orphan, "c.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("without the three [[model]]"), "{e}");
    }

    #[test]
    fn another_harmonic_count_or_maneuver_is_refused_in_one_line() {
        let cfg = Config::default();
        let maneuver = Maneuver::design(&cfg.maneuver).unwrap();
        let file = CorrectionsFile::new(&sample(&cfg, &maneuver), &maneuver);
        let path = "run/corrections.toml";

        let mut other = cfg.clone();
        other.learning.harmonics = 5;
        let e = file.check(&other, &maneuver, path).unwrap_err().to_string();
        assert!(
            e.starts_with("run/corrections.toml: made with 10 harmonics"),
            "{e}"
        );
        assert!(!e.contains('\n'));

        let mut longer = cfg.clone();
        if let crate::maneuver::Shape::FigureEight(e) = &mut longer.maneuver.shape {
            e.length_m = 5.0;
        }
        let m2 = Maneuver::design(&longer.maneuver).unwrap();
        let e = file.check(&longer, &m2, path).unwrap_err().to_string();
        assert!(e.contains("made for another maneuver"), "{e}");
        assert!(
            e.contains("length_m = 4.0") && e.contains("length_m = 5.0"),
            "{e}"
        );

        // Another kind altogether: both are named.
        let mut circle = cfg.clone();
        circle.maneuver = ManeuverParams::default_of(crate::maneuver::ManeuverKind::Circle);
        let m3 = Maneuver::design(&circle.maneuver).unwrap();
        let e = file.check(&circle, &m3, path).unwrap_err().to_string();
        assert!(
            e.contains("the file's is figure-eight (")
                && e.contains("this experiment flies circle ("),
            "{e}"
        );
        assert!(!e.contains('\n'));
    }

    #[test]
    fn a_future_version_is_named() {
        let text = "format = \"quad-ilc corrections\"\nversion = 3\n";
        let e = CorrectionsFile::parse(text, "x").unwrap_err().to_string();
        assert!(e.contains("version 3 is not supported"), "{e}");
        let e = CorrectionsFile::parse("a = 1\n", "x")
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a corrections file"), "{e}");
    }
}
