//! Typed configuration of an experiment, read from TOML files in `launch/`.
//!
//! Every key has a default, so a file may be partial; unknown keys are rejected.
//! [`Config::validate`] checks every value against its accepted range and names
//! the offending key in a one-line [`ConfigError`].

use crate::control::ControllerConfig;
use crate::dynamics::{PlantConfig, PlantModel};
use crate::hardware::{BetaflightConfig, MavlinkConfig, NatNetConfig, RcLink};
use crate::learning::{LearningConfig, Level, SafetyConfig, Schedule};
use crate::maneuver::{Maneuver, ManeuverParams};
use crate::mission::MissionConfig;
use crate::mocap::MocapConfig;
use crate::observer::ObserverConfig;
use crate::rotors::RotorConfig;
use serde::{Deserialize, Serialize};

use crate::validate::check_ranges;
pub use crate::validate::{check_range, ConfigError};

/// Checks that `ratio` of two rates is a whole number, at least 1; else the
/// error of `key` says `what` and the rate given (`rate`).
fn check_whole_ratio(
    key: &str,
    ratio: f64,
    what: std::fmt::Arguments,
    rate: f64,
) -> Result<(), ConfigError> {
    if (ratio - ratio.round()).abs() > 1e-9 || ratio < 1.0 {
        return Err(ConfigError::Invalid {
            key: key.into(),
            reason: format!("{what} (got {rate})"),
        });
    }
    Ok(())
}

/// The dotted key (`section.key`) of the TOML line containing byte `at`, if any.
fn key_at(text: &str, at: usize) -> Option<String> {
    let start = text[..at].rfind('\n').map_or(0, |i| i + 1);
    let line = text[start..].lines().next()?;
    let key = line.split('=').next()?.trim();
    if key.is_empty() || key.starts_with('[') || !line.contains('=') {
        return None;
    }
    let section = text[..start].lines().rev().find_map(|l| {
        l.trim()
            .strip_prefix('[')
            .and_then(|l| l.strip_suffix(']'))
            .map(str::to_owned)
    });
    Some(match section {
        Some(s) => format!("{s}.{key}"),
        None => key.to_string(),
    })
}

/// How the learner's speed factor evolves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ScheduleKind {
    /// One speed `lambda` for `iterations` updates (paper Fig. 3–4; `direct` at λ = 1).
    Fixed,
    /// From `lambda_start` to `lambda_end` in steps of `lambda_step`, `iterations_per_step`
    /// updates each, corrections transferred by (29) (paper Fig. 5).
    Ramp,
}

/// `[experiment]`: the learning schedule and the loop rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExperimentConfig {
    /// Schedule kind.
    pub schedule: ScheduleKind,
    /// λ of a fixed schedule. Typical 0.5–1.
    pub lambda: f64,
    /// Updates of a fixed schedule (the summary then holds iterations 0..=iterations).
    pub iterations: u32,
    /// First λ of a ramp.
    pub lambda_start: f64,
    /// Last λ of a ramp.
    pub lambda_end: f64,
    /// λ increment of a ramp.
    pub lambda_step: f64,
    /// Updates per λ of a ramp.
    pub iterations_per_step: u32,
    /// Periods flown before the first measurement, ≥ 1.
    pub initial_settle_periods: u32,
    /// Rate of the control loop (one tick), Hz. Typical 100–1000.
    pub control_rate_hz: f64,
}

impl Default for ExperimentConfig {
    fn default() -> Self {
        Self {
            schedule: ScheduleKind::Fixed,
            lambda: 0.7,
            iterations: 22,
            lambda_start: 0.7,
            lambda_end: 1.0,
            lambda_step: 0.05,
            iterations_per_step: 8,
            initial_settle_periods: 1,
            control_rate_hz: 200.0,
        }
    }
}

impl ExperimentConfig {
    /// The learner's schedule.
    pub fn schedule(&self) -> Schedule {
        let levels = match self.schedule {
            ScheduleKind::Fixed => vec![Level {
                lambda: self.lambda,
                updates: self.iterations,
            }],
            ScheduleKind::Ramp => {
                let n = ((self.lambda_end - self.lambda_start) / self.lambda_step + 1e-9).floor()
                    as u32;
                (0..=n)
                    .map(|i| Level {
                        // Multiply, don't accumulate, so λ = 1.0 comes out exact.
                        lambda: if i == n
                            && ((self.lambda_start + n as f64 * self.lambda_step) - self.lambda_end)
                                .abs()
                                < 1e-9
                        {
                            self.lambda_end
                        } else {
                            self.lambda_start + i as f64 * self.lambda_step
                        },
                        updates: self.iterations_per_step,
                    })
                    .collect()
            }
        };
        Schedule {
            levels,
            initial_settle_periods: self.initial_settle_periods,
        }
    }

    /// Checks every field against its accepted range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_ranges!(self, "experiment", {
            lambda: 0.05, 1.5;
            iterations: 0.0, 10_000.0;
            lambda_start: 0.05, 1.5;
            lambda_end: 0.05, 1.5;
            lambda_step: 0.001, 1.0;
            iterations_per_step: 1.0, 10_000.0;
            initial_settle_periods: 1.0, 100.0;
            control_rate_hz: 10.0, 10_000.0;
        });
        if self.schedule == ScheduleKind::Ramp && self.lambda_end < self.lambda_start {
            return Err(ConfigError::Invalid {
                key: "experiment.lambda_end".into(),
                reason: format!(
                    "must not be below experiment.lambda_start = {}",
                    self.lambda_start
                ),
            });
        }
        Ok(())
    }
}

/// How the pipeline's clock runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ClockMode {
    /// Simulated time advanced by the vehicle process as fast as the pipeline goes; deterministic.
    Lockstep,
    /// Paced by the wall clock.
    RealTime,
}

/// `[launch]`: how `quad-ilc launch` composes the processes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LaunchConfig {
    /// Clock of the run.
    pub clock: ClockMode,
    /// Which process plays the vehicle: `"plant-sim"` or a hardware bridge such as `"mavlink-bridge"`.
    pub vehicle: String,
    /// Source of `mocap-feed`: `"sim"` (from the simulated vehicle) or a hardware source.
    pub mocap_source: String,
    /// iceoryx2 service-name prefix; empty: a unique one per run.
    pub prefix: String,
    /// End the run after this much experiment time even if the schedule is
    /// not done, s; 0: no limit but the schedule's own guard (twice its
    /// nominal time plus the flight phases, from the take-off). At the limit
    /// the mission leaves the maneuver and lands (on the ground it just
    /// stops); the outcome is "time limit", the results are written and the
    /// exit status is 0 — the same in both clocks and in `simulate`.
    pub max_duration_s: f64,
    /// Staleness watchdog of every stage, s: a missing input for this long is reported.
    pub stale_timeout_s: f64,
    /// Lockstep only: a stage waiting for its peer's sample of a tick (the
    /// vehicle for the command, the observer for the previous command, the
    /// controller for the learner's verdict) gives up after this much wall
    /// time, s (0.1–3600, typically 10; the learner's update of a period takes
    /// well under 1 s).
    pub lockstep_timeout_s: f64,
    /// Serve a live Foxglove WebSocket view of the run on this `host:port`
    /// (from the recorder; port 0: any free one); empty: none (default).
    /// `quad-ilc launch --live` sets `127.0.0.1:8765`: loopback, reachable
    /// from this machine only. Another interface (e.g. `0.0.0.0:8765`) only
    /// when named here.
    pub live: String,
}

impl Default for LaunchConfig {
    fn default() -> Self {
        Self {
            clock: ClockMode::Lockstep,
            vehicle: "plant-sim".into(),
            mocap_source: "sim".into(),
            prefix: String::new(),
            max_duration_s: 0.0,
            stale_timeout_s: 0.1,
            lockstep_timeout_s: 10.0,
            live: String::new(),
        }
    }
}

/// Longest prefix a run may have, characters (the node and service names
/// built from it stay well inside iceoryx2's limits).
pub const MAX_PREFIX_LEN: usize = 64;

/// Checks a run's iceoryx2 prefix (`launch.prefix`, `--prefix`): 1–64
/// characters of `A–Z a–z 0–9 . _ -`, not starting with `.` or `-` — a
/// prefix names one run, not a path (no `/`, no `..`, no spaces).
pub fn check_prefix(s: &str) -> Result<(), String> {
    let ok_char = |c: char| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-');
    let n = s.chars().count();
    if s.is_empty() {
        Err("a prefix must not be empty".into())
    } else if n > MAX_PREFIX_LEN {
        Err(format!(
            "a prefix has at most {MAX_PREFIX_LEN} characters (got {n})"
        ))
    } else if let Some(c) = s.chars().find(|&c| !ok_char(c)) {
        Err(format!(
            "{s:?}: a prefix holds only letters, digits, '.', '_' and '-' (not {c:?})"
        ))
    } else if s.starts_with(['.', '-']) {
        Err(format!("{s:?}: a prefix must not start with '.' or '-'"))
    } else {
        Ok(())
    }
}

/// `[recording]`: what `recording.mcap` holds besides the samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecordingConfig {
    /// Rate of the pose channels (`/vehicle/pose`, `/mocap/pose`,
    /// `/estimate/pose`, `/setpoint/pose`, `/nominal/pose`), Hz: they repeat
    /// positions of the samples for Foxglove's 3D panel and are written every
    /// `round(control_rate_hz / pose_rate_hz)`-th tick; at or above the control
    /// rate, every tick; 0: none. The samples themselves are always recorded
    /// at their full rate. Typical 20–200 (default 50: smooth in a viewer).
    pub pose_rate_hz: f64,
}

impl Default for RecordingConfig {
    fn default() -> Self {
        Self { pose_rate_hz: 50.0 }
    }
}

impl RecordingConfig {
    /// Every how many ticks of `control_rate_hz` a pose is written (0: never).
    pub fn pose_every(&self, control_rate_hz: f64) -> u64 {
        if self.pose_rate_hz <= 0.0 {
            0
        } else {
            (control_rate_hz / self.pose_rate_hz).round().max(1.0) as u64
        }
    }
}

/// The processes a `[scheduling]` entry may name.
pub const SCHEDULED_PROCESSES: [&str; 9] = [
    "plant-sim",
    "mavlink-bridge",
    "betaflight-bridge",
    "betaflight-sim",
    "mocap-feed",
    "observer",
    "controller",
    "learner",
    "recorder",
];

/// `[scheduling]`: where and how each process runs (both clocks; it matters
/// in real time). Each service applies its own entries as it starts.
///
/// ```toml
/// [scheduling]
/// cpus = { plant-sim = [0], mocap-feed = [0], observer = [0], controller = [0], learner = [1], recorder = [1] }
/// fifo_priority = { controller = 80, observer = 80 }
/// ```
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SchedulingConfig {
    /// Cores each process may run on, by process name (indices from 0, as
    /// `taskset` counts); a process not named runs on any core.
    pub cpus: std::collections::BTreeMap<String, Vec<usize>>,
    /// SCHED_FIFO priority (1–99) by process name; a process not named runs
    /// under the normal time-sharing scheduler. Needs CAP_SYS_NICE or an
    /// RLIMIT_RTPRIO that allows it.
    pub fifo_priority: std::collections::BTreeMap<String, u8>,
    /// Refuse to start when the system refuses an entry (false: warn in one
    /// line and run without it).
    pub required: bool,
    /// Real time: plant-sim's tick timer fires this long before each tick
    /// and the tick is spun to its grid point, µs: a tick as late as the spin
    /// (about 1 µs), not as the kernel's timer wake-up, at the price of a busy
    /// wait of lead ÷ period of a core. Below the control period; 0 (default):
    /// no spin. Typical 200 (1 kHz) – 1000 (200 Hz). plant-sim's
    /// `--pacer-lead-us` overrides it.
    pub pacer_lead_us: u64,
}

impl SchedulingConfig {
    /// Names known processes only, cores below 1024, priorities 1–99.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let names = self.cpus.keys().chain(self.fifo_priority.keys());
        for name in names {
            if !SCHEDULED_PROCESSES.contains(&name.as_str()) {
                return Err(ConfigError::Invalid {
                    key: format!("scheduling.{name}"),
                    reason: format!(
                        "unknown process (known: {})",
                        SCHEDULED_PROCESSES.join(", ")
                    ),
                });
            }
        }
        for (name, cores) in &self.cpus {
            if cores.is_empty() || cores.iter().any(|&c| c >= 1024) {
                return Err(ConfigError::Invalid {
                    key: format!("scheduling.cpus.{name}"),
                    reason: format!("must list at least one core, each below 1024 (got {cores:?})"),
                });
            }
        }
        for (name, &priority) in &self.fifo_priority {
            if !(1..=99).contains(&priority) {
                return Err(ConfigError::Invalid {
                    key: format!("scheduling.fifo_priority.{name}"),
                    reason: format!("must be within 1..=99 (got {priority})"),
                });
            }
        }
        Ok(())
    }
}

/// Reads a `kind = "file"` maneuver's samples: given its `path` key, the path
/// resolved (absolute) and the file's text, or why not (see
/// [`Config::from_toml_with`]).
pub type FileReader<'a> = &'a dyn Fn(&str) -> Result<(String, String), String>;

/// The whole configuration of an experiment.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Schedule and loop rate.
    pub experiment: ExperimentConfig,
    /// The maneuver: the paper's figure-eight (Section V-A) by default, or
    /// another kind (`kind = "circle"`, …; see `maneuver::ManeuverParams`).
    pub maneuver: ManeuverParams,
    /// The learner.
    pub learning: LearningConfig,
    /// The simulated vehicle: its `profile`'s values, overridden by the keys given.
    #[serde(deserialize_with = "crate::dynamics::deserialize_profiled")]
    pub plant: PlantConfig,
    /// The simulated motion capture.
    pub mocap: MocapConfig,
    /// The observer.
    pub observer: ObserverConfig,
    /// The feedback controller.
    pub controller: ControllerConfig,
    /// Process composition.
    pub launch: LaunchConfig,
    /// Divergence guard and bounds on corrections.
    pub safety: SafetyConfig,
    /// The PX4 offboard bridge (`launch.vehicle = "mavlink-bridge"`).
    pub mavlink: MavlinkConfig,
    /// A Betaflight flight controller or its SITL (`launch.vehicle = "betaflight-bridge"`).
    pub betaflight: BetaflightConfig,
    /// The airframe of the motor-level vehicle (`betaflight-sim`).
    pub rotors: RotorConfig,
    /// The NatNet motion-capture source (`launch.mocap_source = "natnet"`).
    pub natnet: NatNetConfig,
    /// The flight phases: take-off, hover, entry, exit, landing, abort.
    pub mission: MissionConfig,
    /// CPU affinity and real-time priority per process.
    pub scheduling: SchedulingConfig,
    /// What the recording holds besides the samples.
    pub recording: RecordingConfig,
}

impl Config {
    /// A Betaflight SITL run needs the bridge as its vehicle, real time, the
    /// full plant with the propeller model (the motor-level vehicle is made
    /// of it) and a throttle calibration equal to the simulated motors'.
    fn check_betaflight_sitl(&self) -> Result<(), ConfigError> {
        let invalid = |key: &str, reason: String| {
            Err(ConfigError::Invalid {
                key: key.into(),
                reason,
            })
        };
        if self.launch.vehicle != "betaflight-bridge" {
            return invalid(
                "launch.vehicle",
                format!(
                    "must be \"betaflight-bridge\" with betaflight.sitl (got {:?})",
                    self.launch.vehicle
                ),
            );
        }
        if self.launch.clock != ClockMode::RealTime {
            return invalid(
                "launch.clock",
                "must be \"real-time\" with betaflight.sitl (the firmware keeps the wall clock)"
                    .into(),
            );
        }
        if self.plant.model != crate::dynamics::PlantModel::Full
            || self.plant.rotor_slew_per_s <= 0.0
        {
            return invalid(
                "plant.rotor_slew_per_s",
                "betaflight.sitl needs the full plant with the propeller model (e.g. profile = \"paper\")".into(),
            );
        }
        if self.betaflight.rc == RcLink::Crsf {
            return invalid(
                "betaflight.rc",
                "must be \"udp\" or \"msp\" with betaflight.sitl (the SITL has no serial receiver)"
                    .into(),
            );
        }
        if self.betaflight.publish_state {
            return invalid(
                "betaflight.publish_state",
                "must be false with betaflight.sitl (betaflight-sim publishes the vehicle's state)"
                    .into(),
            );
        }
        if self.betaflight.thrust_max_mps2 != self.plant.thrust_max_mps2 {
            return invalid(
                "betaflight.thrust_max_mps2",
                format!(
                    "must equal plant.thrust_max_mps2 ({}) with betaflight.sitl: the simulated motors are the calibration",
                    self.plant.thrust_max_mps2
                ),
            );
        }
        Ok(())
    }

    /// The nominal path p* stays inside the flight volume `[safety]
    /// volume_min_m`–`volume_max_m` (checked at 2000 points of a period): a
    /// maneuver the vehicle would have to fly outside it is refused here,
    /// not clamped at the wall in flight.
    fn check_path_in_volume(&self, eight: &Maneuver) -> Result<(), ConfigError> {
        const POINTS: usize = 2000;
        let (lo, hi) = (self.safety.volume_min_m, self.safety.volume_max_m);
        for i in 0..POINTS {
            let p = eight
                .sample(eight.period() * i as f64 / POINTS as f64)
                .position;
            for (axis, name) in ["x", "y", "z"].iter().enumerate() {
                let v = p[axis];
                if !(v >= lo[axis] && v <= hi[axis]) {
                    return Err(ConfigError::Invalid {
                        key: "maneuver".into(),
                        reason: format!(
                            "the nominal path leaves the flight volume: {name} = {v:.3} m, outside safety.volume_min_m[{axis}]..safety.volume_max_m[{axis}] = {}..{} m",
                            lo[axis], hi[axis]
                        ),
                    });
                }
            }
        }
        Ok(())
    }

    /// Parses TOML text; `origin` names the source in errors. A `kind =
    /// "file"` maneuver is refused here: it needs [`Config::from_toml_with`].
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ConfigError> {
        Self::from_toml_with(text, origin, &|path: &str| {
            Err(format!("{path}: this caller reads no maneuver files"))
        })
    }

    /// Parses TOML text as [`Config::from_toml`], reading the samples of a
    /// `kind = "file"` maneuver with `read_file`: given the `path` key, it
    /// returns the path resolved (absolute, so that the configuration the
    /// run folder keeps still names it) and the file's text, or why not.
    pub fn from_toml_with(
        text: &str,
        origin: &str,
        read_file: FileReader<'_>,
    ) -> Result<Self, ConfigError> {
        let mut cfg: Config = toml::from_str(text).map_err(|e| {
            let at = e.span().map(|s| s.start.min(text.len()));
            // 1-based; a span starting a line belongs to that line.
            let line = at.map(|a| text[..a].matches('\n').count() + 1);
            // toml's message may span lines ("invalid table header" then
            // "duplicate key `experiment` in document root"): one line, all of it.
            let parts: Vec<&str> = e
                .message()
                .lines()
                .map(str::trim)
                .filter(|l| !l.is_empty())
                .collect();
            let mut message = if parts.is_empty() {
                "invalid".to_string()
            } else {
                parts.join(": ")
            };
            if let Some(key) = at.and_then(|a| key_at(text, a)) {
                if !message.contains(&key) {
                    message = format!("{key}: {message}");
                }
            }
            ConfigError::Parse {
                origin: match line {
                    Some(l) => format!("{origin}:{l}"),
                    None => origin.to_string(),
                },
                message,
            }
        })?;
        cfg.load_maneuver_file(read_file)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads the samples of a `kind = "file"` maneuver (see
    /// [`Config::from_toml_with`]); nothing for other kinds or when loaded.
    pub fn load_maneuver_file(&mut self, read_file: FileReader<'_>) -> Result<(), ConfigError> {
        let Some((path, true)) = self.maneuver.file() else {
            return Ok(());
        };
        let invalid = |reason: String| ConfigError::Invalid {
            key: "maneuver.path".into(),
            reason,
        };
        if path.is_empty() {
            return Err(invalid("is required for kind = \"file\"".into()));
        }
        let (resolved, text) = read_file(path).map_err(invalid)?;
        self.maneuver
            .load_file(resolved, &text)
            .map_err(|e| invalid(e.to_string().trim_start_matches("path ").to_string()))
    }

    /// Checks every section (the maneuver by designing it).
    pub fn validate(&self) -> Result<(), ConfigError> {
        let eight = Maneuver::design(&self.maneuver).map_err(|e| ConfigError::Invalid {
            key: "maneuver".into(),
            reason: e.to_string(),
        })?;
        self.experiment.validate()?;
        self.learning.validate()?;
        self.check_samples_per_period(eight.period())?;
        self.safety.validate()?;
        self.check_path_in_volume(&eight)?;
        self.plant.validate()?;
        self.mocap.validate()?;
        self.observer.validate()?;
        self.controller.validate()?;
        self.mavlink.validate()?;
        self.betaflight.validate()?;
        self.rotors.validate()?;
        if self.betaflight.sitl {
            self.check_betaflight_sitl()?;
        } else if self.launch.vehicle == "betaflight-bridge" && self.betaflight.rc == RcLink::Udp {
            return Err(ConfigError::Invalid {
                key: "betaflight.rc".into(),
                reason: "\"udp\" reaches only betaflight-sim's simulated receiver (betaflight.sitl): a flight controller needs \"msp\" or \"crsf\"".into(),
            });
        }
        self.natnet.validate()?;
        self.mission.validate()?;
        self.scheduling.validate()?;
        let period_us = 1e6 / self.experiment.control_rate_hz;
        if self.scheduling.pacer_lead_us as f64 >= period_us {
            return Err(ConfigError::Invalid {
                key: "scheduling.pacer_lead_us".into(),
                reason: format!(
                    "must be below the control period, {period_us:.0} µs (got {})",
                    self.scheduling.pacer_lead_us
                ),
            });
        }
        check_ranges!(self.recording, "recording", {
            pose_rate_hz: 0.0, 100_000.0;
        });
        check_ranges!(self.launch, "launch", {
            max_duration_s: 0.0, 1e7;
            stale_timeout_s: 0.001, 60.0;
            lockstep_timeout_s: 0.1, 3600.0;
        });
        if !self.launch.prefix.is_empty() {
            check_prefix(&self.launch.prefix).map_err(|reason| ConfigError::Invalid {
                key: "launch.prefix".into(),
                reason,
            })?;
        }
        if !self.launch.live.is_empty() && self.launch.live.parse::<std::net::SocketAddr>().is_err()
        {
            return Err(ConfigError::Invalid {
                key: "launch.live".into(),
                reason: format!(
                    "must be host:port with a numeric address, e.g. \"127.0.0.1:8765\" (got {:?})",
                    self.launch.live
                ),
            });
        }
        let control = self.experiment.control_rate_hz;
        check_whole_ratio(
            "plant.rate_hz",
            self.plant.rate_hz / control,
            format_args!("must be an integer multiple of experiment.control_rate_hz = {control}"),
            self.plant.rate_hz,
        )?;
        check_whole_ratio(
            "mocap.rate_hz",
            control / self.mocap.rate_hz,
            format_args!("must divide experiment.control_rate_hz = {control}"),
            self.mocap.rate_hz,
        )?;
        Ok(())
    }

    /// The least-squares decomposition (15)–(17) has 2N + 1 unknowns per axis: the
    /// shortest period of the schedule (the largest λ) must give at least that many
    /// samples even when it is missing the most the learner accepts
    /// (`learning.max_missing_fraction`); otherwise every period is discarded.
    fn check_samples_per_period(&self, nominal_period: f64) -> Result<(), ConfigError> {
        let fastest = self
            .experiment
            .schedule()
            .levels
            .iter()
            .map(|l| l.lambda)
            .fold(0.0, f64::max);
        let samples = (nominal_period / fastest * self.experiment.control_rate_hz).floor();
        let kept = (samples * (1.0 - self.learning.max_missing_fraction)).floor();
        let unknowns = 2 * self.learning.harmonics + 1;
        if kept < unknowns as f64 {
            return Err(ConfigError::Invalid {
                key: "experiment.control_rate_hz".into(),
                reason: format!(
                    "{} Hz gives {kept} usable samples per period at λ = {fastest} (T/λ = {:.2} s, up to {:.0} % missing), fewer than the 2N + 1 = {unknowns} unknowns of learning.harmonics = {}",
                    self.experiment.control_rate_hz,
                    nominal_period / fastest,
                    100.0 * self.learning.max_missing_fraction,
                    self.learning.harmonics
                ),
            });
        }
        Ok(())
    }

    /// The measurement chain actually simulated: ideal for the nominal plant, so
    /// that (23)–(24) can be checked exactly.
    pub fn effective_mocap(&self) -> MocapConfig {
        match self.plant.model {
            PlantModel::Nominal => self.mocap.ideal(),
            PlantModel::Full => self.mocap.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_prefix_names_one_run_not_a_path() {
        for good in ["quad-ilc", "run.2", "A_b-9", &"x".repeat(MAX_PREFIX_LEN)] {
            assert_eq!(check_prefix(good), Ok(()), "{good}");
        }
        let long = "x".repeat(MAX_PREFIX_LEN + 1);
        for bad in ["", "a b", "a/b", "../x", ".x", "-x", "é", &long] {
            let e = check_prefix(bad).unwrap_err();
            assert!(!e.contains('\n'), "{e}");
        }
        let e = Config::from_toml("[launch]\nprefix = \"a/b\"\n", "p.toml").unwrap_err();
        assert!(e.to_string().contains("launch.prefix"), "{e}");
    }

    #[test]
    fn the_pacer_lead_stays_below_the_control_period() {
        let ok = Config::from_toml("[scheduling]\npacer_lead_us = 1000\n", "l.toml").unwrap();
        assert_eq!(ok.scheduling.pacer_lead_us, 1000);
        let e = Config::from_toml("[scheduling]\npacer_lead_us = 5000\n", "l.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("scheduling.pacer_lead_us") && e.contains("5000 µs"),
            "{e}"
        );
    }

    #[test]
    fn a_duplicate_section_is_named_in_one_line() {
        let e = Config::from_toml("[experiment]\nlambda = 0.7\n[experiment]\n", "d.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("d.toml:3:") && e.contains("duplicate key `experiment`"),
            "{e}"
        );
        assert!(!e.contains('\n'), "{e}");
    }

    #[test]
    fn a_betaflight_sitl_run_is_checked_for_what_it_needs() {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../launch/betaflight-sitl.toml"
        ))
        .unwrap();
        let ok = Config::from_toml(&text, "bf.toml").unwrap();
        assert!(ok.betaflight.sitl && ok.betaflight.pids.len() == 3);
        for (from, to, key) in [
            (
                "vehicle = \"betaflight-bridge\"",
                "vehicle = \"plant-sim\"",
                "launch.vehicle",
            ),
            (
                "clock = \"real-time\"",
                "clock = \"lockstep\"",
                "launch.clock",
            ),
            (
                "profile = \"paper\"",
                "profile = \"ideal\"",
                "plant.rotor_slew_per_s",
            ),
            (
                "thrust_max_mps2 = 18.5",
                "thrust_max_mps2 = 19.0",
                "betaflight.thrust_max_mps2",
            ),
        ] {
            assert!(text.contains(from), "{from}");
            let e = Config::from_toml(&text.replace(from, to), "bf.toml")
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{to}: {e}");
        }
        for (add, key) in [
            (
                "rc = \"crsf\"\ncrsf_port = \"/dev/ttyUSB1\"",
                "betaflight.rc",
            ),
            ("publish_state = true", "betaflight.publish_state"),
        ] {
            let e = Config::from_toml(
                &text.replace("[betaflight]\n", &format!("[betaflight]\n{add}\n")),
                "bf.toml",
            )
            .unwrap_err()
            .to_string();
            assert!(e.contains(key), "{add}: {e}");
        }
        // A flight controller: no simulated receiver to send UDP frames to.
        let real = text.replace("\nsitl = true\n", "\nsitl = false\n");
        let e = Config::from_toml(&real, "bf.toml").unwrap_err().to_string();
        assert!(e.contains("betaflight.rc") && e.contains("\"msp\""), "{e}");
        let msp = real.replace(
            "[betaflight]\n",
            "[betaflight]\nrc = \"msp\"\nmsp = \"serial:/dev/ttyACM0\"\n",
        );
        assert_eq!(
            Config::from_toml(&msp, "bf.toml").unwrap().betaflight.rc,
            RcLink::Msp
        );
        let by_path = msp.replace("/dev/ttyACM0", "/dev/serial/by-path/pci-0:1.2:1.0");
        assert!(
            Config::from_toml(&by_path, "bf.toml").is_ok(),
            "colons in a device path"
        );
        // CRSF on the MSP link's own port (baud rates aside) is refused.
        let same = by_path.replace(
            "rc = \"msp\"",
            "rc = \"crsf\"\ncrsf_port = \"/dev/serial/by-path/pci-0:1.2:1.0:420000\"",
        );
        let e = Config::from_toml(&same, "bf.toml").unwrap_err().to_string();
        assert!(e.contains("must differ from the MSP link's port"), "{e}");
        let other = same.replace("pci-0:1.2:1.0:420000", "pci-0:1.3:1.0");
        assert!(Config::from_toml(&other, "bf.toml").is_ok(), "another port");
        for (bad, why) in [
            ("msp = \"serial:\"", "device is missing"),
            ("msp = \"serial:/dev/ttyACM0:12\"", "outside 1200"),
            (
                "rc = \"msp\"\nmsp_rc_rate_hz = 200\nmsp = \"serial:/dev/ttyS1:57600\"",
                "of the link's 57600 baud",
            ),
            (
                "rc = \"msp\"\nmsp_rc_rate_hz = 12\ncommand_timeout_s = 0.05",
                "between MSP RC frames",
            ),
            ("msp = \"udp:1.2.3.4:5\"", "serial:DEVICE"),
            ("rc = \"crsf\"", "betaflight.crsf_port"),
        ] {
            let e = Config::from_toml(
                &real.replace("[betaflight]\n", &format!("[betaflight]\n{bad}\n")),
                "bf.toml",
            )
            .unwrap_err()
            .to_string();
            assert!(e.contains(why), "{bad}: {e}");
        }
        let e = Config::from_toml(
            "[betaflight]
pids = [[1, 2, 3]]
",
            "p.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("betaflight.pids"), "{e}");
    }

    #[test]
    fn empty_file_is_the_default() {
        assert_eq!(Config::from_toml("", "t").unwrap(), Config::default());
    }

    #[test]
    fn unknown_key_is_rejected_with_its_name_and_line() {
        let e = Config::from_toml("[plant]\nseed = 3\nwobble = 1\n", "x.toml").unwrap_err();
        let s = e.to_string();
        assert!(s.contains("wobble") && s.starts_with("x.toml:"), "{s}");
        assert!(!s.contains('\n'));
    }

    #[test]
    fn out_of_range_names_key_and_range() {
        let e = Config::from_toml("[learning]\nharmonics = 40\n", "x").unwrap_err();
        assert!(e.to_string().contains("learning.harmonics"), "{e}");
        let e = Config::from_toml("[plant]\nrate_hz = 1500\n", "x").unwrap_err();
        assert!(e.to_string().contains("plant.rate_hz"), "{e}");
    }

    #[test]
    fn too_few_samples_per_period_for_2n_plus_1_unknowns_is_rejected() {
        // 10 Hz at λ = 1: 32 samples per 3.29 s period, 25 usable at 20 % missing,
        // fewer than the 65 unknowns of N = 32.
        let text = "[experiment]\nlambda = 1.0\ncontrol_rate_hz = 10\n[learning]\nharmonics = 32\n[plant]\nrate_hz = 1000\n[mocap]\nrate_hz = 10\n";
        let e = Config::from_toml(text, "x").unwrap_err().to_string();
        assert!(
            e.contains("experiment.control_rate_hz") && e.contains("65"),
            "{e}"
        );
        // N = 10 needs 21: 25 usable samples suffice.
        let ok = text.replace("harmonics = 32", "harmonics = 10");
        Config::from_toml(&ok, "x").unwrap();
        // The ramp's fastest level decides, not its first.
        let ramp = "[experiment]\nschedule = \"ramp\"\nlambda_start = 0.5\nlambda_end = 1.0\ncontrol_rate_hz = 10\n[learning]\nharmonics = 13\n[mocap]\nrate_hz = 10\n";
        assert!(Config::from_toml(ramp, "x").is_err());
        Config::from_toml(&ramp.replace("harmonics = 13", "harmonics = 12"), "x").unwrap();
    }

    #[test]
    fn pose_rate_gives_a_tick_stride_and_zero_turns_the_poses_off() {
        let r = |hz: f64| RecordingConfig { pose_rate_hz: hz }.pose_every(200.0);
        assert_eq!(r(50.0), 4);
        assert_eq!(r(200.0), 1);
        assert_eq!(r(1000.0), 1, "above the control rate: every tick");
        assert_eq!(r(30.0), 7, "rounded");
        assert_eq!(r(0.0), 0);
        let e = Config::from_toml("[recording]\npose_rate_hz = -1\n", "x").unwrap_err();
        assert!(e.to_string().contains("recording.pose_rate_hz"), "{e}");
    }

    #[test]
    fn lockstep_timeout_is_one_range_checked_key() {
        assert_eq!(Config::default().launch.lockstep_timeout_s, 10.0);
        let cfg = Config::from_toml("[launch]\nlockstep_timeout_s = 2.5\n", "x").unwrap();
        assert_eq!(cfg.launch.lockstep_timeout_s, 2.5);
        for bad in ["0.0", "-1.0", "1e9", "nan"] {
            let text = format!("[launch]\nlockstep_timeout_s = {bad}\n");
            let e = Config::from_toml(&text, "x").unwrap_err();
            assert!(
                e.to_string().contains("launch.lockstep_timeout_s"),
                "{bad}: {e}"
            );
        }
    }

    #[test]
    fn ramp_schedule_has_seven_levels_ending_exactly_at_one() {
        let cfg = Config::from_toml("[experiment]\nschedule = \"ramp\"\n", "x").unwrap();
        let s = cfg.experiment.schedule();
        assert_eq!(s.levels.len(), 7);
        assert_eq!(s.levels[6].lambda, 1.0);
        assert!((s.levels[1].lambda - 0.75).abs() < 1e-12);
    }
}
