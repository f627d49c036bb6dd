//! `quad-ilc compare`: several runs of one maneuver side by side.
//!
//! Reads each run folder's `summary.json` (the maneuver from its `maneuver`
//! object, else from the run's `config.toml`), refuses runs of different
//! maneuvers, and writes into the output folder
//!
//! ```text
//! DIR/compare.md          one row per run: iterations, final λ, largest norm, peak, RMS
//! DIR/compare.svg|png     largest ‖E(kΩ0)‖, peak and RMS error per iteration, every run
//! ```
//!
//! drawn with the chart kit ([`crate::chart`]).

use crate::chart::{Chart, DrawResult, LineChart, Scale, Series};
use crate::{ManeuverIdentity, SUMMARY_FILE};
use anyhow::Context;
use plotters::coord::Shift;
use plotters::prelude::*;
use quad_ilc_core::learning::IterationRecord;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// File stem of the figure in the output folder (`.svg`, `.png`).
pub const FIGURE_STEM: &str = "compare";
/// File name of the table in the output folder.
pub const TABLE_FILE: &str = "compare.md";
/// Pixel size of the figure: three panels stacked.
pub const SIZE: (u32, u32) = (1200, 1500);

/// Why a comparison failed; [`Error::exit_code`] is the command's exit code.
#[derive(Debug)]
pub enum Error {
    /// A run folder could not be read (exit code 2).
    Input(anyhow::Error),
    /// The runs flew different maneuvers (exit code 2).
    DifferentManeuvers(String),
    /// The outputs could not be written (exit code 1).
    Output(anyhow::Error),
}

impl Error {
    /// 2 for bad input (unreadable runs, different maneuvers), 1 for a failed write.
    pub fn exit_code(&self) -> u8 {
        match self {
            Error::Input(_) | Error::DifferentManeuvers(_) => 2,
            Error::Output(_) => 1,
        }
    }
}

impl std::fmt::Display for Error {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Error::Input(e) | Error::Output(e) => write!(f, "{e:#}"),
            Error::DifferentManeuvers(s) => f.write_str(s),
        }
    }
}

impl std::error::Error for Error {}

/// `summary.json` as read back (the `maneuver` object is optional: older
/// summaries lack it).
#[derive(Debug, serde::Deserialize)]
struct StoredSummary {
    iterations: Vec<IterationRecord>,
    #[serde(default)]
    maneuver: Option<ManeuverIdentity>,
}

/// One run, as read from its folder.
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    /// The folder as given.
    pub dir: PathBuf,
    /// Its name in the legend and the table (the folder's name, or the whole
    /// path where two names are the same).
    pub label: String,
    /// Its maneuver, if summary.json or config.toml tells.
    pub maneuver: Option<ManeuverIdentity>,
    /// Measured iterations.
    pub iterations: Vec<IterationRecord>,
}

impl Run {
    /// Reads `dir/summary.json` (and `dir/config.toml` if the summary does
    /// not name the maneuver).
    pub fn read(dir: &Path) -> anyhow::Result<Self> {
        let path = dir.join(SUMMARY_FILE);
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let summary: StoredSummary = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a run summary", path.display()))?;
        let maneuver = match summary.maneuver {
            Some(m) => Some(m),
            None => {
                let cfg_path = dir.join("config.toml");
                match std::fs::read_to_string(&cfg_path) {
                    Ok(t) => {
                        let cfg = quad_ilc_kit::config_from_text(&t, &cfg_path)?;
                        Some(ManeuverIdentity::of(&cfg.maneuver))
                    }
                    Err(_) => None,
                }
            }
        };
        Ok(Self {
            dir: dir.to_path_buf(),
            label: label_of(dir),
            maneuver,
            iterations: summary.iterations,
        })
    }

    /// The last measured iteration.
    pub fn last(&self) -> Option<&IterationRecord> {
        self.iterations.last()
    }
}

fn label_of(dir: &Path) -> String {
    dir.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| dir.display().to_string())
}

/// The largest coefficient norm max_k ‖E(kΩ0)‖ of an iteration, m.
pub fn largest_norm(r: &IterationRecord) -> f64 {
    r.coefficient_norms_m.iter().copied().fold(0.0, f64::max)
}

/// Reads every run; errors if one cannot be read or two flew different
/// maneuvers. Runs whose maneuver is unknown are kept (see [`unknown`]).
pub fn read_runs(dirs: &[PathBuf]) -> Result<Vec<Run>, Error> {
    let mut runs = Vec::with_capacity(dirs.len());
    for d in dirs {
        runs.push(Run::read(d).map_err(Error::Input)?);
    }
    // Unique labels: the path where two folder names are the same.
    let labels: Vec<String> = runs.iter().map(|r| r.label.clone()).collect();
    for r in &mut runs {
        if labels.iter().filter(|l| **l == r.label).count() > 1 {
            r.label = r.dir.display().to_string();
        }
    }
    check_same_maneuver(&runs)?;
    Ok(runs)
}

/// Errors on the first run whose maneuver differs from the first known one.
pub fn check_same_maneuver(runs: &[Run]) -> Result<(), Error> {
    let mut known = runs
        .iter()
        .filter_map(|r| r.maneuver.as_ref().map(|m| (r, m)));
    let Some((first, m0)) = known.next() else {
        return Ok(());
    };
    for (r, m) in known {
        if !m.same_as(m0) {
            return Err(Error::DifferentManeuvers(format!(
                "{} and {} are runs of different maneuvers ({m0} against {m}): compare runs of one maneuver",
                first.dir.display(),
                r.dir.display()
            )));
        }
    }
    Ok(())
}

/// The runs whose maneuver neither summary.json nor config.toml tells.
pub fn unknown(runs: &[Run]) -> Vec<&Run> {
    runs.iter().filter(|r| r.maneuver.is_none()).collect()
}

/// The three panels, one figure.
struct Panels(Vec<LineChart>);

impl Chart for Panels {
    fn draw<DB>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB: DrawingBackend,
        DB::ErrorType: 'static,
    {
        let areas = root.split_evenly((self.0.len().max(1), 1));
        for (chart, area) in self.0.iter().zip(areas.iter()) {
            chart.draw(area)?;
        }
        Ok(())
    }
}

/// The figure: largest norm, peak and RMS error (cm, log) per iteration, one
/// line per run (the same colour in every panel).
fn figure(runs: &[Run]) -> Panels {
    let panel = |title: &str, y: &str, f: fn(&IterationRecord) -> f64| {
        let mut c = LineChart::new(title)
            .labels("iteration", y)
            .scales(Scale::Linear, Scale::Log);
        for r in runs {
            let points = r
                .iterations
                .iter()
                .map(|it| (it.index as f64, 100.0 * f(it)))
                .collect();
            c = c.series(Series::new(r.label.clone(), points));
        }
        c
    };
    Panels(vec![
        panel(
            "Largest coefficient norm max_k ‖E(kΩ0)‖",
            "cm",
            largest_norm,
        ),
        panel("Peak position error", "cm", |r| r.peak_error_m),
        panel("RMS position error", "cm", |r| r.rms_error_m),
    ])
}

fn cm(v: f64) -> String {
    format!("{:.3}", 100.0 * v)
}

/// The markdown of `compare.md`.
pub fn table(runs: &[Run], figure_stem: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Comparison of {} runs\n", runs.len());
    match runs.iter().find_map(|r| r.maneuver.clone()) {
        Some(m) => {
            let _ = writeln!(s, "Maneuver: {m}.\n");
        }
        None => {
            let _ = writeln!(s, "Maneuver: unknown.\n");
        }
    }
    for r in unknown(runs) {
        let _ = writeln!(
            s,
            "The maneuver of `{}` is unknown (no `maneuver` in summary.json, no config.toml).\n",
            r.label
        );
    }
    let _ = writeln!(
        s,
        "Values of the last measured iteration, cm.\n\n\
         | run | folder | iterations | final λ | largest ‖E(kΩ0)‖ | peak error | RMS error |\n\
         |---|---|---:|---:|---:|---:|---:|"
    );
    for r in runs {
        let (lambda, norm, peak, rms) = match r.last() {
            Some(l) => (
                format!("{:.2}", l.lambda),
                cm(largest_norm(l)),
                cm(l.peak_error_m),
                cm(l.rms_error_m),
            ),
            None => ("–".into(), "–".into(), "–".into(), "–".into()),
        };
        let _ = writeln!(
            s,
            "| {} | `{}` | {} | {lambda} | {norm} | {peak} | {rms} |",
            r.label,
            r.dir.display(),
            r.iterations.len()
        );
    }
    let _ = writeln!(
        s,
        "\nPer iteration (largest coefficient norm, peak and RMS error, log scale):\n\n\
         ![comparison]({figure_stem}.svg)"
    );
    s
}

/// Reads the runs in `dirs`, checks they flew one maneuver, and writes
/// `compare.md`, `compare.svg` and `compare.png` into `out`; returns the runs
/// and the files written.
pub fn compare(dirs: &[PathBuf], out: &Path) -> Result<(Vec<Run>, Vec<PathBuf>), Error> {
    let runs = read_runs(dirs)?;
    let written = (|| -> anyhow::Result<Vec<PathBuf>> {
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        let [svg, png] = crate::chart::save(&figure(&runs), &out.join(FIGURE_STEM), SIZE)
            .context("drawing the comparison")?;
        let path = out.join(TABLE_FILE);
        std::fs::write(&path, table(&runs, FIGURE_STEM))
            .with_context(|| format!("cannot write {}", path.display()))?;
        Ok(vec![path, svg, png])
    })()
    .map_err(Error::Output)?;
    Ok((runs, written))
}

#[cfg(test)]
mod tests {
    use super::*;
    use quad_ilc_core::maneuver::FigureEightParams;

    fn record(index: u64, scale: f64) -> IterationRecord {
        IterationRecord {
            index,
            lambda: 0.7,
            period_s: 6.0,
            step_size: 0.5,
            coefficient_norms_m: vec![0.01 * scale, 0.2 * scale, 0.05 * scale],
            peak_error_m: 0.3 * scale,
            rms_error_m: 0.1 * scale,
            rolled_back: false,
            clipped: false,
            saturation_dominated: false,
            saturated_samples: [0; 5],
            saturated_error_share: 0.0,
            model: None,
        }
    }

    fn write_run(dir: &Path, params: Option<FigureEightParams>, scale: f64) {
        std::fs::create_dir_all(dir).unwrap();
        let its: Vec<_> = (0..3).map(|i| record(i, scale / (i + 1) as f64)).collect();
        let mut v = serde_json::json!({ "iterations": its });
        if let Some(p) = params {
            v["maneuver"] = serde_json::to_value(ManeuverIdentity::of(&p.into())).unwrap();
        }
        std::fs::write(dir.join(SUMMARY_FILE), v.to_string()).unwrap();
    }

    fn tmp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("quad-ilc-compare-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn the_maneuver_identity_is_flat_and_reads_back() {
        let id = ManeuverIdentity::of(&FigureEightParams::default().into());
        let v = serde_json::to_value(&id).unwrap();
        assert_eq!(v["length_m"], 4.0);
        assert!(v["period_s"].as_f64().unwrap() > 1.0, "{v}");
        let back: ManeuverIdentity = serde_json::from_value(v).unwrap();
        assert_eq!(back, id);
        assert!(back.same_as(&id));
    }

    #[test]
    fn compares_runs_of_one_maneuver_and_refuses_others() {
        let d = tmp("one");
        let p = FigureEightParams::default();
        write_run(&d.join("a"), Some(p), 1.0);
        write_run(&d.join("b"), Some(p), 2.0);
        // No maneuver in summary.json: the run's config.toml tells.
        write_run(&d.join("c"), None, 0.5);
        std::fs::write(d.join("c/config.toml"), "# resolved\n[experiment]\n").unwrap();
        write_run(&d.join("d"), None, 0.5);
        let dirs: Vec<PathBuf> = ["a", "b", "c", "d"].iter().map(|n| d.join(n)).collect();
        let (runs, written) = compare(&dirs, &d.join("out")).unwrap();
        assert_eq!(runs[2].maneuver, Some(ManeuverIdentity::of(&p.into())));
        assert_eq!(runs[3].maneuver, None);
        assert_eq!(written.len(), 3);
        let md = std::fs::read_to_string(d.join("out").join(TABLE_FILE)).unwrap();
        // Last iteration of b: scale 2/3 → largest 0.2·2/3 m = 13.333 cm.
        assert!(md.contains("| b | `"), "{md}");
        assert!(
            md.contains("| 3 | 0.70 | 13.333 | 20.000 | 6.667 |"),
            "{md}"
        );
        assert!(md.contains("`d` is unknown"), "{md}");
        assert!(std::fs::read_to_string(d.join("out/compare.svg"))
            .unwrap()
            .contains("RMS position error"));
        assert_eq!(
            &std::fs::read(d.join("out/compare.png")).unwrap()[1..4],
            b"PNG"
        );

        let other = FigureEightParams { length_m: 5.0, ..p };
        write_run(&d.join("e"), Some(other), 1.0);
        let err = compare(&[d.join("a"), d.join("e")], &d.join("out2")).unwrap_err();
        assert_eq!(err.exit_code(), 2);
        let msg = err.to_string();
        assert!(
            msg.contains("different maneuvers") && msg.contains("length_m = 5.0"),
            "{msg}"
        );
        assert!(!msg.contains('\n'), "{msg}");
        assert!(!d.join("out2").exists());

        let err = compare(&[d.join("a"), d.join("missing")], &d.join("out3")).unwrap_err();
        assert_eq!(err.exit_code(), 2);
        assert!(err.to_string().contains("summary.json"), "{err}");
        std::fs::remove_dir_all(d).unwrap();
    }

    #[test]
    fn equal_folder_names_are_told_apart_by_their_path() {
        let d = tmp("labels");
        write_run(&d.join("x/run"), None, 1.0);
        write_run(&d.join("y/run"), None, 1.0);
        let runs = read_runs(&[d.join("x/run"), d.join("y/run")]).unwrap();
        assert_ne!(runs[0].label, runs[1].label);
        assert!(runs[0].label.ends_with("x/run"), "{}", runs[0].label);
        std::fs::remove_dir_all(d).unwrap();
    }
}
