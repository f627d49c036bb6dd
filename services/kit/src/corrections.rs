//! Reading and writing the corrections file (format: [`quad_ilc_core::corrections`]).

use quad_ilc_core::config::Config;
use quad_ilc_core::corrections::{CorrectionsError, CorrectionsFile};
use quad_ilc_core::identification::IdentificationState;
use quad_ilc_core::maneuver::Maneuver;
use quad_ilc_core::msg::Correction;
use quad_ilc_core::validate::ConfigError;
use std::path::Path;

pub use quad_ilc_core::corrections::FILE;

fn io_error(path: &Path, e: std::io::Error) -> CorrectionsError {
    CorrectionsError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Reads and parses a corrections file.
pub fn load(path: &Path) -> Result<CorrectionsFile, CorrectionsError> {
    let text = crate::read_text_file(path).map_err(|e| io_error(path, e))?;
    CorrectionsFile::parse(&text, &path.display().to_string())
}

/// The start of a run of `cfg` from `--corrections FILE` when it is given:
/// the second part of [`load_start`].
pub fn start_from(
    path: Option<&Path>,
    cfg: &Config,
    maneuver: &Maneuver,
) -> Result<Option<Correction>, ConfigError> {
    path.map(|p| load_start(p, cfg, maneuver).map(|(_, start)| start))
        .transpose()
}

/// The identification state of the run that saved `path` (identified
/// learner: its fit and estimates), if the file carries one. Errors are
/// configuration errors (exit 2).
pub fn load_identification(path: &Path) -> Result<Option<IdentificationState>, ConfigError> {
    load(path)
        .map(|f| f.identification())
        .map_err(CorrectionsError::into_config_error)
}

/// Loads `path` and prepares it as the start of a run of `cfg` (the services'
/// `--corrections FILE`): the correction as learnt, and moved to the
/// schedule's first λ by (29). Errors are configuration errors (exit 2).
pub fn load_start(
    path: &Path,
    cfg: &Config,
    maneuver: &Maneuver,
) -> Result<(Correction, Correction), ConfigError> {
    load(path)
        .and_then(|f| {
            let start = f.start_for(cfg, maneuver, &path.display().to_string())?;
            Ok((f.correction(), start))
        })
        .map_err(CorrectionsError::into_config_error)
}
