//! Periodic maneuvers `p*(t)`: the references the learner corrects.
//!
//! The learning scheme needs only a periodic, smooth reference (Section III);
//! the paper's minimum-time figure-eight (Section V-A, [`figure_eight`]) is its
//! example. [`Maneuver`] is any of the kinds of `[maneuver] kind`:
//!
//! | kind | path | smooth to |
//! |---|---|---|
//! | `figure-eight` | semicircles and 7th-order splines (the paper's) | jerk (snap jumps at the 4 junctions) |
//! | `circle` | a circle in a horizontal or vertical plane | every order |
//! | `lissajous` | a sine per axis, integer frequency ratios (3-D with z) | every order |
//! | `waypoints` | the periodic minimum-snap spline through a closed list of points ([`waypoints`]) | 6th derivative |
//! | `file` | a truncated Fourier series fitted to one period of CSV samples | every order |
//!
//! Every kind is flown at the fastest period for which the input bounds (3)
//! `a_min ≤ a ≤ a_max` and (4) `|ω| ≤ ω_max` hold everywhere along it
//! ([`timing`]), or at a given `period_s`, refused if it breaks a bound. All of
//! them scale in time by λ as eqs. (25)–(27) ([`Maneuver::sample_scaled`]),
//! report what they ask of the vehicle ([`Feasibility`]), and carry an
//! identity ([`ManeuverParams::identity`]) that ties a learnt correction to its
//! maneuver.
//!
//! ```
//! use quad_ilc_core::maneuver::{Maneuver, ManeuverKind, ManeuverParams};
//!
//! let circle = Maneuver::design(&ManeuverParams::default_of(ManeuverKind::Circle)).unwrap();
//! let f = circle.feasibility();
//! assert!(f.feasible);
//! // A level circle at constant speed is thrust limited: a = a_max everywhere.
//! assert!((f.max_thrust.value - 17.65).abs() < 1e-6);
//! ```

pub mod figure_eight;
pub mod fourier_path;
mod params;
pub mod timing;
pub mod waypoints;

pub use figure_eight::{FigureEight, FigureEightParams};
pub use fourier_path::FourierPath;
pub use params::{
    CircleShape, EightShape, FileShape, InputBounds, LissajousShape, ManeuverKind, ManeuverParams,
    Plane, Shape, WaypointsShape,
};
pub use timing::{Extreme, Feasibility};
pub use waypoints::PeriodicSpline;

use crate::math::{Vec3, GRAVITY};
use figure_eight::inputs_from;

/// A path over the unit period, `q(σ)`, `σ ∈ [0, 1)`.
#[derive(Clone, Debug, PartialEq)]
enum UnitPath {
    Fourier(FourierPath),
    Spline(PeriodicSpline),
}

impl UnitPath {
    fn eval(&self, sigma: f64) -> [Vec3; 5] {
        match self {
            UnitPath::Fourier(f) => f.eval(sigma),
            UnitPath::Spline(s) => s.eval(sigma),
        }
    }

    fn joints(&self) -> &[f64] {
        match self {
            UnitPath::Fourier(_) => &[],
            UnitPath::Spline(s) => s.joints(),
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
enum Path {
    /// The figure-eight, flown at `lambda` times its designed speed (1 unless
    /// `period_s` asks for a slower one).
    Eight {
        eight: Box<FigureEight>,
        lambda: f64,
    },
    /// Any other kind, its unit path stretched to the period.
    Unit(UnitPath),
}

/// A designed periodic maneuver `p*(t)` of any kind (module documentation).
#[derive(Clone, Debug, PartialEq)]
pub struct Maneuver {
    params: ManeuverParams,
    path: Path,
    period: f64,
    feasibility: Feasibility,
    summary: ManeuverSummary,
    identity: String,
}

/// Samples per period for the summary figures.
const SUMMARY_SAMPLES: usize = 8192;

impl Maneuver {
    /// Designs the maneuver `params` describe: checks its keys, finds its
    /// period, and measures what it asks of the vehicle. For `kind = "file"`
    /// the samples must have been loaded ([`ManeuverParams::load_file`]).
    pub fn design(params: &ManeuverParams) -> Result<Self, ManeuverError> {
        if let Some(p) = params.period_s {
            if !(p.is_finite() && p > 0.0) {
                return Err(ManeuverError::invalid(
                    "period_s",
                    format!("must be a positive finite number of seconds (got {p})"),
                ));
            }
        }
        let bounds = params.bounds;
        let (path, fastest) = match &params.shape {
            Shape::FigureEight(_) => {
                let e = params.figure_eight().expect("a figure-eight");
                let eight = FigureEight::design(&e)?;
                let t = eight.period();
                (
                    Path::Eight {
                        eight: Box::new(eight),
                        lambda: 1.0,
                    },
                    t,
                )
            }
            shape => {
                timing::check_bounds(&bounds)?;
                let unit = match shape {
                    Shape::Circle(c) => UnitPath::Fourier(FourierPath::circle(c)?),
                    Shape::Lissajous(l) => UnitPath::Fourier(FourierPath::lissajous(l)?),
                    Shape::Waypoints(w) => UnitPath::Spline(PeriodicSpline::through(w)?),
                    Shape::File(f) => {
                        if f.samples.is_empty() {
                            return Err(ManeuverError::invalid(
                                "path",
                                if f.path.is_empty() {
                                    "is required for kind = \"file\"".into()
                                } else {
                                    format!("{}: its samples were not loaded", f.path)
                                },
                            ));
                        }
                        let (fit, _) = FourierPath::fit(&f.samples, f.harmonics, f.fit_tolerance_m)
                            .map_err(|e| match e {
                                // Name the file: "path /…/x.csv is too sparse: …".
                                ManeuverError::Invalid { key, reason } if key == "path" => {
                                    ManeuverError::invalid(key, format!("{} {reason}", f.path))
                                }
                                e => e,
                            })?;
                        UnitPath::Fourier(fit)
                    }
                    Shape::FigureEight(_) => unreachable!("handled above"),
                };
                // With a given period the fastest one is only reported: a path
                // too still to bound its period can still be flown at one.
                let t = match (
                    timing::fastest_period(|s| unit.eval(s), unit.joints(), &bounds),
                    params.period_s,
                ) {
                    (Ok(t), _) => t,
                    (Err(_), Some(_)) => f64::NAN,
                    (Err(e), None) => return Err(e),
                };
                (Path::Unit(unit), t)
            }
        };
        let mut m = Self {
            params: params.clone(),
            path,
            period: fastest,
            feasibility: Feasibility {
                max_thrust: Extreme {
                    value: 0.0,
                    time_s: 0.0,
                    position_m: [0.0; 3],
                },
                min_thrust: Extreme {
                    value: 0.0,
                    time_s: 0.0,
                    position_m: [0.0; 3],
                },
                max_rate: Extreme {
                    value: 0.0,
                    time_s: 0.0,
                    position_m: [0.0; 3],
                },
                feasible: true,
            },
            summary: ManeuverSummary {
                period_s: fastest,
                mean_speed_mps: 0.0,
                max_speed_mps: 0.0,
                circle_time_s: None,
                spline_time_s: None,
                max_thrust_mps2: 0.0,
                max_rate_dps: 0.0,
                path_length_m: 0.0,
            },
            identity: params.identity(),
        };
        if let Some(p) = params.period_s {
            m.period = p;
            if let Path::Eight { eight, lambda } = &mut m.path {
                *lambda = eight.period() / p;
            }
        }
        m.feasibility = Feasibility::measure(|t| m.sample(t), m.period, &m.joints(), &bounds);
        if let (Some(p), Some((bound, limit, needed, time_s))) =
            (params.period_s, m.feasibility.broken(&bounds))
        {
            // The figure-eight at its own period sits at its bounds by design;
            // only a shorter period breaks them.
            let eight_ok =
                matches!(m.path, Path::Eight { lambda, .. } if (lambda - 1.0).abs() <= 1e-9);
            if !eight_ok {
                return Err(ManeuverError::PeriodInfeasible {
                    period_s: p,
                    bound,
                    limit,
                    needed,
                    time_s,
                    fastest_s: fastest,
                });
            }
        }
        m.summary = m.measure_summary();
        Ok(m)
    }

    /// The paper's figure-eight with parameters `p`.
    pub fn figure_eight(p: &FigureEightParams) -> Result<Self, ManeuverError> {
        Self::design(&ManeuverParams::from(*p))
    }

    fn measure_summary(&self) -> ManeuverSummary {
        if let Path::Eight { eight, lambda } = &self.path {
            if *lambda == 1.0 {
                return eight.summary();
            }
        }
        let dt = self.period / SUMMARY_SAMPLES as f64;
        let speeds: Vec<f64> = (0..=SUMMARY_SAMPLES)
            .map(|i| self.sample(i as f64 * dt).velocity.norm())
            .collect();
        let path_length: f64 = speeds[..SUMMARY_SAMPLES].iter().sum::<f64>() * dt;
        let max_speed =
            figure_eight::refined_max(&speeds, |s| self.sample(s * self.period).velocity.norm());
        let (circle, spline) = match &self.path {
            Path::Eight { eight, lambda } => (
                Some(eight.circle_time() / lambda),
                Some(eight.spline_time() / lambda),
            ),
            Path::Unit(_) => (None, None),
        };
        ManeuverSummary {
            period_s: self.period,
            mean_speed_mps: path_length / self.period,
            max_speed_mps: max_speed,
            circle_time_s: circle,
            spline_time_s: spline,
            max_thrust_mps2: self.feasibility.max_thrust.value,
            max_rate_dps: self.feasibility.max_rate.value,
            path_length_m: path_length,
        }
    }

    /// The parameters it was designed from.
    pub fn params(&self) -> &ManeuverParams {
        &self.params
    }

    /// Its kind.
    pub fn kind(&self) -> ManeuverKind {
        self.params.kind()
    }

    /// The input bounds (3)–(4) it keeps.
    pub fn bounds(&self) -> &InputBounds {
        &self.params.bounds
    }

    /// Identity of its definition ([`ManeuverParams::identity`]).
    pub fn identity(&self) -> &str {
        &self.identity
    }

    /// The designed figure-eight, for `kind = "figure-eight"`.
    pub fn as_figure_eight(&self) -> Option<&FigureEight> {
        match &self.path {
            Path::Eight { eight, .. } => Some(eight),
            Path::Unit(_) => None,
        }
    }

    /// Period `T`, s.
    pub fn period(&self) -> f64 {
        self.period
    }

    /// Times in `[0, T)` where the path's pieces join (the figure-eight's four
    /// junctions, the waypoints), s; none for the Fourier kinds.
    pub fn joints(&self) -> Vec<f64> {
        match &self.path {
            Path::Eight { eight, lambda } => eight.joints().iter().map(|t| t / lambda).collect(),
            Path::Unit(u) => u.joints().iter().map(|s| s * self.period).collect(),
        }
    }

    /// `t` over the period, wrapped into `[0, 1)`.
    fn sigma(&self, t: f64) -> f64 {
        let s = (t / self.period).rem_euclid(1.0);
        if s >= 1.0 {
            0.0
        } else {
            s
        }
    }

    /// The nominal trajectory `p*(t)` and its first three derivatives. `t` is
    /// in seconds from the maneuver's start and wraps with the period.
    pub fn sample(&self, t: f64) -> TrajectorySample {
        match &self.path {
            Path::Eight { eight, lambda } => {
                if *lambda == 1.0 {
                    eight.sample(t)
                } else {
                    eight.sample_scaled(t, *lambda)
                }
            }
            Path::Unit(u) => TrajectorySample::of_unit(&u.eval(self.sigma(t)), self.period),
        }
    }

    /// Position and its first four derivatives (snap) at `t`: m, m/s, m/s²,
    /// m/s³, m/s⁴.
    pub fn derivatives(&self, t: f64) -> [Vec3; 5] {
        match &self.path {
            Path::Eight { eight, lambda } => {
                let s = self.sample(t);
                let l4 = lambda * lambda * lambda * lambda;
                [
                    s.position,
                    s.velocity,
                    s.acceleration,
                    s.jerk,
                    eight.snap(lambda * t) * l4,
                ]
            }
            Path::Unit(u) => {
                let d = u.eval(self.sigma(t));
                let inv = 1.0 / self.period;
                let mut out = d;
                let mut scale = 1.0;
                for o in out.iter_mut() {
                    *o *= scale;
                    scale *= inv;
                }
                out
            }
        }
    }

    /// The time-scaled trajectory of eqs. (25)–(27): `p*_λ(t) = p*(λ t)`, whose
    /// period is `T/λ`. By the chain rule the velocity is scaled by `λ`, the
    /// acceleration by `λ²` and the jerk by `λ³`.
    pub fn sample_scaled(&self, t: f64, lambda: f64) -> TrajectorySample {
        self.sample(lambda * t).time_scaled(lambda)
    }

    /// The inputs needed to fly a sample (see [`FigureEight::inputs`]):
    /// thrust, m/s², and rotation rate of the thrust direction, rad/s.
    pub fn inputs(&self, s: &TrajectorySample) -> (f64, f64) {
        inputs_from(s.acceleration, s.jerk)
    }

    /// What one period asks of the vehicle, against the bounds.
    pub fn feasibility(&self) -> &Feasibility {
        &self.feasibility
    }

    /// Figures of merit.
    pub fn summary(&self) -> ManeuverSummary {
        self.summary
    }
}

impl ManeuverError {
    /// An [`ManeuverError::Invalid`] key.
    pub fn invalid(key: impl Into<String>, reason: String) -> Self {
        ManeuverError::Invalid {
            key: key.into(),
            reason,
        }
    }
}

/// Position and first three derivatives at one time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrajectorySample {
    /// Position, m.
    pub position: Vec3,
    /// Velocity, m/s.
    pub velocity: Vec3,
    /// Acceleration, m/s².
    pub acceleration: Vec3,
    /// Jerk, m/s³.
    pub jerk: Vec3,
}

impl TrajectorySample {
    /// The sample of `p*_λ` at the time whose `p*` sample this is, eqs.
    /// (25)–(27): velocity by `λ`, acceleration by `λ²`, jerk by `λ³`.
    pub fn time_scaled(self, lambda: f64) -> Self {
        Self {
            position: self.position,
            velocity: self.velocity * lambda,
            acceleration: self.acceleration * (lambda * lambda),
            jerk: self.jerk * (lambda * lambda * lambda),
        }
    }

    /// The sample of a path of shape `q(σ)` (position and derivatives with
    /// respect to `σ`, `d`) flown at `period`: the k-th derivative over `Tᵏ`.
    pub fn of_unit(d: &[Vec3; 5], period: f64) -> Self {
        let inv = 1.0 / period;
        Self {
            position: d[0],
            velocity: d[1] * inv,
            acceleration: d[2] * (inv * inv),
            jerk: d[3] * (inv * inv * inv),
        }
    }
}

/// Why a maneuver could not be designed. The message is one line and names the
/// offending key of `[maneuver]`.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ManeuverError {
    /// A key of the maneuver's shape is out of range or malformed.
    #[error("{key} {reason}")]
    Invalid {
        /// The key (`points_m`, `points_m[3]`, `path`, …).
        key: String,
        /// What is wrong with it.
        reason: String,
    },
    /// No period up to `longest_s` keeps the inputs within the bounds.
    #[error(
        "no period up to {longest_s} s keeps the path within thrust_max_mps2, thrust_min_mps2 and rate_max_dps"
    )]
    NoFeasiblePeriod {
        /// Longest period tried, s.
        longest_s: f64,
    },
    /// The given `period_s` breaks a bound.
    #[error(
        "period_s = {period_s} s breaks {bound} = {limit}: the path needs {needed:.3} at t = {time_s:.3} s (the fastest feasible period is {fastest_s:.4} s)"
    )]
    PeriodInfeasible {
        /// The period asked for, s.
        period_s: f64,
        /// The bound broken.
        bound: &'static str,
        /// Its value.
        limit: f64,
        /// What the path needs there.
        needed: f64,
        /// Where, s into the period.
        time_s: f64,
        /// The fastest feasible period, s.
        fastest_s: f64,
    },
    /// A parameter is NaN or infinite.
    #[error("{name} must be a finite number (got {value})")]
    NotFinite {
        /// The parameter's name.
        name: &'static str,
        /// The value given.
        value: f64,
    },
    /// A parameter that must be positive is zero or negative.
    #[error("{name} must be positive (got {value})")]
    NotPositive {
        /// The parameter's name.
        name: &'static str,
        /// The value given.
        value: f64,
    },
    /// `thrust_max_mps2` does not exceed gravity, so the vehicle cannot even hover
    /// and turn.
    #[error("thrust_max_mps2 must exceed g = {g} m/s² (got {value})", g = GRAVITY)]
    ThrustMaxBelowGravity {
        /// The value given, m/s².
        value: f64,
    },
    /// `thrust_min_mps2` is negative.
    #[error("thrust_min_mps2 must not be negative (got {value})")]
    ThrustMinNegative {
        /// The value given, m/s².
        value: f64,
    },
    /// `thrust_min_mps2` is not below `thrust_max_mps2`.
    #[error("thrust_min_mps2 must be below thrust_max_mps2 = {thrust_max} (got {value})")]
    ThrustMinNotBelowMax {
        /// The value given, m/s².
        value: f64,
        /// `thrust_max_mps2`, m/s².
        thrust_max: f64,
    },
    /// The speed on the semicircles that the rate bound allows needs less thrust
    /// than `thrust_min_mps2`.
    #[error(
        "no semicircle speed satisfies thrust_min_mps2 = {thrust_min} together with \
         rate_max_dps = {rate_max_dps}"
    )]
    NoCircleSpeed {
        /// `thrust_min_mps2`, m/s².
        thrust_min: f64,
        /// `rate_max_dps`, °/s.
        rate_max_dps: f64,
    },
    /// No spline duration in the searched range satisfies one bound (the one never
    /// met by any candidate duration).
    #[error(
        "no spline duration satisfies {name} = {value} (searched {from_s:.3} s to {to_s:.3} s)"
    )]
    NoSplineDuration {
        /// The parameter whose bound no candidate met.
        name: &'static str,
        /// Its value.
        value: f64,
        /// Shortest duration searched, s.
        from_s: f64,
        /// Longest duration searched, s.
        to_s: f64,
    },
    /// Each bound is met by some spline duration in the searched range, but none
    /// meets all of them at once.
    #[error(
        "no spline duration satisfies rate_max_dps = {rate_max_dps}, thrust_max_mps2 = \
         {thrust_max} and thrust_min_mps2 = {thrust_min} at once (searched {from_s:.3} s to \
         {to_s:.3} s)"
    )]
    NoSplineDurationJointly {
        /// `rate_max_dps`, °/s.
        rate_max_dps: f64,
        /// `thrust_max_mps2`, m/s².
        thrust_max: f64,
        /// `thrust_min_mps2`, m/s².
        thrust_min: f64,
        /// Shortest duration searched, s.
        from_s: f64,
        /// Longest duration searched, s.
        to_s: f64,
    },
}

/// Figures of merit of a designed maneuver.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct ManeuverSummary {
    /// Period `T`, s.
    pub period_s: f64,
    /// Mean speed, path length over period, m/s.
    pub mean_speed_mps: f64,
    /// Largest speed along the path (on the figure-eight: at the crossing of the
    /// splines), m/s.
    pub max_speed_mps: f64,
    /// Duration of one semicircle of the figure-eight, s (other kinds: none).
    pub circle_time_s: Option<f64>,
    /// Duration of one spline of the figure-eight, s (other kinds: none).
    pub spline_time_s: Option<f64>,
    /// Largest mass-normalised thrust along the path, m/s².
    pub max_thrust_mps2: f64,
    /// Largest rotation rate of the thrust direction along the path, °/s.
    pub max_rate_dps: f64,
    /// Length of one period of the path, m.
    pub path_length_m: f64,
}
