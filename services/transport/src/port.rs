//! Typed topic ports: a publisher with its notifier, a subscriber with its
//! listener.

use crate::error::{Result, TransportError};
use crate::signal;
use crate::topic::{Overflow, TopicOptions};
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::{publisher, subscriber, BackpressureAction, BackpressureInfo, SendError};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use std::fmt::Debug;
use std::time::Duration;

/// Event id of "a sample was sent".
pub(crate) const EVENT_SAMPLE: EventId = EventId::new(0);
/// Event id emitted by iceoryx2 when a publisher's notifier is dropped.
pub(crate) const EVENT_PUBLISHER_LEFT: EventId = EventId::new(1);
/// Event id emitted by iceoryx2 when a dead publisher's node is cleaned up.
pub(crate) const EVENT_PUBLISHER_DIED: EventId = EventId::new(2);
/// Event id emitted by iceoryx2 when a publisher's notifier is created. Waking
/// on it lets a blocked subscriber connect to the new publisher's data segment
/// at once; otherwise samples of a publisher that sends and exits before the
/// subscriber's next `receive` are lost with its segment.
pub(crate) const EVENT_PUBLISHER_JOINED: EventId = EventId::new(3);

/// A sample type that can travel on a topic: plain `#[repr(C)]` data with a
/// [`ZeroCopySend`] derive and a versioned `#[type_name]` (see
/// `quad_ilc_core::msg`). Blanket-implemented.
pub trait Message: ZeroCopySend + Copy + Debug + 'static {}

impl<T: ZeroCopySend + Copy + Debug + 'static> Message for T {}

/// Sends samples of type `T` on one topic and wakes its subscribers.
pub struct Publisher<T: Message> {
    topic: String,
    service: publish_subscribe::PortFactory<ipc::Service, T, ()>,
    publisher: publisher::Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    overflow: Overflow,
    /// Samples a full subscriber did not get ([`Overflow::Drop`]).
    dropped: std::sync::atomic::AtomicU64,
}

impl<T: Message> Debug for Publisher<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Publisher")
            .field("topic", &self.topic)
            .field("type", &std::any::type_name::<T>())
            .field("overflow", &self.overflow)
            .finish()
    }
}

pub(crate) fn new_publisher<T: Message>(
    topic: &str,
    service: publish_subscribe::PortFactory<ipc::Service, T, ()>,
    event: &event::PortFactory<ipc::Service>,
    overflow: Overflow,
) -> Result<Publisher<T>> {
    let port_error = |port, detail: String| TransportError::Port {
        topic: topic.to_owned(),
        port,
        detail,
    };
    let builder = service.publisher_builder().max_loaned_samples(1);
    let builder = match overflow {
        Overflow::Overwrite => builder,
        Overflow::Drop => builder.backpressure_strategy(BackpressureStrategy::DiscardData),
        Overflow::Block { timeout } => builder
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(move |info: &BackpressureInfo| {
                // Bounded retry: a subscriber that is dead or wedged must not
                // hang the publisher forever; a shutdown request aborts too.
                if info.elapsed_time >= timeout || signal::shutdown_requested() {
                    BackpressureAction::DiscardDataAndFail
                } else {
                    BackpressureAction::Retry
                }
            }),
    };
    let publisher = builder
        .create()
        .map_err(|e| port_error("publisher", format!("{e:?}")))?;
    // Open the connections to the existing subscribers now; creating the
    // notifier below then wakes their waiters, which connect the receiving
    // side. Until a subscriber has connected, iceoryx2 drops samples that do
    // not fit its buffer instead of blocking.
    {
        use iceoryx2::port::update_connections::UpdateConnections;
        publisher
            .update_connections()
            .map_err(|e| port_error("publisher", format!("{e:?}")))?;
    }
    let notifier = event
        .notifier_builder()
        .default_event_id(EVENT_SAMPLE)
        .create()
        .map_err(|e| port_error("notifier", format!("{e:?}")))?;
    Ok(Publisher {
        topic: topic.to_owned(),
        service,
        publisher,
        notifier,
        overflow,
        dropped: std::sync::atomic::AtomicU64::new(0),
    })
}

impl<T: Message> Publisher<T> {
    /// Copies `value` into a loaned shared-memory slot, delivers it to every
    /// subscriber and wakes them. Returns the number of subscribers reached.
    ///
    /// With [`Overflow::Block`] this waits while a subscriber's buffer is full
    /// and fails with [`TransportError::Backpressure`] after the timeout
    /// ([`TransportError::Shutdown`] if SIGINT/SIGTERM arrived meanwhile).
    ///
    /// A subscriber whose buffer is full before it has connected (it has not
    /// received since this publisher appeared) cannot block the publisher:
    /// with [`Overflow::Block`] that loss is reported as
    /// [`TransportError::Undelivered`].
    pub fn send(&self, value: &T) -> Result<usize> {
        let expected = match self.overflow {
            Overflow::Block { .. } | Overflow::Drop => self.subscriber_count(),
            Overflow::Overwrite => 0,
        };
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| self.send_error(e))?;
        let sample = sample.write_payload(*value);
        let delivered = sample.send().map_err(|e| match e {
            SendError::UnableToDeliver if signal::latched() => TransportError::Shutdown,
            SendError::UnableToDeliver => match self.overflow {
                Overflow::Block { timeout } => TransportError::Backpressure {
                    topic: self.topic.clone(),
                    timeout,
                },
                Overflow::Overwrite | Overflow::Drop => self.send_error(e),
            },
            other => self.send_error(other),
        })?;
        if delivered > 0 {
            self.notifier.notify().map_err(|e| self.send_error(e))?;
        }
        if delivered < expected && self.overflow == Overflow::Drop {
            self.dropped.fetch_add(
                (expected - delivered) as u64,
                std::sync::atomic::Ordering::Relaxed,
            );
        } else if delivered < expected {
            return Err(TransportError::Undelivered {
                topic: self.topic.clone(),
                delivered,
                expected,
            });
        }
        Ok(delivered)
    }

    /// Connects subscribers that appeared since the last `send` and hands them
    /// the history (a `send` does this implicitly).
    pub fn update_connections(&self) -> Result<()> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.publisher
            .update_connections()
            .map_err(|e| self.send_error(e))
    }

    /// With [`Overflow::Drop`]: how many (sample, subscriber) deliveries were
    /// dropped on full buffers so far; 0 otherwise.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Subscribers currently connected to the topic (all processes).
    pub fn subscriber_count(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }

    /// The topic name (without prefix).
    pub fn topic(&self) -> &str {
        &self.topic
    }

    fn send_error(&self, e: impl Debug) -> TransportError {
        TransportError::Send {
            topic: self.topic.clone(),
            detail: format!("{e:?}"),
        }
    }
}

/// Receives samples of type `T` from one topic; its listener wakes a
/// [`Waiter`](crate::Waiter).
///
/// A *polled* subscriber ([`Transport::polled_subscriber`](crate::Transport::polled_subscriber))
/// has no listener: publishers do not wake it (nor pay a system call for
/// it), and its owner reads it at its own cadence.
pub struct Subscriber<T: Message> {
    topic: String,
    service: publish_subscribe::PortFactory<ipc::Service, T, ()>,
    subscriber: subscriber::Subscriber<ipc::Service, T, ()>,
    listener: Option<Listener<ipc::Service>>,
}

impl<T: Message> Debug for Subscriber<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Subscriber")
            .field("topic", &self.topic)
            .field("type", &std::any::type_name::<T>())
            .field("buffer_size", &self.subscriber.buffer_size())
            .field("polled", &self.listener.is_none())
            .finish()
    }
}

pub(crate) fn new_subscriber<T: Message>(
    topic: &str,
    service: publish_subscribe::PortFactory<ipc::Service, T, ()>,
    event: &event::PortFactory<ipc::Service>,
    opts: &TopicOptions,
    notified: bool,
) -> Result<Subscriber<T>> {
    let port_error = |port, detail: String| TransportError::Port {
        topic: topic.to_owned(),
        port,
        detail,
    };
    let subscriber = service
        .subscriber_builder()
        .buffer_size(opts.buffer_size)
        .history_request(opts.history_size)
        .create()
        .map_err(|e| port_error("subscriber", format!("{e:?}")))?;
    let listener = notified
        .then(|| {
            event
                .listener_builder()
                .create()
                .map_err(|e| port_error("listener", format!("{e:?}")))
        })
        .transpose()?;
    Ok(Subscriber {
        topic: topic.to_owned(),
        service,
        subscriber,
        listener,
    })
}

impl<T: Message> Subscriber<T> {
    /// The oldest unread sample, copied out of shared memory, or `None`.
    pub fn try_recv(&self) -> Result<Option<T>> {
        match self.subscriber.receive() {
            Ok(Some(sample)) => Ok(Some(*sample.payload())),
            Ok(None) => Ok(None),
            Err(e) => Err(self.receive_error(e)),
        }
    }

    /// Reads every unread sample and returns the newest, or `None`.
    pub fn recv_latest(&self) -> Result<Option<T>> {
        let mut latest = None;
        while let Some(value) = self.try_recv()? {
            latest = Some(value);
        }
        Ok(latest)
    }

    /// True if a sample is waiting (does not consume it).
    pub fn has_pending(&self) -> Result<bool> {
        self.subscriber
            .has_samples()
            .map_err(|e| self.receive_error(e))
    }

    /// Publishers currently connected to the topic (all processes).
    pub fn publisher_count(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }

    /// The listener woken by every `send` on this topic, for attaching to a
    /// raw iceoryx2 `WaitSet` (`None` for a polled subscriber). Drain it with
    /// `try_wait` after each wake-up.
    pub fn listener(&self) -> Option<&Listener<ipc::Service>> {
        self.listener.as_ref()
    }

    /// True for a polled subscriber (no listener; never wakes a waiter).
    pub fn is_polled(&self) -> bool {
        self.listener.is_none()
    }

    /// The topic name (without prefix).
    pub fn topic(&self) -> &str {
        &self.topic
    }

    fn receive_error(&self, e: impl Debug) -> TransportError {
        TransportError::Receive {
            topic: self.topic.clone(),
            detail: format!("{e:?}"),
        }
    }
}

impl<T: Message> Subscriber<T> {
    /// Empties the listener, after blocking in it for up to `block` if given:
    /// how many event ids it held (an interrupted wait counts as one), and
    /// whether a publisher left or died meanwhile.
    fn empty(&self, block: Option<Duration>) -> Result<(u64, bool)> {
        let Some(listener) = &self.listener else {
            return Ok((0, false));
        };
        let mut publisher_left = false;
        let seen = |activation: iceoryx2::port::EventActivation| {
            if activation.id == EVENT_PUBLISHER_LEFT || activation.id == EVENT_PUBLISHER_DIED {
                publisher_left = true;
            }
        };
        let result = match block {
            None => listener.try_wait(seen),
            Some(timeout) => listener.timed_wait(seen, timeout),
        };
        match result {
            Ok(events) => Ok((events, publisher_left)),
            Err(ListenerWaitError::InterruptSignal) => Ok((1, publisher_left)),
            Err(e) => Err(self.receive_error(e)),
        }
    }
}

/// What a [`Waiter`](crate::Waiter) needs from a subscriber, independent of `T`.
pub(crate) trait Attachable {
    fn listener(&self) -> Option<&Listener<ipc::Service>>;
    fn has_pending(&self) -> Result<bool>;
    /// Empties the listener: how many event ids it held, and whether a
    /// publisher left or died meanwhile.
    fn drain(&self) -> Result<(u64, bool)>;
    /// Blocks in the listener itself for at most `timeout` (one receive, no
    /// wait set), then empties it: what [`Attachable::drain`] returns.
    fn block(&self, timeout: Duration) -> Result<(u64, bool)>;
    fn topic(&self) -> &str;
}

impl<T: Message> Attachable for Subscriber<T> {
    fn listener(&self) -> Option<&Listener<ipc::Service>> {
        self.listener.as_ref()
    }

    fn has_pending(&self) -> Result<bool> {
        Subscriber::has_pending(self)
    }

    fn drain(&self) -> Result<(u64, bool)> {
        self.empty(None)
    }

    fn block(&self, timeout: Duration) -> Result<(u64, bool)> {
        self.empty(Some(timeout))
    }

    fn topic(&self) -> &str {
        &self.topic
    }
}
