//! Behavioural cloning, GAIL and determinism on the reference [`MatchEnv`].

use av_ppo::config::{BehavioralCloningSettings, GailSettings};
use av_ppo::demo::{DemoRecorder, Demonstrations};
use av_ppo::nn::Activation;
use av_ppo::{MatchEnv, PpoConfig, Runner, Trainer, VecEnv};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

pub const K: usize = 6;

/// `steps` expert steps on a one-agent [`MatchEnv`].
pub fn expert_demos(steps: usize, seed: u64) -> Demonstrations {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut env = MatchEnv::new(1, K, 16);
    let spec = env.spec();
    let mut rec = DemoRecorder::new(spec.obs_dim, spec.branches.clone());
    let mut obs = vec![0.0; K];
    env.reset(&mut obs, &mut rng).unwrap();
    let mut out = av_ppo::StepBuffers::new(&spec);
    for _ in 0..steps {
        let a = [env.expert_action(&obs)];
        env.step(&a, &mut out, &mut rng).unwrap();
        let done = out.terminated[0] || out.truncated[0];
        rec.push(&obs, &a, out.rewards[0], done).unwrap();
        obs.copy_from_slice(&out.obs);
    }
    rec.finish().unwrap()
}

/// Greedy agreement of the trainer's policy with the scripted expert on every cue.
pub fn agreement(trainer: &mut Trainer) -> f32 {
    let env = MatchEnv::new(1, K, 16);
    let mut hits = 0;
    for cue in 0..K {
        let mut obs = vec![0.0; K];
        obs[cue] = 1.0;
        let mut a = [0usize];
        trainer.policy_mut().act_greedy(&obs, &mut a).unwrap();
        hits += usize::from(a[0] == env.expert_action(&obs));
    }
    hits as f32 / K as f32
}

/// Sampled (stochastic) agreement with the expert: the policy's probability mass on the expert's
/// action, estimated over many draws.
pub fn sampled_agreement(trainer: &mut Trainer, seed: u64) -> f32 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let env = MatchEnv::new(1, K, 16);
    let mut hits = 0;
    let draws = 2000;
    for d in 0..draws {
        let mut obs = vec![0.0; K];
        obs[d % K] = 1.0;
        let mut a = [0usize];
        trainer
            .policy_mut()
            .act(&obs, &mut a, None, &mut rng)
            .unwrap();
        hits += usize::from(a[0] == env.expert_action(&obs));
    }
    hits as f32 / draws as f32
}

/// Small networks so the tests stay quick; the settings under test are stated in each test.
pub fn small(mut c: PpoConfig) -> PpoConfig {
    for n in [&mut c.network_settings, &mut c.value_network] {
        n.hidden_units = 32;
        n.num_layers = 2;
        n.activation = Activation::Swish;
    }
    c.hyperparameters.buffer_size = 256;
    c.hyperparameters.learning_rate = 1e-3;
    c.max_steps = 100_000;
    c
}

#[test]
fn behavioural_cloning_alone_recovers_the_expert() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut config = small(PpoConfig::default());
    // No extrinsic reward: the policy learns only from the BC loss (strength 1.0 here).
    config.reward_signals.extrinsic.strength = 0.0;
    config.behavioral_cloning = Some(BehavioralCloningSettings {
        strength: 1.0,
        ..BehavioralCloningSettings::default()
    });
    let mut env = MatchEnv::new(4, K, 16);
    let mut trainer =
        Trainer::new(config, env.spec(), Some(expert_demos(1000, 1)), &mut rng).unwrap();
    let before = sampled_agreement(&mut trainer, 5);
    let mut runner = Runner::new(&mut env, &mut rng).unwrap();
    let metrics = runner
        .run(&mut trainer, &mut env, 64 * 10, &mut rng)
        .unwrap();
    let after = sampled_agreement(&mut trainer, 5);
    let bc: Vec<f32> = metrics.iter().map(|m| m.bc_loss.unwrap()).collect();
    eprintln!("BC: sampled agreement {before:.3} -> {after:.3}, loss {bc:?}");
    assert!(after >= 0.95, "sampled agreement {after}");
    assert_eq!(agreement(&mut trainer), 1.0);
    assert!(bc.last().unwrap() < &bc[0]);
}

#[test]
fn gail_reward_rises_as_the_policy_imitates() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let mut config = small(PpoConfig::default());
    // GAIL alone drives learning: no extrinsic reward, strength 1.0, discriminator on
    // (observation, action) pairs with lr 1e-3.
    config.reward_signals.extrinsic.strength = 0.0;
    config.reward_signals.gail = Some(GailSettings {
        strength: 1.0,
        use_actions: true,
        learning_rate: 3e-3,
        encoding_size: 32,
        ..GailSettings::default()
    });
    config.hyperparameters.beta = 1e-2;
    config.hyperparameters.learning_rate = 3e-4;
    let mut env = MatchEnv::new(4, K, 16);
    let mut trainer =
        Trainer::new(config, env.spec(), Some(expert_demos(1000, 2)), &mut rng).unwrap();
    let mut runner = Runner::new(&mut env, &mut rng).unwrap();
    let before = sampled_agreement(&mut trainer, 6);
    let metrics = runner
        .run(&mut trainer, &mut env, 64 * 250, &mut rng)
        .unwrap();
    let after = sampled_agreement(&mut trainer, 6);
    let rewards: Vec<f32> = metrics.iter().map(|m| m.gail_reward.unwrap()).collect();
    let estimates: Vec<(f32, f32)> = metrics
        .iter()
        .map(|m| {
            let g = m.gail.unwrap();
            (g.expert_estimate, g.policy_estimate)
        })
        .collect();
    eprintln!(
        "GAIL: agreement {before:.3} -> {after:.3}\n rewards {rewards:?}\n D(expert), D(policy) {estimates:?}"
    );
    // The discriminator learns to separate expert from the (initially random) policy, so the
    // policy's reward first falls ...
    let (low_at, low) =
        rewards
            .iter()
            .copied()
            .enumerate()
            .fold(
                (0, f32::INFINITY),
                |acc, (i, r)| if r < acc.1 { (i, r) } else { acc },
            );
    let (e, p) = estimates[low_at];
    assert!(
        e > p + 0.1,
        "D(expert) {e} vs D(policy) {p} at the reward's low point"
    );
    // ... then the policy imitates the expert, and the reward it earns rises again.
    assert!(
        after > 0.8 && after > before + 0.5,
        "agreement {before} -> {after}"
    );
    let late = rewards[rewards.len() - 10..].iter().sum::<f32>() / 10.0;
    assert!(late > low * 1.5, "reward low {low}, late {late}");
}

fn run_racing_like(seed: u64, steps: u64, threads: usize) -> Trainer {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut config = small(PpoConfig::racing());
    config.gradient_threads = threads;
    config.reward_signals.gail.as_mut().unwrap().encoding_size = 16;
    config
        .reward_signals
        .curiosity
        .as_mut()
        .unwrap()
        .encoding_size = 16;
    config.network_settings.normalize = true;
    let mut env = MatchEnv::new(4, K, 16);
    let mut trainer =
        Trainer::new(config, env.spec(), Some(expert_demos(300, 3)), &mut rng).unwrap();
    let mut runner = Runner::new(&mut env, &mut rng).unwrap();
    runner.run(&mut trainer, &mut env, steps, &mut rng).unwrap();
    trainer
}

#[test]
fn seeded_runs_are_bit_identical() {
    let bits = |t: &Trainer| -> Vec<u32> {
        let mut v: Vec<u32> = t
            .policy()
            .actor()
            .params()
            .iter()
            .map(|x| x.to_bits())
            .collect();
        v.extend(t.critic().params().iter().map(|x| x.to_bits()));
        v.extend(
            t.gail()
                .unwrap()
                .discriminator()
                .params()
                .iter()
                .map(|x| x.to_bits()),
        );
        v
    };
    // With the split minibatch (parallel with the `parallel` feature) as well as without.
    for threads in [1, 2] {
        let a = run_racing_like(7, 64 * 3 + 10, threads);
        let b = run_racing_like(7, 64 * 3 + 10, threads);
        let c = run_racing_like(8, 64 * 3 + 10, threads);
        assert_eq!(a.updates(), 3);
        assert!(a.policy().actor().params().iter().all(|x| x.is_finite()));
        assert!(a.critic().params().iter().all(|x| x.is_finite()));
        assert_eq!(bits(&a), bits(&b));
        assert_ne!(bits(&a), bits(&c));
    }
}

#[test]
fn missing_demonstrations_are_an_error() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let env = MatchEnv::new(2, K, 16);
    let e = Trainer::new(PpoConfig::racing(), env.spec(), None, &mut rng);
    assert!(matches!(e, Err(av_ppo::PpoError::MissingDemonstrations(_))));
}

#[test]
fn two_policies_train_side_by_side_on_their_own_agents() {
    // Four agents in one environment: agents 0–1 drive policy A, agents 2–3 policy B. Only A is
    // rewarded for matching the expert (B's rewards are zeroed), so only A should learn.
    use av_ppo::StepBuffers;
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let mut env = MatchEnv::new(4, K, 16);
    let half = av_ppo::EnvSpec {
        n_agents: 2,
        ..env.spec()
    };
    let mut config = small(PpoConfig::default());
    config.hyperparameters.buffer_size = 128;
    // Rewards are independent per step: a short discount keeps the returns' noise low.
    config.reward_signals.extrinsic.gamma = 0.5;
    let mut a = Trainer::new(config.clone(), half.clone(), None, &mut rng).unwrap();
    let mut b = Trainer::new(config, half, None, &mut rng).unwrap();
    let mut obs = vec![0.0; 4 * K];
    env.reset(&mut obs, &mut rng).unwrap();
    let mut out = StepBuffers::new(&env.spec());
    let mut actions = vec![0usize; 4];
    let zeros = [0.0f32; 2];
    for _ in 0..64 * 40 {
        let (aa, ab) = actions.split_at_mut(2);
        a.act(&obs[..2 * K], aa, &mut rng).unwrap();
        b.act(&obs[2 * K..], ab, &mut rng).unwrap();
        env.step(&actions, &mut out, &mut rng).unwrap();
        let step = out.as_step_result();
        a.record(step.agents(0..2, K), &mut rng).unwrap();
        let b_step = av_ppo::StepResult {
            rewards: &zeros,
            ..step.agents(2..4, K)
        };
        b.record(b_step, &mut rng).unwrap();
        obs.copy_from_slice(&out.obs);
    }
    let (sa, sb) = (sampled_agreement(&mut a, 1), sampled_agreement(&mut b, 1));
    eprintln!("side by side: A {sa:.3}, B {sb:.3}");
    assert!(sa > 0.9, "rewarded policy {sa}");
    assert!(sb < 0.5, "unrewarded policy {sb}");
}
