//! The bridge's logic, free of I/O: controller commands and vehicle messages
//! in, MAVLink messages out (into an outbox), time passed in as an argument
//! (seconds since the bridge started).
//!
//! Phases: `Waiting` (no vehicle heartbeat yet) → `Idle` (link up, nothing
//! streamed) → `Streaming` (one `SET_ATTITUDE_TARGET` per fresh command, and a
//! re-send of the latest if it is still fresh after 1/`min_setpoint_rate_hz`)
//! → `Failsafe` (the latest command is older than `command_timeout_s`:
//! streaming stops at once and the safe mode is commanded, with retries until
//! acknowledged) → back to `Streaming` when fresh commands return (the vehicle
//! stays in its safe mode: only the operator re-engages OFFBOARD). Losing the
//! vehicle's heartbeat for `heartbeat_timeout_s` ends in `LinkLost`, which the
//! process turns into exit status 3.
//!
//! Arming and OFFBOARD are sent only when the operator asked for them
//! ([`Bridge::request`]), and only after setpoints have streamed for
//! `offboard_warmup_s`; a failsafe cancels what is still pending.

use crate::frames;
use mavlink::dialects::common::{
    AttitudeTargetTypemask, MavAutopilot, MavCmd, MavEstimatorType, MavFrame, MavMessage,
    MavModeFlag, MavResult, MavState, MavType, COMMAND_LONG_DATA, HEARTBEAT_DATA, ODOMETRY_DATA,
    SET_ATTITUDE_TARGET_DATA, TIMESYNC_DATA, VISION_POSITION_ESTIMATE_DATA,
};
use mavlink::MavHeader;
use quad_ilc_core::hardware::{MavlinkConfig, MocapForward, SafeMode};
use quad_ilc_core::math::{Quat, Vec3};
use quad_ilc_core::msg::{self, Command, Header, MocapSample, VehicleLink, VehicleState};
use std::collections::VecDeque;

/// PX4 main modes (`custom_mode` bits 16–23).
pub mod px4 {
    /// Position control.
    pub const MAIN_POSCTL: u8 = 3;
    /// The AUTO modes (sub mode selects which).
    pub const MAIN_AUTO: u8 = 4;
    /// Offboard.
    pub const MAIN_OFFBOARD: u8 = 6;
    /// AUTO.LOITER (hold).
    pub const SUB_AUTO_LOITER: u8 = 3;
    /// AUTO.LAND.
    pub const SUB_AUTO_LAND: u8 = 6;

    /// (main, sub) of a packed custom mode.
    pub fn split(custom_mode: u32) -> (u8, u8) {
        (
            ((custom_mode >> 16) & 0xff) as u8,
            (custom_mode >> 24) as u8,
        )
    }
}

/// `type_mask` of the setpoints: body rates and thrust, attitude ignored.
pub const RATES_AND_THRUST: AttitudeTargetTypemask =
    AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE;

/// What the bridge is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// No vehicle heartbeat yet.
    Waiting,
    /// Link up, no fresh command yet: nothing streamed.
    Idle,
    /// Streaming setpoints.
    Streaming,
    /// Commands went stale; safe mode commanded.
    Failsafe,
    /// The vehicle's heartbeat was lost (or never came): terminal.
    LinkLost,
}

impl Phase {
    /// The [`VehicleLink`] state code.
    pub fn code(self) -> u32 {
        match self {
            Phase::Waiting => VehicleLink::STATE_WAITING,
            Phase::Idle => VehicleLink::STATE_IDLE,
            Phase::Streaming => VehicleLink::STATE_STREAMING,
            Phase::Failsafe => VehicleLink::STATE_FAILSAFE,
            Phase::LinkLost => VehicleLink::STATE_LINK_LOST,
        }
    }
}

/// An operator request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Request {
    /// Arm the motors (`MAV_CMD_COMPONENT_ARM_DISARM`, param1 = 1).
    Arm,
    /// Switch to OFFBOARD (`MAV_CMD_DO_SET_MODE`, PX4 main mode 6).
    Offboard,
    /// Disarm after the mission's touchdown (`MAV_CMD_COMPONENT_ARM_DISARM`,
    /// param1 = 0); PX4 accepts it only once landed.
    Disarm,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Purpose {
    Request(Request),
    SafeMode,
}

#[derive(Debug, Clone)]
struct Pending {
    purpose: Purpose,
    command: COMMAND_LONG_DATA,
    sent_at: f64,
    attempts: u32,
    /// The vehicle answered IN_PROGRESS: wait for the final ack, don't re-send.
    in_progress: bool,
}

/// What the vehicle last reported.
#[derive(Debug, Clone, Copy, Default)]
struct Report {
    base_mode: u8,
    custom_mode: u32,
    system_status: u8,
    attitude: Option<(Quat, Vec3)>,
    position: Option<(Vec3, Vec3)>,
}

/// The bridge; see the module documentation.
#[derive(Debug)]
pub struct Bridge {
    cfg: MavlinkConfig,
    control_rate_hz: f64,
    start_mono_ns: u64,
    phase: Phase,
    outbox: Vec<MavMessage>,
    report: Report,
    first_heartbeat: Option<f64>,
    last_heartbeat: Option<f64>,
    latest: Option<(Command, f64)>,
    last_sent_at: f64,
    stream_since: f64,
    requests: VecDeque<Request>,
    pending: Option<Pending>,
    next_heartbeat_at: f64,
    last_forward_at: f64,
    last_ack: (u32, u32),
    state_seq: u64,
    link_seq: u64,
    warned_waiting: bool,
    /// Vehicle heartbeats received.
    pub heartbeats: u64,
    /// Controller commands received (finite ones).
    pub commands_received: u64,
    /// Commands rejected for non-finite values.
    pub commands_rejected: u64,
    /// Setpoints sent.
    pub setpoints_sent: u64,
    /// Messages ignored for their sender ids.
    pub ignored_messages: u64,
    /// Failsafes entered.
    pub failsafe_count: u64,
}

impl Bridge {
    /// A bridge with configuration `cfg`; `control_rate_hz` numbers the ticks of
    /// the published states, `start_mono_ns` is `CLOCK_MONOTONIC` at time 0.
    pub fn new(cfg: MavlinkConfig, control_rate_hz: f64, start_mono_ns: u64) -> Self {
        Self {
            cfg,
            control_rate_hz,
            start_mono_ns,
            phase: Phase::Waiting,
            outbox: Vec::new(),
            report: Report::default(),
            first_heartbeat: None,
            last_heartbeat: None,
            latest: None,
            last_sent_at: f64::NEG_INFINITY,
            stream_since: 0.0,
            requests: VecDeque::new(),
            pending: None,
            next_heartbeat_at: 0.0,
            last_forward_at: f64::NEG_INFINITY,
            last_ack: (0, 0),
            state_seq: 0,
            link_seq: 0,
            warned_waiting: false,
            heartbeats: 0,
            commands_received: 0,
            commands_rejected: 0,
            setpoints_sent: 0,
            ignored_messages: 0,
            failsafe_count: 0,
        }
    }

    /// The current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The header the bridge sends with.
    pub fn header(&self) -> MavHeader {
        MavHeader {
            system_id: self.cfg.system_id,
            component_id: self.cfg.component_id,
            sequence: 0,
        }
    }

    /// Messages to send, in order; empties the outbox.
    pub fn take_outbox(&mut self) -> Vec<MavMessage> {
        std::mem::take(&mut self.outbox)
    }

    /// True when the vehicle reports itself armed.
    pub fn armed(&self) -> bool {
        MavModeFlag::from_bits_truncate(self.report.base_mode)
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
    }

    /// True when the vehicle reports PX4's OFFBOARD mode.
    pub fn offboard(&self) -> bool {
        MavModeFlag::from_bits_truncate(self.report.base_mode)
            .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
            && px4::split(self.report.custom_mode).0 == px4::MAIN_OFFBOARD
    }

    /// In failsafe with the safe-mode command acknowledged or given up on.
    pub fn failsafe_settled(&self) -> bool {
        self.phase == Phase::Failsafe && self.pending.is_none()
    }

    /// Queues an operator request; it is sent once setpoints have streamed for
    /// `offboard_warmup_s`. Arming always goes before OFFBOARD; a disarm
    /// replaces any arming or OFFBOARD request still queued.
    pub fn request(&mut self, r: Request) {
        if r == Request::Disarm {
            self.requests.clear();
        } else {
            self.requests.retain(|q| *q != Request::Disarm);
        }
        if !self.requests.contains(&r) {
            self.requests.push_back(r);
            self.requests
                .make_contiguous()
                .sort_by_key(|r| matches!(r, Request::Offboard));
        }
    }

    fn time_boot_ms(now: f64) -> u32 {
        // Wraps after 49 days, as MAVLink's time_boot_ms does.
        ((now.max(0.0) * 1000.0) as u64 & 0xffff_ffff) as u32
    }

    /// A controller command arrived at `now`.
    pub fn on_command(&mut self, cmd: &Command, now: f64) {
        if !cmd.is_finite() {
            self.commands_rejected += 1;
            tracing::warn!(
                rejected = self.commands_rejected,
                "rejected a command with non-finite values"
            );
            return;
        }
        self.commands_received += 1;
        self.latest = Some((*cmd, now));
        match self.phase {
            Phase::Waiting => {
                if !self.warned_waiting {
                    tracing::warn!(
                        "controller commands arrive but system {} has sent no heartbeat yet: not streaming",
                        self.cfg.target_system_id
                    );
                    self.warned_waiting = true;
                }
            }
            Phase::LinkLost => {}
            Phase::Idle | Phase::Failsafe => {
                if self.phase == Phase::Failsafe {
                    tracing::warn!(
                        "controller commands are back: streaming again (the vehicle stays in its safe mode until the operator re-engages OFFBOARD)"
                    );
                } else {
                    tracing::info!("streaming setpoints");
                }
                self.phase = Phase::Streaming;
                self.stream_since = now;
                self.send_setpoint(now);
            }
            Phase::Streaming => self.send_setpoint(now),
        }
    }

    fn send_setpoint(&mut self, now: f64) {
        let Some((cmd, _)) = self.latest else { return };
        let rates = frames::frd_from_flu(&msg::vec3(cmd.body_rates));
        let thrust = frames::thrust_normalised(
            cmd.thrust_mps2,
            self.cfg.hover_thrust,
            self.cfg.min_thrust,
            self.cfg.max_thrust,
        );
        self.outbox
            .push(MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
                time_boot_ms: Self::time_boot_ms(now),
                // Ignored (type_mask), but a valid unit quaternion.
                q: [1.0, 0.0, 0.0, 0.0],
                body_roll_rate: rates.x as f32,
                body_pitch_rate: rates.y as f32,
                body_yaw_rate: rates.z as f32,
                thrust: thrust as f32,
                target_system: self.cfg.target_system_id,
                target_component: self.cfg.target_component_id,
                type_mask: RATES_AND_THRUST,
                thrust_body: [0.0; 3],
            }));
        self.setpoints_sent += 1;
        self.last_sent_at = now;
    }

    /// A message from the vehicle (or anyone on the link) arrived at `now`.
    /// Returns a state sample when it updated the vehicle's attitude or position.
    pub fn on_vehicle(
        &mut self,
        header: &MavHeader,
        message: &MavMessage,
        now: f64,
    ) -> Option<VehicleState> {
        if header.system_id != self.cfg.target_system_id
            || header.component_id != self.cfg.target_component_id
        {
            self.ignored_messages += 1;
            return None;
        }
        match message {
            MavMessage::HEARTBEAT(hb) => {
                self.heartbeats += 1;
                let before = (self.armed(), self.offboard(), self.report.custom_mode);
                self.report.base_mode = hb.base_mode.bits();
                self.report.custom_mode = hb.custom_mode;
                self.report.system_status = hb.system_status as u8;
                self.last_heartbeat = Some(now);
                if self.first_heartbeat.is_none() {
                    self.first_heartbeat = Some(now);
                    tracing::info!(
                        system = header.system_id,
                        component = header.component_id,
                        autopilot = ?hb.autopilot,
                        "vehicle heartbeat received: link up"
                    );
                }
                if self.phase == Phase::Waiting {
                    self.phase = Phase::Idle;
                }
                let after = (self.armed(), self.offboard(), self.report.custom_mode);
                if before != after {
                    let (main, sub) = px4::split(self.report.custom_mode);
                    tracing::info!(
                        armed = after.0,
                        offboard = after.1,
                        main_mode = main,
                        sub_mode = sub,
                        "vehicle mode"
                    );
                }
                None
            }
            MavMessage::ATTITUDE_QUATERNION(a) => {
                let q_ned = Quat::from_quaternion(nalgebra::Quaternion::new(
                    f64::from(a.q1),
                    f64::from(a.q2),
                    f64::from(a.q3),
                    f64::from(a.q4),
                ));
                Some(self.on_attitude(q_ned, [a.rollspeed, a.pitchspeed, a.yawspeed], now))
            }
            MavMessage::ATTITUDE(a) => {
                let q_ned = frames::q_from_euler_ned(
                    f64::from(a.roll),
                    f64::from(a.pitch),
                    f64::from(a.yaw),
                );
                Some(self.on_attitude(q_ned, [a.rollspeed, a.pitchspeed, a.yawspeed], now))
            }
            MavMessage::LOCAL_POSITION_NED(p) => {
                let pos = Vec3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z));
                let vel = Vec3::new(f64::from(p.vx), f64::from(p.vy), f64::from(p.vz));
                self.report.position =
                    Some((frames::enu_from_ned(&pos), frames::enu_from_ned(&vel)));
                Some(self.vehicle_state(now))
            }
            MavMessage::COMMAND_ACK(ack) => {
                self.on_ack(ack.command, ack.result, now);
                None
            }
            MavMessage::TIMESYNC(ts) if ts.tc1 == 0 => {
                // PX4 estimates the offset to our clock from our answers.
                self.outbox.push(MavMessage::TIMESYNC(TIMESYNC_DATA {
                    tc1: self.mono_ns(now) as i64,
                    ts1: ts.ts1,
                    target_system: header.system_id,
                    target_component: header.component_id,
                }));
                None
            }
            MavMessage::STATUSTEXT(t) => {
                let text = t.text.to_str().unwrap_or("<not UTF-8>");
                tracing::info!(severity = ?t.severity, "vehicle says: {text}");
                None
            }
            _ => None,
        }
    }

    fn mono_ns(&self, now: f64) -> u64 {
        self.start_mono_ns + (now.max(0.0) * 1e9) as u64
    }

    fn on_ack(&mut self, command: MavCmd, result: MavResult, now: f64) {
        self.last_ack = (command as u32, result as u32);
        let Some(p) = self.pending.as_mut() else {
            return;
        };
        if p.command.command != command {
            return;
        }
        match result {
            MavResult::MAV_RESULT_IN_PROGRESS => {
                p.in_progress = true;
                return;
            }
            MavResult::MAV_RESULT_ACCEPTED => {
                tracing::info!(command = ?command, purpose = ?p.purpose, "vehicle accepted the command");
            }
            other => match p.purpose {
                Purpose::SafeMode => tracing::error!(
                    command = ?command,
                    result = ?other,
                    "the vehicle REFUSED the safe mode {:?}: take over manually",
                    self.cfg.safe_mode
                ),
                Purpose::Request(r) => {
                    tracing::error!(request = ?r, result = ?other, "the vehicle refused the operator's request; the remaining requests are dropped");
                    self.requests.clear();
                }
            },
        }
        self.pending = None;
        // The next request waits for the next tick.
        let _ = now;
    }

    /// A motion-capture sample to forward to PX4 (if `forward_mocap` is on).
    pub fn on_mocap(&mut self, sample: &MocapSample, now: f64) {
        if self.cfg.forward_mocap == MocapForward::Off
            || matches!(self.phase, Phase::Waiting | Phase::LinkLost)
            || !sample.is_usable()
            || now - self.last_forward_at < 1.0 / self.cfg.forward_rate_hz - 1e-4
        {
            return;
        }
        self.last_forward_at = now;
        let p = frames::ned_from_enu(&msg::vec3(sample.position));
        let q = frames::q_ned_frd(&msg::quat(sample.attitude));
        // Capture time on our CLOCK_MONOTONIC (PX4 maps it through TIMESYNC).
        let age = sample.header.time_s - sample.header.capture_time_s;
        let capture_ns = if sample.header.origin_mono_ns > 0 && age.is_finite() {
            sample
                .header
                .origin_mono_ns
                .saturating_sub((age.max(0.0) * 1e9) as u64)
        } else {
            self.mono_ns(now)
        };
        let usec = capture_ns / 1000;
        let mut unknown = [0.0f32; 21];
        unknown[0] = f32::NAN;
        let message = match self.cfg.forward_mocap {
            MocapForward::Odometry => MavMessage::ODOMETRY(ODOMETRY_DATA {
                time_usec: usec,
                x: p.x as f32,
                y: p.y as f32,
                z: p.z as f32,
                q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
                vx: f32::NAN,
                vy: f32::NAN,
                vz: f32::NAN,
                rollspeed: f32::NAN,
                pitchspeed: f32::NAN,
                yawspeed: f32::NAN,
                pose_covariance: unknown,
                velocity_covariance: unknown,
                frame_id: MavFrame::MAV_FRAME_LOCAL_FRD,
                child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
                reset_counter: 0,
                estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_MOCAP,
                quality: 100,
            }),
            MocapForward::VisionPositionEstimate => {
                let (roll, pitch, yaw) = frames::euler_ned(&q);
                MavMessage::VISION_POSITION_ESTIMATE(VISION_POSITION_ESTIMATE_DATA {
                    usec,
                    x: p.x as f32,
                    y: p.y as f32,
                    z: p.z as f32,
                    roll: roll as f32,
                    pitch: pitch as f32,
                    yaw: yaw as f32,
                    covariance: unknown,
                    reset_counter: 0,
                })
            }
            MocapForward::Off => return,
        };
        self.outbox.push(message);
    }

    /// Timers: heartbeat, link and command staleness, minimum setpoint rate,
    /// operator requests, command retries. Call often (every few ms).
    pub fn tick(&mut self, now: f64) {
        if now >= self.next_heartbeat_at {
            self.outbox.push(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }));
            let period = 1.0 / self.cfg.heartbeat_rate_hz;
            // On a grid, without drift; skips missed beats.
            self.next_heartbeat_at = ((now / period).floor() + 1.0) * period;
        }
        if self.phase == Phase::LinkLost {
            return;
        }
        match self.last_heartbeat {
            None if now > self.cfg.connect_timeout_s => {
                tracing::error!(
                    "no heartbeat from system {} component {} within {} s",
                    self.cfg.target_system_id,
                    self.cfg.target_component_id,
                    self.cfg.connect_timeout_s
                );
                self.phase = Phase::LinkLost;
                return;
            }
            Some(t) if now - t > self.cfg.heartbeat_timeout_s => {
                tracing::error!(
                    "vehicle heartbeat lost for {:.1} s (limit {} s): the bridge stops and learning with it",
                    now - t,
                    self.cfg.heartbeat_timeout_s
                );
                if self.phase == Phase::Streaming {
                    // Best effort: the vehicle may still hear us.
                    self.push_safe_mode(now);
                }
                self.phase = Phase::LinkLost;
                return;
            }
            _ => {}
        }
        if self.phase == Phase::Streaming {
            let age = self.latest.map_or(f64::INFINITY, |(_, t)| now - t);
            if age > self.cfg.command_timeout_s {
                self.enter_failsafe(now, age);
            } else if now - self.last_sent_at >= 1.0 / self.cfg.min_setpoint_rate_hz {
                // Still fresh: keep PX4's stream alive at the minimum rate.
                self.send_setpoint(now);
            }
        }
        if self.phase == Phase::Streaming
            && self.pending.is_none()
            && now - self.stream_since >= self.cfg.offboard_warmup_s
        {
            while let Some(r) = self.requests.pop_front() {
                let satisfied = match r {
                    Request::Arm => self.armed(),
                    Request::Offboard => self.offboard(),
                    Request::Disarm => !self.armed(),
                };
                if satisfied {
                    tracing::info!(request = ?r, "already satisfied");
                    continue;
                }
                tracing::warn!(request = ?r, "sending the operator's request");
                let command = match r {
                    Request::Arm => {
                        self.command_long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0])
                    }
                    Request::Offboard => self.set_mode(px4::MAIN_OFFBOARD, 0),
                    Request::Disarm => {
                        self.command_long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0, 0.0, 0.0])
                    }
                };
                self.start_command(Purpose::Request(r), command, now);
                break;
            }
        }
        self.retry(now);
    }

    /// Called when the bridge stops: commands the safe mode if it was streaming.
    pub fn shutdown(&mut self, now: f64) {
        if self.phase == Phase::Streaming {
            tracing::warn!(
                "stopping while streaming: commanding the safe mode {:?}",
                self.cfg.safe_mode
            );
            self.push_safe_mode(now);
        }
    }

    fn enter_failsafe(&mut self, now: f64, age: f64) {
        self.failsafe_count += 1;
        self.phase = Phase::Failsafe;
        tracing::warn!(
            age_s = age,
            "controller commands stale for more than {} s: setpoints stopped, commanding the safe mode {:?}",
            self.cfg.command_timeout_s,
            self.cfg.safe_mode
        );
        if !self.requests.is_empty() {
            tracing::warn!("operator requests cancelled by the failsafe");
            self.requests.clear();
        }
        self.push_safe_mode(now);
    }

    fn push_safe_mode(&mut self, now: f64) {
        let command = match self.cfg.safe_mode {
            SafeMode::Land => self.set_mode(px4::MAIN_AUTO, px4::SUB_AUTO_LAND),
            SafeMode::Hold => self.set_mode(px4::MAIN_AUTO, px4::SUB_AUTO_LOITER),
            SafeMode::Position => self.set_mode(px4::MAIN_POSCTL, 0),
        };
        // The safe mode pre-empts any request in flight.
        self.start_command(Purpose::SafeMode, command, now);
    }

    fn set_mode(&self, main: u8, sub: u8) -> COMMAND_LONG_DATA {
        self.command_long(
            MavCmd::MAV_CMD_DO_SET_MODE,
            [
                f32::from(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits()),
                f32::from(main),
                f32::from(sub),
            ],
        )
    }

    fn command_long(&self, command: MavCmd, params: [f32; 3]) -> COMMAND_LONG_DATA {
        COMMAND_LONG_DATA {
            param1: params[0],
            param2: params[1],
            param3: params[2],
            param4: 0.0,
            param5: 0.0,
            param6: 0.0,
            param7: 0.0,
            command,
            target_system: self.cfg.target_system_id,
            target_component: self.cfg.target_component_id,
            confirmation: 0,
        }
    }

    fn start_command(&mut self, purpose: Purpose, command: COMMAND_LONG_DATA, now: f64) {
        self.outbox.push(MavMessage::COMMAND_LONG(command.clone()));
        self.pending = Some(Pending {
            purpose,
            command,
            sent_at: now,
            attempts: 1,
            in_progress: false,
        });
    }

    fn retry(&mut self, now: f64) {
        let Some(p) = self.pending.as_mut() else {
            return;
        };
        if p.in_progress || now - p.sent_at < self.cfg.command_retry_s {
            return;
        }
        if p.attempts > self.cfg.command_retries {
            tracing::error!(
                command = ?p.command.command,
                purpose = ?p.purpose,
                attempts = p.attempts,
                "no COMMAND_ACK from the vehicle: giving up"
            );
            if let Purpose::Request(_) = p.purpose {
                self.requests.clear();
            }
            self.pending = None;
            return;
        }
        p.attempts += 1;
        p.sent_at = now;
        p.command.confirmation = p.command.confirmation.wrapping_add(1);
        self.outbox
            .push(MavMessage::COMMAND_LONG(p.command.clone()));
    }

    /// Takes an attitude report, `q_ned` (FRD body to NED) and the FRD body
    /// rates as PX4 sends them, rad/s; returns the new vehicle state.
    fn on_attitude(&mut self, q_ned: Quat, rates_frd: [f32; 3], now: f64) -> VehicleState {
        let rates = Vec3::from(rates_frd.map(f64::from));
        self.report.attitude = Some((frames::q_enu_flu(&q_ned), frames::flu_from_frd(&rates)));
        self.vehicle_state(now)
    }

    /// The vehicle's state as reported by it, in the project's frames.
    /// Unknown parts are NaN; `thrust_mps2` is the last thrust commanded (after clamping).
    pub fn vehicle_state(&mut self, now: f64) -> VehicleState {
        let nan3 = [f64::NAN; 3];
        let (attitude, rates) = self
            .report
            .attitude
            .map_or(([f64::NAN; 4], nan3), |(q, w)| {
                (msg::arr4(&q), msg::arr3(&w))
            });
        let (position, velocity) = self
            .report
            .position
            .map_or((nan3, nan3), |(p, v)| (msg::arr3(&p), msg::arr3(&v)));
        let thrust = self.latest.map_or(f64::NAN, |(c, _)| {
            frames::thrust_mps2(
                frames::thrust_normalised(
                    c.thrust_mps2,
                    self.cfg.hover_thrust,
                    self.cfg.min_thrust,
                    self.cfg.max_thrust,
                ),
                self.cfg.hover_thrust,
            )
        });
        let tick = (now * self.control_rate_hz).round().max(0.0) as u64;
        let header = Header::new(self.state_seq, tick, now, f64::NAN);
        self.state_seq += 1;
        VehicleState {
            header,
            position,
            velocity,
            attitude,
            body_rates: rates,
            thrust_mps2: thrust,
            failsafe: u32::from(self.phase == Phase::Failsafe),
            reserved: 0,
        }
    }

    /// The link status sample.
    pub fn link_status(&mut self, now: f64) -> VehicleLink {
        let (attitude, rates) = self
            .report
            .attitude
            .map_or(([1.0, 0.0, 0.0, 0.0], [0.0; 3]), |(q, w)| {
                (msg::arr4(&q), msg::arr3(&w))
            });
        let header = Header::new(self.link_seq, 0, now, f64::NAN);
        self.link_seq += 1;
        VehicleLink {
            header,
            heartbeats: self.heartbeats,
            commands_received: self.commands_received,
            setpoints_sent: self.setpoints_sent,
            ignored_messages: self.ignored_messages,
            failsafe_count: self.failsafe_count,
            heartbeat_age_s: self.last_heartbeat.map_or(-1.0, |t| now - t),
            command_age_s: self.latest.map_or(-1.0, |(_, t)| now - t),
            attitude,
            body_rates: rates,
            custom_mode: self.report.custom_mode,
            base_mode: u32::from(self.report.base_mode),
            system_status: u32::from(self.report.system_status),
            armed: u32::from(self.armed()),
            offboard: u32::from(self.offboard()),
            state: self.phase.code(),
            last_ack_command: self.last_ack.0,
            last_ack_result: self.last_ack.1,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{COMMAND_ACK_DATA, LOCAL_POSITION_NED_DATA};
    use quad_ilc_core::math::GRAVITY;

    fn cfg() -> MavlinkConfig {
        MavlinkConfig {
            hover_thrust: 0.4,
            ..MavlinkConfig::default()
        }
    }

    fn vehicle() -> MavHeader {
        MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        }
    }

    fn heartbeat(base_mode: MavModeFlag, custom_mode: u32) -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode,
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }

    fn command(rates: [f64; 3], thrust: f64) -> Command {
        Command {
            thrust_mps2: thrust,
            body_rates: rates,
            ..Command::default()
        }
    }

    /// The data of the messages of one kind in `out`, in order.
    macro_rules! of_kind {
        ($out:expr, $kind:ident) => {
            $out.iter()
                .filter_map(|m| match m {
                    MavMessage::$kind(data) => Some(data.clone()),
                    _ => None,
                })
                .collect()
        };
    }

    fn setpoints(out: &[MavMessage]) -> Vec<SET_ATTITUDE_TARGET_DATA> {
        of_kind!(out, SET_ATTITUDE_TARGET)
    }

    fn commands(out: &[MavMessage]) -> Vec<COMMAND_LONG_DATA> {
        of_kind!(out, COMMAND_LONG)
    }

    fn connected() -> Bridge {
        let mut b = Bridge::new(cfg(), 200.0, 0);
        b.on_vehicle(&vehicle(), &heartbeat(MavModeFlag::empty(), 0), 0.0);
        b.tick(0.0);
        b.take_outbox();
        b
    }

    #[test]
    fn a_command_becomes_a_converted_setpoint() {
        let mut b = connected();
        b.on_command(&command([0.1, 0.2, 0.3], 1.2 * GRAVITY), 0.01);
        let sp = setpoints(&b.take_outbox());
        assert_eq!(sp.len(), 1);
        let s = &sp[0];
        assert_eq!(s.type_mask.bits(), 128);
        assert_eq!((s.target_system, s.target_component), (1, 1));
        assert_eq!(
            (s.body_roll_rate, s.body_pitch_rate, s.body_yaw_rate),
            (0.1, -0.2, -0.3)
        );
        assert!((s.thrust - 0.48).abs() < 1e-6, "{}", s.thrust);
        assert_eq!(b.phase(), Phase::Streaming);
    }

    #[test]
    fn nothing_is_streamed_before_the_vehicle_is_heard() {
        let mut b = Bridge::new(cfg(), 200.0, 0);
        b.on_command(&command([0.0; 3], GRAVITY), 0.0);
        b.tick(0.001);
        assert!(setpoints(&b.take_outbox()).is_empty());
        assert_eq!(b.phase(), Phase::Waiting);
    }

    #[test]
    fn stale_commands_stop_the_stream_and_command_land_with_retries() {
        let mut b = connected();
        let mut t = 0.0;
        while t < 1.0 {
            b.on_command(&command([0.0; 3], GRAVITY), t);
            b.tick(t);
            t += 0.005;
        }
        b.take_outbox();
        // No more commands: a fresh one is repeated for the minimum rate only
        // until the timeout, then nothing but the land command.
        let mut out = Vec::new();
        let mut t2 = t;
        while t2 < t + 3.0 {
            b.on_vehicle(&vehicle(), &heartbeat(MavModeFlag::empty(), 0), t2);
            b.tick(t2);
            out.extend(b.take_outbox());
            t2 += 0.005;
        }
        assert_eq!(b.phase(), Phase::Failsafe);
        let sp = setpoints(&out);
        // Repeats within 100 ms at 50 Hz: at most 5.
        assert!(sp.len() <= 5, "{}", sp.len());
        let land = commands(&out);
        assert!(!land.is_empty());
        assert_eq!(land[0].command, MavCmd::MAV_CMD_DO_SET_MODE);
        assert_eq!(
            (land[0].param1, land[0].param2, land[0].param3),
            (1.0, 4.0, 6.0)
        );
        // Unacknowledged: retried, then given up after 1 + 3 attempts.
        assert_eq!(land.len(), 4);
        assert!(b.failsafe_settled());
        // The last setpoint went out before the land command.
        let last_sp = out
            .iter()
            .rposition(|m| matches!(m, MavMessage::SET_ATTITUDE_TARGET(_)))
            .unwrap();
        let first_land = out
            .iter()
            .position(|m| matches!(m, MavMessage::COMMAND_LONG(_)))
            .unwrap();
        assert!(last_sp < first_land);
    }

    #[test]
    fn an_ack_ends_the_retries() {
        let mut b = connected();
        b.on_command(&command([0.0; 3], GRAVITY), 0.0);
        b.tick(0.2);
        assert_eq!(commands(&b.take_outbox()).len(), 1);
        b.on_vehicle(
            &vehicle(),
            &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_DO_SET_MODE,
                result: MavResult::MAV_RESULT_ACCEPTED,
                ..COMMAND_ACK_DATA::DEFAULT
            }),
            0.25,
        );
        b.tick(2.0);
        assert!(commands(&b.take_outbox()).is_empty());
        assert!(b.failsafe_settled());
    }

    #[test]
    fn requests_wait_for_the_warmup_and_arm_goes_first() {
        let mut b = connected();
        b.request(Request::Offboard);
        b.request(Request::Arm);
        let mut out = Vec::new();
        let mut t = 0.0;
        while t < 1.4 {
            b.on_command(&command([0.0; 3], GRAVITY), t);
            b.tick(t);
            out.extend(b.take_outbox());
            t += 0.01;
        }
        assert!(commands(&out).is_empty(), "sent before the warm-up");
        while t < 1.6 {
            b.on_command(&command([0.0; 3], GRAVITY), t);
            b.tick(t);
            out.extend(b.take_outbox());
            t += 0.01;
        }
        let c = commands(&out);
        assert_eq!(c.len(), 1);
        assert_eq!(c[0].command, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
        assert_eq!(c[0].param1, 1.0);
        b.on_vehicle(
            &vehicle(),
            &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                result: MavResult::MAV_RESULT_ACCEPTED,
                ..COMMAND_ACK_DATA::DEFAULT
            }),
            t,
        );
        b.on_command(&command([0.0; 3], GRAVITY), t);
        b.tick(t);
        let c = commands(&b.take_outbox());
        assert_eq!(c.len(), 1);
        assert_eq!(c[0].command, MavCmd::MAV_CMD_DO_SET_MODE);
        assert_eq!((c[0].param1, c[0].param2), (1.0, 6.0));
    }

    #[test]
    fn foreign_systems_are_ignored_and_modes_decoded() {
        let mut b = connected();
        let foreign = MavHeader {
            system_id: 2,
            ..vehicle()
        };
        b.on_vehicle(
            &foreign,
            &heartbeat(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED, 0),
            0.1,
        );
        assert!(!b.armed());
        assert_eq!(b.ignored_messages, 1);
        // PX4 packs the main mode into bits 16–23.
        let offboard = u32::from(px4::MAIN_OFFBOARD) << 16;
        b.on_vehicle(
            &vehicle(),
            &heartbeat(
                MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                    | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                offboard,
            ),
            0.2,
        );
        assert!(b.armed() && b.offboard());
        let s = b.link_status(0.3);
        assert_eq!((s.armed, s.offboard, s.custom_mode), (1, 1, 6 << 16));
    }

    #[test]
    fn heartbeat_loss_is_terminal() {
        let mut b = connected();
        b.tick(2.9);
        assert_eq!(b.phase(), Phase::Idle);
        b.tick(3.1);
        assert_eq!(b.phase(), Phase::LinkLost);
        assert_eq!(b.link_status(3.1).state, VehicleLink::STATE_LINK_LOST);
    }

    #[test]
    fn heartbeats_go_out_at_the_configured_rate() {
        let mut b = Bridge::new(cfg(), 200.0, 0);
        let mut n = 0;
        let mut t = 0.0;
        while t < 3.0 {
            b.tick(t);
            n += b
                .take_outbox()
                .iter()
                .filter(|m| matches!(m, MavMessage::HEARTBEAT(_)))
                .count();
            t += 0.005;
        }
        assert_eq!(n, 3);
    }

    #[test]
    fn local_position_is_published_in_enu() {
        let mut b = connected();
        let s = b
            .on_vehicle(
                &vehicle(),
                &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                    time_boot_ms: 0,
                    x: 1.0,
                    y: 2.0,
                    z: -3.0,
                    vx: 0.5,
                    vy: 0.0,
                    vz: 0.0,
                }),
                0.5,
            )
            .unwrap();
        assert_eq!(s.position, [2.0, 1.0, 3.0]);
        assert_eq!(s.velocity, [0.0, 0.5, -0.0]);
        assert_eq!(s.header.tick, 100);
    }
}
