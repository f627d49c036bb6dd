//! Bad samples never reach the control law, and mismatched builds refuse to connect.
#![allow(unsafe_code)] // the ZeroCopySend derive of the fake message type

use iceoryx2::prelude::ZeroCopySend;
use quad_ilc_core::config::ClockMode;
use quad_ilc_core::msg::{
    Command, Header, MocapSample, PeriodBoundary, SetpointSample, StateEstimate,
};
use quad_ilc_kit::{topic_options, topics};
use quad_ilc_test_support as support;
use quad_ilc_transport::{Message, Publisher, Subscriber, Topic, TopicOptions, Transport};
use std::path::{Path, PathBuf};
use std::process::{Command as Process, Stdio};
use std::time::Duration;
use support::Guard;

/// Starts service `name` in real time, its stderr in `dir/NAME.log`.
fn service(name: &str, prefix: &str, dir: &Path) -> (Guard, PathBuf) {
    let log_path = dir.join(format!("{name}.log"));
    let log = std::fs::File::create(&log_path).unwrap();
    let g = Guard::start(
        Process::new(support::bin(name))
            .args(["--prefix", prefix, "--clock", "real-time"])
            .stdout(Stdio::null())
            .stderr(log),
    );
    (g, log_path)
}

/// Starts service `name` and waits (at most 20 s) until it subscribed to `input`.
fn service_reading<T: Message>(
    name: &str,
    prefix: &str,
    dir: &Path,
    input: &Publisher<T>,
) -> (Guard, PathBuf) {
    let started = service(name, prefix, dir);
    let subscribed =
        support::poll_until(Duration::from_secs(20), Duration::from_millis(10), || {
            let _ = input.update_connections();
            (input.subscriber_count() >= 1).then_some(())
        });
    assert!(subscribed.is_some(), "{name} did not subscribe");
    started
}

/// The next sample on `output`, within 5 s.
fn next<T: Message>(output: &Subscriber<T>, what: &str) -> T {
    support::poll_until(Duration::from_secs(5), Duration::from_micros(200), || {
        output.try_recv().unwrap()
    })
    .unwrap_or_else(|| panic!("no {what}"))
}

fn rt<T>(topic: Topic<T>) -> TopicOptions {
    topic_options(topic, ClockMode::RealTime)
}

/// A publisher of `topic` with the real-time settings.
fn rt_publisher<T: Message>(t: &Transport, topic: Topic<T>) -> Publisher<T> {
    t.publisher(topic, rt(topic)).unwrap()
}

/// A subscriber of `topic` with the real-time settings.
fn rt_subscriber<T: Message>(t: &Transport, topic: Topic<T>) -> Subscriber<T> {
    t.subscriber(topic, rt(topic)).unwrap()
}

fn mocap(tick: u64, x: f64) -> MocapSample {
    let t = tick as f64 * 0.005;
    MocapSample {
        header: Header::new(tick, tick, t, t),
        frame: tick,
        position: [x, 0.0, 1.5],
        attitude: [1.0, 0.0, 0.0, 0.0],
        tracked: 1,
        ..MocapSample::default()
    }
}

#[test]
fn observer_rejects_non_finite_mocap_samples() {
    let (prefix, dir) = support::unique("badmocap");
    let t = Transport::new("test", &prefix).unwrap();
    let publisher = rt_publisher::<MocapSample>(&t, topics::MOCAP);
    let estimates = t
        .subscriber::<StateEstimate>(topics::ESTIMATE, rt(topics::ESTIMATE).with_buffer_size(8))
        .unwrap();
    let (observer, log) = service_reading("observer", &prefix, &dir, &publisher);
    let mut seen = 0;
    let mut bad = 0;
    for tick in 0..200u64 {
        let mut s = mocap(tick, 0.01 * tick as f64);
        match tick % 10 {
            3 => s.position[0] = f64::NAN,
            6 => s.attitude[2] = f64::INFINITY,
            _ => {}
        }
        if tick % 10 == 3 || tick % 10 == 6 {
            bad += 1;
        }
        publisher.send(&s).unwrap();
        let e = next(&estimates, &format!("estimate for tick {tick}"));
        assert!(
            quad_ilc_core::msg::all_finite(&e.position)
                && quad_ilc_core::msg::all_finite(&e.velocity)
                && quad_ilc_core::msg::all_finite(&e.attitude),
            "non-finite estimate at tick {tick}: {e:?}"
        );
        seen += 1;
    }
    assert_eq!(seen, 200);
    drop(observer);
    let text = std::fs::read_to_string(log).unwrap();
    let reported = text.matches("rejected a mocap sample").count();
    assert_eq!(
        reported, bad,
        "every bad sample is counted and reported:\n{text}"
    );
}

#[test]
fn controller_never_feeds_non_finite_estimates_to_the_control_law() {
    let (prefix, dir) = support::unique("badest");
    let t = Transport::new("test", &prefix).unwrap();
    let publisher = rt_publisher::<StateEstimate>(&t, topics::ESTIMATE);
    // The controller waits for two command consumers and the learner's inputs.
    let commands = rt_subscriber::<Command>(&t, topics::COMMAND);
    let _commands2 = rt_subscriber::<Command>(&t, topics::COMMAND);
    let _setpoints = rt_subscriber::<SetpointSample>(&t, topics::SETPOINT);
    let _periods = rt_subscriber::<PeriodBoundary>(&t, topics::PERIOD);
    let (controller, log) = service_reading("controller", &prefix, &dir, &publisher);
    let mut fallbacks = 0;
    for tick in 0..100u64 {
        let mut e = StateEstimate {
            header: Header::new(tick, tick, tick as f64 * 0.005, tick as f64 * 0.005),
            position: [0.0, 0.75, 1.5],
            velocity: [0.0; 3],
            attitude: [1.0, 0.0, 0.0, 0.0],
            measurement_age_s: 0.0,
            stale: 0,
            initialised: 1,
        };
        let bad = tick % 7 == 5;
        if bad {
            e.velocity[1] = f64::NAN;
        }
        publisher.send(&e).unwrap();
        let cmd = next(&commands, &format!("command for tick {tick}"));
        assert!(
            cmd.thrust_mps2.is_finite() && quad_ilc_core::msg::all_finite(&cmd.body_rates),
            "tick {tick}: {cmd:?}"
        );
        if bad {
            assert_eq!(
                cmd.fallback, 1,
                "a bad estimate makes the controller fall back"
            );
            fallbacks += 1;
        }
    }
    drop(controller);
    let text = std::fs::read_to_string(log).unwrap();
    assert_eq!(
        text.matches("estimate with non-finite values").count(),
        fallbacks,
        "{text}"
    );
}

/// Same type name as the real estimate, another layout: what an old build would send.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("quad_ilc::StateEstimate.v1")]
struct OldEstimate {
    position: [f32; 3],
}

#[test]
fn processes_built_with_another_message_layout_refuse_to_connect() {
    let (prefix, dir) = support::unique("layout");
    let t = Transport::new("old-build", &prefix).unwrap();
    let _old = t
        .publisher(
            Topic::<OldEstimate>::new(topics::ESTIMATE.name()),
            rt(topics::ESTIMATE),
        )
        .unwrap();
    let (mut controller, log) = service("controller", &prefix, &dir);
    let (status, _, _) = controller.wait_bounded(Duration::from_secs(20));
    assert!(!status.success());
    let text = std::fs::read_to_string(log).unwrap();
    let line = text
        .lines()
        .find(|l| l.contains("error"))
        .unwrap_or_default();
    assert!(
        line.contains("estimate") && line.contains("does not match"),
        "clear error naming the topic:\n{text}"
    );
}
