//! `quad-ilc ctl`: an operator request to a running mission.

use clap::{Args as ClapArgs, ValueEnum};
use quad_ilc_core::mission::OperatorCommand;
use std::process::ExitCode;
use std::time::Duration;

/// What to ask the mission for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Request {
    /// Start the mission (a run with `mission.require_operator_start`).
    Start,
    /// Abort: a feasible stop, hover, land.
    Abort,
    /// Leave the maneuver (exit) and land.
    Land,
}

/// Arguments of `quad-ilc ctl`.
#[derive(Debug, ClapArgs)]
pub struct Args {
    /// The request.
    request: Request,
    /// iceoryx2 prefix of the run (the launcher prints it).
    #[arg(long, value_parser = quad_ilc_kit::parse_prefix)]
    prefix: String,
    /// Longest wait for the run's controller to listen and the mission to take the request, s.
    #[arg(long, default_value_t = 5.0)]
    wait: f64,
}

/// Sends the request and waits for the mission to acknowledge it; exit code 1
/// if no controller of that run listens or the mission does not take it.
pub fn run(args: Args) -> ExitCode {
    let command = match args.request {
        Request::Start => OperatorCommand::Start,
        Request::Abort => OperatorCommand::Abort,
        Request::Land => OperatorCommand::Land,
    };
    let wait = Duration::from_secs_f64(args.wait.clamp(0.0, 3600.0));
    match quad_ilc_launcher::operator::send_once(&args.prefix, command, wait) {
        Ok(phase) => {
            quad_ilc_outputs::say!("{command:?} acknowledged by {}: phase {phase}", args.prefix);
            ExitCode::SUCCESS
        }
        Err(e) => {
            quad_ilc_outputs::say!("error: {e:#}");
            ExitCode::from(1)
        }
    }
}
