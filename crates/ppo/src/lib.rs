//! PPO for discrete and multi-discrete actions, with the imitation and intrinsic-reward modules of
//! the AutoDRIVE racing study (behavioural cloning, GAIL, curiosity), on a hand-written `f32` MLP.
//!
//! ```
//! use av_ppo::{MatchEnv, PpoConfig, Runner, Trainer, VecEnv};
//! use rand::SeedableRng;
//! use rand_chacha::ChaCha8Rng;
//!
//! fn main() -> Result<(), Box<dyn std::error::Error>> {
//!     let mut rng = ChaCha8Rng::seed_from_u64(0);
//!     // The reference environment: 4 agents, 3 cues, episodes of 16 steps.
//!     let mut env = MatchEnv::new(4, 3, 16);
//!     // The studies' settings (batch 64, buffer 1024, 3 epochs, 3 × 128 policy, ...).
//!     let mut config = PpoConfig::default();
//!     config.hyperparameters.learning_rate = 1e-3;
//!     let mut trainer = Trainer::new(config, env.spec(), None, &mut rng)?;
//!     let mut runner = Runner::new(&mut env, &mut rng)?;
//!     // 512 environment steps of 4 agents = 2048 agent-steps = two updates.
//!     let metrics = runner.run(&mut trainer, &mut env, 512, &mut rng)?;
//!     assert_eq!(metrics.len(), 2);
//!     println!("entropy {:.3}, reward {:.3}", metrics[1].entropy, metrics[1].extrinsic_reward);
//!     // The policy alone, for deployment (`Policy::save` / `Policy::load` write it to a file).
//!     let mut policy = trainer.policy().clone();
//!     let mut action = [0usize];
//!     policy.act_greedy(&[0.0, 1.0, 0.0], &mut action)?;
//!     Ok(())
//! }
//! ```
//!
//! # Design
//!
//! The crate knows nothing of vehicles and depends on no other `av-` crate. Experience arrives as
//! flat buffers, one row per agent: `f32` observations (`n_agents × obs_dim`), one `usize` per
//! discrete branch per agent, `f32` rewards and `bool` terminated/truncated flags. The caller owns
//! the environment loop and calls [`Trainer::act`] then [`Trainer::record`] each step; `record` runs
//! an update when the buffer is full and returns a typed [`UpdateMetrics`]. [`VecEnv`] and
//! [`Runner`] are a convenience loop over a minimal vectorised-environment trait (required methods:
//! `spec`, `reset`, `step`) with automatic reset: when an agent's episode ends, the observation
//! buffer holds its **next** episode's first observation and the final observation is passed
//! separately, so truncated episodes bootstrap from `V(final)` and terminated ones from zero.
//! Several policies side by side (one per car) are several trainers, each given its agents' rows
//! ([`StepResult::agents`] slices a step's buffers).
//!
//! The networks are written here rather than taken from a framework: at 3 × 128 with minibatches
//! of 64, per-operation overhead dominates general frameworks. [`nn::Mlp`] runs `X·W` and `δ·Wᵀ`
//! on AVX-512F or AVX2 + FMA kernels of its own where the CPU has them (no packing of `X` or
//! `δ`; the crate's only `unsafe`, in one private module) and everything else on
//! `matrixmultiply`'s `sgemm`, with the same bits on every CPU with FMA (each element a
//! sequential fused multiply-add). It
//! implements the small [`nn::Network`] trait (`forward`, `backward`, `parameters_and_gradients`),
//! the seam for another backend. Every gradient is written by hand and checked against finite
//! differences.
//!
//! Following ML-Agents 0.26 (the original trainer, PARAMETERS.md):
//! - one categorical distribution per branch; joint log-probability and entropy are sums;
//! - one value head per reward signal (extrinsic, GAIL, curiosity), each with its own γ; the
//!   signals' GAE advantages are **averaged**, then normalised over the buffer;
//! - loss `policy + 0.5·value − β·entropy` with clipped surrogate and clipped value estimate;
//! - learning rate, β and ε decay linearly over `max_steps` to 1e-10, 1e-5 and 0.1;
//! - trajectories are cut every `time_horizon` steps and bootstrapped;
//! - optional running observation normalisation clipped to ±5;
//! - GAIL and curiosity are updated on every PPO minibatch, behavioural cloning after the epochs
//!   with its own optimiser at `strength × learning_rate`.
//!
//! Randomness always comes from the caller's `rng`; with the same seed a run is bit-identical, and a
//! checkpoint (module `checkpoint`, `serde` feature) restores it exactly, `ChaCha8Rng` state included.
//!
//! Units: observations and rewards are whatever the environment defines; the crate adds none.
//!
//! # Features
//! - `serde` (default): serde derives, JSON checkpoints, policy export and demonstration files.
//! - `parallel`: with `gradient_threads = 2`, the two halves of each minibatch run on rayon's pool.
//!
//! A policy also exports to ONNX without any feature ([`Policy::to_onnx`], module [`onnx`]): raw
//! observations in, logits and greedy actions out, for an ONNX runtime.
#![deny(unsafe_code)]
#![deny(missing_docs)]
// Numeric kernels index several parallel buffers with one counter; iterators would obscure that.
#![allow(clippy::needless_range_loop)]

#[cfg(feature = "serde")]
pub mod checkpoint;
pub mod config;
pub mod curiosity;
pub mod demo;
pub mod env;
mod files;
pub mod gail;
mod gemm;
pub mod heads;
pub mod nn;
pub mod onnx;
mod par;
pub mod policy;
pub mod trainer;

pub use config::PpoConfig;
pub use env::{MatchEnv, Runner, StepBuffers, VecEnv, check_observations};
pub use policy::Policy;
pub use trainer::{EnvSpec, PpoError, StepResult, Trainer, UpdateMetrics};

/// The README's examples, compiled and run as doc tests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
