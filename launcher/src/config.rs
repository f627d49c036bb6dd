//! The run's configuration: read from the user's file, resolved (command-line
//! overrides applied) and written once per run to `OUT/config.toml`, the one
//! file every child process reads.

use anyhow::Context;
use quad_ilc_core::config::{ClockMode, Config};
use quad_ilc_core::maneuver::Maneuver;
use quad_ilc_core::msg::Correction;
use std::path::{Path, PathBuf};

/// File name of the resolved configuration in a run's folder.
pub const RESOLVED_FILE: &str = "config.toml";

/// Reads and validates a configuration file; errors are one line.
pub fn load(path: &Path) -> anyhow::Result<Config> {
    let text = quad_ilc_kit::read_text_file(path)
        .with_context(|| format!("cannot read config {}", path.display()))?;
    Ok(quad_ilc_kit::config_from_text(&text, path)?)
}

/// Writes `cfg` to `path` as TOML (after a `# header` line) and checks that
/// the file reads back to the same configuration; returns `path` made absolute.
pub fn write_resolved(cfg: &Config, path: &Path, header: &str) -> anyhow::Result<PathBuf> {
    cfg.validate().context("the resolved configuration")?;
    let text = toml::to_string(cfg).context("serialising the configuration")?;
    let back = quad_ilc_kit::config_from_text(&text, path)
        .context("the resolved configuration does not read back")?;
    anyhow::ensure!(
        back == *cfg,
        "the resolved configuration does not read back to itself"
    );
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    std::fs::write(path, format!("# {header}\n{text}"))
        .with_context(|| format!("cannot write {}", path.display()))?;
    std::fs::canonicalize(path).with_context(|| format!("cannot resolve {}", path.display()))
}

/// Loads a corrections file and checks it against `cfg`; returns the
/// correction as saved and as it starts the run (moved to the first λ).
/// Errors are one line.
pub fn load_start(path: &Path, cfg: &Config) -> anyhow::Result<(Correction, Correction)> {
    let maneuver = Maneuver::design(&cfg.maneuver).context("maneuver")?;
    Ok(quad_ilc_kit::corrections::load_start(path, cfg, &maneuver)?)
}

/// The identification state (fit and estimates) of the run that saved the
/// corrections file `path` (identified learner), if it carries one.
pub fn load_identification(
    path: &Path,
) -> anyhow::Result<Option<quad_ilc_core::identification::IdentificationState>> {
    Ok(quad_ilc_kit::corrections::load_identification(path)?)
}

/// Parses a `--clock` value: `lockstep` or `real-time` (`realtime`).
pub fn parse_clock(text: &str) -> anyhow::Result<ClockMode> {
    match text {
        "lockstep" => Ok(ClockMode::Lockstep),
        "real-time" | "realtime" => Ok(ClockMode::RealTime),
        other => anyhow::bail!("--clock must be lockstep or real-time (got {other})"),
    }
}

/// The `--clock` spelling of `clock`.
pub fn clock_name(clock: ClockMode) -> &'static str {
    match clock {
        ClockMode::Lockstep => "lockstep",
        ClockMode::RealTime => "real-time",
    }
}

/// An iceoryx2 prefix no other run on this machine uses.
pub fn unique_prefix() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("quad-ilc-{}-{:08x}", std::process::id(), nanos)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_resolved_file_reads_back_to_the_same_config() {
        let dir = std::env::temp_dir().join(format!("quad-ilc-config-{}", std::process::id()));
        let mut cfg = Config::default();
        cfg.launch.clock = ClockMode::RealTime;
        cfg.experiment.control_rate_hz = 1000.0;
        let path = write_resolved(&cfg, &dir.join(RESOLVED_FILE), "test").unwrap();
        assert!(path.is_absolute());
        assert_eq!(load(&path).unwrap(), cfg);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn clocks_parse_and_print_alike() {
        for clock in [ClockMode::Lockstep, ClockMode::RealTime] {
            assert_eq!(parse_clock(clock_name(clock)).unwrap(), clock);
        }
        assert!(parse_clock("fast")
            .unwrap_err()
            .to_string()
            .contains("fast"));
    }
}
