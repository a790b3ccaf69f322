//! PPO with behavioural cloning, GAIL and curiosity (work in progress).
#![forbid(unsafe_code)]
#![deny(missing_docs)]

pub mod heads;
pub mod nn;
