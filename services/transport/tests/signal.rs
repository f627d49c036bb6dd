//! SIGTERM ends a wait through the one shutdown path. Alone in its test binary:
//! the shutdown state is process-wide and stays set once requested.

mod common;

use common::open_subscriber;
use nix::sys::signal::{raise, Signal};
use quad_ilc_core::msg::Command;
use quad_ilc_transport::{shutdown_requested, Topic, Transport};
use std::time::Duration;

/// The `command` topic.
const COMMAND: Topic<Command> = Topic::new("command");

#[test]
fn sigterm_ends_the_wait_with_shutdown() {
    let prefix = format!("qilc-test-{}/signal", std::process::id());
    // Creating the transport installs the handlers: without them the SIGTERM
    // below would kill this test process.
    let transport = Transport::new("controller", &prefix).unwrap();
    let commands = open_subscriber(&transport, COMMAND);
    let reactor = transport.reactor().unwrap();
    let mut waiter = reactor.waiter();
    waiter.attach(&commands).unwrap();
    waiter.interval(Duration::from_secs(60)).unwrap();
    assert!(!shutdown_requested());

    raise(Signal::SIGTERM).unwrap();

    let wake = waiter.wait(Duration::from_secs(10)).unwrap();
    assert!(wake.shutdown(), "{wake:?}");
    assert!(shutdown_requested(), "the request stays latched");
    assert!(waiter.wait(Duration::from_secs(10)).unwrap().shutdown());
}
