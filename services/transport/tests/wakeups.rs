//! Wake-ups: the absolute-grid pacer, polled subscribers that nothing wakes,
//! and a stress test of the `Waiter` against lost wake-ups (issue 13).
//!
//! Every wait has a timeout; no test asserts how long something took.

mod common;

use common::{open_publisher, process, two_processes, Listening};
use quad_ilc_core::msg::{Header, StateEstimate};
use quad_ilc_transport::{Overflow, Pacer, Topic, TopicOptions, TransportError};
use std::time::Duration;

/// The `estimate` topic.
const ESTIMATE: Topic<StateEstimate> = Topic::new("estimate");

/// Bound of every wait that is expected to succeed.
const PATIENCE: Duration = Duration::from_secs(10);

fn estimate(seq: u64) -> StateEstimate {
    StateEstimate {
        header: Header::new(seq, seq, 0.0, 0.0),
        ..StateEstimate::default()
    }
}

#[test]
fn a_pacer_ticks_on_its_grid_and_counts_what_it_missed() {
    let transport = process("plant-sim", "pacer");
    let reactor = transport.reactor().unwrap();
    let pacer = Pacer::new(Duration::from_millis(2)).unwrap();
    let mut waiter = reactor.waiter();
    let key = waiter.attach_pacer(&pacer).unwrap();
    let origin = pacer.last_tick_ns();
    for _ in 0..5 {
        let wake = waiter.wait(PATIENCE).unwrap();
        assert!(wake.ticked(key), "{wake:?}");
    }
    // Busy for several periods: one tick reports them, the rest are missed.
    std::thread::sleep(Duration::from_millis(9));
    let wake = waiter.wait(PATIENCE).unwrap();
    assert!(wake.ticked(key), "{wake:?}");
    assert_eq!(pacer.ticks(), 6);
    assert!(pacer.missed() >= 3, "{pacer:?}");
    assert_eq!(
        pacer.last_tick_ns() - origin,
        (pacer.ticks() + pacer.missed()) * 2_000_000,
        "ticks stay on the grid"
    );
}

#[test]
fn a_polled_subscriber_receives_but_never_wakes_and_cannot_be_attached() {
    let (controller, recorder) = two_processes("polled", "controller", "recorder");
    let polled = recorder
        .polled_subscriber(ESTIMATE, TopicOptions::default())
        .unwrap();
    assert!(polled.is_polled());
    let reactor = recorder.reactor().unwrap();
    let pacer = Pacer::new(Duration::from_millis(50)).unwrap();
    let mut waiter = reactor.waiter();
    let err = waiter.attach(&polled).unwrap_err();
    assert!(matches!(err, TransportError::Wait { .. }), "{err}");
    assert!(err.to_string().contains("polled"), "{err}");

    // The recorder waits on a pacer only; the publisher's sends do not end
    // its wait early, and the samples are there when it reads.
    let key = waiter.attach_pacer(&pacer).unwrap();
    let publisher = open_publisher(&controller, ESTIMATE);
    for seq in 0..3 {
        publisher.send(&estimate(seq)).unwrap();
    }
    let wake = waiter.wait(PATIENCE).unwrap();
    assert!(wake.ticked(key) && !wake.any_data(), "{wake:?}");
    let seqs: Vec<u64> = std::iter::from_fn(|| polled.try_recv().unwrap())
        .map(|e| e.header.seq)
        .collect();
    assert_eq!(seqs, [0, 1, 2]);
}

#[test]
fn data_found_pending_keeps_the_deadline_fresh() {
    let controller = Listening::new("controller", "pending_deadline", ESTIMATE);
    let publisher = open_publisher(&controller.transport, ESTIMATE);
    let (mut waiter, key) = controller.waiter_with_deadline(Duration::from_millis(40));
    // Each sample is already pending when the wait starts (the fast path that
    // skips the wait set); a 40 ms deadline must never be reported while
    // samples come every few milliseconds.
    for seq in 0..40 {
        publisher.send(&estimate(seq)).unwrap();
        std::thread::sleep(Duration::from_millis(2));
        let wake = waiter.wait(PATIENCE).unwrap();
        assert!(wake.has_data(key), "{wake:?}");
        assert!(!wake.missed_deadline(key), "sample {seq}: {wake:?}");
        assert_eq!(controller.sub.try_recv().unwrap().unwrap().header.seq, seq);
    }
    // Then silence: the deadline is reported, and again one period later.
    for _ in 0..2 {
        let wake = waiter.wait(PATIENCE).unwrap();
        assert!(wake.missed_deadline(key) && !wake.has_data(key), "{wake:?}");
    }
}

/// A publisher at the maximum rate (blocking on a full buffer, so nothing may
/// be dropped) and an event-driven subscriber that must see every sample in
/// order. A lost wake-up shows as a wait that times out while data is pending
/// (the publisher is then stuck on the full buffer): the test fails on it
/// instead of hanging.
#[test]
fn the_waiter_loses_no_wake_up_under_a_flood() {
    // One attachment: the waiter blocks in the listener itself.
    flood(false);
}

#[test]
fn the_wait_set_loses_no_wake_up_under_a_flood() {
    // A pacer beside the subscriber: every block is a pass of the wait set,
    // whose drain-before-block protocol this keeps covered.
    flood(true);
}

fn flood(with_pacer: bool) {
    const SAMPLES: u64 = 200_000;
    let opts = TopicOptions::default()
        .with_buffer_size(8)
        .with_overflow(Overflow::Block {
            timeout: Duration::from_secs(5),
        });
    let observer = Listening::with_options("observer", "flood", ESTIMATE, opts);
    let prefix = observer.prefix();
    let (ready_tx, ready) = std::sync::mpsc::channel();
    let (go, go_rx) = std::sync::mpsc::channel();
    let sender = std::thread::spawn(move || {
        let controller = quad_ilc_transport::Transport::new("controller", &prefix).unwrap();
        let publisher = controller.publisher(ESTIMATE, opts).unwrap();
        ready_tx.send(()).unwrap();
        go_rx.recv().unwrap();
        for seq in 0..SAMPLES {
            publisher.send(&estimate(seq)).unwrap();
        }
    });
    // A subscriber connects to a publisher's data at its first receive after
    // the publisher appeared; until then a full buffer cannot block it.
    ready.recv_timeout(PATIENCE).unwrap();
    assert!(observer.sub.try_recv().unwrap().is_none());
    go.send(()).unwrap();
    let pacer = Pacer::new(Duration::from_millis(50)).unwrap();
    let (mut waiter, key) = observer.waiter();
    if with_pacer {
        waiter.attach_pacer(&pacer).unwrap();
    }
    let mut next = 0u64;
    let mut wakes = 0u64;
    while next < SAMPLES {
        let wake = waiter.wait(Duration::from_secs(2)).unwrap();
        assert!(
            !wake.timed_out(),
            "no wake-up for 2 s at sample {next} (data pending: {})",
            observer.sub.has_pending().unwrap()
        );
        assert!(!wake.shutdown());
        if wake.has_data(key) {
            wakes += 1;
        }
        while let Some(e) = observer.sub.try_recv().unwrap() {
            assert_eq!(e.header.seq, next, "samples out of order or lost");
            next += 1;
        }
    }
    sender.join().unwrap();
    assert!(observer.sub.try_recv().unwrap().is_none());
    // The waiter blocks in the listener itself (one attachment): a lost
    // notification would be recovered at the block's cap, and is counted.
    assert_eq!(waiter.stalls(), 0, "blocks that missed a pending sample");
    eprintln!("{SAMPLES} samples in {wakes} wake-ups (pacer: {with_pacer})");
}
