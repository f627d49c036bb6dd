//! `betaflight-bridge`: the vehicle process for Betaflight flight
//! controllers (and Betaflight SITL); see `betaflight::bridge`.

use quad_ilc_kit::{service_args, service_main};
use std::process::ExitCode;

/// The bridge's own arguments.
#[derive(Debug, clap::Args)]
struct Args {
    /// Fly a bench pattern instead of the controller's commands (SITL, or
    /// a real vehicle with its propellers off): arms by itself.
    #[arg(long, value_enum)]
    test_pattern: Option<betaflight::bridge::Pattern>,
}

fn main() -> ExitCode {
    let args = service_args!(Args);
    service_main("betaflight-bridge", &args.common, |kit| {
        betaflight::bridge::run(&kit, args.own.test_pattern)
    })
}
