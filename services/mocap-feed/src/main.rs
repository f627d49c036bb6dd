//! `mocap-feed`: the motion-capture process; see the library for what it does.

use quad_ilc_kit::{service_args, service_main};
use std::process::ExitCode;

/// The mocap feed's own arguments.
#[derive(Debug, clap::Args)]
struct Args {
    /// Where the samples come from: `sim` (the simulated vehicle) or `natnet`
    /// (OptiTrack Motive). Overrides `launch.mocap_source`.
    #[arg(long)]
    source: Option<String>,
}

fn main() -> ExitCode {
    let args = service_args!(Args);
    service_main("mocap-feed", &args.common, |kit| {
        mocap_feed::run(&kit, args.own.source.as_deref())
    })
}
