//! The topic table: every topic of the pipeline with its message type, and
//! its settings per clock. Every service, the recorder, the launcher and the
//! tests open topics from here, so open-or-create always agrees.
//!
//! | topic | type | from → to | rate |
//! |---|---|---|---|
//! | `vehicle/state` | [`VehicleState`] | plant-sim / mavlink-bridge → mocap-feed | control rate |
//! | `vehicle/link` | [`VehicleLink`] | mavlink-bridge → launcher, tests | ≥ 10 Hz |
//! | `mocap` | [`MocapSample`] | mocap-feed → observer (, bridge) | mocap rate |
//! | `estimate` | [`StateEstimate`] | observer → controller | mocap rate |
//! | `command` | [`Command`] | controller → vehicle, observer | control rate |
//! | `setpoint` | [`SetpointSample`] | controller → learner | control rate |
//! | `period` | [`PeriodBoundary`] | controller → learner | once per period |
//! | `correction` | [`Correction`] | learner → controller | once per iteration |
//! | `learner/identification` | [`IdentificationChunk`] | learner → recorder | per measured iteration, a few chunks (identified model) |
//! | `learner/status` | [`LearnerStatus`] | learner → controller, launcher | once per period |
//! | `learner/identification/active` | [`IdentificationChunk`] | controller → learner (latest states, with history) | per measured iteration |
//! | `correction/active` | [`Correction`] | controller → learner (latest value) | once per period |
//! | `mission/status` | [`MissionStatus`] | controller → launcher, recorder | at each phase change |
//! | `operator/command` | [`OperatorRequest`] | launcher, `quad-ilc ctl` → controller | on request |

use quad_ilc_core::config::ClockMode;
use quad_ilc_core::msg::{
    Command, Correction, IdentificationChunk, LearnerStatus, MissionStatus, MocapSample,
    OperatorRequest, PeriodBoundary, SetpointSample, StateEstimate, VehicleLink, VehicleState,
};
use quad_ilc_transport::{Overflow, Topic, TopicOptions};
use std::time::Duration;

/// True state from the vehicle process.
pub const VEHICLE_STATE: Topic<VehicleState> = Topic::new("vehicle/state");
/// The hardware bridge's link status.
pub const LINK: Topic<VehicleLink> = Topic::new("vehicle/link");
/// Motion-capture frames from mocap-feed.
pub const MOCAP: Topic<MocapSample> = Topic::new("mocap");
/// State estimates from the observer.
pub const ESTIMATE: Topic<StateEstimate> = Topic::new("estimate");
/// Commands from the controller.
pub const COMMAND: Topic<Command> = Topic::new("command");
/// What the controller flew at each tick, for the learner.
pub const SETPOINT: Topic<SetpointSample> = Topic::new("setpoint");
/// Period boundaries from the controller.
pub const PERIOD: Topic<PeriodBoundary> = Topic::new("period");
/// New corrections from the learner.
pub const CORRECTION: Topic<Correction> = Topic::new("correction");
/// The learner's verdict on each period.
pub const LEARNER_STATUS: Topic<LearnerStatus> = Topic::new("learner/status");
/// The identification state after each measured iteration, in chunks
/// (`learning.model = "identified"`).
pub const IDENTIFICATION: Topic<IdentificationChunk> = Topic::new("learner/identification");
/// The identification state relayed by the controller as it arrives (latest
/// values, with a history of [`ACTIVE_IDENTIFICATION_CHUNKS`]): a restarted
/// learner resumes its identifier from it, as its correction from
/// [`ACTIVE_CORRECTION`].
pub const ACTIVE_IDENTIFICATION: Topic<IdentificationChunk> =
    Topic::new("learner/identification/active");
/// History (and buffer) of [`ACTIVE_IDENTIFICATION`], chunks: a restarted
/// learner resumes a state of up to this many chunks (≈ 1000 estimates per
/// axis; a ramp of seven levels and 10 harmonics has 9).
pub const ACTIVE_IDENTIFICATION_CHUNKS: usize = 96;
/// The correction in force, from the controller at each period boundary (latest value).
pub const ACTIVE_CORRECTION: Topic<Correction> = Topic::new("correction/active");

/// Every change of flight phase, from the controller.
pub const MISSION_STATUS: Topic<MissionStatus> = Topic::new("mission/status");
/// The operator's start, abort and land requests, to the controller.
pub const OPERATOR: Topic<OperatorRequest> = Topic::new("operator/command");

/// Settings of `topic` for a run with `clock`.
///
/// Lockstep never loses a sample (publishers block on a full subscriber);
/// real time keeps the control path latest-value, drops (and counts) what
/// the loop sends to a stalled side consumer, and keeps the learner's own
/// streams lossless.
pub fn options<T>(topic: Topic<T>, clock: ClockMode) -> TopicOptions {
    options_by_name(topic.name(), clock)
}

fn options_by_name(name: &str, clock: ClockMode) -> TopicOptions {
    let lossless = TopicOptions::default().with_overflow(Overflow::Block {
        timeout: Duration::from_secs(5),
    });
    // What the control loop publishes for side consumers (the learner, the
    // recorder, the launcher): lossless in lockstep; in real time the loop
    // never waits for them — a stalled consumer's full buffer drops the
    // newest samples (counted by the controller) and the consumer sees the gap.
    let control_to_side = match clock {
        ClockMode::Lockstep => lossless,
        ClockMode::RealTime => lossless.with_overflow(Overflow::Drop),
    };
    if name == OPERATOR.name() {
        // The latest request reaches a process that subscribes after it was
        // sent (the vehicle process starts last), as long as its sender is open.
        lossless.with_buffer_size(256).with_history_size(1)
    } else if name == ACTIVE_CORRECTION.name() {
        // Latest value with history: a restarted learner resumes from it.
        TopicOptions::latest()
    } else if name == ACTIVE_IDENTIFICATION.name() {
        // The latest chunks, with history: the relay never waits.
        TopicOptions::latest()
            .with_buffer_size(ACTIVE_IDENTIFICATION_CHUNKS)
            .with_history_size(ACTIVE_IDENTIFICATION_CHUNKS)
    } else if name == SETPOINT.name() {
        // A whole period of samples may queue while the learner updates.
        control_to_side.with_buffer_size(8192)
    } else if [PERIOD.name(), MISSION_STATUS.name()].contains(&name) {
        control_to_side.with_buffer_size(256)
    } else if [
        CORRECTION.name(),
        LEARNER_STATUS.name(),
        IDENTIFICATION.name(),
    ]
    .contains(&name)
    {
        // From the learner: it may wait for its consumers, the loop never does.
        lossless.with_buffer_size(256)
    } else {
        match clock {
            ClockMode::Lockstep => lossless.with_buffer_size(64),
            ClockMode::RealTime => TopicOptions::default()
                .with_overflow(Overflow::Overwrite)
                .with_buffer_size(8),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lockstep_never_loses_and_the_real_time_loop_never_waits_for_a_side_consumer() {
        let blocking = |o: TopicOptions| matches!(o.overflow, Overflow::Block { .. });
        assert!(blocking(options(COMMAND, ClockMode::Lockstep)));
        assert!(!blocking(options(COMMAND, ClockMode::RealTime)));
        for topic in [SETPOINT.name(), PERIOD.name(), MISSION_STATUS.name()] {
            assert!(blocking(options_by_name(topic, ClockMode::Lockstep)));
            let rt = options_by_name(topic, ClockMode::RealTime);
            assert_eq!(rt.overflow, Overflow::Drop, "{topic}");
        }
        for clock in [ClockMode::Lockstep, ClockMode::RealTime] {
            assert!(blocking(options(LEARNER_STATUS, clock)));
            assert!(blocking(options(CORRECTION, clock)));
            assert!(blocking(options(IDENTIFICATION, clock)));
            assert!(blocking(options(OPERATOR, clock)));
            assert_eq!(options(ACTIVE_CORRECTION, clock), TopicOptions::latest());
            let relay = options(ACTIVE_IDENTIFICATION, clock);
            assert_eq!(relay.overflow, Overflow::Overwrite);
            assert_eq!(relay.history_size, ACTIVE_IDENTIFICATION_CHUNKS);
        }
    }
}
