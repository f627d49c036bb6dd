//! Issue 19, item 4: progress output never decides a run. With stderr
//! closed after its first line (as `quad-ilc launch … 2>&1 | head -1` does),
//! `simulate` and `launch` run to the end, exit 0 and write every iteration
//! to summary.json (before, the next progress line panicked, rc 101, and
//! summary.json was never written).

use quad_ilc_test_support as support;
use std::time::Duration;
use support::{assert_clean, Guard};

const SHORT_FIXED: &str = "[experiment]\nschedule = \"fixed\"\nlambda = 0.7\niterations = 3\n";

fn iterations(out: &std::path::Path) -> usize {
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json written");
    let v: serde_json::Value = serde_json::from_str(&text).expect("a summary");
    v["iterations"].as_array().expect("iterations").len()
}

#[test]
fn a_closed_stderr_loses_nothing_in_simulate_and_launch() {
    let (prefix, dir) = support::unique("closed-stderr");
    let cfg = support::write_config(&dir, "short.toml", SHORT_FIXED);

    let mut sim = Guard::spawn(&mut support::simulate_cmd(&cfg, &dir.join("sim")));
    let first = sim.close_stderr_after_first_line();
    let (status, _, _) = sim.wait_bounded(Duration::from_secs(120));
    assert!(
        status.success(),
        "simulate: {status:?} (first line {first:?})"
    );
    assert_eq!(iterations(&dir.join("sim")), 4, "iterations 0..=3");

    let mut run = Guard::spawn(&mut support::launch_cmd(&cfg, &dir.join("launch"), &prefix));
    let first = run.close_stderr_after_first_line();
    assert!(first.starts_with("launching"), "{first}");
    let (status, _, _) = run.wait_bounded(Duration::from_secs(240));
    assert!(status.success(), "launch: {status:?}");
    assert_eq!(iterations(&dir.join("launch")), 4);
    assert_eq!(
        std::fs::read(dir.join("sim/summary.json")).unwrap(),
        std::fs::read(dir.join("launch/summary.json")).unwrap()
    );
    assert_clean(&prefix);
}
