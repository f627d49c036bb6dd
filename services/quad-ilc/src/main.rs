//! `quad-ilc`: the user-facing command line of the project.

mod cmd_bench;
mod cmd_launch;
mod cmd_maneuver;
mod cmd_simulate;
mod plot;
mod report;
mod supervisor;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Frequency-domain iterative learning for periodic quadrocopter maneuvers.
#[derive(Debug, Parser)]
#[command(name = "quad-ilc", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Design the minimum-time figure-eight of Section V-A and print its figures.
    Maneuver(cmd_maneuver::Args),
    /// Run the learning experiment in one process (the deterministic reference).
    Simulate(cmd_simulate::Args),
    /// Run the experiment through the five processes of the pipeline (iceoryx2).
    Launch(cmd_launch::Args),
    /// Measure the latency of the real five-process pipeline in real time.
    Bench(cmd_bench::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Maneuver(args) => cmd_maneuver::run(args),
        Command::Simulate(args) => cmd_simulate::run(args),
        Command::Launch(args) => cmd_launch::run(args),
        Command::Bench(args) => cmd_bench::run(args),
    }
}
