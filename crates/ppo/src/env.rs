//! A minimal vectorised-environment trait, a loop that trains on one, and a toy reference
//! environment.

use crate::heads::ActionBranches;
use crate::policy::ShapeError;
use crate::trainer::{EnvSpec, PpoError, StepResult, Trainer, UpdateMetrics};
use rand::Rng;

/// Many agents stepped together with automatic reset (the shape av-marl's runner provides).
///
/// Flat buffers, one row per agent. When an agent's episode ends, [`VecEnv::step`] resets that
/// agent immediately: `out.obs` then holds the first observation of its next episode and
/// `out.final_obs` the observation the episode ended in (see [`StepResult`]).
pub trait VecEnv {
    /// Observation width, action branches and number of agents.
    fn spec(&self) -> EnvSpec;

    /// Resets every agent and writes the first observations (`n_agents × obs_dim`).
    ///
    /// # Errors
    /// [`ShapeError::Length`] if `obs` has another length ([`check_observations`]); the
    /// environment is then unchanged.
    fn reset<R: Rng + ?Sized>(&mut self, obs: &mut [f32], rng: &mut R) -> Result<(), ShapeError>;

    /// Applies one action row per agent and fills `out`.
    ///
    /// # Errors
    /// [`ShapeError::Length`] if `actions` or a buffer of `out` does not hold one row per agent
    /// ([`StepBuffers::validate`]); the environment is then unchanged.
    fn step<R: Rng + ?Sized>(
        &mut self,
        actions: &[usize],
        out: &mut StepBuffers,
        rng: &mut R,
    ) -> Result<(), ShapeError>;
}

/// Checks that `obs` holds one `obs_dim`-wide row per agent of `spec`, as a [`VecEnv::reset`]
/// does before it changes anything.
///
/// # Errors
/// [`ShapeError::Length`] naming the observations.
pub fn check_observations(spec: &EnvSpec, obs: &[f32]) -> Result<(), ShapeError> {
    check_length("observations", obs.len(), spec.n_agents * spec.obs_dim)
}

/// [`ShapeError::Length`] unless `found == expected`.
pub(crate) fn check_length(
    what: &'static str,
    found: usize,
    expected: usize,
) -> Result<(), ShapeError> {
    if found == expected {
        Ok(())
    } else {
        Err(ShapeError::Length {
            what,
            expected,
            found,
        })
    }
}

/// Preallocated per-step output buffers of a [`VecEnv`].
#[derive(Debug, Clone, PartialEq)]
pub struct StepBuffers {
    /// Next observations after auto-reset (`n_agents × obs_dim`).
    pub obs: Vec<f32>,
    /// Reward per agent.
    pub rewards: Vec<f32>,
    /// Terminal state reached.
    pub terminated: Vec<bool>,
    /// Episode cut by a time limit.
    pub truncated: Vec<bool>,
    /// Final observations of finished episodes (rows of other agents unspecified).
    pub final_obs: Vec<f32>,
}

impl StepBuffers {
    /// Zeroed buffers for `spec`.
    pub fn new(spec: &EnvSpec) -> Self {
        let (n, d) = (spec.n_agents, spec.obs_dim);
        StepBuffers {
            obs: vec![0.0; n * d],
            rewards: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            final_obs: vec![0.0; n * d],
        }
    }

    /// Checks that `actions` holds one action row per agent of `spec` and every buffer one row
    /// per agent, as a [`VecEnv::step`] does before it changes anything.
    ///
    /// # Errors
    /// [`ShapeError::Length`] naming the first buffer of the wrong length.
    pub fn validate(&self, spec: &EnvSpec, actions: &[usize]) -> Result<(), ShapeError> {
        self.validate_rows(spec.n_agents, spec.obs_dim, spec.branches.len(), actions)
    }

    /// [`StepBuffers::validate`] for `n` agents observing `d` values and acting in `branches`
    /// branches.
    pub(crate) fn validate_rows(
        &self,
        n: usize,
        d: usize,
        branches: usize,
        actions: &[usize],
    ) -> Result<(), ShapeError> {
        check_length("actions", actions.len(), n * branches)?;
        check_length("observations", self.obs.len(), n * d)?;
        check_length("rewards", self.rewards.len(), n)?;
        check_length("terminated", self.terminated.len(), n)?;
        check_length("truncated", self.truncated.len(), n)?;
        check_length("final observations", self.final_obs.len(), n * d)
    }

    /// A view for [`Trainer::record`].
    pub fn as_step_result(&self) -> StepResult<'_> {
        StepResult {
            rewards: &self.rewards,
            terminated: &self.terminated,
            truncated: &self.truncated,
            next_obs: &self.obs,
            final_obs: &self.final_obs,
        }
    }
}

/// Drives a [`Trainer`] on a [`VecEnv`], keeping the current observations between calls and
/// the extrinsic return of every finished episode.
#[derive(Debug, Clone)]
pub struct Runner {
    obs: Vec<f32>,
    actions: Vec<usize>,
    buffers: StepBuffers,
    running_return: Vec<f32>,
    episode_returns: Vec<f32>,
}

impl Runner {
    /// Resets `env` and prepares the buffers.
    ///
    /// # Errors
    /// What the environment's [`VecEnv::reset`] returns.
    pub fn new<E: VecEnv, R: Rng + ?Sized>(env: &mut E, rng: &mut R) -> Result<Self, ShapeError> {
        let spec = env.spec();
        let mut obs = vec![0.0; spec.n_agents * spec.obs_dim];
        env.reset(&mut obs, rng)?;
        Ok(Runner {
            obs,
            actions: vec![0; spec.n_agents * spec.branches.len()],
            buffers: StepBuffers::new(&spec),
            running_return: vec![0.0; spec.n_agents],
            episode_returns: Vec::new(),
        })
    }

    /// Returns of the episodes finished so far, in order of completion.
    pub fn episode_returns(&self) -> &[f32] {
        &self.episode_returns
    }

    /// Runs `env_steps` environment steps (each is `n_agents` agent-steps), acting and recording
    /// with `trainer`; returns the metrics of the updates that happened.
    ///
    /// # Errors
    /// [`PpoError`] if the trainer rejects the environment's buffers or the environment the
    /// trainer's actions (an environment whose spec changed since [`Runner::new`]).
    pub fn run<E: VecEnv, R: Rng + ?Sized>(
        &mut self,
        trainer: &mut Trainer,
        env: &mut E,
        env_steps: u64,
        rng: &mut R,
    ) -> Result<Vec<UpdateMetrics>, PpoError> {
        let mut metrics = Vec::new();
        for _ in 0..env_steps {
            trainer.act(&self.obs, &mut self.actions, rng)?;
            env.step(&self.actions, &mut self.buffers, rng)?;
            if let Some(m) = trainer.record(self.buffers.as_step_result(), rng)? {
                metrics.push(m);
            }
            for i in 0..self.running_return.len() {
                self.running_return[i] += self.buffers.rewards[i];
                if self.buffers.terminated[i] || self.buffers.truncated[i] {
                    self.episode_returns.push(self.running_return[i]);
                    self.running_return[i] = 0.0;
                }
            }
            std::mem::swap(&mut self.obs, &mut self.buffers.obs);
        }
        Ok(metrics)
    }
}

/// The reference [`VecEnv`]: a contextual bandit for learner tests.
///
/// Each agent sees a one-hot cue of `k` categories; the action (one branch of `k` choices) earns
/// reward 1 when it equals [`MatchEnv::expert_action`] of the cue, else 0. A new cue is drawn every
/// step and episodes are truncated after `episode_len` steps.
#[derive(Debug, Clone, PartialEq)]
pub struct MatchEnv {
    n_agents: usize,
    k: usize,
    episode_len: usize,
    cue: Vec<usize>,
    t: Vec<usize>,
}

impl MatchEnv {
    /// `n_agents` agents, `k >= 1` categories, episodes of `episode_len >= 1` steps.
    pub fn new(n_agents: usize, k: usize, episode_len: usize) -> Self {
        let k = k.max(1);
        MatchEnv {
            n_agents,
            k,
            episode_len: episode_len.max(1),
            cue: vec![0; n_agents],
            t: vec![0; n_agents],
        }
    }

    /// The scripted expert: cue `c` maps to action `(c + 1) mod k`.
    pub fn expert_action(&self, obs: &[f32]) -> usize {
        let cue = obs.iter().position(|&x| x > 0.5).unwrap_or(0);
        (cue + 1) % self.k
    }

    fn write_obs(&self, i: usize, obs: &mut [f32]) {
        let row = &mut obs[i * self.k..(i + 1) * self.k];
        row.fill(0.0);
        row[self.cue[i]] = 1.0;
    }
}

impl VecEnv for MatchEnv {
    fn spec(&self) -> EnvSpec {
        EnvSpec {
            obs_dim: self.k,
            branches: ActionBranches::new(vec![self.k]).expect("k >= 1"),
            n_agents: self.n_agents,
        }
    }

    fn reset<R: Rng + ?Sized>(&mut self, obs: &mut [f32], rng: &mut R) -> Result<(), ShapeError> {
        check_length("observations", obs.len(), self.n_agents * self.k)?;
        for i in 0..self.n_agents {
            self.cue[i] = rng.random_range(0..self.k);
            self.t[i] = 0;
            self.write_obs(i, obs);
        }
        Ok(())
    }

    fn step<R: Rng + ?Sized>(
        &mut self,
        actions: &[usize],
        out: &mut StepBuffers,
        rng: &mut R,
    ) -> Result<(), ShapeError> {
        // Without building a spec (and its branch list) every step.
        out.validate_rows(self.n_agents, self.k, 1, actions)?;
        for i in 0..self.n_agents {
            let want = (self.cue[i] + 1) % self.k;
            out.rewards[i] = if actions[i] == want { 1.0 } else { 0.0 };
            self.t[i] += 1;
            out.terminated[i] = false;
            out.truncated[i] = self.t[i] >= self.episode_len;
            self.cue[i] = rng.random_range(0..self.k);
            if out.truncated[i] {
                self.write_obs(i, &mut out.final_obs);
                self.t[i] = 0;
                self.cue[i] = rng.random_range(0..self.k);
            }
            self.write_obs(i, &mut out.obs);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn buffers_of_the_wrong_length_are_refused_before_anything_changes() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut env = MatchEnv::new(3, 4, 5);
        let spec = env.spec();
        let mut obs = vec![0.0; 12];
        env.reset(&mut obs, &mut rng).unwrap();
        let before = env.clone();
        assert_eq!(
            env.reset(&mut obs[..11], &mut rng),
            Err(ShapeError::Length {
                what: "observations",
                expected: 12,
                found: 11
            })
        );
        let mut out = StepBuffers::new(&spec);
        assert_eq!(
            env.step(&[0, 1], &mut out, &mut rng),
            Err(ShapeError::Length {
                what: "actions",
                expected: 3,
                found: 2
            })
        );
        out.final_obs.pop();
        assert_eq!(
            env.step(&[0, 1, 2], &mut out, &mut rng),
            Err(ShapeError::Length {
                what: "final observations",
                expected: 12,
                found: 11
            })
        );
        assert_eq!(env, before);
        // A runner over an environment that refuses its reset reports it.
        struct Refusing;
        impl VecEnv for Refusing {
            fn spec(&self) -> EnvSpec {
                MatchEnv::new(2, 2, 2).spec()
            }
            fn reset<R: Rng + ?Sized>(
                &mut self,
                obs: &mut [f32],
                _: &mut R,
            ) -> Result<(), ShapeError> {
                check_observations(&self.spec(), &obs[1..])
            }
            fn step<R: Rng + ?Sized>(
                &mut self,
                _: &[usize],
                _: &mut StepBuffers,
                _: &mut R,
            ) -> Result<(), ShapeError> {
                Ok(())
            }
        }
        assert!(matches!(
            Runner::new(&mut Refusing, &mut rng),
            Err(ShapeError::Length { found: 3, .. })
        ));
    }
}
