//! `betaflight-bridge`: the controller's commands as RC channels for
//! Betaflight in acro mode, in real time.
//!
//! - **Rates**: body rates (FLU) → stick deflections through the inverse of
//!   the firmware's own rate curve ([`RateProfile`], read over MSP at
//!   start-up and checked to reach `betaflight.rate_max_dps` on every axis),
//!   so the commanded rate is the rate Betaflight tracks. Roll and pitch map
//!   straight (Betaflight's roll right and pitch nose-down are FLU's +x and
//!   +y); yaw is reversed (its stick right turns clockwise, FLU −z).
//! - **Thrust**: collective mass-normalised thrust → throttle by the
//!   calibration thrust = `thrust_max_mps2` · m², m = idle + (1 − idle) ·
//!   throttle (m the motor output, [`Throttle`]).
//! - **Arming** on an AUX channel (`betaflight.arm_channel`), high only after
//!   the operator's start (`operator/command`) and low again once the
//!   mission has landed (`mission/status`). Betaflight's own checks (throttle
//!   low, level, calibrated) still decide; the bridge never arms by itself.
//! - **RC link** (`betaflight.rc`, [`RcSink`]): UDP frames to
//!   `betaflight-sim`'s simulated receiver (SITL), `MSP_SET_RAW_RC` on the
//!   MSP link (Betaflight's receiver set to MSP: SITL, or a flight
//!   controller on USB or a UART), or CRSF frames on a serial adapter wired
//!   to the flight controller's receiver UART. The firmware's receiver mode
//!   is checked over MSP at start-up.
//! - **MSP link** (`betaflight.msp`): `tcp:HOST:PORT` (SITL) or
//!   `serial:DEVICE[:BAUD]` ([`msp::Link`]); requests and MSP RC frames share
//!   it, one whole frame per write.
//! - **Failsafe**: commands older than `betaflight.command_timeout_s` stop
//!   the RC frames: the receiver's signal loss (Betaflight's own after
//!   150 ms without MSP or CRSF frames; the simulated receiver's with UDP),
//!   then Betaflight's failsafe (configured at start-up over MSP: stage 1
//!   for `failsafe_delay_ds`, then AUTO-LAND at `failsafe_thrust_mps2`),
//!   take over.
//! - **Read-back**: a thread polls MSP (status, attitude, gyro) and the
//!   bridge publishes it as `vehicle/link` at 10 Hz (`armed`, `offboard` =
//!   armed in acro without failsafe, attitude, rates), and with
//!   `betaflight.publish_state` as `vehicle/state` at each reply (attitude
//!   and rates; position and velocity NaN, as motion capture measures them).

use crate::msp::{self, i16_at, Msp, Status};
use crate::rates::{RateProfile, PITCH, ROLL, YAW};
use crate::sitl::{RcPacket, RC_CHANNELS};
use anyhow::Context;
use quad_ilc_core::config::ClockMode;
use quad_ilc_core::hardware::{BetaflightConfig, RcLink};
use quad_ilc_core::math::Quat;
use quad_ilc_core::mission::{OperatorCommand, Phase};
use quad_ilc_core::msg::{Command, Header, VehicleLink, VehicleState};
use quad_ilc_kit::{secs, topics, ServiceKit};
use quad_ilc_transport::{mono_ns, Pacer};
use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Permanent box id of ARM.
pub const BOX_ARM: u8 = 0;
/// Permanent box id of ANGLE.
pub const BOX_ANGLE: u8 = 1;
/// Permanent box id of HORIZON.
pub const BOX_HORIZON: u8 = 2;
/// Permanent box id of FAILSAFE.
pub const BOX_FAILSAFE: u8 = 27;
/// `MSP_RAW_IMU` gyro units per °/s (SITL's `GYRO_SCALE`, and 2000 °/s-range
/// sensors such as the MPU6000's).
const GYRO_LSB_PER_DPS: f64 = 16.4;
/// `ARMING_DISABLED_ARM_SWITCH`: set whenever the switch is up while
/// another flag refuses arming.
const ARM_SWITCH_FLAG: u32 = 1 << 28;
/// `ARMING_DISABLED_BOOT_GRACE_TIME`: set for `pwr_on_arm_grace` (5 s by
/// default, at most 30 s) after the firmware booted.
pub const BOOT_GRACE_FLAG: u32 = 1 << 9;
/// How long after its first status the bridge lets the firmware refuse
/// arming for its boot grace time before it warns ([`BOOT_GRACE_WARNING`]):
/// longer than the longest grace time Betaflight allows.
pub const BOOT_GRACE_WARN_AFTER_S: f64 = 35.0;
/// The warning when the boot grace time never ends: the firmware's clock is
/// not running (seen with SITL, whose clock follows the sensor packets).
pub const BOOT_GRACE_WARNING: &str = "Betaflight still refuses arming for its boot grace time";
/// `failsafe_switch_mode` STAGE2: the switch starts the landing at once.
const SWITCH_STAGE2: u8 = 2;
/// Period of the housekeeping tick (staleness, status, a test pattern's
/// commands), s.
const TICK_S: f64 = 0.005;
/// Period of `vehicle/link`, s.
const STATUS_PERIOD_S: f64 = 0.1;

/// The throttle calibration: motor output m = idle + (1 − idle)·s for a
/// throttle s ∈ [0, 1] (Betaflight's mixer at zero PID sum), thrust =
/// `thrust_max` · m².
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Throttle {
    /// Full-motor thrust, m/s².
    pub thrust_max_mps2: f64,
    /// Motor output at zero throttle.
    pub idle: f64,
    /// Betaflight's `min_check`, µs.
    pub min_check_us: u16,
}

impl Throttle {
    /// The throttle channel, µs, for a mass-normalised thrust.
    pub fn channel(&self, thrust_mps2: f64) -> u16 {
        let m = (thrust_mps2.max(0.0) / self.thrust_max_mps2)
            .sqrt()
            .min(1.0);
        let s = ((m - self.idle) / (1.0 - self.idle)).clamp(0.0, 1.0);
        if s == 0.0 {
            return 1000;
        }
        let lo = f64::from(self.min_check_us);
        (lo + s * (2000.0 - lo)).round() as u16
    }
}

/// Channel of a stick deflection x ∈ [−1, 1], µs.
fn stick(x: f64) -> u16 {
    (1500.0 + 500.0 * x.clamp(-1.0, 1.0)).round() as u16
}

/// The RC frame for a command: AETR, then the AUX channels.
pub fn frame(
    profile: &RateProfile,
    throttle: &Throttle,
    cmd: &Command,
    arm_index: usize,
    armed: bool,
) -> RcPacket {
    let dps = cmd.body_rates.map(f64::to_degrees);
    let mut channels = [1000u16; RC_CHANNELS];
    channels[0] = stick(profile.deflection(ROLL, dps[0]));
    channels[1] = stick(profile.deflection(PITCH, dps[1]));
    channels[2] = throttle.channel(cmd.thrust_mps2);
    channels[3] = stick(profile.deflection(YAW, -dps[2]));
    channels[arm_index] = if armed { 2000 } else { 1000 };
    RcPacket {
        timestamp_us: cmd.header.publish_mono_ns / 1000,
        channels,
    }
}

/// Attitude from `MSP_ATTITUDE` (roll right, pitch nose-down, heading
/// clockwise, as Betaflight counts them) as body FLU → world (z up).
pub fn attitude(roll_ddeg: i16, pitch_ddeg: i16, heading_deg: i16) -> Quat {
    let (r, p, h) = (
        f64::from(roll_ddeg).to_radians() / 10.0,
        f64::from(pitch_ddeg).to_radians() / 10.0,
        f64::from(heading_deg).to_radians(),
    );
    Quat::from_euler_angles(r, p, -h)
}

/// What the read-back thread saw last.
#[derive(Debug, Clone, Copy, Default)]
pub struct Readback {
    /// MSP replies so far.
    pub replies: u64,
    /// When the last reply came.
    pub last_reply: Option<Instant>,
    /// CLOCK_MONOTONIC time of the attitude and gyro reply, ns (0: none yet).
    pub read_mono_ns: u64,
    /// The last `MSP_STATUS_EX`.
    pub status: Status,
    /// Attitude, body FLU → world, `[w, x, y, z]`.
    pub attitude: [f64; 4],
    /// Body rates (FLU), rad/s.
    pub rates: [f64; 3],
}

/// The firmware's read-back as `vehicle/state` (what a real vehicle's
/// bridge knows: attitude and rates; position and velocity NaN, from
/// motion capture instead), `thrust_mps2` the thrust last commanded.
pub fn vehicle_state(
    r: &Readback,
    seq: u64,
    time_s: f64,
    control_rate_hz: f64,
    thrust_mps2: f64,
    failsafe: bool,
) -> VehicleState {
    let tick = (time_s * control_rate_hz).round().max(0.0) as u64;
    let mut header = Header::new(seq, tick, time_s, f64::NAN);
    header.origin_mono_ns = r.read_mono_ns;
    VehicleState {
        header,
        position: [f64::NAN; 3],
        velocity: [f64::NAN; 3],
        attitude: r.attitude,
        body_rates: r.rates,
        thrust_mps2,
        failsafe: u32::from(failsafe),
        reserved: 0,
    }
}

/// Where the RC frames go ([`RcLink`]).
#[derive(Debug)]
pub enum RcSink {
    /// UDP to `betaflight-sim`'s simulated receiver.
    Udp(UdpSocket, u16),
    /// `MSP_SET_RAW_RC` on the MSP link: all 16 channels (Betaflight
    /// zeroes the ones a frame leaves out, and holds them at mid-stick).
    Msp(msp::FrameWriter),
    /// CRSF frames on a serial port.
    Crsf(serialport::TTYPort),
}

impl RcSink {
    /// Opens the link `bf.rc` names (the MSP link's writer for MSP RC).
    pub fn open(bf: &BetaflightConfig, link: &msp::Link) -> anyhow::Result<Self> {
        Ok(match bf.rc {
            RcLink::Udp => RcSink::Udp(UdpSocket::bind("127.0.0.1:0")?, bf.receiver_port),
            RcLink::Msp => RcSink::Msp(link.writer()),
            RcLink::Crsf => RcSink::Crsf(
                msp::open_serial(&bf.crsf_port, quad_ilc_core::hardware::CRSF_BAUD)
                    .context("the CRSF link (betaflight.crsf_port)")?,
            ),
        })
    }

    /// Sends one frame.
    pub fn send(&mut self, f: &RcPacket) -> std::io::Result<()> {
        match self {
            RcSink::Udp(socket, port) => socket
                .send_to(&f.encode(), ("127.0.0.1", *port))
                .map(|_| ()),
            RcSink::Msp(writer) => writer.send(msp::SET_RAW_RC, &msp_rc_payload(f)),
            RcSink::Crsf(port) => {
                use std::io::Write;
                port.write_all(&crate::crsf::frame(&f.channels))
            }
        }
    }
}

/// `MSP_SET_RAW_RC`'s payload: the channels, µs, little-endian.
pub fn msp_rc_payload(f: &RcPacket) -> Vec<u8> {
    f.channels.iter().flat_map(|c| c.to_le_bytes()).collect()
}

/// When RC frames go out. With no interval (UDP, CRSF): each new command's
/// frame, at once. With an interval (MSP RC, whose packets the firmware
/// reads one per serial task run): the newest frame on a grid of that
/// interval, repeated while commands are fresh, so the firmware's own
/// 150 ms RX-loss timeout never fires while the bridge still flies. Stale
/// commands ([`RcSchedule::on_stale`]) end all frames at once.
#[derive(Debug, Clone)]
pub struct RcSchedule {
    interval: Duration,
    latest: Option<RcPacket>,
    unsent: bool,
    next: Option<Instant>,
}

impl RcSchedule {
    /// A schedule sending at most every `interval` (zero: on each command).
    pub fn new(interval: Duration) -> Self {
        Self {
            interval,
            latest: None,
            unsent: false,
            next: None,
        }
    }

    /// A fresh command's frame.
    pub fn on_command(&mut self, frame: RcPacket) {
        self.latest = Some(frame);
        self.unsent = true;
    }

    /// The commands went stale: nothing more until the next command.
    pub fn on_stale(&mut self) {
        self.latest = None;
        self.unsent = false;
    }

    /// The frame to send at `now`, if one is due.
    pub fn due(&mut self, now: Instant) -> Option<RcPacket> {
        let frame = self.latest?;
        if self.interval.is_zero() {
            return std::mem::take(&mut self.unsent).then_some(frame);
        }
        if self.next.is_some_and(|n| now < n) {
            return None;
        }
        // On the grid; a wake-up later than one interval starts a new grid.
        let next = self.next.map_or(now, |n| n) + self.interval;
        self.next = Some(if next <= now {
            now + self.interval
        } else {
            next
        });
        self.unsent = false;
        Some(frame)
    }
}

/// Betaflight's `map AETR1234` as `MSP_RX_MAP` reports it: for roll,
/// pitch, yaw, throttle and AUX1–4, the receiver channel each is read from.
pub const RX_MAP_AETR1234: [u8; 8] = [0, 1, 3, 2, 4, 5, 6, 7];

/// MSP packets per second the read-back takes with MSP RC (one
/// `MSP_MULTIPLE_MSP` packet every 50 ms).
pub const READ_BACK_PACKETS_PER_S: f64 = 20.0;

/// What the bridge logs when the firmware's settings are already its own
/// (nothing is set or saved).
pub const SETTINGS_MATCH: &str = "Betaflight's settings already match the bridge's";

/// Bursts the MSP capacity check sends at most (it stops at the first that
/// shows enough).
const CAPACITY_BURSTS: usize = 5;

/// MSP packets per second the firmware handles (a burst of requests, one
/// answered per run of its serial task, `serial_update_rate_hz`): MSP RC at
/// `rc_rate_hz` needs that plus the read-back's
/// [`READ_BACK_PACKETS_PER_S`]; fewer is an error that says what to change
/// (the frames would queue in the firmware, each later than the last).
fn check_msp_throughput(m: &mut Msp<msp::Link>, rc_rate_hz: f64) -> anyhow::Result<()> {
    let needed = rc_rate_hz + READ_BACK_PACKETS_PER_S;
    // The capacity is the best of up to CAPACITY_BURSTS bursts: a burst the
    // operating system delays (the firmware's task, a USB adapter, another
    // process) measures the machine, not the firmware's serial task.
    let mut rate = 0.0f64;
    for _ in 0..CAPACITY_BURSTS {
        rate = rate.max(m.capacity(msp::ATTITUDE, 16)?);
        if rate >= needed {
            break;
        }
    }
    tracing::info!(
        packets_per_s = format!("{rate:.0}"),
        msp_rc_rate_hz = rc_rate_hz,
        "MSP capacity measured"
    );
    anyhow::ensure!(
        rate >= needed,
        "Betaflight handles {rate:.0} MSP packets/s, too few for MSP RC at betaflight.msp_rc_rate_hz = {rc_rate_hz} and the read-back (needs {needed:.0}): raise its serial task's rate (CLI: set serial_update_rate_hz = 1000, save) or lower msp_rc_rate_hz"
    );
    Ok(())
}

/// Checks that the firmware's receiver is what `rc` feeds: MSP for MSP RC,
/// serial CRSF for CRSF. (SITL's receiver is MSP until a UDP frame comes.)
fn check_receiver(m: &mut Msp<msp::Link>, rc: RcLink) -> anyhow::Result<()> {
    // The frames are AETR1234: any other channel map would fly the thrust
    // on a stick.
    let map = m.request(msp::RX_MAP, &[])?;
    anyhow::ensure!(
        map.get(..8) == Some(&RX_MAP_AETR1234[..]),
        "Betaflight's channel map is {map:?}, not AETR1234 (the order of the bridge's RC frames): set it (CLI: map AETR1234, save)"
    );
    let needed = match rc {
        RcLink::Udp => return Ok(()),
        RcLink::Msp => msp::FEATURE_RX_MSP,
        RcLink::Crsf => msp::FEATURE_RX_SERIAL,
    };
    let f = m.request(msp::FEATURE_CONFIG, &[])?;
    anyhow::ensure!(f.len() >= 4, "MSP_FEATURE_CONFIG: {} bytes", f.len());
    let features = msp::u32_at(&f, 0);
    anyhow::ensure!(
        features & needed != 0,
        "{}",
        match rc {
            RcLink::Msp => "betaflight.rc = \"msp\" but Betaflight's receiver is not MSP: set Receiver → Receiver mode \"MSP\" in the Configurator (CLI: feature RX_MSP, save)",
            _ => "betaflight.rc = \"crsf\" but Betaflight's receiver is not serial: set Receiver → Receiver mode \"Serial (via UART)\", provider CRSF, and Serial RX on the adapter's UART (CLI: feature RX_SERIAL, set serialrx_provider = CRSF, save)",
        }
    );
    if rc == RcLink::Crsf {
        let rx = m.request(msp::RX_CONFIG, &[])?;
        anyhow::ensure!(
            rx.first() == Some(&msp::SERIALRX_CRSF),
            "betaflight.rc = \"crsf\" but Betaflight's serial receiver protocol is {:?}, not CRSF (CLI: set serialrx_provider = CRSF, save)",
            rx.first()
        );
    }
    Ok(())
}

/// Sets up the firmware: mode ranges for ARM and FAILSAFE, the failsafe
/// procedure; returns its rate profile and box order.
fn configure(
    m: &mut Msp<msp::Link>,
    bf: &BetaflightConfig,
    throttle: &Throttle,
) -> anyhow::Result<(RateProfile, Vec<u8>)> {
    // The firmware answers once its scheduler runs (after its first sensor
    // packets): the first request is retried for a while.
    let deadline = Instant::now() + Duration::from_secs(30);
    let tuning = loop {
        match m.request(msp::RC_TUNING, &[]) {
            Err(msp::MspError::Timeout(..)) if Instant::now() < deadline => {
                tracing::info!("no MSP reply yet; asking again");
            }
            other => break other?,
        }
    };
    let profile = RateProfile::parse(&tuning)?;
    check_receiver(m, bf.rc)?;
    for (axis, name) in [(ROLL, "roll"), (PITCH, "pitch"), (YAW, "yaw")] {
        let max = profile.max_dps(axis);
        anyhow::ensure!(
            max >= bf.rate_max_dps,
            "Betaflight's full-stick {name} rate is {max:.0} °/s, below betaflight.rate_max_dps = {:.0}: raise its rates",
            bf.rate_max_dps
        );
    }
    let boxes = m.request(msp::BOXIDS, &[])?;
    if bf.rc == RcLink::Msp {
        check_msp_throughput(m, bf.msp_rc_rate_hz)?;
    }
    // Every setting is read, and every check made, before the first is set.
    // Each is set only where it differs, so that a board already set up is
    // not written again (its flash, and a user's saved settings, stay as
    // they are); once one is set, the save follows even if a later request
    // fails, so that what the firmware flies is what it has saved.
    let mut sets: Vec<(u8, Vec<u8>, &str)> = Vec::new();
    let ranges = m.request(msp::MODE_RANGES, &[])?;
    let links = match m.request(msp::MODE_RANGES_EXTRA, &[]) {
        Ok(b) => Some(b),
        Err(msp::MspError::Refused(_)) => None,
        Err(e) => return Err(e.into()),
    };
    for (index, id, channel, name) in [
        (0u8, BOX_ARM, bf.arm_channel, "ARM range"),
        (1, BOX_FAILSAFE, bf.failsafe_channel, "FAILSAFE range"),
    ] {
        // Slot, mode, AUX channel, the range's steps (1700–2100 µs), then
        // the logic (OR) and no link to another mode: a linked slot ignores
        // its own range.
        let range = vec![index, id, channel - 1, 32, 48, 0, 0];
        let (at, at_link) = (4 * usize::from(index), 1 + 3 * usize::from(index));
        let same_range = ranges.get(at..at + 4) == Some(&range[1..5]);
        let unlinked = links
            .as_ref()
            .is_some_and(|l| l.get(at_link..at_link + 3) == Some(&[id, 0, 0][..]));
        if !(same_range && unlinked) {
            sets.push((msp::SET_MODE_RANGE, range, name));
        }
    }
    let mut fs = m.request(msp::FAILSAFE_CONFIG, &[])?;
    anyhow::ensure!(fs.len() >= 8, "MSP_FAILSAFE_CONFIG: {} bytes", fs.len());
    let before = fs.clone();
    fs[0] = bf.failsafe_delay_ds;
    let landing = throttle.channel(bf.failsafe_thrust_mps2);
    fs[2..4].copy_from_slice(&landing.to_le_bytes());
    fs[4] = SWITCH_STAGE2;
    fs[7] = 0; // AUTO-LAND
    if fs[..8] != before[..8] {
        sets.push((msp::SET_FAILSAFE_CONFIG, fs[..8].to_vec(), "failsafe"));
    }
    // Stage 1 holds the throttle (Betaflight's default drops it to idle).
    // RX-fail channels count in Betaflight's own order: roll, pitch, yaw,
    // throttle (its channel map puts the receiver's AETR there); each is a
    // mode (1: HOLD, the last value; 2 would SET a value) and a value in µs,
    // unused in HOLD (1500 sent, as the Configurator does).
    const HOLD: [u8; 3] = [1, 0xdc, 0x05];
    let rxfail = m.request(msp::RXFAIL_CONFIG, &[])?;
    if rxfail.get(9..12) != Some(&HOLD[..]) {
        sets.push((
            msp::SET_RXFAIL_CONFIG,
            vec![3, HOLD[0], HOLD[1], HOLD[2]],
            "rx-fail throttle",
        ));
    }
    if !bf.pids.is_empty() {
        let mut pids = m.request(msp::PID, &[])?;
        anyhow::ensure!(pids.len() >= 9, "MSP_PID: {} bytes", pids.len());
        let before = pids.clone();
        for (axis, gains) in bf.pids.iter().enumerate() {
            pids[3 * axis..3 * axis + 3].copy_from_slice(gains);
        }
        if pids != before {
            sets.push((msp::SET_PID, pids, "rate-loop gains"));
        }
        tracing::info!(pids = ?bf.pids, "Betaflight rate-loop gains");
    }
    tracing::info!(
        landing_throttle_us = landing,
        "Betaflight failsafe: stage 1 holds the sticks' last throttle for {} s, then AUTO-LAND",
        f64::from(bf.failsafe_delay_ds) / 10.0
    );
    let mut changed = Vec::<&str>::new();
    let mut set_all = || -> Result<(), msp::MspError> {
        for (cmd, payload, name) in &sets {
            m.request(*cmd, payload)?;
            changed.push(name);
        }
        Ok(())
    };
    let set = set_all();
    if changed.is_empty() {
        set?;
        tracing::info!("{SETTINGS_MATCH}: not written");
    } else {
        // Saved and applied: the failsafe reads its stage 1 length only
        // when the configuration is (re)loaded, as the Configurator's Save
        // does. A flash erase may take seconds on boards with large sectors.
        let saved = m.request_within(msp::EEPROM_WRITE, &[], Duration::from_secs(10));
        set?;
        saved.context("saving the settings (MSP_EEPROM_WRITE; refused while armed)")?;
        tracing::info!(
            ?changed,
            "Betaflight settings saved and applied (MSP_EEPROM_WRITE)"
        );
    }
    Ok((profile, boxes))
}

/// The replies inside an `MSP_MULTIPLE_MSP` reply: each a size byte and
/// that many bytes; `None` if they do not add up.
pub fn split_multiple(b: &[u8]) -> Option<Vec<Vec<u8>>> {
    let (mut out, mut at) = (Vec::new(), 0);
    while at < b.len() {
        let size = b[at] as usize;
        out.push(b.get(at + 1..at + 1 + size)?.to_vec());
        at += 1 + size;
    }
    Some(out)
}

/// One read-back: status, attitude and gyro in one `MSP_MULTIPLE_MSP`
/// packet (the firmware reads one MSP packet per serial task run, shared
/// with MSP RC), or in three requests where the firmware refuses it.
fn read_back(
    m: &mut Msp<msp::Link>,
    shared: &Mutex<Readback>,
    multiple: &mut bool,
) -> Result<(), msp::MspError> {
    const PARTS: [u8; 3] = [msp::STATUS_EX, msp::ATTITUDE, msp::RAW_IMU];
    let replies = if *multiple {
        match m.request(msp::MULTIPLE_MSP, &PARTS) {
            Ok(b) => match split_multiple(&b) {
                Some(parts) if parts.len() == PARTS.len() => Some(parts),
                _ => return Err(msp::MspError::Short(msp::MULTIPLE_MSP, b.len(), 0)),
            },
            Err(msp::MspError::Refused(_)) => {
                tracing::info!("MSP_MULTIPLE_MSP refused: three requests per read-back");
                *multiple = false;
                None
            }
            Err(e) => return Err(e),
        }
    } else {
        None
    };
    let (status, att, imu) = match replies {
        Some(mut p) => (p.remove(0), p.remove(0), p.remove(0)),
        None => (
            m.request(msp::STATUS_EX, &[])?,
            m.request(msp::ATTITUDE, &[])?,
            m.request(msp::RAW_IMU, &[])?,
        ),
    };
    let status = Status::parse(&status)?;
    let read_mono_ns = mono_ns();
    if att.len() < 6 {
        return Err(msp::MspError::Short(msp::ATTITUDE, att.len(), 6));
    }
    if imu.len() < 12 {
        return Err(msp::MspError::Short(msp::RAW_IMU, imu.len(), 12));
    }
    let q = attitude(i16_at(&att, 0), i16_at(&att, 2), i16_at(&att, 4));
    // Betaflight's gyro axes are FLU-signed, in the sensor's 1/16.4 °/s.
    let rates = [6, 8, 10].map(|at| (f64::from(i16_at(&imu, at)) / GYRO_LSB_PER_DPS).to_radians());
    let mut r = shared.lock().unwrap_or_else(|e| e.into_inner());
    r.replies += 3;
    r.last_reply = Some(Instant::now());
    r.read_mono_ns = read_mono_ns;
    r.status = status;
    r.attitude = [q.w, q.i, q.j, q.k];
    r.rates = rates;
    Ok(())
}

/// Bench patterns: the bridge makes its own commands (published on
/// `command`, as the controller's would be) and arms by itself once the
/// firmware allows it. For SITL, or a real vehicle with its propellers off.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Pattern {
    /// Climb to [`HOLD_HEIGHT_M`] and hold it (with `vehicle/state`, as
    /// betaflight-sim publishes it; hover thrust open loop without), zero
    /// rates, until stopped.
    Hover,
    /// The hold of `hover`, then body-rate steps from zero of ±0.5 rad/s
    /// ([`STEPS`], each followed by [`REST_S`] at zero) on roll, pitch and
    /// yaw in turn (each axis back where it began), then the commands stop:
    /// Betaflight's failsafe lands the vehicle.
    RateSteps,
}

/// Start of the rate steps in a pattern, s after arming.
pub const STEPS_FROM_S: f64 = 3.0;
/// Height a pattern holds when the vehicle's state is known (SITL), m.
pub const HOLD_HEIGHT_M: f64 = 2.0;
/// Zero rates after each step, s.
pub const REST_S: f64 = 0.4;
/// Size of the rate steps, rad/s.
pub const STEP_RADPS: f64 = 0.5;
/// The rate steps: axis (0 roll, 1 pitch, 2 yaw), sign, length in s. Roll
/// and pitch's 0.6 s (0.3 rad of tilt) leave the firmware's loop time to
/// settle after its feed-forward overshoot (about 0.65 rad/s for 0.5) even
/// when the response comes 0.1–0.2 s late, as SITL's now and then does.
/// Yaw's are longer: its authority (the propellers' drag torque) is about
/// 1/15 of roll's on this airframe, and its loop settles slower.
pub const STEPS: [(usize, f64, f64); 6] = [
    (0, 1.0, 0.6),
    (0, -1.0, 0.6),
    (1, 1.0, 0.6),
    (1, -1.0, 0.6),
    (2, 1.0, 1.0),
    (2, -1.0, 1.0),
];

impl Pattern {
    /// The command `t` s after the firmware armed, for a vehicle at height
    /// `z` m climbing at `vz` m/s (`None`: not known, as on a bench with the
    /// propellers off: hover thrust open loop); `None` once it is over. The
    /// thrust holds [`HOLD_HEIGHT_M`] with a PD law (about 0.5 s to settle).
    pub fn command(self, t: f64, height: Option<(f64, f64)>) -> Option<Command> {
        use quad_ilc_core::math::GRAVITY;
        let thrust = match height {
            Some((z, vz)) => (GRAVITY + 16.0 * (HOLD_HEIGHT_M - z) - 8.0 * vz)
                .clamp(0.5 * GRAVITY, 1.5 * GRAVITY),
            None => GRAVITY,
        };
        let mut rates = [0.0; 3];
        if self == Pattern::RateSteps && t >= STEPS_FROM_S {
            // Each step from zero rates and back to them for REST_S (a
            // reversal would measure the firmware's feed-forward kick).
            let mut from = STEPS_FROM_S;
            let (axis, sign, _) = STEPS.iter().find(|(_, _, len)| {
                from += len + REST_S;
                t < from
            })?;
            if t < from - REST_S {
                rates[*axis] = sign * STEP_RADPS;
            }
        }
        Some(Command {
            thrust_mps2: thrust,
            body_rates: rates,
            ..Command::default()
        })
    }
}

/// Runs the bridge until shutdown; with a `pattern`, on its own commands.
pub fn run(kit: &ServiceKit, pattern: Option<Pattern>) -> anyhow::Result<()> {
    let cfg = &kit.cfg;
    let bf = cfg.betaflight.clone();
    if kit.clock() != ClockMode::RealTime {
        return Err(quad_ilc_core::config::ConfigError::Invalid {
            key: "launch.clock".into(),
            reason: "betaflight-bridge runs in real time only".into(),
        }
        .into());
    }
    anyhow::ensure!(
        cfg.controller.rate_max_dps <= bf.rate_max_dps,
        "controller.rate_max_dps = {} exceeds betaflight.rate_max_dps = {}",
        cfg.controller.rate_max_dps,
        bf.rate_max_dps
    );
    let port = msp::Link::open(&bf.msp, Duration::from_secs(30))?;
    let mut rc = RcSink::open(&bf, &port)?;
    let mut link = Msp::new(port, Duration::from_secs(2));
    let throttle = Throttle {
        thrust_max_mps2: bf.thrust_max_mps2,
        idle: bf.motor_idle,
        min_check_us: bf.rc_min_check_us,
    };
    let (profile, boxes) =
        configure(&mut link, &bf, &throttle).context("configuring Betaflight over MSP")?;
    tracing::info!(
        kind = ?profile.kind,
        roll_max_dps = profile.max_dps(ROLL),
        yaw_max_dps = profile.max_dps(YAW),
        "Betaflight rate profile read; ARM on AUX{}, FAILSAFE on AUX{}",
        bf.arm_channel,
        bf.failsafe_channel
    );
    let bit_of = |id: u8| boxes.iter().position(|b| *b == id).map(|i| 1u32 << i);
    let (arm_bit, failsafe_bit) = (bit_of(BOX_ARM), bit_of(BOX_FAILSAFE));
    let level_bits = bit_of(BOX_ANGLE).unwrap_or(0) | bit_of(BOX_HORIZON).unwrap_or(0);
    let shared = Arc::new(Mutex::new(Readback::default()));
    let stop = Arc::new(AtomicBool::new(false));
    // With MSP RC the read-back shares the firmware's MSP capacity: 20 Hz
    // (vehicle/link goes out at 10 Hz) instead of 50.
    let pause = Duration::from_millis(if bf.rc == RcLink::Msp { 50 } else { 20 });
    let reader = {
        let (shared, stop) = (shared.clone(), stop.clone());
        std::thread::Builder::new()
            .name("msp-read-back".into())
            .spawn(move || {
                let mut multiple = true;
                while !stop.load(Ordering::Relaxed) {
                    if let Err(e) = read_back(&mut link, &shared, &mut multiple) {
                        tracing::warn!("MSP read-back: {e}");
                        if matches!(e, msp::MspError::Io(_)) {
                            return;
                        }
                    }
                    std::thread::sleep(pause);
                }
            })?
    };
    let arm_index = 3 + usize::from(bf.arm_channel);
    let mut schedule = RcSchedule::new(match bf.rc {
        RcLink::Msp => secs(1.0 / bf.msp_rc_rate_hz),
        RcLink::Udp | RcLink::Crsf => Duration::ZERO,
    });

    let link_pub = kit.publisher(topics::LINK)?;
    // A real vehicle's attitude and rates as the firmware reports them (SITL:
    // betaflight-sim publishes the simulated vehicle's whole state instead).
    let state_pub = bf
        .publish_state
        .then(|| kit.publisher(topics::VEHICLE_STATE))
        .transpose()?;
    let (mut state_seq, mut state_read_ns, mut last_thrust) = (0u64, 0u64, f64::NAN);
    let commands = kit.subscriber(topics::COMMAND)?;
    let own = pattern
        .map(|_| kit.publisher(topics::COMMAND))
        .transpose()?;
    // A pattern holds its height when the vehicle's state is published.
    let states = pattern
        .map(|_| kit.side_subscriber(topics::VEHICLE_STATE))
        .transpose()?;
    let mut height = None::<(f64, f64)>;
    let operator = kit.side_subscriber(topics::OPERATOR)?;
    let mission = kit.side_subscriber(topics::MISSION_STATUS)?;
    let tick = Pacer::new(secs(TICK_S))?;
    let mut waiter = kit.waiter();
    waiter.attach(&commands)?;
    waiter.attach_pacer(&tick)?;
    let started = Instant::now();
    let mut out = VehicleLink::default();
    let (mut last_cmd, mut arm, mut stale) = (None::<Instant>, pattern.is_some(), false);
    let mut switch_up = false;
    let (mut armed_at, mut seq) = (None::<Instant>, 0u64);
    if pattern.is_some() {
        tracing::warn!(
            "test pattern {pattern:?}: arming by itself (AUX{} high)",
            bf.arm_channel
        );
    }
    let mut last_status = f64::NEG_INFINITY;
    let mut last_seen = Status::default();
    let (mut first_status_s, mut grace_warned) = (None::<f64>, false);
    let result = loop {
        let wake = waiter.wait(Duration::from_secs(1))?;
        if wake.shutdown() {
            break Ok(());
        }
        let now = Instant::now();
        while let Some(r) = operator.try_recv()? {
            if OperatorCommand::of(&r) == OperatorCommand::Start && !arm {
                tracing::warn!(
                    "operator start: arming (AUX{} up once Betaflight allows it)",
                    bf.arm_channel
                );
                arm = true;
            }
        }
        while let Some(s) = mission.try_recv()? {
            if s.phase() == Phase::Landed && arm {
                tracing::warn!("the mission landed: disarming (AUX{} low)", bf.arm_channel);
                arm = false;
            }
        }
        if let Some(states) = &states {
            while let Some(v) = states.try_recv()? {
                // A real vehicle's state (publish_state) has no position.
                if v.position[2].is_finite() && v.velocity[2].is_finite() {
                    height = Some((v.position[2], v.velocity[2]));
                }
            }
        }
        if let (Some(p), Some(own)) = (pattern, &own) {
            let r = *shared.lock().unwrap_or_else(|e| e.into_inner());
            let is_armed = arm_bit.is_some_and(|b| r.status.modes & b != 0);
            if armed_at.is_none() && is_armed {
                tracing::info!("test pattern: armed; flying it");
                armed_at = Some(now);
            }
            let cmd = match armed_at {
                None => Some(Command::default()),
                Some(at) => p.command(now.duration_since(at).as_secs_f64(), height),
            };
            if let Some(mut cmd) = cmd {
                seq += 1;
                cmd.header = Header::new(
                    seq,
                    seq,
                    now.duration_since(started).as_secs_f64(),
                    f64::NAN,
                );
                cmd.header.publish_mono_ns = mono_ns();
                own.send(&cmd)?;
            } else if arm {
                tracing::warn!("test pattern over: commands stop");
                arm = false;
            }
        }
        // The switch goes up only once Betaflight would arm (no reason to
        // refuse but the switch itself): a switch already up while it
        // refuses must be cycled before it arms.
        if arm && !switch_up {
            let r = *shared.lock().unwrap_or_else(|e| e.into_inner());
            if r.last_reply.is_some() && r.status.arming_disabled & !ARM_SWITCH_FLAG == 0 {
                tracing::info!("Betaflight ready to arm: AUX{} up", bf.arm_channel);
                switch_up = true;
            }
        }
        if !arm {
            switch_up = false;
        }
        while let Some(cmd) = commands.try_recv()? {
            if !cmd.is_finite() {
                // Never a stick position: a bad command is no command, and
                // staleness (then the failsafe) follows if no good one comes.
                tracing::warn!(
                    tick = cmd.header.tick,
                    "rejected a command with non-finite values"
                );
                continue;
            }
            if out.commands_received == 0 {
                tracing::info!("first controller command: RC frames start");
            }
            out.commands_received += 1;
            last_cmd = Some(now);
            last_thrust = cmd.thrust_mps2;
            if stale {
                tracing::warn!("commands are back: RC frames resume");
                stale = false;
            }
            schedule.on_command(frame(&profile, &throttle, &cmd, arm_index, switch_up));
        }
        if let Some(at) = last_cmd {
            if !stale && now.duration_since(at) > secs(bf.command_timeout_s) {
                stale = true;
                schedule.on_stale();
                out.failsafe_count += 1;
                tracing::warn!(
                    "commands stale for more than {} s: RC frames stopped, the receiver's and Betaflight's failsafe take over",
                    bf.command_timeout_s
                );
            }
        }
        if let Some(f) = schedule.due(now) {
            rc.send(&f)
                .with_context(|| format!("sending RC ({:?})", bf.rc))?;
            out.setpoints_sent += 1;
        }
        if reader.is_finished() {
            // The firmware's link failed (logged by the read-back): the RC
            // stops with the bridge, and the firmware's failsafe follows.
            break Err(anyhow::anyhow!(
                "the MSP link {} failed: the read-back stopped",
                bf.msp
            ));
        }
        let t = now.duration_since(started).as_secs_f64();
        if let Some(state_pub) = &state_pub {
            let r = *shared.lock().unwrap_or_else(|e| e.into_inner());
            if r.read_mono_ns != state_read_ns {
                state_read_ns = r.read_mono_ns;
                let failsafe = failsafe_bit.is_some_and(|b| r.status.modes & b != 0);
                let mut state = vehicle_state(
                    &r,
                    state_seq,
                    t,
                    cfg.experiment.control_rate_hz,
                    last_thrust,
                    failsafe,
                );
                state.header.publish_mono_ns = mono_ns();
                state_seq += 1;
                state_pub.send(&state)?;
            }
        }
        if t - last_status >= STATUS_PERIOD_S {
            last_status = t;
            let r = *shared.lock().unwrap_or_else(|e| e.into_inner());
            if r.status != last_seen {
                tracing::info!(
                    modes = format!("{:#x}", r.status.modes),
                    arming_disabled = format!("{:#x}", r.status.arming_disabled),
                    "Betaflight status"
                );
                last_seen = r.status;
            }
            if r.last_reply.is_some() {
                let since = t - *first_status_s.get_or_insert(t);
                if r.status.arming_disabled & BOOT_GRACE_FLAG != 0
                    && since > BOOT_GRACE_WARN_AFTER_S
                    && !grace_warned
                {
                    tracing::warn!(
                        "{BOOT_GRACE_WARNING} {since:.0} s after its first status (pwr_on_arm_grace is at most 30 s): its clock is not running (SITL: its clock follows betaflight-sim's sensor packets; restart it)"
                    );
                    grace_warned = true;
                }
            }
            let has = |bit: Option<u32>| bit.is_some_and(|b| r.status.modes & b != 0);
            out.header = Header::new(out.header.seq + 1, 0, t, f64::NAN);
            // Origin: when the firmware answered (attitude and gyro).
            out.header.origin_mono_ns = r.read_mono_ns;
            out.header.publish_mono_ns = mono_ns();
            out.heartbeats = r.replies;
            out.heartbeat_age_s = r
                .last_reply
                .map_or(-1.0, |l| now.duration_since(l).as_secs_f64());
            out.command_age_s = last_cmd.map_or(-1.0, |l| now.duration_since(l).as_secs_f64());
            out.attitude = r.attitude;
            out.body_rates = r.rates;
            out.custom_mode = r.status.modes;
            out.base_mode = r.status.arming_disabled;
            out.armed = u32::from(has(arm_bit));
            out.offboard =
                u32::from(has(arm_bit) && !has(failsafe_bit) && r.status.modes & level_bits == 0);
            out.state = match (last_cmd, stale) {
                (None, _) => VehicleLink::STATE_IDLE,
                (Some(_), false) => VehicleLink::STATE_STREAMING,
                (Some(_), true) => VehicleLink::STATE_FAILSAFE,
            };
            link_pub.send(&out)?;
        }
    };
    stop.store(true, Ordering::Relaxed);
    let _ = reader.join();
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    fn throttle() -> Throttle {
        Throttle {
            thrust_max_mps2: 18.5,
            idle: 0.055,
            min_check_us: 1050,
        }
    }

    #[test]
    fn thrust_maps_through_the_motor_curve_and_idle_is_zero_throttle() {
        let t = throttle();
        assert_eq!(t.channel(0.0), 1000);
        assert_eq!(t.channel(0.5 * 18.5 * 0.055 * 0.055), 1000);
        assert_eq!(t.channel(18.5), 2000);
        assert_eq!(t.channel(40.0), 2000);
        // Half motor output: a quarter of the full thrust.
        let half = t.channel(18.5 * 0.25);
        let s = (0.5 - 0.055) / (1.0 - 0.055);
        assert_eq!(half, (1050.0 + s * 950.0_f64).round() as u16);
    }

    #[test]
    fn rates_map_through_the_firmwares_curve_with_yaw_reversed() {
        let p = RateProfile::default_4_6();
        let cmd = Command {
            body_rates: [0.5, -0.3, 0.4],
            thrust_mps2: 9.81,
            ..Command::default()
        };
        let f = frame(&p, &throttle(), &cmd, 4, true);
        let back = |ch: u16, axis: usize| p.rate_dps(axis, (f64::from(ch) - 1500.0) / 500.0);
        // Within one RC step of the curve's slope.
        assert!((back(f.channels[0], ROLL) - 0.5f64.to_degrees()).abs() < 1.0);
        assert!((back(f.channels[1], PITCH) + 0.3f64.to_degrees()).abs() < 1.0);
        assert!((back(f.channels[3], YAW) + 0.4f64.to_degrees()).abs() < 1.0);
        assert!(f.channels[3] < 1500, "yaw left (FLU +z) is stick left");
        assert_eq!(f.channels[4], 2000);
        assert_eq!(frame(&p, &throttle(), &cmd, 4, false).channels[4], 1000);
    }

    #[test]
    fn an_msp_rc_frame_is_the_commands_aetr_channels_then_the_aux_channels() {
        let p = RateProfile::default_4_6();
        let cmd = Command {
            body_rates: [0.5, 0.0, 0.0],
            thrust_mps2: 18.5,
            ..Command::default()
        };
        let f = frame(&p, &throttle(), &cmd, 4, true);
        let payload = msp_rc_payload(&f);
        assert_eq!(payload.len(), 2 * RC_CHANNELS);
        let ch = |i: usize| u16::from_le_bytes([payload[2 * i], payload[2 * i + 1]]);
        assert!(ch(0) > 1500, "roll first: {}", ch(0));
        assert_eq!(
            (ch(1), ch(2), ch(3)),
            (1500, 2000, 1500),
            "pitch, throttle, yaw"
        );
        assert_eq!((ch(4), ch(5)), (2000, 1000), "AUX1 armed, AUX2 low");
    }

    fn packet(throttle: u16) -> RcPacket {
        let mut channels = [1000; RC_CHANNELS];
        channels[2] = throttle;
        RcPacket {
            timestamp_us: 0,
            channels,
        }
    }

    #[test]
    fn msp_rc_goes_out_on_its_grid_repeating_the_newest_frame_until_stale() {
        let t0 = Instant::now();
        let ms = |n: u64| t0 + Duration::from_millis(n);
        let mut s = RcSchedule::new(Duration::from_millis(20));
        assert_eq!(s.due(t0), None, "nothing before the first command");
        s.on_command(packet(1100));
        assert_eq!(s.due(ms(0)), Some(packet(1100)));
        s.on_command(packet(1200));
        s.on_command(packet(1300));
        assert_eq!(s.due(ms(5)), None, "at most every 20 ms");
        assert_eq!(s.due(ms(20)), Some(packet(1300)), "the newest");
        assert_eq!(s.due(ms(40)), Some(packet(1300)), "repeated while fresh");
        assert_eq!(s.due(ms(45)), None);
        s.on_stale();
        assert_eq!(s.due(ms(60)), None, "never after stale");
        assert_eq!(s.due(ms(200)), None);
        s.on_command(packet(1400));
        assert_eq!(s.due(ms(205)), Some(packet(1400)), "back at once");
    }

    #[test]
    fn a_multiple_msp_reply_splits_into_its_parts() {
        assert_eq!(
            split_multiple(&[2, 7, 8, 0, 1, 9]),
            Some(vec![vec![7, 8], vec![], vec![9]])
        );
        assert_eq!(split_multiple(&[3, 1]), None, "short");
    }

    #[test]
    fn udp_and_crsf_rc_send_each_new_command_once() {
        let t0 = Instant::now();
        let mut s = RcSchedule::new(Duration::ZERO);
        s.on_command(packet(1100));
        assert_eq!(s.due(t0), Some(packet(1100)));
        assert_eq!(s.due(t0), None, "not repeated");
        s.on_command(packet(1200));
        s.on_stale();
        assert_eq!(
            s.due(t0),
            None,
            "a command that went stale unsent is dropped"
        );
    }

    /// CRSF frames on a serial port (a pseudo-terminal here) arrive whole
    /// and decode to the frame's channels, as Betaflight's CRSF receiver
    /// reads them.
    #[test]
    fn crsf_rc_frames_reach_the_serial_port_with_every_channel() {
        use serialport::SerialPort;
        use std::io::Read;
        let (mut fc, adapter) = serialport::TTYPort::pair().expect("a pty pair");
        fc.set_timeout(Duration::from_millis(200)).unwrap();
        let bf = BetaflightConfig {
            rc: RcLink::Crsf,
            crsf_port: adapter.name().unwrap(),
            ..BetaflightConfig::default()
        };
        // The MSP link (not used by CRSF RC) on a port of its own.
        let (_fc_msp, msp_port) = serialport::TTYPort::pair().expect("a pty pair");
        let link = msp::Link::open(
            &format!("serial:{}", msp_port.name().unwrap()),
            Duration::ZERO,
        );
        let mut sink = RcSink::open(&bf, &link.unwrap()).unwrap();
        let mut f = RcPacket {
            timestamp_us: 0,
            channels: [1000; RC_CHANNELS],
        };
        f.channels[0] = 1600;
        f.channels[2] = 1350;
        f.channels[4] = 2000;
        sink.send(&f).unwrap();
        let mut got = [0u8; crate::crsf::FRAME];
        fc.read_exact(&mut got).unwrap();
        assert_eq!((got[0], got[2]), (0xC8, 0x16));
        let values = crate::crsf::unpack(&got[3..25].try_into().unwrap());
        for (us, v) in f.channels.iter().zip(values) {
            assert!((crate::crsf::microseconds(v) - f64::from(*us)).abs() < 0.5);
        }
    }

    #[test]
    fn a_real_vehicles_state_is_the_firmwares_attitude_and_rates_without_position() {
        let r = Readback {
            read_mono_ns: 42,
            attitude: [0.0, 1.0, 0.0, 0.0],
            rates: [0.1, -0.2, 0.3],
            ..Readback::default()
        };
        let s = vehicle_state(&r, 7, 1.0, 200.0, 9.0, true);
        assert_eq!(
            (s.header.seq, s.header.tick, s.header.origin_mono_ns),
            (7, 200, 42)
        );
        assert_eq!(s.attitude, r.attitude);
        assert_eq!(s.body_rates, r.rates);
        assert!(s.position.iter().chain(&s.velocity).all(|v| v.is_nan()));
        assert_eq!((s.thrust_mps2, s.failsafe), (9.0, 1));
    }

    #[test]
    fn msp_attitude_becomes_a_flu_quaternion() {
        // Rolled right 10°: the body's y (left) axis points up a little.
        let q = attitude(100, 0, 0);
        let left = q * quad_ilc_core::math::Vec3::y();
        assert!(left.z > 0.17 && left.z < 0.18, "{left}");
        // Pitched nose-down 10°: the nose points down.
        let nose = attitude(0, 100, 0) * quad_ilc_core::math::Vec3::x();
        assert!(nose.z < -0.17, "{nose}");
        // Heading 90° (clockwise): the nose points to world −y.
        let nose = attitude(0, 0, 90) * quad_ilc_core::math::Vec3::x();
        assert!((nose.y + 1.0).abs() < 1e-9, "{nose}");
    }
}
