//! Drive and steering actuator models of the AutoDRIVE digital twins.
//!
//! ```rust
//! use av_actuators::{Actuator, DriveParams, Powertrain, PowertrainCommand, SteeringParams};
//!
//! fn main() -> Result<(), Box<dyn std::error::Error>> {
//!     let mut powertrain = Powertrain::new(DriveParams::f1tenth(), SteeringParams::f1tenth())?;
//!     let command = PowertrainCommand { throttle: 0.5, steer: 1.0, forward_speed: 2.0 };
//!     // Hold the command for 0.2 s at 100 Hz: the steering slews at 3.2 rad/s to full lock.
//!     let input = powertrain.hold(command, 0.01, 20);
//!     let [front_left, front_right, ..] = input.wheels;
//!     assert_eq!(front_left.drive_torque, 0.5 * 85.6);
//!     // A left turn: the left (inner) wheel turns more than the right (outer) one.
//!     assert!(front_left.steer_angle > front_right.steer_angle && front_right.steer_angle > 0.0);
//!     // `input` is what `av-vehicle-dynamics` steps the vehicle with.
//!     Ok(())
//! }
//! ```
//!
//! # Design
//!
//! Each actuator implements the small [`Actuator`] trait: `step(command, dt) -> output` advances its
//! internal state (a delayed torque, a steering angle and rate) under a command held over the step.
//! The [`Powertrain`] combines a [`DriveActuator`] and a [`SteeringActuator`] and produces the
//! shared [`VehicleInput`](av_vehicle_dynamics::VehicleInput) of `av-vehicle-dynamics`, the only
//! thing this crate takes from the vehicle model. [`IdealActuator`] is the trivial reference
//! implementation.
//!
//! # Conventions
//!
//! SI units (N·m, rad, rad/s, m/s, s). Vehicle frame: x forward, y left, z up, origin at the
//! rear-axle centre. A positive steer angle turns left, counter-clockwise about +z; the paper counts
//! the other way, see [`ackermann`]. Drive torques are per driven wheel and positive forward; brake
//! torques are magnitudes (>= 0).
//!
//! # Bad input
//!
//! Constructors validate their parameters and return a [`ParamError`]. `step` never panics: it
//! clamps normalised commands with [`clamp_normalized`] (NaN → 0, then clamp to [-1, 1]) and treats a
//! NaN, infinite or negative `dt` as 0. The strict `try_step` methods return a [`CommandError`]
//! instead.
//!
//! # Features
//!
//! - `serde`: `Serialize`/`Deserialize` for parameters, commands, outputs and states.
#![forbid(unsafe_code)]
#![deny(missing_docs)]

mod actuator;
mod drive;
mod error;
mod powertrain;
mod steering;

pub use actuator::{Actuator, IdealActuator, clamp_normalized};
pub use drive::{
    DriveActuator, DriveCommand, DriveLayout, DriveOutput, DriveParams, SpeedLimit,
    free_wheel_acceleration,
};
pub use error::{CommandError, ParamError};
pub use powertrain::{Powertrain, PowertrainCommand};
pub use steering::{AckermannAngles, SteeringActuator, SteeringOutput, SteeringParams, ackermann};

/// The README's examples, compiled and run as doc tests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
