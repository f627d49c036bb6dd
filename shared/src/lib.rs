//! quad-ilc-core: frequency-domain iterative learning for periodic quadrocopter maneuvers.
//!
//! The pure math of the system of Hehn & D'Andrea, "A Frequency Domain Iterative
//! Feed-Forward Learning Scheme for High Performance Periodic Quadrocopter
//! Maneuvers". Nothing here does I/O, reads a clock or talks to another process:
//! time is always an argument. The services in `services/` are thin adapters
//! around these components.
//!
//! | module | paper |
//! |---|---|
//! | [`maneuver`] | Section V-A, the figure-eight; (25)–(27) time scaling |
//! | [`dynamics`] | (1)–(4) and the unmodelled effects; (10) as the `nominal` plant |
//! | [`control`] | (5)–(9) |
//! | [`mocap`], [`observer`] | Section V: motion capture and the Luenberger observer |
//! | [`fourier`] | (11)–(17) |
//! | [`learning`] | (18)–(19), (29), (30), Section V-B |
//! | [`identification`] | Section VIII's outlook: Ĝ identified from the flights, a step size per harmonic |
//! | [`trust_region`] | the identified learner's check of each update against Ĝ's prediction |
//! | [`sweep`] | the loop's frequency response measured directly (sinusoidal set points): the reference for the identified Ĝ |
//! | [`experiment`] | the in-process composition (the reference run) |
//! | [`mission`] | takeoff, hover, entry, exit, land and abort around the learning, and the run's time limit |
//! | [`msg`] | the samples the processes exchange |
//! | [`config`], [`validate`] | the typed TOML configuration and its range checks |
//! | [`corrections`] | the format of a learnt correction saved to a file |
//! | [`hardware`] | settings of the hardware bridge and of NatNet motion capture |
//! | [`math`], [`rng`] | type aliases (SI units) and the seeded noise of the simulation |
#![warn(missing_docs)]

pub mod config;
pub mod control;
pub mod corrections;
pub mod dynamics;
pub mod experiment;
pub mod fourier;
pub mod hardware;
pub mod identification;
pub mod learning;
pub mod maneuver;
pub mod math;
pub mod mission;
pub mod mocap;
pub mod msg;
pub mod observer;
pub mod rng;
pub mod rotors;
pub mod sweep;
pub mod trust_region;
pub mod validate;
