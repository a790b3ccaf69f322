//! av-marl racing environment throughput, in agent-steps per second: the full F1TENTH vehicle
//! model (two 10 ms physics steps per 20 ms decision), actuators, encoders, IMU, IPS, a 27-beam
//! LIDAR at 40 Hz cast against Porto's walls and the other car, gate and lap bookkeeping and
//! collision checks after every physics step.
//!
//! Workloads (2 cars per environment, criterion's element throughput is agent-steps):
//! * `step_random`: one environment, actions from a seeded table (mostly the lowest throttle,
//!   random steer), so cars crash and restart as early in training;
//! * `step_pursuit`: one environment, both cars driven by the discretised pure-pursuit driver
//!   (its cost included), so cars lap without crashing;
//! * `vec_random/{1,2}threads`: a `VecRunner` of 8 copies with the random actions.
//!
//! Run: `cargo bench -p av-benches --bench marl_racing -- --warm-up-time 1 --measurement-time 3`

use std::hint::black_box;
use std::sync::Arc;

use av_marl::{
    Actions, ParallelEnv, PurePursuit, PurePursuitConfig, RacingConfig, RacingEnv, StepBuffers,
    THROTTLE_LEVELS, VecRunner,
};
use av_scenario::{Pose2, Track};
use criterion::{BenchmarkId, Criterion, Throughput, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const TABLE: usize = 4096;

fn action_table() -> Vec<usize> {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    (0..TABLE)
        .flat_map(|_| {
            let throttle = if rng.random::<f64>() < 0.8 {
                0
            } else {
                rng.random_range(0..3)
            };
            [throttle, rng.random_range(0..3)]
        })
        .collect()
}

fn racing(c: &mut Criterion) {
    let track = Arc::new(Track::porto().expect("Porto is embedded"));
    let config = RacingConfig::default();
    let table = action_table();
    let mut group = c.benchmark_group("racing");

    group.throughput(Throughput::Elements(2));
    let mut env = RacingEnv::with_track(config.clone(), track.clone()).unwrap();
    let mut b = StepBuffers::new(env.spec());
    env.reset(7, &mut b.observations).unwrap();
    let mut k = 0;
    group.bench_function("step_random", |bench| {
        bench.iter(|| {
            let a = &table[(k % TABLE) * 4 % (2 * TABLE)..][..4];
            k += 1;
            env.step(Actions::discrete(a), b.output()).unwrap();
            black_box(&b.rewards);
        })
    });

    let mut env = RacingEnv::with_track(config.clone(), track.clone()).unwrap();
    env.reset(7, &mut b.observations).unwrap();
    let mut drivers: Vec<PurePursuit> = (0..2)
        .map(|_| PurePursuit::new(track.centerline(), PurePursuitConfig::default()).unwrap())
        .collect();
    let mut actions = [0usize; 4];
    group.bench_function("step_pursuit", |bench| {
        bench.iter(|| {
            for (i, driver) in drivers.iter_mut().enumerate() {
                let car = env.cars()[i].car();
                let p = car.pose();
                let command = driver.control(&Pose2::new(p.x, p.y, p.yaw), car.readings().speed);
                actions[2 * i..2 * i + 2].copy_from_slice(&command.discretize(
                    &THROTTLE_LEVELS,
                    3,
                    0.1,
                ));
            }
            env.step(Actions::discrete(&actions), b.output()).unwrap();
            for (i, driver) in drivers.iter_mut().enumerate() {
                if b.terminated[i] || b.truncated[i] {
                    driver.reset();
                }
            }
            black_box(&b.rewards);
        })
    });

    const COPIES: usize = 8;
    group.throughput(Throughput::Elements(2 * COPIES as u64));
    for threads in [1, 2] {
        let envs = (0..COPIES)
            .map(|_| RacingEnv::with_track(config.clone(), track.clone()).unwrap())
            .collect();
        let mut runner = VecRunner::new(envs, threads).unwrap();
        runner.reset(3).unwrap();
        let mut k = 0;
        group.bench_with_input(
            BenchmarkId::new("vec_random", format!("{threads}threads")),
            &threads,
            |bench, _| {
                bench.iter(|| {
                    for p in 0..2 {
                        let batch = runner.policy_mut(p);
                        let rows = batch.discrete_actions.len();
                        let start = (k * rows) % (2 * TABLE - rows);
                        batch
                            .discrete_actions
                            .copy_from_slice(&table[start..start + rows]);
                        k += 1;
                    }
                    runner.step().unwrap();
                    black_box(&runner.policy(0).outputs.rewards);
                })
            },
        );
    }
    group.finish();
}

mod group {
    //! criterion's generated group function has no doc comment.
    #![allow(missing_docs)]
    criterion::criterion_group!(benches, super::racing);
}
criterion_main!(group::benches);
