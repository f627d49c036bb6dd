//! The mission's phases and outcome as message fields ([`MissionStatus`],
//! [`OperatorRequest`]) and back.

use super::{AbortReason, OperatorCommand, Outcome, Phase, Transition, TransitionReason};
use crate::msg::{Header, MissionStatus, OperatorRequest};

impl TransitionReason {
    /// The code of this reason in [`MissionStatus::reason`].
    pub fn code(&self) -> u32 {
        match self {
            TransitionReason::Ready => 0,
            TransitionReason::AtStart => 1,
            TransitionReason::Settled => 2,
            TransitionReason::OnManeuver => 3,
            TransitionReason::LearningFinished => 4,
            TransitionReason::OperatorLand => 5,
            TransitionReason::Stopped => 6,
            TransitionReason::Touchdown => 7,
            TransitionReason::Abort(_) => 8,
            TransitionReason::HoldDone => 9,
            TransitionReason::TimeLimit => 10,
        }
    }
}

impl AbortReason {
    /// `(code, value, limit)` as in [`MissionStatus`]; codes from 1.
    pub fn encode(&self) -> (u32, f64, f64) {
        match *self {
            AbortReason::Operator => (1, 0.0, 0.0),
            AbortReason::TrackingError { error_m, limit_m } => (2, error_m, limit_m),
            AbortReason::OutsideVolume { axis, value_m } => (3, value_m, axis as f64),
            AbortReason::EstimateStale { age_s, limit_s } => (4, age_s, limit_s),
            AbortReason::HoverTimeout { after_s } => (5, after_s, after_s),
        }
    }

    /// The reason of `(code, value, limit)`; `None` for 0 or an unknown code.
    pub fn decode(code: u32, value: f64, limit: f64) -> Option<AbortReason> {
        Some(match code {
            1 => AbortReason::Operator,
            2 => AbortReason::TrackingError {
                error_m: value,
                limit_m: limit,
            },
            3 => AbortReason::OutsideVolume {
                axis: (limit.max(0.0) as usize).min(2),
                value_m: value,
            },
            4 => AbortReason::EstimateStale {
                age_s: value,
                limit_s: limit,
            },
            5 => AbortReason::HoverTimeout { after_s: value },
            _ => return None,
        })
    }
}

impl MissionStatus {
    /// The message of `transition`, with the mission's abort reason and outcome so far.
    pub fn of(
        header: Header,
        transition: &Transition,
        abort: Option<AbortReason>,
        outcome: Option<Outcome>,
    ) -> Self {
        let (abort, abort_value, mut abort_limit) = abort.map_or((0, 0.0, 0.0), |a| a.encode());
        if let Some(Outcome::TimeLimit { limit_s }) = outcome {
            // No abort then: the limit travels in the abort's limit field.
            abort_limit = limit_s;
        }
        Self {
            header,
            phase: transition.to.code(),
            from_phase: transition.from.code(),
            reason: transition.reason.code(),
            abort,
            abort_value,
            abort_limit,
            outcome: match outcome {
                None => 0,
                Some(Outcome::Completed) => 1,
                Some(Outcome::Aborted(_)) => 2,
                Some(Outcome::TimeLimit { .. }) => 3,
            },
            reserved: 0,
        }
    }

    /// The phase entered (preflight for an unknown code).
    pub fn phase(&self) -> Phase {
        Phase::from_code(self.phase).unwrap_or(Phase::Preflight)
    }

    /// Why the phase changed (`None` for an unknown code); an abort carries
    /// the mission's abort reason.
    pub fn reason(&self) -> Option<TransitionReason> {
        Some(match self.reason {
            0 => TransitionReason::Ready,
            1 => TransitionReason::AtStart,
            2 => TransitionReason::Settled,
            3 => TransitionReason::OnManeuver,
            4 => TransitionReason::LearningFinished,
            5 => TransitionReason::OperatorLand,
            6 => TransitionReason::Stopped,
            7 => TransitionReason::Touchdown,
            8 => TransitionReason::Abort(self.abort_reason()?),
            9 => TransitionReason::HoldDone,
            10 => TransitionReason::TimeLimit,
            _ => return None,
        })
    }

    /// The abort reason carried, if any.
    pub fn abort_reason(&self) -> Option<AbortReason> {
        AbortReason::decode(self.abort, self.abort_value, self.abort_limit)
    }

    /// The outcome, once landed.
    pub fn outcome(&self) -> Option<Outcome> {
        match self.outcome {
            1 => Some(Outcome::Completed),
            2 => Some(Outcome::Aborted(
                self.abort_reason().unwrap_or(AbortReason::Operator),
            )),
            3 => Some(Outcome::TimeLimit {
                limit_s: self.abort_limit,
            }),
            _ => None,
        }
    }
}

impl OperatorCommand {
    /// The command of an [`OperatorRequest`] (`None` for an unknown code).
    pub fn of(request: &OperatorRequest) -> Self {
        match request.command {
            OperatorRequest::START => OperatorCommand::Start,
            OperatorRequest::ABORT => OperatorCommand::Abort,
            OperatorRequest::LAND => OperatorCommand::Land,
            _ => OperatorCommand::None,
        }
    }

    /// The [`OperatorRequest::command`] code (0 for none).
    pub fn code(self) -> u32 {
        match self {
            OperatorCommand::None => 0,
            OperatorCommand::Start => OperatorRequest::START,
            OperatorCommand::Abort => OperatorRequest::ABORT,
            OperatorCommand::Land => OperatorRequest::LAND,
        }
    }

    /// The command named `start`, `abort` or `land`.
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "start" => Some(OperatorCommand::Start),
            "abort" => Some(OperatorCommand::Abort),
            "land" => Some(OperatorCommand::Land),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_abort_reason_survives_the_message() {
        let reasons = [
            AbortReason::Operator,
            AbortReason::TrackingError {
                error_m: 3.5,
                limit_m: 3.0,
            },
            AbortReason::OutsideVolume {
                axis: 2,
                value_m: 0.1,
            },
            AbortReason::EstimateStale {
                age_s: 0.4,
                limit_s: 0.3,
            },
            AbortReason::HoverTimeout { after_s: 20.0 },
        ];
        for r in reasons {
            let t = Transition {
                time_s: 1.0,
                from: Phase::Learning,
                to: Phase::Abort,
                reason: TransitionReason::Abort(r),
            };
            let m = MissionStatus::of(Header::default(), &t, Some(r), Some(Outcome::Aborted(r)));
            assert_eq!(m.phase(), Phase::Abort);
            assert_eq!(m.reason(), Some(TransitionReason::Abort(r)));
            assert_eq!(m.abort_reason(), Some(r));
            assert_eq!(m.outcome(), Some(Outcome::Aborted(r)));
        }
        assert_eq!(AbortReason::decode(0, 0.0, 0.0), None);
        for reason in [
            TransitionReason::Ready,
            TransitionReason::AtStart,
            TransitionReason::Settled,
            TransitionReason::OnManeuver,
            TransitionReason::LearningFinished,
            TransitionReason::OperatorLand,
            TransitionReason::Stopped,
            TransitionReason::Touchdown,
            TransitionReason::HoldDone,
            TransitionReason::TimeLimit,
        ] {
            let t = Transition {
                time_s: 0.0,
                from: Phase::Hover,
                to: Phase::Entry,
                reason,
            };
            let m = MissionStatus::of(Header::default(), &t, None, None);
            assert_eq!(m.reason(), Some(reason));
        }
        let limit = Outcome::TimeLimit { limit_s: 42.5 };
        let t = Transition {
            time_s: 50.0,
            from: Phase::Land,
            to: Phase::Landed,
            reason: TransitionReason::Touchdown,
        };
        let m = MissionStatus::of(Header::default(), &t, None, Some(limit));
        assert_eq!(m.outcome(), Some(limit));
        assert_eq!(m.abort_reason(), None);
    }

    #[test]
    fn operator_commands_round_trip() {
        for c in [
            OperatorCommand::Start,
            OperatorCommand::Abort,
            OperatorCommand::Land,
        ] {
            let r = OperatorRequest {
                command: c.code(),
                ..Default::default()
            };
            assert_eq!(OperatorCommand::of(&r), c);
        }
        assert_eq!(
            OperatorCommand::parse("abort"),
            Some(OperatorCommand::Abort)
        );
        assert_eq!(OperatorCommand::parse("jump"), None);
    }
}
