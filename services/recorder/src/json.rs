//! The JSON form of every sample, as the MCAP channels carry it.
//!
//! Exact both ways: numbers are written with the shortest representation that
//! reads back to the same `f64`, so a recording can be replayed into the very
//! samples that were recorded. JSON has no NaN: a non-finite number is written
//! as `null` and read back as NaN. 3-vectors are `{x, y, z}` and quaternions
//! `{x, y, z, w}`, the shapes of `foxglove.Vector3` and `foxglove.Quaternion`,
//! so a viewer's plot paths read `/vehicle/state.position.x`. The `reserved`
//! fields (always 0) are left out, except `SetpointSample::reserved`, which
//! carries the saturation flags and is written as `saturated`; the
//! monotonic-clock stamps are left out when they are 0 (lockstep).

pub use quad_ilc_core::learning::max_norm;
use quad_ilc_core::mission::Phase;
use quad_ilc_core::msg::Event;
use quad_ilc_core::msg::{
    Command, Correction, Header, LearnerStatus, MocapSample, SetpointSample, StateEstimate,
    VehicleState, MAX_HARMONICS,
};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// An `f64` that is `null` in JSON when not finite; `null` reads back as NaN.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Num(pub f64);

impl Serialize for Num {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        if self.0.is_finite() {
            s.serialize_f64(self.0)
        } else {
            s.serialize_none()
        }
    }
}

impl<'de> Deserialize<'de> for Num {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Ok(Num(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN)))
    }
}

/// `foxglove.Vector3`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: Num,
    /// y.
    pub y: Num,
    /// z.
    pub z: Num,
}

impl From<[f64; 3]> for Vector3 {
    fn from(a: [f64; 3]) -> Self {
        let [x, y, z] = a.map(Num);
        Self { x, y, z }
    }
}

impl From<Vector3> for [f64; 3] {
    fn from(v: Vector3) -> Self {
        [v.x.0, v.y.0, v.z.0]
    }
}

/// `foxglove.Quaternion` (our fields are `[w, x, y, z]`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: Num,
    /// y.
    pub y: Num,
    /// z.
    pub z: Num,
    /// w.
    pub w: Num,
}

impl From<[f64; 4]> for Quaternion {
    fn from(q: [f64; 4]) -> Self {
        let [w, x, y, z] = q.map(Num);
        Self { x, y, z, w }
    }
}

impl From<Quaternion> for [f64; 4] {
    fn from(q: Quaternion) -> Self {
        [q.w.0, q.x.0, q.y.0, q.z.0]
    }
}

fn is_zero(v: &u64) -> bool {
    *v == 0
}

/// A field of a sample and its JSON form, converted exactly both ways.
trait Field {
    /// The JSON form.
    type Json;
    /// The JSON form of the field.
    fn to_json(&self) -> Self::Json;
    /// The field of a JSON form.
    fn from_json(json: &Self::Json) -> Self;
}

impl Field for f64 {
    type Json = Num;
    fn to_json(&self) -> Num {
        Num(*self)
    }
    fn from_json(json: &Num) -> Self {
        json.0
    }
}

/// Fields that convert through `From` by value (vectors, quaternions).
macro_rules! field_via_from {
    ($($t:ty => $json:ty),* $(,)?) => {
        $(impl Field for $t {
            type Json = $json;
            fn to_json(&self) -> $json {
                (*self).into()
            }
            fn from_json(json: &$json) -> Self {
                (*json).into()
            }
        })*
    };
}

field_via_from!([f64; 3] => Vector3, [f64; 4] => Quaternion, u32 => u32, u64 => u64, [u32; 3] => [u32; 3]);

impl Field for Header {
    type Json = HeaderJson;
    fn to_json(&self) -> HeaderJson {
        self.into()
    }
    fn from_json(json: &HeaderJson) -> Self {
        json.into()
    }
}

/// `From` both ways between a sample type and its JSON form. The fields
/// named in the braces are the same in both, converted through [`Field`];
/// `to_json`/`from_json` give the fields of the one side computed from the
/// other, as expressions of the source `$s`.
macro_rules! json_form {
    (
        $msg:ident <=> $json:ident, |$s:ident| { $($field:ident),* $(,)? }
        to_json { $($jf:ident: $jv:expr),* $(,)? }
        from_json { $($mf:ident: $mv:expr),* $(,)? }
    ) => {
        impl From<&$msg> for $json {
            fn from($s: &$msg) -> Self {
                Self {
                    $($field: Field::to_json(&$s.$field),)*
                    $($jf: $jv,)*
                }
            }
        }

        impl From<&$json> for $msg {
            fn from($s: &$json) -> Self {
                Self {
                    $($field: Field::from_json(&$s.$field),)*
                    $($mf: $mv,)*
                }
            }
        }
    };
}

/// [`Header`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HeaderJson {
    /// Sequence number.
    pub seq: u64,
    /// Control tick.
    pub tick: u64,
    /// Experiment time, s.
    pub time_s: Num,
    /// Capture time of the originating mocap frame, s.
    pub capture_time_s: Num,
    /// Monotonic clock at the originating mocap sample, ns (absent: 0).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub origin_mono_ns: u64,
    /// Monotonic clock at publication, ns (absent: 0).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub publish_mono_ns: u64,
}

json_form!(Header <=> HeaderJson, |h| {
    seq, tick, time_s, capture_time_s, origin_mono_ns, publish_mono_ns,
} to_json {} from_json {});

/// [`VehicleState`] (`quad_ilc.VehicleState`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct VehicleStateJson {
    pub header: HeaderJson,
    pub position: Vector3,
    pub velocity: Vector3,
    pub attitude: Quaternion,
    pub body_rates: Vector3,
    pub thrust_mps2: Num,
    pub failsafe: u32,
}

json_form!(VehicleState <=> VehicleStateJson, |s| {
    header, position, velocity, attitude, body_rates, thrust_mps2, failsafe,
} to_json {} from_json { reserved: 0 });

/// [`MocapSample`] (`quad_ilc.MocapSample`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct MocapJson {
    pub header: HeaderJson,
    pub frame: u64,
    pub position: Vector3,
    pub attitude: Quaternion,
    pub tracked: u32,
}

json_form!(MocapSample <=> MocapJson, |s| {
    header, frame, position, attitude, tracked,
} to_json {} from_json { reserved: 0 });

/// [`StateEstimate`] (`quad_ilc.StateEstimate`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct EstimateJson {
    pub header: HeaderJson,
    pub position: Vector3,
    pub velocity: Vector3,
    pub attitude: Quaternion,
    pub measurement_age_s: Num,
    pub stale: u32,
    pub initialised: u32,
}

json_form!(StateEstimate <=> EstimateJson, |s| {
    header, position, velocity, attitude, measurement_age_s, stale, initialised,
} to_json {} from_json {});

/// [`Command`] (`quad_ilc.Command`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct CommandJson {
    pub header: HeaderJson,
    pub thrust_mps2: Num,
    pub body_rates: Vector3,
    pub setpoint_position: Vector3,
    pub setpoint_velocity: Vector3,
    pub fallback: u32,
}

json_form!(Command <=> CommandJson, |c| {
    header, thrust_mps2, body_rates, setpoint_position, setpoint_velocity, fallback,
} to_json {} from_json { reserved: 0 });

/// [`SetpointSample`] (`quad_ilc.SetpointSample`), with the tracking error
/// `measured − nominal` added for plotting (ignored when read back).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct SetpointJson {
    pub header: HeaderJson,
    pub period_index: u64,
    pub correction_iteration: u64,
    pub period_start_s: Num,
    pub time_in_period_s: Num,
    pub lambda: Num,
    pub nominal_position: Vector3,
    pub setpoint_position: Vector3,
    pub measured_position: Vector3,
    pub measured_valid: u32,
    /// Saturation flags of the tick (`SetpointSample::SATURATED_*`), 0 when none.
    #[serde(default)]
    pub saturated: u32,
    #[serde(default)]
    pub error_m: Vector3,
    #[serde(default)]
    pub error_norm_m: Num,
    /// Flight phase of the tick (`"takeoff"`, `"learning"`, …); recordings made
    /// before the mission existed flew only the learning phase.
    #[serde(default = "learning_phase")]
    pub phase: String,
    /// Weight of the learnt correction in the set point, 0–1.
    #[serde(default)]
    pub correction_weight: Num,
}

fn learning_phase() -> String {
    Phase::Learning.name().to_string()
}

/// The tracking error `measured − nominal` of a set-point sample, m.
pub fn tracking_error(s: &SetpointSample) -> [f64; 3] {
    [
        s.measured_position[0] - s.nominal_position[0],
        s.measured_position[1] - s.nominal_position[1],
        s.measured_position[2] - s.nominal_position[2],
    ]
}

/// The Euclidean norm of a 3-vector.
fn norm(e: [f64; 3]) -> f64 {
    (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt()
}

json_form!(SetpointSample <=> SetpointJson, |s| {
    header,
    period_index,
    correction_iteration,
    period_start_s,
    time_in_period_s,
    lambda,
    nominal_position,
    setpoint_position,
    measured_position,
    measured_valid,
} to_json {
    saturated: s.reserved,
    error_m: tracking_error(s).into(),
    error_norm_m: Num(norm(tracking_error(s))),
    phase: Phase::from_code(s.phase).map_or_else(|| s.phase.to_string(), |p| p.name().to_string()),
    correction_weight: Num(f64::from(s.correction_weight)),
} from_json {
    reserved: s.saturated,
    phase: Phase::ALL
        .iter()
        .find(|p| p.name() == s.phase)
        .map_or(0, |p| p.code()),
    correction_weight: s.correction_weight.0 as f32,
});

/// [`LearnerStatus`] (`quad_ilc.LearnerStatus`): the event bits spelled out,
/// the norms ‖E(kΩ0)‖ for k = 0..=N only, and their maximum.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct StatusJson {
    pub header: HeaderJson,
    pub period_index: u64,
    pub iteration: u64,
    pub events: u32,
    pub measured: bool,
    pub updated: bool,
    pub discarded: bool,
    pub speed_changed: bool,
    pub finished: bool,
    #[serde(default)]
    pub rolled_back: bool,
    #[serde(default)]
    pub clipped: bool,
    #[serde(default)]
    pub saturated: bool,
    pub harmonics: u32,
    pub lambda: Num,
    pub period_s: Num,
    pub step_size: Num,
    pub coefficient_norms_m: Vec<Num>,
    pub max_coefficient_norm_m: Num,
    pub peak_error_m: Num,
    pub rms_error_m: Num,
    pub samples_used: u32,
    pub samples_missing: u32,
    #[serde(default)]
    pub saturated_thrust: u32,
    #[serde(default)]
    pub saturated_tilt: u32,
    #[serde(default)]
    pub saturated_rates: [u32; 3],
    #[serde(default)]
    pub clipped_total: u32,
    #[serde(default)]
    pub rolled_back_total: u32,
    #[serde(default)]
    pub z_update_held: u32,
    #[serde(default)]
    pub saturated_error_share: Num,
    #[serde(default)]
    pub thrust_saturated_error_share: Num,
}

/// The norms ‖E(kΩ0)‖ of a status for k = 0..=N.
fn used_norms(s: &LearnerStatus) -> &[f64] {
    &s.coefficient_norms[..=(s.harmonics as usize).min(MAX_HARMONICS)]
}

/// The norms of a status read back: those given (at most `MAX_HARMONICS + 1`), then 0.
fn norms_of(json: &[Num]) -> [f64; MAX_HARMONICS + 1] {
    let mut norms = [0.0; MAX_HARMONICS + 1];
    for (k, v) in json.iter().take(MAX_HARMONICS + 1).enumerate() {
        norms[k] = v.0;
    }
    norms
}

json_form!(LearnerStatus <=> StatusJson, |s| {
    header,
    period_index,
    iteration,
    events,
    harmonics,
    lambda,
    period_s,
    step_size,
    peak_error_m,
    rms_error_m,
    samples_used,
    samples_missing,
    saturated_thrust,
    saturated_tilt,
    saturated_rates,
    clipped_total,
    rolled_back_total,
    z_update_held,
    saturated_error_share,
    thrust_saturated_error_share,
} to_json {
    measured: s.has(Event::Measured),
    updated: s.has(Event::Updated),
    discarded: s.has(Event::Discarded),
    speed_changed: s.has(Event::SpeedChanged),
    finished: s.has(Event::Finished),
    rolled_back: s.has(Event::RolledBack),
    clipped: s.has(Event::Clipped),
    saturated: s.has(Event::Saturated),
    coefficient_norms_m: used_norms(s).iter().map(|v| Num(*v)).collect(),
    max_coefficient_norm_m: Num(max_norm(used_norms(s))),
} from_json {
    coefficient_norms: norms_of(&s.coefficient_norms_m),
});

/// One coefficient P̄(kΩ0) of a correction, per axis, m.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CoefficientJson {
    /// Harmonic k.
    pub k: u32,
    /// Real parts.
    pub re: Vector3,
    /// Imaginary parts.
    pub im: Vector3,
}

/// [`Correction`] (`quad_ilc.Correction`), coefficients k = 0..=N only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct CorrectionJson {
    pub header: HeaderJson,
    pub iteration: u64,
    pub apply_from_period: u64,
    pub lambda: Num,
    pub period_s: Num,
    pub harmonics: u32,
    pub coefficients: Vec<CoefficientJson>,
}

impl From<&Correction> for CorrectionJson {
    fn from(c: &Correction) -> Self {
        let n = (c.harmonics as usize).min(MAX_HARMONICS);
        Self {
            header: (&c.header).into(),
            iteration: c.iteration,
            apply_from_period: c.apply_from_period,
            lambda: Num(c.lambda),
            period_s: Num(c.period_s),
            harmonics: c.harmonics,
            coefficients: (0..=n)
                .map(|k| CoefficientJson {
                    k: k as u32,
                    re: c.coefficients_re[k].into(),
                    im: c.coefficients_im[k].into(),
                })
                .collect(),
        }
    }
}

impl From<&CorrectionJson> for Correction {
    fn from(c: &CorrectionJson) -> Self {
        let mut out = Correction {
            header: (&c.header).into(),
            iteration: c.iteration,
            apply_from_period: c.apply_from_period,
            lambda: c.lambda.0,
            period_s: c.period_s.0,
            harmonics: c.harmonics,
            ..Correction::default()
        };
        for p in &c.coefficients {
            let k = p.k as usize;
            if k <= MAX_HARMONICS {
                out.coefficients_re[k] = p.re.into();
                out.coefficients_im[k] = p.im.into();
            }
        }
        out
    }
}

/// `time` of the Foxglove schemas.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Time {
    /// Whole seconds.
    pub sec: u64,
    /// Nanoseconds, 0..1e9.
    pub nsec: u32,
}

impl Time {
    /// From nanoseconds.
    pub fn from_ns(ns: u64) -> Self {
        Self {
            sec: ns / 1_000_000_000,
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
}

/// `foxglove.Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position, m.
    pub position: Vector3,
    /// Orientation.
    pub orientation: Quaternion,
}

impl Pose {
    /// A pose at `position` with `attitude` (`[w, x, y, z]`).
    pub fn new(position: [f64; 3], attitude: [f64; 4]) -> Self {
        Self {
            position: position.into(),
            orientation: attitude.into(),
        }
    }
}

/// `foxglove.PoseInFrame`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PoseInFrame<'a> {
    /// Time of the pose.
    pub timestamp: Time,
    /// Frame of reference.
    pub frame_id: &'a str,
    /// The pose.
    pub pose: Pose,
}

/// `foxglove.PosesInFrame`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PosesInFrame<'a> {
    /// Time of the poses.
    pub timestamp: Time,
    /// Frame of reference.
    pub frame_id: &'a str,
    /// The poses.
    pub poses: Vec<Pose>,
}

/// Nanoseconds of an experiment time in seconds (0 for negative or non-finite).
pub fn ns_of(time_s: f64) -> u64 {
    if time_s.is_finite() && time_s > 0.0 {
        (time_s * 1e9).round() as u64
    } else {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn roundtrip<T, J>(value: &T) -> T
    where
        for<'a> J: From<&'a T> + Serialize + serde::de::DeserializeOwned,
        for<'a> T: From<&'a J>,
    {
        let text = serde_json::to_string(&J::from(value)).unwrap();
        let back: J = serde_json::from_str(&text).unwrap();
        T::from(&back)
    }

    #[test]
    fn samples_read_back_bit_for_bit() {
        let mut s = LearnerStatus {
            harmonics: 3,
            lambda: 0.7,
            period_s: 4.694_123_456_789_1,
            events: Event::Measured.bit() | Event::Updated.bit(),
            peak_error_m: 1.0e-7 / 3.0,
            ..LearnerStatus::default()
        };
        s.header.capture_time_s = f64::NAN;
        s.header.publish_mono_ns = 17;
        s.coefficient_norms[2] = 0.123_456_789_012_345_67;
        let back = roundtrip::<LearnerStatus, StatusJson>(&s);
        assert!(back.header.capture_time_s.is_nan());
        let mut b = back;
        b.header.capture_time_s = s.header.capture_time_s;
        assert_eq!(
            b.coefficient_norms[2].to_bits(),
            s.coefficient_norms[2].to_bits()
        );
        assert_eq!(b.peak_error_m.to_bits(), s.peak_error_m.to_bits());
        assert_eq!(b.header.publish_mono_ns, 17);

        let mut c = Correction {
            harmonics: 2,
            lambda: 0.75,
            ..Correction::default()
        };
        c.coefficients_im[2][1] = -0.1 / 7.0;
        assert_eq!(roundtrip::<Correction, CorrectionJson>(&c), c);

        let sp = SetpointSample {
            measured_position: [1.0 / 3.0, 2.0, -0.5],
            nominal_position: [0.25, 2.0, -0.5],
            lambda: 0.7,
            ..SetpointSample::default()
        };
        assert_eq!(roundtrip::<SetpointSample, SetpointJson>(&sp), sp);
    }

    #[test]
    fn quaternions_use_the_foxglove_field_names() {
        let j = serde_json::to_value(Quaternion::from([1.0, 0.0, 0.5, 0.0])).unwrap();
        assert_eq!(j["w"], 1.0);
        assert_eq!(j["y"], 0.5);
    }
}
