//! `quad-ilc maneuver`: design a maneuver of any kind and print its figures.
//!
//! The options are the keys of `[maneuver]` (`--kind circle --radius 1.0`),
//! over those of `--config FILE` if given. With `--json`, stdout is exactly one
//! JSON object: the fields of [`quad_ilc_core::maneuver::ManeuverSummary`],
//! then `kind`, `identity`, `min_thrust_mps2` and `feasibility` (the extremes
//! of the inputs and where they occur). Invalid or infeasible parameters print
//! one line `error: <message>` naming the key to stderr and exit with code 2.

use quad_ilc_core::maneuver::{Maneuver, ManeuverKind, ManeuverParams, ManeuverSummary};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Arguments of `quad-ilc maneuver`. Unset options keep the value of
/// `--config`'s `[maneuver]`, or the kind's default (the paper's example for
/// the figure-eight).
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Read `[maneuver]` from this configuration file first.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Kind: figure-eight, circle, lissajous, waypoints or file.
    #[arg(long, value_name = "KIND")]
    kind: Option<String>,
    /// Figure-eight: distance L between the two obstacle points, m.
    #[arg(long, value_name = "M", allow_negative_numbers = true)]
    length: Option<f64>,
    /// Figure-eight: radius Rs of the semicircles; circle: its radius, m.
    #[arg(long, value_name = "M", allow_negative_numbers = true)]
    radius: Option<f64>,
    /// Figure-eight: constant flight height, m.
    #[arg(long, value_name = "M", allow_negative_numbers = true)]
    height: Option<f64>,
    /// Circle, Lissajous: centre `X,Y,Z`, m.
    #[arg(long, value_name = "X,Y,Z", allow_negative_numbers = true)]
    center: Option<String>,
    /// Circle: plane xy, xz or yz.
    #[arg(long, value_name = "PLANE")]
    plane: Option<String>,
    /// Lissajous: amplitudes `AX,AY,AZ`, m.
    #[arg(long, value_name = "AX,AY,AZ")]
    amplitude: Option<String>,
    /// Lissajous: integer frequencies `FX,FY,FZ`, cycles per period.
    #[arg(long, value_name = "FX,FY,FZ")]
    frequency: Option<String>,
    /// Lissajous: phases `PX,PY,PZ`, degrees.
    #[arg(long, value_name = "PX,PY,PZ", allow_negative_numbers = true)]
    phase: Option<String>,
    /// Waypoints: `X,Y,Z;X,Y,Z;…`, m (closed: the last joins the first).
    #[arg(long, value_name = "POINTS", allow_negative_numbers = true)]
    points: Option<String>,
    /// Waypoints: speed hints `V1,V2,…`, m/s, one per point.
    #[arg(long, value_name = "V1,V2,…")]
    speeds: Option<String>,
    /// File: CSV of one period, rows `t,x,y,z`.
    #[arg(long, value_name = "CSV")]
    file: Option<PathBuf>,
    /// File: order N of the fitted Fourier series.
    #[arg(long, value_name = "N")]
    harmonics: Option<u32>,
    /// File: largest miss of the fit, m.
    #[arg(long, value_name = "M")]
    fit_tolerance: Option<f64>,
    /// Upper bound a_max of the mass-normalised thrust, m/s² (must exceed g = 9.81).
    #[arg(long, value_name = "M_PER_S2", allow_negative_numbers = true)]
    thrust_max: Option<f64>,
    /// Lower bound a_min of the mass-normalised thrust, m/s².
    #[arg(long, value_name = "M_PER_S2", allow_negative_numbers = true)]
    thrust_min: Option<f64>,
    /// Bound ω_max on the body rate, °/s.
    #[arg(long, value_name = "DEG_PER_S", allow_negative_numbers = true)]
    rate_max: Option<f64>,
    /// Fly at this period, s, instead of the fastest feasible one.
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    period: Option<f64>,
    /// Print the summary as one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

fn list(text: &str, key: &str) -> Result<toml::Value, String> {
    let values: Result<Vec<toml::Value>, _> = text
        .split(',')
        .map(|v| {
            let v = v.trim();
            v.parse::<i64>()
                .map(toml::Value::Integer)
                .or_else(|_| v.parse::<f64>().map(toml::Value::Float))
        })
        .collect();
    values
        .map(toml::Value::Array)
        .map_err(|_| format!("{key}: expected comma-separated numbers, got {text:?}"))
}

impl Args {
    /// The `[maneuver]` table: `--config`'s, then the options over it. Also
    /// the folder relative `path` keys resolve against.
    fn table(&self) -> Result<(toml::Table, PathBuf), String> {
        let mut table = toml::Table::new();
        let mut base = PathBuf::new();
        if let Some(path) = &self.config {
            let text = quad_ilc_kit::read_text_file(path)
                .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
            let doc: toml::Table = toml::from_str(&text)
                .map_err(|e| format!("{}: {}", path.display(), e.message()))?;
            if let Some(toml::Value::Table(m)) = doc.get("maneuver") {
                table = m.clone();
            }
            base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        }
        if let Some(kind) = &self.kind {
            let same = table.get("kind").and_then(|k| k.as_str()) == Some(kind.as_str())
                || (kind == "figure-eight" && !table.contains_key("kind"));
            if !same {
                // Another kind: keep only the keys every kind shares.
                table.retain(|k, _| {
                    quad_ilc_core::maneuver::InputBounds::KEYS.contains(&k) || k == "period_s"
                });
            }
            table.insert("kind".into(), kind.clone().into());
        }
        let mut set = |key: &str, v: toml::Value| {
            table.insert(key.into(), v);
        };
        for (key, v) in [
            ("length_m", self.length),
            ("radius_m", self.radius),
            ("height_m", self.height),
            ("thrust_max_mps2", self.thrust_max),
            ("thrust_min_mps2", self.thrust_min),
            ("rate_max_dps", self.rate_max),
            ("period_s", self.period),
            ("fit_tolerance_m", self.fit_tolerance),
        ] {
            if let Some(v) = v {
                set(key, v.into());
            }
        }
        for (key, v) in [
            ("center_m", &self.center),
            ("amplitude_m", &self.amplitude),
            ("frequency", &self.frequency),
            ("phase_deg", &self.phase),
            ("speed_mps", &self.speeds),
        ] {
            if let Some(v) = v {
                set(key, list(v, key)?);
            }
        }
        if let Some(points) = &self.points {
            let rows: Result<Vec<toml::Value>, String> = points
                .split(';')
                .filter(|p| !p.trim().is_empty())
                .map(|p| list(p, "points_m"))
                .collect();
            set("points_m", toml::Value::Array(rows?));
        }
        if let Some(plane) = &self.plane {
            set("plane", plane.clone().into());
        }
        if let Some(n) = self.harmonics {
            set("harmonics", i64::from(n).into());
        }
        if let Some(file) = &self.file {
            set("path", file.display().to_string().into());
            base = PathBuf::new();
        }
        Ok((table, base))
    }

    /// The maneuver's parameters, its file's samples loaded.
    fn params(&self) -> Result<ManeuverParams, String> {
        let (table, base) = self.table()?;
        let mut params: ManeuverParams = toml::Value::Table(table)
            .try_into()
            .map_err(|e: toml::de::Error| e.message().to_string())?;
        if let Some((path, true)) = params.file() {
            if path.is_empty() {
                return Err("path: kind = \"file\" needs --file CSV".into());
            }
            let (resolved, text) =
                quad_ilc_kit::read_maneuver_file(&base, path).map_err(|e| format!("path: {e}"))?;
            params
                .load_file(resolved, &text)
                .map_err(|e| e.to_string())?;
        }
        Ok(params)
    }
}

/// Runs the subcommand: 0 on success, 2 for invalid or infeasible parameters, 1 if
/// stdout cannot be written.
pub fn run(args: Args) -> ExitCode {
    let designed = args
        .params()
        .and_then(|p| Maneuver::design(&p).map_err(|e| e.to_string()));
    let maneuver = match designed {
        Ok(m) => m,
        Err(err) => {
            // One line; if even stderr is gone there is nothing left to report to.
            let _ = writeln!(std::io::stderr(), "error: {err}");
            return ExitCode::from(2);
        }
    };
    let text = if args.json {
        match json(&maneuver) {
            Ok(json) => json,
            Err(err) => {
                let _ = writeln!(std::io::stderr(), "error: cannot encode the summary: {err}");
                return ExitCode::FAILURE;
            }
        }
    } else {
        render(&maneuver)
    };
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{text}").and_then(|()| out.flush()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(_) => ExitCode::FAILURE,
    }
}

/// The JSON object (module documentation).
fn json(m: &Maneuver) -> serde_json::Result<String> {
    let mut v = serde_json::to_value(m.summary())?;
    if let Some(obj) = v.as_object_mut() {
        obj.insert("kind".into(), m.kind().name().into());
        obj.insert("identity".into(), m.identity().into());
        obj.insert(
            "min_thrust_mps2".into(),
            m.feasibility().min_thrust.value.into(),
        );
        obj.insert("feasibility".into(), serde_json::to_value(m.feasibility())?);
    }
    serde_json::to_string(&v)
}

/// The readable multi-line summary.
fn render(m: &Maneuver) -> String {
    let ManeuverSummary {
        period_s,
        mean_speed_mps,
        max_speed_mps,
        circle_time_s,
        spline_time_s,
        path_length_m,
        ..
    } = m.summary();
    let f = m.feasibility();
    let b = m.bounds();
    let title = match m.kind() {
        ManeuverKind::FigureEight => "Figure-eight maneuver (Hehn & D'Andrea, Section V-A)",
        ManeuverKind::Circle => "Circle maneuver",
        ManeuverKind::Lissajous => "Lissajous maneuver",
        ManeuverKind::Waypoints => "Waypoint maneuver (periodic minimum-snap spline)",
        ManeuverKind::File => "Maneuver from a file (fitted Fourier series)",
    };
    let at = |e: &quad_ilc_core::maneuver::Extreme| {
        format!(
            "at t = {:.3} s, ({:.2}, {:.2}, {:.2}) m",
            e.time_s, e.position_m[0], e.position_m[1], e.position_m[2]
        )
    };
    let mut lines = vec![
        title.to_string(),
        format!("  parameters     {}", m.params().describe()),
        format!("  identity       {}", m.identity()),
        format!("  period         {period_s:.3} s"),
    ];
    if let (Some(c), Some(s), Some(e)) = (circle_time_s, spline_time_s, m.as_figure_eight()) {
        lines.push(format!(
            "  semicircle     {c:.3} s each, at {:.2} m/s",
            e.circle_speed() * e.period() / period_s
        ));
        lines.push(format!("  spline         {s:.3} s each"));
    }
    lines.extend([
        format!("  path length    {path_length_m:.2} m"),
        format!("  mean speed     {mean_speed_mps:.2} m/s"),
        format!("  max speed      {max_speed_mps:.2} m/s"),
        format!(
            "  max thrust     {:.2} m/s² (bound {}) {}",
            f.max_thrust.value,
            b.thrust_max_mps2,
            at(&f.max_thrust)
        ),
        format!(
            "  min thrust     {:.2} m/s² (bound {}) {}",
            f.min_thrust.value,
            b.thrust_min_mps2,
            at(&f.min_thrust)
        ),
        format!(
            "  max body rate  {:.1} °/s (bound {}) {}",
            f.max_rate.value,
            b.rate_max_dps,
            at(&f.max_rate)
        ),
    ]);
    lines.join("\n")
}
