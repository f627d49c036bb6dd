//! Process-level fault injection: a process dies mid-flight.

use quad_ilc_core::config::ClockMode;
use quad_ilc_core::msg::VehicleState;
use quad_ilc_kit::{topic_options, topics};
use quad_ilc_test_support as support;
use quad_ilc_transport::{mono_ns, Message, Subscriber, Topic, Transport, Waiter};
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};
use support::{Guard, Signal};

/// The five services of a real-time run, started by hand; each logs to `NAME.log` in `dir`.
struct Run {
    prefix: String,
    dir: PathBuf,
    config: PathBuf,
    procs: Vec<(&'static str, Guard)>,
}

impl Run {
    fn new(tag: &str) -> Self {
        Self::with(tag, "")
    }

    /// A run whose configuration adds `extra` (TOML) to the long experiment.
    fn with(tag: &str, extra: &str) -> Self {
        let (prefix, dir) = support::unique(tag);
        let text = format!("[experiment]\niterations = 100\n{extra}");
        let config = support::write_config(&dir, "rt.toml", &text);
        Run {
            prefix,
            dir,
            config,
            procs: Vec::new(),
        }
    }

    /// Starts `name`, or starts it again in its old place.
    fn start(&mut self, name: &'static str) {
        let log = std::fs::File::create(self.dir.join(format!("{name}.log"))).unwrap();
        let g = Guard::start(
            Command::new(support::bin(name))
                .arg("--config")
                .arg(&self.config)
                .args(["--prefix", &self.prefix, "--clock", "real-time"])
                .stdout(log.try_clone().unwrap())
                .stderr(log),
        );
        match self.procs.iter_mut().find(|(n, _)| *n == name) {
            Some(slot) => slot.1 = g,
            None => self.procs.push((name, g)),
        }
    }

    fn guard(&mut self, name: &str) -> &mut Guard {
        &mut self.procs.iter_mut().find(|(n, _)| *n == name).unwrap().1
    }

    /// Stops everything and checks that nothing of the run is left.
    fn stop(self) {
        let prefix = self.prefix.clone();
        drop(self.procs);
        let left = support::wait_no_processes(&prefix, Duration::from_secs(5));
        assert!(left.is_empty(), "{left:?}");
    }
}

/// A subscriber of `topic` with the real-time settings.
fn rt_subscriber<T: Message>(t: &Transport, topic: Topic<T>) -> Subscriber<T> {
    t.subscriber(topic, topic_options(topic, ClockMode::RealTime))
        .unwrap()
}

/// The first sample `recv` gives, waking on `waiter`; panics after `limit`.
fn wait_sample<T>(
    waiter: &mut Waiter,
    limit: Duration,
    what: &str,
    mut recv: impl FnMut() -> Option<T>,
) -> T {
    let end = Instant::now() + limit;
    loop {
        if let Some(s) = recv() {
            return s;
        }
        assert!(Instant::now() < end, "no {what} within {limit:?}");
        waiter.wait(Duration::from_millis(100)).unwrap();
    }
}

#[test]
fn vehicle_flies_its_failsafe_when_the_controller_is_killed() {
    let _machine = support::real_time();
    let mut run = Run::new("failsafe");
    // Consumers first, as the launcher does; the vehicle once this test listens.
    for name in ["learner", "controller", "observer", "mocap-feed"] {
        run.start(name);
    }
    let transport = Transport::new("test", &run.prefix).unwrap();
    let states = rt_subscriber::<VehicleState>(&transport, topics::VEHICLE_STATE);
    run.start("plant-sim");
    let reactor = transport.reactor().unwrap();
    let mut waiter = reactor.waiter();
    waiter.attach(&states).unwrap();
    let mut next = |limit: Duration| {
        wait_sample(&mut waiter, limit, "vehicle state", || {
            states.recv_latest().unwrap()
        })
    };
    // Fly under control into the maneuver: take-off, hover and entry take
    // about 10 s (learning starts at 9.7 s with the defaults).
    let mut s = next(Duration::from_secs(20));
    while s.header.time_s < 11.0 {
        assert_eq!(s.failsafe, 0, "failsafe before any fault");
        s = next(Duration::from_secs(5));
    }
    let speed = |s: &VehicleState| (s.velocity[0].powi(2) + s.velocity[1].powi(2)).sqrt();
    assert!(speed(&s) > 0.5, "the vehicle is flying the maneuver");
    // Kill the controller.
    let killed_at = mono_ns();
    run.guard("controller").signal(Signal::SIGKILL);
    let first = loop {
        let s = next(Duration::from_secs(5));
        if s.failsafe == 1 {
            break s;
        }
    };
    let detection_s = (first.header.publish_mono_ns.saturating_sub(killed_at)) as f64 * 1e-9;
    println!(
        "plant-sim entered its failsafe {:.1} ms after the controller was killed",
        detection_s * 1e3
    );
    assert!(
        detection_s < 1.0,
        "failsafe after {detection_s} s (timeout 0.1 s)"
    );
    // It keeps flying the failsafe: slowing down and descending, never the last command.
    let z0 = first.position[2];
    let t0 = first.header.time_s;
    let mut last = first;
    while last.header.time_s < t0 + 2.0 {
        last = next(Duration::from_secs(5));
        assert_eq!(last.failsafe, 1);
    }
    println!(
        "after 2 s of failsafe: speed {:.2} m/s, descended {:.2} m",
        speed(&last),
        z0 - last.position[2]
    );
    assert!(speed(&last) < 0.5, "horizontal speed {}", speed(&last));
    assert!(
        last.position[2] < z0 - 0.2,
        "descends: {} → {}",
        z0,
        last.position[2]
    );
    assert!(
        last.velocity[2] < -0.1 && last.velocity[2] > -1.0,
        "gentle descent {}",
        last.velocity[2]
    );
    run.stop();
}

#[test]
fn a_restarted_learner_resumes_from_the_correction_in_force() {
    let _machine = support::real_time();
    use quad_ilc_core::msg::{Event, LearnerStatus};
    // The identified learner: its identifier resumes too, from the state the
    // controller relayed (the correction's resume is the same for both models).
    let mut run = Run::with("restart", "[learning]\nmodel = \"identified\"\n");
    let transport = Transport::new("test", &run.prefix).unwrap();
    let statuses = rt_subscriber::<LearnerStatus>(&transport, topics::LEARNER_STATUS);
    for name in support::SERVICES {
        run.start(name);
    }
    let reactor = transport.reactor().unwrap();
    let mut waiter = reactor.waiter();
    waiter.attach(&statuses).unwrap();
    let mut measured = |limit: Duration| {
        wait_sample(&mut waiter, limit, "measured iteration", || {
            std::iter::from_fn(|| statuses.try_recv().unwrap()).find(|s| s.has(Event::Measured))
        })
    };
    let max = |s: &LearnerStatus| s.coefficient_norms.iter().cloned().fold(0.0, f64::max);
    let first = measured(Duration::from_secs(40));
    assert_eq!(first.iteration, 0);
    let second = measured(Duration::from_secs(40));
    assert_eq!(second.iteration, 1);
    assert!(max(&second) < 0.3 * max(&first));
    // Kill the learner right after it published correction 2, then start a new one.
    let learner = run.guard("learner");
    learner.signal(Signal::SIGKILL);
    let _ = learner.wait_bounded(Duration::from_secs(5));
    run.start("learner");
    let resumed = measured(Duration::from_secs(60));
    println!(
        "before the restart: iteration {} max norm {:.4} m; first after: iteration {} max norm {:.4} m",
        second.iteration,
        max(&second),
        resumed.iteration,
        max(&resumed)
    );
    assert!(
        resumed.iteration >= 2,
        "iteration count continues: {}",
        resumed.iteration
    );
    assert!(
        max(&resumed) < 0.3 * max(&first),
        "no jump after the restart: {}",
        max(&resumed)
    );
    let log = std::fs::read_to_string(run.dir.join("learner.log")).unwrap();
    assert!(log.contains("resumed from the correction"), "{log}");
    // The first measurement after the restart has no evidence of its own (it
    // needs two at one λ), so its fit is the one it resumed: a fresh
    // identifier would report the nominal model, fitted to no point.
    // (z, with the least error on this vehicle, may not be excited yet.)
    assert!(
        second.model_points.iter().any(|&p| p > 0),
        "{:?}",
        second.model_points
    );
    for axis in 0..3 {
        assert!(
            resumed.model_points[axis] >= second.model_points[axis],
            "axis {axis}: {:?} after, {:?} before",
            resumed.model_points,
            second.model_points
        );
    }
    assert!(
        log.contains("resumed the identification state of the earlier learner"),
        "{log}"
    );
    run.stop();
}
