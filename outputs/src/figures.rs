//! The paper's figures, regenerated from a run, as SVG and PNG.
//!
//! - `fig3_horizontal_plane`: Fig. 3 — nominal p* (black dotted), the set point
//!   p̂ after convergence (blue dashed), the vehicle path of the first iteration
//!   (thick red) and after convergence (thin blue), horizontal plane; for a
//!   path that moves in z, `side_view` draws the same in the vertical plane
//!   of z and the horizontal axis along which the path extends most.
//! - `fig4_coefficient_norms` (fixed speed) or `fig5_coefficient_norms` (ramp):
//!   Fig. 4/5 — ‖E(kΩ0)‖ per harmonic k against the iteration, log scale, one
//!   line per k, the changes of λ marked.
//! - `tracking_error`: ‖p − p*‖ over one period, first iteration against last.
//!
//! Drawn with the chart kit ([`crate::chart`]: its font, palette, axes and
//! legend). "Vehicle path" is the observer's position, the
//! measurement the learner works on (as in the paper).

use crate::chart::{self, builder, legend, log_range, mesh, text, tick_label, Chart, DrawResult};
use crate::chart::{LineChart, Series, BLUE, GREY, LEGEND, RED};
use crate::{Collector, FlightSample, MeasuredPeriod, RunInfo};
use plotters::coord::Shift;
use plotters::prelude::*;
use quad_ilc_core::config::ScheduleKind;
use quad_ilc_core::maneuver::Maneuver;
use quad_ilc_recorder::tracking_error;
use std::path::{Path, PathBuf};

/// Pixel size of every figure (the SVG has the same size in user units).
pub const SIZE: (u32, u32) = (1200, 760);

/// One line of the tracking-error figure: legend, colour, width (px), points.
type ErrorLine = (String, RGBColor, u32, Vec<(f64, f64)>);

/// The data of one figure.
enum Figure<'a> {
    Plane {
        title: String,
        /// Axis labels (horizontal, vertical).
        labels: (&'static str, &'static str),
        nominal: Vec<(f64, f64)>,
        setpoint: Option<(String, Vec<(f64, f64)>)>,
        first: Option<(String, Vec<(f64, f64)>)>,
        last: Option<(String, Vec<(f64, f64)>)>,
    },
    Norms {
        title: String,
        /// (iteration, λ, norms per k, cm).
        rows: Vec<(f64, f64, &'a [f64])>,
    },
    Error {
        title: String,
        series: Vec<ErrorLine>,
    },
}

impl Chart for Figure<'_> {
    fn draw<DB>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB: DrawingBackend,
        DB::ErrorType: 'static,
    {
        match self {
            Figure::Plane {
                title,
                labels,
                nominal,
                setpoint,
                first,
                last,
            } => draw_plane(root, title, *labels, nominal, setpoint, first, last),
            Figure::Norms { title, rows } => draw_norms(root, title, rows),
            Figure::Error { title, series } => draw_error(root, title, series),
        }
    }
}

fn bounds<'a>(sets: impl Iterator<Item = &'a [(f64, f64)]>) -> (f64, f64, f64, f64) {
    let mut b = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for s in sets {
        for &(x, y) in s {
            if x.is_finite() && y.is_finite() {
                b = (b.0.min(x), b.1.max(x), b.2.min(y), b.3.max(y));
            }
        }
    }
    if !b.0.is_finite() {
        return (-1.0, 1.0, -1.0, 1.0);
    }
    b
}

fn draw_plane<DB>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    labels: (&str, &str),
    nominal: &[(f64, f64)],
    setpoint: &Option<(String, Vec<(f64, f64)>)>,
    first: &Option<(String, Vec<(f64, f64)>)>,
    last: &Option<(String, Vec<(f64, f64)>)>,
) -> DrawResult
where
    DB: DrawingBackend,
    DB::ErrorType: 'static,
{
    let sets = [
        Some(nominal),
        setpoint.as_ref().map(|s| s.1.as_slice()),
        first.as_ref().map(|s| s.1.as_slice()),
        last.as_ref().map(|s| s.1.as_slice()),
    ];
    let (x0, x1, y0, y1) = bounds(sets.into_iter().flatten());
    // Equal scales on both axes; room at the top for the legend.
    let (w, h) = root.dim_in_pixel();
    let (plot_w, plot_h) = (w as f64 - 130.0, h as f64 - 160.0);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let mut half_x = (x1 - x0) / 2.0 * 1.06 + 0.1;
    let mut half_y = (y1 - y0) / 2.0 * 1.06 + 0.1;
    half_y += 0.45 * half_y.max(0.5);
    if half_x / half_y < plot_w / plot_h {
        half_x = half_y * plot_w / plot_h;
    } else {
        half_y = half_x * plot_h / plot_w;
    }
    let mut chart = builder(root, title)
        .build_cartesian_2d(cx - half_x..cx + half_x, cy - half_y..cy + half_y)?;
    mesh(&mut chart, labels.0, labels.1).draw()?;
    chart
        .draw_series(DottedLineSeries::new(nominal.iter().copied(), 0, 9, |c| {
            Circle::new(c, 2, BLACK.filled())
        }))?
        .label("nominal p*")
        .legend(|(x, y)| {
            EmptyElement::at((x, y))
                + Circle::new((0, 0), 2, BLACK.filled())
                + Circle::new((9, 0), 2, BLACK.filled())
                + Circle::new((18, 0), 2, BLACK.filled())
        });
    if let Some((label, points)) = setpoint {
        chart
            .draw_series(DashedLineSeries::new(
                points.iter().copied(),
                12,
                8,
                BLUE.stroke_width(2),
            ))?
            .label(label.as_str())
            .legend(|(x, y)| {
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (8, 0)], BLUE.stroke_width(2))
                    + PathElement::new(vec![(13, 0), (20, 0)], BLUE.stroke_width(2))
            });
    }
    if let Some((label, points)) = first {
        chart
            .draw_series(LineSeries::new(points.iter().copied(), RED.stroke_width(4)))?
            .label(label.as_str())
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED.stroke_width(4)));
    }
    if let Some((label, points)) = last {
        chart
            .draw_series(LineSeries::new(
                points.iter().copied(),
                BLUE.stroke_width(1),
            ))?
            .label(label.as_str())
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(1)));
    }
    legend(&mut chart, SeriesLabelPosition::UpperMiddle)
}

fn draw_norms<DB>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    rows: &[(f64, f64, &[f64])],
) -> DrawResult
where
    DB: DrawingBackend,
    DB::ErrorType: 'static,
{
    let harmonics = rows.iter().map(|r| r.2.len()).max().unwrap_or(0);
    let (lo, hi) = log_range(rows.iter().flat_map(|r| r.2.iter().copied()), 1e-3);
    let x_max = rows.last().map_or(1.0, |r| r.0.max(1.0));
    // Room on the right for the legend.
    let mut chart =
        builder(root, title).build_cartesian_2d(-0.5..x_max * 1.2 + 2.0, (lo..hi).log_scale())?;
    mesh(&mut chart, "iteration", "‖E(kΩ₀)‖ (cm)")
        .y_label_formatter(&|v| tick_label(*v))
        .x_label_formatter(&|v| format!("{v:.0}"))
        .draw()?;
    // Changes of λ: a dashed vertical line where the first iteration at the new speed is.
    for pair in rows.windows(2) {
        if (pair[1].1 - pair[0].1).abs() > 1e-9 {
            let x = pair[1].0 - 0.5;
            chart.draw_series(DashedLineSeries::new(
                [(x, lo), (x, hi)],
                8,
                6,
                GREY.stroke_width(1),
            ))?;
            chart.draw_series(std::iter::once(Text::new(
                format!("λ = {:.2}", pair[1].1),
                (x + 0.15, hi / 1.6),
                text(LEGEND - 1),
            )))?;
        }
    }
    if let Some(first) = rows.first() {
        chart.draw_series(std::iter::once(Text::new(
            format!("λ = {:.2}", first.1),
            (-0.35, hi / 1.6),
            text(LEGEND - 1),
        )))?;
    }
    let floor = lo * 1.0001;
    for k in 0..harmonics {
        let color = chart::color(k);
        let points: Vec<(f64, f64)> = rows
            .iter()
            .filter_map(|r| r.2.get(k).map(|v| (r.0, v.max(floor))))
            .collect();
        chart
            .draw_series(LineSeries::new(
                points.iter().copied(),
                color.stroke_width(2),
            ))?
            .label(format!("k = {k}"))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(3))
            });
        chart.draw_series(points.iter().map(|&p| Circle::new(p, 3, color.filled())))?;
    }
    legend(&mut chart, SeriesLabelPosition::UpperRight)
}

fn draw_error<DB>(root: &DrawingArea<DB, Shift>, title: &str, series: &[ErrorLine]) -> DrawResult
where
    DB: DrawingBackend,
    DB::ErrorType: 'static,
{
    let (lo, hi) = log_range(series.iter().flat_map(|s| s.3.iter().map(|p| p.1)), 1e-2);
    let x_max = series
        .iter()
        .flat_map(|s| s.3.iter().map(|p| p.0))
        .fold(0.1f64, f64::max);
    let mut chart = builder(root, title).build_cartesian_2d(0.0..x_max, (lo..hi).log_scale())?;
    mesh(&mut chart, "time in period (s)", "‖p − p*‖ (cm)")
        .y_label_formatter(&|v| tick_label(*v))
        .draw()?;
    let floor = lo * 1.0001;
    for (label, color, width, points) in series {
        let (color, width) = (*color, *width);
        chart
            .draw_series(LineSeries::new(
                points.iter().map(|&(x, y)| (x, y.max(floor))),
                color.stroke_width(width),
            ))?
            .label(label.as_str())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(width))
            });
    }
    legend(&mut chart, SeriesLabelPosition::UpperRight)
}

fn save(fig: &Figure<'_>, dir: &Path, stem: &str) -> anyhow::Result<[PathBuf; 2]> {
    chart::save(fig, &dir.join(stem), SIZE)
}

fn project(points: impl Iterator<Item = [f64; 3]>, axes: (usize, usize)) -> Vec<(f64, f64)> {
    points.map(|p| (p[axes.0], p[axes.1])).collect()
}

/// Axis labels of the plane spanned by world axes `axes`.
fn plane_labels(axes: (usize, usize)) -> (&'static str, &'static str) {
    const NAMES: [&str; 3] = ["p₁ = x (m)", "p₂ = y (m)", "p₃ = z (m)"];
    (NAMES[axes.0], NAMES[axes.1])
}

fn describe(p: &MeasuredPeriod) -> String {
    format!("iteration {} (λ = {:.2})", p.iteration, p.lambda)
}

/// Stem of the coefficient-norm figure: Fig. 4 at one speed, Fig. 5 over a ramp.
pub fn norms_stem(info: &RunInfo<'_>) -> &'static str {
    match info.cfg.experiment.schedule {
        ScheduleKind::Fixed => "fig4_coefficient_norms",
        ScheduleKind::Ramp => "fig5_coefficient_norms",
    }
}

/// Draws every figure into `dir` (created if missing); returns the files.
pub fn write_all(
    dir: &Path,
    info: &RunInfo<'_>,
    c: &Collector,
    maneuver: &Maneuver,
) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir)?;
    let mut files = Vec::new();

    let period = maneuver.period();
    let path: Vec<[f64; 3]> = (0..=600)
        .map(|i| {
            let p = maneuver.sample(period * i as f64 / 600.0).position;
            [p.x, p.y, p.z]
        })
        .collect();
    let extent = |axis: usize| {
        let (lo, hi) = path
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p[axis]), hi.max(p[axis]))
            });
        hi - lo
    };
    let last_distinct = c
        .last
        .as_ref()
        .filter(|l| c.first.as_ref().is_none_or(|f| f.iteration != l.iteration));
    let lambda_text = match (&c.first, &c.last) {
        (Some(f), Some(l)) if (f.lambda - l.lambda).abs() > 1e-9 => {
            format!(
                "λ {:.2} → {:.2}, T = {:.2} s at the end",
                f.lambda, l.lambda, l.period_s
            )
        }
        (_, Some(l)) => format!("λ = {:.2}, T = {:.2} s", l.lambda, l.period_s),
        _ => "no iteration measured".to_string(),
    };
    let plane = |title: String, axes: (usize, usize)| Figure::Plane {
        title,
        labels: plane_labels(axes),
        nominal: project(path.iter().copied(), axes),
        setpoint: last_distinct.map(|l| {
            (
                format!("set point, {}", describe(l)),
                project(l.samples.iter().map(|s| s.setpoint_position), axes),
            )
        }),
        first: c.first.as_ref().map(|f| {
            (
                format!("vehicle, {}", describe(f)),
                project(f.samples.iter().map(|s| s.measured_position), axes),
            )
        }),
        last: last_distinct.map(|l| {
            (
                format!("vehicle, {}", describe(l)),
                project(l.samples.iter().map(|s| s.measured_position), axes),
            )
        }),
    };
    files.extend(save(
        &plane(format!("Fig. 3 — horizontal plane ({lambda_text})"), (0, 1)),
        dir,
        "fig3_horizontal_plane",
    )?);
    // A path that moves in z (by more than 1 cm) also gets a side view.
    if extent(2) > 0.01 {
        let along = if extent(0) >= extent(1) { 0 } else { 1 };
        let name = ["x", "y"][along];
        files.extend(save(
            &plane(
                format!("Side view, {name}–z plane ({lambda_text})"),
                (along, 2),
            ),
            dir,
            "side_view",
        )?);
    }

    let cm: Vec<Vec<f64>> = c
        .records
        .iter()
        .map(|r| r.coefficient_norms_m.iter().map(|v| v * 100.0).collect())
        .collect();
    let rows: Vec<(f64, f64, &[f64])> = c
        .records
        .iter()
        .zip(&cm)
        .map(|(r, n)| (r.index as f64, r.lambda, n.as_slice()))
        .collect();
    let which = match info.cfg.experiment.schedule {
        ScheduleKind::Fixed => "Fig. 4",
        ScheduleKind::Ramp => "Fig. 5",
    };
    let norms = Figure::Norms {
        title: format!("{which} — error coefficient norms per harmonic k"),
        rows,
    };
    files.extend(save(&norms, dir, norms_stem(info))?);

    let error_series = |p: &MeasuredPeriod, color: RGBColor, width: u32| {
        let points: Vec<(f64, f64)> = p
            .samples
            .iter()
            .filter(|s| s.measured_valid == 1)
            .map(|s| {
                let e = tracking_error(s);
                (
                    s.time_in_period_s,
                    100.0 * (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt(),
                )
            })
            .collect();
        (
            format!("{}: peak {:.1} cm", describe(p), 100.0 * p.peak_error_m),
            color,
            width,
            points,
        )
    };
    let mut series = Vec::new();
    if let Some(f) = &c.first {
        series.push(error_series(f, RED, 3));
    }
    if let Some(l) = last_distinct {
        series.push(error_series(l, BLUE, 2));
    }
    let error = Figure::Error {
        title: "Tracking error over one period, first iteration against last".into(),
        series,
    };
    files.extend(save(&error, dir, "tracking_error")?);
    files.extend(flight(info, c).write(&dir.join("flight_phases"), (1000, 560))?);
    Ok(files)
}

/// The whole flight: heights of set point and vehicle over the run time, with
/// a marker at each change of phase.
fn flight(info: &RunInfo<'_>, c: &Collector) -> LineChart {
    let height = |pick: fn(&FlightSample) -> f64| -> Vec<(f64, f64)> {
        c.flight.iter().map(|f| (f.0, pick(f))).collect()
    };
    let top = c
        .flight
        .iter()
        .map(|f| f.1[2].max(f.2[2]))
        .filter(|z| z.is_finite())
        .fold(0.5, f64::max);
    let mut chart = LineChart::new(format!(
        "Flight phases — {}",
        info.mission
            .outcome_text()
            .unwrap_or_else(|| "not landed".into())
    ))
    .labels("run time, s", "height z, m")
    .series(Series::new("set point", height(|f| f.1[2])).color(BLUE))
    .series(
        Series::new("vehicle (estimate)", height(|f| f.2[2]))
            .color(RED)
            .width(1),
    );
    for (i, span) in info.mission.spans().iter().enumerate().skip(1) {
        chart = chart.series(
            Series::new(
                format!("{} from {:.1} s", span.name, span.start_s),
                vec![(span.start_s, 0.0), (span.start_s, 1.1 * top)],
            )
            .color(crate::chart::color(i + 2))
            .dashed(true)
            .width(1),
        );
    }
    chart
}
