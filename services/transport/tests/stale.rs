//! Resources of a process killed with SIGKILL (no `Drop`) are removed, by
//! `cleanup_stale` or by the next `Transport::new`.

mod common;

use common::{open_publisher, open_subscriber, unique_prefix};
use iceoryx2::config::Config;
use iceoryx2::prelude::*;
use quad_ilc_core::msg::Command;
use quad_ilc_transport::{cleanup_stale, Topic, TopicOptions, Transport};
use std::io::{BufRead, BufReader, Write};
use std::process::Stdio;
use std::time::Duration;

/// The `command` topic.
const COMMAND: Topic<Command> = Topic::new("command");

/// Environment variable that turns `doomed_child` on and names its prefix.
const CHILD_PREFIX: &str = "QUAD_ILC_TRANSPORT_DOOMED_PREFIX";

/// Run in a child process by the tests below: opens a topic, sends, reports
/// READY and waits to be killed.
#[test]
#[ignore = "helper, run in a child process by the stale-resource tests"]
fn doomed_child() {
    let Ok(prefix) = std::env::var(CHILD_PREFIX) else {
        return;
    };
    let transport = Transport::new("doomed", &prefix).unwrap();
    let publisher = open_publisher(&transport, COMMAND);
    let _subscriber = open_subscriber(&transport, COMMAND);
    publisher.send(&Command::default()).unwrap();
    println!("READY");
    std::io::stdout().flush().unwrap();
    // The parent kills us long before this ends.
    std::thread::sleep(Duration::from_secs(30));
}

/// Starts `doomed_child` with `prefix`, waits for it to be ready, SIGKILLs it.
fn run_and_kill_child(prefix: &str) {
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["--ignored", "--exact", "doomed_child", "--nocapture"])
        .args(["--test-threads", "1"])
        .env(CHILD_PREFIX, prefix)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    // Ends at READY (the harness may prefix the line), or at EOF if the child fails.
    let ready = BufReader::new(stdout)
        .lines()
        .map_while(Result::ok)
        .any(|line| line.trim_end().ends_with("READY"));
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(ready, "the child did not get ready");
}

fn service_exists(prefix: &str, name: &str, pattern: MessagingPattern) -> bool {
    let name = ServiceName::new(&format!("{prefix}/{name}")).unwrap();
    ipc::Service::does_exist(&name, Config::global_config(), pattern).unwrap()
}

fn topic_exists(prefix: &str) -> bool {
    service_exists(prefix, "command", MessagingPattern::PublishSubscribe)
        || service_exists(prefix, "command.event", MessagingPattern::Event)
}

#[test]
fn cleanup_stale_removes_what_a_killed_process_left() {
    let prefix = unique_prefix("stale_cleanup");
    run_and_kill_child(&prefix);
    // Any other node creation on this machine may clean it first; what counts
    // is that it is gone afterwards.
    let report = cleanup_stale(&prefix).unwrap();
    eprintln!("{report:?}");
    assert_eq!(report.failed, 0);
    assert_eq!(report.alive, 0);
    assert!(!topic_exists(&prefix));
    assert_eq!(cleanup_stale(&prefix).unwrap().removed, 0);
}

#[test]
fn a_new_transport_removes_what_a_killed_process_left() {
    let prefix = unique_prefix("stale_new");
    run_and_kill_child(&prefix);
    let transport = Transport::new("successor", &prefix).unwrap();
    assert!(!topic_exists(&prefix));
    // The topic can be created afresh, even with other settings.
    transport
        .publisher(COMMAND, TopicOptions::latest())
        .unwrap();
}
