//! The failures of the transport, one enum for the whole domain.

use std::time::Duration;

/// Result alias of the transport crate.
pub type Result<T, E = TransportError> = std::result::Result<T, E>;

/// What can go wrong while talking to the other processes.
///
/// Every message is one line and names the topic involved, so it can be shown
/// to a user as is.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// A prefix, process or topic name is not usable in a service name.
    #[error("invalid name '{name}': {reason}")]
    InvalidName {
        /// The offending name.
        name: String,
        /// Why it was refused.
        reason: &'static str,
    },
    /// A live process of another program already runs under this node name:
    /// two runs (or two copies of one service) would share a prefix.
    #[error("'{name}' is already running (pid {pid}): another run uses this prefix; stop it or choose another prefix")]
    NameInUse {
        /// Node name (`{prefix}/{process}`).
        name: String,
        /// The process that holds it.
        pid: i32,
    },
    /// The iceoryx2 node of this process could not be created.
    #[error("cannot create the iceoryx2 node '{name}': {detail}")]
    Node {
        /// Node name (`{prefix}/{process}`).
        name: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// The service exists with a different message layout (type name, size or
    /// alignment): the processes were built from different sources.
    #[error(
        "topic '{topic}': message type {type_name} ({size} bytes) does not match the running \
         service; rebuild all processes from the same source"
    )]
    IncompatibleTypes {
        /// Topic name (without prefix).
        topic: String,
        /// Rust type this process tried to use.
        type_name: &'static str,
        /// Its size, bytes.
        size: usize,
    },
    /// The service exists with settings this process cannot accept (overflow
    /// behaviour, or fewer ports/buffer/history than requested).
    #[error("topic '{topic}': settings incompatible with the running service: {detail}")]
    IncompatibleSettings {
        /// Topic name (without prefix).
        topic: String,
        /// Which setting.
        detail: String,
    },
    /// The service could not be opened or created for another reason.
    #[error("topic '{topic}': cannot open or create the service: {detail}")]
    Service {
        /// Topic name (without prefix).
        topic: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// A port (publisher, subscriber, notifier, listener) could not be created,
    /// typically because the service's port limit is reached.
    #[error("topic '{topic}': cannot create the {port}: {detail}")]
    Port {
        /// Topic name (without prefix).
        topic: String,
        /// Which kind of port.
        port: &'static str,
        /// iceoryx2's reason.
        detail: String,
    },
    /// A sample could not be loaned, sent or announced.
    #[error("topic '{topic}': send failed: {detail}")]
    Send {
        /// Topic name (without prefix).
        topic: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// A subscriber's buffer stayed full for the whole backpressure timeout of
    /// [`crate::Overflow::Block`]; the sample was not delivered to it.
    #[error("topic '{topic}': a subscriber did not drain its full buffer within {timeout:?}; sample not delivered to it")]
    Backpressure {
        /// Topic name (without prefix).
        topic: String,
        /// The publisher's backpressure timeout.
        timeout: Duration,
    },
    /// With [`crate::Overflow::Block`], a sample did not reach every subscriber:
    /// one had a full buffer and had not connected yet (it has not received
    /// since this publisher appeared), so iceoryx2 could not wait for it.
    #[error("topic '{topic}': sample reached {delivered} of {expected} subscribers (a subscriber's buffer was full before it connected)")]
    Undelivered {
        /// Topic name (without prefix).
        topic: String,
        /// Subscribers that received the sample.
        delivered: usize,
        /// Subscribers connected to the topic when it was sent.
        expected: usize,
    },
    /// A sample or notification could not be received.
    #[error("topic '{topic}': receive failed: {detail}")]
    Receive {
        /// Topic name (without prefix).
        topic: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// The wait set could not be created, attached to or waited on.
    #[error("waiter: {detail}")]
    Wait {
        /// iceoryx2's reason.
        detail: String,
    },
    /// [`crate::Waiter::wait_for`] saw no accepted sample within its timeout.
    #[error("topic '{topic}': no awaited sample within {timeout:?}")]
    TimedOut {
        /// Topic name (without prefix).
        topic: String,
        /// How long it waited.
        timeout: Duration,
    },
    /// SIGINT or SIGTERM was received while an operation was blocked.
    #[error("shutdown requested (SIGINT/SIGTERM)")]
    Shutdown,
    /// Stale resources of dead nodes could not be listed or removed.
    #[error("stale-resource cleanup failed: {detail}")]
    Cleanup {
        /// iceoryx2's reason.
        detail: String,
    },
}
