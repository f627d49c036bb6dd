//! The `[maneuver]` section: which kind of path, its shape, the input bounds
//! (3)–(4) it is designed against, and an optional fixed period.
//!
//! ```toml
//! [maneuver]
//! kind = "circle"          # figure-eight (default) | circle | lissajous | waypoints | file
//! thrust_max_mps2 = 17.65  # bounds (3)–(4), every kind
//! rate_max_dps = 500
//! radius_m = 1.0           # the kind's own keys
//! center_m = [0.0, 0.0, 1.5]
//! # period_s = 2.5         # fly at this period instead of the fastest feasible one
//! ```
//!
//! A key that does not belong to the kind is refused, naming the kind's keys.

use super::{FigureEightParams, ManeuverError};
use serde::de::Error as _;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::fmt::Write as _;

/// Which kind of maneuver (`[maneuver] kind`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ManeuverKind {
    /// The paper's minimum-time figure-eight (Section V-A).
    #[default]
    FigureEight,
    /// A circle at constant speed.
    Circle,
    /// A Lissajous curve: a sine per axis with integer frequency ratios.
    Lissajous,
    /// A closed list of points joined by the minimum-snap periodic spline.
    Waypoints,
    /// One period of samples `t, x, y, z` from a CSV file, fitted by a
    /// truncated Fourier series.
    File,
}

impl ManeuverKind {
    /// The name in the configuration (`figure-eight`, `circle`, …).
    pub fn name(self) -> &'static str {
        match self {
            ManeuverKind::FigureEight => "figure-eight",
            ManeuverKind::Circle => "circle",
            ManeuverKind::Lissajous => "lissajous",
            ManeuverKind::Waypoints => "waypoints",
            ManeuverKind::File => "file",
        }
    }

    /// Every kind, in the order of the documentation.
    pub const ALL: [ManeuverKind; 5] = [
        ManeuverKind::FigureEight,
        ManeuverKind::Circle,
        ManeuverKind::Lissajous,
        ManeuverKind::Waypoints,
        ManeuverKind::File,
    ];
}

/// The input bounds (3)–(4) a maneuver is designed against (flat keys of
/// `[maneuver]`, shared by every kind).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InputBounds {
    /// Upper thrust bound `a_max` of (3), mass-normalised, m/s² (> g; typically
    /// 13–20 m/s², the paper uses 1.8 g = 17.65 m/s²).
    pub thrust_max_mps2: f64,
    /// Lower thrust bound `a_min` of (3), mass-normalised, m/s² (≥ 0 and below
    /// g; default 1.0 m/s², the minimum propeller speed).
    pub thrust_min_mps2: f64,
    /// Body-rate bound `ω_max` of (4), °/s (> 0; typically 200–1000 °/s, the
    /// paper uses 500 °/s).
    pub rate_max_dps: f64,
}

impl InputBounds {
    /// The keys, as in the configuration.
    pub const KEYS: [&'static str; 3] = ["thrust_max_mps2", "thrust_min_mps2", "rate_max_dps"];
}

impl Default for InputBounds {
    fn default() -> Self {
        let p = FigureEightParams::default();
        Self {
            thrust_max_mps2: p.thrust_max_mps2,
            thrust_min_mps2: p.thrust_min_mps2,
            rate_max_dps: p.rate_max_dps,
        }
    }
}

/// Shape keys of `kind = "figure-eight"` (see [`FigureEightParams`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EightShape {
    /// Distance `L` between the two obstacle points, m (> 0; typically 2–6 m).
    pub length_m: f64,
    /// Radius `Rs` of the semicircles, m (> 0; typically 0.5–1.5 m).
    pub radius_m: f64,
    /// Constant flight height, m (typically 1–2 m).
    pub height_m: f64,
}

impl Default for EightShape {
    fn default() -> Self {
        let p = FigureEightParams::default();
        Self {
            length_m: p.length_m,
            radius_m: p.radius_m,
            height_m: p.height_m,
        }
    }
}

/// The plane a circle lies in.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Plane {
    /// Horizontal: `x = r cos, y = r sin`.
    #[default]
    Xy,
    /// Vertical, along x: `x = r cos, z = r sin`.
    Xz,
    /// Vertical, along y: `y = r cos, z = r sin`.
    Yz,
}

impl Plane {
    /// The two world axes the circle spans (cosine axis, sine axis).
    pub fn axes(self) -> (usize, usize) {
        match self {
            Plane::Xy => (0, 1),
            Plane::Xz => (0, 2),
            Plane::Yz => (1, 2),
        }
    }
}

/// Shape keys of `kind = "circle"`: a circle at constant speed, starting at
/// `center + r·e_first`, turning from the first axis of the plane to the second.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CircleShape {
    /// Radius, m (> 0; typically 0.5–2 m).
    pub radius_m: f64,
    /// Centre, m (x, y, z).
    pub center_m: [f64; 3],
    /// Plane: `"xy"` (horizontal), `"xz"` or `"yz"` (vertical).
    pub plane: Plane,
}

impl Default for CircleShape {
    fn default() -> Self {
        Self {
            radius_m: 1.0,
            center_m: [0.0, 0.0, 1.5],
            plane: Plane::Xy,
        }
    }
}

/// Shape keys of `kind = "lissajous"`: per axis
/// `p_i(t) = c_i + A_i sin(2π f_i t/T + φ_i)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LissajousShape {
    /// Amplitudes `A_i` per axis, m (≥ 0; 0 holds the axis at its centre).
    pub amplitude_m: [f64; 3],
    /// Integer frequencies `f_i` per axis, cycles per period (≥ 1 on every
    /// moving axis; without a common factor, else the path repeats within the
    /// period).
    pub frequency: [u32; 3],
    /// Phases `φ_i` per axis, degrees.
    pub phase_deg: [f64; 3],
    /// Centre `c`, m.
    pub center_m: [f64; 3],
}

impl Default for LissajousShape {
    /// A 3-D figure-eight: 1:2 in the horizontal plane, z rising and falling
    /// once per period.
    fn default() -> Self {
        Self {
            amplitude_m: [1.5, 0.75, 0.3],
            frequency: [1, 2, 1],
            phase_deg: [0.0, 0.0, 90.0],
            center_m: [0.0, 0.0, 1.5],
        }
    }
}

/// Shape keys of `kind = "waypoints"`: a closed list of points (the last joins
/// the first by itself), joined by the periodic spline of degree 7 through
/// them, which has the least snap integral `∫|p⁗|² dt` of all periodic paths
/// through the points at the same times.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WaypointsShape {
    /// The points, m (at least 3, no point repeating its predecessor).
    pub points_m: Vec<[f64; 3]>,
    /// Optional speed hints at the points, m/s (one per point, > 0; empty: the
    /// same speed everywhere). They set the relative time between points
    /// (distance over the mean of the two hints); the period then follows
    /// from the bounds or from `period_s`.
    pub speed_mps: Vec<f64>,
}

impl Default for WaypointsShape {
    /// A slalom through four gates and back, at 1.5 m.
    fn default() -> Self {
        Self {
            points_m: vec![
                [-3.0, 0.0, 1.5],
                [-1.5, 0.8, 1.5],
                [0.0, -0.8, 1.5],
                [1.5, 0.8, 1.5],
                [3.0, 0.0, 1.5],
                [1.5, -1.6, 1.5],
                [0.0, -2.0, 1.5],
                [-1.5, -1.6, 1.5],
            ],
            speed_mps: Vec::new(),
        }
    }
}

/// Shape keys of `kind = "file"`: one period of samples from a CSV file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FileShape {
    /// The CSV file: rows `t, x, y, z` (s, m), an optional header line, `#`
    /// comments; one period, its last row back at the first row's point. A
    /// relative path is relative to the configuration file.
    pub path: String,
    /// Order `N` of the truncated Fourier series fitted to the samples (1–64;
    /// needs at least `2N + 1` samples per period).
    pub harmonics: u32,
    /// Largest distance between a sample and the fitted path, m (> 0): a
    /// larger miss means the samples are too rough for `harmonics`.
    pub fit_tolerance_m: f64,
    /// The samples read from `path` (`t, x, y, z`), filled in by the loader
    /// of the configuration; not a key.
    #[serde(skip)]
    pub samples: Vec<[f64; 4]>,
}

impl Default for FileShape {
    fn default() -> Self {
        Self {
            path: String::new(),
            harmonics: 12,
            fit_tolerance_m: 0.01,
            samples: Vec::new(),
        }
    }
}

/// The shape of a maneuver, one variant per kind.
#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    /// `kind = "figure-eight"`.
    FigureEight(EightShape),
    /// `kind = "circle"`.
    Circle(CircleShape),
    /// `kind = "lissajous"`.
    Lissajous(LissajousShape),
    /// `kind = "waypoints"`.
    Waypoints(WaypointsShape),
    /// `kind = "file"`.
    File(FileShape),
}

impl Shape {
    /// Its kind.
    pub fn kind(&self) -> ManeuverKind {
        match self {
            Shape::FigureEight(_) => ManeuverKind::FigureEight,
            Shape::Circle(_) => ManeuverKind::Circle,
            Shape::Lissajous(_) => ManeuverKind::Lissajous,
            Shape::Waypoints(_) => ManeuverKind::Waypoints,
            Shape::File(_) => ManeuverKind::File,
        }
    }

    /// The default shape of `kind`.
    pub fn default_of(kind: ManeuverKind) -> Self {
        match kind {
            ManeuverKind::FigureEight => Shape::FigureEight(EightShape::default()),
            ManeuverKind::Circle => Shape::Circle(CircleShape::default()),
            ManeuverKind::Lissajous => Shape::Lissajous(LissajousShape::default()),
            ManeuverKind::Waypoints => Shape::Waypoints(WaypointsShape::default()),
            ManeuverKind::File => Shape::File(FileShape::default()),
        }
    }
}

/// The `[maneuver]` section.
#[derive(Clone, Debug, PartialEq)]
pub struct ManeuverParams {
    /// The input bounds (3)–(4).
    pub bounds: InputBounds,
    /// Fly at this period, s (> 0), instead of the fastest one the bounds
    /// allow; refused if it breaks a bound. `None` (the default): the fastest.
    pub period_s: Option<f64>,
    /// The path.
    pub shape: Shape,
}

impl Default for ManeuverParams {
    fn default() -> Self {
        Self::from(FigureEightParams::default())
    }
}

impl From<FigureEightParams> for ManeuverParams {
    fn from(p: FigureEightParams) -> Self {
        Self {
            bounds: InputBounds {
                thrust_max_mps2: p.thrust_max_mps2,
                thrust_min_mps2: p.thrust_min_mps2,
                rate_max_dps: p.rate_max_dps,
            },
            period_s: None,
            shape: Shape::FigureEight(EightShape {
                length_m: p.length_m,
                radius_m: p.radius_m,
                height_m: p.height_m,
            }),
        }
    }
}

impl ManeuverParams {
    /// The default maneuver of `kind`.
    pub fn default_of(kind: ManeuverKind) -> Self {
        Self {
            shape: Shape::default_of(kind),
            ..Self::default()
        }
    }

    /// Its kind.
    pub fn kind(&self) -> ManeuverKind {
        self.shape.kind()
    }

    /// The figure-eight parameters, for `kind = "figure-eight"`.
    pub fn figure_eight(&self) -> Option<FigureEightParams> {
        let Shape::FigureEight(e) = &self.shape else {
            return None;
        };
        Some(FigureEightParams {
            length_m: e.length_m,
            radius_m: e.radius_m,
            thrust_max_mps2: self.bounds.thrust_max_mps2,
            thrust_min_mps2: self.bounds.thrust_min_mps2,
            rate_max_dps: self.bounds.rate_max_dps,
            height_m: e.height_m,
        })
    }

    /// The file a `kind = "file"` maneuver reads its samples from, and whether
    /// they are still to be read.
    pub fn file(&self) -> Option<(&str, bool)> {
        match &self.shape {
            Shape::File(f) => Some((&f.path, f.samples.is_empty())),
            _ => None,
        }
    }

    /// For `kind = "file"`: sets the path (resolved by the caller) and the
    /// samples parsed from the file's text.
    pub fn load_file(&mut self, path: String, text: &str) -> Result<(), ManeuverError> {
        if let Shape::File(f) = &mut self.shape {
            f.samples = super::fourier_path::parse_csv(text, &path)?;
            f.path = path;
        }
        Ok(())
    }

    /// The section as a TOML table (what the configuration file holds).
    pub fn to_table(&self) -> toml::Table {
        let mut t = toml::Table::new();
        t.insert("kind".into(), self.kind().name().into());
        for (k, v) in self
            .shape_entries()
            .into_iter()
            .chain(self.common_entries())
        {
            t.insert(k, v);
        }
        t
    }

    /// The shape's keys.
    fn shape_entries(&self) -> Vec<(String, toml::Value)> {
        fn entries(v: impl Serialize) -> Vec<(String, toml::Value)> {
            match toml::Value::try_from(v) {
                Ok(toml::Value::Table(t)) => t.into_iter().collect(),
                _ => Vec::new(),
            }
        }
        match &self.shape {
            Shape::FigureEight(s) => entries(s),
            Shape::Circle(s) => entries(s),
            Shape::Lissajous(s) => entries(s),
            Shape::Waypoints(s) => entries(s),
            Shape::File(s) => entries(s),
        }
    }

    /// The bounds and the period, if given.
    fn common_entries(&self) -> Vec<(String, toml::Value)> {
        let b = self.bounds;
        let mut out: Vec<(String, toml::Value)> = vec![
            ("thrust_max_mps2".into(), b.thrust_max_mps2.into()),
            ("thrust_min_mps2".into(), b.thrust_min_mps2.into()),
            ("rate_max_dps".into(), b.rate_max_dps.into()),
        ];
        if let Some(p) = self.period_s {
            out.push(("period_s".into(), p.into()));
        }
        out
    }

    /// One line naming the kind and its keys, e.g. `circle (radius_m = 1.0,
    /// center_m = [0.0, 0.0, 1.5], plane = "xy", thrust_max_mps2 = 17.65, …)`.
    pub fn describe(&self) -> String {
        let mut out = format!("{} (", self.kind().name());
        for (i, (k, v)) in self
            .shape_entries()
            .into_iter()
            .chain(self.common_entries())
            .enumerate()
        {
            if i > 0 {
                out.push_str(", ");
            }
            let _ = write!(out, "{k} = {v}");
        }
        out.push(')');
        out
    }

    /// A stable identity of the maneuver's definition: 16 hex digits of the
    /// FNV-1a hash of its keys (and, for `kind = "file"`, of its samples, not
    /// of the file's name). Corrections files carry it; a correction is flown
    /// only on the maneuver it was learnt on.
    pub fn identity(&self) -> String {
        // A canonical text of its own (not a TOML writer's formatting, which
        // may change): keys sorted, numbers by their bits. The fit tolerance
        // is left out: it refuses files, it does not change the path.
        fn canonical(v: &toml::Value, out: &mut String) {
            match v {
                toml::Value::Float(f) => {
                    let _ = write!(out, "f{:016x}", f.to_bits());
                }
                toml::Value::Integer(i) => {
                    let _ = write!(out, "i{i}");
                }
                toml::Value::String(s) => {
                    let _ = write!(out, "s{}:{s}", s.len());
                }
                toml::Value::Boolean(b) => {
                    let _ = write!(out, "b{b}");
                }
                toml::Value::Array(a) => {
                    out.push('[');
                    for x in a {
                        canonical(x, out);
                        out.push(',');
                    }
                    out.push(']');
                }
                toml::Value::Table(t) => {
                    out.push('{');
                    for (k, x) in t {
                        let _ = write!(out, "{k}=");
                        canonical(x, out);
                        out.push(';');
                    }
                    out.push('}');
                }
                toml::Value::Datetime(d) => {
                    let _ = write!(out, "d{d}");
                }
            }
        }
        let mut t = self.to_table();
        t.remove("fit_tolerance_m");
        let mut text = String::new();
        if let Shape::File(f) = &self.shape {
            t.remove("path");
            for s in &f.samples {
                let _ = writeln!(text, "{:?}", s.map(f64::to_bits));
            }
        }
        let mut head = String::new();
        canonical(&toml::Value::Table(t), &mut head);
        text.insert_str(0, &head);
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in text.bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
        format!("{h:016x}")
    }
}

/// A TOML error in one line, the key it names included.
fn one_line(e: &toml::de::Error) -> String {
    e.to_string()
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

impl Serialize for ManeuverParams {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.to_table().serialize(s)
    }
}

impl<'de> Deserialize<'de> for ManeuverParams {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let mut t = toml::Table::deserialize(d)?;
        let kind = match t.remove("kind") {
            None => ManeuverKind::default(),
            Some(v) => ManeuverKind::deserialize(v).map_err(|_| {
                D::Error::custom(format!(
                    "kind must be one of {}",
                    ManeuverKind::ALL
                        .map(|k| format!("\"{}\"", k.name()))
                        .join(", ")
                ))
            })?,
        };
        let mut b = toml::Table::new();
        for k in InputBounds::KEYS {
            if let Some(v) = t.remove(k) {
                b.insert(k.into(), v);
            }
        }
        let bounds = InputBounds::deserialize(toml::Value::Table(b))
            .map_err(|e| D::Error::custom(one_line(&e)))?;
        let period_s = t
            .remove("period_s")
            .map(f64::deserialize)
            .transpose()
            .map_err(|e| D::Error::custom(format!("period_s: {e}")))?;
        let rest = toml::Value::Table(t);
        let in_kind = |e: toml::de::Error| {
            D::Error::custom(format!("{} (kind = \"{}\")", one_line(&e), kind.name()))
        };
        let shape = match kind {
            ManeuverKind::FigureEight => Shape::FigureEight(rest.try_into().map_err(in_kind)?),
            ManeuverKind::Circle => Shape::Circle(rest.try_into().map_err(in_kind)?),
            ManeuverKind::Lissajous => Shape::Lissajous(rest.try_into().map_err(in_kind)?),
            ManeuverKind::Waypoints => Shape::Waypoints(rest.try_into().map_err(in_kind)?),
            ManeuverKind::File => Shape::File(rest.try_into().map_err(in_kind)?),
        };
        Ok(Self {
            bounds,
            period_s,
            shape,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<ManeuverParams, String> {
        toml::from_str::<ManeuverParams>(text).map_err(|e| e.message().to_string())
    }

    #[test]
    fn old_figure_eight_sections_still_parse() {
        let p = parse("length_m = 3.0\nradius_m = 0.5\nthrust_max_mps2 = 15.0\n").unwrap();
        let e = p.figure_eight().unwrap();
        assert_eq!(
            (e.length_m, e.radius_m, e.thrust_max_mps2),
            (3.0, 0.5, 15.0)
        );
        assert_eq!(e.height_m, FigureEightParams::default().height_m);
        assert_eq!(parse("").unwrap(), ManeuverParams::default());
    }

    #[test]
    fn keys_of_another_kind_are_refused() {
        let e = parse("kind = \"circle\"\nlength_m = 3.0\n").unwrap_err();
        assert!(e.contains("unknown field `length_m`"), "{e}");
        assert!(e.contains("kind = \"circle\""), "{e}");
        let e = parse("kind = \"spiral\"\n").unwrap_err();
        assert!(e.contains("kind must be one of"), "{e}");
        // A malformed value names its key, in one line.
        let e = parse("kind = \"circle\"\ncenter_m = [0.0, 0.0]\n").unwrap_err();
        assert!(e.contains("center_m") && !e.contains('\n'), "{e}");
    }

    #[test]
    fn every_kind_round_trips_through_toml_and_json() {
        for kind in ManeuverKind::ALL {
            let mut p = ManeuverParams::default_of(kind);
            p.period_s = Some(4.5);
            let text = toml::to_string(&p).unwrap();
            assert_eq!(
                toml::from_str::<ManeuverParams>(&text).unwrap(),
                p,
                "{text}"
            );
            let json = serde_json::to_string(&p).unwrap();
            assert_eq!(serde_json::from_str::<ManeuverParams>(&json).unwrap(), p);
        }
    }

    #[test]
    fn identity_follows_the_definition_not_the_file_name() {
        let a = ManeuverParams::default();
        let mut b = a.clone();
        assert_eq!(a.identity(), b.identity());
        b.bounds.rate_max_dps = 400.0;
        assert_ne!(a.identity(), b.identity());
        let csv = "t,x,y,z\n0,1,0,1\n1,0,1,1\n2,-1,0,1\n3,0,-1,1\n4,1,0,1\n";
        let mut f = ManeuverParams::default_of(ManeuverKind::File);
        f.load_file("/a/path.csv".into(), csv).unwrap();
        let mut g = ManeuverParams::default_of(ManeuverKind::File);
        g.load_file("/elsewhere/copy.csv".into(), csv).unwrap();
        assert_eq!(f.identity(), g.identity());
        let mut h = ManeuverParams::default_of(ManeuverKind::File);
        h.load_file("/a/path.csv".into(), &csv.replace("0,-1,1", "0,-1.1,1"))
            .unwrap();
        assert_ne!(f.identity(), h.identity());
        assert!(
            a.describe().starts_with("figure-eight (") && a.describe().contains("length_m = 4.0"),
            "{}",
            a.describe()
        );
    }
}
