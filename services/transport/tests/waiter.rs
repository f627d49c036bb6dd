//! `Waiter::wait_for` (the lockstep hand-off), the stop handle, and a stress
//! test of the waiter: a publisher at the maximum rate, a subscriber that must
//! see every sample (issue 13's suspected lost wake-up at 1 kHz).
//!
//! No test asserts how long something took: a lost wake-up shows as a
//! publisher whose blocking `send` gives up (its backpressure timeout) or a
//! subscriber that misses samples.

mod common;

use common::{process, unique_prefix, Listening};
use quad_ilc_core::msg::{Command, Header};
use quad_ilc_transport::{Overflow, Topic, TopicOptions, Transport, TransportError};
use std::time::Duration;

/// The topic of these tests.
const COMMAND: Topic<Command> = Topic::new("command");
/// A second topic, to check that `wait_for` ignores it.
const OTHER: Topic<Command> = Topic::new("other");

/// Bound of every wait that is expected to succeed.
const PATIENCE: Duration = Duration::from_secs(10);

fn command(tick: u64) -> Command {
    Command {
        header: Header::new(tick, tick, 0.0, f64::NAN),
        ..Command::default()
    }
}

fn lossless(buffer: usize) -> TopicOptions {
    TopicOptions::default()
        .with_buffer_size(buffer)
        .with_overflow(Overflow::Block { timeout: PATIENCE })
}

/// A publisher on its own transport in a thread (ports stay on the thread
/// that made them) sending `ticks`, `gap` apart, once `sub` has connected to
/// it. It stays until the returned sender is dropped, so no sample is lost
/// with its segment.
fn spawn_publisher(
    prefix: &str,
    sub: &quad_ilc_transport::Subscriber<Command>,
    buffer: usize,
    ticks: std::ops::Range<u64>,
    gap: Duration,
) -> (
    std::thread::JoinHandle<Result<(), TransportError>>,
    std::sync::mpsc::Sender<()>,
) {
    let (created_tx, created_rx) = std::sync::mpsc::channel();
    let (go_tx, go_rx) = std::sync::mpsc::channel::<()>();
    let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
    let prefix = prefix.to_owned();
    let handle = std::thread::spawn(move || -> Result<(), TransportError> {
        let a = Transport::new("a", &prefix)?;
        let publisher = a.publisher(COMMAND, lossless(buffer))?;
        created_tx.send(()).unwrap();
        go_rx.recv().unwrap();
        for tick in ticks {
            publisher.send(&command(tick))?;
            if !gap.is_zero() {
                std::thread::sleep(gap);
            }
        }
        let _ = done_rx.recv();
        Ok(())
    });
    created_rx.recv().unwrap();
    sub.has_pending().unwrap();
    go_tx.send(()).unwrap();
    (handle, done_tx)
}

#[test]
fn wait_for_skips_rejected_samples_and_returns_the_accepted_one() {
    let prefix = unique_prefix("wait_for");
    let a = Transport::new("a", &prefix).unwrap();
    let b = Transport::new("b", &prefix).unwrap();
    let sub = b.subscriber(COMMAND, lossless(16)).unwrap();
    let other_sub = b.subscriber(OTHER, lossless(16)).unwrap();
    let other = a.publisher(OTHER, lossless(16)).unwrap();
    let reactor = b.reactor().unwrap();
    let mut waiter = reactor.waiter();
    waiter.attach(&sub).unwrap();
    let other_key = waiter.attach(&other_sub).unwrap();
    other_sub.has_pending().unwrap();

    // Data on the other topic is left alone; ticks 0..3 are turned down.
    other.send(&command(99)).unwrap();
    let (sender, done) = spawn_publisher(&prefix, &sub, 16, 0..6, Duration::from_millis(5));
    let mut seen = Vec::new();
    let got = waiter
        .wait_for(&sub, PATIENCE, |c| {
            seen.push(c.header.tick);
            c.header.tick == 3
        })
        .unwrap()
        .expect("no shutdown");
    assert_eq!(got.header.tick, 3);
    assert_eq!(seen, [0, 1, 2, 3]);
    // The samples after the accepted one stay queued, and so does the other topic's.
    let next = waiter.wait_for(&sub, PATIENCE, |_| true).unwrap().unwrap();
    assert_eq!(next.header.tick, 4);
    drop(done);
    sender.join().unwrap().unwrap();
    let wake = waiter.wait(PATIENCE).unwrap();
    assert!(wake.has_data(other_key), "{wake:?}");
    assert_eq!(other_sub.try_recv().unwrap().unwrap().header.tick, 99);
}

#[test]
fn wait_for_times_out_with_the_topic_named() {
    let b = Listening::with_options("b", "wait_for_timeout", COMMAND, lossless(4));
    let (mut waiter, _) = b.waiter();
    let err = waiter
        .wait_for(&b.sub, Duration::from_millis(20), |_| true)
        .unwrap_err();
    assert!(matches!(err, TransportError::TimedOut { .. }), "{err}");
    assert!(err.to_string().contains("'command'"), "{err}");
}

#[test]
fn wait_for_refuses_a_subscriber_that_is_not_attached() {
    let b = process("b", "wait_for_unattached");
    let attached = b.subscriber(OTHER, lossless(4)).unwrap();
    let sub = b.subscriber(COMMAND, lossless(4)).unwrap();
    let reactor = b.reactor().unwrap();
    let mut waiter = reactor.waiter();
    waiter.attach(&attached).unwrap();
    let err = waiter.wait_for(&sub, PATIENCE, |_| true).unwrap_err();
    assert!(err.to_string().contains("not attached"), "{err}");
}

#[test]
fn stop_handle_ends_waits_as_shutdown() {
    let b = Listening::with_options("b", "stop_handle", COMMAND, lossless(4));
    let stop = b.transport.stop_handle();
    let (mut waiter, _) = b.waiter();
    assert!(!waiter.wait(Duration::from_millis(1)).unwrap().shutdown());
    stop.stop();
    assert!(stop.is_stopped());
    assert!(waiter.wait(PATIENCE).unwrap().shutdown());
    assert_eq!(waiter.wait_for(&b.sub, PATIENCE, |_| true).unwrap(), None);
}

/// Sends `n` samples as fast as the blocking topic allows and checks that the
/// subscriber, reading `per_wake` samples per wake-up (0: all of them), sees
/// every one in order. The subscriber waits without a timeout: a lost
/// wake-up would leave it blocked while its buffer is full, and the
/// publisher's `send` would fail after `PATIENCE`.
fn stress(test: &str, n: u64, buffer: usize, per_wake: usize) {
    let prefix = unique_prefix(test);
    let b = Transport::new("b", &prefix).unwrap();
    let sub = b.subscriber(COMMAND, lossless(buffer)).unwrap();
    let (sender, done) = spawn_publisher(&prefix, &sub, buffer, 0..n, Duration::ZERO);
    let reactor = b.reactor().unwrap();
    let mut waiter = reactor.waiter();
    let key = waiter.attach(&sub).unwrap();
    let mut next = 0u64;
    let mut wakes = 0u64;
    while next < n {
        let wake = waiter.wait(Duration::MAX).unwrap();
        assert!(!wake.shutdown());
        wakes += 1;
        let mut read = 0;
        while per_wake == 0 || read < per_wake {
            let Some(c) = sub.try_recv().unwrap() else {
                break;
            };
            assert_eq!(c.header.tick, next, "samples out of order or lost");
            next += 1;
            read += 1;
        }
        if wake.publisher_left(key) && !sub.has_pending().unwrap() {
            break;
        }
    }
    drop(done);
    sender.join().unwrap().expect("every send delivered");
    assert_eq!(next, n, "received {next} of {n}");
    eprintln!("{test}: {n} samples in {wakes} wake-ups");
}

#[test]
fn stress_every_sample_arrives_draining_all_per_wake() {
    stress("stress_all", 50_000, 16, 0);
}

#[test]
fn stress_every_sample_arrives_reading_one_per_wake() {
    // Leaves data queued at every wake: the next wait finds it by polling.
    stress("stress_one", 20_000, 4, 1);
}
