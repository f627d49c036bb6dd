//! Process-level tests of the five-process pipeline (issue: the five-process
//! pipeline over iceoryx2, and the launch script).
//!
//! Each test uses its own iceoryx2 prefix and folder, bounds its time and kills
//! whatever it started. The real-time test has the machine to itself.

use quad_ilc_test_support as support;
use std::process::Command;
use std::time::Duration;
use support::{assert_clean, launch_cmd, Guard, Signal};

const SHORT_FIXED: &str = "[experiment]\nschedule = \"fixed\"\nlambda = 0.7\niterations = 3\n";

fn simulate(config: &std::path::Path, out: &std::path::Path) -> Vec<u8> {
    support::run_ok(&mut support::simulate_cmd(config, out));
    std::fs::read(out.join("summary.json")).expect("summary")
}

#[test]
fn lockstep_launch_reproduces_simulate_bit_for_bit() {
    let _machine = support::lockstep();
    let (prefix, dir) = support::unique("bits");
    let cfg = support::write_config(&dir, "short.toml", SHORT_FIXED);
    let reference = simulate(&cfg, &dir.join("sim"));
    let mut g = Guard::spawn(&mut launch_cmd(&cfg, &dir.join("launch"), &prefix));
    let (status, _, stderr) = g.wait_bounded(Duration::from_secs(120));
    assert!(status.success(), "launch failed:\n{stderr}");
    let piped = std::fs::read(dir.join("launch/summary.json")).unwrap();
    assert_eq!(
        String::from_utf8_lossy(&reference),
        String::from_utf8_lossy(&piped)
    );
    assert_eq!(reference, piped);
    for p in support::SERVICES {
        assert!(
            dir.join(format!("launch/logs/{p}.log")).exists(),
            "log of {p}"
        );
    }
    assert_clean(&prefix);
}

#[test]
fn two_launches_at_once_do_not_interfere() {
    let _machine = support::lockstep();
    let (prefix_a, dir) = support::unique("twoa");
    let (prefix_b, _) = support::unique("twob");
    let cfg = support::write_config(&dir, "short.toml", "[experiment]\niterations = 1\n");
    let reference = simulate(&cfg, &dir.join("sim"));
    let mut a = Guard::spawn(&mut launch_cmd(&cfg, &dir.join("a"), &prefix_a));
    let mut b = Guard::spawn(&mut launch_cmd(&cfg, &dir.join("b"), &prefix_b));
    let (sa, _, ea) = a.wait_bounded(Duration::from_secs(120));
    let (sb, _, eb) = b.wait_bounded(Duration::from_secs(120));
    assert!(sa.success() && sb.success(), "{ea}\n{eb}");
    assert_eq!(
        std::fs::read(dir.join("a/summary.json")).unwrap(),
        reference
    );
    assert_eq!(
        std::fs::read(dir.join("b/summary.json")).unwrap(),
        reference
    );
    assert_clean(&prefix_a);
    assert_clean(&prefix_b);
}

#[test]
fn real_time_run_shows_the_error_falling() {
    let _machine = support::real_time();
    let (prefix, dir, cfg) = support::unique_with_config(
        "rt",
        "[experiment]\nlambda = 0.7\niterations = 2\n[launch]\nclock = \"real-time\"\n",
    );
    let mut g = Guard::spawn(&mut launch_cmd(&cfg, &dir.join("out"), &prefix));
    // 1 + 3 × 2 periods of 4.7 s in real time.
    let (status, _, stderr) = g.wait_bounded(Duration::from_secs(120));
    assert!(status.success(), "launch failed:\n{stderr}");
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("out/summary.json")).unwrap()).unwrap();
    let its = summary["iterations"].as_array().unwrap();
    assert_eq!(its.len(), 3, "{summary}");
    let max = |i: usize| {
        its[i]["coefficient_norms_m"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .fold(0.0, f64::max)
    };
    assert!(max(0) > 0.5, "initial error {}", max(0));
    assert!(
        max(1) < 0.5 * max(0) && max(2) < 0.2 * max(0),
        "no fall: {} {} {}",
        max(0),
        max(1),
        max(2)
    );
    assert_clean(&prefix);
}

#[test]
fn ctrl_c_stops_every_process_and_leaves_nothing_behind() {
    let _machine = support::lockstep();
    let (prefix, dir) = support::unique("int");
    let cfg = support::write_config(&dir, "long.toml", "[experiment]\niterations = 10000\n");
    let mut g = Guard::spawn(&mut launch_cmd(&cfg, &dir.join("out"), &prefix));
    let lines = g.stderr_lines();
    lines.wait_for("all processes connected", Duration::from_secs(30));
    g.signal(Signal::SIGINT);
    let (status, _, _) = g.wait_bounded(Duration::from_secs(10));
    assert_eq!(status.code(), Some(130), "interrupted exit code");
    assert!(
        dir.join("out/summary.json").exists(),
        "data already produced is kept"
    );
    assert_clean(&prefix);
}

#[test]
fn kill_9_of_each_process_is_reported_by_name_and_cleaned_up() {
    let _machine = support::lockstep();
    let (prefix, dir) = support::unique("kill");
    let cfg = support::write_config(&dir, "long.toml", "[experiment]\niterations = 10000\n");
    for victim in support::SERVICES {
        let out = dir.join(victim);
        let mut g = Guard::spawn(&mut launch_cmd(&cfg, &out, &prefix));
        let lines = g.stderr_lines();
        lines.wait_for("all processes connected", Duration::from_secs(30));
        let pid =
            support::pid_named(&prefix, victim).unwrap_or_else(|| panic!("no {victim} process"));
        support::signal(pid, Signal::SIGKILL);
        let (status, _, _) = g.wait_bounded(Duration::from_secs(15));
        let rest = lines.rest().join("\n");
        assert!(!status.success(), "launcher must fail when {victim} dies");
        assert!(
            rest.contains(&format!("{victim} was killed by signal 9")),
            "report names {victim}:\n{rest}"
        );
        let left = support::wait_no_processes(&prefix, Duration::from_secs(5));
        assert!(
            left.is_empty(),
            "processes left after killing {victim}: {left:?}"
        );
    }
    // The same prefix works again with no manual cleanup.
    let short = support::write_config(&dir, "short.toml", "[experiment]\niterations = 1\n");
    let mut g = Guard::spawn(&mut launch_cmd(&short, &dir.join("after"), &prefix));
    let (status, _, stderr) = g.wait_bounded(Duration::from_secs(120));
    assert!(status.success(), "launch after kills failed:\n{stderr}");
    assert_clean(&prefix);
}

#[test]
fn every_service_runs_on_its_own() {
    for s in support::SERVICES {
        let out = Command::new(support::bin(s))
            .arg("--help")
            .output()
            .unwrap();
        assert!(out.status.success(), "{s} --help");
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            text.contains("--config") && text.contains("--prefix"),
            "{s} --help:\n{text}"
        );
    }
    // A bad config is one line and exit code 2, for a service alone.
    let (_, dir) = support::unique("badcfg");
    let cfg = support::write_config(&dir, "bad.toml", "[plant]\nwobble = 1\n");
    let out = support::run_with_config("observer", &cfg, &[]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<_> = err.lines().filter(|l| l.contains("error")).collect();
    assert_eq!(lines.len(), 1, "{err}");
    assert!(lines[0].contains("wobble"), "{err}");
}
