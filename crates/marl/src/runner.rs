//! M copies of an environment stepped in parallel into per-policy flat buffers.

use std::sync::Mutex;

use rayon::prelude::*;

use crate::{
    ActionError, Actions, EnvSpec, Info, ParallelEnv, RunnerError, StepBuffers, StepOutput,
};

/// The rows of one policy: every agent, in every environment copy, that the policy controls.
///
/// Rows are ordered environment-major (`(env 0, agent a₀), (env 0, agent a₁), …, (env 1, a₀), …`).
/// A trainer writes the policy's actions into `discrete_actions` / `continuous_actions`, calls
/// [`VecRunner::step`], and reads the results in `outputs` without copying.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PolicyBatch {
    rows: Vec<(usize, usize)>,
    obs_dim: usize,
    /// What the last step gave these rows (observations after auto-reset, rewards, flags, final
    /// observations of the episodes that ended, infos), one row per agent as a [`StepBuffers`].
    /// Taken or resized, they are put back to size by the next reset or step.
    pub outputs: StepBuffers,
    /// The actions for the next step, `rows × discrete_width`, written by the trainer.
    pub discrete_actions: Vec<usize>,
    /// The actions for the next step, `rows × continuous_width`, written by the trainer.
    pub continuous_actions: Vec<f32>,
}

impl PolicyBatch {
    /// Number of rows (agents across all environment copies).
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether the policy controls no agent.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// `(environment index, agent index)` of each row.
    pub fn rows(&self) -> &[(usize, usize)] {
        &self.rows
    }

    /// Width of one observation row.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
}

/// Everything an environment copy reads and writes, environment-major and contiguous per copy.
#[derive(Debug, Clone, Default)]
struct EnvMajor {
    /// What the copies write, `copies × agents` rows.
    outputs: StepBuffers,
    discrete: Vec<usize>,
    continuous: Vec<f32>,
}

/// A vectorised runner: `M` copies of an environment stepped in parallel on a rayon pool.
///
/// Each copy owns its state and its random generator, seeded from the runner's seed and the copy's
/// index, so the results are identical for any thread count.
///
/// ```
/// use av_marl::{MatchingEnv, VecRunner};
///
/// let envs = (0..4).map(|_| MatchingEnv::new(2, 3, 5)).collect();
/// let mut runner = VecRunner::new(envs, 2)?;
/// runner.reset(42)?;
/// let batch = runner.policy_mut(0);
/// assert_eq!(batch.len(), 8); // 4 copies × 2 agents
/// batch.discrete_actions.fill(0);
/// runner.step()?;
/// assert_eq!(runner.policy(0).outputs.rewards.len(), 8);
/// # Ok::<(), av_marl::RunnerError>(())
/// ```
#[derive(Debug)]
pub struct VecRunner<E> {
    envs: Vec<E>,
    spec: EnvSpec,
    pool: rayon::ThreadPool,
    scratch: EnvMajor,
    batches: Vec<PolicyBatch>,
}

impl<E: ParallelEnv + Send> VecRunner<E> {
    /// A runner over `envs` on `threads` worker threads (0: one per core).
    ///
    /// # Errors
    /// [`RunnerError`] if `envs` is empty, if the copies differ in their [`EnvSpec`], if the spec
    /// has no agents or observes nothing, if it does not give one policy per agent or skips a
    /// policy index, or if the pool cannot be built. (Agents that share a
    /// policy share its spaces by construction: an [`EnvSpec`] has one observation and one action
    /// space for all its agents.)
    pub fn new(envs: Vec<E>, threads: usize) -> Result<Self, RunnerError> {
        let first = envs.first().ok_or(RunnerError::NoEnvironments)?;
        let spec = first.spec().clone();
        if let Some(index) = envs.iter().position(|e| e.spec() != &spec) {
            return Err(RunnerError::MismatchedEnvironments { index });
        }
        if spec.n_agents() == 0 || spec.obs_dim() == 0 {
            return Err(RunnerError::EmptySpec {
                agents: spec.n_agents(),
                obs_dim: spec.obs_dim(),
            });
        }
        if spec.policies.len() != spec.n_agents() {
            return Err(RunnerError::PolicyCount {
                agents: spec.n_agents(),
                policies: spec.policies.len(),
            });
        }
        // One batch per index up to the highest: each must have agents (and a huge index must
        // not ask for that many batches).
        let highest = spec.policies.iter().copied().max().unwrap_or(0);
        if let Some(missing) = (0..highest).find(|p| !spec.policies.contains(p)) {
            return Err(RunnerError::UnusedPolicy { missing, highest });
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| RunnerError::ThreadPool {
                threads,
                reason: e.to_string(),
            })?;
        let (m, n, d) = (envs.len(), spec.n_agents(), spec.obs_dim());
        let (dw, cw) = (spec.discrete_width(), spec.continuous_width());
        let scratch = EnvMajor {
            outputs: StepBuffers::with_rows(m * n, d),
            discrete: vec![0; m * n * dw],
            continuous: vec![0.0; m * n * cw],
        };
        let batches = (0..spec.n_policies())
            .map(|p| {
                let rows: Vec<(usize, usize)> = (0..m)
                    .flat_map(|env| (0..n).map(move |agent| (env, agent)))
                    .filter(|&(_, agent)| spec.policies[agent] == p)
                    .collect();
                let r = rows.len();
                PolicyBatch {
                    rows,
                    obs_dim: d,
                    outputs: StepBuffers::with_rows(r, d),
                    discrete_actions: vec![0; r * dw],
                    continuous_actions: vec![0.0; r * cw],
                }
            })
            .collect();
        Ok(Self {
            envs,
            spec,
            pool,
            scratch,
            batches,
        })
    }

    /// The common spec of the copies.
    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// The environment copies.
    pub fn envs(&self) -> &[E] {
        &self.envs
    }

    /// The environment copies, mutably (for rendering or scripted control between steps).
    pub fn envs_mut(&mut self) -> &mut [E] {
        &mut self.envs
    }

    /// Number of policies.
    pub fn n_policies(&self) -> usize {
        self.batches.len()
    }

    /// The rows of policy `p`.
    ///
    /// # Panics
    /// If `p >= n_policies()`.
    pub fn policy(&self, p: usize) -> &PolicyBatch {
        &self.batches[p]
    }

    /// The rows of policy `p`, to write its actions.
    ///
    /// # Panics
    /// If `p >= n_policies()`.
    pub fn policy_mut(&mut self, p: usize) -> &mut PolicyBatch {
        &mut self.batches[p]
    }

    /// Resets every copy; copy `k` gets the seed [`copy_seed`]`(seed, k)`. The batches then hold
    /// the new observations, no episode ends, zero rewards and empty infos.
    ///
    /// # Errors
    /// [`RunnerError::MismatchedEnvironments`] if a copy replaced through
    /// [`VecRunner::envs_mut`] has another spec (nothing is reset then), or
    /// [`RunnerError::Action`] naming the first copy that refused its reset (the environments
    /// here refuse only buffers of the wrong length, which the runner sizes from the spec); the
    /// batches are then left as they were, though other copies may have been reset.
    pub fn reset(&mut self, seed: u64) -> Result<(), RunnerError> {
        self.check_copies()?;
        let d = self.spec.obs_dim() * self.spec.n_agents();
        let envs = &mut self.envs;
        let observations = &mut self.scratch.outputs.observations;
        let failure: Mutex<Option<(usize, ActionError)>> = Mutex::new(None);
        self.pool.install(|| {
            envs.par_iter_mut()
                // `new` refuses specs without agents or observations: `d > 0`.
                .zip(observations.par_chunks_mut(d))
                .enumerate()
                .for_each(|(k, (env, obs))| {
                    if let Err(e) = env.reset(copy_seed(seed, k), obs) {
                        keep_first_failure(&failure, k, e);
                    }
                });
        });
        if let Some((env, source)) = failure.into_inner().unwrap_or_else(|p| p.into_inner()) {
            return Err(RunnerError::Action { env, source });
        }
        // A reset ends no episode and pays nothing: clear what the last step left, which
        // `scatter` would otherwise hand over again.
        let outputs = &mut self.scratch.outputs;
        outputs.terminated.fill(false);
        outputs.truncated.fill(false);
        outputs.rewards.fill(0.0);
        outputs.infos.fill_with(Info::default);
        self.scatter();
        Ok(())
    }

    /// Steps every copy with the actions in the policy batches.
    ///
    /// # Errors
    /// [`RunnerError::MismatchedEnvironments`] if a copy replaced through
    /// [`VecRunner::envs_mut`] has another spec, [`RunnerError::BatchLength`] if a batch's action
    /// buffer was resized, or
    /// [`RunnerError::Action`] naming the first copy whose actions are invalid; no copy is stepped
    /// then.
    pub fn step(&mut self) -> Result<(), RunnerError> {
        self.check_copies()?;
        self.gather_actions()?;
        let spec = &self.spec;
        let n = spec.n_agents();
        let (d, dw, cw) = (
            spec.obs_dim(),
            spec.discrete_width(),
            spec.continuous_width(),
        );
        for env in 0..self.envs.len() {
            EnvActions {
                discrete: &self.scratch.discrete,
                continuous: &self.scratch.continuous,
            }
            .of(env, n, dw, cw)
            .validate(spec)
            .map_err(|source| RunnerError::Action { env, source })?;
        }
        let failure: Mutex<Option<(usize, ActionError)>> = Mutex::new(None);
        let EnvMajor {
            outputs:
                StepBuffers {
                    observations,
                    rewards,
                    terminated,
                    truncated,
                    final_observations,
                    infos,
                },
            discrete,
            continuous,
        } = &mut self.scratch;
        let actions_in = EnvActions {
            discrete,
            continuous,
        };
        let envs = &mut self.envs;
        let per = |w: usize| (n * w).max(1);
        let step_one = |(k, (env, obs, rew, term, trunc, fin, infos)): (usize, CopyRows<'_, E>)| {
            let actions = actions_in.of(k, n, dw, cw);
            let out = StepOutput {
                observations: obs,
                rewards: rew,
                terminated: term,
                truncated: trunc,
                final_observations: fin,
                infos,
            };
            if let Err(e) = env.step(actions, out) {
                keep_first_failure(&failure, k, e);
            }
        };
        if self.pool.current_num_threads() == 1 {
            // One worker: step in place, without waking the pool for every step.
            envs.iter_mut()
                .zip(observations.chunks_mut(per(d)))
                .zip(rewards.chunks_mut(per(1)))
                .zip(terminated.chunks_mut(per(1)))
                .zip(truncated.chunks_mut(per(1)))
                .zip(final_observations.chunks_mut(per(d)))
                .zip(infos.chunks_mut(per(1)))
                .map(|((((((env, obs), rew), term), trunc), fin), infos)| {
                    (env, obs, rew, term, trunc, fin, infos)
                })
                .enumerate()
                .for_each(step_one);
        } else {
            self.pool.install(|| {
                (
                    envs.par_iter_mut(),
                    observations.par_chunks_mut(per(d)),
                    rewards.par_chunks_mut(per(1)),
                    terminated.par_chunks_mut(per(1)),
                    truncated.par_chunks_mut(per(1)),
                    final_observations.par_chunks_mut(per(d)),
                    infos.par_chunks_mut(per(1)),
                )
                    .into_par_iter()
                    .enumerate()
                    .for_each(step_one);
            });
        }
        if let Some((env, source)) = failure.into_inner().unwrap_or_else(|p| p.into_inner()) {
            return Err(RunnerError::Action { env, source });
        }
        self.scatter();
        Ok(())
    }

    /// Checks that every copy still has the runner's spec (a copy may have been replaced through
    /// [`VecRunner::envs_mut`]), so that a reset or a step refuses before it touches any copy.
    fn check_copies(&self) -> Result<(), RunnerError> {
        match self.envs.iter().position(|e| e.spec() != &self.spec) {
            Some(index) => Err(RunnerError::MismatchedEnvironments { index }),
            None => Ok(()),
        }
    }

    /// Copies every batch's actions into the environment-major scratch, after checking that each
    /// batch still holds one action per row (its action buffers are public).
    fn gather_actions(&mut self) -> Result<(), RunnerError> {
        let n = self.spec.n_agents();
        let (dw, cw) = (self.spec.discrete_width(), self.spec.continuous_width());
        for (policy, batch) in self.batches.iter().enumerate() {
            let rows = batch.rows.len();
            for (kind, expected, got) in [
                ("discrete", rows * dw, batch.discrete_actions.len()),
                ("continuous", rows * cw, batch.continuous_actions.len()),
            ] {
                if got != expected {
                    return Err(RunnerError::BatchLength {
                        policy,
                        kind,
                        expected,
                        got,
                    });
                }
            }
            for (r, &(env, agent)) in batch.rows.iter().enumerate() {
                let row = env * n + agent;
                self.scratch.discrete[row * dw..(row + 1) * dw]
                    .copy_from_slice(&batch.discrete_actions[r * dw..(r + 1) * dw]);
                self.scratch.continuous[row * cw..(row + 1) * cw]
                    .copy_from_slice(&batch.continuous_actions[r * cw..(r + 1) * cw]);
            }
        }
        Ok(())
    }

    fn scatter(&mut self) {
        let n = self.spec.n_agents();
        let d = self.spec.obs_dim();
        let s = &mut self.scratch.outputs;
        for batch in &mut self.batches {
            let b = &mut batch.outputs;
            // The outputs are public: a caller may have taken or resized them. Every row is
            // written below, so they are put back to size (a no-op, without allocating, when
            // they are).
            let rows = batch.rows.len();
            b.observations.resize(rows * d, 0.0);
            b.rewards.resize(rows, 0.0);
            b.terminated.resize(rows, false);
            b.truncated.resize(rows, false);
            b.final_observations.resize(rows * d, 0.0);
            b.infos.resize_with(rows, Info::default);
            for (r, &(env, agent)) in batch.rows.iter().enumerate() {
                let row = env * n + agent;
                b.observations[r * d..(r + 1) * d]
                    .copy_from_slice(&s.observations[row * d..(row + 1) * d]);
                b.rewards[r] = s.rewards[row];
                b.terminated[r] = s.terminated[row];
                b.truncated[r] = s.truncated[row];
                if s.terminated[row] || s.truncated[row] {
                    b.final_observations[r * d..(r + 1) * d]
                        .copy_from_slice(&s.final_observations[row * d..(row + 1) * d]);
                }
                b.infos[r] = std::mem::take(&mut s.infos[row]);
            }
        }
    }
}

/// One copy and its rows of the output buffers, as both stepping paths hand them over.
type CopyRows<'a, E> = (
    &'a mut E,
    &'a mut [f32],
    &'a mut [f32],
    &'a mut [bool],
    &'a mut [bool],
    &'a mut [f32],
    &'a mut [Info],
);

/// The action buffers of all copies, environment-major.
struct EnvActions<'a> {
    discrete: &'a [usize],
    continuous: &'a [f32],
}

impl EnvActions<'_> {
    /// The actions of copy `k` (`n` agents, `dw` integers and `cw` reals each).
    fn of(&self, k: usize, n: usize, dw: usize, cw: usize) -> Actions<'_> {
        Actions {
            discrete: &self.discrete[k * n * dw..(k + 1) * n * dw],
            continuous: &self.continuous[k * n * cw..(k + 1) * n * cw],
        }
    }
}

/// The seed of copy `k`: splitmix64's finaliser of `seed + k·0x9E3779B97F4A7C15` (its golden-ratio
/// increment), so neighbouring copies are decorrelated.
pub fn copy_seed(seed: u64, k: usize) -> u64 {
    let mut z = seed.wrapping_add((k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Records copy `k`'s error in `failure` unless a copy of a lower index failed too, so that the
/// error reported does not depend on the order in which the workers finish.
fn keep_first_failure(failure: &Mutex<Option<(usize, ActionError)>>, k: usize, e: ActionError) {
    let mut slot = failure.lock().unwrap_or_else(|p| p.into_inner());
    if slot.as_ref().is_none_or(|(j, _)| k < *j) {
        *slot = Some((k, e));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lowest_failing_copy_is_kept_whatever_the_order_of_arrival() {
        let failure = Mutex::new(None);
        let error = |got| ActionError::OutputLength {
            buffer: "observations",
            expected: 6,
            got,
        };
        keep_first_failure(&failure, 3, error(3));
        keep_first_failure(&failure, 2, error(2));
        keep_first_failure(&failure, 5, error(5));
        assert_eq!(failure.into_inner().unwrap(), Some((2, error(2))));
    }
}
