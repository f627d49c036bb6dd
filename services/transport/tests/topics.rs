//! Topics between two transports (two iceoryx2 nodes, as two processes would
//! have), waiting, deadlines, intervals, isolation by prefix and layout checks.
//!
//! Every wait has a timeout; no test asserts how long something took.

mod common;

use common::{open_publisher, open_subscriber, process, two_processes, unique_prefix, Listening};
use quad_ilc_core::msg::{Command, Header, StateEstimate};
use quad_ilc_transport::{mono_ns, Overflow, Topic, TopicOptions, Transport, TransportError};
use std::time::Duration;

/// The `command` topic.
const COMMAND: Topic<Command> = Topic::new("command");

/// The `estimate` topic.
const ESTIMATE: Topic<StateEstimate> = Topic::new("estimate");

/// Bound of every wait that is expected to succeed.
const PATIENCE: Duration = Duration::from_secs(10);

fn command(seq: u64) -> Command {
    Command {
        header: Header::new(seq, seq, seq as f64 * 0.002, f64::NAN),
        thrust_mps2: 9.81,
        body_rates: [0.1, -0.2, 0.3],
        setpoint_position: [1.0, 2.0, 3.0],
        setpoint_velocity: [0.0, 0.5, 0.0],
        fallback: 0,
        reserved: 0,
    }
}

fn same_bits(a: &Command, b: &Command) -> bool {
    // NaN capture time: compare bit patterns, not values.
    format!("{a:?}") == format!("{b:?}")
        && a.header.capture_time_s.to_bits() == b.header.capture_time_s.to_bits()
}

#[test]
fn command_round_trip_between_two_transports() {
    let (controller, plant) = two_processes("round_trip", "controller", "plant-sim");
    let commands_in = open_subscriber(&plant, COMMAND);
    let commands_out = open_publisher(&controller, COMMAND);

    let reactor = plant.reactor().unwrap();
    let mut waiter = reactor.waiter();
    let key = waiter.attach(&commands_in).unwrap();

    let mut sent = command(7);
    sent.header.publish_mono_ns = mono_ns();
    assert_eq!(commands_out.send(&sent).unwrap(), 1);

    let wake = waiter.wait(PATIENCE).unwrap();
    assert!(wake.has_data(key), "{wake:?}");
    let received = commands_in.try_recv().unwrap().expect("a command");
    assert!(same_bits(&sent, &received));
    assert!(commands_in.try_recv().unwrap().is_none());
    eprintln!(
        "same-process one-way latency: {} ns",
        mono_ns().saturating_sub(received.header.publish_mono_ns)
    );
}

/// Publishes one estimate from another thread (its own node, as another
/// process would) once the receiver had time to block, and keeps the
/// publisher until `release` fires.
fn send_estimate_later(
    prefix: String,
    release: std::sync::mpsc::Receiver<()>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let transport = Transport::new("controller", &prefix).unwrap();
        let publisher = open_publisher(&transport, ESTIMATE);
        std::thread::sleep(Duration::from_millis(100));
        let estimate = StateEstimate {
            header: Header::new(1, 1, 0.002, 0.0),
            ..StateEstimate::default()
        };
        publisher.send(&estimate).unwrap();
        let _ = release.recv_timeout(PATIENCE);
    })
}

#[test]
fn waiter_wakes_when_a_sample_arrives_and_does_not_wake_again() {
    let observer = Listening::new("observer", "wake", ESTIMATE);
    let (mut waiter, key) = observer.waiter();
    let (release, released) = std::sync::mpsc::channel();
    let sender = send_estimate_later(observer.prefix(), released);

    let wake = waiter.wait(PATIENCE).unwrap();
    assert!(wake.has_data(key), "{wake:?}");
    assert!(!wake.timed_out());
    assert_eq!(observer.sub.try_recv().unwrap().unwrap().header.seq, 1);

    // The notification was drained: with the data read, nothing is left.
    let wake = waiter.wait(Duration::from_millis(100)).unwrap();
    assert!(wake.timed_out(), "{wake:?}");
    assert!(!wake.any_data());
    release.send(()).unwrap();
    sender.join().unwrap();
}

#[test]
fn sample_of_a_publisher_that_leaves_at_once_is_not_lost() {
    // Regression: a subscriber blocked in the wait set had not mapped the new
    // publisher's data segment, which the publisher removed when it left right
    // after sending. Now the publisher's appearance wakes the waiter, which
    // connects (assumes this thread runs within the sender's 100 ms delay).
    let observer = Listening::new("observer", "leave_at_once", ESTIMATE);
    let (mut waiter, key) = observer.waiter();
    let (release, released) = std::sync::mpsc::channel();
    release.send(()).unwrap(); // the sender leaves right after sending
    let sender = send_estimate_later(observer.prefix(), released);

    let wake = waiter.wait(PATIENCE).unwrap();
    sender.join().unwrap();
    assert!(wake.has_data(key), "{wake:?}");
    assert_eq!(observer.sub.try_recv().unwrap().unwrap().header.seq, 1);
}

#[test]
fn deadline_is_reported_when_nothing_arrives() {
    let controller = Listening::new("controller", "deadline", ESTIMATE);
    let (mut waiter, key) = controller.waiter_with_deadline(Duration::from_millis(30));

    let wake = waiter.wait(PATIENCE).unwrap();
    assert!(wake.missed_deadline(key), "{wake:?}");
    assert!(!wake.has_data(key));
    assert!(!wake.timed_out());
}

#[test]
fn deadline_is_not_reported_while_data_flows() {
    let controller = Listening::new("controller", "deadline_ok", ESTIMATE);
    let publisher = open_publisher(&controller.transport, ESTIMATE);
    // A generous deadline: the test only checks that fresh data is not stale.
    let (mut waiter, key) = controller.waiter_with_deadline(Duration::from_secs(5));
    for seq in 0..5 {
        let estimate = StateEstimate {
            header: Header::new(seq, seq, 0.0, 0.0),
            ..StateEstimate::default()
        };
        publisher.send(&estimate).unwrap();
        let wake = waiter.wait(PATIENCE).unwrap();
        assert!(wake.has_data(key) && !wake.missed_deadline(key), "{wake:?}");
        assert_eq!(controller.sub.try_recv().unwrap().unwrap().header.seq, seq);
    }
}

#[test]
fn interval_ticks() {
    let transport = process("mocap-feed", "interval");
    let reactor = transport.reactor().unwrap();
    let mut waiter = reactor.waiter();
    let tick = waiter.interval(Duration::from_millis(5)).unwrap();
    for _ in 0..3 {
        let wake = waiter.wait(PATIENCE).unwrap();
        assert!(wake.ticked(tick), "{wake:?}");
    }
}

#[test]
fn different_prefixes_do_not_see_each_other() {
    let prefix_a = unique_prefix("isolation_a");
    let prefix_b = unique_prefix("isolation_b");
    let a = Transport::new("controller", &prefix_a).unwrap();
    let b = Transport::new("plant-sim", &prefix_b).unwrap();
    let sub_a = open_subscriber(&a, COMMAND);
    let sub_b = open_subscriber(&b, COMMAND);
    let pub_a = open_publisher(&a, COMMAND);

    assert_eq!(pub_a.send(&command(1)).unwrap(), 1);
    assert_eq!(pub_a.subscriber_count(), 1);

    let reactor = b.reactor().unwrap();
    let mut waiter = reactor.waiter();
    let key = waiter.attach(&sub_b).unwrap();
    let wake = waiter.wait(Duration::from_millis(100)).unwrap();
    assert!(wake.timed_out() && !wake.has_data(key), "{wake:?}");
    assert!(sub_b.try_recv().unwrap().is_none());
    assert_eq!(sub_b.publisher_count(), 0);

    assert_eq!(sub_a.try_recv().unwrap().unwrap().header.seq, 1);
}

#[allow(unsafe_code)] // the ZeroCopySend derive emits `unsafe impl`
mod old_layout {
    use iceoryx2::prelude::ZeroCopySend;

    /// Same type name as `quad_ilc_core::msg::Command`, different layout: what an
    /// out-of-date build of one process would send.
    #[derive(Debug, Clone, Copy, ZeroCopySend)]
    #[repr(C)]
    #[type_name("quad_ilc::Command.v1")]
    pub struct Command {
        pub thrust_mps2: f64,
    }
}

#[test]
fn incompatible_layout_is_an_error_naming_the_topic() {
    let (new_build, old_build) = two_processes("layout", "controller", "plant-sim");
    let _publisher = open_publisher(&new_build, COMMAND);

    let err = old_build
        .subscriber(
            Topic::<old_layout::Command>::new("command"),
            TopicOptions::default(),
        )
        .unwrap_err();
    assert!(
        matches!(err, TransportError::IncompatibleTypes { ref topic, .. } if topic == "command"),
        "{err:?}"
    );
    let message = err.to_string();
    assert!(message.contains("'command'"), "{message}");
    assert!(!message.contains('\n'), "{message}");
}

#[test]
fn mismatched_overflow_is_an_error() {
    let transport = process("observer", "overflow_mismatch");
    let _blocking = open_publisher(&transport, ESTIMATE);
    let err = transport
        .subscriber(
            ESTIMATE,
            TopicOptions::default().with_overflow(Overflow::Overwrite),
        )
        .unwrap_err();
    assert!(
        matches!(err, TransportError::IncompatibleSettings { .. }),
        "{err:?}"
    );
    assert!(err.to_string().contains("'estimate'"));
}

#[test]
fn blocking_overflow_reports_backpressure_instead_of_dropping() {
    let transport = process("controller", "backpressure");
    let opts = TopicOptions::default()
        .with_buffer_size(1)
        .with_overflow(Overflow::Block {
            timeout: Duration::from_millis(20),
        });
    let subscriber = transport.subscriber(COMMAND, opts).unwrap();
    let publisher = transport.publisher(COMMAND, opts).unwrap();
    // Any receive-side call connects the subscriber to the new publisher
    // (a waiting Waiter does it when the publisher appears).
    assert!(!subscriber.has_pending().unwrap());

    assert_eq!(publisher.send(&command(1)).unwrap(), 1);
    let err = publisher.send(&command(2)).unwrap_err();
    assert!(
        matches!(err, TransportError::Backpressure { .. }),
        "{err:?}"
    );
    // The first sample is intact; once consumed there is room again.
    assert_eq!(subscriber.try_recv().unwrap().unwrap().header.seq, 1);
    assert_eq!(publisher.send(&command(3)).unwrap(), 1);
    assert_eq!(subscriber.try_recv().unwrap().unwrap().header.seq, 3);
}

#[test]
fn loss_at_a_not_yet_connected_subscriber_is_reported() {
    let transport = process("controller", "undelivered");
    let opts = TopicOptions::default().with_buffer_size(1);
    let subscriber = transport.subscriber(COMMAND, opts).unwrap();
    let publisher = transport.publisher(COMMAND, opts).unwrap();
    // The subscriber never received, so it never connected: iceoryx2 cannot
    // block on it and drops the second sample; the transport says so.
    assert_eq!(publisher.send(&command(1)).unwrap(), 1);
    let err = publisher.send(&command(2)).unwrap_err();
    assert!(
        matches!(
            err,
            TransportError::Undelivered {
                delivered: 0,
                expected: 1,
                ..
            }
        ),
        "{err:?}"
    );
    assert_eq!(subscriber.try_recv().unwrap().unwrap().header.seq, 1);
}

#[test]
fn overwrite_keeps_the_newest() {
    let transport = process("mocap-feed", "overwrite");
    let opts = TopicOptions::latest();
    let subscriber = transport.subscriber(COMMAND, opts).unwrap();
    let publisher = transport.publisher(COMMAND, opts).unwrap();
    for seq in 1..=3 {
        publisher.send(&command(seq)).unwrap();
    }
    assert_eq!(subscriber.try_recv().unwrap().unwrap().header.seq, 3);
    assert!(subscriber.try_recv().unwrap().is_none());
}

#[test]
fn history_reaches_a_late_subscriber_at_the_next_send() {
    let transport = process("learner", "history");
    let opts = TopicOptions::default().with_history_size(1);
    let publisher = transport.publisher(COMMAND, opts).unwrap();
    assert_eq!(publisher.send(&command(1)).unwrap(), 0);

    let late = transport.subscriber(COMMAND, opts).unwrap();
    // The history is handed over when the publisher updates its connections.
    publisher.update_connections().unwrap();
    assert_eq!(late.try_recv().unwrap().unwrap().header.seq, 1);
    publisher.send(&command(2)).unwrap();
    assert_eq!(late.try_recv().unwrap().unwrap().header.seq, 2);
}

#[test]
fn a_leaving_publisher_is_reported() {
    let controller = Listening::new("controller", "publisher_left", COMMAND);
    let (mut waiter, key) = controller.waiter();

    let publisher = open_publisher(&controller.transport, COMMAND);
    drop(publisher);
    let wake = waiter.wait(PATIENCE).unwrap();
    assert!(wake.publisher_left(key), "{wake:?}");
}

#[test]
fn spin_finds_data_without_blocking() {
    let bench = Listening::new("bench", "spin", COMMAND);
    let publisher = open_publisher(&bench.transport, COMMAND);
    let mut waiter = bench.reactor.waiter();
    waiter.set_spin(Duration::from_micros(200));
    let key = waiter.attach(&bench.sub).unwrap();
    for seq in 0..3 {
        publisher.send(&command(seq)).unwrap();
        let wake = waiter.wait(PATIENCE).unwrap();
        assert!(wake.has_data(key), "{wake:?}");
        assert_eq!(bench.sub.recv_latest().unwrap().unwrap().header.seq, seq);
    }
    // Nothing sent: the spin runs out, then the wait times out.
    let wake = waiter.wait(Duration::from_millis(20)).unwrap();
    assert!(wake.timed_out(), "{wake:?}");
}

#[test]
fn waiting_on_nothing_is_an_error() {
    let transport = process("learner", "empty");
    let reactor = transport.reactor().unwrap();
    let mut waiter = reactor.waiter();
    assert!(matches!(
        waiter.wait(Duration::from_millis(1)),
        Err(TransportError::Wait { .. })
    ));
}

#[test]
fn invalid_names_are_refused() {
    assert!(matches!(
        Transport::new("controller", ""),
        Err(TransportError::InvalidName { .. })
    ));
    let transport = Transport::new("controller", &unique_prefix("names")).unwrap();
    assert!(matches!(
        transport.publisher(Topic::<Command>::new("has space"), TopicOptions::default()),
        Err(TransportError::InvalidName { .. })
    ));
}
