//! Line charts written as SVG and PNG with `plotters`, for any report of the
//! command line (latency distributions, learning curves, trajectories).
//!
//! No system font is needed at build or run time: text is drawn with
//! `ab_glyph` from the DejaVu Sans file committed under `assets/fonts/`,
//! compiled into the binary and registered on first use.
//!
//! ```ignore
//! use crate::plot::{LineChart, Series};
//! LineChart::new("Tracking error")
//!     .x_label("iteration")
//!     .y_label("max |E| (m)")
//!     .log_y(true)
//!     .series(Series::new("λ = 0.7", points))
//!     .write(&out.join("error"))?; // error.svg and error.png
//! ```

use anyhow::{anyhow, Context};
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::prelude::*;
use plotters::style::FontStyle;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// DejaVu Sans (see `assets/fonts/LICENSE-DejaVu.txt`).
static FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");

/// Family name every text style of this module uses.
const FAMILY: &str = "sans-serif";

/// Distinct, colour-blind friendly line colours (Tableau 10), used in order.
pub const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// Axis scale.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Scale {
    /// Linear.
    #[default]
    Linear,
    /// Logarithmic (decades); points with a coordinate ≤ 0 are left out.
    Log,
}

/// One named line of a chart.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend entry.
    pub name: String,
    /// `(x, y)` points, drawn in order.
    pub points: Vec<(f64, f64)>,
    /// Line colour; `None`: the next colour of [`PALETTE`].
    pub color: Option<RGBColor>,
    /// Dashed instead of solid.
    pub dashed: bool,
    /// Line width, px.
    pub width: u32,
}

impl Series {
    /// A solid line in the next palette colour.
    pub fn new(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            points,
            color: None,
            dashed: false,
            width: 2,
        }
    }

    /// The same series in `color`.
    pub fn color(self, color: RGBColor) -> Self {
        Self {
            color: Some(color),
            ..self
        }
    }

    /// The same series, dashed.
    pub fn dashed(self, dashed: bool) -> Self {
        Self { dashed, ..self }
    }

    /// The same series with lines `width` px wide.
    pub fn width(self, width: u32) -> Self {
        Self { width, ..self }
    }
}

/// A line chart: title, axis labels and scales, named series, legend.
#[derive(Debug, Clone, PartialEq)]
pub struct LineChart {
    /// Title above the plot area (empty: none).
    pub title: String,
    /// Label of the x axis.
    pub x_label: String,
    /// Label of the y axis.
    pub y_label: String,
    /// Scale of the x axis.
    pub x_scale: Scale,
    /// Scale of the y axis.
    pub y_scale: Scale,
    /// Fixed x range; `None`: fitted to the data.
    pub x_range: Option<(f64, f64)>,
    /// Fixed y range; `None`: fitted to the data.
    pub y_range: Option<(f64, f64)>,
    /// Picture size, px.
    pub size: (u32, u32),
    /// The lines, drawn in order (legend in the same order).
    pub series: Vec<Series>,
}

impl LineChart {
    /// An empty 1000 × 640 chart with linear axes.
    pub fn new(title: impl Into<String>) -> Self {
        Self {
            title: title.into(),
            x_label: String::new(),
            y_label: String::new(),
            x_scale: Scale::Linear,
            y_scale: Scale::Linear,
            x_range: None,
            y_range: None,
            size: (1000, 640),
            series: Vec::new(),
        }
    }

    /// Sets the x-axis label.
    pub fn x_label(self, label: impl Into<String>) -> Self {
        Self {
            x_label: label.into(),
            ..self
        }
    }

    /// Sets the y-axis label.
    pub fn y_label(self, label: impl Into<String>) -> Self {
        Self {
            y_label: label.into(),
            ..self
        }
    }

    /// Logarithmic (`true`) or linear x axis.
    pub fn log_x(self, log: bool) -> Self {
        Self {
            x_scale: if log { Scale::Log } else { Scale::Linear },
            ..self
        }
    }

    /// Logarithmic (`true`) or linear y axis.
    pub fn log_y(self, log: bool) -> Self {
        Self {
            y_scale: if log { Scale::Log } else { Scale::Linear },
            ..self
        }
    }

    /// Fixes the x range.
    #[allow(
        dead_code,
        reason = "reusable API; no chart of this binary fixes its range yet"
    )]
    pub fn x_range(self, lo: f64, hi: f64) -> Self {
        Self {
            x_range: Some((lo, hi)),
            ..self
        }
    }

    /// Fixes the y range.
    #[allow(
        dead_code,
        reason = "reusable API; no chart of this binary fixes its range yet"
    )]
    pub fn y_range(self, lo: f64, hi: f64) -> Self {
        Self {
            y_range: Some((lo, hi)),
            ..self
        }
    }

    /// Sets the picture size, px.
    pub fn size(self, width: u32, height: u32) -> Self {
        Self {
            size: (width, height),
            ..self
        }
    }

    /// Adds a series.
    pub fn series(mut self, series: Series) -> Self {
        self.series.push(series);
        self
    }

    /// Writes an SVG file.
    pub fn write_svg(&self, path: &Path) -> anyhow::Result<()> {
        register_fonts()?;
        let root = SVGBackend::new(path, self.size).into_drawing_area();
        self.draw(&root)
            .with_context(|| format!("cannot draw {}", path.display()))?;
        root.present()
            .map_err(|e| anyhow!("cannot write {}: {e}", path.display()))
    }

    /// Writes a PNG file.
    pub fn write_png(&self, path: &Path) -> anyhow::Result<()> {
        register_fonts()?;
        let root = BitMapBackend::new(path, self.size).into_drawing_area();
        self.draw(&root)
            .with_context(|| format!("cannot draw {}", path.display()))?;
        root.present()
            .map_err(|e| anyhow!("cannot write {}: {e}", path.display()))
    }

    /// Writes `stem.svg` and `stem.png`; returns both paths.
    pub fn write(&self, stem: &Path) -> anyhow::Result<(PathBuf, PathBuf)> {
        let svg = stem.with_extension("svg");
        let png = stem.with_extension("png");
        self.write_svg(&svg)?;
        self.write_png(&png)?;
        Ok((svg, png))
    }

    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, plotters::coord::Shift>,
    ) -> anyhow::Result<()> {
        root.fill(&WHITE).map_err(plot_error)?;
        let x = axis_range(
            self.x_range,
            self.x_scale,
            self.series.iter().map(|s| &s.points),
            |p| p.0,
        );
        let y = axis_range(
            self.y_range,
            self.y_scale,
            self.series.iter().map(|s| &s.points),
            |p| p.1,
        );
        let (x, y) = (x.0..x.1, y.0..y.1);
        match (self.x_scale, self.y_scale) {
            (Scale::Linear, Scale::Linear) => self.draw_in::<DB, _, _>(root, x, y),
            (Scale::Log, Scale::Linear) => self.draw_in::<DB, _, _>(root, x.log_scale(), y),
            (Scale::Linear, Scale::Log) => self.draw_in::<DB, _, _>(root, x, y.log_scale()),
            (Scale::Log, Scale::Log) => {
                self.draw_in::<DB, _, _>(root, x.log_scale(), y.log_scale())
            }
        }
    }

    fn draw_in<DB, X, Y>(
        &self,
        root: &DrawingArea<DB, plotters::coord::Shift>,
        x: X,
        y: Y,
    ) -> anyhow::Result<()>
    where
        DB: DrawingBackend,
        X: AsRangedCoord<Value = f64>,
        Y: AsRangedCoord<Value = f64>,
        X::CoordDescType: ValueFormatter<f64>,
        Y::CoordDescType: ValueFormatter<f64>,
    {
        let mut builder = ChartBuilder::on(root);
        builder
            .margin(16)
            .x_label_area_size(48)
            .y_label_area_size(72);
        if !self.title.is_empty() {
            builder.caption(&self.title, (FAMILY, 22));
        }
        let mut chart = builder.build_cartesian_2d(x, y).map_err(plot_error)?;
        chart
            .configure_mesh()
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .label_style((FAMILY, 14))
            .axis_desc_style((FAMILY, 16))
            .light_line_style(RGBColor(235, 235, 235))
            .x_label_formatter(&|v| tick_label(*v))
            .y_label_formatter(&|v| tick_label(*v))
            .draw()
            .map_err(plot_error)?;
        let log = (self.x_scale == Scale::Log, self.y_scale == Scale::Log);
        for (i, series) in self.series.iter().enumerate() {
            let color = series.color.unwrap_or(PALETTE[i % PALETTE.len()]);
            let style = color.stroke_width(series.width);
            let points: Vec<(f64, f64)> = series
                .points
                .iter()
                .copied()
                .filter(|&(px, py)| {
                    px.is_finite() && py.is_finite() && (!log.0 || px > 0.0) && (!log.1 || py > 0.0)
                })
                .collect();
            let drawn = if series.dashed {
                chart.draw_series(DashedLineSeries::new(points, 8, 5, style))
            } else {
                chart.draw_series(LineSeries::new(points, style))
            }
            .map_err(plot_error)?;
            drawn
                .label(series.name.clone())
                .legend(move |(lx, ly)| PathElement::new(vec![(lx, ly), (lx + 20, ly)], style));
        }
        if !self.series.is_empty() {
            chart
                .configure_series_labels()
                .label_font((FAMILY, 14))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK.mix(0.4))
                .position(SeriesLabelPosition::UpperRight)
                .draw()
                .map_err(plot_error)?;
        }
        Ok(())
    }
}

/// The range of one axis: fixed, or fitted to the data (decades on a log axis).
fn axis_range<'a>(
    fixed: Option<(f64, f64)>,
    scale: Scale,
    series: impl Iterator<Item = &'a Vec<(f64, f64)>>,
    coord: impl Fn(&(f64, f64)) -> f64,
) -> (f64, f64) {
    if let Some(r) = fixed {
        return r;
    }
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for points in series {
        for v in points.iter().map(&coord) {
            if v.is_finite() && (scale == Scale::Linear || v > 0.0) {
                lo = lo.min(v);
                hi = hi.max(v);
            }
        }
    }
    match scale {
        Scale::Linear => {
            if !lo.is_finite() {
                return (0.0, 1.0);
            }
            if hi - lo < 1e-12 {
                return (lo - 0.5, hi + 0.5);
            }
            let pad = 0.04 * (hi - lo);
            (lo - pad, hi + pad)
        }
        Scale::Log => {
            if !lo.is_finite() {
                return (1.0, 10.0);
            }
            let lo = 10f64.powf(lo.log10().floor());
            let hi = 10f64.powf(hi.log10().ceil()).max(lo * 10.0);
            (lo, hi)
        }
    }
}

/// A short axis label: `10`, `2.5`, `0.001`, `1e-5`, `2e6`.
fn tick_label(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 {
        "0".into()
    } else if !(1e-3..1e6).contains(&a) {
        let s = format!("{v:.0e}");
        if s.parse::<f64>().is_ok_and(|r| (r - v).abs() <= 1e-9 * a) {
            s
        } else {
            format!("{v:.2e}")
        }
    } else {
        let s = format!("{v:.4}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        s.to_string()
    }
}

/// Registers the committed font as every style of [`FAMILY`], once.
fn register_fonts() -> anyhow::Result<()> {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        for style in [
            FontStyle::Normal,
            FontStyle::Bold,
            FontStyle::Italic,
            FontStyle::Oblique,
        ] {
            plotters::style::register_font(FAMILY, style, FONT)
                .map_err(|_| "the committed font is not a valid TTF file".to_string())?;
        }
        Ok(())
    })
    .clone()
    .map_err(|e| anyhow!(e))
}

fn plot_error(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow!("plotting failed: {e}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_axis_snaps_to_decades_and_ignores_non_positive_values() {
        let points = vec![(0.0, -1.0), (3.0, 0.02), (250.0, 0.9)];
        let x = axis_range(None, Scale::Log, std::iter::once(&points), |p| p.0);
        assert_eq!(x, (1.0, 1000.0));
        let y = axis_range(None, Scale::Log, std::iter::once(&points), |p| p.1);
        assert!(
            (y.0 - 0.01).abs() < 1e-12 && (y.1 - 1.0).abs() < 1e-12,
            "{y:?}"
        );
    }

    #[test]
    fn tick_labels_are_short() {
        assert_eq!(tick_label(10.0), "10");
        assert_eq!(tick_label(2.5), "2.5");
        assert_eq!(tick_label(0.001), "0.001");
        assert_eq!(tick_label(1e-5), "1e-5");
        assert_eq!(tick_label(100000.0), "100000");
        assert_eq!(tick_label(0.0), "0");
    }

    #[test]
    fn writes_svg_and_png_for_every_scale() {
        let dir = std::env::temp_dir().join(format!("quad-ilc-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let line: Vec<(f64, f64)> = (1..50).map(|i| (i as f64, 1.0 / i as f64)).collect();
        for (i, (lx, ly)) in [(false, false), (true, false), (false, true), (true, true)]
            .into_iter()
            .enumerate()
        {
            let (svg, png) = LineChart::new("test")
                .x_label("x (µs)")
                .y_label("P(X ≥ x)")
                .log_x(lx)
                .log_y(ly)
                .size(400, 300)
                .series(Series::new("a", line.clone()))
                .series(
                    Series::new("b", line.iter().map(|p| (p.0, p.1 * 2.0)).collect()).dashed(true),
                )
                .write(&dir.join(format!("chart{i}")))
                .unwrap();
            let text = std::fs::read_to_string(&svg).unwrap();
            assert!(text.contains("<svg") && text.contains("P(X"), "{text}");
            let bytes = std::fs::read(&png).unwrap();
            assert_eq!(&bytes[1..4], b"PNG");
        }
        std::fs::remove_dir_all(dir).unwrap();
    }
}
