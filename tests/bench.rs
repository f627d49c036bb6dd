//! Process-level test of `quad-ilc bench` (issue 7): a short run of both
//! wake-up strategies produces a complete `bench.json` and the plots.
//!
//! A benchmark reports, it does not assert: no timing is checked here, only
//! that every figure exists and is a number.

use quad_ilc_test_support as support;
use serde_json::Value;
use std::process::Command;
use std::time::Duration;
use support::Guard;

const STATS: [&str; 7] = ["count", "min", "p50", "p90", "p99", "p999", "max"];

fn number<'a>(v: &'a Value, path: &str) -> &'a Value {
    let mut cur = v;
    for key in path.split('.') {
        cur = cur
            .get(key)
            .unwrap_or_else(|| panic!("bench.json has no {path}"));
    }
    assert!(cur.is_number(), "{path} is not a number: {cur}");
    cur
}

fn stats(v: &Value, path: &str) {
    for s in STATS {
        number(v, &format!("{path}.{s}"));
    }
}

fn hops(v: &Value, key: &str) {
    let hops = v[key]
        .as_array()
        .unwrap_or_else(|| panic!("{key} is not a list"));
    let names: Vec<&str> = hops
        .iter()
        .map(|h| h["name"].as_str().expect("hop name"))
        .collect();
    for want in [
        "mocap-feed→observer",
        "observer→controller",
        "controller→vehicle",
    ] {
        assert!(names.contains(&want), "{key} lacks {want}: {names:?}");
    }
    for h in hops {
        for s in STATS {
            assert!(
                h[s].is_number(),
                "{key} {} has no number {s}: {h}",
                h["name"]
            );
        }
        assert!(h["lost"].is_number());
    }
}

fn run_fields(v: &Value) {
    for key in [
        "end_to_end_us",
        "udp_end_to_end_us",
        "jitter_us",
        "period_actual_us",
        "learner_update_us",
        "udp_jitter_us",
        "ipc_floor_us",
        "ipc_floor_rtt_us",
        "ipc_paced_us",
        "ipc_paced_rtt_us",
    ] {
        stats(v, key);
    }
    for key in [
        "samples",
        "lost",
        "expected",
        "udp_samples",
        "udp_lost",
        "ipc_samples",
        "ipc_lost",
        "fifo_priority",
        "pacer_lead_us",
    ] {
        number(v, key);
    }
    assert!(
        v["placement"].is_string(),
        "no placement: {}",
        v["placement"]
    );
    hops(v, "hops");
    hops(v, "udp_hops");
    for process in support::SERVICES {
        number(v, &format!("cpu_time_s.{process}"));
        number(v, &format!("cpu_percent.{process}"));
    }
    assert!(
        v["samples"].as_u64().unwrap() > 0,
        "no command reached the vehicle"
    );
    assert!(
        v["udp_samples"].as_u64().unwrap() > 0,
        "no UDP sample went round"
    );
}

#[test]
fn a_short_bench_of_both_strategies_writes_every_figure() {
    let _machine = support::real_time();
    let (prefix, dir) = support::unique("bench");
    let out = dir.join("out");
    let mut bench = Guard::spawn(
        Command::new(support::bin("quad-ilc"))
            .args([
                "bench",
                "--duration",
                "3",
                "--rate",
                "200",
                "--warmup",
                "0.5",
            ])
            .args([
                "--hot-duration",
                "0.5",
                "--strategy",
                "event,spin",
                "--spin-us",
                "100",
            ])
            .args(["--prefix", &prefix])
            .arg("--out")
            .arg(&out),
    );
    let (status, stdout, stderr) = bench.wait_bounded(Duration::from_secs(240));
    assert!(status.success(), "bench failed:\n{stderr}\n{stdout}");
    assert!(stdout.contains("end to end"), "no table:\n{stdout}");

    let text = std::fs::read_to_string(out.join("bench.json")).expect("bench.json");
    let v: Value = serde_json::from_str(&text).expect("bench.json is JSON");
    run_fields(&v);
    for key in ["rate_hz", "period_us", "duration_s", "machine.cores"] {
        number(&v, key);
    }
    assert!(v["machine"]["cpu_model"].is_string());
    assert_eq!(v["strategy"], "event");
    let runs = v["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 2);
    assert_eq!(runs[1]["strategy"], "spin");
    for run in runs {
        run_fields(run);
    }
    for file in ["latency.svg", "latency.png", "hops.svg", "hops.png"] {
        let meta = std::fs::metadata(out.join(file)).unwrap_or_else(|_| panic!("no {file}"));
        assert!(meta.len() > 1000, "{file} is nearly empty");
    }
    let png = std::fs::read(out.join("latency.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let svg = std::fs::read_to_string(out.join("latency.svg")).unwrap();
    assert!(svg.contains("<svg"));

    // Nothing of the run is left behind.
    assert!(
        support::wait_no_processes(&prefix, Duration::from_secs(5)).is_empty(),
        "processes of {prefix} still run"
    );
    let _ = std::fs::remove_dir_all(dir);
}

/// A 1 kHz real-time run through the whole pipeline loses no sample (issue
/// 13: a lost wake-up once left the observer asleep until its deadline and
/// lost two thirds of the samples). Lost means sent and never received, for
/// ticks the vehicle ran; how many ticks ran is the machine's business and
/// is not checked.
#[test]
fn a_1khz_real_time_run_loses_no_sample() {
    let _machine = support::real_time();
    let (prefix, dir) = support::unique("bench-1k");
    let out = dir.join("out");
    let mut bench = Guard::spawn(
        Command::new(support::bin("quad-ilc"))
            .args(["bench", "--duration", "3", "--rate", "1000"])
            .args(["--warmup", "0.5", "--hot-duration", "0.2"])
            .args(["--placement", "chain"])
            // The vehicle's tick spun from 200 µs before (plant-sim's lead).
            .args(["--pacer-lead-us", "200"])
            .args(["--prefix", &prefix])
            .arg("--out")
            .arg(&out),
    );
    let (status, stdout, stderr) = bench.wait_bounded(Duration::from_secs(240));
    assert!(status.success(), "bench failed:\n{stderr}\n{stdout}");
    let text = std::fs::read_to_string(out.join("bench.json")).expect("bench.json");
    let v: Value = serde_json::from_str(&text).expect("bench.json is JSON");
    run_fields(&v);
    assert_eq!(v["placement"], "chain");
    assert_eq!(v["pacer_lead_us"], 200);
    let expected = v["expected"].as_u64().unwrap();
    assert!(
        expected > 100,
        "only {expected} ticks ran: nothing to judge"
    );
    assert_eq!(v["lost"], 0, "samples lost in the pipeline: {}", v["hops"]);
    assert!(
        support::wait_no_processes(&prefix, Duration::from_secs(5)).is_empty(),
        "processes of {prefix} still run"
    );
    let _ = std::fs::remove_dir_all(dir);
}
