//! Configuration errors and range checks, shared by every module's config.
//!
//! Kept apart from [`crate::config`] (which aggregates every module's
//! configuration) so that the modules can validate their own sections without
//! importing the aggregate: no import cycle.

use thiserror::Error;

/// A configuration problem, with the key it concerns.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ConfigError {
    /// The file is not valid TOML or does not match the schema (unknown key, wrong type).
    #[error("{origin}: {message}")]
    Parse {
        /// File name (or "config").
        origin: String,
        /// One-line description including the line and the key.
        message: String,
    },
    /// A value lies outside its accepted range.
    #[error("{key} = {value} is out of range (accepted: {range})")]
    OutOfRange {
        /// Dotted key, e.g. `plant.rate_hz`.
        key: String,
        /// The value given.
        value: String,
        /// The accepted range.
        range: String,
    },
    /// A value is inconsistent with another.
    #[error("{key} {reason}")]
    Invalid {
        /// Dotted key.
        key: String,
        /// Why.
        reason: String,
    },
}

/// Checks `lo ≤ value ≤ hi` (and finiteness) for the key `key`.
pub fn check_range(key: &str, value: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange {
            key: key.into(),
            value: value.to_string(),
            range: format!("{lo}..={hi}"),
        })
    }
}

/// A configuration number, checked by [`check_range`] as an `f64`.
pub trait RangeValue: Copy {
    /// The value as an `f64`.
    fn as_f64(self) -> f64;
}

impl RangeValue for f64 {
    fn as_f64(self) -> f64 {
        self
    }
}

macro_rules! integer_range_value {
    ($($t:ty),*) => {
        $(impl RangeValue for $t {
            fn as_f64(self) -> f64 {
                self as f64
            }
        })*
    };
}

integer_range_value!(u8, u16, u32, u64, usize);

/// Checks fields of a configuration section with [`check_range`], in order,
/// each under the key `section.field`; the first out of range is the error:
///
/// ```ignore
/// check_ranges!(self, "mocap", {
///     rate_hz: 1.0, 10_000.0;
///     latency_s: 0.0, 1.0;
/// });
/// ```
macro_rules! check_ranges {
    ($cfg:expr, $section:literal, { $($field:ident: $lo:expr, $hi:expr;)+ }) => {
        $(
            $crate::validate::check_range(
                concat!($section, ".", stringify!($field)),
                $crate::validate::RangeValue::as_f64($cfg.$field),
                $lo,
                $hi,
            )?;
        )+
    };
}
pub(crate) use check_ranges;
