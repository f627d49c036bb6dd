//! CRSF (Crossfire / ExpressLRS receiver protocol) RC frames, as a receiver
//! sends them to a flight controller's UART at 420 000 baud: the bridge's
//! `rc = "crsf"` link, for a flight controller whose receiver is serial
//! CRSF (`serialrx_provider = CRSF`), through a USB-UART adapter wired to
//! its RX pad.
//!
//! Frame `RC_CHANNELS_PACKED` (0x16): address 0xC8 (flight controller),
//! length 24 (type + 22 bytes + CRC), type, 16 channels of 11 bits packed
//! least significant bit first, CRC-8/DVB-S2 (polynomial 0xD5) over type and
//! payload. Betaflight reads a channel value v as 881 + 0.62477120195241·v
//! µs (`rx/crsf.c`: 172 → 988 µs, 991 → 1500 µs, 1810 → 2012 µs).

/// Flight controller address (the frame's first byte).
pub const ADDRESS_FLIGHT_CONTROLLER: u8 = 0xC8;
/// Frame type of 16 packed 11-bit channels.
pub const RC_CHANNELS_PACKED: u8 = 0x16;
/// Channels in a frame.
pub const CHANNELS: usize = 16;
/// Payload bytes of a frame (16 × 11 bits).
pub const PAYLOAD: usize = 22;
/// Bytes of a whole frame.
pub const FRAME: usize = PAYLOAD + 4;
/// Betaflight's µs per channel step (`CRSF_RC_CHANNEL_SCALE_LEGACY`).
pub const SCALE_US: f64 = 0.624_771_201_952_41;
/// Betaflight's µs at channel value 0.
pub const OFFSET_US: f64 = 881.0;

/// CRC-8/DVB-S2 (polynomial 0xD5, initial 0) of `bytes`.
pub fn crc8_dvb_s2(bytes: &[u8]) -> u8 {
    bytes.iter().fold(0u8, |mut crc, b| {
        crc ^= b;
        for _ in 0..8 {
            crc = if crc & 0x80 != 0 {
                (crc << 1) ^ 0xD5
            } else {
                crc << 1
            };
        }
        crc
    })
}

/// The 11-bit channel value Betaflight reads as `us` (988–2012 µs: 172–1811).
pub fn value(us: u16) -> u16 {
    ((f64::from(us) - OFFSET_US) / SCALE_US)
        .round()
        .clamp(172.0, 1811.0) as u16
}

/// What Betaflight makes of a channel value, µs.
pub fn microseconds(value: u16) -> f64 {
    OFFSET_US + SCALE_US * f64::from(value)
}

/// Packs 16 channel values (11 bits each) least significant bit first.
pub fn pack(values: &[u16; CHANNELS]) -> [u8; PAYLOAD] {
    let mut out = [0u8; PAYLOAD];
    for (i, v) in values.iter().enumerate() {
        let v = u32::from(*v & 0x7ff);
        for bit in 0..11 {
            if v >> bit & 1 != 0 {
                let at = i * 11 + bit;
                out[at / 8] |= 1 << (at % 8);
            }
        }
    }
    out
}

/// Unpacks 16 channel values.
pub fn unpack(payload: &[u8; PAYLOAD]) -> [u16; CHANNELS] {
    std::array::from_fn(|i| {
        (0..11).fold(0u16, |v, bit| {
            let at = i * 11 + bit;
            v | (u16::from(payload[at / 8] >> (at % 8) & 1) << bit)
        })
    })
}

/// The frame of RC channels given in µs (missing channels: 1500 µs for the
/// sticks' neutral would be wrong for throttle and switches, so callers
/// give all 16).
pub fn frame(channels_us: &[u16; CHANNELS]) -> [u8; FRAME] {
    let payload = pack(&channels_us.map(value));
    let mut out = [0u8; FRAME];
    out[0] = ADDRESS_FLIGHT_CONTROLLER;
    out[1] = (PAYLOAD + 2) as u8;
    out[2] = RC_CHANNELS_PACKED;
    out[3..3 + PAYLOAD].copy_from_slice(&payload);
    out[FRAME - 1] = crc8_dvb_s2(&out[2..FRAME - 1]);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Betaflight's own test vector (`src/test/unit/rx_crsf_unittest.cc`,
    /// `capturedData`): a receiver's frame whose first four channels it
    /// decodes to 189, 993, 978, 983 (999, 1501, 1492 … µs), CRC 0x6C.
    const CAPTURED: [u8; FRAME] = [
        0x00, 0x18, 0x16, 0xBD, 0x08, 0x9F, 0xF4, 0xAE, 0xF7, 0xBD, 0xEF, 0x7D, 0xEF, 0xFB, 0xAD,
        0xFD, 0x45, 0x2B, 0x5A, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x6C,
    ];

    #[test]
    fn a_captured_receiver_frame_unpacks_and_packs_as_betaflight_reads_it() {
        let payload: [u8; PAYLOAD] = CAPTURED[3..3 + PAYLOAD].try_into().unwrap();
        let values = unpack(&payload);
        assert_eq!(values[..4], [189, 993, 978, 983]);
        assert_eq!(pack(&values), payload);
        assert_eq!(crc8_dvb_s2(&CAPTURED[2..FRAME - 1]), 0x6C);
        assert_eq!(microseconds(189) as u16, 999);
        assert_eq!(microseconds(993) as u16, 1501);
    }

    #[test]
    fn betaflights_bit_layout_and_the_end_points() {
        // Betaflight's TestCrsfFrameStatusUnpacking: channel 3 = 172 at bits
        // 33–43, channel 5 = 992 at bits 55–65, channel 7 = 1811 at 77–87.
        let mut v = [0u16; CHANNELS];
        v[0] = 0x7ff;
        v[1] = 0x1f;
        v[3] = 172;
        v[5] = 992;
        v[7] = 1811;
        let p = pack(&v);
        assert_eq!(
            p[..11],
            [0xFF, 0xFF, 0x00, 0x00, 0x58, 0x01, 0x00, 0xf0, 0x01, 0x60, 0xe2]
        );
        // Betaflight decodes with 881 µs, not its comment's 880.54: the
        // inverse of what it computes is 991 for 1500 µs (1500.15 back).
        assert_eq!((value(988), value(1500), value(2012)), (172, 991, 1810));
        assert_eq!(microseconds(991).round(), 1500.0);
        assert_eq!(value(500), 172, "clamped to the protocol's range");
    }

    #[test]
    fn a_frame_carries_every_channel_within_a_microsecond() {
        let us: [u16; CHANNELS] = std::array::from_fn(|i| 1000 + 60 * i as u16);
        let f = frame(&us);
        assert_eq!((f[0], f[1], f[2]), (0xC8, 24, 0x16));
        assert_eq!(f[FRAME - 1], crc8_dvb_s2(&f[2..FRAME - 1]));
        let back = unpack(&f[3..3 + PAYLOAD].try_into().unwrap());
        for (u, v) in us.iter().zip(back) {
            assert!((microseconds(v) - f64::from(*u)).abs() <= 0.32, "{u} {v}");
        }
    }
}
