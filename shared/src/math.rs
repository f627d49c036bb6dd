//! Type aliases shared by every module, in the style of rapier's `math` module.
//!
//! All quantities are SI: metres, seconds, radians, metres per second squared.

/// A 3-vector of `f64` (position in m, velocity in m/s, …; the unit is the field's).
pub type Vec3 = nalgebra::Vector3<f64>;
/// A 3×3 matrix of `f64` (rotation matrices, gains).
pub type Mat3 = nalgebra::Matrix3<f64>;
/// A unit quaternion (attitude, body to world).
pub type Quat = nalgebra::UnitQuaternion<f64>;
/// A complex number (Fourier coefficients, transfer-function values).
pub type Complex = nalgebra::Complex<f64>;

/// Standard gravity, m/s².
pub const GRAVITY: f64 = 9.81;
