//! The layer between the simulator crates and any learner: a parallel multi-agent environment API
//! in the shape RL users know (PettingZoo's parallel API with Gymnasium's terminated/truncated
//! split), a vectorised runner that steps many copies on all cores into flat per-policy buffers,
//! and the two environments of the AutoDRIVE paper.
//!
//! ```
//! use av_marl::{IntersectionEnv, IntersectionEnvConfig, VecRunner};
//!
//! // Four copies of the multi-agent intersection (4 Nigels each, one shared policy), two threads.
//! let envs = (0..4)
//!     .map(|_| IntersectionEnv::new(IntersectionEnvConfig::default()))
//!     .collect::<Result<Vec<_>, _>>()?;
//! let mut runner = VecRunner::new(envs, 2)?;
//! runner.reset(7)?;
//! let batch = runner.policy(0);
//! assert_eq!((batch.len(), batch.obs_dim()), (16, 14)); // o = [g, p̃, ψ̃, ṽ] ∈ R^14
//! // Steer straight (index 1 of {−1, 0, 1}) for one decision.
//! runner.policy_mut(0).discrete_actions.fill(1);
//! runner.step()?;
//! assert!(runner.policy(0).outputs.rewards.iter().all(|r| r.is_finite()));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! # Design
//!
//! * [`ParallelEnv`] (three methods: `spec`, `reset`, `step`) is the core trait. Agents are fixed
//!   rows of flat buffers; an agent whose episode ends restarts at once, and the observation its
//!   episode ended in is written to `final_observations` for bootstrapping (see the trait's
//!   documentation for the exact rule). Bad actions and buffers of the wrong length are typed
//!   [`ActionError`]s, in `reset` as in `step`.
//! * [`VecRunner`] steps `M` copies in parallel on a rayon pool and scatters the results into one
//!   [`PolicyBatch`] per policy, so a trainer reads its agents' rows without copying. Each copy owns
//!   its generator, seeded from the runner's seed and its index: results are identical for any
//!   thread count.
//! * [`EnvSpec::policies`] maps agents to policies: the intersection's cars share policy 0, each
//!   racing car has its own.
//! * [`MatchingEnv`] is the trivial reference environment for tests of learners.
//! * [`Car`] bundles the full vehicle model of `av-vehicle-dynamics`, the actuators of
//!   `av-actuators` and the sensors of `av-sensors`; both study environments are built from it.
//!   [`Car::drive`] refuses a NaN or infinite command or a bad time step with a [`DriveError`],
//!   leaving the car unchanged.
//!
//! This crate knows nothing of learning algorithms; `av-ppo` knows nothing of it. The example
//! binaries connect the two.
//!
//! # Units and frames
//!
//! SI units; world frame x east, y north, z up; vehicle frames x forward, y left; angles
//! counter-clockwise positive. Observations are `f32`, physics `f64`.
//!
//! # Features
//!
//! * `serde`: `Serialize`/`Deserialize` for spaces, specs and episode statistics.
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

pub use car::{Car, CarConfig, CarReadings, SpeedObservation, body_state};
pub use env::{Actions, EnvSpec, EpisodeStats, Info, ParallelEnv, StepBuffers, StepOutput};
pub use error::{ActionError, CarError, DriveError, RunnerError};
pub use intersection::{
    IntersectionEnv, IntersectionEnvConfig, IntersectionEnvError, IntersectionMode, Outcome,
    PeerDriver, ThrottleMode, pure_pursuit_steer,
};
pub use pursuit::{PurePursuit, PurePursuitConfig, PursuitCommand, PursuitError};
pub use racing::{
    FEEDBACK_INPUTS, MAX_REWIND_S, MAX_STEER_LEVELS, MAX_THROTTLE_LEVELS, OPPONENT_INPUTS, RaceCar,
    RacingConfig, RacingEnv, RacingError, RacingRewards, STEER_LEVELS, THROTTLE_LEVELS,
    TrackSource, steer_level, wall_grid,
};
pub use reference::MatchingEnv;
pub use runner::{PolicyBatch, VecRunner, copy_seed};
pub use space::Space;

/// The README's example, compiled and run as a doc test.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
