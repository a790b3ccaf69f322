//! The environment contract and the vectorised runner, on the reference environment.

use av_marl::{
    ActionError, Actions, EnvSpec, MatchingEnv, ParallelEnv, RunnerError, StepOutput, VecRunner,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Answers right with probability 0.9, from a seeded generator.
fn noisy_answers(obs: &[f32], d: usize, rng: &mut ChaCha8Rng, out: &mut [usize]) {
    for (row, a) in obs.chunks(d).zip(out.iter_mut()) {
        let cue = row.iter().position(|&x| x == 1.0).unwrap();
        *a = if rng.random_bool(0.9) {
            cue
        } else {
            (cue + 1) % d
        };
    }
}

/// Observations, rewards, terminated and truncated flags of one policy after one step.
type StepRecord = (Vec<f32>, Vec<f32>, Vec<bool>, Vec<bool>);

fn trajectory(threads: usize, seed: u64) -> Vec<StepRecord> {
    let envs = (0..5)
        .map(|_| MatchingEnv::with_policies(vec![0, 1, 0], 4, 6))
        .collect();
    let mut runner = VecRunner::new(envs, threads).unwrap();
    runner.reset(seed).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut out = Vec::new();
    for _ in 0..200 {
        for p in 0..runner.n_policies() {
            let d = runner.policy(p).obs_dim();
            let obs = runner.policy(p).outputs.observations.clone();
            noisy_answers(
                &obs,
                d,
                &mut rng,
                &mut runner.policy_mut(p).discrete_actions,
            );
        }
        runner.step().unwrap();
        for p in 0..runner.n_policies() {
            let b = runner.policy(p);
            out.push((
                b.outputs.observations.clone(),
                b.outputs.rewards.clone(),
                b.outputs.terminated.clone(),
                b.outputs.truncated.clone(),
            ));
        }
    }
    out
}

#[test]
fn same_seed_same_trajectories_for_one_and_two_threads() {
    let one = trajectory(1, 9);
    let two = trajectory(2, 9);
    assert_eq!(one, two);
    assert_ne!(
        one,
        trajectory(2, 10),
        "a different seed should change the cues"
    );
}

#[test]
fn policies_batch_their_own_agents() {
    let envs = (0..3)
        .map(|_| MatchingEnv::with_policies(vec![1, 0, 1], 2, 4))
        .collect();
    let mut runner = VecRunner::new(envs, 1).unwrap();
    runner.reset(0).unwrap();
    assert_eq!(runner.n_policies(), 2);
    assert_eq!(runner.policy(0).rows(), &[(0, 1), (1, 1), (2, 1)]);
    assert_eq!(
        runner.policy(1).rows(),
        &[(0, 0), (0, 2), (1, 0), (1, 2), (2, 0), (2, 2)]
    );
    assert_eq!(runner.policy(1).outputs.observations.len(), 6 * 2);
}

#[test]
fn a_reset_after_a_step_that_ended_episodes_reports_no_end() {
    let envs = (0..2).map(|_| MatchingEnv::new(2, 3, 3)).collect();
    let mut runner = VecRunner::new(envs, 1).unwrap();
    runner.reset(0).unwrap();
    // Wrong answers: every agent's episode ends (terminated) and reports its stats.
    let d = runner.policy(0).obs_dim();
    let obs = runner.policy(0).outputs.observations.clone();
    for (row, a) in obs
        .chunks(d)
        .zip(runner.policy_mut(0).discrete_actions.iter_mut())
    {
        *a = (row.iter().position(|&x| x == 1.0).unwrap() + 1) % d;
    }
    runner.step().unwrap();
    let b = &runner.policy(0).outputs;
    assert!(b.terminated.iter().all(|&t| t));
    assert!(b.infos.iter().all(|i| i.episode.is_some()));
    runner.reset(1).unwrap();
    let b = &runner.policy(0).outputs;
    assert!(b.terminated.iter().all(|&t| !t), "{:?}", b.terminated);
    assert!(b.truncated.iter().all(|&t| !t));
    assert!(b.rewards.iter().all(|&r| r == 0.0));
    assert!(b.infos.iter().all(|i| i.episode.is_none()));
}

#[test]
fn output_buffers_and_batches_of_the_wrong_length_are_typed_errors() {
    let mut env = MatchingEnv::new(2, 3, 3);
    let mut b = av_marl::StepBuffers::new(env.spec());
    env.reset(0, &mut b.observations).unwrap();
    b.rewards.pop();
    assert_eq!(
        env.step(Actions::discrete(&[0, 0]), b.output()),
        Err(ActionError::OutputLength {
            buffer: "rewards",
            expected: 2,
            got: 1
        })
    );
    let envs = (0..2).map(|_| MatchingEnv::new(2, 3, 3)).collect();
    let mut runner = VecRunner::new(envs, 1).unwrap();
    runner.reset(0).unwrap();
    runner.policy_mut(0).discrete_actions.push(0);
    assert_eq!(
        runner.step(),
        Err(RunnerError::BatchLength {
            policy: 0,
            kind: "discrete",
            expected: 4,
            got: 5
        })
    );
}

/// The reference environment behind a spec of its own (one policy too few, no agents).
struct ShortSpec(MatchingEnv, EnvSpec);

impl ParallelEnv for ShortSpec {
    fn spec(&self) -> &EnvSpec {
        &self.1
    }
    fn reset(&mut self, seed: u64, observations: &mut [f32]) -> Result<(), ActionError> {
        self.0.reset(seed, observations)
    }
    fn step(&mut self, actions: Actions<'_>, out: StepOutput<'_>) -> Result<(), ActionError> {
        self.0.step(actions, out)
    }
}

#[test]
fn a_spec_without_agents_or_observations_is_refused() {
    let env = MatchingEnv::new(2, 3, 3);
    let mut spec = env.spec().clone();
    spec.agents.clear();
    spec.policies.clear();
    assert_eq!(
        VecRunner::new(vec![ShortSpec(env, spec)], 1).err(),
        Some(RunnerError::EmptySpec {
            agents: 0,
            obs_dim: 3
        })
    );
}

#[test]
fn a_spec_that_skips_a_policy_index_is_refused() {
    let env = MatchingEnv::new(2, 3, 3);
    for (policies, missing, highest) in [(vec![0, 2], 1, 2), (vec![1, 1 << 40], 0, 1 << 40)] {
        let mut spec = env.spec().clone();
        spec.policies = policies;
        assert_eq!(
            VecRunner::new(vec![ShortSpec(env.clone(), spec)], 1).err(),
            Some(RunnerError::UnusedPolicy { missing, highest })
        );
    }
}

#[test]
fn a_spec_without_one_policy_per_agent_is_refused() {
    let env = MatchingEnv::new(2, 3, 3);
    let mut spec = env.spec().clone();
    spec.policies.pop();
    assert_eq!(
        VecRunner::new(vec![ShortSpec(env, spec)], 1).err(),
        Some(RunnerError::PolicyCount {
            agents: 2,
            policies: 1
        })
    );
}

#[test]
fn auto_reset_keeps_the_final_observation() {
    let mut env = MatchingEnv::new(2, 3, 3);
    let d = env.spec().obs_dim();
    let mut obs = vec![0.0; 2 * d];
    env.reset(5, &mut obs).unwrap();
    let (mut rewards, mut term, mut trunc) = (vec![0.0; 2], vec![false; 2], vec![false; 2]);
    let mut fin = vec![-1.0; 2 * d];
    let mut infos = vec![av_marl::Info::default(); 2];
    // Agent 0 answers wrong at once (terminated), agent 1 answers right three times (truncated).
    for step in 0..4 {
        let cues: Vec<usize> = obs
            .chunks(d)
            .map(|r| r.iter().position(|&x| x == 1.0).unwrap())
            .collect();
        let actions = [(cues[0] + 1) % d, cues[1]];
        env.step(
            av_marl::Actions::discrete(&actions),
            av_marl::StepOutput {
                observations: &mut obs,
                rewards: &mut rewards,
                terminated: &mut term,
                truncated: &mut trunc,
                final_observations: &mut fin,
                infos: &mut infos,
            },
        )
        .unwrap();
        assert!(term[0] && !trunc[0], "agent 0 terminates every step");
        assert_eq!(rewards[0], 0.0);
        let stats = infos[0].episode.as_ref().unwrap();
        assert_eq!((stats.length, stats.total_reward), (1, 0.0));
        // Agent 1: horizon 3 + 1 = 4 steps, truncated on the fourth.
        assert_eq!(trunc[1], step == 3, "step {step}");
        if trunc[1] {
            let stats = infos[1].episode.as_ref().unwrap();
            assert_eq!(
                (stats.length, stats.total_reward, stats.truncated),
                (4, 4.0, true)
            );
            assert!(fin[d..].contains(&1.0), "final observation written");
        }
    }
}

#[test]
fn bad_actions_are_typed_errors() {
    let mut env = MatchingEnv::new(2, 3, 3);
    let d = env.spec().obs_dim();
    let mut obs = vec![0.0; 2 * d];
    env.reset(0, &mut obs).unwrap();
    let mut bufs = (
        vec![0.0; 2],
        vec![false; 2],
        vec![false; 2],
        vec![0.0; 2 * d],
        vec![av_marl::Info::default(); 2],
    );
    let mut step = |actions: &[usize]| {
        env.step(
            av_marl::Actions::discrete(actions),
            av_marl::StepOutput {
                observations: &mut obs,
                rewards: &mut bufs.0,
                terminated: &mut bufs.1,
                truncated: &mut bufs.2,
                final_observations: &mut bufs.3,
                infos: &mut bufs.4,
            },
        )
    };
    assert!(matches!(
        step(&[0]),
        Err(ActionError::WrongCount {
            expected: 2,
            got: 1,
            ..
        })
    ));
    assert!(matches!(
        step(&[0, 7]),
        Err(ActionError::OutOfRange {
            agent: 1,
            value: 7,
            size: 3,
            ..
        })
    ));
    let envs = (0..2).map(|_| MatchingEnv::new(1, 2, 2)).collect();
    let mut runner = VecRunner::new(envs, 1).unwrap();
    runner.reset(0).unwrap();
    runner.policy_mut(0).discrete_actions[1] = 9;
    let err = runner.step().unwrap_err();
    assert!(matches!(err, RunnerError::Action { env: 1, .. }), "{err}");
    assert!(matches!(
        VecRunner::<MatchingEnv>::new(vec![], 1),
        Err(RunnerError::NoEnvironments)
    ));
}

/// Resets `env` into a buffer one value short and checks that the reset is refused with the
/// buffer's lengths and that it changed nothing: the environment then steps as an untouched copy,
/// through the end of an episode and the restart that draws from its generator.
fn refuses_a_short_reset<E: ParallelEnv + Clone>(mut env: E, actions: &[usize]) {
    let mut b = av_marl::StepBuffers::new(env.spec());
    env.reset(3, &mut b.observations).unwrap();
    // Mid-episode, so that a reset would show even where starts are not drawn at random.
    for _ in 0..3 {
        env.step(Actions::discrete(actions), b.output()).unwrap();
    }
    let mut untouched = env.clone();
    let expected = b.observations.len();
    assert_eq!(
        env.reset(9, &mut b.observations[1..]),
        Err(ActionError::OutputLength {
            buffer: "observations",
            expected,
            got: expected - 1
        })
    );
    let mut reference = b.clone();
    let mut steps_after_an_end = None;
    for _ in 0..5000 {
        env.step(Actions::discrete(actions), b.output()).unwrap();
        untouched
            .step(Actions::discrete(actions), reference.output())
            .unwrap();
        assert_eq!(b, reference);
        if b.infos.iter().any(|i| i.episode.is_some()) {
            steps_after_an_end.get_or_insert(0);
        }
        if let Some(steps) = steps_after_an_end.as_mut() {
            *steps += 1;
            if *steps > 5 {
                return;
            }
        }
    }
    panic!("no episode ended in 5000 steps");
}

#[test]
fn a_reset_into_a_buffer_of_the_wrong_length_is_refused_and_changes_nothing() {
    refuses_a_short_reset(MatchingEnv::new(2, 3, 5), &[0, 1]);
    let intersection =
        av_marl::IntersectionEnv::new(av_marl::IntersectionEnvConfig::default()).unwrap();
    refuses_a_short_reset(intersection, &[1; 4]);
    let racing = av_marl::RacingEnv::new(av_marl::RacingConfig::default()).unwrap();
    refuses_a_short_reset(racing, &[1, 2, 1, 2]);
}

/// The reference environment, refusing every reset when `refuse` is set.
#[derive(Clone)]
struct RefusingReset {
    env: MatchingEnv,
    refuse: bool,
}

impl ParallelEnv for RefusingReset {
    fn spec(&self) -> &EnvSpec {
        self.env.spec()
    }
    fn reset(&mut self, seed: u64, observations: &mut [f32]) -> Result<(), ActionError> {
        if self.refuse {
            self.env.reset(seed, &mut observations[1..])
        } else {
            self.env.reset(seed, observations)
        }
    }
    fn step(&mut self, actions: Actions<'_>, out: StepOutput<'_>) -> Result<(), ActionError> {
        self.env.step(actions, out)
    }
}

#[test]
fn the_runner_reports_the_first_copy_that_refuses_its_reset() {
    let envs = [false, false, true, true]
        .into_iter()
        .map(|refuse| RefusingReset {
            env: MatchingEnv::new(2, 3, 3),
            refuse,
        })
        .collect();
    for threads in [1, 2] {
        let mut runner = VecRunner::new(Vec::clone(&envs), threads).unwrap();
        assert_eq!(
            runner.reset(0),
            Err(RunnerError::Action {
                env: 2,
                source: ActionError::OutputLength {
                    buffer: "observations",
                    expected: 6,
                    got: 5
                }
            })
        );
        // The batches are left as they were: never filled.
        assert!(
            runner
                .policy(0)
                .outputs
                .observations
                .iter()
                .all(|&x| x == 0.0)
        );
    }
}

#[test]
fn a_copy_replaced_with_another_spec_is_refused_before_any_copy_moves() {
    let envs = (0..3).map(|_| MatchingEnv::new(2, 3, 3)).collect();
    let mut runner = VecRunner::new(envs, 1).unwrap();
    runner.reset(0).unwrap();
    let before = runner.policy(0).outputs.clone();
    runner.envs_mut()[1] = MatchingEnv::new(2, 4, 3);
    let refused = Err(RunnerError::MismatchedEnvironments { index: 1 });
    assert_eq!(runner.reset(1), refused);
    assert_eq!(runner.step(), refused);
    assert_eq!(runner.policy(0).outputs, before);
}

#[test]
fn outputs_taken_from_a_batch_are_refilled_by_the_next_step() {
    let runner = || {
        let envs = (0..2).map(|_| MatchingEnv::new(2, 3, 3)).collect();
        let mut runner = VecRunner::new(envs, 1).unwrap();
        runner.reset(0).unwrap();
        runner
    };
    let (mut taken_from, mut untouched) = (runner(), runner());
    let taken = std::mem::take(&mut taken_from.policy_mut(0).outputs);
    assert_eq!(taken.observations.len(), 4 * 3);
    taken_from.step().unwrap();
    untouched.step().unwrap();
    assert_eq!(taken_from.policy(0).outputs, untouched.policy(0).outputs);
    taken_from
        .policy_mut(0)
        .outputs
        .final_observations
        .push(1.0);
    taken_from.reset(1).unwrap();
    untouched.reset(1).unwrap();
    assert_eq!(taken_from.policy(0).outputs, untouched.policy(0).outputs);
}
