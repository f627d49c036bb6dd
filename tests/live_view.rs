//! The live view (issue 18): `quad-ilc launch --live` serves the Foxglove
//! WebSocket protocol; a client this project did not write the protocol side
//! of (tests/peers/foxglove_client.py: the `websockets` package, and
//! `google.protobuf` decoding by the schemas the server advertises) connects
//! mid-run, gets the static scene at once, and receives poses and learner
//! statuses that are the recording's messages of the same ticks, bit for bit.
//! A stalled client beside it changes nothing: the run's results are those of
//! `simulate`.
//!
//! Each launch uses its own iceoryx2 prefix, port and folder and bounds its
//! time; the guard kills the whole process group.

use quad_ilc_test_support as support;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;
use support::{assert_clean, Guard};

const RUN: &str = "[experiment]\nschedule = \"fixed\"\nlambda = 0.7\niterations = 6\n";

fn free_tcp_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free TCP port")
}

/// (topic, log time) → payload, of every message in `recording.mcap`.
fn recording(path: &Path) -> BTreeMap<(String, u64), Vec<u8>> {
    let bytes = std::fs::read(path).expect("recording.mcap");
    let mut out = BTreeMap::new();
    for msg in mcap::MessageStream::new(&bytes).expect("valid mcap") {
        let msg = msg.expect("valid message");
        out.insert((msg.channel.topic.clone(), msg.log_time), msg.data.to_vec());
    }
    out
}

fn client(port: u16, extra: &[&str]) -> Command {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers/foxglove_client.py");
    let mut c = Command::new("python3");
    c.arg(script)
        .arg(format!("ws://127.0.0.1:{port}"))
        .args(["--seconds", "200", "--connect-timeout", "60"])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    c
}

fn b64(s: &str) -> Vec<u8> {
    // The standard alphabet with padding, as Python's base64 writes it.
    const ALPHABET: &[u8] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = Vec::new();
    let (mut acc, mut bits) = (0u32, 0);
    for c in s.bytes().filter(|&c| c != b'=') {
        let v = ALPHABET.iter().position(|&a| a == c).expect("base64") as u32;
        acc = (acc << 6) | v;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
            acc &= (1 << bits) - 1;
        }
    }
    out
}

#[test]
fn a_live_client_gets_the_scene_at_once_and_the_recording_s_messages() {
    let (prefix, dir) = support::unique("live");
    let cfg = support::write_config(&dir, "live.toml", RUN);
    let port = free_tcp_port();
    let mut run = Guard::spawn(
        support::launch_cmd(&cfg, &dir.join("launch"), &prefix)
            .args(["--live", &format!("127.0.0.1:{port}")]),
    );
    // A reader that reads, and one that subscribes to everything and then
    // reads nothing at all.
    let mut reader = Guard::spawn(&mut client(
        port,
        &[
            "--topic",
            "/vehicle/pose",
            "--topic",
            "/learner/status",
            "--topic",
            "/scene",
            "--topic",
            "/setpoint",
        ],
    ));
    let mut stalled = Guard::spawn(&mut client(port, &["--read-nothing", "--seconds", "60"]));
    let (status, _, stderr) = run.wait_bounded(Duration::from_secs(240));
    assert!(status.success(), "launch failed:\n{stderr}");
    let (client_status, stdout, client_err) = reader.wait_bounded(Duration::from_secs(60));
    assert!(client_status.success(), "client failed:\n{client_err}");
    stalled.stop();

    let lines: Vec<Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
        .collect();
    let done = lines.last().expect("a last line");
    assert_eq!(
        done["done"], true,
        "the server closed the connection at the end"
    );
    let advertised: Vec<&str> = done["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    for topic in [
        "/vehicle/pose",
        "/setpoint/pose",
        "/setpoint",
        "/learner/status",
        "/correction",
        "/tf",
        "/scene",
    ] {
        assert!(advertised.contains(&topic), "{topic} in {advertised:?}");
    }
    let messages = &lines[..lines.len() - 1];
    fn on<'a>(messages: &'a [Value], topic: &'a str) -> impl Iterator<Item = &'a Value> + 'a {
        messages.iter().filter(move |m| m["topic"] == topic)
    }
    let on = |topic: &'static str| on(messages, topic);

    // The static scene first: the nominal path as a line strip, at once.
    let first_scene = on("/scene").next().expect("a scene");
    let entities = first_scene["message"]["entities"].as_array().unwrap();
    assert_eq!(entities[0]["id"], "nominal", "{first_scene}");
    let points = entities[0]["lines"][0]["points"].as_array().unwrap();
    assert!(points.len() > 100, "the whole path");
    assert!(
        on("/scene").any(|m| m["message"]["entities"]
            .as_array()
            .unwrap()
            .iter()
            .any(|e| e["id"] == "vehicle_trail")),
        "the trail follows"
    );

    // Poses, statuses and set-point samples: the recording's bytes for the
    // same topic and log time; the decoded values are the recording's too.
    let rec = recording(&dir.join("launch/recording.mcap"));
    let mut matched = BTreeMap::<&str, usize>::new();
    for topic in ["/vehicle/pose", "/learner/status", "/setpoint"] {
        for m in on(topic) {
            let t = m["log_time"].as_u64().unwrap();
            let recorded = rec
                .get(&(topic.to_string(), t))
                .unwrap_or_else(|| panic!("{topic} at {t} ns is not in the recording"));
            assert_eq!(
                &b64(m["payload"].as_str().unwrap()),
                recorded,
                "{topic} at {t} ns"
            );
            *matched.entry(topic).or_default() += 1;
        }
    }
    assert!(
        matched.get("/vehicle/pose").copied().unwrap_or(0) > 100,
        "{matched:?}"
    );
    assert!(
        matched.get("/learner/status").copied().unwrap_or(0) >= 2,
        "{matched:?}"
    );
    assert!(
        matched.get("/setpoint").copied().unwrap_or(0) > 100,
        "{matched:?}"
    );
    // Decoded by the client: a status carries the norms per harmonic.
    let status = on("/learner/status").last().unwrap();
    let norms = status["message"]["coefficient_norms_m"].as_array().unwrap();
    assert_eq!(norms.len(), 11, "k = 0..=10");
    let pose = on("/vehicle/pose").last().unwrap();
    assert_eq!(pose["message"]["frame_id"], "world");
    assert!(pose["message"]["pose"]["position"]["z"].as_f64().unwrap() > 0.0);

    // Neither client changed the run: its results are simulate's.
    support::run_ok(&mut support::simulate_cmd(&cfg, &dir.join("sim")));
    assert_eq!(
        std::fs::read(dir.join("sim/summary.json")).unwrap(),
        std::fs::read(dir.join("launch/summary.json")).unwrap()
    );
    // Every message of the recording too (the files differ only in the
    // configuration they carry, which names the live address).
    assert!(
        recording(&dir.join("sim/recording.mcap")) == rec,
        "the recording with the live view on is simulate's"
    );
    assert_clean(&prefix);
}

#[test]
fn a_bad_or_taken_live_address_is_one_line_and_exit_2() {
    let (prefix, dir) = support::unique("live-bad");
    let cfg = support::write_config(&dir, "live.toml", RUN);
    for (args, needle) in [
        (vec!["--live", "localhost"], "launch.live"),
        (
            vec!["--live", "127.0.0.1:8765", "--no-record"],
            "--no-record",
        ),
    ] {
        let o = support::launch_cmd(&cfg, &dir.join("bad"), &prefix)
            .args(&args)
            .output()
            .expect("launch runs");
        assert_eq!(o.status.code(), Some(2), "{args:?}: {o:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(err.contains(needle), "{err}");
    }
    // A port in use: the recorder cannot serve, the launch stops with the reason.
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let mut g = Guard::spawn(
        support::launch_cmd(&cfg, &dir.join("taken"), &prefix)
            .args(["--live", &format!("127.0.0.1:{port}")]),
    );
    let (status, _, stderr) = g.wait_bounded(Duration::from_secs(120));
    assert!(!status.success(), "{stderr}");
    let log = std::fs::read_to_string(dir.join("taken/logs/recorder.log")).unwrap_or_default();
    assert!(
        log.contains("cannot serve on") || stderr.contains("recorder"),
        "{stderr}\n{log}"
    );
    assert_clean(&prefix);
}
