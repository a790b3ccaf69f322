//! One short learning run (release mode, a few seconds of training): PPO with the original's
//! settings on the single-agent intersection must beat a random policy's success rate by a wide
//! margin.

use av_examples::{EpisodeWindow, act, policy_spec, record};
use av_marl::{IntersectionEnv, IntersectionEnvConfig, IntersectionMode, VecRunner};
use av_ppo::{PpoConfig, Trainer};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn runner(seed: u64) -> VecRunner<IntersectionEnv> {
    let config = IntersectionEnvConfig {
        mode: IntersectionMode::SingleAgent,
        ..IntersectionEnvConfig::default()
    };
    let envs = (0..16)
        .map(|_| IntersectionEnv::new(config.clone()).unwrap())
        .collect();
    let mut runner = VecRunner::new(envs, 0).unwrap();
    runner.reset(seed).unwrap();
    runner
}

/// Success rate over `episodes` episodes of a policy given as a function of the observations.
fn success_rate(
    runner: &mut VecRunner<IntersectionEnv>,
    episodes: usize,
    mut choose: impl FnMut(&[f32], &mut [usize]),
) -> f64 {
    let mut window = EpisodeWindow::default();
    while window.episodes < episodes {
        let batch = runner.policy_mut(0);
        choose(&batch.outputs.observations, &mut batch.discrete_actions);
        runner.step().unwrap();
        for info in &runner.policy(0).outputs.infos {
            if let Some(stats) = &info.episode {
                window.add(stats);
            }
        }
    }
    window.mean("success").unwrap_or(0.0)
}

#[test]
fn ppo_beats_a_random_policy_on_the_single_agent_intersection() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let random = success_rate(&mut runner(1), 100, |_, actions| {
        for a in actions.iter_mut() {
            *a = rng.random_range(0..3);
        }
    });

    let steps = 400_000;
    let config = PpoConfig {
        max_steps: steps,
        ..PpoConfig::default()
    };
    let mut train = runner(2);
    let spec = policy_spec(&train, 0).unwrap();
    let mut trainer = Trainer::new(config, spec, None, &mut rng).unwrap();
    while trainer.steps() < steps {
        act(&mut trainer, train.policy_mut(0), &mut rng).unwrap();
        train.step().unwrap();
        record(&mut trainer, train.policy(0), &mut rng).unwrap();
    }
    let mut policy = trainer.policy().clone();
    let trained = success_rate(&mut runner(3), 100, |obs, actions| {
        policy.act_greedy(obs, actions).unwrap();
    });
    println!("success: random {random:.2}, PPO after {steps} steps {trained:.2}");
    assert!(
        random <= 0.1,
        "a random policy should almost never arrive ({random})"
    );
    assert!(trained >= 0.5, "PPO arrived in {trained} of episodes");
}
