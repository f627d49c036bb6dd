//! The identification state as it travels and is saved: the fitted model and
//! the estimates Ĝ(ω) of each axis ([`IdentificationState`]).
//!
//! The learner process publishes it after every measured iteration as
//! [`IdentificationChunk`]s (an axis's estimates, at most
//! [`IDENTIFICATION_CHUNK`] per sample, so every message stays the size of a
//! correction); [`ChunkAssembler`] puts the chunks together again. The run's
//! corrections file saves the last complete state, and a run started from it
//! resumes it ([`super::Identifier::start_from`]): the estimates with their
//! precision and observation counts, not only the fit.

use super::{Estimate, FittedAxis};
use crate::math::Complex;
use crate::msg::{Header, IdentificationChunk, IDENTIFICATION_CHUNK};

/// What an [`super::Identifier`] has learnt, per axis x, y, z.
#[derive(Debug, Clone, PartialEq)]
pub struct IdentificationState {
    /// The fitted model of each axis (the nominal one before a fit).
    pub models: [FittedAxis; 3],
    /// The estimates of each axis, by increasing frequency.
    pub estimates: [Vec<Estimate>; 3],
}

impl IdentificationState {
    /// A state of fitted models only, without estimates (corrections files
    /// written before the estimates were saved).
    pub fn of_models(models: [FittedAxis; 3]) -> Self {
        Self {
            models,
            estimates: Default::default(),
        }
    }

    /// Checks what the identifier relies on; the reason names the axis and
    /// frequency. Models: τ, ζ positive and finite, d ≥ 0. Estimates: ω finite,
    /// ≥ 0 and increasing; Ĝ finite and not 0; the prior's precision positive
    /// and finite, the precision finite and not below it.
    pub fn validate(&self) -> Result<(), String> {
        const AXES: [&str; 3] = ["x", "y", "z"];
        for (axis, m) in self.models.iter().enumerate() {
            if !m.is_sane() {
                return Err(format!(
                    "model of {}: tau_s and zeta must be positive and finite, delay_s ≥ 0",
                    AXES[axis]
                ));
            }
        }
        for (axis, list) in self.estimates.iter().enumerate() {
            let mut previous = -1.0;
            for e in list {
                let at = format!("estimate of {} at {} rad/s", AXES[axis], e.omega);
                if !(e.omega.is_finite() && e.omega >= 0.0 && e.omega > previous) {
                    return Err(format!(
                        "{at}: frequencies must be finite, ≥ 0 and increasing per axis"
                    ));
                }
                previous = e.omega;
                if !(e.g.re.is_finite() && e.g.im.is_finite() && e.g.norm() > 0.0) {
                    return Err(format!("{at}: the response must be finite and not 0"));
                }
                let prior_ok = e.prior_precision.is_finite() && e.prior_precision > 0.0;
                if !(prior_ok && e.precision.is_finite() && e.precision >= e.prior_precision) {
                    return Err(format!(
                        "{at}: the precision must be finite and not below the prior's (> 0)"
                    ));
                }
            }
        }
        Ok(())
    }

    /// The state as chunks stamped with `header` and `iteration`: per axis,
    /// its estimates in groups of at most [`IDENTIFICATION_CHUNK`] (one empty
    /// chunk for an axis without estimates), x first.
    pub fn chunks(&self, iteration: u64, header: Header) -> Vec<IdentificationChunk> {
        let mut out = Vec::new();
        for (axis, list) in self.estimates.iter().enumerate() {
            let m = &self.models[axis];
            let mut base = IdentificationChunk {
                header,
                iteration,
                axis: axis as u32,
                total: list.len() as u32,
                ..IdentificationChunk::default()
            };
            set_chunk_fit(&mut base, m);
            let mut first = 0;
            loop {
                let part = &list[first..list.len().min(first + IDENTIFICATION_CHUNK)];
                let mut c = IdentificationChunk {
                    first: first as u32,
                    count: part.len() as u32,
                    ..base
                };
                for (i, e) in part.iter().enumerate() {
                    c.omega_radps[i] = e.omega;
                    c.g_re[i] = e.g.re;
                    c.g_im[i] = e.g.im;
                    c.precision[i] = e.precision;
                    c.prior_precision[i] = e.prior_precision;
                    c.observations[i] = e.observations;
                }
                out.push(c);
                first += part.len();
                if first >= list.len() {
                    break;
                }
            }
        }
        out
    }
}

/// The axis's fit a chunk carries (`model_*`).
pub fn chunk_fit(c: &IdentificationChunk) -> FittedAxis {
    FittedAxis {
        tau_s: c.model_tau_s,
        zeta: c.model_zeta,
        delay_s: c.model_delay_s,
        ci: c.model_ci,
        points: c.model_points,
    }
}

/// Writes the axis's fit `m` into a chunk's `model_*` fields.
pub fn set_chunk_fit(c: &mut IdentificationChunk, m: &FittedAxis) {
    c.model_tau_s = m.tau_s;
    c.model_zeta = m.zeta;
    c.model_delay_s = m.delay_s;
    c.model_ci = m.ci;
    c.model_points = m.points;
}

#[derive(Debug, Clone, PartialEq)]
struct Partial {
    model: FittedAxis,
    total: usize,
    estimates: Vec<Estimate>,
}

/// Puts [`IdentificationChunk`]s together again: the latest iteration whose
/// chunks of all three axes arrived, in order and without a gap. A lost or
/// malformed chunk leaves its iteration incomplete (the previous complete
/// state stands).
#[derive(Debug, Clone, Default)]
pub struct ChunkAssembler {
    iteration: Option<u64>,
    partial: [Option<Partial>; 3],
    complete: Option<(u64, IdentificationState)>,
}

impl ChunkAssembler {
    /// An assembler that has seen nothing.
    pub fn new() -> Self {
        Self::default()
    }

    /// Takes one chunk; returns true when it completed an iteration's state.
    pub fn push(&mut self, c: &IdentificationChunk) -> bool {
        if c.validate().is_err() {
            return false;
        }
        if self.iteration != Some(c.iteration) {
            self.iteration = Some(c.iteration);
            self.partial = Default::default();
        }
        let axis = c.axis as usize;
        if c.first == 0 && self.partial[axis].is_some() {
            // The axis starts over within one iteration: a new state (the
            // same iteration published again), never mixed with the old one.
            self.partial = Default::default();
        }
        let slot = &mut self.partial[axis];
        if c.first == 0 {
            *slot = Some(Partial {
                model: chunk_fit(c),
                total: c.total as usize,
                // Not preallocated: `total` comes from the wire.
                estimates: Vec::new(),
            });
        }
        let Some(p) = slot else {
            return false;
        };
        if c.first as usize != p.estimates.len() || c.total as usize != p.total {
            *slot = None;
            return false;
        }
        for i in 0..c.count as usize {
            p.estimates.push(Estimate {
                omega: c.omega_radps[i],
                g: Complex::new(c.g_re[i], c.g_im[i]),
                precision: c.precision[i],
                prior_precision: c.prior_precision[i],
                observations: c.observations[i],
            });
        }
        let done = |p: &Option<Partial>| p.as_ref().is_some_and(|p| p.estimates.len() == p.total);
        if !self.partial.iter().all(done) {
            return false;
        }
        let [x, y, z] = std::mem::take(&mut self.partial).map(|p| p.expect("complete"));
        let state = IdentificationState {
            models: [x.model, y.model, z.model],
            estimates: [x.estimates, y.estimates, z.estimates],
        };
        self.complete = Some((c.iteration, state));
        true
    }

    /// The latest complete state and its iteration.
    pub fn latest(&self) -> Option<(u64, &IdentificationState)> {
        self.complete.as_ref().map(|(i, s)| (*i, s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn estimate(i: usize) -> Estimate {
        Estimate {
            omega: 0.5 * i as f64,
            g: Complex::new(1.0 / (1.0 + i as f64), -0.1 * i as f64 / 3.0),
            precision: 40.0 + i as f64 / 7.0,
            prior_precision: 40.0,
            observations: i as u32,
        }
    }

    fn state(counts: [usize; 3]) -> IdentificationState {
        let model = |d: f64| FittedAxis {
            tau_s: 0.3 + d,
            zeta: 0.8,
            delay_s: 0.05 / 3.0,
            ci: [0.01, 0.02, 0.003],
            points: 9,
        };
        IdentificationState {
            models: [model(0.0), model(0.01), model(0.02)],
            estimates: counts.map(|n| (0..n).map(estimate).collect()),
        }
    }

    #[test]
    fn chunks_put_together_give_the_state_back_exactly() {
        // 71 estimates (a ramp of seven levels): three chunks; an empty axis: one.
        let s = state([71, 0, 32]);
        let header = Header::new(3, 1234, 6.17, 6.1);
        let chunks = s.chunks(17, header);
        assert_eq!(chunks.len(), 3 + 1 + 1);
        assert!(chunks
            .iter()
            .all(|c| c.validate().is_ok() && c.header == header));
        let mut a = ChunkAssembler::new();
        let done: Vec<bool> = chunks.iter().map(|c| a.push(c)).collect();
        assert_eq!(done, [false, false, false, false, true]);
        let (iteration, back) = a.latest().unwrap();
        assert_eq!(iteration, 17);
        assert_eq!(back, &s);
        s.validate().unwrap();
    }

    #[test]
    fn a_lost_chunk_leaves_the_previous_state_standing() {
        let old = state([3, 3, 3]);
        let mut a = ChunkAssembler::new();
        for c in old.chunks(1, Header::default()) {
            a.push(&c);
        }
        let new = state([40, 3, 3]);
        let mut chunks = new.chunks(2, Header::default());
        chunks.remove(1); // x's second chunk
        for c in &chunks {
            assert!(!a.push(c));
        }
        assert_eq!(a.latest(), Some((1, &old)));
    }

    #[test]
    fn a_broken_state_is_named() {
        let mut s = state([3, 2, 2]);
        s.estimates[1][1].omega = 0.0;
        let e = s.validate().unwrap_err();
        assert!(
            e.contains("estimate of y") && e.contains("increasing"),
            "{e}"
        );
        let mut s = state([3, 2, 2]);
        s.estimates[2][0].precision = 1.0;
        assert!(s.validate().unwrap_err().contains("precision"));
        let mut s = state([3, 2, 2]);
        s.estimates[0][2].g = Complex::new(f64::NAN, 0.0);
        assert!(s.validate().unwrap_err().contains("response"));
        let mut s = state([1, 1, 1]);
        s.models[2].delay_s = -0.01;
        assert!(s.validate().unwrap_err().contains("model of z"));
    }
}
