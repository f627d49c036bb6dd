//! What a topic is: a name with its message type, and its settings.

use std::fmt::Debug;
use std::marker::PhantomData;
use std::time::Duration;

/// A topic: its name (the iceoryx2 service is `"{prefix}/{name}"`) and the
/// type of its messages, together, so a port's type is inferred from the
/// topic and a topic cannot be opened with the wrong type.
///
/// ```
/// use quad_ilc_core::msg::Command;
/// use quad_ilc_transport::Topic;
/// const COMMAND: Topic<Command> = Topic::new("command");
/// assert_eq!(COMMAND.name(), "command");
/// ```
pub struct Topic<T> {
    name: &'static str,
    message: PhantomData<fn() -> T>,
}

impl<T> Topic<T> {
    /// The topic `name` carrying `T`.
    pub const fn new(name: &'static str) -> Self {
        Self {
            name,
            message: PhantomData,
        }
    }

    /// The topic name (without prefix).
    pub const fn name(&self) -> &'static str {
        self.name
    }
}

impl<T> Clone for Topic<T> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<T> Copy for Topic<T> {}

impl<T> PartialEq for Topic<T> {
    fn eq(&self, other: &Self) -> bool {
        self.name == other.name
    }
}

impl<T> Eq for Topic<T> {}

impl<T> Debug for Topic<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Topic")
            .field("name", &self.name)
            .field("type", &std::any::type_name::<T>())
            .finish()
    }
}

/// What a publisher does when a subscriber's buffer is full.
///
/// This is a property of the service: every process opening a topic must use
/// the same variant (the `timeout` of [`Overflow::Block`] is local and may
/// differ), otherwise opening fails with
/// [`TransportError::IncompatibleSettings`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Overflow {
    /// Never lose a sample silently: the publisher waits for the subscriber to
    /// consume, for at most `timeout`, then [`Publisher::send`] fails with
    /// [`TransportError::Backpressure`] (the sample is not delivered to that
    /// subscriber). What lockstep runs need.
    Block {
        /// Longest time one `send` waits for a full subscriber, typically
        /// 0.1–2 s (a dead subscriber keeps its full buffer until cleaned up).
        timeout: Duration,
    },
    /// The oldest unread sample is overwritten: latest-value semantics for
    /// real-time streams where a late sample is worthless.
    Overwrite,
    /// Never wait: a subscriber whose buffer is full does not get the sample
    /// (the others do), and the publisher counts it
    /// ([`crate::Publisher::dropped`]). For real-time streams from the
    /// control path to side consumers (the learner, the recorder): a stalled
    /// consumer loses the newest samples and sees the gap; the control loop
    /// never waits for it. Compatible with [`Overflow::Block`] on one service.
    Drop,
}

impl Overflow {
    /// Blocking with a 1 s backpressure timeout.
    pub const BLOCK: Overflow = Overflow::Block {
        timeout: Duration::from_secs(1),
    };
}

/// Settings of one topic.
///
/// Both ends open the topic with open-or-create semantics, so whichever
/// process starts first creates it with its settings and later ones must be
/// compatible: the same [`Overflow`] variant and at most the existing buffer
/// size, history and port counts. Use one constant per topic in all processes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicOptions {
    /// Samples a subscriber can queue before [`Overflow`] applies, ≥ 1
    /// (typically 4–64).
    pub buffer_size: usize,
    /// Most recent samples kept for subscribers that connect late, ≤
    /// `buffer_size`. They are handed over at the publisher's next `send`.
    pub history_size: usize,
    /// Publishers the topic supports at most.
    pub max_publishers: usize,
    /// Subscribers the topic supports at most.
    pub max_subscribers: usize,
    /// Processes (nodes) that may open the topic at most.
    pub max_nodes: usize,
    /// Behaviour when a subscriber's buffer is full.
    pub overflow: Overflow,
}

impl Default for TopicOptions {
    /// No silent loss ([`Overflow::BLOCK`]), a buffer of 16, no history,
    /// 2 publishers, 8 subscribers, 16 nodes.
    fn default() -> Self {
        Self {
            buffer_size: 16,
            history_size: 0,
            max_publishers: 2,
            max_subscribers: 8,
            max_nodes: 16,
            overflow: Overflow::BLOCK,
        }
    }
}

impl TopicOptions {
    /// Latest-value stream: [`Overflow::Overwrite`] with a buffer of 1 and the
    /// last sample kept for late subscribers.
    pub fn latest() -> Self {
        Self {
            buffer_size: 1,
            history_size: 1,
            overflow: Overflow::Overwrite,
            ..Self::default()
        }
    }

    /// The same options with another buffer size.
    pub fn with_buffer_size(self, buffer_size: usize) -> Self {
        Self {
            buffer_size,
            ..self
        }
    }

    /// The same options with another history size.
    pub fn with_history_size(self, history_size: usize) -> Self {
        Self {
            history_size,
            ..self
        }
    }

    /// The same options with another overflow behaviour.
    pub fn with_overflow(self, overflow: Overflow) -> Self {
        Self { overflow, ..self }
    }
}
