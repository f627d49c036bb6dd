//! `quad-ilc launch`: the five processes of the pipeline, started from one
//! config (see `quad_ilc_launcher::run` for the sequence).
//!
//! The resolved configuration (this file with `--clock` applied) is written
//! to `OUT/config.toml` and every process reads that file. The outputs are
//! those of `simulate`, plus `config.toml` and `logs/`.

use super::fail;
use quad_ilc_launcher::config::{self, parse_clock, unique_prefix};
use quad_ilc_launcher::{launch, Launch, Outcome};
use std::process::ExitCode;

/// Arguments of `quad-ilc launch`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub run: super::RunArgs,
    /// iceoryx2 prefix of this run (default: `launch.prefix`, else unique
    /// per run); refused while live processes use it.
    #[arg(long, value_parser = quad_ilc_kit::parse_prefix)]
    pub prefix: Option<String>,
    /// Override `launch.clock` (lockstep or real-time).
    #[arg(long)]
    pub clock: Option<String>,
    /// Serve a live Foxglove WebSocket view of the run (`launch.live`): on
    /// ADDR, or on 127.0.0.1:8765 (this machine only) without one. Open it in
    /// Foxglove with "Open connection", ws://ADDR.
    #[arg(long, value_name = "ADDR", num_args = 0..=1,
          default_missing_value = quad_ilc_recorder::live::DEFAULT_ADDR)]
    pub live: Option<String>,
}

/// Runs the subcommand.
pub fn run(args: Args) -> ExitCode {
    let mut cfg = match config::load(&args.run.config) {
        Ok(c) => c,
        Err(e) => return fail(e, 2),
    };
    if let Some(clock) = args.clock.as_deref() {
        match parse_clock(clock) {
            Ok(c) => cfg.launch.clock = c,
            Err(e) => return fail(e, 2),
        }
    }
    if let Some(addr) = &args.live {
        cfg.launch.live = addr.clone();
        if let Err(e) = cfg.validate() {
            return fail(e.into(), 2);
        }
    }
    if !cfg.launch.live.is_empty() && args.run.no_record {
        return fail(
            anyhow::anyhow!(
                "launch.live is served by the recorder: drop --no-record to watch the run live"
            ),
            2,
        );
    }
    // Refused here, in one line, before anything is started.
    let start = match &args.run.corrections {
        None => None,
        Some(p) => match config::load_start(p, &cfg) {
            Ok((_, prepared)) => Some((p.clone(), prepared)),
            Err(e) => return fail(e, 2),
        },
    };
    let prefix = args
        .prefix
        .clone()
        .or_else(|| (!cfg.launch.prefix.is_empty()).then(|| cfg.launch.prefix.clone()))
        .unwrap_or_else(unique_prefix);
    // A prefix held by live processes belongs to another run: joining it
    // would break both (dead ones are cleaned up by the launch).
    match quad_ilc_kit::live_processes(&prefix) {
        Ok(live) if live.is_empty() => {}
        Ok(live) => {
            return fail(
                anyhow::anyhow!(
                    "prefix {prefix} is in use by running processes: {}; stop that run or choose another --prefix",
                    live.join(", ")
                ),
                2,
            )
        }
        Err(e) => return fail(e, 1),
    }
    if let Err(code) = args.run.prepare_out() {
        return code;
    }
    let run = Launch {
        cfg,
        config_path: args.run.config,
        out: args.run.out,
        prefix,
        start,
        record: !args.run.no_record,
        csv: args.run.csv,
    };
    match launch(&run) {
        Ok(Outcome::Finished) => ExitCode::SUCCESS,
        Ok(Outcome::Interrupted) => {
            quad_ilc_outputs::say!("interrupted: all processes stopped");
            ExitCode::from(quad_ilc_kit::signal_exit_code())
        }
        Err(e) => fail(e, 1),
    }
}
