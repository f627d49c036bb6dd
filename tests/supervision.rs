//! Nothing flies unsupervised, nothing is lost (issue 19): the launcher's
//! death, a prefix shared by two runs, a stalled side consumer, a hang-up of
//! the whole run, the time limit, a reused output folder and a full disk.
//!
//! Each test uses its own prefix and folder, bounds its time and kills what it
//! started (the launcher's group; the services follow it by PDEATHSIG). The
//! real-time tests take the machine's cores for themselves
//! ([`support::real_time`]); the lockstep tests share it among themselves
//! ([`support::lockstep`]), never beside a real-time one.

use quad_ilc_test_support as support;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};
use support::{assert_clean, launch_cmd, Guard, Signal};

use support::{lockstep, real_time};

const LONG_RT: &str =
    "[experiment]\nlambda = 0.7\niterations = 10000\n[launch]\nclock = \"real-time\"\n";

fn summary(dir: &Path) -> serde_json::Value {
    let path = dir.join("summary.json");
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_slice(&bytes).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn log(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join("logs").join(format!("{name}.log"))).unwrap_or_default()
}

/// Item 1: the launcher is SIGKILLed in real time.
#[test]
fn killing_the_launcher_takes_every_child_down_and_the_prefix_runs_again() {
    let _rt = real_time();
    let (prefix, dir, cfg) = support::unique_with_config("orphan", LONG_RT);
    let mut g = Guard::spawn(&mut launch_cmd(&cfg, &dir.join("out"), &prefix));
    let lines = g.stderr_lines();
    lines.wait_for("phase learning", Duration::from_secs(60));
    let kids = support::children_of_run(&prefix, g.pid());
    assert_eq!(kids.len(), 6, "five services and the recorder: {kids:?}");
    g.signal(Signal::SIGKILL);
    let start = Instant::now();
    let left = support::poll_until(Duration::from_secs(5), Duration::from_millis(5), || {
        kids.iter().all(|&p| !support::alive(p)).then_some(())
    });
    let took = start.elapsed();
    eprintln!("every child gone {took:?} after the launcher's SIGKILL");
    assert!(left.is_some(), "children outlived the launcher: {kids:?}");
    assert!(took <= Duration::from_secs(1), "children took {took:?}");
    let _ = g.wait_bounded(Duration::from_secs(5));
    // The vehicle stopped by the request, not by force.
    assert!(log(&dir.join("out"), "plant-sim").contains("plant-sim stopped"));
    // Nothing of iceoryx2 left: the children removed the killed launcher's node too.
    let files = support::poll_until(Duration::from_secs(1), Duration::from_millis(10), || {
        support::iceoryx_files(&prefix).is_empty().then_some(())
    });
    assert!(files.is_some(), "{:?}", support::iceoryx_files(&prefix));
    // The same prefix runs again.
    let short = support::write_config(&dir, "short.toml", "[experiment]\niterations = 1\n");
    let mut again = Guard::spawn(&mut launch_cmd(&short, &dir.join("again"), &prefix));
    let (status, _, stderr) = again.wait_bounded(Duration::from_secs(120));
    assert!(status.success(), "relaunch failed:\n{stderr}");
    assert_clean(&prefix);
}

/// Item 2: a second launch (or a service by hand) on a prefix in use.
#[test]
fn a_prefix_in_use_is_refused_at_once_and_the_first_run_is_unharmed() {
    let _rt = real_time();
    let (prefix, dir, cfg) = support::unique_with_config("shared", LONG_RT);
    let mut first = Guard::spawn(&mut launch_cmd(&cfg, &dir.join("first"), &prefix));
    let lines = first.stderr_lines();
    lines.wait_for("iteration   0", Duration::from_secs(90));
    let kids = support::children_of_run(&prefix, first.pid());
    let start = Instant::now();
    let second = launch_cmd(&cfg, &dir.join("second"), &prefix)
        .output()
        .unwrap();
    let took = start.elapsed();
    let stderr = String::from_utf8_lossy(&second.stderr);
    eprintln!("second launch refused after {took:?}: {stderr}");
    assert_eq!(second.status.code(), Some(2), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    for name in ["launcher (pid ", "controller (pid ", "plant-sim (pid "] {
        assert!(
            stderr.contains(name),
            "names the running processes: {stderr}"
        );
    }
    assert!(
        !dir.join("second").exists(),
        "nothing written for the refused run"
    );
    // A service started by hand on the prefix is refused too.
    let learner = Command::new(support::bin("learner"))
        .args(["--prefix", &prefix, "--clock", "real-time"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&learner.stderr);
    assert!(!learner.status.success(), "{err}");
    assert!(err.contains("is already running (pid"), "{err}");
    // The first run goes on: every process alive, and it learns on.
    assert!(kids.iter().all(|&p| support::alive(p)), "{kids:?}");
    lines.wait_for("iteration   1", Duration::from_secs(60));
    first.signal(Signal::SIGINT);
    let (status, _, _) = first.wait_bounded(Duration::from_secs(30));
    assert_eq!(status.code(), Some(130));
    assert!(!log(&dir.join("first"), "plant-sim").contains("failsafe"));
    assert_clean(&prefix);
}

/// Item 3: the learner, then the recorder, frozen for longer than the
/// set-point buffer lasts (8192 samples: 8.2 s at 1 kHz).
#[test]
fn a_stalled_learner_or_recorder_never_stops_the_real_time_loop() {
    let _rt = real_time();
    for victim in ["learner", "recorder"] {
        let (prefix, dir, cfg) = support::unique_with_config(
            "stall",
            "[experiment]\nlambda = 0.7\niterations = 10000\ncontrol_rate_hz = 1000.0\n\
             [mocap]\nrate_hz = 1000.0\n[plant]\nrate_hz = 1000.0\n[launch]\nclock = \"real-time\"\n",
        );
        let out = dir.join("out");
        let mut g = Guard::spawn(&mut launch_cmd(&cfg, &out, &prefix));
        let lines = g.stderr_lines();
        lines.wait_for("iteration   0", Duration::from_secs(90));
        let pid = support::pid_named(&prefix, victim).expect(victim);
        support::signal(pid, Signal::SIGSTOP);
        std::thread::sleep(Duration::from_secs(12));
        support::signal(pid, Signal::SIGCONT);
        // The learner catches up and learns on.
        let seen = lines.wait_for("iteration   2", Duration::from_secs(90));
        g.signal(Signal::SIGINT);
        let (status, _, _) = g.wait_bounded(Duration::from_secs(60));
        let rest = lines.rest().join("\n");
        assert_eq!(status.code(), Some(130), "{victim}: {seen:?}\n{rest}");
        let plant = log(&out, "plant-sim");
        assert!(
            !plant.contains("failsafe"),
            "{victim} frozen: the vehicle went into failsafe:\n{plant}"
        );
        let controller = log(&out, "controller");
        assert!(
            controller.contains("not keeping up"),
            "{victim} frozen: no drop reported:\n{controller}"
        );
        assert_clean(&prefix);
    }
}

/// Item 6: SIGHUP to every process of the run at once (a closed terminal).
#[test]
fn a_hang_up_of_the_whole_run_finishes_the_recording_and_exits_129() {
    let _machine = lockstep();
    let (prefix, dir) = support::unique("hup");
    let cfg = support::write_config(&dir, "long.toml", "[experiment]\niterations = 10000\n");
    let out = dir.join("out");
    let mut g = Guard::spawn(&mut launch_cmd(&cfg, &out, &prefix));
    let lines = g.stderr_lines();
    lines.wait_for("iteration   2", Duration::from_secs(120));
    for pid in support::pids_with(&prefix) {
        support::signal(pid, Signal::SIGHUP);
    }
    let (status, _, _) = g.wait_bounded(Duration::from_secs(60));
    assert_eq!(status.code(), Some(129), "{:?}", lines.rest());
    for file in [
        "summary.json",
        "report.md",
        "corrections.toml",
        "recording.mcap",
    ] {
        assert!(out.join(file).is_file(), "{file} missing");
    }
    assert!(summary(&out)["iterations"].as_array().unwrap().len() >= 3);
    let bytes = std::fs::read(out.join("recording.mcap")).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a closed MCAP");
    assert!(summary.stats.unwrap().message_count > 1000);
    assert_clean(&prefix);
}

/// Item 8 (and 7's "simulate and launch agree on every time limit").
#[test]
fn the_time_limit_ends_the_run_cleanly_the_same_in_simulate_and_launch() {
    let machine = lockstep();
    let (prefix, dir, cfg) = support::unique_with_config(
        "limit",
        "[experiment]\niterations = 10000\n[launch]\nmax_duration_s = 40.0\n",
    );
    let sim = dir.join("sim");
    support::run_ok(&mut support::simulate_cmd(&cfg, &sim));
    let mut g = Guard::spawn(&mut launch_cmd(&cfg, &dir.join("launch"), &prefix));
    let (status, _, stderr) = g.wait_bounded(Duration::from_secs(120));
    assert!(status.success(), "{stderr}");
    assert!(stderr.contains("time limit"), "{stderr}");
    let (a, b) = (summary(&sim), summary(&dir.join("launch")));
    assert_eq!(a, b, "simulate and launch differ");
    assert_eq!(a["outcome"], "time limit: stopped after 40 s");
    let phases: Vec<&str> = a["phases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["name"].as_str().unwrap())
        .collect();
    assert_eq!(phases.last(), Some(&"landed"), "{phases:?}");
    assert!(phases.contains(&"exit"), "left the maneuver: {phases:?}");
    assert_clean(&prefix);
    drop(machine);
    // Real time: the same clean end.
    let _rt = real_time();
    let (prefix, dir, cfg) = support::unique_with_config(
        "limitrt",
        "[experiment]\nlambda = 0.7\niterations = 10000\n[launch]\nclock = \"real-time\"\nmax_duration_s = 15.0\n",
    );
    let mut g = Guard::spawn(&mut launch_cmd(&cfg, &dir.join("out"), &prefix));
    let (status, _, stderr) = g.wait_bounded(Duration::from_secs(120));
    assert!(status.success(), "{stderr}");
    assert_eq!(
        summary(&dir.join("out"))["outcome"],
        "time limit: stopped after 15 s"
    );
    assert_clean(&prefix);
}

/// Item 10: an output folder that holds a run.
#[test]
fn a_folder_holding_a_run_is_refused_unless_forced_and_never_mixed() {
    let _machine = lockstep();
    let (prefix, dir, cfg) =
        support::unique_with_config("reuse", "[experiment]\nlambda = 0.7\niterations = 1\n");
    let out = dir.join("out");
    let mut g = Guard::spawn(&mut launch_cmd(&cfg, &out, &prefix));
    assert!(g.wait_bounded(Duration::from_secs(120)).0.success());
    let before = std::fs::read(out.join("summary.json")).unwrap();
    for sub in ["launch", "simulate"] {
        let o = Command::new(support::bin("quad-ilc"))
            .args([sub, "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&out)
            .args(if sub == "launch" {
                vec!["--prefix", &prefix]
            } else {
                vec![]
            })
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{sub}: {err}");
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(
            err.contains("already holds a run") && err.contains("--force"),
            "{err}"
        );
    }
    assert_eq!(std::fs::read(out.join("summary.json")).unwrap(), before);
    let mut g = Guard::spawn(launch_cmd(&cfg, &out, &prefix).arg("--force"));
    let (status, _, stderr) = g.wait_bounded(Duration::from_secs(120));
    assert!(status.success(), "{stderr}");
    // One run's logs, not two appended.
    assert_eq!(
        log(&out, "controller")
            .matches("controller stopped")
            .count(),
        1
    );
    assert_clean(&prefix);
}

/// Item 5: the run's folder on a 3 MB file system (a tmpfs in a mount
/// namespace of the test's own: `unshare -rm`).
#[test]
fn a_full_disk_keeps_every_iteration_and_a_readable_recording() {
    let _machine = lockstep();
    let (prefix, dir) = support::unique("full");
    let cfg = support::write_config(
        &dir,
        "fixed.toml",
        "[experiment]\nlambda = 0.7\niterations = 20\n",
    );
    let small = dir.join("small");
    let copy = dir.join("copy");
    std::fs::create_dir_all(&small).unwrap();
    // The launch runs inside the namespace; what it left is copied out before
    // the namespace (and its tmpfs) ends.
    let script = format!(
        "mount -t tmpfs -o size=3m none '{small}' || exit 97\n\
         '{bin}' launch --config '{cfg}' --out '{small}/run' --prefix '{prefix}'\n\
         rc=$?\ndf -k '{small}' >&2\ncp -r '{small}/run' '{copy}'\nexit $rc",
        small = small.display(),
        bin = support::bin("quad-ilc").display(),
        cfg = cfg.display(),
        copy = copy.display(),
    );
    let mut g = Guard::spawn(Command::new("unshare").args(["-rm", "sh", "-c", &script]));
    let (status, _, stderr) = g.wait_bounded(Duration::from_secs(180));
    assert_ne!(
        status.code(),
        Some(97),
        "cannot mount a tmpfs in a user and mount namespace (unshare -rm): {stderr}"
    );
    assert_eq!(
        status.code(),
        Some(1),
        "the full disk must fail the run:\n{stderr}"
    );
    assert!(
        stderr.contains("No space left on device"),
        "the cause is named:\n{stderr}"
    );
    // summary.json: whole, with the iterations written before the disk filled.
    let s = summary(&copy);
    let n = s["iterations"].as_array().unwrap().len();
    assert!(n >= 1, "{s}");
    // The recording: cut to its last complete chunk, readable to its end.
    let recorder = log(&copy, "recorder");
    assert!(recorder.contains("readable MCAP"), "{recorder}");
    let bytes = std::fs::read(copy.join("recording.mcap")).unwrap();
    let mut messages = 0u64;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        m.unwrap_or_else(|e| panic!("unreadable after {messages} messages: {e}"));
        messages += 1;
    }
    eprintln!("full disk: {n} iterations in summary.json, {messages} messages kept");
    assert!(messages > 1000, "{messages}");
    assert_clean(&prefix);
}

/// Item 6 for `simulate`: a signal ends the in-process run with its results.
#[test]
fn a_signal_to_simulate_ends_it_with_its_results_and_128_plus_n() {
    let _machine = lockstep();
    let (_, dir) = support::unique("simsig");
    let cfg = support::write_config(&dir, "long.toml", "[experiment]\niterations = 10000\n");
    for (signal, code) in [(Signal::SIGHUP, 129), (Signal::SIGTERM, 143)] {
        let out = dir.join(format!("out-{code}"));
        let mut g = Guard::spawn(&mut support::simulate_cmd(&cfg, &out));
        let lines = g.stderr_lines();
        lines.wait_for("iteration   5", Duration::from_secs(120));
        g.signal(signal);
        let (status, _, _) = g.wait_bounded(Duration::from_secs(60));
        assert_eq!(status.code(), Some(code), "{:?}", lines.rest());
        let n = summary(&out)["iterations"].as_array().unwrap().len();
        assert!((6..10000).contains(&n), "{n} iterations");
        assert!(out.join("report.md").is_file() && out.join("corrections.toml").is_file());
        let bytes = std::fs::read(out.join("recording.mcap")).unwrap();
        assert!(
            mcap::Summary::read(&bytes).unwrap().is_some(),
            "a closed MCAP"
        );
    }
}
