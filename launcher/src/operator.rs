//! Operator requests to a running mission: the launcher's keys and
//! `quad-ilc ctl`, both published on `operator/command` for the controller.

use anyhow::{bail, Context};
use quad_ilc_core::config::ClockMode;
use quad_ilc_core::mission::{OperatorCommand, Phase};
use quad_ilc_core::msg::{Header, MissionStatus, OperatorRequest};
use quad_ilc_kit::{topic_options, topics};
use quad_ilc_transport::{mono_ns, Publisher, Transport};
use std::io::BufRead;
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// What a key (the first letter of a line) of the launcher's terminal asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    /// A request to the mission.
    Mission(OperatorCommand),
    /// `q`: stop once landed (lands first if airborne).
    Quit,
}

impl Key {
    /// `s` start, `a` abort, `l` land, `q` quit; anything else: none.
    pub fn parse(line: &str) -> Option<Key> {
        match line.trim().chars().next()? {
            's' => Some(Key::Mission(OperatorCommand::Start)),
            'a' => Some(Key::Mission(OperatorCommand::Abort)),
            'l' => Some(Key::Mission(OperatorCommand::Land)),
            'q' => Some(Key::Quit),
            _ => None,
        }
    }
}

/// Reads keys from stdin on a thread of its own (one per line: type the
/// letter and Enter); the channel closes at the end of input.
pub fn keys_from_stdin() -> mpsc::Receiver<Key> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::stdin().lock().lines() {
            let Ok(line) = line else { break };
            if let Some(k) = Key::parse(&line) {
                if tx.send(k).is_err() {
                    break;
                }
            }
        }
    });
    rx
}

/// The publisher of operator requests of one process.
pub struct Operator {
    publisher: Publisher<OperatorRequest>,
    seq: u64,
    start: Instant,
}

impl std::fmt::Debug for Operator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Operator").field("sent", &self.seq).finish()
    }
}

impl Operator {
    /// Opens `operator/command` on `transport`.
    pub fn open(transport: &Transport, clock: ClockMode) -> anyhow::Result<Self> {
        let publisher = transport
            .publisher(topics::OPERATOR, topic_options(topics::OPERATOR, clock))
            .context("opening operator/command")?;
        Ok(Self {
            publisher,
            seq: 0,
            start: Instant::now(),
        })
    }

    /// The number of processes listening (connecting new ones, which get the
    /// latest request from the history).
    pub fn listeners(&self) -> anyhow::Result<usize> {
        self.publisher.update_connections()?;
        Ok(self.publisher.subscriber_count())
    }

    /// Publishes `command`.
    pub fn send(&mut self, command: OperatorCommand) -> anyhow::Result<()> {
        let mut header = Header::new(self.seq, 0, self.start.elapsed().as_secs_f64(), f64::NAN);
        header.publish_mono_ns = mono_ns();
        self.seq += 1;
        self.publisher.send(&OperatorRequest {
            header,
            command: command.code(),
            reserved: 0,
        })?;
        Ok(())
    }
}

/// True if a mission now in `phase` has taken `command`.
pub fn acknowledges(command: OperatorCommand, phase: Phase) -> bool {
    match command {
        OperatorCommand::Start => phase != Phase::Preflight,
        OperatorCommand::Abort => phase == Phase::Abort,
        OperatorCommand::Land => matches!(phase, Phase::Exit | Phase::Land),
        OperatorCommand::None => true,
    }
}

/// `quad-ilc ctl`: sends `command` to the run under `prefix` once its
/// controller listens, and waits for the mission to acknowledge it with a
/// change of phase (start → take-off, abort → abort, land → exit or land);
/// all within `wait`. Returns the phase entered.
///
/// The publisher stays open until then: a request whose publisher is gone
/// before the controller has read it is lost.
pub fn send_once(prefix: &str, command: OperatorCommand, wait: Duration) -> anyhow::Result<Phase> {
    let transport = Transport::new("ctl", prefix).context("opening iceoryx2")?;
    let statuses = transport
        .subscriber::<MissionStatus>(
            topics::MISSION_STATUS,
            topic_options(topics::MISSION_STATUS, ClockMode::RealTime),
        )
        .context("opening mission/status")?;
    let reactor = transport.reactor()?;
    let mut waiter = reactor.waiter();
    waiter.attach(&statuses)?;
    let mut operator = Operator::open(&transport, ClockMode::RealTime)?;
    let deadline = Instant::now() + wait;
    let waited = || format!("waited {:.1} s", wait.as_secs_f64());
    while operator.listeners()? == 0 {
        if Instant::now() >= deadline {
            bail!(
                "no controller of run {prefix} listens on operator/command ({})",
                waited()
            );
        }
        // Connection discovery has no event to wait on: poll it coarsely.
        std::thread::sleep(Duration::from_millis(20));
    }
    operator.send(command)?;
    let mut last_phase = None::<Phase>;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            if command == OperatorCommand::Start && last_phase == Some(Phase::Preflight) {
                bail!(
                    "the mission of run {prefix} took the request but is still in preflight ({}): \
                     it takes off once its checks pass (with mission.require_armed_offboard, once \
                     the vehicle reports armed and offboard, which a flight controller may take \
                     many seconds to allow); give --wait more time",
                    waited()
                );
            }
            bail!(
                "the mission of run {prefix} did not acknowledge {command:?} ({}; it does \
                 not apply in every phase)",
                waited()
            );
        }
        // A process that subscribes later (the vehicle process starts last)
        // gets the request from the history once the publisher connects it:
        // iceoryx2 has no event for a new subscriber, so connect every 50 ms.
        let wake = waiter.wait(left.min(Duration::from_millis(50)))?;
        operator.listeners()?;
        while let Some(s) = statuses.try_recv()? {
            if acknowledges(command, s.phase()) {
                return Ok(s.phase());
            }
            last_phase = Some(s.phase());
        }
        if wake.shutdown() {
            bail!("interrupted");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_the_first_letter_of_a_line() {
        assert_eq!(
            Key::parse("s\n"),
            Some(Key::Mission(OperatorCommand::Start))
        );
        assert_eq!(
            Key::parse(" abort"),
            Some(Key::Mission(OperatorCommand::Abort))
        );
        assert_eq!(Key::parse("l"), Some(Key::Mission(OperatorCommand::Land)));
        assert_eq!(Key::parse("q"), Some(Key::Quit));
        assert_eq!(Key::parse(""), None);
        assert_eq!(Key::parse("x"), None);
    }

    #[test]
    fn each_request_is_acknowledged_by_its_phase() {
        assert!(acknowledges(OperatorCommand::Start, Phase::Takeoff));
        assert!(!acknowledges(OperatorCommand::Start, Phase::Preflight));
        assert!(acknowledges(OperatorCommand::Abort, Phase::Abort));
        assert!(!acknowledges(OperatorCommand::Abort, Phase::Land));
        assert!(acknowledges(OperatorCommand::Land, Phase::Exit));
        assert!(!acknowledges(OperatorCommand::Land, Phase::Hover));
    }
}
