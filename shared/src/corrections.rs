//! The corrections file: a learnt correction p̄ saved so a later run can start
//! from it (`--corrections FILE`).
//!
//! TOML, versioned by `format` and `version`:
//!
//! ```toml
//! format = "quad-ilc corrections"
//! version = 1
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
use crate::maneuver::{Maneuver, ManeuverParams};
use crate::msg::{Correction, MAX_HARMONICS};
use crate::validate::ConfigError;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Value of the `format` key.
pub const FORMAT: &str = "quad-ilc corrections";
/// The version this build writes and reads.
pub const VERSION: u32 = 1;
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
    /// Always [`VERSION`].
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
}

impl CorrectionsFile {
    /// The file for correction `c`, learnt on `maneuver`.
    pub fn new(c: &Correction, maneuver: &Maneuver) -> Self {
        let n = (c.harmonics as usize).min(MAX_HARMONICS);
        Self {
            format: FORMAT.into(),
            version: VERSION,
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
        }
    }

    /// The same file with the fitted closed loop `model` (x, y, z).
    pub fn with_model(mut self, model: Option<[crate::learning::FittedAxis; 3]>) -> Self {
        self.model = model.map(|m| m.to_vec());
        self
    }

    /// The fitted closed loop it carries, if any.
    pub fn fitted_model(&self) -> Option<[crate::learning::FittedAxis; 3]> {
        let m = self.model.as_ref()?;
        Some([m[0], m[1], m[2]])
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
        if probe.version != Some(VERSION) {
            return Err(format_error(format!(
                "corrections file version {} is not supported (this build reads version {VERSION})",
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
            let sane = |f: &crate::learning::FittedAxis| {
                f.tau_s.is_finite()
                    && f.tau_s > 0.0
                    && f.zeta.is_finite()
                    && f.zeta > 0.0
                    && f.delay_s.is_finite()
                    && f.delay_s >= 0.0
                    && f.ci.iter().all(|c| !c.is_nan() && *c >= 0.0)
            };
            if model.len() != 3 || !model.iter().all(sane) {
                return Err(format_error(
                    "expected three [[model]] tables (x, y, z) with positive finite tau_s and zeta and a delay_s ≥ 0".into(),
                ));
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
        let file =
            CorrectionsFile::new(&sample(&cfg, &maneuver), &maneuver).with_model(Some(model));
        let text = file.to_toml();
        let back = CorrectionsFile::parse(&text, "c.toml").unwrap();
        assert_eq!(back.fitted_model(), Some(model));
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
        assert_eq!(plain.fitted_model(), None);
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
        let text = "format = \"quad-ilc corrections\"\nversion = 2\n";
        let e = CorrectionsFile::parse(text, "x").unwrap_err().to_string();
        assert!(e.contains("version 2 is not supported"), "{e}");
        let e = CorrectionsFile::parse("a = 1\n", "x")
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a corrections file"), "{e}");
    }
}
