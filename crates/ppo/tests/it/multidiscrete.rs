//! PPO on a multi-discrete action: two independent branches learned together.

use av_ppo::heads::ActionBranches;
use av_ppo::policy::ShapeError;
use av_ppo::{EnvSpec, PpoConfig, Runner, StepBuffers, Trainer, VecEnv, check_observations};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Each agent sees a one-hot cue `c` of 6; branch 0 (2 choices) earns 0.5 for `c mod 2`, branch 1
/// (3 choices) earns 0.5 for `c mod 3`. Episodes of 8 steps, truncated.
struct TwoBranchBandit {
    cue: Vec<usize>,
    t: Vec<usize>,
}

const CUES: usize = 6;

impl TwoBranchBandit {
    fn write(&self, i: usize, obs: &mut [f32]) {
        let row = &mut obs[i * CUES..(i + 1) * CUES];
        row.fill(0.0);
        row[self.cue[i]] = 1.0;
    }
}

impl VecEnv for TwoBranchBandit {
    fn spec(&self) -> EnvSpec {
        EnvSpec {
            obs_dim: CUES,
            branches: ActionBranches::new(vec![2, 3]).unwrap(),
            n_agents: self.cue.len(),
        }
    }

    fn reset<R: Rng + ?Sized>(&mut self, obs: &mut [f32], rng: &mut R) -> Result<(), ShapeError> {
        check_observations(&self.spec(), obs)?;
        for i in 0..self.cue.len() {
            self.cue[i] = rng.random_range(0..CUES);
            self.t[i] = 0;
            self.write(i, obs);
        }
        Ok(())
    }

    fn step<R: Rng + ?Sized>(
        &mut self,
        actions: &[usize],
        out: &mut StepBuffers,
        rng: &mut R,
    ) -> Result<(), ShapeError> {
        out.validate(&self.spec(), actions)?;
        for i in 0..self.cue.len() {
            let c = self.cue[i];
            out.rewards[i] = 0.5 * f32::from(u8::from(actions[2 * i] == c % 2))
                + 0.5 * f32::from(u8::from(actions[2 * i + 1] == c % 3));
            self.t[i] += 1;
            out.terminated[i] = false;
            out.truncated[i] = self.t[i] >= 8;
            if out.truncated[i] {
                self.write(i, &mut out.final_obs);
                self.t[i] = 0;
            }
            self.cue[i] = rng.random_range(0..CUES);
            self.write(i, &mut out.obs);
        }
        Ok(())
    }
}

#[test]
fn ppo_learns_both_branches() {
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let mut env = TwoBranchBandit {
        cue: vec![0; 8],
        t: vec![0; 8],
    };
    // Small networks, buffer 256, lr 1e-3, γ 0.5 (rewards are independent per step).
    let mut config = crate::imitation::small(PpoConfig::default());
    config.reward_signals.extrinsic.gamma = 0.5;
    let mut trainer = Trainer::new(config, env.spec(), None, &mut rng).unwrap();
    let mut runner = Runner::new(&mut env, &mut rng).unwrap();
    let metrics = runner
        .run(&mut trainer, &mut env, 32 * 40, &mut rng)
        .unwrap();
    let last = metrics.last().unwrap();
    eprintln!(
        "multi-discrete: reward {:.3} -> {:.3}, entropy {:.3} -> {:.3}",
        metrics[0].extrinsic_reward, last.extrinsic_reward, metrics[0].entropy, last.entropy
    );
    for c in 0..CUES {
        let mut obs = [0.0f32; CUES];
        obs[c] = 1.0;
        let mut a = [0usize; 2];
        trainer.policy_mut().act_greedy(&obs, &mut a).unwrap();
        assert_eq!(a, [c % 2, c % 3], "cue {c}");
    }
    assert!(
        last.extrinsic_reward > 0.9,
        "mean reward {}",
        last.extrinsic_reward
    );
}
