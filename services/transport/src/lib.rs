//! The iceoryx2 glue of quad-ilc: how the processes exchange their samples.
//!
//! Every process (`plant-sim`, `mocap-feed`, `observer`, `controller`,
//! `learner`) owns one [`Transport`], i.e. one iceoryx2 node. A *topic* is a
//! publish-subscribe service carrying one fixed-size [`Message`] type plus a
//! paired event service, so a [`Publisher::send`] both hands the sample over
//! in shared memory (zero copy) and wakes the subscribers blocked in a
//! [`Waiter`]. All service names are `"{prefix}/{topic}"`, so two launches
//! with different prefixes never see each other.
//!
//! Shutdown has one path: SIGINT, SIGTERM and SIGHUP are caught (the handlers are
//! installed by [`Transport::new`]), [`Waiter::wait`] returns a [`Wake`] with
//! [`Wake::shutdown`] set, the process leaves its loop and `Drop` releases the
//! shared memory. Resources of processes that died without `Drop` (kill -9)
//! are removed by the next [`Transport::new`] or by [`cleanup_stale`].
//!
//! ```no_run
//! use quad_ilc_core::msg::{Command, StateEstimate};
//! use quad_ilc_transport::{Reactor, Topic, TopicOptions, Transport};
//! use std::time::Duration;
//!
//! const ESTIMATE: Topic<StateEstimate> = Topic::new("estimate");
//! const COMMAND: Topic<Command> = Topic::new("command");
//!
//! # fn main() -> Result<(), quad_ilc_transport::TransportError> {
//! let transport = Transport::new("controller", "quad-ilc")?;
//! let estimates = transport.subscriber(ESTIMATE, TopicOptions::default())?;
//! let commands = transport.publisher(COMMAND, TopicOptions::default())?;
//!
//! let reactor = transport.reactor()?;
//! let mut waiter = reactor.waiter();
//! let estimate_key = waiter.attach_with_deadline(&estimates, Duration::from_millis(50))?;
//! loop {
//!     let wake = waiter.wait(Duration::from_secs(1))?;
//!     if wake.shutdown() {
//!         break;
//!     }
//!     while let Some(estimate) = estimates.try_recv()? {
//!         let command = Command { header: estimate.header, ..Command::default() };
//!         commands.send(&command)?;
//!     }
//!     if wake.missed_deadline(estimate_key) {
//!         // stale estimate: fly the fallback
//!     }
//! }
//! # Ok(())
//! # }
//! ```
#![warn(missing_docs)]

mod cleanup;
mod error;
mod pacer;
mod port;
mod signal;
mod topic;
mod transport;
mod waiter;

pub use cleanup::{alive_nodes, cleanup_stale, live_nodes, CleanupReport, LiveNode};
pub use error::{Result, TransportError};
pub use pacer::{minimal_timer_slack, Pacer};
pub use port::{Message, Publisher, Subscriber};
pub use signal::{shutdown_requested, signal_exit_code, termination_signal};
pub use topic::{Overflow, Topic, TopicOptions};
pub use transport::{StopHandle, Transport};
pub use waiter::{Key, Reactor, Waiter, Wake, MAX_ATTACHMENTS};

use iceoryx2_bb_posix::clock::{ClockType, Time};

/// The monotonic clock (`CLOCK_MONOTONIC`), ns.
///
/// Unlike [`std::time::Instant`] its value means the same in every process on
/// the machine, so a timestamp written into a sample by one process can be
/// subtracted from `mono_ns()` in another (end-to-end latency). Returns 0 if
/// the clock cannot be read, which the message headers define as "unknown".
pub fn mono_ns() -> u64 {
    Time::now_with_clock(ClockType::Monotonic)
        .map(|t| u64::try_from(t.as_duration().as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mono_ns_is_nonzero_and_never_goes_back() {
        let a = mono_ns();
        let b = mono_ns();
        assert!(a > 0);
        assert!(b >= a);
    }
}
