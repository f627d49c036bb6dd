//! A trust region for the identified learner (issue 15): the model Ĝ predicts
//! what each update does to the error, and the flight that follows checks it.
//!
//! (19) with Ĝ predicts the next error E' = E + Ĝ ΔP̄ per harmonic and axis.
//! That holds while the loop is linear; an update large enough to drive the
//! commands into their bounds (3)–(4) gets less of the change it asked for, or
//! the opposite (the paper's failure at large errors, Section VI). Ĝ itself
//! is then estimated from a saturated response: it shrinks, its inverse grows,
//! and the next step is larger still — the winding up seen at λ = 1 from zero.
//!
//! The rule, the classical trust region of model-based optimisation: the
//! correction ΔP̄ of one update may not exceed a radius (Euclidean norm over
//! every coefficient and axis, [`Spectrum::norm`], m). After the flight, the
//! error ‖E'‖ is compared with the error at the point the step was taken from:
//! - **worse** by more than the noise allows: the step is **rejected**; the
//!   learner goes back to the correction it came from (the same correction
//!   flown again — its error is known, so the next step is taken from there at
//!   once) and the radius halves to below the rejected step;
//! - better, but by less than a quarter of what Ĝ predicted: accepted, the
//!   radius shrinks to half the step;
//! - better by more than three quarters of the prediction on a step the
//!   radius had limited: accepted, the radius doubles.
//!
//! The radius starts unlimited at each speed λ (steps of the paper's law
//! until the model first fails) and resets at a change of λ, as (30) does.
//! Changes within the noise (`allowance`) move nothing. Pure: no clocks.

use crate::fourier::Spectrum;
use crate::math::Complex;

/// Ratio of achieved to predicted reduction below which the radius shrinks.
const SHRINK_BELOW: f64 = 0.25;
/// Ratio above which a step the radius limited lets the radius grow.
const GROW_ABOVE: f64 = 0.75;

/// The trust region's state at one speed λ.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TrustRegion {
    /// Largest norm of one update ΔP̄, m (`None`: unlimited).
    radius: Option<f64>,
    /// The accepted point: the correction flown, its error and ‖error‖.
    accepted: Option<(Spectrum, Spectrum, f64)>,
    /// The step flown since: its norm (m), the predicted ‖E'‖ (m), and
    /// whether the radius limited it.
    step: Option<(f64, f64, bool)>,
    /// Steps rejected so far (all speeds).
    rejected: u32,
}

/// The judgement of the correction just flown.
#[derive(Debug, Clone, PartialEq)]
pub enum Judgement {
    /// The measured point stands; the next step is taken from it.
    Accepted,
    /// The step made it worse: go back to `correction`, whose measured error
    /// is `error`, and step from there.
    Rejected {
        /// The correction the rejected step started from.
        correction: Spectrum,
        /// Its measured error.
        error: Spectrum,
    },
}

impl TrustRegion {
    /// The radius in force, m (`None`: unlimited).
    pub fn radius(&self) -> Option<f64> {
        self.radius
    }

    /// Steps rejected so far.
    pub fn rejected(&self) -> u32 {
        self.rejected
    }

    /// A new speed λ: errors are no longer comparable; the radius is
    /// unlimited again.
    pub fn reset(&mut self) {
        self.radius = None;
        self.accepted = None;
        self.step = None;
    }

    /// Judges the flight of `correction` that measured `error`. `allowance`
    /// (m) is how much ‖E‖ may grow or fall short of the prediction by
    /// noise alone.
    pub fn judge(&mut self, correction: &Spectrum, error: &Spectrum, allowance: f64) -> Judgement {
        let measured = error.norm();
        let (Some((from_p, from_e, from_norm)), Some((step, predicted, limited))) =
            (self.accepted.take(), self.step.take())
        else {
            self.accepted = Some((correction.clone(), error.clone(), measured));
            return Judgement::Accepted;
        };
        let achieved = from_norm - measured;
        if achieved < -allowance {
            self.radius = Some(0.5 * step);
            self.rejected += 1;
            self.accepted = Some((from_p.clone(), from_e.clone(), from_norm));
            return Judgement::Rejected {
                correction: from_p,
                error: from_e,
            };
        }
        let expected = from_norm - predicted;
        if expected > allowance {
            let ratio = achieved / expected;
            if ratio < SHRINK_BELOW {
                self.radius = Some(0.5 * step);
            } else if ratio > GROW_ABOVE && limited {
                self.radius = self.radius.map(|r| 2.0 * r);
            }
        }
        self.accepted = Some((correction.clone(), error.clone(), measured));
        Judgement::Accepted
    }

    /// Limits the update from `before` to `after` to the radius (scaling the
    /// whole change, so its direction stays (19)'s) and records the step with
    /// the error it predicts from `error` by `response(axis, k)` = Ĝ. Returns
    /// true if the radius limited it.
    pub fn limit(
        &mut self,
        before: &Spectrum,
        after: &mut Spectrum,
        error: &Spectrum,
        response: impl Fn(usize, usize) -> Complex,
    ) -> bool {
        let delta = after.minus(before);
        let size = delta.norm();
        let scale = match self.radius {
            Some(r) if size > r => r / size,
            _ => 1.0,
        };
        let limited = scale < 1.0;
        let mut predicted = error.clone();
        for (k, ((a, b), d)) in after
            .coefficients
            .iter_mut()
            .zip(&before.coefficients)
            .zip(&delta.coefficients)
            .enumerate()
        {
            for axis in 0..3 {
                a[axis] = b[axis] + d[axis] * scale;
                predicted.coefficients[k][axis] += response(axis, k) * d[axis] * scale;
            }
        }
        self.step = Some((size * scale, predicted.norm(), limited));
        limited
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one(value: f64) -> Spectrum {
        let mut s = Spectrum::zeros(2);
        s.coefficients[1][0] = Complex::new(value, 0.0);
        s
    }

    /// One update of (19) with unit Ĝ and step γ = 1: after = before − error.
    fn step(tr: &mut TrustRegion, before: &Spectrum, error: &Spectrum) -> (Spectrum, bool) {
        let mut after = before.minus(error);
        let limited = tr.limit(before, &mut after, error, |_, _| Complex::new(1.0, 0.0));
        (after, limited)
    }

    #[test]
    fn an_unlimited_region_takes_the_laws_step() {
        let mut tr = TrustRegion::default();
        assert_eq!(tr.judge(&one(0.0), &one(1.0), 0.01), Judgement::Accepted);
        let (after, limited) = step(&mut tr, &one(0.0), &one(1.0));
        assert!(!limited);
        assert_eq!(after, one(-1.0));
    }

    #[test]
    fn a_step_that_made_it_worse_is_rejected_and_the_radius_halves() {
        let mut tr = TrustRegion::default();
        tr.judge(&one(0.0), &one(1.0), 0.01);
        let (after, _) = step(&mut tr, &one(0.0), &one(1.0));
        // The flight of `after` came out worse (1.5 > 1.0 + allowance).
        match tr.judge(&after, &one(1.5), 0.01) {
            Judgement::Rejected { correction, error } => {
                assert_eq!(correction, one(0.0));
                assert_eq!(error, one(1.0));
            }
            v => panic!("{v:?}"),
        }
        assert_eq!(tr.rejected(), 1);
        assert_eq!(tr.radius(), Some(0.5));
        // The retry from the accepted point is held to the radius, in (19)'s direction.
        let (retry, limited) = step(&mut tr, &one(0.0), &one(1.0));
        assert!(limited);
        assert!((retry.norm() - 0.5).abs() < 1e-12);
        assert!(retry.coefficients[1][0].re < 0.0);
    }

    #[test]
    fn noise_level_changes_move_nothing() {
        let mut tr = TrustRegion::default();
        // At the noise floor: the error (4 mm) is below the allowance (5 mm),
        // so neither its growth nor a missed prediction can be told from noise.
        tr.judge(&one(0.0), &one(0.004), 0.005);
        step(&mut tr, &one(0.0), &one(0.004));
        assert_eq!(
            tr.judge(&one(-0.004), &one(0.008), 0.005),
            Judgement::Accepted
        );
        assert_eq!(tr.radius(), None);
        assert_eq!(tr.rejected(), 0);
    }

    #[test]
    fn a_poor_prediction_shrinks_and_a_good_one_on_a_limited_step_grows() {
        let mut tr = TrustRegion::default();
        tr.judge(&one(0.0), &one(1.0), 0.01);
        step(&mut tr, &one(0.0), &one(1.0));
        // Predicted 0, achieved 1.0 → 0.9: ratio 0.1 < 0.25.
        assert_eq!(tr.judge(&one(-1.0), &one(0.9), 0.01), Judgement::Accepted);
        assert_eq!(tr.radius(), Some(0.5));
        // A limited step (0.9 asked, 0.5 allowed) predicts 0.4 and achieves 0.45.
        let (after, limited) = step(&mut tr, &one(-1.0), &one(0.9));
        assert!(limited);
        assert_eq!(tr.judge(&after, &one(0.45), 0.01), Judgement::Accepted);
        assert_eq!(tr.radius(), Some(1.0));
        tr.reset();
        assert_eq!(tr.radius(), None);
    }
}
