//! Helpers shared by the integration tests.

// Not every test binary uses every helper.
#![allow(dead_code)]

use quad_ilc_transport::{
    Key, Message, Publisher, Reactor, Subscriber, Topic, TopicOptions, Transport, Waiter,
};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

/// A service prefix no other test (in this or another test process) uses.
pub fn unique_prefix(test: &str) -> String {
    static COUNTER: AtomicUsize = AtomicUsize::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    format!("qilc-test-{}-{n}/{test}", std::process::id())
}

/// The process `name` on a fresh prefix for `test`.
pub fn process(name: &str, test: &str) -> Transport {
    Transport::new(name, &unique_prefix(test)).unwrap()
}

/// Two processes, `a` and `b`, on one fresh prefix for `test`.
pub fn two_processes(test: &str, a: &str, b: &str) -> (Transport, Transport) {
    let prefix = unique_prefix(test);
    (
        Transport::new(a, &prefix).unwrap(),
        Transport::new(b, &prefix).unwrap(),
    )
}

/// A subscriber of `topic` with the default options.
pub fn open_subscriber<T: Message>(transport: &Transport, topic: Topic<T>) -> Subscriber<T> {
    transport
        .subscriber(topic, TopicOptions::default())
        .unwrap()
}

/// A publisher of `topic` with the default options.
pub fn open_publisher<T: Message>(transport: &Transport, topic: Topic<T>) -> Publisher<T> {
    transport.publisher(topic, TopicOptions::default()).unwrap()
}

/// A process of its own test prefix subscribed to one topic (default
/// options), with a reactor for its waiters.
pub struct Listening<T: Message> {
    // Dropped in this order: the ports before the node.
    /// The subscriber.
    pub sub: Subscriber<T>,
    /// The reactor for its waiters.
    pub reactor: Reactor,
    /// The process's transport.
    pub transport: Transport,
}

impl<T: Message> Listening<T> {
    /// `process` on a fresh prefix for `test`, subscribed to `topic`.
    pub fn new(process: &str, test: &str, topic: Topic<T>) -> Self {
        Self::with_options(process, test, topic, TopicOptions::default())
    }

    /// The same with the subscriber's options `opts`.
    pub fn with_options(process: &str, test: &str, topic: Topic<T>, opts: TopicOptions) -> Self {
        let transport = self::process(process, test);
        let sub = transport.subscriber(topic, opts).unwrap();
        let reactor = transport.reactor().unwrap();
        Self {
            sub,
            reactor,
            transport,
        }
    }

    /// The prefix of the process.
    pub fn prefix(&self) -> String {
        self.transport.prefix().to_owned()
    }

    /// A waiter with the subscriber attached, and its key.
    pub fn waiter(&self) -> (Waiter<'_, '_>, Key) {
        let mut waiter = self.reactor.waiter();
        let key = waiter.attach(&self.sub).unwrap();
        (waiter, key)
    }

    /// A waiter with the subscriber attached with `deadline`, and its key.
    pub fn waiter_with_deadline(&self, deadline: Duration) -> (Waiter<'_, '_>, Key) {
        let mut waiter = self.reactor.waiter();
        let key = waiter.attach_with_deadline(&self.sub, deadline).unwrap();
        (waiter, key)
    }
}
