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
    /// Real time: wake this long before each tick and spin to it, µs (a
    /// busy wait of lead ÷ period of a core; 0: `scheduling.pacer_lead_us`
    /// of the config). For machines whose timer wake-ups come late.
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u64).range(0..=1_000_000))]
    pacer_lead_us: u64,
}

fn main() -> ExitCode {
    let args = service_args!(Args);
    let opts = Options {
        command_timeout_s: args.own.command_timeout_s,
        pacer_lead_us: args.own.pacer_lead_us,
    };
    service_main("plant-sim", &args.common, |kit| plant_sim::run(&kit, &opts))
}
