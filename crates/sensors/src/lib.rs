//! Sensor models of the digital twins (work in progress).
#![forbid(unsafe_code)]
#![deny(missing_docs)]

mod raycast;

pub use raycast::RayCast2d;
