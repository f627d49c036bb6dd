//! `quad-ilc`: the user-facing command line of the project. The subcommands
//! live in `cmd/`; the work is done by the libraries.

mod cmd;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// `--version`: the crate's version and the git commit it was built from
/// (`unknown` without git; see build.rs).
const VERSION: &str = concat!(
    env!("CARGO_PKG_VERSION"),
    " (commit ",
    env!("QUAD_ILC_GIT_COMMIT"),
    ")"
);

/// Frequency-domain iterative learning for periodic quadrocopter maneuvers.
#[derive(Debug, Parser)]
#[command(name = "quad-ilc", version = VERSION, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Design a periodic maneuver (the figure-eight of Section V-A by default, or a
    /// circle, Lissajous curve, waypoint spline or CSV path) and print its figures.
    #[command(
        after_help = "Example:\n  quad-ilc maneuver --length 4 --radius 0.75 --json\n  quad-ilc maneuver --kind circle --radius 1.0 --json\n  quad-ilc maneuver --config launch/maneuvers/slalom.toml"
    )]
    Maneuver(Box<cmd::maneuver::Args>),
    /// Run the learning experiment in one process (the deterministic reference).
    #[command(
        after_help = "Example:\n  quad-ilc simulate --config launch/fixed.toml --out out/fixed"
    )]
    Simulate(cmd::simulate::Args),
    /// Run the experiment through the five processes of the pipeline (iceoryx2).
    #[command(after_help = "Example:\n  quad-ilc launch --config launch/ramp.toml --out out/ramp")]
    Launch(cmd::launch::Args),
    /// Measure the latency of the real five-process pipeline in real time.
    #[command(after_help = "Example:\n  quad-ilc bench --duration 10 --rate 200 --out out/bench")]
    Bench(cmd::bench::Args),
    /// Compare runs of one maneuver: norms, peak and RMS error per iteration.
    #[command(
        after_help = "Example:\n  quad-ilc compare out/fixed out/ramp out/direct --out out/compare"
    )]
    Compare(cmd::compare::Args),
    /// Send an operator request (start, abort, land) to a running launch.
    #[command(after_help = "Example:\n  quad-ilc ctl abort --prefix quad-ilc-1234-5678abcd")]
    Ctl(cmd::ctl::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Maneuver(args) => cmd::maneuver::run(*args),
        Command::Simulate(args) => cmd::simulate::run(args),
        Command::Launch(args) => cmd::launch::run(args),
        Command::Bench(args) => cmd::bench::run(args),
        Command::Compare(args) => cmd::compare::run(args),
        Command::Ctl(args) => cmd::ctl::run(args),
    }
}
