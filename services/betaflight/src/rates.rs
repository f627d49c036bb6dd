//! Betaflight's rate curves (`src/main/fc/rc.c`, 4.6): stick deflection → the
//! body rate its rate loop tracks, and the inverse the bridge needs to
//! command a rate. The profile is read from the firmware (`MSP_RC_TUNING`), so
//! the commanded rate is the rate Betaflight tracks, whatever its tune.

use crate::msp::{u16_at, MspError, RC_TUNING};

/// Axes of Betaflight's rate profile.
pub const ROLL: usize = 0;
/// Pitch.
pub const PITCH: usize = 1;
/// Yaw.
pub const YAW: usize = 2;

/// `rates_type`: which curve the profile's three numbers describe.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RatesType {
    /// The classic RC rate / super rate / expo.
    Betaflight,
    /// RaceFlight's rate / acro+ / expo.
    RaceFlight,
    /// KISS.
    Kiss,
    /// Actual: centre sensitivity / max rate / expo (4.6's default).
    Actual,
    /// Quick rates.
    Quick,
}

/// A rate profile: per axis the firmware's `rcRates`, `rates`, `rcExpo` and
/// `rate_limit` (°/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateProfile {
    /// Curve type.
    pub kind: RatesType,
    /// `rcRates[axis]` (centre sensitivity, in the type's unit).
    pub rc_rate: [u8; 3],
    /// `rates[axis]` (super rate / max rate, in the type's unit).
    pub rate: [u8; 3],
    /// `rcExpo[axis]`, %.
    pub expo: [u8; 3],
    /// `rate_limit[axis]`, °/s.
    pub limit_dps: [u16; 3],
}

impl RateProfile {
    /// Betaflight 4.6's defaults: Actual rates, 70 °/s at the centre,
    /// 670 °/s at full stick, no expo.
    pub fn default_4_6() -> Self {
        Self {
            kind: RatesType::Actual,
            rc_rate: [7; 3],
            rate: [67; 3],
            expo: [0; 3],
            limit_dps: [1998; 3],
        }
    }

    /// Parses an `MSP_RC_TUNING` reply (API 1.43 and later).
    pub fn parse(b: &[u8]) -> Result<Self, MspError> {
        if b.len() < 23 {
            return Err(MspError::Short(RC_TUNING, b.len(), 23));
        }
        let kind = match b[22] {
            0 => RatesType::Betaflight,
            1 => RatesType::RaceFlight,
            2 => RatesType::Kiss,
            3 => RatesType::Actual,
            _ => RatesType::Quick,
        };
        Ok(Self {
            kind,
            rc_rate: [b[0], b[12], b[11]],
            rate: [b[2], b[3], b[4]],
            expo: [b[1], b[13], b[10]],
            limit_dps: [u16_at(b, 16), u16_at(b, 18), u16_at(b, 20)],
        })
    }

    /// The rate the firmware commands for a stick deflection `x` ∈ [−1, 1]
    /// on `axis`, °/s (as `applyRates` then the rate limit, in f32 as the
    /// firmware computes; quick rates without their RC-expo option).
    pub fn rate_dps(&self, axis: usize, x: f64) -> f64 {
        let x = x.clamp(-1.0, 1.0) as f32;
        let a = x.abs();
        let rc = f32::from(self.rc_rate[axis]);
        let rate = f32::from(self.rate[axis]);
        let expo = f32::from(self.expo[axis]) / 100.0;
        let out = match self.kind {
            RatesType::Betaflight => {
                let mut c = x;
                if expo > 0.0 {
                    c = c * a * a * a * expo + c * (1.0 - expo);
                }
                let mut r = rc / 100.0;
                if r > 2.0 {
                    r += 14.54 * (r - 2.0);
                }
                let mut w = 200.0 * r * c;
                if rate > 0.0 {
                    w *= 1.0 / (1.0 - a * rate / 100.0).clamp(0.01, 1.0);
                }
                w
            }
            RatesType::RaceFlight => {
                let c = (1.0 + 0.01 * f32::from(self.expo[axis]) * (x * x - 1.0)) * x;
                10.0 * rc * c * (1.0 + a * rate * 0.01)
            }
            RatesType::Kiss => {
                let use_rates = 1.0 / (1.0 - a * rate / 100.0).clamp(0.01, 1.0);
                let c = (x * x * x * expo + x * (1.0 - expo)) * (rc / 1000.0);
                (2000.0 * use_rates * c).clamp(-1998.0, 1998.0)
            }
            RatesType::Actual => {
                let e = a * (x.powi(5) * expo + x * (1.0 - expo));
                let centre = rc * 10.0;
                let movement = (rate * 10.0 - centre).max(0.0);
                x * centre + movement * e
            }
            RatesType::Quick => {
                let rcr = rc * 2.0;
                let max = (rate * 10.0).max(rcr);
                let superf = (max / rcr - 1.0) / (max / rcr);
                let curve = a * a * a * expo + a * (1.0 - expo);
                let s = 1.0 / (1.0 - curve * superf).clamp(0.01, 1.0);
                (x * rcr * s).clamp(-1998.0, 1998.0)
            }
        };
        let limit = f32::from(self.limit_dps[axis]);
        f64::from(out.clamp(-limit, limit))
    }

    /// The largest rate full stick commands on `axis`, °/s.
    pub fn max_dps(&self, axis: usize) -> f64 {
        self.rate_dps(axis, 1.0)
    }

    /// The stick deflection ∈ [−1, 1] that commands `dps` on `axis` (every
    /// curve is odd and increasing): bisection to well below one RC step
    /// (1 µs = 0.002 of deflection); beyond the full-stick rate, full stick.
    pub fn deflection(&self, axis: usize, dps: f64) -> f64 {
        let target = dps.abs();
        if target >= self.max_dps(axis) {
            return dps.signum();
        }
        let (mut lo, mut hi) = (0.0f64, 1.0f64);
        for _ in 0..30 {
            let mid = 0.5 * (lo + hi);
            if self.rate_dps(axis, mid) < target {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi) * dps.signum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sitls_default_profile_parses_as_actual_rates() {
        // MSP_RC_TUNING of the built SITL, captured.
        let b = [
            7, 0, 67, 67, 67, 0, 50, 0, 0, 0, 0, 7, 7, 0, 0, 100, 0xce, 7, 0xce, 7, 0xce, 7, 3, 50,
        ];
        let p = RateProfile::parse(&b).unwrap();
        assert_eq!(p, RateProfile::default_4_6());
        assert!((p.max_dps(ROLL) - 670.0).abs() < 1e-3);
        assert!((p.rate_dps(ROLL, 0.01) - (0.7 + 6.0 * 0.01)).abs() < 1e-3);
    }

    #[test]
    fn the_inverse_gives_back_the_rate_on_every_curve_type() {
        for kind in [
            RatesType::Betaflight,
            RatesType::RaceFlight,
            RatesType::Kiss,
            RatesType::Actual,
            RatesType::Quick,
        ] {
            let p = RateProfile {
                kind,
                rc_rate: [100, 120, 70],
                rate: [70, 60, 67],
                expo: [10, 0, 30],
                limit_dps: [1998; 3],
            };
            for axis in [ROLL, PITCH, YAW] {
                let max = p.max_dps(axis);
                for want in [-0.9 * max, -10.0, 0.0, 3.0, 0.5 * max] {
                    let x = p.deflection(axis, want);
                    let got = p.rate_dps(axis, x);
                    assert!(
                        (got - want).abs() < 0.05,
                        "{kind:?} {axis}: {want} → {x} → {got}"
                    );
                }
                assert_eq!(p.deflection(axis, 2.0 * max), 1.0);
            }
        }
    }
}
