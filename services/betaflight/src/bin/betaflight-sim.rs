//! `betaflight-sim`: the motor-level vehicle for Betaflight SITL; see
//! `betaflight::sim` for what it does.

use quad_ilc_kit::{service_args, service_main};
use std::process::ExitCode;

/// No arguments beyond the common ones.
#[derive(Debug, clap::Args)]
struct Args {}

fn main() -> ExitCode {
    let args = service_args!(Args);
    service_main("betaflight-sim", &args.common, |kit| {
        betaflight::sim::run(&kit)
    })
}
