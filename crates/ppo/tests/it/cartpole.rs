//! PPO solves CartPole-v1, written here exactly as Gymnasium defines it.

use av_ppo::heads::ActionBranches;
use av_ppo::nn::Activation;
use av_ppo::policy::ShapeError;
use av_ppo::{EnvSpec, PpoConfig, Runner, StepBuffers, Trainer, VecEnv, check_observations};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Gymnasium's `CartPole-v1` (classic_control/cartpole.py): Euler integration, τ = 0.02 s,
/// g = 9.8, cart 1.0 kg, pole 0.1 kg with half-length 0.5 m, force ±10 N; terminated when
/// |x| > 2.4 m or |θ| > 12°; reward 1 per step; truncated after 500 steps (the TimeLimit of v1);
/// initial state U(−0.05, 0.05)⁴.
#[derive(Debug, Clone)]
pub struct CartPole {
    state: Vec<[f64; 4]>,
    t: Vec<u32>,
}

const GRAVITY: f64 = 9.8;
const MASSCART: f64 = 1.0;
const MASSPOLE: f64 = 0.1;
const TOTAL_MASS: f64 = MASSCART + MASSPOLE;
const LENGTH: f64 = 0.5;
const POLEMASS_LENGTH: f64 = MASSPOLE * LENGTH;
const FORCE_MAG: f64 = 10.0;
const TAU: f64 = 0.02;
const THETA_THRESHOLD: f64 = 12.0 * 2.0 * std::f64::consts::PI / 360.0;
const X_THRESHOLD: f64 = 2.4;
pub const MAX_EPISODE_STEPS: u32 = 500;

impl CartPole {
    pub fn new(n: usize) -> Self {
        CartPole {
            state: vec![[0.0; 4]; n],
            t: vec![0; n],
        }
    }

    fn reset_one<R: Rng + ?Sized>(&mut self, i: usize, rng: &mut R) {
        for v in &mut self.state[i] {
            *v = rng.random_range(-0.05..0.05);
        }
        self.t[i] = 0;
    }

    fn write(&self, i: usize, obs: &mut [f32]) {
        for j in 0..4 {
            obs[i * 4 + j] = self.state[i][j] as f32;
        }
    }

    /// One step of agent `i`; returns (terminated, truncated).
    fn physics(&mut self, i: usize, action: usize) -> (bool, bool) {
        let [x, x_dot, theta, theta_dot] = self.state[i];
        let force = if action == 1 { FORCE_MAG } else { -FORCE_MAG };
        let (sin, cos) = theta.sin_cos();
        let temp = (force + POLEMASS_LENGTH * theta_dot * theta_dot * sin) / TOTAL_MASS;
        let thetaacc = (GRAVITY * sin - cos * temp)
            / (LENGTH * (4.0 / 3.0 - MASSPOLE * cos * cos / TOTAL_MASS));
        let xacc = temp - POLEMASS_LENGTH * thetaacc * cos / TOTAL_MASS;
        let s = [
            x + TAU * x_dot,
            x_dot + TAU * xacc,
            theta + TAU * theta_dot,
            theta_dot + TAU * thetaacc,
        ];
        self.state[i] = s;
        self.t[i] += 1;
        let terminated = s[0] < -X_THRESHOLD
            || s[0] > X_THRESHOLD
            || s[2] < -THETA_THRESHOLD
            || s[2] > THETA_THRESHOLD;
        (terminated, !terminated && self.t[i] >= MAX_EPISODE_STEPS)
    }
}

impl VecEnv for CartPole {
    fn spec(&self) -> EnvSpec {
        EnvSpec {
            obs_dim: 4,
            branches: ActionBranches::new(vec![2]).unwrap(),
            n_agents: self.state.len(),
        }
    }

    fn reset<R: Rng + ?Sized>(&mut self, obs: &mut [f32], rng: &mut R) -> Result<(), ShapeError> {
        check_observations(&self.spec(), obs)?;
        for i in 0..self.state.len() {
            self.reset_one(i, rng);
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
        for i in 0..self.state.len() {
            let (term, trunc) = self.physics(i, actions[i]);
            out.rewards[i] = 1.0;
            out.terminated[i] = term;
            out.truncated[i] = trunc;
            if term || trunc {
                self.write(i, &mut out.final_obs);
                self.reset_one(i, rng);
            }
            self.write(i, &mut out.obs);
        }
        Ok(())
    }
}

/// Settings tuned for CartPole (the studies' defaults are for 1e6-step driving tasks):
/// 8 environments, buffer 512, minibatch 128, 8 epochs, learning rate 1e-3 decaying linearly over
/// the 150,000-step budget, λ 0.95, β 0, policy and value 2 × 64 tanh, no value clipping (returns
/// reach ~100, far beyond ε = 0.2 per update).
pub fn cartpole_config() -> PpoConfig {
    let mut c = PpoConfig::default();
    c.hyperparameters.buffer_size = 512;
    c.hyperparameters.batch_size = 128;
    c.hyperparameters.num_epoch = 8;
    c.hyperparameters.learning_rate = 1e-3;
    c.hyperparameters.beta = 0.0;
    c.hyperparameters.lambd = 0.95;
    for n in [&mut c.network_settings, &mut c.value_network] {
        n.hidden_units = 64;
        n.num_layers = 2;
        n.activation = Activation::Tanh;
    }
    c.clip_value = false;
    c.time_horizon = 512;
    c.max_steps = BUDGET;
    c
}

pub const BUDGET: u64 = 150_000;
pub const N_ENVS: usize = 8;

/// Mean return of `episodes` greedy episodes.
pub fn evaluate(trainer: &mut Trainer, episodes: usize, seed: u64) -> f32 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut env = CartPole::new(1);
    let mut obs = [0.0f32; 4];
    let mut total = 0.0;
    for _ in 0..episodes {
        env.reset(&mut obs, &mut rng).unwrap();
        loop {
            let mut a = [0usize];
            trainer.policy_mut().act_greedy(&obs, &mut a).unwrap();
            let (term, trunc) = env.physics(0, a[0]);
            env.write(0, &mut obs);
            total += 1.0;
            if term || trunc {
                break;
            }
        }
    }
    total / episodes as f32
}

pub fn train_cartpole(seed: u64) -> (Trainer, f32) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut env = CartPole::new(N_ENVS);
    let mut trainer = Trainer::new(cartpole_config(), env.spec(), None, &mut rng).unwrap();
    let mut runner = Runner::new(&mut env, &mut rng).unwrap();
    let start = std::time::Instant::now();
    runner
        .run(&mut trainer, &mut env, BUDGET / N_ENVS as u64, &mut rng)
        .unwrap();
    let train_time = start.elapsed();
    assert_eq!(trainer.steps(), BUDGET);
    let score = evaluate(&mut trainer, 20, seed + 1000);
    eprintln!(
        "cartpole seed {seed}: greedy mean return {score:.1} over 20 episodes after {} steps, trained in {:.2} s",
        trainer.steps(),
        train_time.as_secs_f64()
    );
    (trainer, score)
}

#[test]
fn ppo_solves_cartpole_for_three_seeds() {
    for seed in [1, 2, 3] {
        let (_, score) = train_cartpole(seed);
        assert!(score >= 475.0, "seed {seed}: mean return {score}");
    }
}
