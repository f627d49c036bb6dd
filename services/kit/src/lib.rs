//! What every quad-ilc service shares: the common command line, configuration
//! loading, the topic table, logging and the start-up handshake.
//!
//! A service's `main` is `service_main(name, &args.common, |kit| run(&kit, …))`
//! with `args` from [`service_args!`]: [`service_main`] parses nothing itself;
//! it starts the [`ServiceKit`] (configuration, transport, reactor, latency
//! log) and turns every failure into one line on stderr and an exit code (2
//! for a bad configuration, 1 otherwise). The service's `run` (in its library,
//! so a test can drive it) creates its ports with
//! [`ServiceKit::publisher`]/[`ServiceKit::subscriber`], waits for its
//! consumers with [`ServiceKit::wait_for_subscribers`] and loops on
//! [`ServiceKit::waiter`] until [`quad_ilc_transport::Wake::shutdown`].
#![warn(missing_docs)]

use anyhow::Context;
use quad_ilc_core::config::{ClockMode, Config, ConfigError};
use quad_ilc_transport::{
    Message, Publisher, Reactor, StopHandle, Subscriber, Topic, TopicOptions, Transport, Waiter,
};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

pub mod corrections;
pub mod latency;
pub use latency::LatencyLog;
pub use quad_ilc_transport::{shutdown_requested, signal_exit_code};
pub mod sched;

pub mod topics;

/// Settings of `topic` for a run with `clock`, from the one table ([`topics`]).
pub fn topic_options<T>(topic: Topic<T>, clock: ClockMode) -> TopicOptions {
    topics::options(topic, clock)
}

/// Command-line arguments every service accepts.
#[derive(Debug, Clone, clap::Args)]
pub struct CommonArgs {
    /// Experiment configuration (TOML); defaults apply to every missing key.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// iceoryx2 service-name prefix shared by the processes of one run
    /// (see [`parse_prefix`]).
    #[arg(long, default_value = "quad-ilc", value_parser = parse_prefix)]
    pub prefix: String,
    /// Override the configuration's `launch.clock`.
    #[arg(long, value_parser = parse_clock)]
    pub clock: Option<ClockMode>,
    /// Give up if the pipeline is not connected after this many seconds.
    #[arg(long, default_value_t = 20.0, value_parser = parse_seconds)]
    pub connect_timeout_s: f64,
    /// Before blocking, poll the inputs for up to this long, µs (latency
    /// benchmarks; burns a core while spinning). 0: purely event driven.
    #[arg(long, default_value_t = 0)]
    pub spin_us: u64,
    /// Keep per-sample receive/publish times and write them to this CSV file
    /// at shutdown (see [`LatencyLog`]; used by `quad-ilc bench`).
    #[arg(long)]
    pub latency_log: Option<PathBuf>,
}

/// A service's whole command line: [`CommonArgs`], then the service's own
/// arguments `T` ([`NoArgs`] for none). Parse it with [`service_args!`], which
/// names the command after the service's crate (name, version, description).
#[derive(Debug, Clone, clap::Parser)]
pub struct ServiceArgs<T: clap::Args> {
    /// What every service accepts.
    #[command(flatten)]
    pub common: CommonArgs,
    /// What only this service accepts.
    #[command(flatten)]
    pub own: T,
}

impl<T: clap::Args> ServiceArgs<T> {
    /// Parses the process's command line as the command `name` (its
    /// `--version` and `--help` show `version` and `about`); exits on a bad one.
    pub fn parse_as(name: &'static str, version: &'static str, about: &'static str) -> Self {
        use clap::{CommandFactory, FromArgMatches};
        let matches = Self::command()
            .name(name)
            .version(version)
            .about(about)
            .get_matches();
        Self::from_arg_matches(&matches).unwrap_or_else(|e| e.exit())
    }
}

/// Parses the command line of the calling service: [`ServiceArgs`] of the
/// given own arguments (none: [`NoArgs`]), named after the calling crate.
#[macro_export]
macro_rules! service_args {
    ($own:ty) => {
        $crate::ServiceArgs::<$own>::parse_as(
            env!("CARGO_PKG_NAME"),
            env!("CARGO_PKG_VERSION"),
            env!("CARGO_PKG_DESCRIPTION"),
        )
    };
}

/// No arguments of a service's own.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct NoArgs {}

/// `--corrections`: the learnt correction to start from (controller, learner).
#[derive(Debug, Clone, clap::Args)]
pub struct CorrectionsArgs {
    /// Start from the learnt correction in this file (a run's corrections.toml).
    #[arg(long, value_name = "FILE")]
    pub corrections: Option<PathBuf>,
}

impl CommonArgs {
    /// The spin of the main waiter (`--spin-us`).
    pub fn spin(&self) -> Duration {
        Duration::from_micros(self.spin_us)
    }

    /// The latency log asked for by `--latency-log` (inert without it).
    pub fn latency_log(&self) -> LatencyLog {
        LatencyLog::new(self.latency_log.clone())
    }
}

/// A command-line duration in seconds: a finite number, 0–1e9 (clap reports
/// anything else in one line and exits 2).
pub fn parse_seconds(s: &str) -> Result<f64, String> {
    parse_number(s, 0.0, 1e9, true, "s")
}

/// A command-line number of `unit` within `lo..=hi` (`lo` itself excluded
/// unless `with_lo`), finite: the value parser of numeric flags (clap reports
/// anything else in one line and exits 2).
pub fn parse_number(s: &str, lo: f64, hi: f64, with_lo: bool, unit: &str) -> Result<f64, String> {
    let open = if with_lo { "[" } else { "(" };
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v <= hi && (v > lo || (with_lo && v == lo)) => Ok(v),
        Ok(v) => Err(format!("must be within {open}{lo}, {hi}] {unit} (got {v})")),
        Err(_) => Err(format!("expected a number of {unit}, got {s:?}")),
    }
}

/// A run's iceoryx2 prefix from the command line (the rule of
/// [`quad_ilc_core::config::check_prefix`]); clap reports a bad one and exits 2.
pub fn parse_prefix(s: &str) -> Result<String, String> {
    quad_ilc_core::config::check_prefix(s).map(|()| s.to_owned())
}

/// A bad command-line argument found after parsing (a path that is a file
/// where a folder is needed, …): [`exit_code`] makes it exit 2, as clap's own
/// errors do.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

/// Largest configuration or corrections file read, bytes (they are a few kB;
/// the bound keeps `--config /dev/zero` from reading until memory runs out).
pub const MAX_TEXT_FILE: u64 = 4 << 20;

/// Reads the text file `path` of at most [`MAX_TEXT_FILE`] bytes.
pub fn read_text_file(path: &Path) -> std::io::Result<String> {
    use std::io::Read;
    let file = std::fs::File::open(path)?;
    if file.metadata()?.is_dir() {
        return Err(std::io::Error::new(
            std::io::ErrorKind::IsADirectory,
            "is a directory",
        ));
    }
    let mut bytes = Vec::new();
    file.take(MAX_TEXT_FILE + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > MAX_TEXT_FILE {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!(
                "larger than {} MiB: not a configuration",
                MAX_TEXT_FILE >> 20
            ),
        ));
    }
    String::from_utf8(bytes)
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::InvalidData, "not UTF-8 text"))
}

fn parse_clock(s: &str) -> Result<ClockMode, String> {
    match s {
        "lockstep" => Ok(ClockMode::Lockstep),
        "real-time" | "realtime" => Ok(ClockMode::RealTime),
        _ => Err(format!("expected lockstep or real-time, got {s}")),
    }
}

/// Reads the configuration named by `args` (or the defaults) and applies overrides.
pub fn load_config(args: &CommonArgs) -> anyhow::Result<Config> {
    let mut cfg = match &args.config {
        Some(path) => {
            let text = read_text_file(path)
                .with_context(|| format!("cannot read config {}", path.display()))?;
            config_from_text(&text, path)?
        }
        None => Config::default(),
    };
    if let Some(clock) = args.clock {
        cfg.launch.clock = clock;
    }
    Ok(cfg)
}

/// Parses the configuration text of the file `path`: a `kind = "file"`
/// maneuver's samples are read from its `path` key, relative to the
/// configuration file's folder (and kept as an absolute path).
pub fn config_from_text(text: &str, path: &Path) -> Result<Config, ConfigError> {
    let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
    Config::from_toml_with(text, &path.display().to_string(), &|name| {
        read_maneuver_file(&base, name)
    })
}

/// Reads the samples file `name` of a `kind = "file"` maneuver, relative to
/// `base`: its absolute path and its text (at most 64 MiB), or why not.
pub fn read_maneuver_file(base: &Path, name: &str) -> Result<(String, String), String> {
    const LIMIT: u64 = 64 << 20;
    let p = base.join(name);
    let abs = std::path::absolute(&p).unwrap_or(p);
    let shown = abs.display().to_string();
    let meta = std::fs::metadata(&abs).map_err(|e| format!("cannot read {shown}: {e}"))?;
    if !meta.is_file() || meta.len() > LIMIT {
        return Err(format!("{shown} is not a samples file of at most 64 MiB"));
    }
    let text = std::fs::read_to_string(&abs).map_err(|e| format!("cannot read {shown}: {e}"))?;
    Ok((shown, text))
}

/// Logs to stderr; `RUST_LOG` selects the level (default `info`).
pub fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}

/// The exit code of a failed service: 2 when a configuration or usage error
/// is in the chain, 1 otherwise.
pub fn exit_code(e: &anyhow::Error) -> u8 {
    if e.chain()
        .any(|c| c.is::<quad_ilc_core::config::ConfigError>() || c.is::<UsageError>())
    {
        2
    } else {
        1
    }
}

/// A service's `main`: starts the [`ServiceKit`] of `name` from `args` and
/// runs `body` on it. Failures become one line on stderr and exit code
/// [`exit_code`].
pub fn service_main(
    name: &'static str,
    args: &CommonArgs,
    body: impl FnOnce(ServiceKit) -> anyhow::Result<()>,
) -> ExitCode {
    init_tracing();
    match ServiceKit::start(name, args).and_then(body) {
        Ok(()) => {
            tracing::info!("{name} stopped");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("{name}: error: {e:#}");
            ExitCode::from(exit_code(&e))
        }
    }
}

/// Warns once when an input stops arriving in real time: the wake-up of a
/// missed deadline (see `Waiter::attach_with_deadline` with
/// `launch.stale_timeout_s`) logs `no <what> for <s> s`, and nothing more
/// until the input has flowed again ([`StaleWatch::fresh`]). In lockstep a
/// deadline says nothing about the input and is not reported.
#[derive(Debug)]
pub struct StaleWatch {
    what: &'static str,
    limit_s: f64,
    real_time: bool,
    reported: bool,
}

impl StaleWatch {
    /// A watch of the input `what` of the service of `kit`.
    pub fn new(what: &'static str, kit: &ServiceKit) -> Self {
        Self {
            what,
            limit_s: kit.cfg.launch.stale_timeout_s,
            real_time: kit.clock() == ClockMode::RealTime,
            reported: false,
        }
    }

    /// After a wake-up: `missed` is whether the input's deadline passed.
    pub fn check(&mut self, missed: bool) {
        if missed && self.real_time && !self.reported {
            tracing::warn!("no {} for {} s", self.what, self.limit_s);
            self.reported = true;
        }
    }

    /// The input arrived: its next outage is reported again.
    pub fn fresh(&mut self) {
        self.reported = false;
    }
}

/// What a running service is given: its configuration, its transport (one
/// iceoryx2 node), a reactor for its waiter, and the settings of the common
/// command line.
#[derive(Debug)]
pub struct ServiceKit {
    /// The process name (`plant-sim`, `observer`, …).
    pub name: &'static str,
    /// The run's configuration, command-line overrides applied.
    pub cfg: Config,
    /// The iceoryx2 node of the process.
    pub transport: Transport,
    reactor: Reactor,
    connect_timeout: Duration,
    spin: Duration,
    latency_log: Option<PathBuf>,
}

impl ServiceKit {
    /// Loads the configuration named by `args` and opens the transport.
    pub fn start(name: &'static str, args: &CommonArgs) -> anyhow::Result<Self> {
        exit_with_parent()?;
        let cfg = load_config(args)?;
        sched::apply(name, &cfg.scheduling)?;
        let mut kit = Self::new(name, cfg, &args.prefix)?;
        kit.connect_timeout = secs(args.connect_timeout_s);
        kit.spin = args.spin();
        kit.latency_log.clone_from(&args.latency_log);
        Ok(kit)
    }

    /// A kit for `cfg` on `prefix` with the command line's defaults (tests
    /// drive a service's `run` in process with it).
    pub fn new(name: &'static str, cfg: Config, prefix: &str) -> anyhow::Result<Self> {
        let transport = Transport::new(name, prefix)
            .with_context(|| format!("{name} cannot open iceoryx2 with prefix {prefix}"))?;
        let reactor = transport.reactor()?;
        Ok(Self {
            name,
            cfg,
            transport,
            reactor,
            connect_timeout: Duration::from_secs(20),
            spin: Duration::ZERO,
            latency_log: None,
        })
    }

    /// The clock of the run.
    pub fn clock(&self) -> ClockMode {
        self.cfg.launch.clock
    }

    /// How long a lockstep stage waits for its peer (`launch.lockstep_timeout_s`).
    pub fn lockstep_timeout(&self) -> Duration {
        secs(self.cfg.launch.lockstep_timeout_s)
    }

    /// A publisher on `topic` with the table's settings for this run's clock.
    pub fn publisher<T: Message>(&self, topic: Topic<T>) -> anyhow::Result<Publisher<T>> {
        Ok(self
            .transport
            .publisher(topic, topic_options(topic, self.clock()))?)
    }

    /// A subscriber on `topic` with the table's settings for this run's clock.
    pub fn subscriber<T: Message>(&self, topic: Topic<T>) -> anyhow::Result<Subscriber<T>> {
        Ok(self
            .transport
            .subscriber(topic, topic_options(topic, self.clock()))?)
    }

    /// A subscriber on `topic` for a consumer off the critical path: in real
    /// time a *polled* one (see `Transport::polled_subscriber`): no publish
    /// wakes this process or costs the publisher a notification, and the
    /// service reads it at its own cadence ([`SIDE_CADENCE`], or when its
    /// critical input wakes it). In lockstep an ordinary one, since lockstep
    /// hand-offs wait on it.
    pub fn side_subscriber<T: Message>(&self, topic: Topic<T>) -> anyhow::Result<Subscriber<T>> {
        let opts = topic_options(topic, self.clock());
        Ok(match self.clock() {
            ClockMode::Lockstep => self.transport.subscriber(topic, opts)?,
            ClockMode::RealTime => self.transport.polled_subscriber(topic, opts)?,
        })
    }

    /// The start-up handshake ([`wait_for_subscribers`]) with the
    /// `--connect-timeout-s` of the command line.
    pub fn wait_for_subscribers(&self, ports: &[(&dyn Connectable, usize)]) -> anyhow::Result<()> {
        wait_for_subscribers(ports, self.connect_timeout)
    }

    /// The service's waiter, with the `--spin-us` of the command line. One
    /// per kit: a second waiter would share the wait set with the first.
    pub fn waiter<'a>(&self) -> Waiter<'_, 'a> {
        let mut waiter = self.reactor.waiter();
        waiter.set_spin(self.spin);
        waiter
    }

    /// The latency log asked for by `--latency-log` (inert without it).
    pub fn latency_log(&self) -> LatencyLog {
        LatencyLog::new(self.latency_log.clone())
    }

    /// Stops the service's loop as SIGTERM would (see [`StopHandle`]).
    pub fn stop_handle(&self) -> StopHandle {
        self.transport.stop_handle()
    }
}

/// How often a side consumer (learner, recorder) reads its polled
/// subscribers in real time: often enough that a buffer of 64 samples holds
/// what a 1 kHz stream brings between two reads, several times over.
pub const SIDE_CADENCE: Duration = Duration::from_millis(10);

/// The pacer on which a side consumer reads its polled subscribers: every
/// [`SIDE_CADENCE`] in real time; none in lockstep, where its subscribers
/// wake it.
pub fn side_pacer(clock: ClockMode) -> anyhow::Result<Option<quad_ilc_transport::Pacer>> {
    Ok(match clock {
        ClockMode::RealTime => Some(quad_ilc_transport::Pacer::new(SIDE_CADENCE)?),
        ClockMode::Lockstep => None,
    })
}

/// Environment variable the launcher sets on every child: its own pid.
pub const PARENT_PID_ENV: &str = "QUAD_ILC_PARENT_PID";

/// A process started by the launcher (which sets [`PARENT_PID_ENV`]) asks the
/// kernel for SIGTERM when the launcher dies, so a killed or crashed launcher
/// leaves no orphaned pipeline behind; the service then shuts down as on
/// Ctrl-C. Fails if the launcher is already gone. Without the variable (a
/// service started by hand) nothing changes.
pub fn exit_with_parent() -> anyhow::Result<()> {
    let Some(pid) = std::env::var_os(PARENT_PID_ENV) else {
        return Ok(());
    };
    let pid: i32 = pid
        .to_str()
        .and_then(|p| p.parse().ok())
        .with_context(|| format!("{PARENT_PID_ENV} is not a process id"))?;
    nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGTERM)
        .context("cannot ask for the launcher's death signal")?;
    // The launcher may have died before the request: then no signal comes.
    anyhow::ensure!(
        nix::unistd::getppid().as_raw() == pid,
        "the launcher (pid {pid}) is gone"
    );
    Ok(())
}

/// The live processes of the run `prefix`, as `controller (pid 4242)`: empty
/// when no run uses it.
pub fn live_processes(prefix: &str) -> anyhow::Result<Vec<String>> {
    let nodes = quad_ilc_transport::live_nodes(prefix)
        .with_context(|| format!("cannot list the processes of prefix {prefix}"))?;
    Ok(nodes.iter().map(ToString::to_string).collect())
}

/// Opens the transport of `process` for a run with `args.prefix`.
pub fn open_transport(process: &str, args: &CommonArgs) -> anyhow::Result<Transport> {
    Transport::new(process, &args.prefix)
        .with_context(|| format!("{process} cannot open iceoryx2 with prefix {}", args.prefix))
}

/// Something whose subscribers can be counted.
pub trait Connectable {
    /// Topic name.
    fn name(&self) -> &str;
    /// Current subscriber count after connecting new ones.
    fn connected(&self) -> usize;
}

impl<T: Message> Connectable for Publisher<T> {
    fn name(&self) -> &str {
        self.topic()
    }
    fn connected(&self) -> usize {
        let _ = self.update_connections();
        self.subscriber_count()
    }
}

/// Start-up handshake: waits until each publisher has at least its number of
/// subscribers, so nothing is published before its consumers exist.
///
/// Every service creates all its ports first and then waits here, so the wait
/// cannot deadlock on a cycle. iceoryx2 has no event for a new subscriber, so
/// this one start-up step polls (every 2 ms); once running, every wake-up is
/// event driven.
pub fn wait_for_subscribers(
    ports: &[(&dyn Connectable, usize)],
    timeout: Duration,
) -> anyhow::Result<()> {
    let start = Instant::now();
    loop {
        let missing: Vec<String> = ports
            .iter()
            .filter(|(p, n)| p.connected() < *n)
            .map(|(p, n)| format!("{} ({} of {n})", p.name(), p.connected()))
            .collect();
        if missing.is_empty() {
            return Ok(());
        }
        if quad_ilc_transport::shutdown_requested() {
            anyhow::bail!("shutdown requested while waiting for subscribers");
        }
        if start.elapsed() > timeout {
            anyhow::bail!(
                "no subscribers after {:.0} s on: {}",
                timeout.as_secs_f64(),
                missing.join(", ")
            );
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Seconds as a `Duration`, saturating (NaN: zero; never panics).
pub fn secs(s: f64) -> Duration {
    if s.is_nan() {
        return Duration::ZERO;
    }
    Duration::from_secs_f64(s.clamp(0.0, 1e9))
}

#[cfg(test)]
mod seconds_tests {
    use super::*;

    #[test]
    fn seconds_on_the_command_line_are_finite_and_never_panic() {
        assert_eq!(parse_seconds("2.5"), Ok(2.5));
        assert_eq!(parse_seconds("0"), Ok(0.0));
        for bad in ["nan", "NaN", "inf", "-1", "1e12", "soon", ""] {
            assert!(parse_seconds(bad).is_err(), "{bad}");
        }
        assert_eq!(secs(f64::NAN), Duration::ZERO);
        assert_eq!(secs(-3.0), Duration::ZERO);
        assert_eq!(secs(f64::INFINITY), Duration::from_secs_f64(1e9));
    }
}
