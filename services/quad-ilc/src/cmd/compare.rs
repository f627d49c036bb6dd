//! `quad-ilc compare`: several runs of one maneuver side by side (the work is
//! `quad_ilc_outputs::compare`'s). Runs of different maneuvers, or a folder
//! without summary.json, give one line `error: …` and exit code 2.

use quad_ilc_outputs::compare::{self, compare};
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `quad-ilc compare`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Run folders (each with the summary.json of `simulate` or `launch`).
    #[arg(required = true, num_args = 2.., value_name = "RUN")]
    pub runs: Vec<PathBuf>,
    /// Output folder, created if missing: compare.md, compare.svg, compare.png.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs the subcommand.
pub fn run(args: Args) -> ExitCode {
    match compare(&args.runs, &args.out) {
        Ok((runs, _)) => {
            for r in compare::unknown(&runs) {
                quad_ilc_outputs::say!(
                    "warning: the maneuver of {} is unknown (summary.json without `maneuver`, no config.toml)",
                    r.dir.display()
                );
            }
            quad_ilc_outputs::say!(
                "outputs in {}: {}, {s}.svg, {s}.png",
                args.out.display(),
                compare::TABLE_FILE,
                s = compare::FIGURE_STEM
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            quad_ilc_outputs::say!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
