//! The test support's [`Guard`] (issue 19): whatever a guarded process
//! started is killed with it, when the guard is dropped and when a bounded
//! wait times out, so that a failing test leaves nothing running.

use quad_ilc_test_support as support;
use std::process::Command;
use std::time::Duration;
use support::Guard;

/// How long a killed group may take to disappear.
const GONE: Duration = Duration::from_secs(5);

/// A shell with a background grandchild; returns the guard and the grandchild's pid.
fn shell_with_grandchild() -> (Guard, u32) {
    shell_with_background("sleep 300")
}

/// A shell running `job` in the background; returns the guard and the job's pid.
fn shell_with_background(job: &str) -> (Guard, u32) {
    let script = format!("{job} & echo $!; sleep 300");
    let mut g = Guard::spawn(Command::new("sh").args(["-c", &script]));
    let grandchild: u32 = g
        .stdout_lines()
        .next_within(Duration::from_secs(10))
        .expect("the shell prints the pid of its background job")
        .trim()
        .parse()
        .expect("a pid");
    (g, grandchild)
}

/// Checks that the shell, its grandchild and the whole group are gone (bounded).
fn assert_gone(pgid: u32, grandchild: u32) {
    let gone = support::poll_until(GONE, Duration::from_millis(10), || {
        support::group_members(pgid).is_empty().then_some(())
    });
    assert!(
        gone.is_some(),
        "members of group {pgid} survive: {:?}",
        support::group_members(pgid)
    );
    assert!(!support::alive(pgid), "the shell {pgid} survives");
    assert!(
        !support::alive(grandchild),
        "the grandchild {grandchild} survives"
    );
}

#[test]
fn dropping_the_guard_kills_the_whole_process_group() {
    let (g, grandchild) = shell_with_grandchild();
    let pgid = g.pid();
    // The shell leads a group of its own, and its background job is in it.
    let members = support::group_members(pgid);
    assert!(
        members.contains(&pgid) && members.contains(&grandchild),
        "group {pgid}: {members:?}"
    );
    drop(g);
    assert_gone(pgid, grandchild);
}

#[test]
fn a_timed_out_wait_kills_the_whole_process_group() {
    let (mut g, grandchild) = shell_with_grandchild();
    let pgid = g.pid();
    let timed_out = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        g.wait_bounded(Duration::from_millis(200))
    }));
    let message = timed_out.expect_err("the shell does not exit by itself");
    let message = message
        .downcast_ref::<String>()
        .map(String::as_str)
        .unwrap_or_default();
    assert!(message.contains("did not exit within"), "{message}");
    // Killed by the wait itself, before the guard is dropped.
    assert_gone(pgid, grandchild);
    drop(g);
}

#[test]
fn a_grandchild_that_outlives_its_parent_is_killed_with_the_group() {
    // The shell exits at once; its background job lives on in the group
    // (its output elsewhere, so that the shell's stdout ends with the shell).
    let mut g = Guard::spawn(Command::new("sh").args(["-c", "sleep 300 >/dev/null & echo $!"]));
    let (status, stdout, _) = g.wait_bounded(Duration::from_secs(10));
    assert!(status.success());
    let grandchild: u32 = stdout.trim().parse().expect("a pid");
    let pgid = g.pid();
    assert!(support::alive(grandchild), "the background job runs on");
    drop(g);
    assert_gone(pgid, grandchild);
}

/// A real-time launch under a guard: the launcher starts its children in its
/// own process group, so dropping the guard (what a failing or timed-out test
/// does) kills every process of the run, not only the launcher.
#[test]
fn dropping_the_guard_of_a_real_time_launch_kills_every_process_of_the_run() {
    let (prefix, dir, cfg) = support::unique_with_config(
        "guardrt",
        "[experiment]\niterations = 10000\n[launch]\nclock = \"real-time\"\n",
    );
    let launch = |out: &str, cfg: &std::path::Path| {
        Guard::spawn(&mut support::launch_cmd(cfg, &dir.join(out), &prefix))
    };
    let mut g = launch("rt", &cfg);
    let lines = g.stderr_lines();
    lines.wait_for("all processes connected", Duration::from_secs(60));
    let running = support::pids_with(&prefix);
    for name in support::SERVICES {
        assert!(
            support::pid_named(&prefix, name).is_some(),
            "{name} runs: {running:?}"
        );
    }
    // The launcher starts each child in a group of its own (it stops them in
    // order); what reaches them when the guard SIGKILLs the launcher's group
    // is the parent-death signal each service asks for.
    drop(g);
    let left = support::wait_no_processes(&prefix, GONE);
    assert!(left.is_empty(), "processes of {prefix} survive: {left:?}");

    // SIGKILL leaves the run's iceoryx2 files; the next launch with the same
    // prefix cleans them up and runs.
    let short = support::write_config(&dir, "short.toml", "[experiment]\niterations = 1\n");
    let (status, _, stderr) = launch("after", &short).wait_bounded(Duration::from_secs(120));
    assert!(status.success(), "launch after the kill failed:\n{stderr}");
    support::assert_clean(&prefix);
}

#[test]
fn a_descendant_in_a_group_of_its_own_that_ignores_sigterm_is_killed_too() {
    // As a launcher's service: its own process group, and a hung one.
    let (g, other) = shell_with_background("setsid sh -c \"trap '' TERM; exec sleep 300\"");
    let left = support::poll_until(GONE, Duration::from_millis(10), || {
        (!support::group_members(g.pid()).contains(&other)).then_some(())
    });
    assert!(left.is_some(), "setsid took it out of the group");
    assert!(support::alive(other));
    drop(g);
    let gone = support::poll_until(GONE, Duration::from_millis(10), || {
        (!support::alive(other)).then_some(())
    });
    assert!(gone.is_some(), "the descendant {other} survived its guard");
}
