//! Helpers of the process-level tests, in one place: locate the release
//! binaries, give each run its own iceoryx2 prefix and output folder, start
//! every process in its own process group and kill that whole group when the
//! test ends (or times out), bound every wait, read a child's output line by
//! line, and check that a run left no process and no iceoryx2 file behind.
#![allow(missing_docs)]

mod files;
mod guard;
mod lines;
mod machine;
mod procs;

pub use files::{
    bin, bin_dir, ctl, iceoryx_files, launch_cmd, run_ok, run_with_config, simulate_cmd, unique,
    unique_with_config, write_config,
};
pub use guard::Guard;
pub use lines::Lines;
pub use machine::{lockstep, real_time};
pub use nix::sys::signal::Signal;
pub use procs::{
    alive, children_of_run, group_members, pid_named, pids_with, poll_until, signal,
    wait_no_processes,
};

use std::time::Duration;

/// Every channel of a recording.mcap with the name of its schema: the
/// Foxglove poses (what viewers plot) and the project's own samples.
pub const RECORDING_CHANNELS: [(&str, &str); 13] = [
    ("/vehicle/pose", "foxglove.PoseInFrame"),
    ("/mocap/pose", "foxglove.PoseInFrame"),
    ("/estimate/pose", "foxglove.PoseInFrame"),
    ("/setpoint/pose", "foxglove.PoseInFrame"),
    ("/nominal/pose", "foxglove.PoseInFrame"),
    ("/maneuver/nominal_path", "foxglove.PosesInFrame"),
    ("/vehicle/state", "quad_ilc.VehicleState"),
    ("/mocap", "quad_ilc.MocapSample"),
    ("/estimate", "quad_ilc.StateEstimate"),
    ("/command", "quad_ilc.Command"),
    ("/setpoint", "quad_ilc.SetpointSample"),
    ("/learner/status", "quad_ilc.LearnerStatus"),
    ("/correction", "quad_ilc.Correction"),
];

/// The five services of the simulated pipeline, consumers first (the order in
/// which the launcher starts them).
pub const SERVICES: [&str; 5] = [
    "learner",
    "controller",
    "observer",
    "mocap-feed",
    "plant-sim",
];

/// Asserts that no process mentions `prefix` (after at most 5 s) and that
/// iceoryx2 keeps no file of it.
pub fn assert_clean(prefix: &str) {
    let left = wait_no_processes(prefix, Duration::from_secs(5));
    assert!(
        left.is_empty(),
        "processes of {prefix} left behind: {left:?}"
    );
    let files = iceoryx_files(prefix);
    assert!(
        files.is_empty(),
        "iceoryx2 resources of {prefix} left behind: {files:?}"
    );
}

/// A UDP port nobody uses right now on 127.0.0.1.
pub fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .expect("a free UDP port")
}
