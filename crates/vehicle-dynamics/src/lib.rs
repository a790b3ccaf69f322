//! Sprung-mass vehicle dynamics with spline tires (work in progress).
#![forbid(unsafe_code)]
#![deny(missing_docs)]

mod input;

pub use input::{VehicleInput, WheelId, WheelInput};
