//! av-ppo training throughput, environment excluded (inference + update).
//!
//! Workload: 8 agents, 32 observation values, two action branches of 3 (throttle × steer-like),
//! policy 3 × 128 Swish, value 2 × 128 Swish, buffer 1024, 3 epochs (the original's settings,
//! PARAMETERS.md), with minibatch 64 (the original) and larger. One iteration is one buffer cycle:
//! 128 `act` + `record` calls of 8 agents (1024 agent-steps) ending in one update, so criterion's
//! element throughput is agent-steps per second. Observations come from a precomputed pool so the
//! "environment" costs a copy.
//!
//! Run: `cargo bench -p av-benches --bench ppo -- --warm-up-time 1 --measurement-time 3`
//! The `_2threads` cases set `gradient_threads = 2`; they only run in parallel with
//! `--features av-ppo/parallel` (without it they measure the split's overhead on one thread).

use av_ppo::demo::Demonstrations;
use av_ppo::heads::ActionBranches;
use av_ppo::{EnvSpec, PpoConfig, StepResult, Trainer};
use criterion::{BenchmarkId, Criterion, Throughput, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use std::time::{Duration, Instant};

const AGENTS: usize = 8;
const OBS: usize = 32;
const POOL: usize = 4096;

fn spec() -> EnvSpec {
    EnvSpec {
        obs_dim: OBS,
        branches: ActionBranches::new(vec![3, 3]).unwrap(),
        n_agents: AGENTS,
    }
}

struct FakeEnv {
    pool: Vec<f32>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    cursor: usize,
    t: u64,
}

impl FakeEnv {
    fn new(rng: &mut ChaCha8Rng) -> Self {
        FakeEnv {
            pool: (0..POOL * OBS)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect(),
            rewards: vec![0.0; AGENTS],
            terminated: vec![false; AGENTS],
            truncated: vec![false; AGENTS],
            cursor: 0,
            t: 0,
        }
    }

    fn obs(&self) -> &[f32] {
        &self.pool[self.cursor * OBS..(self.cursor + AGENTS) * OBS]
    }

    /// Advances the fake environment; episodes end every 200 steps (one agent terminated, the
    /// others truncated) so both bootstrapping paths are exercised.
    fn step(&mut self) {
        self.t += 1;
        self.cursor = (self.cursor + AGENTS) % (POOL - AGENTS);
        for i in 0..AGENTS {
            self.rewards[i] = ((self.t as usize + i) % 7) as f32 * 0.1;
            let end = self.t.is_multiple_of(200);
            self.terminated[i] = end && i == 0;
            self.truncated[i] = end && i != 0;
        }
    }
}

fn config(batch: usize) -> PpoConfig {
    let mut c = PpoConfig::default();
    c.hyperparameters.batch_size = batch;
    c
}

fn two_threads(mut c: PpoConfig) -> PpoConfig {
    c.gradient_threads = 2;
    c
}

fn demos(rng: &mut ChaCha8Rng) -> Demonstrations {
    let n = 1000;
    Demonstrations::new(
        OBS,
        ActionBranches::new(vec![3, 3]).unwrap(),
        (0..n * OBS).map(|_| rng.random_range(-1.0..1.0)).collect(),
        (0..n * 2).map(|_| rng.random_range(0..3)).collect(),
        vec![0.0; n],
        vec![false; n],
    )
    .unwrap()
}

/// One act + env + record step; returns whether an update ran.
fn step(
    trainer: &mut Trainer,
    env: &mut FakeEnv,
    actions: &mut [usize],
    next: &mut Vec<f32>,
    rng: &mut ChaCha8Rng,
) -> bool {
    trainer.act(env.obs(), actions, rng).unwrap();
    env.step();
    next.clear();
    next.extend_from_slice(env.obs());
    let r = StepResult {
        rewards: &env.rewards,
        terminated: &env.terminated,
        truncated: &env.truncated,
        next_obs: next,
        final_obs: next,
    };
    trainer.record(r, rng).unwrap().is_some()
}

fn bench_cycles(c: &mut Criterion) {
    let mut group = c.benchmark_group("ppo_cycle");
    group.throughput(Throughput::Elements(1024));
    let cases: Vec<(&str, PpoConfig, bool)> = vec![
        ("3x128_b64_buf1024_e3", config(64), false),
        ("3x128_b256_buf1024_e3", config(256), false),
        ("3x128_b1024_buf1024_e3", config(1024), false),
        ("racing_gail_icm_bc_b64", PpoConfig::racing(), true),
        (
            "3x128_b64_buf1024_e3_2threads",
            two_threads(config(64)),
            false,
        ),
        (
            "3x128_b256_buf1024_e3_2threads",
            two_threads(config(256)),
            false,
        ),
        (
            "3x128_b1024_buf1024_e3_2threads",
            two_threads(config(1024)),
            false,
        ),
        (
            "racing_gail_icm_bc_b64_2threads",
            two_threads(PpoConfig::racing()),
            true,
        ),
    ];
    for (name, cfg, with_demos) in cases {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let d = with_demos.then(|| demos(&mut rng));
        let mut trainer = Trainer::new(cfg, spec(), d, &mut rng).unwrap();
        let mut env = FakeEnv::new(&mut rng);
        let mut actions = vec![0usize; AGENTS * 2];
        let mut next = Vec::with_capacity(AGENTS * OBS);
        group.bench_function(BenchmarkId::from_parameter(name), |b| {
            b.iter(|| {
                // One full buffer: 128 steps of 8 agents, ending in an update.
                while !step(&mut trainer, &mut env, &mut actions, &mut next, &mut rng) {}
                black_box(trainer.updates())
            })
        });
    }
    group.finish();
}

fn bench_update_only(c: &mut Criterion) {
    let mut group = c.benchmark_group("ppo_update");
    for (name, cfg) in [
        ("3x128_b64_buf1024_e3", config(64)),
        ("3x128_b256_buf1024_e3", config(256)),
    ] {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut trainer = Trainer::new(cfg, spec(), None, &mut rng).unwrap();
        let mut env = FakeEnv::new(&mut rng);
        let mut actions = vec![0usize; AGENTS * 2];
        let mut next = Vec::with_capacity(AGENTS * OBS);
        let rows = trainer.rows_per_update();
        group.bench_function(BenchmarkId::from_parameter(name), |b| {
            b.iter_custom(|iters| {
                let mut total = Duration::ZERO;
                for _ in 0..iters {
                    for _ in 0..rows - 1 {
                        step(&mut trainer, &mut env, &mut actions, &mut next, &mut rng);
                    }
                    // Time only the step whose `record` runs the update.
                    let start = Instant::now();
                    let updated = step(&mut trainer, &mut env, &mut actions, &mut next, &mut rng);
                    total += start.elapsed();
                    assert!(updated);
                }
                total
            })
        });
    }
    group.finish();
}

fn bench_inference(c: &mut Criterion) {
    let mut group = c.benchmark_group("ppo_inference");
    group.throughput(Throughput::Elements(AGENTS as u64));
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let trainer = Trainer::new(config(64), spec(), None, &mut rng).unwrap();
    let mut policy = trainer.policy().clone();
    let env = FakeEnv::new(&mut rng);
    let mut actions = vec![0usize; AGENTS * 2];
    let mut logp = vec![0.0f32; AGENTS];
    group.bench_function("3x128_8_agents", |b| {
        b.iter(|| {
            policy
                .act(env.obs(), &mut actions, Some(&mut logp), &mut rng)
                .unwrap();
            black_box(actions[0])
        })
    });
    group.finish();
}

mod group {
    //! criterion's generated group function has no doc comment.
    #![allow(missing_docs)]
    use super::{bench_cycles, bench_inference, bench_update_only};
    criterion::criterion_group!(benches, bench_cycles, bench_update_only, bench_inference);
}
criterion_main!(group::benches);
