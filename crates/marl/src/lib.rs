//! A multi-agent environment API in the shape RL users know, a parallel vectorised runner, and the
//! environments of the AutoDRIVE paper (work in progress).
//!
//! ```
//! use av_marl::{Actions, Info, MatchingEnv, ParallelEnv, StepOutput};
//!
//! let mut env = MatchingEnv::new(2, 3, 10);
//! let d = env.spec().obs_dim();
//! let mut obs = vec![0.0; 2 * d];
//! env.reset(7, &mut obs);
//! // Answer each agent's cue (the index of the 1 in its one-hot observation).
//! let actions: Vec<usize> = obs.chunks(d).map(|row| row.iter().position(|&x| x == 1.0).unwrap()).collect();
//! let (mut rewards, mut terminated, mut truncated) = (vec![0.0; 2], vec![false; 2], vec![false; 2]);
//! let mut final_obs = vec![0.0; 2 * d];
//! let mut infos = vec![Info::default(); 2];
//! env.step(
//!     Actions::discrete(&actions),
//!     StepOutput {
//!         observations: &mut obs,
//!         rewards: &mut rewards,
//!         terminated: &mut terminated,
//!         truncated: &mut truncated,
//!         final_observations: &mut final_obs,
//!         infos: &mut infos,
//!     },
//! )?;
//! assert_eq!(rewards, [1.0, 1.0]);
//! // A wrong count of actions is a typed error, not a panic.
//! assert!(env.step(Actions::discrete(&[0]), StepOutput {
//!     observations: &mut obs, rewards: &mut rewards, terminated: &mut terminated,
//!     truncated: &mut truncated, final_observations: &mut final_obs, infos: &mut infos,
//! }).is_err());
//! # Ok::<(), av_marl::ActionError>(())
//! ```
#![forbid(unsafe_code)]
#![deny(missing_docs)]

mod car;
mod env;
mod error;
mod intersection;
mod pursuit;
mod racing;
mod reference;
mod runner;
mod space;

pub use car::{Car, CarConfig, CarReadings, body_state};
pub use env::{Actions, EnvSpec, EpisodeStats, Info, ParallelEnv, StepOutput};
pub use error::{ActionError, RunnerError};
pub use intersection::{
    IntersectionEnv, IntersectionEnvConfig, IntersectionEnvError, IntersectionMode, Outcome,
    PeerDriver, ThrottleMode, pure_pursuit_steer,
};
pub use pursuit::{PurePursuit, PurePursuitConfig, PursuitCommand, PursuitError};
pub use racing::{
    RaceCar, RacingConfig, RacingEnv, RacingError, RacingRewards, STEER_LEVELS, THROTTLE_LEVELS,
    TrackSource, wall_grid,
};
pub use reference::MatchingEnv;
pub use runner::{PolicyBatch, VecRunner, copy_seed};
pub use space::Space;
