//! The pipeline as a spec: which roles it has, which binary plays each and
//! with which arguments, what each subscribes to, and the staged start.
//!
//! Start-up order. Each service waits until its publishers have as many
//! subscribers as it has consumers (`wait_for_subscribers`); the recorder,
//! subscribed first, counts as one of them, so that handshake alone no longer
//! proves a consumer is there. [`start`] therefore starts the processes
//! consumers first and, after each, waits (the [`Probe`]) until its own
//! subscriptions are visible on the topics before starting the next: when a
//! process publishes its first sample, every consumer of it exists.

use crate::config::clock_name;
use crate::supervisor::{find_binary, ChildSpec, Supervisor};
use anyhow::Context;
use iceoryx2::prelude::{ipc, Node, ServiceName};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use iceoryx2::service::port_factory::PortFactory as _;
use quad_ilc_core::config::{ClockMode, Config};
use quad_ilc_kit::topics;
use quad_ilc_transport::{Message, Topic, Transport};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The roles of the pipeline, in start order (consumers first). `vehicle`
/// is played by `launch.vehicle` (plant-sim by default).
pub const ROLES: [&str; 5] = ["learner", "controller", "observer", "mocap-feed", "vehicle"];

/// Name of the Betaflight SITL firmware process.
pub const SITL_FIRMWARE: &str = "betaflight-sitl";
/// Name (and binary) of the motor-level vehicle flown by the SITL.
pub const SITL_SIM: &str = "betaflight-sim";

/// `name` on `PATH`.
fn which(name: &str) -> Option<PathBuf> {
    std::env::var_os("PATH")
        .map(|p| {
            std::env::split_paths(&p)
                .map(|d| d.join(name))
                .collect::<Vec<_>>()
        })
        .unwrap_or_default()
        .into_iter()
        .find(|p| p.is_file())
}

/// Name (and binary) of the recorder process.
pub const RECORDER: &str = "recorder";

/// Longest wait for one process to make its subscriptions.
const SUBSCRIBE_TIMEOUT: Duration = Duration::from_secs(20);

/// The arguments every service takes: the resolved config, prefix and clock.
pub fn service_args(config: &Path, prefix: &str, clock: ClockMode) -> Vec<String> {
    vec![
        "--config".to_string(),
        config.display().to_string(),
        "--prefix".to_string(),
        prefix.to_string(),
        "--clock".to_string(),
        clock_name(clock).to_string(),
    ]
}

/// One run of the pipeline, as the children to start.
#[derive(Debug, Clone)]
pub struct PipelineSpec<'a> {
    /// The resolved configuration.
    pub cfg: &'a Config,
    /// Its file (`OUT/config.toml`), absolute: every child reads it.
    pub config_file: PathBuf,
    /// iceoryx2 prefix of the run.
    pub prefix: String,
    /// Corrections file the controller and learner start from, absolute.
    pub corrections: Option<PathBuf>,
    /// Folder of the processes' logs.
    pub logs: PathBuf,
}

impl PipelineSpec<'_> {
    /// The binary playing `role`.
    pub fn binary(&self, role: &str) -> String {
        if role == "vehicle" {
            self.cfg.launch.vehicle.clone()
        } else {
            role.to_string()
        }
    }

    /// The child of `role`.
    pub fn child(&self, role: &str) -> anyhow::Result<ChildSpec> {
        let binary = self.binary(role);
        let mut argv = service_args(&self.config_file, &self.prefix, self.cfg.launch.clock);
        if role == "mocap-feed" {
            argv.extend(["--source".into(), self.cfg.launch.mocap_source.clone()]);
        }
        if let (Some(c), "learner" | "controller") = (&self.corrections, role) {
            argv.extend(["--corrections".into(), c.display().to_string()]);
        }
        let log = self.logs.join(format!("{binary}.log"));
        Ok(ChildSpec::new(&binary, find_binary(&binary)?, argv, log))
    }

    /// How many processes [`vehicle_extras`](Self::vehicle_extras) starts.
    pub fn vehicle_extra_count(&self) -> usize {
        if self.cfg.betaflight.sitl {
            2
        } else {
            0
        }
    }

    /// The processes besides the roles that the vehicle needs, started
    /// just before it (in this order) and stopped just after it: with
    /// `betaflight.sitl`, the firmware (in `out/betaflight-sitl`, where it
    /// keeps its `eeprom.bin`) and the motor-level vehicle `betaflight-sim`.
    pub fn vehicle_extras(&self, out: &Path) -> anyhow::Result<Vec<ChildSpec>> {
        if !self.cfg.betaflight.sitl {
            return Ok(Vec::new());
        }
        let firmware = match self.cfg.betaflight.sitl_binary.as_str() {
            "" => {
                let sim = find_binary(SITL_SIM)?;
                let dir = sim
                    .parent()
                    .and_then(Path::parent)
                    .unwrap_or(Path::new("."));
                dir.join("tools/betaflight/betaflight_4.6.0_SITL")
            }
            given => PathBuf::from(given),
        };
        anyhow::ensure!(
            firmware.is_file(),
            "Betaflight SITL not found at {} (build it with scripts/betaflight-sitl, or set betaflight.sitl_binary)",
            firmware.display()
        );
        // It runs in its own folder: a relative path would not hold there.
        let firmware = std::fs::canonicalize(&firmware)
            .with_context(|| format!("Betaflight SITL {}", firmware.display()))?;
        let folder = out.join(SITL_FIRMWARE);
        // Only MSP RC needs the faster serial task; UDP runs keep the
        // firmware's defaults.
        if self.cfg.betaflight.rc == quad_ilc_core::hardware::RcLink::Msp {
            seed_sitl_settings(&firmware, &folder)?;
        } else {
            std::fs::create_dir_all(&folder).with_context(|| format!("{}", folder.display()))?;
        }
        // Argument 1 is the address it sends its motor outputs to; the
        // prefix after it (ignored by the firmware) names the run's process.
        let mut argv = vec!["127.0.0.1".to_string(), self.prefix.clone()];
        let firmware = match which("stdbuf") {
            // Its log line by line (it writes with printf, to a file).
            Some(stdbuf) => {
                let mut a = vec!["-oL".to_string(), firmware.display().to_string()];
                a.append(&mut argv);
                argv = a;
                stdbuf
            }
            None => firmware,
        };
        // It dies with the launcher, as the services do (it holds fixed
        // ports: a firmware left behind would be the next run's).
        let setpriv = which("setpriv").context(
            "setpriv (util-linux) not found on PATH: the launcher needs it so that Betaflight SITL dies with it",
        )?;
        let mut a = vec!["--pdeathsig".into(), "TERM".into(), "--".into()];
        a.push(firmware.display().to_string());
        a.append(&mut argv);
        argv = a;
        let program = setpriv;
        let mut sitl = ChildSpec::new(
            SITL_FIRMWARE,
            program,
            argv,
            self.logs.join(format!("{SITL_FIRMWARE}.log")),
        );
        sitl.cwd = Some(folder);
        let sim = ChildSpec::new(
            SITL_SIM,
            find_binary(SITL_SIM)?,
            service_args(&self.config_file, &self.prefix, self.cfg.launch.clock),
            self.logs.join(format!("{SITL_SIM}.log")),
        );
        Ok(vec![sitl, sim])
    }

    /// The recorder, writing into `out` (CSV files too if `csv`); its stdout
    /// is read line by line (`ready`, `complete …`, `stopped …`).
    pub fn recorder(&self, out: &Path, csv: bool) -> anyhow::Result<ChildSpec> {
        let mut argv = service_args(&self.config_file, &self.prefix, self.cfg.launch.clock);
        argv.extend(["--out".into(), out.display().to_string()]);
        if csv {
            argv.push("--csv".into());
        }
        let log = self.logs.join(format!("{RECORDER}.log"));
        let mut spec = ChildSpec::new(RECORDER, find_binary(RECORDER)?, argv, log);
        spec.stdout_lines = true;
        Ok(spec)
    }

    /// Subscriptions `role` makes, as the subscriber counts the topics reach
    /// once it has made them (`recorder`: 1 if the recorder subscribed before).
    pub fn subscriptions(&self, role: &str, recorder: usize) -> Vec<(&'static str, usize)> {
        let r = recorder;
        match role {
            "learner" => vec![(topics::SETPOINT.name(), r + 1), (topics::PERIOD.name(), 1)],
            // The launcher subscribes to the status too.
            "controller" => vec![
                (topics::ESTIMATE.name(), r + 1),
                (topics::CORRECTION.name(), r + 1),
                (topics::LEARNER_STATUS.name(), r + 2),
            ],
            "observer" => vec![
                (topics::MOCAP.name(), r + 1),
                (topics::COMMAND.name(), r + 1),
            ],
            "mocap-feed" if self.cfg.launch.mocap_source == "sim" => {
                vec![(topics::VEHICLE_STATE.name(), r + 1)]
            }
            // The vehicle starts last: nothing it consumes is published before
            // it publishes its first state.
            _ => Vec::new(),
        }
    }
}

/// Why the staged start stopped early.
#[derive(Debug)]
pub enum StartStop {
    /// Ctrl-C (or SIGTERM) arrived.
    Interrupted,
    /// A process died or did not subscribe in time.
    Failed(anyhow::Error),
}

/// Starts the roles one by one into `supervisor`, each once the previous
/// one's subscriptions are visible. `interrupted` is asked while waiting.
pub fn start(
    spec: &PipelineSpec<'_>,
    supervisor: &mut Supervisor,
    transport: &Transport,
    recorder: usize,
    out: &Path,
    interrupted: &dyn Fn() -> bool,
) -> Result<(), StartStop> {
    let mut probe = Probe::new(transport);
    let see_logs = || format!("stopped the other processes (see {})", spec.logs.display());
    // Checked before any service starts: a missing firmware is one line.
    let mut extras = spec.vehicle_extras(out).map_err(StartStop::Failed)?;
    for role in ROLES {
        if role == "vehicle" {
            for extra in extras.drain(..) {
                supervisor.spawn(extra).map_err(StartStop::Failed)?;
            }
        }
        let child = spec.child(role).map_err(StartStop::Failed)?;
        let name = child.name.clone();
        supervisor.spawn(child).map_err(StartStop::Failed)?;
        let expect = spec.subscriptions(role, recorder);
        let started = Instant::now();
        loop {
            if interrupted() {
                return Err(StartStop::Interrupted);
            }
            if let Some(exit) = supervisor.poll() {
                return Err(StartStop::Failed(anyhow::anyhow!("{exit}; {}", see_logs())));
            }
            let missing = probe.missing(transport.node(), &expect);
            if missing.is_empty() {
                break;
            }
            if started.elapsed() > SUBSCRIBE_TIMEOUT {
                return Err(StartStop::Failed(anyhow::anyhow!(
                    "{name} did not subscribe within {} s: {}; {}",
                    SUBSCRIBE_TIMEOUT.as_secs(),
                    missing.join(", "),
                    see_logs()
                )));
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    Ok(())
}

/// Counts the subscribers of one topic without opening a port on it.
trait SubscriberCount {
    fn count(&mut self, node: &Node<ipc::Service>) -> usize;
}

struct TopicCount<T: Message> {
    name: String,
    factory: Option<PortFactory<ipc::Service, T, ()>>,
}

impl<T: Message> SubscriberCount for TopicCount<T> {
    fn count(&mut self, node: &Node<ipc::Service>) -> usize {
        if self.factory.is_none() {
            // Not created yet until a process opens it.
            self.factory = ServiceName::new(&self.name).ok().and_then(|name| {
                node.service_builder(&name)
                    .publish_subscribe::<T>()
                    .open()
                    .ok()
            });
        }
        self.factory
            .as_ref()
            .map_or(0, |f| f.dynamic_config().number_of_subscribers())
    }
}

fn topic_count<T: Message>(
    transport: &Transport,
    topic: Topic<T>,
) -> (&'static str, Box<dyn SubscriberCount>) {
    let counter = TopicCount::<T> {
        name: transport.service_name(topic.name()),
        factory: None,
    };
    (topic.name(), Box::new(counter))
}

/// The subscriber counts of the pipeline's topics, for the staged start.
pub struct Probe {
    topics: Vec<(&'static str, Box<dyn SubscriberCount>)>,
}

impl std::fmt::Debug for Probe {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let names: Vec<&str> = self.topics.iter().map(|t| t.0).collect();
        f.debug_struct("Probe").field("topics", &names).finish()
    }
}

impl Probe {
    /// Counters of every topic of the pipeline under `transport`'s prefix.
    pub fn new(transport: &Transport) -> Self {
        Self {
            topics: vec![
                topic_count(transport, topics::VEHICLE_STATE),
                topic_count(transport, topics::MOCAP),
                topic_count(transport, topics::ESTIMATE),
                topic_count(transport, topics::COMMAND),
                topic_count(transport, topics::SETPOINT),
                topic_count(transport, topics::PERIOD),
                topic_count(transport, topics::CORRECTION),
                topic_count(transport, topics::LEARNER_STATUS),
            ],
        }
    }

    /// The topics whose subscriber count is still below its expectation.
    pub fn missing(&mut self, node: &Node<ipc::Service>, expect: &[(&str, usize)]) -> Vec<String> {
        let mut out = Vec::new();
        for (topic, n) in expect {
            if let Some((_, counter)) = self.topics.iter_mut().find(|(t, _)| t == topic) {
                let have = counter.count(node);
                if have < *n {
                    out.push(format!("{topic} ({have} of {n} subscribers)"));
                }
            }
        }
        out
    }
}

/// Starts a SITL run from the project's firmware settings: the
/// `eeprom.bin` beside the binary (`scripts/betaflight-sitl` makes it:
/// Betaflight's defaults with `serial_update_rate_hz = 1000`) is copied into
/// the run's firmware folder unless one is there already; without it the
/// firmware starts from its own defaults.
pub fn seed_sitl_settings(firmware: &Path, folder: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(folder).with_context(|| format!("{}", folder.display()))?;
    let template = firmware.with_file_name("eeprom.bin");
    let target = folder.join("eeprom.bin");
    if template.is_file() && !target.exists() {
        std::fs::copy(&template, &target)
            .with_context(|| format!("copying {} to {}", template.display(), target.display()))?;
    }
    Ok(())
}
