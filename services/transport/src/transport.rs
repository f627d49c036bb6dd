//! The per-process node: the factory of ports and wait sets.

use crate::error::{Result, TransportError};
use crate::port::{self, Message, Publisher, Subscriber};
use crate::signal;
use crate::topic::{Overflow, Topic, TopicOptions};
use crate::waiter::Reactor;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::{event, publish_subscribe};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Suffix of the event service paired with each topic.
const EVENT_SUFFIX: &str = ".event";

/// The iceoryx2 node of one process, and the factory of its ports.
///
/// Creating it removes the stale resources of dead nodes (processes killed
/// without cleanup) and installs the SIGINT/SIGTERM handlers. Dropping it
/// (after its ports) releases everything this process created.
pub struct Transport {
    node: Node<ipc::Service>,
    prefix: String,
    process_name: String,
    stop: Arc<AtomicBool>,
}

impl std::fmt::Debug for Transport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Transport")
            .field("prefix", &self.prefix)
            .field("process_name", &self.process_name)
            .field("node_id", self.node.id())
            .finish()
    }
}

/// iceoryx2's own log: errors only (its "no config file" notice at every start
/// is noise here); `IOX2_LOG_LEVEL` overrides.
pub(crate) fn quiet_iceoryx_log() {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
}

impl Transport {
    /// Creates the node `"{prefix}/{process_name}"`.
    ///
    /// `prefix` namespaces every service of this launch (e.g. `"quad-ilc"`,
    /// or a unique one per test); `process_name` identifies the process in
    /// `iox2 node list` and in [`cleanup_stale`](crate::cleanup_stale).
    pub fn new(process_name: &str, prefix: &str) -> Result<Self> {
        quiet_iceoryx_log();
        check_name(prefix)?;
        check_name(process_name)?;
        let full_name = format!("{prefix}/{process_name}");
        let node_name = NodeName::new(&full_name).map_err(|_| TransportError::InvalidName {
            name: full_name.clone(),
            reason: "not a valid iceoryx2 node name (too long?)",
        })?;
        // A second copy of this process on the prefix would consume its
        // samples and break both runs: refused (another process's live node
        // of the same name; dead ones are cleaned below).
        let me = std::process::id() as i32;
        if let Some(other) = crate::cleanup::live_nodes(prefix)?
            .into_iter()
            .find(|n| n.name == process_name && n.pid.is_some_and(|p| p != me))
        {
            return Err(TransportError::NameInUse {
                name: full_name,
                pid: other.pid.unwrap_or_default(),
            });
        }
        let node = NodeBuilder::new()
            .name(&node_name)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(|e| TransportError::Node {
                name: full_name.clone(),
                detail: format!("{e:?}"),
            })?;
        // Installs iceoryx2's SIGINT/SIGTERM handlers now rather than at the
        // first wait, so a signal arriving during start-up is not fatal.
        signal::shutdown_requested();
        // Timed waits (deadlines, timeouts) not deferred by the kernel's
        // default 50 µs slack.
        crate::pacer::minimal_timer_slack();
        let cleanup = node.try_cleanup_dead_nodes();
        if cleanup.cleanups > 0 || cleanup.failed_cleanups > 0 {
            tracing::info!(
                node = %full_name,
                removed = cleanup.cleanups,
                failed = cleanup.failed_cleanups,
                "removed stale resources of dead iceoryx2 nodes"
            );
        }
        tracing::debug!(node = %full_name, "iceoryx2 node created");
        Ok(Self {
            node,
            prefix: prefix.to_owned(),
            process_name: process_name.to_owned(),
            stop: Arc::new(AtomicBool::new(false)),
        })
    }

    /// The prefix of all service names of this transport.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The process name given to [`Transport::new`].
    pub fn process_name(&self) -> &str {
        &self.process_name
    }

    /// The full iceoryx2 service name of `topic`: `"{prefix}/{topic}"`.
    pub fn service_name(&self, topic: &str) -> String {
        format!("{}/{}", self.prefix, topic)
    }

    /// The underlying iceoryx2 node, for what this crate does not wrap.
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    /// Opens (or creates) `topic` and a publisher on it.
    pub fn publisher<T: Message>(
        &self,
        topic: Topic<T>,
        opts: TopicOptions,
    ) -> Result<Publisher<T>> {
        let (service, event) = self.open_topic::<T>(topic.name(), &opts)?;
        port::new_publisher(topic.name(), service, &event, opts.overflow)
    }

    /// Opens (or creates) `topic` and a subscriber on it.
    pub fn subscriber<T: Message>(
        &self,
        topic: Topic<T>,
        opts: TopicOptions,
    ) -> Result<Subscriber<T>> {
        let (service, event) = self.open_topic::<T>(topic.name(), &opts)?;
        port::new_subscriber(topic.name(), service, &event, &opts, true)
    }

    /// Opens (or creates) `topic` and a *polled* subscriber on it: one
    /// without a listener, so no publish wakes this process or costs its
    /// publisher a notification. Read it at your own cadence (e.g. on a
    /// [`Pacer`](crate::Pacer) tick), with a buffer that holds what arrives
    /// between two reads; it cannot be attached to a
    /// [`Waiter`](crate::Waiter). For side consumers (recorder, learner,
    /// observer's view of the commands) off the critical path.
    pub fn polled_subscriber<T: Message>(
        &self,
        topic: Topic<T>,
        opts: TopicOptions,
    ) -> Result<Subscriber<T>> {
        let (service, event) = self.open_topic::<T>(topic.name(), &opts)?;
        port::new_subscriber(topic.name(), service, &event, &opts, false)
    }

    /// Subscribers of `topic` right now, without creating it: `None` while no
    /// process has created it (or it has another message type).
    pub fn subscriber_count<T: Message>(&self, topic: Topic<T>) -> Option<usize> {
        let name = ServiceName::new(&self.service_name(topic.name())).ok()?;
        let service = self
            .node
            .service_builder(&name)
            .publish_subscribe::<T>()
            .open()
            .ok()?;
        Some(service.dynamic_config().number_of_subscribers())
    }

    /// A fresh wait set, to build [`Waiter`](crate::Waiter)s on. Its waiters
    /// also report [`Wake::shutdown`](crate::Wake::shutdown) once
    /// [`StopHandle::stop`] was called on this transport's handle.
    pub fn reactor(&self) -> Result<Reactor> {
        Reactor::with_stop(self.stop.clone())
    }

    /// A handle that stops this transport's loops as SIGTERM would, without a
    /// signal (a test driving a service's `run` in a thread stops it so).
    pub fn stop_handle(&self) -> StopHandle {
        StopHandle(self.stop.clone())
    }

    fn open_topic<T: Message>(
        &self,
        topic: &str,
        opts: &TopicOptions,
    ) -> Result<(
        publish_subscribe::PortFactory<ipc::Service, T, ()>,
        event::PortFactory<ipc::Service>,
    )> {
        check_name(topic)?;
        check_options(topic, opts)?;
        let data_name = self.service_name(topic);
        let event_name = format!("{data_name}{EVENT_SUFFIX}");
        let service = self
            .node
            .service_builder(&to_service_name(&data_name)?)
            .publish_subscribe::<T>()
            .subscriber_max_buffer_size(opts.buffer_size)
            .history_size(opts.history_size)
            .max_publishers(opts.max_publishers)
            .max_subscribers(opts.max_subscribers)
            .max_nodes(opts.max_nodes)
            .enable_safe_overflow(matches!(opts.overflow, Overflow::Overwrite))
            .open_or_create()
            .map_err(|e| pubsub_error::<T>(topic, e))?;
        let event = self
            .node
            .service_builder(&to_service_name(&event_name)?)
            .event()
            .max_notifiers(opts.max_publishers)
            .max_listeners(opts.max_subscribers)
            .max_nodes(opts.max_nodes)
            .notifier_created_event(port::EVENT_PUBLISHER_JOINED)
            .notifier_dropped_event(port::EVENT_PUBLISHER_LEFT)
            .notifier_dead_event(port::EVENT_PUBLISHER_DIED)
            .open_or_create()
            .map_err(|e| event_error(topic, e))?;
        Ok((service, event))
    }
}

/// Stops the loops of one [`Transport`] (see [`Transport::stop_handle`]).
#[derive(Debug, Clone)]
pub struct StopHandle(Arc<AtomicBool>);

impl Drop for Transport {
    /// Removes what dead nodes left (a launcher killed with SIGKILL cannot
    /// remove its own): the last process of a run to exit leaves nothing behind.
    fn drop(&mut self) {
        let cleanup = self.node.try_cleanup_dead_nodes();
        if cleanup.cleanups > 0 || cleanup.failed_cleanups > 0 {
            tracing::info!(
                prefix = %self.prefix,
                removed = cleanup.cleanups,
                failed = cleanup.failed_cleanups,
                "removed stale resources of dead iceoryx2 nodes on the way out"
            );
        }
    }
}

impl StopHandle {
    /// Every waiter of the transport reports shutdown from its next pass on
    /// (at the latest when its current wait times out).
    pub fn stop(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    /// True once [`StopHandle::stop`] was called.
    pub fn is_stopped(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// Refuses names that would make confusing or invalid service names.
fn check_name(name: &str) -> Result<()> {
    let reason = if name.is_empty() {
        "must not be empty"
    } else if name.starts_with('/') || name.ends_with('/') {
        "must not start or end with '/'"
    } else if !name.bytes().all(|b| b.is_ascii_graphic()) {
        "must be printable ASCII without spaces"
    } else {
        return Ok(());
    };
    Err(TransportError::InvalidName {
        name: name.to_owned(),
        reason,
    })
}

fn check_options(topic: &str, opts: &TopicOptions) -> Result<()> {
    let problem = if opts.buffer_size == 0 {
        "buffer_size must be at least 1"
    } else if opts.max_publishers == 0 || opts.max_subscribers == 0 || opts.max_nodes == 0 {
        "max_publishers, max_subscribers and max_nodes must be at least 1"
    } else if opts.history_size > opts.buffer_size {
        "history_size must not exceed buffer_size"
    } else {
        return Ok(());
    };
    Err(TransportError::IncompatibleSettings {
        topic: topic.to_owned(),
        detail: problem.to_owned(),
    })
}

fn to_service_name(name: &str) -> Result<ServiceName> {
    ServiceName::new(name).map_err(|_| TransportError::InvalidName {
        name: name.to_owned(),
        reason: "not a valid iceoryx2 service name (too long?)",
    })
}

fn pubsub_error<T: Message>(topic: &str, e: PublishSubscribeOpenOrCreateError) -> TransportError {
    use PublishSubscribeOpenError as E;
    let open = match e {
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(open) => open,
        other => {
            return TransportError::Service {
                topic: topic.to_owned(),
                detail: format!("{other:?}"),
            }
        }
    };
    let settings = |detail: &str| TransportError::IncompatibleSettings {
        topic: topic.to_owned(),
        detail: detail.to_owned(),
    };
    match open {
        E::IncompatibleTypes => TransportError::IncompatibleTypes {
            topic: topic.to_owned(),
            type_name: std::any::type_name::<T>(),
            size: std::mem::size_of::<T>(),
        },
        E::IncompatibleOverflowBehavior => {
            settings("the service was created with the other Overflow variant")
        }
        E::DoesNotSupportRequestedMinBufferSize => {
            settings("the service was created with a smaller buffer_size")
        }
        E::DoesNotSupportRequestedMinHistorySize => {
            settings("the service was created with a smaller history_size")
        }
        E::DoesNotSupportRequestedAmountOfPublishers => {
            settings("the service was created with fewer max_publishers")
        }
        E::DoesNotSupportRequestedAmountOfSubscribers => {
            settings("the service was created with fewer max_subscribers")
        }
        E::DoesNotSupportRequestedAmountOfNodes => {
            settings("the service was created with fewer max_nodes")
        }
        E::DoesNotSupportRequestedMinSubscriberBorrowedSamples => {
            settings("the service allows fewer borrowed samples per subscriber")
        }
        E::IncompatibleMessagingPattern | E::IncompatibleAttributes => {
            settings(&format!("{open:?}"))
        }
        other => TransportError::Service {
            topic: topic.to_owned(),
            detail: format!("{other:?}"),
        },
    }
}

fn event_error(topic: &str, e: EventOpenOrCreateError) -> TransportError {
    TransportError::Service {
        topic: format!("{topic}{EVENT_SUFFIX}"),
        detail: format!("{e:?}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_checked() {
        assert!(check_name("quad-ilc").is_ok());
        assert!(check_name("test/run-1").is_ok());
        assert!(check_name("").is_err());
        assert!(check_name("/abs").is_err());
        assert!(check_name("with space").is_err());
    }

    #[test]
    fn options_are_checked() {
        assert!(check_options("t", &TopicOptions::default()).is_ok());
        assert!(check_options("t", &TopicOptions::latest()).is_ok());
        let bad = TopicOptions::default()
            .with_buffer_size(2)
            .with_history_size(3);
        let err = check_options("t", &bad).unwrap_err();
        assert!(err.to_string().contains("topic 't'"));
    }
}
