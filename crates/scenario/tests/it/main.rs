//! The integration tests of av-scenario (one binary).

mod common;
mod intersection;
mod loader;
mod porto;
#[cfg(feature = "render")]
mod render;
#[cfg(feature = "serde")]
mod serde;
mod tracks;
