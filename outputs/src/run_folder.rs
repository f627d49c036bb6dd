//! The output folder of one run: never shared with an earlier run, and
//! written so that a full disk or a kill never leaves a half-written file.
//!
//! [`prepare`] refuses a folder that already holds a run's outputs unless the
//! user asked to replace them (`--force`), and then removes those first, so a
//! folder never mixes two runs. [`write_atomic`] writes a file next to its
//! final name and renames it into place: a reader sees the old file or the
//! new one, never a truncated one.

use anyhow::Context;
use std::io::Write;
use std::path::Path;

/// What a run writes into its folder (`simulate` and `launch`); `--force`
/// removes exactly these.
/// (`config.toml` is the launcher's `RESOLVED_FILE`; the launcher depends on
/// this crate, not the other way round.)
pub const RUN_ENTRIES: [&str; 8] = [
    crate::SUMMARY_FILE,
    "report.md",
    quad_ilc_core::corrections::FILE,
    quad_ilc_recorder::MCAP_FILE,
    "config.toml",
    "figures",
    "logs",
    quad_ilc_recorder::CSV_DIR,
];

/// Makes `out` ready for a new run: created if missing; if it already holds
/// outputs of a run ([`RUN_ENTRIES`]), an error naming them, or with `force`
/// they are removed first. The error is the one line for the user (exit 2).
pub fn prepare(out: &Path, force: bool) -> Result<(), String> {
    let shown = out.display();
    if out.exists() && !out.is_dir() {
        return Err(format!("--out {shown} is a file, not a folder"));
    }
    let present: Vec<&str> = RUN_ENTRIES
        .iter()
        .copied()
        .filter(|e| out.join(e).symlink_metadata().is_ok())
        .collect();
    if !present.is_empty() && !force {
        return Err(format!(
            "--out {shown} already holds a run ({}): choose a new folder, or pass --force to replace it",
            present.join(", ")
        ));
    }
    for entry in present {
        let path = out.join(entry);
        let removed = if path.is_dir() && !path.is_symlink() {
            std::fs::remove_dir_all(&path)
        } else {
            std::fs::remove_file(&path)
        };
        removed.map_err(|e| format!("--force: cannot remove {}: {e}", path.display()))?;
    }
    std::fs::create_dir_all(out).map_err(|e| format!("cannot create {shown}: {e}"))
}

/// Writes `bytes` to `path` atomically: into `path.tmp` in the same folder,
/// flushed to disk, then renamed over `path`. On failure (no space left, …)
/// the temporary file is removed, `path` keeps what it held, and the error
/// names the file and the cause.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let mut tmp_name = path.file_name().unwrap_or_default().to_os_string();
    tmp_name.push(".tmp");
    let tmp = path.with_file_name(tmp_name);
    let written = (|| {
        let mut file = std::fs::File::create(&tmp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e).with_context(|| format!("cannot write {}", path.display()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir =
            std::env::temp_dir().join(format!("quad-ilc-run-folder-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn a_folder_holding_a_run_is_refused_unless_forced() {
        let dir = scratch("refuse");
        prepare(&dir, false).unwrap();
        std::fs::write(dir.join("notes.txt"), "mine").unwrap();
        prepare(&dir, false).unwrap();
        std::fs::write(dir.join("summary.json"), "{}").unwrap();
        std::fs::create_dir_all(dir.join("logs")).unwrap();
        std::fs::write(dir.join("logs/controller.log"), "old").unwrap();
        let e = prepare(&dir, false).unwrap_err();
        assert!(
            e.contains("summary.json, logs") && e.contains("--force"),
            "{e}"
        );
        assert!(!e.contains('\n'));
        prepare(&dir, true).unwrap();
        assert!(!dir.join("summary.json").exists() && !dir.join("logs").exists());
        assert_eq!(
            std::fs::read_to_string(dir.join("notes.txt")).unwrap(),
            "mine"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_file_is_not_a_run_folder() {
        let dir = scratch("file");
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("f");
        std::fs::write(&file, "x").unwrap();
        let e = prepare(&file, true).unwrap_err();
        assert!(e.ends_with("is a file, not a folder"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn an_atomic_write_replaces_the_file_and_leaves_no_temporary() {
        let dir = scratch("atomic");
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("summary.json");
        write_atomic(&path, b"one").unwrap();
        write_atomic(&path, b"two").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
        let e = write_atomic(&dir.join("missing/x.json"), b"x").unwrap_err();
        assert!(format!("{e:#}").contains("cannot write"), "{e:#}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
