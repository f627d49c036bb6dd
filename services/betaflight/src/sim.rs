//! `betaflight-sim`: the motor-level vehicle for Betaflight SITL, in real
//! time (the firmware runs on the wall clock).
//!
//! Every integration step (`plant.rate_hz`, 1 kHz by default) it sends the
//! firmware a [`StatePacket`] of the vehicle's sensors (gyro, accelerometer,
//! attitude, velocity, position, pressure), takes the newest motor outputs
//! the firmware sent back, and integrates the rigid body they drive
//! (`Plant::with_motors`). Each control tick it publishes `vehicle/state` as
//! plant-sim does, so mocap-feed, observer, controller and learner are the
//! same as with plant-sim.
//!
//! With `betaflight.rc = "udp"` it also plays the vehicle's radio receiver
//! (with `"msp"` the bridge talks to the firmware's own MSP receiver, and
//! the firmware's RX-loss detection is the failsafe's input): the bridge's RC frames arrive
//! on `betaflight.receiver_port` and go on to the firmware. A receiver
//! without frames for `betaflight.receiver_timeout_s` declares signal loss;
//! SITL's UDP receiver never does by itself, so the simulated receiver then
//! keeps sending the last sticks with Betaflight's FAILSAFE switch
//! (`betaflight.failsafe_channel`) high, the firmware's failsafe input.

use crate::sitl::{decode_motors, RcPacket, StatePacket, MOTOR_PORT, RC_PORT, STATE_PORT};
use anyhow::Context;
use quad_ilc_core::config::ClockMode;
use quad_ilc_core::dynamics::Plant;
use quad_ilc_core::experiment::{initial_position, tick_time};
use quad_ilc_core::hardware::RcLink;
use quad_ilc_core::maneuver::Maneuver;
use quad_ilc_core::math::Vec3;
use quad_ilc_kit::{secs, topics, ServiceKit};
use quad_ilc_transport::{mono_ns, Pacer};
use std::net::UdpSocket;
use std::time::{Duration, Instant};

/// Longest gap between the firmware's motor packets before the simulated
/// ESCs stop the motors (the firmware sends one per sensor packet, 1 ms).
pub const MOTOR_TIMEOUT: Duration = Duration::from_millis(50);

/// Sensor packets the firmware has had without answering with a motor
/// packet before betaflight-sim warns that its loop is not running.
pub const FIRST_MOTORS_WITHIN: Duration = Duration::from_secs(5);

/// The warning when the firmware has sent no motor packet within
/// [`FIRST_MOTORS_WITHIN`] of the first sensor packet.
pub const NO_MOTORS_WARNING: &str = "no motor outputs from the firmware";

/// Pressure of the standard atmosphere at `altitude_m` above sea level, Pa.
pub fn pressure_pa(altitude_m: f64) -> f64 {
    101_325.0 * (1.0 - 2.25577e-5 * altitude_m).powf(5.25588)
}

/// The firmware's sensor packet for the vehicle's state at `time_s`.
pub fn state_packet(plant: &Plant, time_s: f64) -> StatePacket {
    let (rates, specific) = plant.imu();
    let q = plant.attitude();
    let s = plant.position();
    // FLU → FRD: y and z change sign.
    let frd = |v: Vec3| [v.x, -v.y, -v.z];
    StatePacket {
        timestamp_s: time_s,
        gyro_frd: frd(rates),
        accel_frd: frd(specific),
        quat: [q.w, q.i, q.j, q.k],
        velocity: [0.0; 3],
        position: [s.x, s.y, s.z],
        pressure_pa: pressure_pa(s.z),
    }
}

/// The simulated receiver: forwards the bridge's frames, and after
/// `timeout` without one sends the last sticks with the failsafe switch up.
#[derive(Debug)]
pub struct Receiver {
    timeout: Duration,
    failsafe_index: usize,
    last: Option<(Instant, RcPacket)>,
    lost: bool,
    /// Frames received from the bridge.
    pub frames: u64,
}

impl Receiver {
    /// A receiver declaring signal loss after `timeout`, raising the AUX
    /// channel `failsafe_channel` (1-based) then.
    pub fn new(timeout: Duration, failsafe_channel: u8) -> Self {
        Self {
            timeout,
            failsafe_index: 3 + usize::from(failsafe_channel),
            last: None,
            lost: false,
            frames: 0,
        }
    }

    /// A frame from the bridge arrived at `now`: what to send the firmware.
    pub fn on_frame(&mut self, frame: RcPacket, now: Instant) -> RcPacket {
        if self.frames == 0 {
            tracing::info!("receiver: first RC frame {:?}", frame.channels);
        }
        self.frames += 1;
        if self.lost {
            tracing::warn!("receiver: frames are back; failsafe switch released");
        }
        self.lost = false;
        self.last = Some((now, frame));
        frame
    }

    /// Without frames since `timeout`: the failsafe frame to send (each call);
    /// `None` while the link is fresh or before the first frame.
    pub fn on_silence(&mut self, now: Instant) -> Option<RcPacket> {
        let (at, last) = self.last?;
        if now.duration_since(at) < self.timeout {
            return None;
        }
        if !self.lost {
            tracing::warn!(
                "receiver: no RC frame for {:?}: signal lost, failsafe switch up",
                self.timeout
            );
        }
        self.lost = true;
        let mut frame = last;
        frame.channels[self.failsafe_index] = 2000;
        Some(frame)
    }

    /// True while the receiver reports signal loss.
    pub fn lost(&self) -> bool {
        self.lost
    }
}

/// Runs the vehicle until shutdown.
pub fn run(kit: &ServiceKit) -> anyhow::Result<()> {
    let cfg = &kit.cfg;
    if kit.clock() != ClockMode::RealTime {
        return Err(quad_ilc_core::config::ConfigError::Invalid {
            key: "launch.clock".into(),
            reason: "betaflight-sim runs in real time only (the firmware keeps the wall clock)"
                .into(),
        }
        .into());
    }
    let maneuver = Maneuver::design(&cfg.maneuver).context("maneuver")?;
    let mut plant = Plant::with_motors(
        cfg.plant.clone(),
        cfg.rotors.clone(),
        initial_position(&maneuver),
    );
    let step = 1.0 / cfg.plant.rate_hz;
    let per_tick = (cfg.plant.rate_hz / cfg.experiment.control_rate_hz).round() as u64;
    let firmware = UdpSocket::bind("127.0.0.1:0").context("a UDP socket for the firmware")?;
    let motors = UdpSocket::bind(("127.0.0.1", MOTOR_PORT)).with_context(|| {
        format!("UDP port {MOTOR_PORT} (the SITL's motor outputs) is taken: is another betaflight-sim running?")
    })?;
    motors.set_nonblocking(true)?;
    let receiver_port = cfg.betaflight.receiver_port;
    // With MSP RC the bridge talks to the firmware's own MSP receiver, and
    // any UDP RC frame would switch the SITL to its UDP receiver for good.
    let radio = if cfg.betaflight.rc == RcLink::Udp {
        let radio = UdpSocket::bind(("127.0.0.1", receiver_port))
            .with_context(|| format!("UDP port {receiver_port} (betaflight.receiver_port)"))?;
        radio.set_nonblocking(true)?;
        Some(radio)
    } else {
        tracing::info!(
            rc = ?cfg.betaflight.rc,
            "RC does not pass through betaflight-sim: the simulated receiver is off"
        );
        None
    };
    let mut receiver = Receiver::new(
        secs(cfg.betaflight.receiver_timeout_s),
        cfg.betaflight.failsafe_channel,
    );
    let state_pub = kit.publisher(topics::VEHICLE_STATE)?;
    kit.wait_for_subscribers(&[(&state_pub, 1)])?;
    let pacer = Pacer::new(secs(step))?;
    let mut waiter = kit.waiter();
    let key = waiter.attach_pacer(&pacer)?;
    tracing::info!(
        rate_hz = cfg.plant.rate_hz,
        receiver_port,
        "betaflight-sim running: sensors to UDP {STATE_PORT}, motors from {MOTOR_PORT}, RC to {RC_PORT}"
    );
    let (mut n, mut last_failsafe_frame) = (0u64, None::<Instant>);
    let mut published = u64::MAX;
    let mut outputs = [0.0; 4];
    let (mut motor_packets, mut missed) = (0u64, 0u64);
    let mut last_motor = Instant::now();
    let (first_sent, mut warned) = (Instant::now(), false);
    loop {
        let wake = waiter.wait(Duration::from_secs(1))?;
        if wake.shutdown() {
            tracing::info!(motor_packets, steps = n, "betaflight-sim stopping");
            return Ok(());
        }
        if !wake.ticked(key) {
            continue;
        }
        let mut buf = [0u8; 64];
        while let Ok(len) = motors.recv(&mut buf) {
            if let Some(m) = decode_motors(&buf[..len]) {
                if motor_packets == 0 {
                    tracing::info!("first motor outputs from the firmware: {m:?}");
                }
                outputs = m;
                motor_packets += 1;
                last_motor = Instant::now();
            }
        }
        let now = Instant::now();
        while let Some(Ok(len)) = radio.as_ref().map(|r| r.recv(&mut buf)) {
            if let Some(frame) = RcPacket::decode(&buf[..len]) {
                let out = receiver.on_frame(frame, now);
                firmware.send_to(&out.encode(), ("127.0.0.1", RC_PORT))?;
            }
        }
        if let Some(frame) = receiver.on_silence(now) {
            // A receiver in failsafe keeps its output frame rate (50 Hz).
            if last_failsafe_frame
                .is_none_or(|t| now.duration_since(t) >= Duration::from_millis(20))
            {
                firmware.send_to(&frame.encode(), ("127.0.0.1", RC_PORT))?;
                last_failsafe_frame = Some(now);
            }
        }
        if motor_packets == 0 && !warned && now.duration_since(first_sent) > FIRST_MOTORS_WITHIN {
            // Betaflight SITL answers each sensor packet with its motors,
            // disarmed too; silence means its loop is not running.
            tracing::warn!(
                "{NO_MOTORS_WARNING} {FIRST_MOTORS_WITHIN:?} after the first sensor packet: the firmware's loop is not running (is it listening on UDP {STATE_PORT} and sending to {MOTOR_PORT}?)"
            );
            warned = true;
        }
        // An ESC stops its motor when its signal stops (the firmware stalled
        // or died): no motor packet for MOTOR_TIMEOUT, motors off.
        if motor_packets > 0 && now.duration_since(last_motor) > MOTOR_TIMEOUT {
            if outputs != [0.0; 4] {
                tracing::warn!(
                    "no motor outputs from the firmware for {MOTOR_TIMEOUT:?}: motors stopped"
                );
            }
            outputs = [0.0; 4];
        }
        plant.apply_motors(outputs);
        if n / per_tick != published {
            published = n / per_tick;
            let tick = published;
            let mut state =
                plant.state_sample(tick, tick_time(tick, cfg.experiment.control_rate_hz));
            state.failsafe = u32::from(receiver.lost());
            state.header.publish_mono_ns = mono_ns();
            state_pub.send(&state)?;
        }
        let packet = state_packet(&plant, n as f64 * step);
        firmware.send_to(&packet.encode(), ("127.0.0.1", STATE_PORT))?;
        // Steps the process was too busy to run are flown on the same motors.
        let steps = 1 + pacer.missed() - missed;
        missed = pacer.missed();
        for _ in 0..steps {
            plant.advance(step);
        }
        n += steps;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_receiver_raises_the_failsafe_switch_only_after_its_timeout() {
        let t0 = Instant::now();
        let mut r = Receiver::new(Duration::from_millis(150), 2);
        assert_eq!(r.on_silence(t0), None, "nothing before the first frame");
        let mut frame = RcPacket {
            timestamp_us: 0,
            channels: [1500; 16],
        };
        frame.channels[4] = 2000;
        assert_eq!(r.on_frame(frame, t0), frame);
        assert_eq!(r.on_silence(t0 + Duration::from_millis(100)), None);
        let lost = r.on_silence(t0 + Duration::from_millis(200)).unwrap();
        assert!(r.lost());
        assert_eq!(lost.channels[5], 2000, "AUX2 up");
        assert_eq!(lost.channels[4], 2000, "the rest as last received");
        r.on_frame(frame, t0 + Duration::from_millis(300));
        assert!(!r.lost());
    }

    #[test]
    fn level_at_rest_the_firmware_reads_one_g_up() {
        let cfg = quad_ilc_core::dynamics::PlantConfig::default();
        let plant = Plant::with_motors(cfg, Default::default(), Vec3::zeros());
        let p = state_packet(&plant, 0.0);
        assert_eq!(p.gyro_frd, [0.0; 3]);
        // FRD specific force: −g along z (the firmware negates it to +1 g).
        assert!(
            (p.accel_frd[2] + quad_ilc_core::math::GRAVITY).abs() < 1e-9,
            "{:?}",
            p.accel_frd
        );
        assert_eq!(p.quat, [1.0, 0.0, 0.0, 0.0]);
        assert!((p.pressure_pa - 101_325.0).abs() < 1e-9);
    }
}
