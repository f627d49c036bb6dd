//! Betaflight's own firmware in the loop (issue 20): Betaflight 4.6 SITL,
//! built by `scripts/betaflight-sitl` (which `scripts/test` runs), flies the
//! motor-level vehicle `betaflight-sim`; `betaflight-bridge` commands it.
//!
//! The firmware's ports are fixed (UDP 9002–9004, TCP 5761), so these tests
//! take turns, and they run in real time with the machine to themselves.
//! Each uses its own iceoryx2 prefix and folder, bounds its time and kills
//! what it started. A missing SITL is a failure, not a skip.

use betaflight::bridge::{REST_S, STEPS, STEP_RADPS};
use betaflight::msp::{self, Msp, Status};
use quad_ilc_core::config::ClockMode;
use quad_ilc_core::msg::{Command as Cmd, VehicleLink, VehicleState};
use quad_ilc_kit::{topic_options, topics};
use quad_ilc_test_support as support;
use quad_ilc_transport::{Message, Subscriber, Topic, Transport};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};
use support::{Guard, Signal};

static ONE_SITL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The SITL binary that `scripts/betaflight-sitl` builds.
fn sitl() -> PathBuf {
    let bin = support::bin_dir()
        .parent()
        .expect("target folder")
        .join("tools/betaflight/betaflight_4.6.0_SITL");
    assert!(
        bin.is_file(),
        "{} missing: run scripts/betaflight-sitl (scripts/test does)",
        bin.display()
    );
    bin
}

/// The launch config of the project with `iterations` instead of its own.
fn sitl_config(iterations: u32) -> String {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("launch/betaflight-sitl.toml"),
    )
    .unwrap();
    assert!(
        text.contains("\niterations = 6\n"),
        "launch/betaflight-sitl.toml changed"
    );
    text.replace(
        "\niterations = 6\n",
        &format!("\niterations = {iterations}\n"),
    )
}

fn rt_subscriber<T: Message>(t: &Transport, topic: Topic<T>) -> Subscriber<T> {
    t.subscriber(topic, topic_options(topic, ClockMode::RealTime))
        .unwrap()
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap()
}

/// A `Betaflight status` line of the bridge's log with the ARM mode alone
/// (the log's fields carry colour codes between name and value).
fn reported_armed(log: &str) -> bool {
    log.lines()
        .any(|l| l.contains("Betaflight status") && l.contains("\"0x1\""))
}

#[test]
fn the_mission_flies_through_betaflight_sitl_and_the_learnt_error_falls() {
    let _turn = ONE_SITL.lock().unwrap_or_else(|e| e.into_inner());
    let _machine = support::real_time();
    sitl();
    // Launched once more if the SITL never answers (see `Bench::start`).
    let (prefix, out, mut g, lines) = {
        let launch = || {
            let (prefix, dir, cfg) = support::unique_with_config("bfmission", &sitl_config(4));
            let out = dir.join("out");
            let mut g = Guard::spawn(&mut support::launch_cmd(&cfg, &out, &prefix));
            let lines = g.stderr_lines();
            lines.wait_for("operator keys", Duration::from_secs(60));
            (prefix, out, g, lines)
        };
        started_until_ready(
            "mission",
            launch,
            |run| firmware_ready(&run.1, "logs/"),
            |run| {
                let prefix = run.0.clone();
                drop(run);
                let left = support::wait_no_processes(&prefix, Duration::from_secs(10));
                assert!(left.is_empty(), "{left:?}");
            },
        )
    };
    // Nothing arms without the operator: the mission waits in preflight.
    std::thread::sleep(Duration::from_secs(8));
    let early = std::fs::read_to_string(out.join("logs/betaflight-bridge.log")).unwrap();
    assert!(!early.contains("operator start"), "{early}");
    assert!(!reported_armed(&early), "armed before the start:\n{early}");
    let ctl = support::ctl("start", &prefix, 60);
    assert!(
        ctl.status.success(),
        "{}",
        String::from_utf8_lossy(&ctl.stderr)
    );
    let (status, _, _) = g.wait_bounded(Duration::from_secs(300));
    let rest = lines.rest().join("\n");
    assert!(status.success(), "{rest}");
    let s = summary(&out);
    assert_eq!(s["outcome"], "completed", "{rest}");
    let phases: Vec<&str> = s["phases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["name"].as_str().unwrap())
        .collect();
    for phase in ["takeoff", "entry", "learning", "exit", "land", "landed"] {
        assert!(phases.contains(&phase), "{phase} missing: {phases:?}");
    }
    let norms: Vec<f64> = s["iterations"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| {
            i["coefficient_norms_m"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .fold(0.0, f64::max)
        })
        .collect();
    eprintln!("largest coefficient norm per iteration through Betaflight SITL, m: {norms:?}");
    assert!(norms.len() >= 4, "{norms:?}");
    let (first, last) = (norms[0], *norms.last().unwrap());
    assert!(
        last < 0.1 * first && last < 0.05,
        "the error did not fall: {norms:?}"
    );
    let bridge = std::fs::read_to_string(out.join("logs/betaflight-bridge.log")).unwrap();
    assert!(bridge.contains("operator start: arming"), "{bridge}");
    assert!(
        reported_armed(&bridge),
        "Betaflight never reported armed:\n{bridge}"
    );
    assert!(bridge.contains("the mission landed: disarming"), "{bridge}");
    support::assert_clean(&prefix);
}

/// The SITL, as the launcher starts it: in `dir/betaflight-sitl` (seeded
/// with the project's settings file for MSP RC), logging to
/// `dir/betaflight-sitl.log`.
fn start_sitl(dir: &Path, prefix: &str, msp_rc: bool) -> Guard {
    let firmware_dir = dir.join("betaflight-sitl");
    std::fs::create_dir_all(&firmware_dir).unwrap();
    if msp_rc {
        quad_ilc_launcher::pipeline::seed_sitl_settings(&sitl(), &firmware_dir).unwrap();
    }
    let out = std::fs::File::create(dir.join("betaflight-sitl.log")).unwrap();
    Guard::start(
        Command::new(sitl())
            .args(["127.0.0.1", prefix])
            .current_dir(&firmware_dir)
            .stdout(out.try_clone().unwrap())
            .stderr(out),
    )
}

/// Whether the SITL came up, from the logs of betaflight-sim and the
/// bridge in `dir` (`prefix` before their names): false once either warns
/// that it did not (no motor packet, [`betaflight::sim::NO_MOTORS_WARNING`];
/// the boot grace time never ending, [`betaflight::bridge::BOOT_GRACE_WARNING`]);
/// true once the bridge reports a status whose boot grace time is over, or
/// when nothing tells within 60 s (the test then fails on its own terms).
fn firmware_ready(dir: &Path, prefix: &str) -> bool {
    let read = |name: &str| {
        std::fs::read_to_string(dir.join(format!("{prefix}{name}.log"))).unwrap_or_default()
    };
    let end = Instant::now() + Duration::from_secs(60);
    while Instant::now() < end {
        let (sim, bridge) = (read("betaflight-sim"), read("betaflight-bridge"));
        if sim.contains(betaflight::sim::NO_MOTORS_WARNING)
            || bridge.contains(betaflight::bridge::BOOT_GRACE_WARNING)
        {
            return false;
        }
        let grace_over = bridge
            .lines()
            .filter(|l| l.contains("Betaflight status"))
            // (colour codes between the field's name and its value)
            .filter_map(|l| l.split("arming_disabled").nth(1)?.split("\"0x").nth(1))
            .filter_map(|v| u32::from_str_radix(v.split('"').next()?, 16).ok())
            .any(|flags| flags & betaflight::bridge::BOOT_GRACE_FLAG == 0);
        if grace_over {
            return true;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    true
}

/// What `start` started, started once more (after `dispose` of the first)
/// if the SITL did not come up in it (`ready`); a second such start fails.
fn started_until_ready<T>(
    what: &str,
    start: impl Fn() -> T,
    ready: impl Fn(&T) -> bool,
    dispose: impl FnOnce(T),
) -> T {
    let first = start();
    if ready(&first) {
        return first;
    }
    eprintln!("the SITL did not come up: the {what} starts once more");
    dispose(first);
    let again = start();
    assert!(ready(&again), "the SITL did not come up, twice");
    again
}

/// How the bench's bridge reaches the firmware.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Wiring {
    /// MSP over TCP, RC over UDP through betaflight-sim's receiver.
    TcpUdp,
    /// MSP RC on the MSP link, over TCP: the firmware's own MSP receiver.
    TcpMsp,
    /// MSP and MSP RC over a serial port: a pseudo-terminal whose other end
    /// this test forwards to the SITL's TCP port, as a flight controller's
    /// USB port would carry them.
    SerialMsp,
}

/// MSP RC at 40 Hz: the SITL's MSP capacity (with `serial_update_rate_hz =
/// 1000`: 74–212 packets/s measured here in single bursts, once 53; 106–165
/// as the best of up to five, over the serial pty) must hold
/// it and the read-back's 20; a board's serial task at its default 100 Hz
/// holds the default 50.
const MSP_RC: &str = "rc = \"msp\"\nmsp_rc_rate_hz = 40\n";

/// The pseudo-terminal of [`Wiring::SerialMsp`] and its forwarding threads.
struct SerialCable {
    _device: serialport::TTYPort,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl SerialCable {
    /// A pty (the bridge opens `path()`) forwarded to the SITL's MSP port,
    /// connected once the firmware listens.
    fn new() -> (Self, String) {
        use serialport::SerialPort;
        use std::io::{Read, Write};
        use std::sync::atomic::{AtomicBool, Ordering};
        let (mut master, device) = serialport::TTYPort::pair().expect("a pty pair");
        let path = device.name().expect("the pty's name");
        master.set_timeout(Duration::from_millis(20)).unwrap();
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let (stop_a, stop_b) = (stop.clone(), stop.clone());
        let (tx, rx) = std::sync::mpsc::channel::<TcpStream>();
        let mut master_b = master.try_clone_native().unwrap();
        let to_fc = std::thread::spawn(move || {
            let end = Instant::now() + Duration::from_secs(60);
            let tcp = loop {
                if let Ok(s) = TcpStream::connect(("127.0.0.1", betaflight::sitl::MSP_PORT)) {
                    break s;
                }
                if stop_a.load(Ordering::Relaxed) || Instant::now() > end {
                    return;
                }
                std::thread::sleep(Duration::from_millis(100));
            };
            tcp.set_read_timeout(Some(Duration::from_millis(20)))
                .unwrap();
            tx.send(tcp.try_clone().unwrap()).unwrap();
            let mut tcp = tcp;
            let mut buf = [0u8; 512];
            while !stop_a.load(Ordering::Relaxed) {
                if let Ok(n) = master.read(&mut buf) {
                    if n > 0 && tcp.write_all(&buf[..n]).is_err() {
                        return;
                    }
                }
            }
        });
        let from_fc = std::thread::spawn(move || {
            let Ok(mut tcp) = rx.recv() else { return };
            let mut buf = [0u8; 512];
            while !stop_b.load(Ordering::Relaxed) {
                match tcp.read(&mut buf) {
                    Ok(0) => return,
                    Ok(n) => {
                        if master_b.write_all(&buf[..n]).is_err() {
                            return;
                        }
                    }
                    Err(_) => {}
                }
            }
        });
        (
            Self {
                _device: device,
                stop,
                threads: vec![to_fc, from_fc],
            },
            path,
        )
    }
}

impl Drop for SerialCable {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// SITL, betaflight-sim and betaflight-bridge (on a test pattern) started by
/// hand, each in its own process group, logging into `dir`.
struct Bench {
    prefix: String,
    dir: PathBuf,
    cfg: PathBuf,
    procs: Vec<(&'static str, Guard)>,
    _cable: Option<SerialCable>,
}

impl Bench {
    /// The bench, started once more if the SITL did not come up
    /// ([`firmware_ready`]): 3 of about 40 starts here, a fault of the
    /// SITL's start not traced (its arming stays refused for the boot grace
    /// time, its clock apparently not running; twice not one motor packet
    /// came, once one did). Said on stderr when it happens; twice fails.
    fn start(tag: &str, pattern: &str, wiring: Wiring) -> Self {
        started_until_ready(
            "bench",
            || Self::start_once(tag, pattern, wiring),
            |bench| firmware_ready(&bench.dir, ""),
            |bench| {
                eprintln!("{}", bench.logs());
                drop(bench);
            },
        )
    }

    fn start_once(tag: &str, pattern: &str, wiring: Wiring) -> Self {
        let (cable, msp) = match wiring {
            Wiring::SerialMsp => {
                let (c, path) = SerialCable::new();
                (Some(c), format!("msp = \"serial:{path}\"\n{MSP_RC}"))
            }
            Wiring::TcpMsp => (None, MSP_RC.to_string()),
            Wiring::TcpUdp => (None, String::new()),
        };
        let text = sitl_config(4).replace("[betaflight]\n", &format!("[betaflight]\n{msp}"));
        let (prefix, dir, cfg) = support::unique_with_config(tag, &text);
        let sitl = start_sitl(&dir, &prefix, wiring != Wiring::TcpUdp);
        let mut bench = Bench {
            prefix,
            dir,
            cfg,
            procs: vec![("sitl", sitl)],
            _cable: cable,
        };
        let sim = bench.service("betaflight-sim", "betaflight-sim", &[]);
        bench.procs.push(("sim", sim));
        let bridge = bench.service(
            "betaflight-bridge",
            "betaflight-bridge",
            &["--test-pattern", pattern],
        );
        bench.procs.push(("bridge", bridge));
        bench
    }

    /// The service `name` on the bench's config and prefix, logging into
    /// `log_name`.log.
    fn service(&self, name: &str, log_name: &str, extra: &[&str]) -> Guard {
        let out = std::fs::File::create(self.dir.join(format!("{log_name}.log"))).unwrap();
        Guard::start(
            Command::new(support::bin(name))
                .arg("--config")
                .arg(&self.cfg)
                .args(["--prefix", &self.prefix, "--clock", "real-time"])
                .args(extra)
                .stdout(out.try_clone().unwrap())
                .stderr(out),
        )
    }

    fn log(&self, name: &str) -> String {
        std::fs::read_to_string(self.dir.join(format!("{name}.log"))).unwrap_or_default()
    }

    fn logs(&self) -> String {
        ["betaflight-bridge", "betaflight-sim"]
            .map(|n| format!("--- {n}:\n{}", self.log(n)))
            .join("\n")
    }
}

impl Drop for Bench {
    fn drop(&mut self) {
        self.procs.clear();
        let left = support::wait_no_processes(&self.prefix, Duration::from_secs(5));
        assert!(left.is_empty() || std::thread::panicking(), "{left:?}");
    }
}

/// Roll and pitch: the rate the firmware's loop flies over a step's last
/// 150 ms (0.45 s after it began) within this fraction of the command.
/// Measured: 0.498–0.506 rad/s for 0.5 over 20 runs with UDP RC, 0.500–0.507
/// over 5 with MSP RC at 40 Hz; with the 0.4 s steps of before, 0.385–0.514,
/// the firmware's response (its clock follows betaflight-sim's packets) now
/// and then coming 0.1–0.2 s late.
const ROLL_PITCH: f64 = 0.10;
/// Yaw over its steps' last 300 ms (0.7 s after they began): its authority
/// is about 1/15 of roll's and its loop, under this tune, is still closing
/// in (0.408–0.451 rad/s for 0.5 measured).
const YAW: f64 = 0.25;

/// The rate mapping against the firmware: RC at the controller's 200 Hz.
#[test]
fn a_commanded_rate_step_is_the_rate_the_firmware_flies() {
    rate_steps(Wiring::TcpUdp);
}

/// Through the wiring of a flight controller on USB: MSP and MSP RC on one
/// serial port (a pseudo-terminal forwarded to the SITL), the firmware's own
/// MSP receiver. MSP RC comes at 40 Hz ([`MSP_RC`]): each step reaches the
/// firmware up to one frame (25 ms) later, and is judged as the UDP one.
#[test]
fn the_rate_steps_fly_over_a_serial_msp_link_with_msp_rc() {
    rate_steps(Wiring::SerialMsp);
}

fn rate_steps(wiring: Wiring) {
    let _turn = ONE_SITL.lock().unwrap_or_else(|e| e.into_inner());
    let _machine = support::real_time();
    let bench = Bench::start(
        if wiring == Wiring::SerialMsp {
            "bfserial"
        } else {
            "bfrates"
        },
        "rate-steps",
        wiring,
    );
    let t = Transport::new("rate-test", &bench.prefix).unwrap();
    let commands = rt_subscriber(&t, topics::COMMAND);
    let states = rt_subscriber(&t, topics::VEHICLE_STATE);
    let links = rt_subscriber(&t, topics::LINK);
    let (mut cmds, mut truth, mut gyro) = (
        Vec::<Cmd>::new(),
        Vec::<VehicleState>::new(),
        Vec::<VehicleLink>::new(),
    );
    let end = Instant::now() + Duration::from_secs(90);
    let mut last_cmd = Instant::now();
    while Instant::now() < end {
        let mut any = false;
        while let Some(c) = commands.try_recv().unwrap() {
            cmds.push(c);
            last_cmd = Instant::now();
            any = true;
        }
        while let Some(s) = states.try_recv().unwrap() {
            truth.push(s);
            any = true;
        }
        while let Some(l) = links.try_recv().unwrap() {
            gyro.push(l);
            any = true;
        }
        // The pattern is over once its commands have stopped for a while.
        let stepped = cmds.iter().any(|c| c.body_rates != [0.0; 3]);
        if stepped && last_cmd.elapsed() > Duration::from_millis(500) {
            break;
        }
        if !any {
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    // Each step's last 150 ms (300 ms for yaw's longer steps).
    let mut checked = 0;
    // The steps' ends from the pattern's table, counted from the first
    // command of the first step (commands may be dropped by this reader).
    let first = cmds
        .iter()
        .find(|c| c.body_rates != [0.0; 3])
        .unwrap_or_else(|| panic!("no rate step commanded:\n{}", bench.logs()))
        .header
        .publish_mono_ns;
    let mut at = first as f64;
    let steps: Vec<(u64, usize, f64, f64)> = STEPS
        .iter()
        .map(|(axis, sign, len)| {
            let end = at + len * 1e9;
            at = end + REST_S * 1e9;
            (end as u64, *axis, sign * STEP_RADPS, *len)
        })
        .collect();
    assert_eq!(steps.len(), 6, "six rate steps expected:\n{}", bench.logs());
    for (end, axis, want, len) in steps {
        let settled: u64 = if axis == 2 { 300_000_000 } else { 150_000_000 };
        let window = end - settled..end;
        let in_window = |ns: u64| window.contains(&ns);
        let actual: Vec<f64> = truth
            .iter()
            .filter(|s| in_window(s.header.publish_mono_ns))
            .map(|s| s.body_rates[axis])
            .collect();
        assert!(!actual.is_empty(), "no vehicle state in the step");
        let low = truth
            .iter()
            .filter(|s| in_window(s.header.publish_mono_ns))
            .map(|s| s.position[2])
            .fold(f64::INFINITY, f64::min);
        assert!(
            low > 0.3,
            "the open-loop climb came down to {low} m by this step"
        );
        let mean = actual.iter().sum::<f64>() / actual.len() as f64;
        let firmware: Vec<f64> = gyro
            .iter()
            .filter(|l| in_window(l.header.origin_mono_ns))
            .map(|l| l.body_rates[axis])
            .collect();
        // The whole step's response every 50 ms, for a failure's reading.
        let start = end - (len * 1e9) as u64;
        let response: Vec<f64> = truth
            .iter()
            .filter(|s| (start..end).contains(&s.header.publish_mono_ns))
            .step_by(10) // vehicle/state comes at the controller's 200 Hz
            .map(|s| s.body_rates[axis])
            .collect();
        eprintln!(
            "{wiring:?} axis {axis}: commanded {want:+.3} rad/s, vehicle {mean:+.3}, firmware gyro over MSP {firmware:+.3?}; the step every 50 ms {response:+.2?}"
        );
        // The rate the firmware's loop flies once it has settled. MSP's
        // gyro: the same, plus its 1/16.4 °/s steps and 1 °/s of slack for a
        // reading between two samples.
        let tolerance = if axis == 2 { YAW } else { ROLL_PITCH } * want.abs();
        assert!(
            (mean - want).abs() < tolerance,
            "axis {axis}: {mean} for {want} (the step every 50 ms {response:+.2?})"
        );
        for g in &firmware {
            assert!(
                (g - want).abs() < tolerance + 1f64.to_radians(),
                "axis {axis}: firmware gyro {g} for {want} ({firmware:?})"
            );
        }
        checked += firmware.len();
    }
    assert!(
        checked > 0,
        "no MSP read-back during the steps:\n{}",
        bench.logs()
    );
}

/// RC over UDP through the simulated receiver, which raises the FAILSAFE switch.
#[test]
fn killing_the_bridge_in_the_air_ends_in_betaflights_failsafe_and_a_landing() {
    kill_the_bridge_in_the_air(Wiring::TcpUdp);
}

/// MSP RC: Betaflight's own receiver declares the signal lost.
#[test]
fn killing_the_bridge_flying_on_msp_rc_ends_in_betaflights_own_rx_loss_failsafe() {
    kill_the_bridge_in_the_air(Wiring::TcpMsp);
}

fn kill_the_bridge_in_the_air(wiring: Wiring) {
    let _turn = ONE_SITL.lock().unwrap_or_else(|e| e.into_inner());
    let _machine = support::real_time();
    let mut bench = Bench::start(
        if wiring == Wiring::TcpUdp {
            "bffailsafe"
        } else {
            "bfmsprc"
        },
        "hover",
        wiring,
    );
    let t = Transport::new("failsafe-test", &bench.prefix).unwrap();
    let states = rt_subscriber(&t, topics::VEHICLE_STATE);
    let mut last = None::<VehicleState>;
    let mut next = |limit: Duration, until: &dyn Fn(&VehicleState) -> bool| -> VehicleState {
        let end = Instant::now() + limit;
        loop {
            while let Some(s) = states.try_recv().unwrap() {
                last = Some(s);
                if until(&s) {
                    return s;
                }
            }
            assert!(Instant::now() < end, "not within {limit:?}; last {last:?}");
            std::thread::sleep(Duration::from_millis(2));
        }
    };
    // Holding its height, well above the floor (stage 1 of an RX loss
    // holds the last throttle: the hover's).
    next(Duration::from_secs(60), &|s| {
        s.position[2] > 1.8 && s.velocity[2].abs() < 0.1
    });
    let bridge = bench
        .procs
        .iter()
        .position(|(n, _)| *n == "bridge")
        .unwrap();
    bench.procs[bridge].1.signal(Signal::SIGKILL);
    let killed = Instant::now();
    // The simulated receiver declares signal loss; the firmware's failsafe
    // follows. (With MSP RC the firmware itself declares it.)
    if wiring == Wiring::TcpUdp {
        next(Duration::from_secs(2), &|s| s.failsafe == 1);
    }
    let lost_after = (wiring == Wiring::TcpUdp).then(|| killed.elapsed());
    // Ask the firmware itself (the bridge's MSP connection died with it).
    let stream = (0..50)
        .find_map(|_| {
            std::thread::sleep(Duration::from_millis(100));
            TcpStream::connect(("127.0.0.1", betaflight::sitl::MSP_PORT)).ok()
        })
        .expect("the SITL's MSP port");
    stream
        .set_read_timeout(Some(Duration::from_millis(20)))
        .unwrap();
    let mut m = Msp::new(stream, Duration::from_secs(2));
    let boxes = m.request(msp::BOXIDS, &[]).unwrap();
    let bit = |id: u8| 1u32 << boxes.iter().position(|b| *b == id).expect("box");
    let (failsafe, angle) = (
        bit(betaflight::bridge::BOX_FAILSAFE),
        bit(betaflight::bridge::BOX_ANGLE),
    );
    let end = Instant::now() + Duration::from_secs(5);
    let modes = loop {
        let s = Status::parse(&m.request(msp::STATUS_EX, &[]).unwrap()).unwrap();
        if s.modes & failsafe != 0 && s.modes & angle != 0 {
            break s.modes;
        }
        assert!(
            Instant::now() < end,
            "no FAILSAFE + ANGLE: modes {:#x}",
            s.modes
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let in_failsafe = killed.elapsed();
    // The motors from here on: the failsafe landing's throttle, 0.9 g, a
    // slow descent.
    while states.try_recv().unwrap().is_some() {}
    let descending = next(Duration::from_secs(5), &|s| s.velocity[2] < -0.05);
    let landed = next(Duration::from_secs(40), &|s| s.position[2] <= 0.0);
    let q = landed.attitude;
    let up = 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]);
    eprintln!(
        "{wiring:?}: bridge killed: simulated receiver lost after {lost_after:?}, FAILSAFE + ANGLE (modes {modes:#x}) by {in_failsafe:?}, \
         descending at {:.2} m/s with thrust {:.2} m/s², landed after {:?} (body z up {up:.3})",
        descending.velocity[2],
        descending.thrust_mps2,
        killed.elapsed()
    );
    assert!(up > 0.9, "landed tilted: {q:?}");
    assert!(
        (7.5..10.5).contains(&descending.thrust_mps2),
        "failsafe thrust {}",
        descending.thrust_mps2
    );
    // The firmware keeps what the first bridge saved: a second bridge on it
    // finds every setting already its own and writes nothing.
    drop(m);
    let again = bench.service("betaflight-bridge", "betaflight-bridge-again", &[]);
    bench.procs.push(("bridge again", again));
    let end = Instant::now() + Duration::from_secs(40);
    let log = loop {
        let log = bench.log("betaflight-bridge-again");
        if log.contains("rate profile read") || log.contains("error") {
            break log;
        }
        assert!(
            Instant::now() < end,
            "the second bridge did not configure:\n{log}"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(
        log.contains(betaflight::bridge::SETTINGS_MATCH) && !log.contains("EEPROM"),
        "{log}"
    );
}

#[test]
fn a_missing_firmware_is_one_line_before_any_service_starts() {
    let _machine = support::lockstep();
    let (prefix, dir, cfg) = support::unique_with_config(
        "bfmissing",
        &sitl_config(4).replace(
            "\nsitl = true\n",
            "\nsitl = true\nsitl_binary = \"/nonexistent/betaflight_SITL\"\n",
        ),
    );
    let out = dir.join("out");
    let mut g = Guard::spawn(&mut support::launch_cmd(&cfg, &out, &prefix));
    let (status, _, stderr) = g.wait_bounded(Duration::from_secs(60));
    assert!(!status.success(), "{stderr}");
    let errors: Vec<&str> = stderr.lines().filter(|l| l.contains("error")).collect();
    assert_eq!(errors.len(), 1, "{stderr}");
    assert!(
        errors[0].contains("Betaflight SITL not found at /nonexistent/betaflight_SITL"),
        "{stderr}"
    );
    assert!(
        !out.join("logs/controller.log").exists(),
        "a service started"
    );
    support::assert_clean(&prefix);
}

/// A board whose receiver is not what `betaflight.rc` feeds: the bridge
/// asks the firmware at start-up (here the SITL, whose receiver is MSP, for
/// a CRSF link) and stops with one line naming the setting, before any RC.
#[test]
fn an_rc_link_that_does_not_match_the_firmwares_receiver_is_one_line() {
    let _turn = ONE_SITL.lock().unwrap_or_else(|e| e.into_inner());
    let _machine = support::real_time();
    use serialport::SerialPort;
    let (_adapter_end, adapter) = serialport::TTYPort::pair().expect("a pty pair");
    let path = adapter.name().unwrap();
    let text = sitl_config(4).replace(
        "\nsitl = true\n",
        &format!("\nsitl = false\nrc = \"crsf\"\ncrsf_port = \"{path}\"\n"),
    );
    let (prefix, dir, cfg) = support::unique_with_config("bfcrsf", &text);
    let _sitl = start_sitl(&dir, &prefix, false);
    let mut bridge = Guard::spawn(
        Command::new(support::bin("betaflight-bridge"))
            .arg("--config")
            .arg(&cfg)
            .args(["--prefix", &prefix, "--clock", "real-time"]),
    );
    let (status, _, stderr) = bridge.wait_bounded(Duration::from_secs(60));
    assert!(!status.success(), "{stderr}");
    let errors: Vec<&str> = stderr.lines().filter(|l| l.contains("error")).collect();
    assert_eq!(errors.len(), 1, "{stderr}");
    assert!(
        errors[0].contains("Betaflight's receiver is not serial")
            && errors[0].contains("serialrx_provider = CRSF"),
        "{stderr}"
    );
    assert!(!stderr.contains("RC frames start"), "{stderr}");
}
