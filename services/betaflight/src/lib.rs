//! Vehicle processes for Betaflight flight controllers.
//!
//! - `betaflight-bridge` ([`bridge`]): the controller's commands (body rates
//!   and collective thrust, the paper's interface) as RC channels for
//!   Betaflight in acro mode: rates through the inverse of the firmware's own
//!   rate curve ([`rates`], read over [`msp`]), thrust through a throttle
//!   calibration; arming on an AUX channel only on the operator's command;
//!   the firmware's attitude, rates, armed state and modes read back over MSP.
//! - `betaflight-sim` ([`sim`]): a motor-level vehicle for Betaflight SITL
//!   (the firmware built for the host, `scripts/betaflight-sitl`): it sends
//!   the firmware the sensor packets it expects ([`sitl`]), flies the motor
//!   outputs it gets back (`quad_ilc_core::rotors`), publishes `vehicle/state`
//!   as plant-sim does, and plays the vehicle's radio receiver.

pub mod bridge;
pub mod crsf;
pub mod msp;
pub mod rates;
pub mod sim;
pub mod sitl;
