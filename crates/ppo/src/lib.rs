//! PPO with behavioural cloning, GAIL and curiosity (work in progress).
#![forbid(unsafe_code)]
#![deny(missing_docs)]

pub mod config;
pub mod curiosity;
pub mod gail;
pub mod heads;
pub mod nn;
pub mod policy;
