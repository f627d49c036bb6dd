//! `quad-ilc simulate`: the whole learning experiment in one process.

use anyhow::Context;
use quad_ilc::config::Config;
use quad_ilc::experiment::{run_in_process, NoMonitor};
use quad_ilc::learning::IterationRecord;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Arguments of `quad-ilc simulate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Experiment configuration (TOML, e.g. launch/fixed.toml).
    #[arg(long)]
    pub config: PathBuf,
    /// Output folder; created if missing.
    #[arg(long)]
    pub out: PathBuf,
}

/// The contents of `summary.json`.
#[derive(Debug, Serialize)]
pub struct Summary<'a> {
    /// Measured iterations.
    pub iterations: &'a [IterationRecord],
}

/// Reads and validates a configuration file; errors are one line.
pub fn load_config(path: &Path) -> anyhow::Result<Config> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read config {}", path.display()))?;
    Ok(Config::from_toml(&text, &path.display().to_string())?)
}

/// Writes `summary.json` into `out`.
pub fn write_summary(out: &Path, records: &[IterationRecord]) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let path = out.join("summary.json");
    let text = serde_json::to_string_pretty(&Summary {
        iterations: records,
    })?;
    std::fs::write(&path, text + "\n")
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// Runs the subcommand.
pub fn run(args: Args) -> ExitCode {
    let cfg = match load_config(&args.config) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e:#}");
            return ExitCode::from(2);
        }
    };
    match run_in_process(&cfg, None, &mut NoMonitor) {
        Ok(out) => {
            if let Err(e) = write_summary(&args.out, &out.records) {
                eprintln!("error: {e:#}");
                return ExitCode::FAILURE;
            }
            if !out.finished {
                eprintln!("warning: the schedule did not complete within the time limit ({:.1} s simulated)", out.sim_time_s);
            }
            for r in &out.records {
                let max = r.coefficient_norms_m.iter().cloned().fold(0.0, f64::max);
                println!(
                    "iteration {:3}  λ {:.2}  T {:.3} s  γ {:.3}  max|E| {:8.4} m  peak {:8.4} m  rms {:8.4} m",
                    r.index, r.lambda, r.period_s, r.step_size, max, r.peak_error_m, r.rms_error_m
                );
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
