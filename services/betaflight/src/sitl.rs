//! Betaflight SITL's UDP packets (`src/platform/SIMULATOR/target/SITL/target.h`
//! and `sitl.c` of Betaflight 4.6.0), little-endian as the firmware's host.
//!
//! Ports are fixed in the firmware: it reads the vehicle state on UDP 9003
//! and RC frames on 9004, sends the motor outputs to 9002 (one packet per
//! state packet it receives) and serves MSP on TCP 5761.

/// SITL reads vehicle states here (UDP).
pub const STATE_PORT: u16 = 9003;
/// SITL reads RC frames here (UDP).
pub const RC_PORT: u16 = 9004;
/// SITL sends its motor outputs here (UDP).
pub const MOTOR_PORT: u16 = 9002;
/// SITL serves MSP here (TCP, its UART1).
pub const MSP_PORT: u16 = 5761;
/// RC channels of an RC frame.
pub const RC_CHANNELS: usize = 16;

/// `fdm_packet`: what the vehicle's sensors say.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StatePacket {
    /// Simulation time, s (the firmware only uses its differences).
    pub timestamp_s: f64,
    /// Body rates, rad/s, body FRD (x forward, y right, z down): the firmware
    /// negates y and z into its own FLU-signed gyro axes.
    pub gyro_frd: [f64; 3],
    /// Minus the specific force, m/s², body FRD … as the firmware negates
    /// every axis: send the specific force in FRD (level at rest: z = −g).
    pub accel_frd: [f64; 3],
    /// Attitude `[w, x, y, z]`, body FLU to world (z up): the firmware's own
    /// convention (roll right, pitch nose-down and heading clockwise positive).
    pub quat: [f64; 4],
    /// Velocity, m/s (used only by its virtual GPS).
    pub velocity: [f64; 3],
    /// Position, m (virtual GPS: longitude, latitude, altitude).
    pub position: [f64; 3],
    /// Static pressure, Pa.
    pub pressure_pa: f64,
}

impl StatePacket {
    /// Bytes on the wire: 18 doubles. Velocity goes before position (the
    /// firmware's order; the PyPI wrapper's `simulator.py` swaps them).
    pub const SIZE: usize = 18 * 8;

    /// The packet's bytes.
    pub fn encode(&self) -> [u8; Self::SIZE] {
        let mut out = [0u8; Self::SIZE];
        let values = std::iter::once(self.timestamp_s)
            .chain(self.gyro_frd)
            .chain(self.accel_frd)
            .chain(self.quat)
            .chain(self.velocity)
            .chain(self.position)
            .chain(std::iter::once(self.pressure_pa));
        for (chunk, v) in out.chunks_exact_mut(8).zip(values) {
            chunk.copy_from_slice(&v.to_le_bytes());
        }
        out
    }
}

/// `rc_packet`: a timestamp and 16 channels, µs (1000–2000).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RcPacket {
    /// Sender's time, µs (the firmware ignores it).
    pub timestamp_us: u64,
    /// Channels: roll, pitch, throttle, yaw (AETR), then AUX1… .
    pub channels: [u16; RC_CHANNELS],
}

impl RcPacket {
    /// Bytes on the wire: a double and 16 `uint16`.
    pub const SIZE: usize = 8 + 2 * RC_CHANNELS;

    /// The packet's bytes.
    pub fn encode(&self) -> [u8; Self::SIZE] {
        let mut out = [0u8; Self::SIZE];
        out[..8].copy_from_slice(&(self.timestamp_us as f64 * 1e-6).to_le_bytes());
        for (chunk, c) in out[8..].chunks_exact_mut(2).zip(self.channels) {
            chunk.copy_from_slice(&c.to_le_bytes());
        }
        out
    }

    /// A packet from its bytes; `None` if it has another size.
    pub fn decode(bytes: &[u8]) -> Option<Self> {
        if bytes.len() != Self::SIZE {
            return None;
        }
        let t = f64::from_le_bytes(bytes[..8].try_into().ok()?);
        let mut channels = [0u16; RC_CHANNELS];
        for (c, chunk) in channels.iter_mut().zip(bytes[8..].chunks_exact(2)) {
            *c = u16::from_le_bytes([chunk[0], chunk[1]]);
        }
        Some(Self {
            timestamp_us: (t * 1e6).max(0.0) as u64,
            channels,
        })
    }
}

/// `servo_packet`: four motor outputs in 0–1 (3D: −1–1), gazebo order.
/// Decoded into Betaflight's motor order 1–4 (rear right, front right, rear
/// left, front left): the firmware sends motor 2, 3, 4, 1.
pub fn decode_motors(bytes: &[u8]) -> Option<[f64; 4]> {
    if bytes.len() != 16 {
        return None;
    }
    let f = |i: usize| {
        f64::from(f32::from_le_bytes(
            bytes[4 * i..4 * i + 4].try_into().unwrap(),
        ))
    };
    Some([f(3), f(0), f(1), f(2)])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_state_packet_has_velocity_before_position() {
        let p = StatePacket {
            timestamp_s: 1.5,
            velocity: [7.0, 8.0, 9.0],
            position: [10.0, 11.0, 12.0],
            pressure_pa: 101_325.0,
            ..StatePacket::default()
        };
        let b = p.encode();
        let at = |i: usize| f64::from_le_bytes(b[8 * i..8 * i + 8].try_into().unwrap());
        assert_eq!(at(0), 1.5);
        assert_eq!([at(11), at(12), at(13)], [7.0, 8.0, 9.0]);
        assert_eq!([at(14), at(15), at(16)], [10.0, 11.0, 12.0]);
        assert_eq!(at(17), 101_325.0);
    }

    #[test]
    fn rc_packets_round_trip_and_motors_come_in_gazebo_order() {
        let mut channels = [1500u16; RC_CHANNELS];
        channels[2] = 1000;
        channels[4] = 1900;
        let p = RcPacket {
            timestamp_us: 2_000_000,
            channels,
        };
        assert_eq!(RcPacket::decode(&p.encode()), Some(p));
        assert_eq!(RcPacket::decode(&[0; 3]), None);
        let mut m = [0u8; 16];
        for (i, v) in [0.2f32, 0.3, 0.4, 0.1].iter().enumerate() {
            m[4 * i..4 * i + 4].copy_from_slice(&v.to_le_bytes());
        }
        let got = decode_motors(&m).unwrap();
        let want = [0.1f32, 0.2, 0.3, 0.4].map(f64::from);
        assert_eq!(got, want);
    }
}
