//! `quad-ilc bench`: latency benchmark of the real pipeline (issue 7; in progress).

use std::process::ExitCode;

/// Arguments of `quad-ilc bench`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs the subcommand.
pub fn run(_args: Args) -> ExitCode {
    eprintln!("error: quad-ilc bench is not available yet");
    ExitCode::from(2)
}
