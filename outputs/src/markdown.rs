//! `report.md`: the run's numbers beside the paper's (Section VI).

use crate::{Collector, RunInfo};
use quad_ilc_core::config::ScheduleKind;
use quad_ilc_core::dynamics::PlantModel;
use quad_ilc_core::learning::{IterationRecord, StepSize};
use quad_ilc_core::maneuver::Maneuver;
use quad_ilc_core::msg::Correction;
use quad_ilc_recorder::max_norm;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The paper's numbers (Section V-A and VI).
mod paper {
    pub const PERIOD_AT_1: &str = "3.3 s";
    pub const PERIOD_AT_07: &str = "4.7 s";
    pub const FIXED_ITERATIONS: &str = "22";
    pub const FIXED_INITIAL_COEFF: &str = "> 100 cm";
    pub const FIXED_FINAL_COEFF: &str = "< 2 cm";
    pub const FIXED_INITIAL_PEAK: &str = "≈ 200 cm";
    pub const FIXED_FINAL_PEAK: &str = "≈ 5 cm";
    pub const RAMP_SCHEDULE: &str = "0.70 → 1.00 by 0.05 every 8 iterations";
    pub const RAMP_SETTLED: &str = "≈ 1 cm";
    pub const RAMP_AFTER_CHANGE: &str = "≈ 10 cm";
}

fn cm(m: f64) -> String {
    format!("{:.1} cm", 100.0 * m)
}

fn max_of(r: &IterationRecord) -> f64 {
    max_norm(&r.coefficient_norms_m)
}

fn range_cm(values: &[f64]) -> String {
    if values.is_empty() {
        return "–".into();
    }
    let lo = values.iter().cloned().fold(f64::INFINITY, f64::min);
    let hi = values.iter().cloned().fold(0.0, f64::max);
    if (hi - lo) * 100.0 < 0.05 {
        cm(hi)
    } else {
        format!("{:.1}–{:.1} cm", 100.0 * lo, 100.0 * hi)
    }
}

/// Consecutive records at one λ.
fn levels(records: &[IterationRecord]) -> Vec<&[IterationRecord]> {
    let mut out = Vec::new();
    let mut start = 0;
    for i in 1..=records.len() {
        if i == records.len() || (records[i].lambda - records[start].lambda).abs() > 1e-9 {
            if i > start {
                out.push(&records[start..i]);
            }
            start = i;
        }
    }
    out
}

/// The saturation cell of one iteration: `""` when nothing saturated, else the
/// samples per bound (thrust/tilt/ω_x/ω_y/ω_z), the error share, and whether it
/// dominated.
fn saturation(r: &IterationRecord) -> String {
    if r.saturated_samples.iter().all(|&n| n == 0) && !r.saturation_dominated {
        return String::new();
    }
    let [a, t, x, y, z] = r.saturated_samples;
    format!(
        "{a}/{t}/{x}/{y}/{z}, {:.0} %{}",
        100.0 * r.saturated_error_share,
        if r.saturation_dominated {
            " dominated"
        } else {
            ""
        }
    )
}

fn rel(path: &Path, out: &Path) -> String {
    path.strip_prefix(out).unwrap_or(path).display().to_string()
}

/// The text of `report.md`.
pub fn report(
    info: &RunInfo<'_>,
    c: &Collector,
    maneuver: &Maneuver,
    correction: &Correction,
    figures: &[PathBuf],
    out: &Path,
) -> String {
    let cfg = info.cfg;
    let records = &c.records;
    let t = maneuver.period();
    let mut s = String::new();
    let _ = writeln!(s, "# quad-ilc run report\n");
    let schedule = match cfg.experiment.schedule {
        ScheduleKind::Fixed => format!(
            "fixed speed λ = {:.2}, {} updates",
            cfg.experiment.lambda, cfg.experiment.iterations
        ),
        ScheduleKind::Ramp => format!(
            "ramp λ {:.2} → {:.2} by {:.2}, {} updates per speed",
            cfg.experiment.lambda_start,
            cfg.experiment.lambda_end,
            cfg.experiment.lambda_step,
            cfg.experiment.iterations_per_step
        ),
    };
    let plant = match cfg.plant.model {
        PlantModel::Full => "full",
        PlantModel::Nominal => "nominal",
    };
    let _ = writeln!(
        s,
        "- configuration: `{}` ({})\n- run: {}\n- schedule: {schedule}; N = {} harmonics; step size {}\n- plant: {plant} model, seed {}; control at {} Hz",
        info.config_path.display(),
        if info.finished { "schedule completed" } else { "**stopped before the schedule completed**" },
        info.mode,
        cfg.learning.harmonics,
        match cfg.learning.step_size {
            StepSize::Paper => "γ of eq. (30)".to_string(),
            StepSize::Constant(g) => format!("γ = {g}"),
        },
        cfg.plant.seed,
        cfg.experiment.control_rate_hz,
    );
    let summary = maneuver.summary();
    let f = maneuver.feasibility();
    let _ = writeln!(
        s,
        "- maneuver: {} — T = {t:.3} s at λ = 1, {:.2} m long, mean speed {:.2} m/s, top speed {:.2} m/s; needs thrust {:.2}–{:.2} m/s² and up to {:.0} °/s; identity `{}`",
        maneuver.params().describe(),
        summary.path_length_m,
        summary.mean_speed_mps,
        summary.max_speed_mps,
        f.min_thrust.value,
        f.max_thrust.value,
        f.max_rate.value,
        maneuver.identity()
    );
    if let Some(p) = info.start_file {
        let _ = writeln!(
            s,
            "- started from the corrections in `{}` (iteration 0 flies that correction)",
            p.display()
        );
    }
    let _ = writeln!(s);

    let _ = writeln!(s, "## This run beside the paper (Section VI)\n");
    if maneuver.as_figure_eight().is_none() {
        let _ = writeln!(
            s,
            "The paper's numbers are those of its figure-eight; this run flies a {}.\n",
            maneuver.kind().name()
        );
    }
    let _ = writeln!(s, "| quantity | this run | paper |\n|---|---|---|");
    let _ = writeln!(
        s,
        "| maneuver period T at λ = 1 | {t:.3} s | {} |",
        paper::PERIOD_AT_1
    );
    let lambda0 = cfg.experiment.schedule().levels[0].lambda;
    if (lambda0 - 1.0).abs() > 1e-9 {
        let paper_t = if (lambda0 - 0.7).abs() < 1e-9 {
            paper::PERIOD_AT_07
        } else {
            "–"
        };
        let _ = writeln!(
            s,
            "| period T/λ at λ = {lambda0:.2} | {:.3} s | {paper_t} (at λ = 0.7) |",
            t / lambda0
        );
    }
    let fixed_paper = cfg.experiment.schedule == ScheduleKind::Fixed
        && (cfg.experiment.lambda - 0.7).abs() < 1e-9;
    let p = |fixed: &'static str| if fixed_paper { fixed } else { "–" };
    let updates = records.len().saturating_sub(1);
    let _ = writeln!(
        s,
        "| iterations (updates of eq. 19) | {updates} | {} |",
        if cfg.experiment.schedule == ScheduleKind::Ramp {
            "8 per speed"
        } else {
            p(paper::FIXED_ITERATIONS)
        }
    );
    if let (Some(first), Some(last)) = (records.first(), records.last()) {
        let _ = writeln!(
            s,
            "| largest error coefficient, iteration {} | {} | {} |",
            first.index,
            cm(max_of(first)),
            p(paper::FIXED_INITIAL_COEFF)
        );
        let _ = writeln!(
            s,
            "| largest error coefficient, iteration {} | {} | {} |",
            last.index,
            cm(max_of(last)),
            p(paper::FIXED_FINAL_COEFF)
        );
        let _ = writeln!(
            s,
            "| peak tracking error, iteration {} | {} | {} |",
            first.index,
            cm(first.peak_error_m),
            p(paper::FIXED_INITIAL_PEAK)
        );
        let _ = writeln!(
            s,
            "| peak tracking error, iteration {} | {} | {} |",
            last.index,
            cm(last.peak_error_m),
            p(paper::FIXED_FINAL_PEAK)
        );
    }
    let lv = levels(records);
    if cfg.experiment.schedule == ScheduleKind::Ramp && !lv.is_empty() {
        let settled: Vec<f64> = lv.iter().filter_map(|l| l.last().map(max_of)).collect();
        let after: Vec<f64> = lv.iter().skip(1).map(|l| max_of(&l[0])).collect();
        let _ = writeln!(
            s,
            "| speeds | {:.2} → {:.2} in {} steps | {} |",
            lv[0][0].lambda,
            lv[lv.len() - 1][0].lambda,
            lv.len() - 1,
            paper::RAMP_SCHEDULE
        );
        let _ = writeln!(
            s,
            "| largest coefficient settled at each speed | {} | {} |",
            range_cm(&settled),
            paper::RAMP_SETTLED
        );
        let _ = writeln!(
            s,
            "| largest coefficient right after each change of λ | {} | {} |",
            range_cm(&after),
            paper::RAMP_AFTER_CHANGE
        );
    }
    if cfg.experiment.schedule == ScheduleKind::Fixed
        && (cfg.experiment.lambda - 1.0).abs() < 1e-9
        && info.start_file.is_none()
    {
        let _ = writeln!(
            s,
            "\nThe paper reports that learning at λ = 1 from no correction diverged (Section VI-A); \
             it learnt λ = 1 only through the ramp of Fig. 5."
        );
    }
    let _ = writeln!(s);

    if lv.len() > 1 {
        let _ = writeln!(s, "### Per speed\n");
        let _ = writeln!(
            s,
            "| λ | T/λ (s) | iterations | largest coefficient, first → last | peak error, last |\n|---|---|---|---|---|"
        );
        for l in &lv {
            let (a, b) = (&l[0], &l[l.len() - 1]);
            let _ = writeln!(
                s,
                "| {:.2} | {:.3} | {}–{} | {} → {} | {} |",
                a.lambda,
                a.period_s,
                a.index,
                b.index,
                cm(max_of(a)),
                cm(max_of(b)),
                cm(b.peak_error_m)
            );
        }
        let _ = writeln!(s);
    }

    if let Some(model) = records.iter().rev().find_map(|r| r.model) {
        let _ = writeln!(s, "## The identified closed loop\n");
        let _ = writeln!(
            s,
            "`learning.model = \"identified\"`: the fit of G(ω) = e^{{−jωd}}/(1 − τ²ω² + 2jζτω) per axis after the last iteration, ±2σ (the nominal model (18) has no delay).\n"
        );
        let _ = writeln!(
            s,
            "| axis | τ (s) | ζ | delay d (ms) | estimates used |\n|---|---|---|---|---|"
        );
        for (name, f) in ["x", "y", "z"].iter().zip(model) {
            let _ = writeln!(
                s,
                "| {name} | {:.3} ± {:.3} | {:.3} ± {:.3} | {:.1} ± {:.1} | {} |",
                f.tau_s,
                f.ci[0],
                f.zeta,
                f.ci[1],
                1e3 * f.delay_s,
                1e3 * f.ci[2],
                f.points
            );
        }
        let _ = writeln!(s);
    }

    let _ = writeln!(s, "## Flight\n");
    let _ = writeln!(
        s,
        "Outcome: **{}**.\n",
        info.mission
            .outcome_text()
            .unwrap_or_else(|| "not landed (the run stopped in the air)".into())
    );
    let _ = writeln!(
        s,
        "| phase | from, s | to, s | duration, s |\n|---|---|---|---|"
    );
    for p in info.mission.spans() {
        let _ = writeln!(
            s,
            "| {} | {:.2} | {:.2} | {:.2} |",
            p.name,
            p.start_s,
            p.end_s,
            p.end_s - p.start_s
        );
    }
    let _ = writeln!(s);

    let _ = writeln!(s, "## Figures\n");
    for f in figures
        .iter()
        .filter(|f| f.extension().is_some_and(|e| e == "png"))
    {
        let name = f
            .file_stem()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let _ = writeln!(s, "![{name}]({})\n", rel(f, out));
    }
    let _ = writeln!(
        s,
        "Each figure is also an SVG beside the PNG. Fig. 3: nominal p* black dotted, set point p̂ after convergence blue dashed, \
         vehicle (observer position) in the first iteration thick red and after convergence thin blue.\n"
    );

    let _ = writeln!(s, "## Iterations\n");
    let _ = writeln!(
        s,
        "| iteration | λ | T/λ (s) | γ | largest ‖E(kΩ0)‖ (cm) | peak error (cm) | RMS error (cm) | rolled back | clipped | saturation |\n|---|---|---|---|---|---|---|---|---|---|"
    );
    let (mut rolled_back, mut clipped) = (0, 0);
    for r in records {
        rolled_back += usize::from(r.rolled_back);
        clipped += usize::from(r.clipped);
        let _ = writeln!(
            s,
            "| {} | {:.2} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {} | {} | {} |",
            r.index,
            r.lambda,
            r.period_s,
            r.step_size,
            100.0 * max_of(r),
            100.0 * r.peak_error_m,
            100.0 * r.rms_error_m,
            if r.rolled_back { "yes" } else { "" },
            if r.clipped { "yes" } else { "" },
            saturation(r)
        );
    }
    let _ = writeln!(
        s,
        "\nRolled back (by the divergence guard, or by the identified learner's trust region: a step that made the error worse, flown again shorter): {rolled_back} iterations; updates clipped to the bounds: {clipped}. \
         Saturation: samples with thrust / tilt / ω_x / ω_y / ω_z at their bound (3)–(4) and the share of the squared error \
         accumulated while saturated; *dominated* when that share is above `learning.saturation_dominated_share`."
    );
    let _ = writeln!(s);

    let _ = writeln!(s, "## Files\n");
    let _ = writeln!(s, "- `summary.json`: the iterations above, exactly");
    match &info.recording {
        Some(rec) => {
            let _ = writeln!(
                s,
                "- `recording.mcap`: every sample, {} messages, {} known lost (open in Foxglove; see docs/viewing.md)\n- `csv/`: the same streams as CSV, one file each (PlotJuggler)",
                rec.total(),
                rec.total_lost()
            );
        }
        None => {
            let _ = writeln!(s, "- no recording was made");
        }
    }
    let _ = writeln!(
        s,
        "- `corrections.toml`: the correction of iteration {} at λ = {:.2} (start a run from it with `--corrections`)",
        correction.iteration, correction.lambda
    );
    s
}
