//! The flight phases of a run and how it ended, for `summary.json`,
//! `report.md` and the figures.

use quad_ilc_core::mission::{Outcome, Phase, Transition};
use quad_ilc_core::msg::MissionStatus;
use serde::{Deserialize, Serialize};

/// One phase of the flight, as in `summary.json` `"phases"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PhaseSpan {
    /// Phase name (`"preflight"`, `"takeoff"`, … `"landed"`, `"abort"`).
    pub name: String,
    /// Start, s of run time.
    pub start_s: f64,
    /// End, s of run time (the next phase's start, or the end of the run).
    pub end_s: f64,
}

/// The changes of phase of a run, as they come.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MissionLog {
    /// (time s, phase entered), in order; the run starts in preflight at 0.
    pub changes: Vec<(f64, Phase)>,
    /// How the mission ended, once landed.
    pub outcome: Option<Outcome>,
    /// Latest run time seen, s: the end of the last phase.
    pub end_s: f64,
}

impl MissionLog {
    /// The log of an in-process run.
    pub fn of(transitions: &[Transition], outcome: Option<Outcome>, end_s: f64) -> Self {
        let mut log = Self::default();
        for t in transitions {
            log.on_transition(t);
        }
        log.outcome = outcome;
        log.seen(end_s);
        log
    }

    /// Takes one transition.
    pub fn on_transition(&mut self, t: &Transition) {
        self.changes.push((t.time_s, t.to));
        self.seen(t.time_s);
    }

    /// Takes one `mission/status` message.
    pub fn on_status(&mut self, s: &MissionStatus) {
        self.changes.push((s.header.time_s, s.phase()));
        self.seen(s.header.time_s);
        if let Some(o) = s.outcome() {
            self.outcome = Some(o);
        }
    }

    /// Notes that the run has reached `time_s`.
    pub fn seen(&mut self, time_s: f64) {
        if time_s.is_finite() {
            self.end_s = self.end_s.max(time_s);
        }
    }

    /// The phase the run is in.
    pub fn phase(&self) -> Phase {
        self.changes.last().map_or(Phase::Preflight, |c| c.1)
    }

    /// Every phase with its start and end.
    pub fn spans(&self) -> Vec<PhaseSpan> {
        let mut spans = Vec::new();
        let mut current = (0.0, Phase::Preflight);
        for &(t, phase) in &self.changes {
            spans.push(PhaseSpan {
                name: current.1.name().into(),
                start_s: current.0,
                end_s: t,
            });
            current = (t, phase);
        }
        spans.push(PhaseSpan {
            name: current.1.name().into(),
            start_s: current.0,
            end_s: self.end_s.max(current.0),
        });
        spans
    }

    /// `"completed"` or `"aborted: <reason>"` once landed.
    pub fn outcome_text(&self) -> Option<String> {
        self.outcome.map(|o| o.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use quad_ilc_core::mission::{AbortReason, TransitionReason};

    #[test]
    fn spans_cover_the_run_from_preflight_to_the_end() {
        let tr = |time_s, from, to, reason| Transition {
            time_s,
            from,
            to,
            reason,
        };
        let log = MissionLog::of(
            &[
                tr(
                    0.01,
                    Phase::Preflight,
                    Phase::Takeoff,
                    TransitionReason::Ready,
                ),
                tr(
                    2.5,
                    Phase::Takeoff,
                    Phase::Abort,
                    TransitionReason::Abort(AbortReason::Operator),
                ),
                tr(4.0, Phase::Abort, Phase::Land, TransitionReason::HoldDone),
                tr(7.0, Phase::Land, Phase::Landed, TransitionReason::Touchdown),
            ],
            Some(Outcome::Aborted(AbortReason::Operator)),
            7.0,
        );
        let spans = log.spans();
        let names: Vec<&str> = spans.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["preflight", "takeoff", "abort", "land", "landed"]);
        assert_eq!(log.spans()[1].start_s, 0.01);
        assert_eq!(log.spans()[1].end_s, 2.5);
        assert_eq!(log.spans()[4].end_s, 7.0);
        assert_eq!(log.outcome_text().unwrap(), "aborted: operator abort");
        assert_eq!(MissionLog::default().spans().len(), 1);
    }
}
