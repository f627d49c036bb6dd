//! `betaflight-bridge`: the vehicle process for Betaflight flight
//! controllers (and Betaflight SITL); see `betaflight::bridge`.

use quad_ilc_kit::{service_args, service_main};
use std::process::ExitCode;

/// No arguments beyond the common ones.
#[derive(Debug, clap::Args)]
struct Args {}

fn main() -> ExitCode {
    let args = service_args!(Args);
    service_main("betaflight-bridge", &args.common, |kit| {
        betaflight::bridge::run(&kit)
    })
}
