//! Configuration of the real-hardware processes: the PX4 offboard bridge
//! (`[mavlink]`, read by `mavlink-bridge`), the Betaflight bridge and its SITL
//! (`[betaflight]`, read by `betaflight-bridge`, `betaflight-sim` and the
//! launcher) and the OptiTrack NatNet source of `mocap-feed` (`[natnet]`).
//! None is used by a plant-sim run; all have defaults, so a simulation
//! config never mentions them.
//!
//! Frames (see `docs/hardware.md`): the project's world frame is right-handed
//! with z up (ENU-like), its body frame is FLU (x forward, y left, z along the
//! thrust). PX4 uses NED and FRD; the bridge converts.

use crate::validate::{check_range, check_ranges, ConfigError};
use serde::{Deserialize, Serialize};
use std::net::Ipv4Addr;

/// What the bridge commands when controller commands go stale.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SafeMode {
    /// PX4 AUTO.LAND (`MAV_CMD_DO_SET_MODE`, main mode 4, sub mode 6): land where it is.
    Land,
    /// PX4 AUTO.LOITER (main mode 4, sub mode 3): hold position (needs a position estimate).
    Hold,
    /// PX4 POSCTL (main mode 3): position control, the pilot's sticks take over.
    Position,
}

/// Whether and how the bridge forwards the motion-capture pose to PX4's estimator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MocapForward {
    /// Not forwarded.
    Off,
    /// `ODOMETRY` (pose in `MAV_FRAME_LOCAL_FRD`, child frame `MAV_FRAME_BODY_FRD`).
    Odometry,
    /// `VISION_POSITION_ESTIMATE` (position and ZYX Euler angles, NED/FRD).
    VisionPositionEstimate,
}

/// `[mavlink]`: the link to a PX4 autopilot in offboard mode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MavlinkConfig {
    /// Connection string as the `mavlink` crate takes it: `udpin:ADDR:PORT`
    /// (listen; replies go to the last sender), `udpout:ADDR:PORT`,
    /// `udpbcast:ADDR:PORT`, `tcpin:`/`tcpout:ADDR:PORT`, or `serial:DEVICE:BAUD`
    /// (e.g. `serial:/dev/ttyACM0:921600`). PX4's onboard link sends to UDP 14540 by default.
    pub connection: String,
    /// MAVLink system id of the vehicle; messages from any other system are ignored. 1–255.
    pub target_system_id: u8,
    /// MAVLink component id of the autopilot (1: `MAV_COMP_ID_AUTOPILOT1`); others are ignored.
    pub target_component_id: u8,
    /// System id the bridge sends with (an onboard computer shares the vehicle's, as MAVROS does). 1–255.
    pub system_id: u8,
    /// Component id the bridge sends with (191: `MAV_COMP_ID_ONBOARD_COMPUTER`). 1–255.
    pub component_id: u8,
    /// Rate of the bridge's own `HEARTBEAT`, Hz. MAVLink expects 1.
    pub heartbeat_rate_hz: f64,
    /// The vehicle's link counts as lost after this long without its heartbeat, s. Typical 2–5.
    pub heartbeat_timeout_s: f64,
    /// Give up if no vehicle heartbeat arrives within this long of the start, s.
    pub connect_timeout_s: f64,
    /// Controller commands older than this are stale: streaming stops and the safe mode is commanded, s. Typical 0.05–0.2.
    pub command_timeout_s: f64,
    /// Lowest setpoint rate, Hz: a fresh command is re-sent if no newer one came
    /// within 1/rate (never a stale one). PX4 needs more than 2; at least 50 here.
    pub min_setpoint_rate_hz: f64,
    /// Normalised thrust (0..1) at which the vehicle hovers: PX4's `MPC_THR_HOVER`
    /// or its hover-thrust estimate. Maps m/s² to PX4's thrust: `hover_thrust · a / g`. Typical 0.25–0.6.
    pub hover_thrust: f64,
    /// Lowest normalised thrust sent, 0..1. Typical 0–0.1.
    pub min_thrust: f64,
    /// Highest normalised thrust sent, 0..1. Typical 0.8–1.
    pub max_thrust: f64,
    /// Setpoints must have streamed this long before an operator's `--offboard`/`--arm`
    /// is sent (PX4 wants more than 1 s of setpoints), s.
    pub offboard_warmup_s: f64,
    /// Mode commanded when commands go stale (and when the bridge stops while streaming).
    pub safe_mode: SafeMode,
    /// A command without `COMMAND_ACK` is re-sent after this long, s.
    pub command_retry_s: f64,
    /// Re-sends of an unacknowledged command before giving up (0: send once).
    pub command_retries: u32,
    /// Forward the motion-capture pose to PX4 (EKF2 external vision).
    pub forward_mocap: MocapForward,
    /// Highest rate of the forwarded pose, Hz. PX4 recommends 30–50.
    pub forward_rate_hz: f64,
}

impl Default for MavlinkConfig {
    fn default() -> Self {
        Self {
            connection: "udpin:0.0.0.0:14540".into(),
            target_system_id: 1,
            target_component_id: 1,
            system_id: 1,
            component_id: 191,
            heartbeat_rate_hz: 1.0,
            heartbeat_timeout_s: 3.0,
            connect_timeout_s: 10.0,
            command_timeout_s: 0.1,
            min_setpoint_rate_hz: 50.0,
            hover_thrust: 0.5,
            min_thrust: 0.0,
            max_thrust: 0.9,
            offboard_warmup_s: 1.5,
            safe_mode: SafeMode::Land,
            command_retry_s: 0.5,
            command_retries: 3,
            forward_mocap: MocapForward::Off,
            forward_rate_hz: 50.0,
        }
    }
}

/// How `betaflight-bridge` delivers its RC frames to the flight controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RcLink {
    /// UDP frames to `betaflight-sim`'s simulated radio receiver
    /// (`receiver_port`), which passes them on to the SITL: SITL only.
    Udp,
    /// `MSP_SET_RAW_RC` on the MSP link (`msp`): Betaflight's receiver set to
    /// MSP (Configurator: Receiver → Receiver mode "MSP"; CLI `feature
    /// RX_MSP`). Its own RX-loss detection (150 ms without a frame) starts
    /// the failsafe. For a flight controller on USB or a UART, and for SITL.
    Msp,
    /// CRSF RC frames (`RC_CHANNELS_PACKED`, 16 channels of 11 bits, 420 000
    /// baud) to a serial port (`crsf_port`), wired to a UART of the flight
    /// controller whose receiver is serial CRSF (`serialrx_provider = CRSF`):
    /// what a receiver would send it, for boards whose USB is busy with MSP.
    Crsf,
}

/// `[betaflight]`: a Betaflight flight controller in acro mode (or its SITL),
/// flown by `betaflight-bridge`; `sitl = true` lets the launcher start the
/// firmware and the motor-level vehicle `betaflight-sim` too.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BetaflightConfig {
    /// Fly Betaflight SITL: the launcher starts the firmware (in
    /// `OUT/betaflight-sitl`, its `eeprom.bin` there) and `betaflight-sim`
    /// besides `launch.vehicle = "betaflight-bridge"`.
    pub sitl: bool,
    /// The SITL binary; empty: `tools/betaflight/betaflight_4.6.0_SITL` in
    /// the build's target folder (what `scripts/betaflight-sitl` builds).
    pub sitl_binary: String,
    /// MSP link: `tcp:HOST:PORT` (SITL: `tcp:127.0.0.1:5761`) or
    /// `serial:DEVICE[:BAUD]` (a flight controller's USB port, whose baud
    /// rate does not matter, or a UART with MSP enabled on it:
    /// `serial:/dev/ttyACM0`, `serial:/dev/ttyUSB0:500000`; default 115200).
    pub msp: String,
    /// How the RC frames reach the flight controller: `"udp"` (SITL through
    /// `betaflight-sim`'s receiver), `"msp"` (MSP RC on the MSP link) or
    /// `"crsf"` (a CRSF receiver's frames on `crsf_port`).
    pub rc: RcLink,
    /// Rate of MSP RC frames (`rc = "msp"`), Hz: the newest command's frame
    /// on this grid, repeated while commands are fresh. Betaflight handles
    /// one MSP packet per run of its serial task (`serial_update_rate_hz`,
    /// 100 Hz by default), shared with the bridge's read-back (20 packets/s):
    /// the bridge measures that capacity at start-up and needs this rate
    /// plus 20 (raise `serial_update_rate_hz` on the flight controller for
    /// more).
    /// At least 1/`command_timeout_s` and 10 (Betaflight declares RX loss
    /// after 150 ms without a frame); at most 1000.
    pub msp_rc_rate_hz: f64,
    /// Serial port of `rc = "crsf"`: `DEVICE[:BAUD]` (default 420000, CRSF's
    /// rate), e.g. a USB-UART adapter wired to the flight controller's RX pad.
    pub crsf_port: String,
    /// Publish the firmware's attitude and gyro (MSP) as `vehicle/state`, as
    /// `mavlink-bridge` does for PX4 (position and velocity NaN: motion
    /// capture measures those). Off with SITL, where `betaflight-sim`
    /// publishes the simulated vehicle's full state there.
    pub publish_state: bool,
    /// UDP port on which `betaflight-sim` plays the vehicle's radio receiver
    /// (the bridge sends its RC frames here with `rc = "udp"`; 1024–65535).
    pub receiver_port: u16,
    /// The simulated receiver declares signal loss after this long without
    /// a frame, s (a real receiver's failsafe timeout: 0.1–1). SITL's own
    /// UDP receiver never does, so `betaflight-sim` then raises Betaflight's
    /// FAILSAFE switch (`failsafe_channel`).
    pub receiver_timeout_s: f64,
    /// Controller commands older than this make the bridge stop sending RC,
    /// s: the receiver's failsafe, then Betaflight's, take over. 0.02–2.
    pub command_timeout_s: f64,
    /// AUX channel (1-based: 1 = channel 5) whose high position arms.
    pub arm_channel: u8,
    /// AUX channel of Betaflight's FAILSAFE mode (the simulated receiver's
    /// signal-loss output; a real receiver uses its own failsafe instead).
    pub failsafe_channel: u8,
    /// Full-motor mass-normalised thrust of the vehicle, m/s² (a thrust-stand
    /// measurement; `betaflight-sim`: `plant.thrust_max_mps2`). 10–200.
    pub thrust_max_mps2: f64,
    /// Betaflight's motor output at zero throttle, armed, 0–1 (its
    /// `dshot_idle_value` ÷ 10000: 0.055 by default).
    pub motor_idle: f64,
    /// Betaflight's `min_check`, µs: throttle at or below it is zero throttle.
    pub rc_min_check_us: u16,
    /// Thrust of Betaflight's failsafe landing (stage 2), m/s²: set as its
    /// `failsafe_throttle` through the throttle calibration; a little below
    /// hover (0.9 g), so the landing descends. Stage 1 holds the last
    /// throttle (its throttle channel's RX-fail mode set to HOLD).
    pub failsafe_thrust_mps2: f64,
    /// Betaflight's failsafe stage 1 length, 0.1 s (`failsafe_delay`).
    pub failsafe_delay_ds: u8,
    /// Betaflight's rate-loop gains `[P, I, D]` for roll, pitch and yaw, set
    /// over MSP at start-up (its units, 0–255); empty: the firmware's own
    /// (4.6: roll 45/80/30, pitch 47/84/34, yaw 45/80/0, tuned for light
    /// 5-inch racers). A heavier airframe with slower motors needs its own
    /// tune, as on a real vehicle (see `docs/hardware.md`).
    pub pids: Vec<[u8; 3]>,
    /// Highest body rate the bridge may command, °/s: checked at start-up
    /// against the firmware's full-stick rate and `controller.rate_max_dps`.
    pub rate_max_dps: f64,
}

impl Default for BetaflightConfig {
    fn default() -> Self {
        Self {
            sitl: false,
            sitl_binary: String::new(),
            msp: "tcp:127.0.0.1:5761".into(),
            rc: RcLink::Udp,
            msp_rc_rate_hz: 50.0,
            crsf_port: String::new(),
            publish_state: false,
            receiver_port: 9014,
            receiver_timeout_s: 0.15,
            command_timeout_s: 0.1,
            arm_channel: 1,
            failsafe_channel: 2,
            thrust_max_mps2: 18.5,
            motor_idle: 0.055,
            rc_min_check_us: 1050,
            failsafe_thrust_mps2: 0.9 * crate::math::GRAVITY,
            failsafe_delay_ds: 5,
            pids: Vec::new(),
            rate_max_dps: 600.0,
        }
    }
}

impl BetaflightConfig {
    /// Checks every field against its accepted range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_ranges!(self, "betaflight", {
            receiver_port: 1024.0, 65535.0;
            msp_rc_rate_hz: 10.0, 1000.0;
            receiver_timeout_s: 0.02, 2.0;
            command_timeout_s: 0.02, 2.0;
            arm_channel: 1.0, 12.0;
            failsafe_channel: 1.0, 12.0;
            thrust_max_mps2: 10.0, 200.0;
            motor_idle: 0.0, 0.3;
            rc_min_check_us: 1000.0, 1200.0;
            failsafe_thrust_mps2: 0.0, 200.0;
            failsafe_delay_ds: 1.0, 200.0;
            rate_max_dps: 10.0, 2000.0;
        });
        if !(self.pids.is_empty() || self.pids.len() == 3) {
            return Err(ConfigError::Invalid {
                key: "betaflight.pids".into(),
                reason: format!(
                    "must be empty or [[P, I, D] of roll, of pitch, of yaw] (got {} entries)",
                    self.pids.len()
                ),
            });
        }
        if self.arm_channel == self.failsafe_channel {
            return Err(ConfigError::Invalid {
                key: "betaflight.failsafe_channel".into(),
                reason: "must differ from betaflight.arm_channel".into(),
            });
        }
        if !(self.msp.starts_with("tcp:") || self.msp.starts_with("serial:")) {
            return Err(ConfigError::Invalid {
                key: "betaflight.msp".into(),
                reason: format!(
                    "must be tcp:HOST:PORT or serial:DEVICE[:BAUD] (got {:?})",
                    self.msp
                ),
            });
        }
        // A serial MSP link's (device, baud), parsed once.
        let msp_serial = self
            .msp
            .strip_prefix("serial:")
            .map(serial_address)
            .transpose()
            .map_err(|reason| ConfigError::Invalid {
                key: "betaflight.msp".into(),
                reason,
            })?;
        if self.rc == RcLink::Msp {
            if self.msp_rc_rate_hz * self.command_timeout_s < 1.0 {
                return Err(ConfigError::Invalid {
                    key: "betaflight.msp_rc_rate_hz".into(),
                    reason: format!(
                        "{} Hz leaves more than betaflight.command_timeout_s = {} s between MSP RC frames",
                        self.msp_rc_rate_hz, self.command_timeout_s
                    ),
                });
            }
            // A UART carries 10 bits per byte; a frame is 6 + 2·16 bytes.
            // (A USB port's baud rate is nominal: it is fast enough.)
            if let Some((_, baud)) = &msp_serial {
                let baud = f64::from(baud.unwrap_or(MSP_DEFAULT_BAUD));
                let load = self.msp_rc_rate_hz * 38.0 * 10.0 / baud;
                if load > 0.5 {
                    return Err(ConfigError::Invalid {
                        key: "betaflight.msp_rc_rate_hz".into(),
                        reason: format!(
                            "MSP RC at {} Hz takes {:.0} % of the link's {baud} baud (at most 50 %, the rest for the read-back): raise the baud rate or lower the rate",
                            self.msp_rc_rate_hz,
                            100.0 * load
                        ),
                    });
                }
            }
        }
        if self.rc == RcLink::Crsf {
            let (crsf_device, _) =
                serial_address(&self.crsf_port).map_err(|reason| ConfigError::Invalid {
                    key: "betaflight.crsf_port".into(),
                    reason: format!("{reason} (rc = \"crsf\" needs the adapter's port)"),
                })?;
            if msp_serial.is_some_and(|(device, _)| device == crsf_device) {
                return Err(ConfigError::Invalid {
                    key: "betaflight.crsf_port".into(),
                    reason: "must differ from the MSP link's port".into(),
                });
            }
        }
        Ok(())
    }
}

/// Baud rate of a `serial:` MSP link without one (Betaflight's MSP default).
pub const MSP_DEFAULT_BAUD: u32 = 115_200;
/// CRSF's baud rate (a receiver's UART to the flight controller).
pub const CRSF_BAUD: u32 = 420_000;

/// A serial port address `DEVICE[:BAUD]`: the device path and the baud
/// rate (`None`: the link's default). 1200–4 000 000 baud.
pub fn serial_address(address: &str) -> Result<(String, Option<u32>), String> {
    // A baud rate is digits after the last colon; device paths may hold
    // colons of their own (`/dev/serial/by-path/…-usb-0:1.2:1.0`).
    let (device, baud) = match address.rsplit_once(':') {
        Some((d, b)) if !b.is_empty() && b.bytes().all(|c| c.is_ascii_digit()) => {
            let baud: u32 = b
                .parse()
                .map_err(|_| format!("baud rate {b} is not a number"))?;
            if !(1200..=4_000_000).contains(&baud) {
                return Err(format!("baud rate {baud} is outside 1200–4000000"));
            }
            (d, Some(baud))
        }
        _ => (address, None),
    };
    if device.is_empty() {
        return Err("the serial device is missing (DEVICE[:BAUD], e.g. /dev/ttyACM0)".into());
    }
    Ok((device.to_string(), baud))
}

/// Connection schemes the `mavlink` crate parses.
const SCHEMES: [&str; 6] = [
    "udpin:",
    "udpout:",
    "udpbcast:",
    "tcpin:",
    "tcpout:",
    "serial:",
];

impl MavlinkConfig {
    /// Checks every field against its accepted range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !SCHEMES.iter().any(|s| self.connection.starts_with(s)) {
            return Err(ConfigError::Invalid {
                key: "mavlink.connection".into(),
                reason: format!(
                    "must start with one of {} (got {:?})",
                    SCHEMES.join(" "),
                    self.connection
                ),
            });
        }
        for (key, id) in [
            ("mavlink.target_system_id", self.target_system_id),
            ("mavlink.target_component_id", self.target_component_id),
            ("mavlink.system_id", self.system_id),
            ("mavlink.component_id", self.component_id),
        ] {
            check_range(key, f64::from(id), 1.0, 255.0)?;
        }
        check_ranges!(self, "mavlink", {
            heartbeat_rate_hz: 0.2, 10.0;
            heartbeat_timeout_s: 0.2, 60.0;
            connect_timeout_s: 0.1, 3600.0;
            command_timeout_s: 0.005, 1.0;
            min_setpoint_rate_hz: 50.0, 1000.0;
            hover_thrust: 0.05, 0.95;
            min_thrust: 0.0, 0.5;
            max_thrust: 0.1, 1.0;
        });
        if self.max_thrust <= self.hover_thrust || self.min_thrust >= self.hover_thrust {
            return Err(ConfigError::Invalid {
                key: "mavlink.hover_thrust".into(),
                reason: format!(
                    "must lie strictly between mavlink.min_thrust = {} and mavlink.max_thrust = {} (got {})",
                    self.min_thrust, self.max_thrust, self.hover_thrust
                ),
            });
        }
        check_ranges!(self, "mavlink", {
            offboard_warmup_s: 1.0, 30.0;
            command_retry_s: 0.05, 10.0;
            command_retries: 0.0, 20.0;
            forward_rate_hz: 1.0, 500.0;
        });
        Ok(())
    }
}

/// Which axis of the motion-capture frame points up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UpAxis {
    /// Motive's default: y up. World = (x, −z, y); the rigid body must have been
    /// created with the vehicle level and its nose along Motive's +x.
    Y,
    /// Motive streaming with "Up Axis = Z": already the project's frame.
    Z,
}

/// Where the capture time of a NatNet frame comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CaptureTime {
    /// The frame's own timestamp (server clock, s), mapped to the local clock by
    /// the smallest arrival-minus-timestamp offset seen; minus `latency_s`.
    Timestamp,
    /// The arrival time minus `latency_s`.
    Arrival,
}

/// `[natnet]`: the OptiTrack Motive stream read by `mocap-feed --source natnet`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NatNetConfig {
    /// Multicast group of Motive's data stream; empty for unicast (Motive's
    /// "Transmission Type: Unicast" sends straight to the client's address).
    pub multicast_group: String,
    /// Local IPv4 address to bind to and to join the group on (`0.0.0.0`: any interface).
    pub local_address: String,
    /// UDP port of the data stream (Motive's "Data Port", 1511 by default).
    pub data_port: u16,
    /// NatNet bitstream version of the stream, `"MAJOR.MINOR"`, 3.0–4.x
    /// (Motive 3.1 and later stream 4.1; Motive 3.0: 4.0; Motive 2.x: 3.x).
    pub stream_version: String,
    /// Streaming id of the vehicle's rigid body in Motive.
    pub rigid_body_id: i32,
    /// Up axis of the stream.
    pub up_axis: UpAxis,
    /// Source of the capture time.
    pub capture_time: CaptureTime,
    /// Exposure-to-transmission latency subtracted from the capture time, s (Motive shows it). Typical 0.002–0.01.
    pub latency_s: f64,
    /// A frame delivered more than this after its capture counts as late, s.
    pub late_after_s: f64,
    /// No frame for this long is reported as a loss of the stream, s.
    pub silence_timeout_s: f64,
    /// Period of the counter log line (frames, dropped, late, untracked), s.
    pub report_interval_s: f64,
}

impl Default for NatNetConfig {
    fn default() -> Self {
        Self {
            multicast_group: "239.255.42.99".into(),
            local_address: "0.0.0.0".into(),
            data_port: 1511,
            stream_version: "4.1".into(),
            rigid_body_id: 1,
            up_axis: UpAxis::Y,
            capture_time: CaptureTime::Timestamp,
            latency_s: 0.0,
            late_after_s: 0.02,
            silence_timeout_s: 0.25,
            report_interval_s: 5.0,
        }
    }
}

impl NatNetConfig {
    /// The multicast group, or `None` for unicast.
    pub fn group(&self) -> Option<Ipv4Addr> {
        if self.multicast_group.is_empty() {
            None
        } else {
            self.multicast_group.parse().ok()
        }
    }

    /// The local address to bind to.
    pub fn local(&self) -> Ipv4Addr {
        self.local_address.parse().unwrap_or(Ipv4Addr::UNSPECIFIED)
    }

    /// `stream_version` as (major, minor).
    pub fn version(&self) -> Result<(u8, u8), ConfigError> {
        let bad = || ConfigError::Invalid {
            key: "natnet.stream_version".into(),
            reason: format!(
                "must be \"MAJOR.MINOR\" between 3.0 and 4.x (got {:?})",
                self.stream_version
            ),
        };
        let (major, minor) = self.stream_version.split_once('.').ok_or_else(bad)?;
        let major: u8 = major.trim().parse().map_err(|_| bad())?;
        let minor: u8 = minor.trim().parse().map_err(|_| bad())?;
        if !(3..=4).contains(&major) {
            return Err(bad());
        }
        Ok((major, minor))
    }

    /// Checks every field against its accepted range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !self.multicast_group.is_empty() {
            match self.multicast_group.parse::<Ipv4Addr>() {
                Ok(a) if a.is_multicast() => {}
                _ => {
                    return Err(ConfigError::Invalid {
                        key: "natnet.multicast_group".into(),
                        reason: format!(
                            "must be an IPv4 multicast address or empty for unicast (got {:?})",
                            self.multicast_group
                        ),
                    })
                }
            }
        }
        if self.local_address.parse::<Ipv4Addr>().is_err() {
            return Err(ConfigError::Invalid {
                key: "natnet.local_address".into(),
                reason: format!("must be an IPv4 address (got {:?})", self.local_address),
            });
        }
        check_range("natnet.data_port", f64::from(self.data_port), 1.0, 65535.0)?;
        self.version()?;
        check_ranges!(self, "natnet", {
            latency_s: 0.0, 0.5;
            late_after_s: 0.0005, 1.0;
            silence_timeout_s: 0.005, 10.0;
            report_interval_s: 0.1, 3600.0;
        });
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Asserts that a validation failed with an error naming `what`.
    fn assert_refused(result: Result<(), ConfigError>, what: &str) {
        let err = result.expect_err(what).to_string();
        assert!(err.contains(what), "{err}");
    }

    #[test]
    fn defaults_are_valid() {
        MavlinkConfig::default().validate().unwrap();
        NatNetConfig::default().validate().unwrap();
        assert_eq!(NatNetConfig::default().version().unwrap(), (4, 1));
    }

    #[test]
    fn hover_thrust_must_lie_inside_the_thrust_limits() {
        let cfg = MavlinkConfig {
            hover_thrust: 0.9,
            max_thrust: 0.8,
            ..MavlinkConfig::default()
        };
        assert_refused(cfg.validate(), "hover_thrust");
    }

    #[test]
    fn bad_connection_and_version_are_named() {
        let cfg = MavlinkConfig {
            connection: "udp://x".into(),
            ..MavlinkConfig::default()
        };
        assert_refused(cfg.validate(), "mavlink.connection");
        for v in ["2.9", "4", "x.1", "5.0"] {
            let cfg = NatNetConfig {
                stream_version: v.into(),
                ..NatNetConfig::default()
            };
            assert!(cfg.validate().is_err(), "{v}");
        }
        let cfg = NatNetConfig {
            multicast_group: "10.0.0.1".into(),
            ..NatNetConfig::default()
        };
        assert_refused(cfg.validate(), "multicast_group");
    }
}
