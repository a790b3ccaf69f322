//! A trivial reference environment for tests of learners and runners.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{ActionError, Actions, EnvSpec, EpisodeStats, Info, ParallelEnv, Space, StepOutput};

/// Each agent sees a one-hot cue among `n_cues` and must answer with the cue's index: a right
/// answer earns +1 and a new cue, a wrong one ends the episode (terminated, reward 0), and agent `i`'s
/// episode is truncated after `horizon + i` steps, so agents finish at different times and reset
/// independently. The best return is `horizon + i`.
#[derive(Debug, Clone)]
pub struct MatchingEnv {
    spec: EnvSpec,
    horizon: usize,
    rng: ChaCha8Rng,
    cues: Vec<usize>,
    steps: Vec<u32>,
    returns: Vec<f64>,
}

impl MatchingEnv {
    /// `n_agents` agents (one shared policy), `n_cues` cues (at least 1), episodes of at most
    /// `horizon + i` steps for agent `i`.
    pub fn new(n_agents: usize, n_cues: usize, horizon: usize) -> Self {
        Self::with_policies(vec![0; n_agents], n_cues, horizon)
    }

    /// Like [`MatchingEnv::new`], with the policy of each agent given.
    pub fn with_policies(policies: Vec<usize>, n_cues: usize, horizon: usize) -> Self {
        let n = policies.len();
        let n_cues = n_cues.max(1);
        Self {
            spec: EnvSpec {
                agents: (0..n).map(|i| format!("agent_{i}")).collect(),
                policies,
                observation_space: Space::uniform_box(n_cues, 0.0, 1.0),
                action_space: Space::Discrete(n_cues),
            },
            horizon: horizon.max(1),
            rng: ChaCha8Rng::seed_from_u64(0),
            cues: vec![0; n],
            steps: vec![0; n],
            returns: vec![0.0; n],
        }
    }

    fn write(&self, agent: usize, row: &mut [f32]) {
        row.fill(0.0);
        row[self.cues[agent]] = 1.0;
    }

    fn restart(&mut self, agent: usize) {
        self.cues[agent] = self.rng.random_range(0..self.spec.obs_dim());
        self.steps[agent] = 0;
        self.returns[agent] = 0.0;
    }
}

impl ParallelEnv for MatchingEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64, observations: &mut [f32]) -> Result<(), ActionError> {
        self.spec.validate_observations(observations)?;
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        let d = self.spec.obs_dim();
        for agent in 0..self.spec.n_agents() {
            self.restart(agent);
            self.write(agent, &mut observations[agent * d..(agent + 1) * d]);
        }
        Ok(())
    }

    fn step(&mut self, actions: Actions<'_>, out: StepOutput<'_>) -> Result<(), ActionError> {
        actions.validate(&self.spec)?;
        out.validate(&self.spec)?;
        let d = self.spec.obs_dim();
        for agent in 0..self.spec.n_agents() {
            let right = actions.discrete[agent] == self.cues[agent];
            let reward = if right { 1.0 } else { 0.0 };
            self.steps[agent] += 1;
            self.returns[agent] += reward;
            let terminated = !right;
            let truncated = right && self.steps[agent] as usize >= self.horizon + agent;
            out.rewards[agent] = reward as f32;
            out.terminated[agent] = terminated;
            out.truncated[agent] = truncated;
            out.infos[agent] = Info::default();
            if right {
                self.cues[agent] = self.rng.random_range(0..d);
            }
            let row = agent * d..(agent + 1) * d;
            if terminated || truncated {
                self.write(agent, &mut out.final_observations[row.clone()]);
                out.infos[agent].episode = Some(EpisodeStats {
                    length: self.steps[agent],
                    total_reward: self.returns[agent],
                    truncated,
                    metrics: vec![("success".into(), if truncated { 1.0 } else { 0.0 })],
                });
                self.restart(agent);
            }
            self.write(agent, &mut out.observations[row]);
        }
        Ok(())
    }
}
