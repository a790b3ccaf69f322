//! PPO with behavioural cloning, GAIL and curiosity (work in progress).
#![forbid(unsafe_code)]
#![deny(missing_docs)]

#[cfg(feature = "serde")]
pub mod checkpoint;
pub mod config;
pub mod curiosity;
pub mod demo;
pub mod env;
pub mod gail;
pub mod heads;
pub mod nn;
pub mod policy;
pub mod trainer;

pub use config::PpoConfig;
pub use env::{MatchEnv, Runner, StepBuffers, VecEnv};
pub use trainer::{EnvSpec, PpoError, StepResult, Trainer, UpdateMetrics};
