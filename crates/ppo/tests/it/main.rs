//! The crate's integration tests (one binary, as the workspace's guide asks).
#![allow(clippy::needless_range_loop)]

mod cartpole;
#[cfg(feature = "serde")]
mod checkpoint;
mod imitation;
mod multidiscrete;
mod onnx;
