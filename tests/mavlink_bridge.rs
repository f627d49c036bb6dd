//! Process-level tests of `mavlink-bridge` (issue 6) against a vehicle the
//! project did not write: `tests/peers/px4_peer.py`, a PX4-like autopilot made
//! with pymavlink, which records everything the bridge sends. The last test
//! flies the whole pipeline (`quad-ilc launch`, NatNet source fed by
//! `tests/peers/natnet_encoder.py`) against it and stops it with Ctrl-C.
//!
//! Each test uses its own ports, iceoryx2 prefix and folder, bounds its time
//! and kills what it started. pymavlink missing is a failure, not a skip.

use quad_ilc_core::config::ClockMode;
use quad_ilc_core::msg::{VehicleLink, VehicleState};
use quad_ilc_kit::{topic_options, topics};
use quad_ilc_test_support as support;
use quad_ilc_transport::{Subscriber, Transport};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};
use support::{Guard, Signal};

const SQRT_HALF: f64 = std::f64::consts::FRAC_1_SQRT_2;

/// The tests that launch the whole real-time pipeline take it in turns: two
/// at once, with the Python peers, load 2 cores enough to starve the other
/// (lighter) real-time tests of this file.
static WHOLE_PIPELINE: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The tests of this file fly real-time processes and Python peers; run
/// side by side on 2 cores they starve each other's readers (a link sample
/// published and gone before a starved test read it), so they take turns.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

fn one_pipeline_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    WHOLE_PIPELINE.lock().unwrap_or_else(|e| e.into_inner())
}

fn peers() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers")
}

/// Fails (never skips) when the Python peers' packages are missing.
fn require_pymavlink() {
    let ok = Command::new("python3")
        .args(["-c", "import pymavlink"])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    assert!(
        ok,
        "pymavlink is not importable: run `python3 -m pip install -r tests/peers/requirements.txt` (what .ci/run does)"
    );
}

/// Starts the peer and waits until it listens.
fn start_peer(port: u16, report: &Path, extra: &[&str]) -> Guard {
    let mut cmd = Command::new("python3");
    cmd.arg(peers().join("px4_peer.py"))
        .arg("--listen")
        .arg(format!("127.0.0.1:{port}"))
        .arg("--report")
        .arg(report)
        .args(extra);
    let mut g = Guard::spawn(&mut cmd);
    let line = g
        .stdout_lines()
        .next_within(Duration::from_secs(30))
        .expect("the peer did not start (is pymavlink installed?)");
    assert_eq!(line.trim(), "ready");
    g
}

/// A bridge flying against its own peer: a prefix, folder and port of its own.
struct Flight {
    prefix: String,
    config: PathBuf,
    report: PathBuf,
    peer: Guard,
}

impl Flight {
    /// Starts the peer with `peer_args` and writes a real-time bridge config
    /// with the `[mavlink]` keys `mavlink`.
    fn new(tag: &str, peer_args: &[&str], mavlink: &str) -> Self {
        require_pymavlink();
        let (prefix, dir) = support::unique(tag);
        let port = support::free_udp_port();
        let report = dir.join("peer.json");
        let peer = start_peer(port, &report, peer_args);
        let config = support::write_config(
            &dir,
            "bridge.toml",
            &format!(
                "[launch]\nclock = \"real-time\"\nvehicle = \"mavlink-bridge\"\n[mavlink]\nconnection = \"udpout:127.0.0.1:{port}\"\n{mavlink}"
            ),
        );
        Flight {
            prefix,
            config,
            report,
            peer,
        }
    }

    /// Starts the bridge with `args`.
    fn bridge(&self, args: &[&str]) -> Guard {
        let mut cmd = Command::new(support::bin("mavlink-bridge"));
        cmd.arg("--config")
            .arg(&self.config)
            .args(["--prefix", &self.prefix])
            .args(args)
            .env("RUST_LOG", "info");
        Guard::spawn(&mut cmd)
    }

    /// Runs the bridge with `args` to its end (at most `limit`): status and stderr.
    fn run(&self, args: &[&str], limit: Duration) -> (std::process::ExitStatus, String) {
        let (status, _, stderr) = self.bridge(args).wait_bounded(limit);
        (status, stderr)
    }

    /// Waits for the peer to finish and reads its report.
    fn report(&mut self) -> Value {
        let (status, _, stderr) = self.peer.wait_bounded(Duration::from_secs(60));
        assert!(status.success(), "peer failed:\n{stderr}");
        read_report(&self.report)
    }
}

fn read_report(path: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(path).expect("peer report")).expect("report JSON")
}

/// Gives the peer 10 s to finish (it stops after the land command), else stops
/// it; reads its last (progress) report either way.
fn finish_peer(peer: &mut Guard, path: &Path) -> Value {
    support::poll_until(Duration::from_secs(10), Duration::from_millis(50), || {
        peer.exited()
    });
    peer.stop();
    read_report(path)
}

/// Received messages of `kind`.
fn of_kind<'a>(r: &'a Value, kind: &str) -> Vec<&'a Value> {
    r["received"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|m| m["mavpackettype"] == kind)
        .collect()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

/// DO_SET_MODE commands to PX4 main/sub mode.
fn set_mode(r: &Value, main: f64, sub: f64) -> Vec<&Value> {
    of_kind(r, "COMMAND_LONG")
        .into_iter()
        .filter(|c| c["command"] == 176 && f(&c["param2"]) == main && f(&c["param3"]) == sub)
        .collect()
}

/// The bridge's setpoints: count, rate over their span, first and last time.
fn stream(r: &Value) -> (usize, f64, f64, f64) {
    let sp = of_kind(r, "SET_ATTITUDE_TARGET");
    assert!(sp.len() > 10, "only {} setpoints received", sp.len());
    let first = f(&sp[0]["t"]);
    let last = f(&sp[sp.len() - 1]["t"]);
    (
        sp.len(),
        (sp.len() - 1) as f64 / (last - first),
        first,
        last,
    )
}

/// Collects what the bridge publishes on iceoryx2 while it runs.
struct Observer {
    _transport: Transport,
    links: Subscriber<VehicleLink>,
    states: Subscriber<VehicleState>,
    seen_links: Vec<VehicleLink>,
    seen_states: Vec<VehicleState>,
}

impl Observer {
    fn new(prefix: &str) -> Self {
        let transport = Transport::new("test-observer", prefix).expect("iceoryx2");
        let links = transport
            .subscriber::<VehicleLink>(
                topics::LINK,
                topic_options(topics::LINK, ClockMode::RealTime),
            )
            .unwrap();
        let states = transport
            .subscriber::<VehicleState>(
                topics::VEHICLE_STATE,
                topic_options(topics::VEHICLE_STATE, ClockMode::RealTime),
            )
            .unwrap();
        Observer {
            _transport: transport,
            links,
            states,
            seen_links: Vec::new(),
            seen_states: Vec::new(),
        }
    }

    /// Drains until `g` exits (bounded); returns its exit status and stderr.
    /// Woken by every sample, so none is left unread when the bridge exits
    /// (its samples go with it).
    fn follow(&mut self, g: &mut Guard, limit: Duration) -> (std::process::ExitStatus, String) {
        let start = Instant::now();
        let reactor = self._transport.reactor().unwrap();
        let (links, states) = (&self.links, &self.states);
        let (mut seen_links, mut seen_states) = (Vec::new(), Vec::new());
        let mut drain = || {
            while let Some(l) = links.try_recv().unwrap() {
                seen_links.push(l);
            }
            while let Some(s) = states.try_recv().unwrap() {
                seen_states.push(s);
            }
        };
        let mut waiter = reactor.waiter();
        waiter.attach(links).unwrap();
        waiter.attach(states).unwrap();
        let result = loop {
            drain();
            if let Some(status) = g.exited() {
                let (_, _, stderr) = g.wait_bounded(Duration::from_secs(5));
                drain();
                break (status, stderr);
            }
            assert!(
                start.elapsed() < limit,
                "the bridge did not finish within {limit:?}"
            );
            waiter.wait(Duration::from_millis(5)).unwrap();
        };
        self.seen_links.extend(seen_links);
        self.seen_states.extend(seen_states);
        result
    }
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn hover_pattern_streams_converted_setpoints_heartbeats_and_lands() {
    let _one = one_at_a_time();
    let mut flight = Flight::new(
        "mavhover",
        &["--foreign", "--duration", "40", "--exit-after-land", "1.0"],
        "hover_thrust = 0.42\n",
    );
    let mut obs = Observer::new(&flight.prefix);
    let mut b = flight.bridge(&["--test-pattern", "hover", "--duration", "4"]);
    let (status, stderr) = obs.follow(&mut b, Duration::from_secs(40));
    assert!(status.success(), "bridge failed:\n{stderr}");
    let r = flight.report();

    // SET_ATTITUDE_TARGET (82): body rates and thrust, attitude ignored, to system 1 component 1.
    let sp = of_kind(&r, "SET_ATTITUDE_TARGET");
    for s in &sp {
        assert_eq!(s["type_mask"], 128, "{s}");
        assert_eq!(
            (s["target_system"].clone(), s["target_component"].clone()),
            (1.into(), 1.into())
        );
        assert_eq!(
            (s["src_system"].clone(), s["src_component"].clone()),
            (1.into(), 191.into())
        );
        assert!(close(f(&s["thrust"]), 0.42, 1e-6), "hover thrust: {s}");
        for k in ["body_roll_rate", "body_pitch_rate", "body_yaw_rate"] {
            assert_eq!(f(&s[k]), 0.0, "{s}");
        }
    }
    let (n, rate, _, last_sp) = stream(&r);
    assert!(
        rate >= 50.0,
        "setpoint rate {rate:.1} Hz over {n} setpoints"
    );
    assert!(n as f64 >= 50.0 * 3.0, "{n} setpoints in a 4 s pattern");

    // HEARTBEAT (0) at 1 Hz as an onboard controller.
    let hb: Vec<_> = of_kind(&r, "HEARTBEAT")
        .into_iter()
        .filter(|h| h["src_component"] == 191)
        .collect();
    assert!(hb.len() >= 3, "{} heartbeats", hb.len());
    for h in &hb {
        assert_eq!(
            (h["type"].clone(), h["autopilot"].clone()),
            (18.into(), 8.into()),
            "{h}"
        );
    }
    let span = f(&hb[hb.len() - 1]["t"]) - f(&hb[0]["t"]);
    let mean = span / (hb.len() - 1) as f64;
    assert!(close(mean, 1.0, 0.3), "mean heartbeat interval {mean:.2} s");

    // Failsafe: the stream stops, then DO_SET_MODE AUTO.LAND (4/6), acknowledged.
    let land = set_mode(&r, 4.0, 6.0);
    assert!(!land.is_empty(), "no land command");
    assert_eq!(f(&land[0]["param1"]), 1.0, "custom mode flag");
    let land_at = f(&land[0]["t"]);
    assert!(land_at > last_sp, "a setpoint after the land command");
    assert!(
        land_at - last_sp < 1.0,
        "land {:.3} s after the last setpoint",
        land_at - last_sp
    );
    assert!(
        land.iter().enumerate().all(|(i, c)| c["confirmation"] == i),
        "retries of one command: {land:?}"
    );
    // Never armed or switched to OFFBOARD on its own.
    assert!(
        of_kind(&r, "COMMAND_LONG")
            .iter()
            .all(|c| c["command"] != 400),
        "arm command sent"
    );
    assert!(set_mode(&r, 6.0, 0.0).is_empty(), "offboard command sent");
    // PX4's TIMESYNC requests are answered.
    let ts = r["timesync_requests"].as_array().unwrap();
    assert!(
        ts.iter().any(|t| t["answered"] == true),
        "no TIMESYNC answer: {ts:?}"
    );

    // Only system 1 component 1 is heard: the foreign "armed, offboard" heartbeats are ignored.
    let links = &obs.seen_links;
    assert!(!links.is_empty(), "no vehicle/link samples");
    assert!(
        links.iter().all(|l| l.armed == 0 && l.offboard == 0),
        "foreign heartbeat taken"
    );
    let last = links.last().unwrap();
    assert!(
        last.ignored_messages > 0 && last.heartbeats >= 3,
        "{last:?}"
    );
    assert!(
        links.iter().any(|l| l.state == VehicleLink::STATE_FAILSAFE),
        "no FAILSAFE link sample; states seen: {:?}",
        links.iter().map(|l| l.state).collect::<Vec<_>>()
    );
    // The land command's COMMAND_ACK (176, MAV_RESULT_ACCEPTED) reached the bridge.
    assert!(links
        .iter()
        .any(|l| (l.last_ack_command, l.last_ack_result) == (176, 0)));
    assert!(links
        .iter()
        .any(|l| l.state == VehicleLink::STATE_STREAMING));
    // The vehicle's report in the project's frames: NED (1, 2, −3) → (2, 1, 3);
    // nose east, level → identity; FRD rates (0.1, 0.2, 0.3) → FLU (0.1, −0.2, −0.3).
    let states = &obs.seen_states;
    let s = states
        .iter()
        .rev()
        .find(|s| s.position[0].is_finite() && s.attitude[0].is_finite())
        .expect("a full vehicle state");
    assert!(
        states
            .iter()
            .all(|s| !s.position[0].is_finite() || s.position[0] < 50.0),
        "foreign position"
    );
    let want = [2.0, 1.0, 3.0];
    let want_v = [-0.25, 0.5, -0.1];
    let want_w = [0.1, -0.2, -0.3];
    for i in 0..3 {
        assert!(close(s.position[i], want[i], 1e-6), "{s:?}");
        assert!(close(s.velocity[i], want_v[i], 1e-6), "{s:?}");
        assert!(close(s.body_rates[i], want_w[i], 1e-6), "{s:?}");
    }
    assert!(close(s.attitude[0].abs(), 1.0, 1e-6), "{s:?}");
}

#[test]
fn rates_pattern_converts_body_rates_to_frd_and_thrust_through_the_calibration() {
    let _one = one_at_a_time();
    let mut flight = Flight::new(
        "mavrates",
        &["--duration", "30", "--exit-after-land", "0.3"],
        "hover_thrust = 0.4\n",
    );
    let (status, stderr) = flight.run(
        &["--test-pattern", "rates", "--duration", "1.5"],
        Duration::from_secs(30),
    );
    assert!(status.success(), "bridge failed:\n{stderr}");
    let r = flight.report();
    let sp = of_kind(&r, "SET_ATTITUDE_TARGET");
    assert!(sp.len() > 50, "{} setpoints", sp.len());
    for s in sp {
        // FLU (0.1, 0.2, 0.3) rad/s → FRD (0.1, −0.2, −0.3); 1.2 g → 0.4 · 1.2 = 0.48.
        assert!(close(f(&s["body_roll_rate"]), 0.1, 1e-6), "{s}");
        assert!(close(f(&s["body_pitch_rate"]), -0.2, 1e-6), "{s}");
        assert!(close(f(&s["body_yaw_rate"]), -0.3, 1e-6), "{s}");
        assert!(close(f(&s["thrust"]), 0.48, 1e-6), "{s}");
        assert_eq!(s["q"], serde_json::json!([1.0, 0.0, 0.0, 0.0]));
    }
    assert!(
        !set_mode(&r, 4.0, 6.0).is_empty(),
        "no land command after the pattern"
    );
}

#[test]
fn arming_and_offboard_only_on_request_and_after_the_warm_up() {
    let _one = one_at_a_time();
    // The peer enforces PX4's rules: OFFBOARD only after more than 1 s of
    // setpoints at more than 2 Hz, arming only on command.
    let mut flight = Flight::new(
        "mavarm",
        &[
            "--duration",
            "40",
            "--exit-after-land",
            "0.5",
            "--px4-rules",
        ],
        "offboard_warmup_s = 1.5\n",
    );
    let (status, stderr) = flight.run(
        &[
            "--test-pattern",
            "hover",
            "--duration",
            "4",
            "--arm",
            "--offboard",
        ],
        Duration::from_secs(40),
    );
    assert!(status.success(), "bridge failed:\n{stderr}");
    let r = flight.report();
    let (_, _, _, last_sp) = stream(&r);
    let arm: Vec<_> = of_kind(&r, "COMMAND_LONG")
        .into_iter()
        .filter(|c| c["command"] == 400)
        .collect();
    // Acknowledged at once, so normally sent once (a retry on a busy machine bumps `confirmation`).
    assert!(!arm.is_empty(), "no arm command");
    assert_eq!(f(&arm[0]["param1"]), 1.0);
    assert!(
        arm.iter().enumerate().all(|(i, c)| c["confirmation"] == i),
        "{arm:?}"
    );
    let offboard = set_mode(&r, 6.0, 0.0);
    assert!(!offboard.is_empty(), "no offboard command");
    let (t_arm, t_off) = (f(&arm[0]["t"]), f(&offboard[0]["t"]));
    assert!(
        t_off > t_arm && t_off < last_sp,
        "offboard at {t_off}, arm at {t_arm}"
    );
    // Setpoints streamed for the warm-up first, measured on the bridge's own
    // clock (time_boot_ms of the setpoints sent before the arm command).
    let msgs = r["received"].as_array().unwrap();
    let arm_index = msgs
        .iter()
        .position(|m| m["mavpackettype"] == "COMMAND_LONG")
        .unwrap();
    let boot_ms: Vec<f64> = msgs[..arm_index]
        .iter()
        .filter(|m| m["mavpackettype"] == "SET_ATTITUDE_TARGET")
        .map(|m| f(&m["time_boot_ms"]))
        .collect();
    let streamed = (boot_ms[boot_ms.len() - 1] - boot_ms[0]) / 1000.0;
    assert!(streamed >= 1.49, "armed after {streamed:.3} s of setpoints");
    // The peer reported the new mode, and the failsafe still landed at the end.
    let land = set_mode(&r, 4.0, 6.0);
    assert!(!land.is_empty() && f(&land[0]["t"]) > last_sp);
    assert_eq!(r["final_custom_mode"], (6 << 24) | (4 << 16));
    // PX4's rules were met: OFFBOARD was never refused, and taken.
    assert_eq!(
        r["offboard_refused_at"],
        serde_json::json!([]),
        "{}",
        r["offboard_refused_at"]
    );
    assert!(
        f(&r["offboard_at"]) >= f(&r["armed_at"]),
        "{} {}",
        r["offboard_at"],
        r["armed_at"]
    );
}

/// A real-time launch of the whole pipeline against the PX4-rules peer flying
/// a point mass (`--dynamics`); the simulated mocap samples the vehicle's own
/// state. The mission waits for the operator and for armed + OFFBOARD.
struct MissionFlight {
    prefix: String,
    dir: PathBuf,
    report: PathBuf,
    peer: Guard,
    launch: Guard,
    lines: support::Lines,
}

impl MissionFlight {
    fn start(tag: &str) -> Self {
        require_pymavlink();
        let (prefix, dir) = support::unique(tag);
        let port = support::free_udp_port();
        let report = dir.join("peer.json");
        let peer = start_peer(
            port,
            &report,
            &[
                "--px4-rules",
                "--dynamics",
                "--hover-thrust",
                "0.5",
                "--duration",
                "150",
                "--progress",
            ],
        );
        let cfg = support::write_config(
            &dir,
            "px4.toml",
            &format!(
                "[experiment]\nlambda = 0.7\niterations = 20\n\
                 [launch]\nclock = \"real-time\"\nvehicle = \"mavlink-bridge\"\nmocap_source = \"sim\"\n\
                 [mission]\nrequire_operator_start = true\nrequire_armed_offboard = true\n\
                 [mavlink]\nconnection = \"udpout:127.0.0.1:{port}\"\nhover_thrust = 0.5\n\
                 heartbeat_timeout_s = 20.0\ncommand_timeout_s = 0.5\n"
            ),
        );
        let mut launch = Guard::spawn(&mut support::launch_cmd(&cfg, &dir.join("out"), &prefix));
        let lines = launch.stderr_lines();
        MissionFlight {
            prefix,
            dir,
            report,
            peer,
            launch,
            lines,
        }
    }

    /// `quad-ilc ctl REQUEST`, which returns once the mission acknowledged it.
    fn ctl(&self, request: &str) {
        let out = support::ctl(request, &self.prefix, 60);
        assert!(
            out.status.success(),
            "ctl {request}: {}\nlaunch:\n{}",
            String::from_utf8_lossy(&out.stderr),
            self.lines.drain().join("\n")
        );
    }

    /// The peer's state now (from its progress file), or null.
    fn peer_state(&self) -> Value {
        std::fs::read(self.report.with_extension("json.progress"))
            .ok()
            .and_then(|b| serde_json::from_slice::<Value>(&b).ok())
            .map_or(Value::Null, |p| p["state"].clone())
    }

    /// Ends the peer (SIGTERM: it writes its report) and reads the report.
    fn finish_peer(&mut self) -> Value {
        self.peer.signal(Signal::SIGTERM);
        let (status, _, stderr) = self.peer.wait_bounded(Duration::from_secs(20));
        assert!(status.success(), "peer failed:\n{stderr}");
        read_report(&self.report)
    }
}

#[test]
fn a_mission_against_px4_rules_waits_for_armed_offboard_and_an_abort_lands() {
    let _one = one_at_a_time();
    let _turn = one_pipeline_at_a_time();
    let mut m = MissionFlight::start("px4mission");
    // Preflight: the set point holds the vehicle on the ground; the bridge
    // streams it, and nothing arms.
    m.lines.wait_for("operator keys", Duration::from_secs(60));
    m.ctl("start");
    // Acknowledged = the mission took off, which it does only once PX4 reports
    // armed and OFFBOARD (the bridge asks after its warm-up).
    m.lines.wait_for("phase takeoff", Duration::from_secs(30));
    m.lines.wait_for("phase learning", Duration::from_secs(90));
    m.ctl("abort");
    m.lines.wait_for("phase landed", Duration::from_secs(60));
    let (status, _, rest) = m.launch.wait_bounded(Duration::from_secs(60));
    assert!(status.success(), "launch failed:\n{rest}");
    let r = m.finish_peer();
    let summary: Value =
        serde_json::from_slice(&std::fs::read(m.dir.join("out/summary.json")).unwrap()).unwrap();
    assert_eq!(
        summary["outcome"], "aborted: operator abort",
        "{}",
        summary["phases"]
    );
    // The peer: armed and in OFFBOARD on the operator's start, never refused,
    // flew (above 1 m), landed and was disarmed by the bridge's request.
    assert_eq!(r["offboard_refused_at"], serde_json::json!([]));
    let (armed, offboard) = (f(&r["armed_at"]), f(&r["offboard_at"]));
    assert!(offboard >= armed, "armed {armed}, offboard {offboard}");
    let track = r["track"].as_array().expect("track");
    let height = |row: &Value| f(&row[3]);
    let top = track.iter().map(height).fold(0.0, f64::max);
    assert!(top > 1.0, "flew to {top} m");
    // Before the arming it stayed on the ground.
    assert!(track
        .iter()
        .filter(|row| f(&row[0]) < armed)
        .all(|row| height(row) == 0.0));
    let fin = &r["final"];
    assert!(f(&fin["position_enu"][2]) < 0.05, "{fin}");
    assert_eq!(fin["armed"], false, "{fin}");
    assert!(
        !r["disarmed_at"].is_null(),
        "not disarmed by request: {r:?}",
        r = r["disarm_denied_at"]
    );
    support::assert_clean(&m.prefix);
}

#[test]
fn killing_the_controller_in_flight_ends_in_the_vehicle_failsafe_landing() {
    let _one = one_at_a_time();
    let _turn = one_pipeline_at_a_time();
    let mut m = MissionFlight::start("px4kill");
    m.lines.wait_for("operator keys", Duration::from_secs(60));
    m.ctl("start");
    m.lines.wait_for("phase learning", Duration::from_secs(90));
    let pid = support::pid_named(&m.prefix, "controller").expect("the controller runs");
    support::signal(pid, Signal::SIGKILL);
    // The launcher names the dead process and stops the run.
    let (status, _, _) = m.launch.wait_bounded(Duration::from_secs(60));
    let said = m.lines.rest().join("\n");
    assert!(!status.success(), "{said}");
    assert!(said.contains("controller was killed"), "{said}");
    // The vehicle lands by itself: commanded AUTO.LAND (the bridge's safe
    // mode on stale commands) or PX4's own offboard-loss failsafe.
    let auto_land = (6 << 24) | (4 << 16);
    let landed = support::poll_until(Duration::from_secs(30), Duration::from_millis(100), || {
        let s = m.peer_state();
        (s["custom_mode"] == auto_land && f(&s["position_enu"][2]) < 0.05).then_some(())
    });
    let r = m.finish_peer();
    let fin = &r["final"];
    assert!(landed.is_some(), "no failsafe landing: {fin}");
    assert_eq!(fin["custom_mode"], auto_land, "{fin}");
    let top = r["track"]
        .as_array()
        .unwrap()
        .iter()
        .map(|row| f(&row[3]))
        .fold(0.0, f64::max);
    assert!(top > 1.0, "it was flying ({top} m)");
    support::assert_clean(&m.prefix);
}

#[test]
fn a_lost_vehicle_heartbeat_stops_the_bridge_with_status_3() {
    let _one = one_at_a_time();
    let mut flight = Flight::new(
        "mavlost",
        &["--duration", "12", "--stop-heartbeat-after", "2.5"],
        "heartbeat_timeout_s = 1.0\n",
    );
    let (status, stderr) = flight.run(
        &["--test-pattern", "hover", "--duration", "60"],
        Duration::from_secs(30),
    );
    assert_eq!(
        status.code(),
        Some(3),
        "exit status on link loss:\n{stderr}"
    );
    assert!(stderr.contains("heartbeat lost"), "{stderr}");
    let r = flight.report();
    // It was streaming when the link went: it tried to land the vehicle on its way out.
    let (_, _, _, last_sp) = stream(&r);
    let land = set_mode(&r, 4.0, 6.0);
    assert!(!land.is_empty(), "no land attempt");
    assert!(f(&land[land.len() - 1]["t"]) >= last_sp);
}

#[test]
fn the_bridge_refuses_lockstep_and_bad_config_with_status_2() {
    let _one = one_at_a_time();
    let (prefix, dir, cfg) =
        support::unique_with_config("mavcfg", "[launch]\nvehicle = \"mavlink-bridge\"\n");
    let out = support::run_with_config(
        "mavlink-bridge",
        &cfg,
        &["--prefix", &prefix, "--connection", "udpout:127.0.0.1:9"],
    );
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("launch.clock"));
    let cfg = support::write_config(
        &dir,
        "bad.toml",
        "[mavlink]\nhover_thrust = 0.95\nmax_thrust = 0.9\n",
    );
    let out = support::run_with_config("mavlink-bridge", &cfg, &[]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("mavlink.hover_thrust"));
}

#[test]
fn the_hardware_launch_file_declares_the_hardware_composition() {
    let _one = one_at_a_time();
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("launch/px4-optitrack.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let cfg = quad_ilc_core::config::Config::from_toml(&text, "px4-optitrack.toml").unwrap();
    assert_eq!(cfg.launch.clock, ClockMode::RealTime);
    assert_eq!(
        (
            cfg.launch.vehicle.as_str(),
            cfg.launch.mocap_source.as_str()
        ),
        ("mavlink-bridge", "natnet")
    );
    // One command per mocap frame.
    assert_eq!(cfg.experiment.control_rate_hz, cfg.mocap.rate_hz);
    assert!(cfg.experiment.lambda <= 0.5, "first flights at low λ");
    assert_eq!(
        cfg.mavlink.safe_mode,
        quad_ilc_core::hardware::SafeMode::Land
    );
    assert!(cfg.mavlink.command_timeout_s <= 0.1);
    assert_eq!(cfg.natnet.version().unwrap(), (4, 1));
    // The figure-eight (from (0, Rs) over x ∈ [−Rs, L + Rs]) fits the set-point
    // volume: the mission would not take off otherwise.
    let eight = quad_ilc_core::maneuver::Maneuver::design(&cfg.maneuver).unwrap();
    let mission = quad_ilc_core::mission::Mission::new(
        cfg.mission.clone(),
        &cfg.safety,
        eight,
        cfg.experiment.lambda,
        None,
    )
    .unwrap();
    assert!(mission.maneuver_fits(), "{:?}", cfg.safety);
    assert!(cfg.mission.require_operator_start && cfg.mission.require_armed_offboard);
}

/// Why the launch with the bridge uses the NatNet source: with a real vehicle
/// there is no simulated truth for `mocap_source = "sim"` to sample (the
/// bridge's `vehicle/state` is PX4's own estimate, which in a real setup comes
/// from the very mocap data it would then re-measure), so the hardware
/// composition — `launch/px4-optitrack.toml` — is exercised as it is.
#[test]
fn launch_with_the_bridge_streams_forwards_mocap_and_stops_cleanly_on_ctrl_c() {
    let _one = one_at_a_time();
    fly_with_the_bridge_and_stop(Signal::SIGINT);
}

/// Issue 19 (1): the launcher dies (SIGKILL) mid-flight: the bridge notices
/// (PDEATHSIG), commands the safe mode after its last setpoint and exits.
#[test]
fn killing_the_launcher_mid_flight_ends_in_the_bridge_commanding_the_safe_mode() {
    let _one = one_at_a_time();
    fly_with_the_bridge_and_stop(Signal::SIGKILL);
}

/// A launch with the bridge against the PX4 peer, stopped by `stop` sent to
/// the launcher once the peer has seen a good second of setpoints.
fn fly_with_the_bridge_and_stop(stop: Signal) {
    let _turn = one_pipeline_at_a_time();
    require_pymavlink();
    let (prefix, dir) = support::unique("mavlaunch");
    let mav_port = support::free_udp_port();
    let natnet_port = support::free_udp_port();
    let path = dir.join("peer.json");
    let mut peer = start_peer(
        mav_port,
        &path,
        &[
            "--duration",
            "120",
            "--progress",
            "--exit-after-land",
            "0.5",
        ],
    );
    let cfg = support::write_config(
        &dir,
        "hw.toml",
        &format!(
            "[launch]\nclock = \"real-time\"\nvehicle = \"mavlink-bridge\"\nmocap_source = \"natnet\"\n\
             [mavlink]\nconnection = \"udpout:127.0.0.1:{mav_port}\"\nhover_thrust = 0.4\nforward_mocap = \"odometry\"\n\
             heartbeat_timeout_s = 20.0\ncommand_timeout_s = 0.5\n\
             [natnet]\nmulticast_group = \"\"\nlocal_address = \"127.0.0.1\"\ndata_port = {natnet_port}\nrigid_body_id = 1\nup_axis = \"y\"\n"
        ),
    );
    let mut launch = Guard::spawn(&mut support::launch_cmd(&cfg, &dir.join("out"), &prefix));
    let lines = launch.stderr_lines();
    // Motive stand-in: the vehicle at (0.5, 1.0, −0.2) Y-up, i.e. (0.5, 0.2, 1.0) in the world.
    let encoder = Guard::spawn(
        Command::new("python3")
            .arg(peers().join("natnet_encoder.py"))
            .args([
                "send",
                "--port",
                &natnet_port.to_string(),
                "--rate",
                "200",
                "--duration",
                "100",
            ])
            .args(["--rigid-body-id", "1", "--pose", "0.5,1.0,-0.2,0,0,0,1"]),
    );
    // Timeouts above are generous: this test is about the composition and a
    // clean stop, on a machine that may be busy. Wait until the peer has seen
    // a good second of setpoints.
    let start = Instant::now();
    loop {
        let n = std::fs::read(dir.join("peer.json.progress"))
            .ok()
            .and_then(|b| serde_json::from_slice::<Value>(&b).ok())
            .map_or(0, |r| {
                r["counts"]["SET_ATTITUDE_TARGET"].as_u64().unwrap_or(0)
            });
        if n >= 300 {
            break;
        }
        if let Some(status) = launch.exited() {
            panic!(
                "launch exited early ({status}):\n{}",
                lines.drain().join("\n")
            );
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "no setpoint stream within 60 s ({n} setpoints)"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let children = support::children_of_run(&prefix, launch.pid());
    launch.signal(stop);
    let (status, _, _) = launch.wait_bounded(Duration::from_secs(20));
    if stop == Signal::SIGINT {
        assert_eq!(
            status.code(),
            Some(130),
            "interrupted exit code:\n{}",
            lines.drain().join("\n")
        );
    } else {
        // Every child follows its dead launcher within 1 s.
        let gone = support::poll_until(Duration::from_secs(1), Duration::from_millis(5), || {
            children.iter().all(|&p| !support::alive(p)).then_some(())
        });
        assert!(
            gone.is_some(),
            "children outlived the launcher: {children:?}"
        );
    }
    support::assert_clean(&prefix);
    drop(encoder);
    let r = finish_peer(&mut peer, &path);
    let bridge_log =
        std::fs::read_to_string(dir.join("out/logs/mavlink-bridge.log")).unwrap_or_default();

    let (n, rate, _, last_sp) = stream(&r);
    assert!(
        rate >= 50.0,
        "setpoint rate {rate:.1} Hz over {n} setpoints"
    );
    // Stopping while streaming commands the safe mode on the way out (so does a
    // failsafe, if commands went stale on a busy machine): after the last setpoint.
    let land = set_mode(&r, 4.0, 6.0);
    assert!(
        !land.is_empty(),
        "no land command on shutdown:\n{bridge_log}"
    );
    assert!(f(&land[land.len() - 1]["t"]) >= last_sp, "{bridge_log}");
    assert!(
        bridge_log.contains("stopping while streaming") || bridge_log.contains("stale"),
        "{bridge_log}"
    );
    // The mocap pose forwarded as ODOMETRY in NED: world (0.5, 0.2, 1.0) → (0.2, 0.5, −1.0);
    // level, nose along the world x (east) → q_ned_frd = (√½, 0, 0, √½).
    let odo = of_kind(&r, "ODOMETRY");
    assert!(odo.len() > 20, "{} odometry messages", odo.len());
    let o = odo[odo.len() - 1];
    assert_eq!(
        (o["frame_id"].clone(), o["child_frame_id"].clone()),
        (20.into(), 12.into())
    );
    for (k, want) in [("x", 0.2), ("y", 0.5), ("z", -1.0)] {
        assert!(close(f(&o[k]), want, 1e-5), "{k}: {o}");
    }
    let q: Vec<f64> = o["q"].as_array().unwrap().iter().map(f).collect();
    for (a, want) in q.iter().zip([SQRT_HALF, 0.0, 0.0, SQRT_HALF]) {
        assert!(close(*a, want, 1e-5), "q {q:?}");
    }
    let span = f(&odo[odo.len() - 1]["t"]) - f(&odo[0]["t"]);
    let odo_rate = (odo.len() - 1) as f64 / span;
    assert!(odo_rate < 60.0, "forwarded at {odo_rate:.1} Hz (limit 50)");
}
