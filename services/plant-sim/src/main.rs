//! `plant-sim`: the simulated vehicle process; see the library for what it does.

use plant_sim::Options;
use quad_ilc_kit::{service_args, service_main};
use std::process::ExitCode;

/// The simulated vehicle's own arguments.
#[derive(Debug, clap::Args)]
struct Args {
    /// Commands older than this make the vehicle fly its failsafe (real time), s.
    #[arg(long, default_value_t = Options::default().command_timeout_s, value_parser = quad_ilc_kit::parse_seconds)]
    command_timeout_s: f64,
}

fn main() -> ExitCode {
    let args = service_args!(Args);
    let opts = Options {
        command_timeout_s: args.own.command_timeout_s,
    };
    service_main("plant-sim", &args.common, |kit| plant_sim::run(&kit, &opts))
}
