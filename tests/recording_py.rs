//! The recording read back by a reader this project did not write: the
//! Python `mcap` library and its protobuf decoder (tests/peers/read_recording.py,
//! installed by `scripts/test`). Every channel has its schema, every tick its
//! messages, the poses carry the vehicle's positions, and the learner status
//! carries the numbers of summary.json, bit for bit.

use quad_ilc_test_support as support;
use serde_json::Value;
use std::path::Path;
use std::process::Command;

const SHORT_FIXED: &str = "[experiment]\nschedule = \"fixed\"\nlambda = 0.7\niterations = 3\n";

fn floats(v: &Value) -> Vec<u64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number").to_bits())
        .collect()
}

#[test]
fn python_mcap_reads_every_channel_and_the_numbers_of_summary_json() {
    let (_, dir) = support::unique("rec-py");
    let cfg = support::write_config(&dir, "short.toml", SHORT_FIXED);
    let out = dir.join("sim");
    support::run_ok(&mut support::simulate_cmd(&cfg, &out));

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers/read_recording.py");
    let read = Command::new("python3")
        .arg(script)
        .arg(out.join("recording.mcap"))
        .output()
        .expect("python3 runs");
    assert!(
        read.status.success(),
        "read_recording.py failed (the `mcap` package is installed by scripts/test):\n{}",
        String::from_utf8_lossy(&read.stderr)
    );
    let got: Value = serde_json::from_slice(&read.stdout).expect("one JSON object");

    for (topic, schema) in support::RECORDING_CHANNELS {
        assert_eq!(got["channels"][topic][0], schema, "{topic}");
    }
    let messages = got["messages"].as_object().expect("counts");
    let total: u64 = messages.values().map(|n| n.as_u64().unwrap()).sum();
    assert_eq!(got["statistics"].as_u64(), Some(total));
    let ticks = messages["/vehicle/state"].as_u64().unwrap();
    assert!(ticks > 1000, "{ticks} ticks");
    for topic in ["/estimate", "/command", "/setpoint"] {
        assert_eq!(messages[topic].as_u64(), Some(ticks), "{topic}");
    }
    // The pose channels at the default 50 Hz: every 4th of the 200 Hz ticks.
    let poses = ticks.div_ceil(4);
    for topic in [
        "/vehicle/pose",
        "/estimate/pose",
        "/setpoint/pose",
        "/nominal/pose",
    ] {
        assert_eq!(messages[topic].as_u64(), Some(poses), "{topic}");
    }
    let pose_ticks: Vec<u64> = got["pose_ticks"]
        .as_array()
        .expect("pose ticks")
        .iter()
        .map(|t| t.as_u64().unwrap())
        .collect();
    assert_eq!(pose_ticks, (0..ticks).step_by(4).collect::<Vec<u64>>());
    assert_eq!(got["pose_mismatches"], 0);
    assert_eq!(got["first_state"]["tick"], 0);

    let summary: Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    let iterations = summary["iterations"].as_array().expect("iterations");
    let measured = got["measured"].as_array().expect("measured");
    assert_eq!(measured.len(), iterations.len());
    for (m, it) in measured.iter().zip(iterations) {
        assert_eq!(m["iteration"], it["index"]);
        assert_eq!(
            floats(&m["coefficient_norms_m"]),
            floats(&it["coefficient_norms_m"])
        );
        assert_eq!(
            m["peak_error_m"].as_f64().map(f64::to_bits),
            it["peak_error_m"].as_f64().map(f64::to_bits)
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
