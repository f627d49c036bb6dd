//! One module per subcommand; each parses its arguments and calls the
//! libraries (`quad_ilc_launcher`, `quad_ilc_outputs`, `quad_ilc_bench`).
//! No subcommand uses another.

pub mod bench;
pub mod compare;
pub mod ctl;
pub mod launch;
pub mod maneuver;
pub mod simulate;

use std::path::PathBuf;
use std::process::ExitCode;

/// What `simulate` and `launch` share: the experiment, the output folder, the
/// correction to start from and what to record.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Experiment configuration (TOML, e.g. launch/fixed.toml).
    #[arg(long)]
    pub config: PathBuf,
    /// Output folder, created if missing: summary.json, report.md,
    /// corrections.toml, recording.mcap, figures/ (`launch` adds config.toml,
    /// the resolved configuration every process reads, and logs/).
    #[arg(long)]
    pub out: PathBuf,
    /// Start from the learnt correction in this file (a run's corrections.toml)
    /// instead of from no correction.
    #[arg(long, value_name = "FILE")]
    pub corrections: Option<PathBuf>,
    /// Run without the recording: only summary.json is written.
    #[arg(long)]
    pub no_record: bool,
    /// Write csv/ (one CSV per stream) beside recording.mcap.
    #[arg(long, conflicts_with = "no_record")]
    pub csv: bool,
    /// Replace the outputs of an earlier run in `--out` (without it, a folder
    /// holding a run is refused: two runs never mix).
    #[arg(long)]
    pub force: bool,
}

impl RunArgs {
    /// Makes `--out` ready for this run (see
    /// `quad_ilc_outputs::run_folder::prepare`); the error exits 2.
    pub fn prepare_out(&self) -> Result<(), ExitCode> {
        quad_ilc_outputs::run_folder::prepare(&self.out, self.force)
            .map_err(|e| fail(anyhow::anyhow!(e), 2))
    }
}

/// Prints `error: …` (one line) and returns exit code `code`.
pub fn fail(e: anyhow::Error, code: u8) -> ExitCode {
    quad_ilc_outputs::say!("error: {e:#}");
    ExitCode::from(code)
}
