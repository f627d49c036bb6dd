//! Helpers shared by the integration tests.

// Not every test binary uses every helper.
#![allow(dead_code)]

use quad_ilc_transport::{Message, Publisher, Subscriber, Topic, TopicOptions, Transport};
use std::sync::atomic::{AtomicUsize, Ordering};

/// A service prefix no other test (in this or another test process) uses.
pub fn unique_prefix(test: &str) -> String {
    static COUNTER: AtomicUsize = AtomicUsize::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    format!("qilc-test-{}-{n}/{test}", std::process::id())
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
