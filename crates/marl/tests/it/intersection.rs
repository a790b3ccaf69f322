//! The intersection environment: observations against a hand-built scene, every reward event,
//! determinism across thread counts, and a scripted ego that follows its route.

use av_marl::{
    Actions, IntersectionEnv, IntersectionEnvConfig, IntersectionMode, ParallelEnv,
    SpeedObservation, StepBuffers, ThrottleMode, VecRunner, pure_pursuit_steer,
};
use av_vehicle_dynamics::Pose2;
use nalgebra::Point2;
use std::f64::consts::{FRAC_PI_2, PI};

/// Steps `env` with discrete `actions` into `b`.
fn step(env: &mut IntersectionEnv, b: &mut StepBuffers, actions: &[usize]) {
    env.step(Actions::discrete(actions), b.output()).unwrap();
}

/// The metric `name` of the episode agent `agent` just ended.
fn metric(b: &StepBuffers, agent: usize, name: &str) -> f64 {
    b.infos[agent]
        .episode
        .as_ref()
        .unwrap()
        .metric(name)
        .unwrap()
}

/// Steering index (0, 1, 2 for −1, 0, +1) that pure pursuit along the car's route asks for.
fn follow_route(env: &IntersectionEnv, i: usize) -> usize {
    let pose = env.cars().nth(i).unwrap().pose();
    let route = env.route(i);
    let here = Point2::new(pose.x, pose.y);
    let nearest = route
        .poses
        .iter()
        .enumerate()
        .min_by(|a, b| {
            (a.1.position() - here)
                .norm()
                .total_cmp(&(b.1.position() - here).norm())
        })
        .map_or(0, |(k, _)| k);
    let target = route.poses[nearest..]
        .iter()
        .find(|p| (p.position() - here).norm() > 0.25)
        .or(route.poses.last())
        .unwrap()
        .position();
    let steer = pure_pursuit_steer(&pose, target, 0.1415) / 30f64.to_radians();
    if steer > 0.15 {
        2
    } else if steer < -0.15 {
        0
    } else {
        1
    }
}

fn multi_agent() -> IntersectionEnv {
    let mut env = IntersectionEnv::new(IntersectionEnvConfig::default()).unwrap();
    let mut obs = vec![0.0; 4 * 14];
    env.reset(3, &mut obs).unwrap();
    env
}

/// The paper's observation, element by element, for a scene placed by hand: the ego heading north,
/// one peer west-bound ahead and to the right, the others elsewhere.
#[test]
fn observation_matches_a_hand_built_scene() {
    let mut env = multi_agent();
    assert_eq!(env.spec().obs_dim(), 14, "2 + 4(N − 1) for N = 4");
    let scene = [
        Pose2::new(0.2, -1.0, FRAC_PI_2),
        Pose2::new(1.0, -0.2, PI),
        Pose2::new(-0.6, 1.5, -FRAC_PI_2),
        Pose2::new(-1.8, -0.2, 0.0),
    ];
    for (i, pose) in scene.iter().enumerate() {
        env.place_car(i, *pose);
    }
    let mut row = vec![0.0f32; 14];
    env.observe(0, &mut row);
    // In the ego's frame (x north, y west): world (dx, dy) becomes (dy, −dx).
    let ego = scene[0];
    let to_ego = |x: f64, y: f64| (y - ego.y, -(x - ego.x));
    let goal = env.route(0).goal.center;
    let mut expected = vec![];
    let (gx, gy) = to_ego(goal.x, goal.y);
    expected.extend([gx, gy]);
    for peer in &scene[1..] {
        let (px, py) = to_ego(peer.x, peer.y);
        expected.extend([px, py]);
    }
    // Yaw relative to the ego, wrapped to (−π, π]: π − π/2, −π/2 − π/2 = −π, 0 − π/2.
    expected.extend([FRAC_PI_2, PI, -FRAC_PI_2]);
    // Speeds of cars at rest.
    expected.extend([0.0, 0.0, 0.0]);
    for (k, (got, want)) in row.iter().zip(&expected).enumerate() {
        assert!(
            (f64::from(*got) - want).abs() < 1e-5,
            "element {k}: got {got}, expected {want} (row {row:?})"
        );
    }
}

/// Headings either side of east: the IMU reports yaw in [0, 2π), so the peer at −0.1 rad reads
/// 2π − 0.1, and only the wrap makes its relative yaw −0.2 rather than 2π − 0.2 (the original's
/// observation defect, PARAMETERS.md).
#[test]
fn relative_yaw_is_wrapped_across_the_imus_zero() {
    let mut env = multi_agent();
    env.place_car(0, Pose2::new(0.2, -1.0, 0.1));
    env.place_car(1, Pose2::new(1.0, -0.2, -0.1));
    env.place_car(2, Pose2::new(-0.6, 1.5, 0.1 - 1.0));
    let mut row = vec![0.0f32; 14];
    env.observe(0, &mut row);
    let yaws = &row[8..11];
    assert!((f64::from(yaws[0]) + 0.2).abs() < 1e-5, "{yaws:?}");
    assert!((f64::from(yaws[1]) + 1.0).abs() < 1e-5, "{yaws:?}");
}

#[test]
fn reaching_the_goal_pays_one_and_ends_the_episode() {
    let mut env = multi_agent();
    let goal = env.route(1).goal;
    env.place_car(1, Pose2::new(goal.center.x, goal.center.y, goal.yaw));
    let mut b = StepBuffers::new(env.spec());
    step(&mut env, &mut b, &[1, 1, 1, 1]);
    assert_eq!(b.rewards[1], 1.0);
    assert!(b.terminated[1] && !b.truncated[1]);
    assert_eq!(metric(&b, 1, "success"), 1.0);
    // Independent reset: car 1 is back at its spawn, the others go on.
    let spawn = env.route(1).spawn;
    let now = env.cars().nth(1).unwrap().pose();
    assert!((now.x - spawn.x).abs() < 1e-6 && (now.y - spawn.y).abs() < 1e-6);
    assert!(!b.terminated[0] && b.infos[0].episode.is_none());
}

#[test]
fn a_collision_costs_both_cars_their_distance_to_goal() {
    let mut env = multi_agent();
    // Cars 0 and 3 on top of each other in the middle of the conflict zone.
    env.place_car(0, Pose2::new(0.0, 0.0, FRAC_PI_2));
    env.place_car(3, Pose2::new(0.05, 0.05, 0.0));
    let mut b = StepBuffers::new(env.spec());
    step(&mut env, &mut b, &[1, 1, 1, 1]);
    for car in [0, 3] {
        assert!(b.terminated[car]);
        assert_eq!(metric(&b, car, "collision"), 1.0);
        let final_goal = [
            b.final_observations[car * 14],
            b.final_observations[car * 14 + 1],
        ];
        let distance = f64::from(final_goal[0]).hypot(f64::from(final_goal[1]));
        assert!(
            (f64::from(b.rewards[car]) + 0.425 * distance).abs() < 0.01,
            "car {car}: reward {} vs −0.425·{distance}",
            b.rewards[car]
        );
    }
    assert!(!b.terminated[1] && !b.terminated[2]);
}

#[test]
fn lane_violation_and_road_edge_end_the_episode_with_the_penalty() {
    let mut env = multi_agent();
    let spawn = env.route(0).spawn;
    // Car 0 (south arm, inner lane) straddling the centre line; car 1 against the curb of its arm.
    env.place_car(0, Pose2::new(0.0, spawn.y + 0.5, FRAC_PI_2));
    let spawn1 = env.route(1).spawn;
    let edge = env.intersection().config().lane_width * 2.0;
    env.place_car(1, Pose2::new(spawn1.x - 0.5, -edge + 0.05, PI));
    let mut b = StepBuffers::new(env.spec());
    step(&mut env, &mut b, &[1, 1, 1, 1]);
    assert_eq!(metric(&b, 0, "lane_violation"), 1.0);
    assert!(b.rewards[0] < 0.0);
    assert_eq!(metric(&b, 1, "road_edge"), 1.0);
    assert!(b.rewards[1] < 0.0);
}

#[test]
fn the_time_limit_truncates_without_reward_and_shaping_adds() {
    let config = IntersectionEnvConfig {
        time_limit: 0.08,
        dense_shaping: true,
        ..IntersectionEnvConfig::default()
    };
    let mut env = IntersectionEnv::new(config).unwrap();
    let mut b = StepBuffers::new(env.spec());
    env.reset(0, &mut b.observations).unwrap();
    step(&mut env, &mut b, &[1, 1, 1, 1]);
    assert!(
        b.rewards.iter().all(|&r| r > 0.0),
        "shaping pays while driving: {:?}",
        b.rewards
    );
    step(&mut env, &mut b, &[1, 1, 1, 1]);
    for car in 0..4 {
        assert!(b.truncated[car] && !b.terminated[car], "car {car}");
        assert_eq!(metric(&b, car, "timeout"), 1.0);
        let d = f64::from(b.final_observations[car * 14])
            .hypot(f64::from(b.final_observations[car * 14 + 1]));
        let shaping = 0.01 / (0.001 + d);
        assert!((f64::from(b.rewards[car]) - shaping).abs() < 0.05 * shaping);
    }
}

#[test]
fn bad_actions_are_refused() {
    let mut env = multi_agent();
    let mut b = StepBuffers::new(env.spec());
    let result = env.step(Actions::discrete(&[1, 1, 3, 1]), b.output());
    assert!(result.is_err());
    let two_branch = IntersectionEnv::new(IntersectionEnvConfig {
        throttle: ThrottleMode::two_branch(),
        ..IntersectionEnvConfig::default()
    })
    .unwrap();
    assert_eq!(two_branch.spec().discrete_width(), 2);
}

/// Same seed, same trajectories, bit for bit, with one and two threads.
#[test]
fn same_seed_same_trajectories_for_one_and_two_threads() {
    let run = |threads: usize| {
        let envs = (0..3)
            .map(|_| IntersectionEnv::new(IntersectionEnvConfig::default()).unwrap())
            .collect();
        let mut runner = VecRunner::new(envs, threads).unwrap();
        runner.reset(11).unwrap();
        let mut trace = Vec::new();
        for step in 0..150 {
            let batch = runner.policy_mut(0);
            for (k, a) in batch.discrete_actions.iter_mut().enumerate() {
                *a = (k * 7 + step * 3) % 3;
            }
            runner.step().unwrap();
            let b = runner.policy(0);
            trace.push((
                b.outputs.observations.clone(),
                b.outputs.rewards.clone(),
                b.outputs.terminated.clone(),
            ));
        }
        trace
    };
    assert_eq!(run(1), run(2));
}

/// In single-agent mode an ego that follows its route with pure pursuit always arrives: the
/// heuristic peers yield to it, so the task is solvable, and all cars reset together.
#[test]
fn single_agent_scripted_ego_arrives() {
    let config = IntersectionEnvConfig {
        mode: IntersectionMode::SingleAgent,
        ..IntersectionEnvConfig::default()
    };
    let mut env = IntersectionEnv::new(config).unwrap();
    assert_eq!(env.spec().n_agents(), 1);
    let mut b = StepBuffers::new(env.spec());
    env.reset(5, &mut b.observations).unwrap();
    let (mut episodes, mut successes) = (0, 0);
    while episodes < 20 {
        let action = follow_route(&env, 0);
        step(&mut env, &mut b, &[action]);
        if let Some(stats) = &b.infos[0].episode {
            episodes += 1;
            successes += usize::from(stats.metric("success") == Some(1.0));
            for i in 0..4 {
                let spawn = env.route(i).spawn;
                let now = env.cars().nth(i).unwrap().pose();
                assert!((now.x - spawn.x).abs() < 1e-6, "car {i} reset with the ego");
            }
        }
    }
    println!("scripted ego: {successes}/{episodes} arrived");
    assert!(successes >= 19, "{successes}/{episodes}");
}

/// `spawn_jitter` moves each spawn forward along its lane, by a seeded amount within the bound;
/// an out-of-range jitter is a typed error.
#[test]
fn spawn_jitter_moves_spawns_along_their_lane() {
    let config = IntersectionEnvConfig {
        spawn_jitter: 0.5,
        ..IntersectionEnvConfig::default()
    };
    let mut env = IntersectionEnv::new(config.clone()).unwrap();
    let mut b = StepBuffers::new(env.spec());
    env.reset(9, &mut b.observations).unwrap();
    for i in 0..4 {
        let spawn = env.route(i).spawn;
        let now = env.cars().nth(i).unwrap().pose();
        let (dx, dy) = (now.x - spawn.x, now.y - spawn.y);
        let along = dx * spawn.yaw.cos() + dy * spawn.yaw.sin();
        let across = -dx * spawn.yaw.sin() + dy * spawn.yaw.cos();
        assert!(
            (0.0..0.5).contains(&along) && across.abs() < 1e-9,
            "car {i}: {along}, {across}"
        );
    }
    let bad = IntersectionEnvConfig {
        spawn_jitter: 5.0,
        ..config
    };
    assert!(IntersectionEnv::new(bad).is_err());
}

/// The own-state features: a car at its spawn reads its speed 0, lateral offset 0 and heading
/// error 0; one placed 0.1 m left of its lane centre, turned 0.2 rad left, reads (0.1, 0.2).
#[test]
fn ego_features_give_speed_and_offset_from_the_route() {
    let config = IntersectionEnvConfig {
        observe_ego: true,
        ..IntersectionEnvConfig::default()
    };
    let mut env = IntersectionEnv::new(config).unwrap();
    let d = env.spec().obs_dim();
    assert_eq!(d, 17);
    let mut b = StepBuffers::new(env.spec());
    env.reset(3, &mut b.observations).unwrap();
    for i in 0..4 {
        let own = &b.observations[i * d + 14..(i + 1) * d];
        assert!(own.iter().all(|v| v.abs() < 0.02), "car {i}: {own:?}");
    }
    let spawn = env.route(0).spawn;
    let left = (-spawn.yaw.sin(), spawn.yaw.cos());
    env.place_car(
        0,
        Pose2::new(
            spawn.x + 0.1 * left.0,
            spawn.y + 0.1 * left.1,
            spawn.yaw + 0.2,
        ),
    );
    let mut row = vec![0.0; d];
    env.observe(0, &mut row);
    assert!((row[15] - 0.1).abs() < 0.02, "lateral offset {}", row[15]);
    assert!((row[16] - 0.2).abs() < 0.02, "heading error {}", row[16]);
    // Driving on: the speed feature follows the car.
    for _ in 0..20 {
        step(&mut env, &mut b, &[1, 1, 1, 1]);
    }
    let speed = env.cars().nth(1).unwrap().readings().speed as f32;
    assert!(speed > 0.3 && (b.observations[d + 14] - speed).abs() < 1e-6);
}

/// A throttle choice is a `MultiDiscrete([levels, 3])` action, throttle first: level 0 of
/// {0, 0.8} holds the car, level 1 drives it; levels outside [0, 1] or none are typed errors.
#[test]
fn throttle_choice_maps_levels_and_rejects_bad_ones() {
    let config = IntersectionEnvConfig {
        throttle: ThrottleMode::Choice(vec![0.0, 0.8]),
        ..IntersectionEnvConfig::default()
    };
    let mut env = IntersectionEnv::new(config.clone()).unwrap();
    let mut b = StepBuffers::new(env.spec());
    env.reset(1, &mut b.observations).unwrap();
    // Cars 0 and 1 wait (level 0), cars 2 and 3 go (level 1), all steering straight.
    let actions = [0, 1, 0, 1, 1, 1, 1, 1];
    for _ in 0..25 {
        step(&mut env, &mut b, &actions);
    }
    let travelled = |env: &IntersectionEnv, i: usize| {
        let spawn = env.route(i).spawn;
        let now = env.cars().nth(i).unwrap().pose();
        (now.x - spawn.x).hypot(now.y - spawn.y)
    };
    assert!(travelled(&env, 0) < 1e-3 && travelled(&env, 1) < 1e-3);
    assert!(travelled(&env, 2) > 0.3 && travelled(&env, 3) > 0.3);
    for levels in [vec![], vec![0.5, 1.5], vec![f64::NAN]] {
        let bad = IntersectionEnvConfig {
            throttle: ThrottleMode::Choice(levels),
            ..config.clone()
        };
        assert!(IntersectionEnv::new(bad).is_err());
    }
}

/// The observed speeds follow `speed_observation`: the encoders' estimates, or the cars' true
/// forward speeds, for the ego (with `observe_ego`) and for every peer; during a launch the two
/// differ (the driven wheels spin ahead of the car).
#[test]
fn speed_observation_reads_encoders_or_true_speeds() {
    for observation in [SpeedObservation::Encoder, SpeedObservation::True] {
        let config = IntersectionEnvConfig {
            speed_observation: observation,
            ..IntersectionEnvConfig::multi_agent()
        };
        let mut env = IntersectionEnv::new(config).unwrap();
        let d = env.spec().obs_dim();
        let mut b = StepBuffers::new(env.spec());
        env.reset(3, &mut b.observations).unwrap();
        // Full throttle, straight, for three decisions: the launch.
        for _ in 0..3 {
            step(&mut env, &mut b, &[1, 1, 1, 1, 1, 1, 1, 1]);
        }
        let speeds: Vec<(f64, f64)> = env
            .cars()
            .map(|c| (c.readings().speed, c.state().forward_speed()))
            .collect();
        let read = |(encoder, truth): (f64, f64)| match observation {
            SpeedObservation::Encoder => encoder,
            SpeedObservation::True => truth,
        };
        for (i, &speed) in speeds.iter().enumerate() {
            assert_eq!(env.cars().nth(i).unwrap().speed(observation), read(speed));
        }
        // Car 0's own speed and its first peer's (car 1) in its observation row.
        assert_eq!(
            b.observations[14],
            read(speeds[0]) as f32,
            "{observation:?}"
        );
        assert_eq!(
            b.observations[2 + 3 * 3],
            read(speeds[1]) as f32,
            "{observation:?}"
        );
        // The launch: the encoders read well ahead of the car.
        assert!(speeds[0].0 > speeds[0].1 + 0.2, "{speeds:?}");
        assert_eq!(d, 17);
    }
}

#[test]
fn invalid_cars_and_geometry_are_typed_errors() {
    let mut heavy = IntersectionEnvConfig::default();
    heavy.car.vehicle.sprung_masses[2].mass = f64::NAN;
    let e = IntersectionEnv::new(heavy).err();
    assert!(
        matches!(
            e,
            Some(av_marl::IntersectionEnvError::Car(
                av_marl::CarError::Vehicle(_)
            ))
        ),
        "{e:?}"
    );
    let mut narrow = IntersectionEnvConfig::default();
    narrow.intersection.lane_width = -1.0;
    let e = IntersectionEnv::new(narrow).err();
    assert!(
        matches!(
            e,
            Some(av_marl::IntersectionEnvError::Intersection(
                av_scenario::IntersectionError::BadParameter {
                    name: "lane_width",
                    ..
                }
            ))
        ),
        "{e:?}"
    );
}
