//! The racing environment: observations against a hand-built scene, rewards per event, determinism
//! across thread counts, and pure-pursuit laps of Porto and the shared tracks.

use std::path::Path;
use std::sync::Arc;

use av_marl::{
    Actions, EpisodeStats, ParallelEnv, PurePursuit, PurePursuitConfig, RacingConfig, RacingEnv,
    RacingRewards, StepBuffers, THROTTLE_LEVELS, VecRunner,
};
use av_scenario::{
    CenterlinePoint, LapCounter, OccupancyGrid, Pose2, Track, TrackOptions, gate_name,
};
use nalgebra::{Isometry3, Point2, Vector2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

// ---------------------------------------------------------------------------------------------
// A hand-built track: a 30 m × 12 m rectangle with an island 26 m × 8 m, so the lower straight is a
// 2 m corridor between y = 0 and y = 2, walls on cell edges (exact).

const OUTER: (f64, f64, f64, f64) = (0.0, 30.0, 0.0, 12.0);
const ISLAND: (f64, f64, f64, f64) = (2.0, 28.0, 2.0, 10.0);

fn rectangle_track() -> Arc<Track> {
    let res = 0.05;
    let origin = [-1.0, -1.0, 0.0];
    let (w, h) = (640usize, 280usize);
    let inside = |x: f64, y: f64, r: (f64, f64, f64, f64)| x > r.0 && x < r.1 && y > r.2 && y < r.3;
    let mut data = Vec::with_capacity(w * h);
    for row in 0..h {
        for col in 0..w {
            let x = origin[0] + (col as f64 + 0.5) * res;
            let y = origin[1] + (row as f64 + 0.5) * res;
            let free = inside(x, y, OUTER) && !inside(x, y, ISLAND);
            data.push(if free { 0 } else { 100 });
        }
    }
    let grid = OccupancyGrid::from_values(w, h, res, origin, data).unwrap();
    // The centerline: the rectangle through the corridors' middles, counter-clockwise from (15, 1).
    let corners = [
        (29.0, 1.0),
        (29.0, 11.0),
        (1.0, 11.0),
        (1.0, 1.0),
        (15.0, 1.0),
    ];
    let mut points = Vec::new();
    let mut at: Point2<f64> = Point2::new(15.0, 1.0);
    for (x, y) in corners {
        let to: Point2<f64> = Point2::new(x, y);
        let steps = ((to - at).norm() / 0.1).round() as usize;
        for k in 0..steps {
            points.push(at + (to - at) * (k as f64 / steps as f64));
        }
        at = to;
    }
    let centerline: Vec<CenterlinePoint> = points
        .into_iter()
        .map(|position| CenterlinePoint {
            position,
            width_right: 1.0,
            width_left: 1.0,
        })
        .collect();
    Arc::new(
        Track::from_map_and_centerline("rectangle", grid, &centerline, &TrackOptions::default())
            .unwrap(),
    )
}

/// The wall segments of the rectangle track.
fn wall_segments() -> Vec<(Point2<f64>, Point2<f64>)> {
    let mut out = Vec::new();
    for (x0, x1, y0, y1) in [OUTER, ISLAND] {
        let c = [
            Point2::new(x0, y0),
            Point2::new(x1, y0),
            Point2::new(x1, y1),
            Point2::new(x0, y1),
        ];
        for k in 0..4 {
            out.push((c[k], c[(k + 1) % 4]));
        }
    }
    out
}

fn ray_segment(o: Point2<f64>, d: Vector2<f64>, a: Point2<f64>, b: Point2<f64>) -> Option<f64> {
    let cross = |u: Vector2<f64>, v: Vector2<f64>| u.x * v.y - u.y * v.x;
    let s = b - a;
    let denom = cross(d, s);
    if denom.abs() < 1e-15 {
        return None;
    }
    let t = cross(a - o, s) / denom;
    let u = cross(a - o, d) / denom;
    (t >= 0.0 && (0.0..=1.0).contains(&u)).then_some(t)
}

/// The four sides of a car's 0.50 × 0.27 m footprint at `pose` (rear overhang 0.08 m).
fn car_segments(pose: Pose2) -> Vec<(Point2<f64>, Point2<f64>)> {
    let c = [
        (-0.08, -0.135),
        (0.42, -0.135),
        (0.42, 0.135),
        (-0.08, 0.135),
    ]
    .map(|(x, y)| pose.transform_point(Point2::new(x, y)));
    (0..4).map(|k| (c[k], c[(k + 1) % 4])).collect()
}

fn env_on(track: &Arc<Track>, cars: usize) -> RacingEnv {
    let config = RacingConfig {
        cars,
        ..RacingConfig::default()
    };
    RacingEnv::with_track(config, track.clone()).unwrap()
}

#[test]
fn observation_matches_a_hand_built_scene() {
    let track = rectangle_track();
    let mut env = env_on(&track, 2);
    let mut obs = vec![0.0; 56];
    env.reset(3, &mut obs).unwrap();
    // Ego on the lower straight facing +x, 0.7 m above the lower wall; the opponent 4 m ahead in
    // the same lane, so the beam straight ahead hits its rear bumper.
    let ego = Pose2::new(10.0, 0.7, 0.0);
    let opponent = Pose2::new(14.0, 0.7, 0.0);
    env.place_car(1, opponent, 0.0, LapCounter::new());
    env.place_car(0, ego, 2.5, LapCounter::new());
    let mut row = vec![0.0f32; 28];
    env.write_observation(0, &mut row);

    assert_eq!(
        row[0], 2.5,
        "speed is the encoder estimate the car was reset to"
    );
    let lidar = ego.transform_point(Point2::new(0.2733, 0.0));
    let mut segments = wall_segments();
    segments.extend(car_segments(opponent));
    let mut hits_opponent = 0;
    for k in 0..27 {
        let angle = (-135f64).to_radians() + k as f64 * 270f64.to_radians() / 26.0;
        let direction = Vector2::new(angle.cos(), angle.sin());
        let expected = segments
            .iter()
            .filter_map(|&(a, b)| ray_segment(lidar, direction, a, b))
            .fold(10.0f64, f64::min);
        let opponent_hit = car_segments(opponent)
            .iter()
            .filter_map(|&(a, b)| ray_segment(lidar, direction, a, b))
            .any(|t| (t - expected).abs() < 1e-9);
        hits_opponent += usize::from(opponent_hit && expected < 10.0);
        let got = f64::from(row[1 + k]);
        assert!(
            (got - expected).abs() < 1e-5,
            "beam {k} ({:.2}°): {got} vs {expected}",
            angle.to_degrees()
        );
    }
    // Hand checks of a few beams: straight ahead to the opponent's rear bumper at x = 13.92,
    // the last beam (135°) to the island at 1.3 / sin 45°, the first (−135°) to the lower wall.
    assert!((f64::from(row[14]) - (13.92 - 10.2733)).abs() < 1e-5);
    assert!((f64::from(row[27]) - 1.3 / 45f64.to_radians().sin()).abs() < 1e-5);
    assert!((f64::from(row[1]) - 0.7 / 45f64.to_radians().sin()).abs() < 1e-5);
    assert_eq!(hits_opponent, 1, "only the centre beam sees the opponent");
    // The opponent sees the ego car behind it (its rear beams hit the ego's nose region or walls),
    // and its ranges never include itself.
    env.write_observation(1, &mut row);
    assert!(row[1..].iter().all(|&r| r > 0.05 && r <= 10.0));

    // Placed the other way round, the ego (placed first) still sees the opponent where it was
    // put: placing a car scans every car again.
    env.reset(3, &mut obs).unwrap();
    env.place_car(0, ego, 2.5, LapCounter::new());
    env.place_car(1, opponent, 0.0, LapCounter::new());
    env.write_observation(0, &mut row);
    assert!(
        (f64::from(row[14]) - (13.92 - 10.2733)).abs() < 1e-5,
        "{}",
        row[14]
    );
}

/// Drives car 0 (alone) with pure pursuit on `line` until `laps` laps are done or `max_s` of
/// simulated time passes; returns the lap times and the number of collisions.
fn pursuit_laps(
    track: &Arc<Track>,
    line: &av_scenario::ClosedPath,
    config: PurePursuitConfig,
    laps: usize,
    max_s: f64,
) -> (Vec<f64>, usize) {
    let mut env = RacingEnv::with_track(
        RacingConfig {
            cars: 1,
            time_limit_s: max_s + 1.0,
            ..RacingConfig::default()
        },
        track.clone(),
    )
    .unwrap();
    let mut driver = PurePursuit::new(line, config).unwrap();
    let mut b = StepBuffers::new(env.spec());
    env.reset(0, &mut b.observations).unwrap();
    let mut collisions = 0;
    while env.time() < max_s && env.cars()[0].lap_times().len() < laps {
        let car = env.cars()[0].car();
        let p = car.pose();
        let command = driver.control(&Pose2::new(p.x, p.y, p.yaw), car.readings().speed);
        env.step_controls(&[[command.throttle, command.steer]], b.output())
            .unwrap();
        if b.terminated[0] {
            collisions += 1;
            driver.reset();
        }
    }
    (env.cars()[0].lap_times().to_vec(), collisions)
}

fn rounded(laps: &[f64]) -> Vec<f64> {
    laps.iter().map(|l| (l * 100.0).round() / 100.0).collect()
}

#[test]
fn pure_pursuit_laps_porto_without_collision() {
    let track = Arc::new(Track::porto().unwrap());
    let (laps, collisions) = pursuit_laps(
        &track,
        track.centerline(),
        PurePursuitConfig::default(),
        3,
        60.0,
    );
    println!(
        "Porto ({:.1} m): pure pursuit on the centerline, laps {:?} s",
        track.lap_length(),
        rounded(&laps)
    );
    assert_eq!(collisions, 0);
    assert_eq!(laps.len(), 3);
    // A flying lap of Porto's 31 m at the friction-limited profile (μ = 0.3) takes about 10 s.
    assert!(laps[1] > 5.0 && laps[1] < 15.0, "{laps:?}");
}

/// The f1tenth_racetracks tracks in ../shared/tracks (skipped if the folder is missing).
fn shared_tracks() -> Vec<(String, std::path::PathBuf)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/tracks");
    let Ok(entries) = std::fs::read_dir(&dir) else {
        println!("skipped: {} not found", dir.display());
        return Vec::new();
    };
    let mut out: Vec<(String, std::path::PathBuf)> = entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            e.path()
                .join(format!("{name}_centerline.csv"))
                .exists()
                .then(|| (name, e.path()))
        })
        .collect();
    out.sort();
    out
}

#[test]
fn pure_pursuit_laps_the_shared_tracks_without_collision() {
    let tracks = shared_tracks();
    if tracks.is_empty() {
        println!("skipped: no f1tenth_racetracks tracks in ../shared/tracks");
    }
    for (name, dir) in tracks {
        let track = Arc::new(Track::load_f1tenth(&dir, &name).unwrap());
        // The centerline: the published racelines apex within a few centimetres of the wall's
        // clearance for a 0.27 m wide car, and pure pursuit cuts corners.
        let length = track.lap_length();
        // One lap (the first crossing of A starts it), at no less than 1 m/s on average.
        let (laps, collisions) = pursuit_laps(
            &track,
            track.centerline(),
            PurePursuitConfig::default(),
            1,
            length + 10.0,
        );
        println!(
            "{name} ({length:.0} m): pure pursuit on the centerline, lap {:?} s",
            rounded(&laps)
        );
        assert_eq!(collisions, 0, "{name}");
        assert_eq!(laps.len(), 1, "{name}");
    }
}

/// An environment on the rectangle track with car 1 parked out of the way on the upper straight.
fn scene(config: RacingConfig) -> (RacingEnv, StepBuffers) {
    let mut env = RacingEnv::with_track(config, rectangle_track()).unwrap();
    let mut b = StepBuffers::new(env.spec());
    env.reset(11, &mut b.observations).unwrap();
    env.place_car(
        1,
        Pose2::new(15.0, 11.0, std::f64::consts::PI),
        0.0,
        LapCounter::new(),
    );
    (env, b)
}

/// Car 0's highest true forward speed over `decisions` decisions at full throttle, straight ahead
/// (car 1 still).
fn top_speed_at_full_throttle(env: &mut RacingEnv, b: &mut StepBuffers, decisions: usize) -> f64 {
    let mut top: f64 = 0.0;
    for _ in 0..decisions {
        env.step_controls(&[[1.0, 0.0], [0.0, 0.0]], b.output())
            .unwrap();
        assert!(!b.terminated[0], "car 0 crashed");
        top = top.max(env.cars()[0].car().vehicle().forward_speed());
    }
    top
}

#[test]
fn the_top_speed_governor_holds_each_car_to_the_limit_it_drew() {
    let (mut env, mut b) = scene(RacingConfig::default());
    assert_eq!(env.cars()[0].top_speed(), None);
    let free = top_speed_at_full_throttle(&mut env, &mut b, 60);
    assert!(free > 3.5, "ungoverned: {free} m/s");

    let range = [2.5, 3.0];
    let mut limits = Vec::new();
    for seed in 0..4 {
        let mut env = RacingEnv::with_track(
            RacingConfig {
                top_speed_range: Some(range),
                ..RacingConfig::default()
            },
            rectangle_track(),
        )
        .unwrap();
        env.reset(seed, &mut b.observations).unwrap();
        let limit = env.cars()[0].top_speed().unwrap();
        assert!((range[0]..=range[1]).contains(&limit), "{limit}");
        limits.push(limit);
        let top = top_speed_at_full_throttle(&mut env, &mut b, 60);
        // The back-EMF holds the wheels to the limit: the car reaches it and does not pass it.
        assert!(
            top <= limit + 0.15 && top > limit - 0.1,
            "limit {limit}, top {top}"
        );
    }
    assert!(
        limits.iter().any(|&l| (l - limits[0]).abs() > 0.05),
        "the limit is drawn, not fixed: {limits:?}"
    );
    // A governor the drive cannot enforce is refused when the environment is built.
    let governed = RacingConfig {
        top_speed_range: Some(range),
        ..RacingConfig::default()
    };
    let mut cut_off = av_marl::CarConfig::f1tenth();
    cut_off.drive.speed_limit = av_actuators::SpeedLimit::CutOff;
    let mut slow_motor = av_marl::CarConfig::f1tenth();
    slow_motor.drive.top_speed = 2.9;
    for car in [cut_off, slow_motor] {
        let track = rectangle_track();
        let walls = Arc::new(av_marl::wall_grid(&track).unwrap());
        assert!(matches!(
            RacingEnv::with_parts(governed.clone(), track, walls, car),
            Err(av_marl::RacingError::Config {
                field: "top_speed_range",
                ..
            })
        ));
    }
    for bad in [[0.0, 2.0], [3.0, 2.0], [1.0, f64::INFINITY]] {
        let config = RacingConfig {
            top_speed_range: Some(bad),
            ..RacingConfig::default()
        };
        assert!(
            matches!(
                config.validate(),
                Err(av_marl::RacingError::Config {
                    field: "top_speed_range",
                    ..
                })
            ),
            "{bad:?}"
        );
    }
}

/// Holds car 0 at about `speed` (the back-EMF throttle for it) and car 1 still.
fn hold(env: &mut RacingEnv, b: &mut StepBuffers, speed: f64) {
    env.step_controls(&[[speed / 22.88, 0.0], [0.0, 0.0]], b.output())
        .unwrap();
}

fn speed_term(env: &RacingEnv, car: usize) -> f32 {
    (0.01 * env.cars()[car].car().state().forward_speed()) as f32
}

fn counter_at(env: &RacingEnv, s: f64) -> LapCounter {
    LapCounter::at_progress(env.track().checkpoints(), s)
}

#[test]
fn rewards_for_each_event() {
    let config = RacingConfig::default();
    // Gates every 76/19 = 4 m from A at (15, 1), x increasing along the lower straight.
    let (mut env, mut b) = scene(config.clone());
    assert_eq!(env.track().checkpoints().len(), 19);
    assert_eq!(gate_name(18), "S");
    let gate_b = &env.track().checkpoints().gates()[1];
    assert!((gate_b.center - Point2::new(19.0, 1.0)).norm() < 1e-6);

    // No event: the speed term alone, 0.01·v of the true forward speed.
    env.place_car(0, Pose2::new(10.0, 1.0, 0.0), 2.0, LapCounter::new());
    hold(&mut env, &mut b, 2.0);
    let v = env.cars()[0].car().state().forward_speed();
    assert!((v - 2.0).abs() < 0.1, "{v}");
    assert_eq!(b.rewards[0], speed_term(&env, 0));
    assert!(b.rewards[1].abs() < 1e-9, "a parked car earns nothing");
    assert!(!b.terminated[0] && !b.truncated[0]);

    // A checkpoint: +0.01 on top of the speed term.
    let c = counter_at(&env, 3.98);
    assert_eq!(c.gates_passed(), 1);
    env.place_car(0, Pose2::new(18.98, 1.0, 0.0), 2.0, c);
    hold(&mut env, &mut b, 2.0);
    assert_eq!(env.cars()[0].lap_counter().gates_passed(), 2);
    assert!((b.rewards[0] - (0.01 + speed_term(&env, 0))).abs() < 1e-6);

    // Gate A after all the others: gate + lap + first (so best) lap + speed, all added.
    env.place_car(0, Pose2::new(14.99, 1.0, 0.0), 2.0, counter_at(&env, 75.99));
    hold(&mut env, &mut b, 2.0);
    assert_eq!(env.cars()[0].lap_times().len(), 1);
    let first = env.cars()[0].lap_times()[0];
    assert!(
        (first - 0.01).abs() < 1e-9,
        "timed to the physics step: {first}"
    );
    assert!((b.rewards[0] - (0.01 + 0.1 + 0.7 + speed_term(&env, 0))).abs() < 1e-6);

    // A slower lap: no best-lap bonus.
    env.place_car(0, Pose2::new(14.97, 1.0, 0.0), 2.0, counter_at(&env, 75.97));
    hold(&mut env, &mut b, 2.0);
    assert_eq!(env.cars()[0].lap_times().len(), 2);
    assert!(env.cars()[0].lap_times()[1] > first);
    assert!((b.rewards[0] - (0.01 + 0.1 + speed_term(&env, 0))).abs() < 1e-6);
    assert_eq!(env.cars()[0].best_lap_s(), Some(first));

    // A wall: −1 and nothing else, the episode terminates and the car restarts in its slot.
    env.place_car(
        0,
        Pose2::new(10.0, 0.45, -std::f64::consts::FRAC_PI_2),
        2.0,
        LapCounter::new(),
    );
    hold(&mut env, &mut b, 2.0);
    assert_eq!(b.rewards[0], -1.0);
    assert!(b.terminated[0] && !b.truncated[0]);
    let stats = b.infos[0].episode.as_ref().expect("episode stats");
    assert_eq!(stats.metric("collision"), Some(1.0));
    assert_eq!(stats.metric("collision_wall"), Some(1.0));
    assert_eq!(stats.metric("collision_opponent"), Some(0.0));
    assert_eq!(stats.metric("laps"), Some(0.0));
    assert_eq!(stats.length, 1);
    assert!(
        b.final_observations[0] > 1.0,
        "the final observation is the moving car's"
    );
    let slot = env.start_slots()[0];
    let p = env.cars()[0].car().pose();
    assert!((p.x - slot.x).abs() < 1e-9 && (p.y - slot.y).abs() < 1e-9);
    assert_eq!(b.observations[0], 0.0, "the next episode starts at rest");
    assert_eq!(env.cars()[0].lap_counter().gates_passed(), 0);
}

#[test]
fn simultaneous_lap_and_collision_add() {
    let (mut env, mut b) = scene(RacingConfig::default());
    // Car 1 parked just past the line; car 0 crosses A on the first physics step and runs into
    // car 1's rear bumper on the second.
    env.place_car(1, Pose2::new(15.535, 1.0, 0.0), 0.0, counter_at(&env, 0.5));
    env.place_car(0, Pose2::new(14.99, 1.0, 0.0), 3.0, counter_at(&env, 75.99));
    env.step_controls(&[[3.0 / 22.88, 0.0], [0.0, 0.0]], b.output())
        .unwrap();
    assert!(b.terminated[0] && b.terminated[1]);
    assert!(
        (b.rewards[0] - (0.01 + 0.1 + 0.7 - 1.0)).abs() < 1e-6,
        "{}",
        b.rewards[0]
    );
    assert_eq!(b.rewards[1], -1.0);
    for i in 0..2 {
        let stats = b.infos[i].episode.as_ref().unwrap();
        assert_eq!(stats.metric("collision_opponent"), Some(1.0));
        assert_eq!(stats.metric("collision_wall"), Some(0.0));
    }
    let stats = b.infos[0].episode.as_ref().unwrap();
    assert_eq!(stats.metric("laps"), Some(1.0));
    assert!(stats.metric("best_lap_s").is_some());
    // Both restarted, apart from each other.
    let (p0, p1) = (env.cars()[0].car().pose(), env.cars()[1].car().pose());
    assert!(((p0.x - p1.x).powi(2) + (p0.y - p1.y).powi(2)).sqrt() > 0.8);
}

#[test]
fn backing_over_a_gate_and_passing_it_again_pays_nothing() {
    let (mut env, mut b) = scene(RacingConfig::default());
    // Just past gate B, rolling backwards.
    env.place_car(0, Pose2::new(19.05, 1.0, 0.0), -1.0, counter_at(&env, 4.05));
    assert_eq!(env.cars()[0].lap_counter().gates_passed(), 2);
    let mut unpassed = false;
    for k in 0..150 {
        let throttle = if k < 10 { -1.0 / 22.88 } else { 1.5 / 22.88 };
        env.step_controls(&[[throttle, 0.0], [0.0, 0.0]], b.output())
            .unwrap();
        let passed = env.cars()[0].lap_counter().gates_passed();
        unpassed |= passed == 1;
        assert!(
            (b.rewards[0] - speed_term(&env, 0)).abs() < 1e-7,
            "step {k}: {} (gates {passed})",
            b.rewards[0]
        );
    }
    assert!(unpassed, "the car backed over gate B");
    assert_eq!(
        env.cars()[0].lap_counter().gates_passed(),
        2,
        "and passed it again"
    );
    assert!(env.cars()[0].car().pose().x > 19.5);
}

#[test]
fn time_limit_truncates_and_one_lap_episodes_terminate_in_place() {
    let (mut env, mut b) = scene(RacingConfig {
        time_limit_s: 0.1,
        ..RacingConfig::default()
    });
    env.place_car(0, Pose2::new(10.0, 1.0, 0.0), 1.0, LapCounter::new());
    for k in 0..5 {
        hold(&mut env, &mut b, 1.0);
        assert_eq!(b.truncated[0], k == 4, "step {k}");
        assert!(!b.terminated[0]);
    }
    let stats = b.infos[0].episode.as_ref().unwrap();
    assert!(stats.truncated);
    assert_eq!(stats.length, 5);
    assert_eq!(stats.metric("collision"), Some(0.0));
    let slot = env.start_slots()[0];
    assert!((env.cars()[0].car().pose().x - slot.x).abs() < 1e-9);

    let (mut env, mut b) = scene(RacingConfig {
        one_lap_episodes: true,
        ..RacingConfig::default()
    });
    env.place_car(0, Pose2::new(14.99, 1.0, 0.0), 2.0, counter_at(&env, 75.99));
    hold(&mut env, &mut b, 2.0);
    assert!(b.terminated[0] && !b.truncated[0]);
    let stats = b.infos[0].episode.as_ref().unwrap();
    assert_eq!(stats.metric("laps"), Some(1.0));
    assert_eq!(stats.metric("collision"), Some(0.0));
    // Not moved: the next episode is a flying lap from the line.
    let p = env.cars()[0].car().pose();
    assert!(p.x > 15.0 && p.x < 15.1, "{p:?}");
    assert_eq!(b.observations[..28], b.final_observations[..28]);
}

/// Random actions on Porto through a runner of `copies` copies.
fn rollout(threads: usize, copies: usize, steps: usize) -> (Vec<u32>, usize) {
    let track = Arc::new(Track::porto().unwrap());
    let envs: Vec<RacingEnv> = (0..copies)
        .map(|_| RacingEnv::with_track(RacingConfig::default(), track.clone()).unwrap())
        .collect();
    let mut runner = VecRunner::new(envs, threads).unwrap();
    runner.reset(2024).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut trace = Vec::new();
    let mut ended = 0;
    for _ in 0..steps {
        for p in 0..runner.n_policies() {
            let batch = runner.policy_mut(p);
            for a in batch.discrete_actions.chunks_mut(2) {
                // Mostly gentle throttle and straight ahead, so that episodes last a while.
                a[0] = if rng.random::<f64>() < 0.8 {
                    0
                } else {
                    rng.random_range(0..3)
                };
                a[1] = rng.random_range(0..3);
            }
        }
        runner.step().unwrap();
        for p in 0..runner.n_policies() {
            let batch = runner.policy(p);
            trace.extend(batch.outputs.observations.iter().map(|x| x.to_bits()));
            trace.extend(batch.outputs.rewards.iter().map(|x| x.to_bits()));
            trace.extend(batch.outputs.terminated.iter().map(|&x| u32::from(x)));
            trace.extend(batch.outputs.truncated.iter().map(|&x| u32::from(x)));
            ended += batch
                .outputs
                .infos
                .iter()
                .filter(|i| i.episode.is_some())
                .count();
        }
    }
    (trace, ended)
}

#[test]
fn same_seed_same_trajectories_with_one_and_two_threads() {
    let (one, ended) = rollout(1, 3, 300);
    let (two, _) = rollout(2, 3, 300);
    assert!(one == two, "trajectories differ between 1 and 2 threads");
    assert!(ended > 0, "some episodes ended, so restarts are covered");
    // The actions are honoured: obs row width and the action space.
    let env = RacingEnv::new(RacingConfig::default()).unwrap();
    assert_eq!(env.spec().obs_dim(), 28);
    assert_eq!(env.spec().policies, vec![0, 1]);
    let mut b = StepBuffers::new(env.spec());
    let mut env = env;
    env.reset(0, &mut b.observations).unwrap();
    assert!(
        env.step(Actions::discrete(&[3, 0, 0, 0]), b.output())
            .is_err()
    );
    assert!(env.step(Actions::discrete(&[0, 0]), b.output()).is_err());
    assert!(
        env.step_controls(&[[f64::NAN, 0.0], [0.0, 0.0]], b.output())
            .is_err()
    );
}

#[test]
fn discretised_pure_pursuit_laps_porto_through_the_action_space() {
    // Two cars on the grid, each driven by its own discretised pure-pursuit driver through the
    // environment's MultiDiscrete actions (the form demonstrations are recorded in). Car 1 starts
    // 2 m behind and both hold the same line, so this also checks that the follower does not run
    // into the leader at these speeds. (From the default 1 m, the follower's line off the grid's
    // right slot closes the gap to 0.6 m, and identical drivers touch in the first hairpin.)
    let track = Arc::new(Track::porto().unwrap());
    let config = RacingConfig {
        cars: 2,
        grid_spacing: 2.0,
        ..RacingConfig::default()
    };
    let mut env = RacingEnv::with_track(config, track.clone()).unwrap();
    let mut drivers: Vec<PurePursuit> = (0..2)
        .map(|_| PurePursuit::new(track.centerline(), PurePursuitConfig::default()).unwrap())
        .collect();
    let mut b = StepBuffers::new(env.spec());
    env.reset(1, &mut b.observations).unwrap();
    let mut actions = [0usize; 4];
    let mut ended = 0;
    for _ in 0..2000 {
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
        ended += b.terminated.iter().filter(|&&t| t).count();
    }
    let laps: Vec<Vec<f64>> = env.cars().iter().map(|c| rounded(c.lap_times())).collect();
    println!("Porto, discretised pure pursuit, 40 s: laps {laps:?} s");
    assert_eq!(ended, 0, "no collision");
    assert!(laps.iter().all(|l| l.len() >= 2), "{laps:?}");
}

#[test]
fn a_finer_steer_branch_holds_the_steering_at_its_level() {
    // With 5 levels, index 3 asks for half the lock to the left: the rate-limited steering
    // settles there (0.5 of full lock), where the paper's 3 levels only know full lock.
    let mut config = RacingConfig {
        steer_levels: 5,
        ..RacingConfig::default()
    };
    let (mut env, mut b) = scene(config.clone());
    assert_eq!(env.spec().action_space.branches(), &[3, 5]);
    for _ in 0..25 {
        env.step(Actions::discrete(&[0, 3, 0, 2]), b.output())
            .unwrap();
    }
    let feedback = env.cars()[0].car().steering_feedback();
    assert!(
        (feedback - 0.5).abs() < 0.02,
        "steering feedback {feedback}"
    );
    assert!(
        env.step(Actions::discrete(&[0, 5, 0, 2]), b.output())
            .is_err()
    );
    for bad in [1, 2, 4, 103] {
        config.steer_levels = bad;
        let err = RacingEnv::with_track(config.clone(), rectangle_track()).unwrap_err();
        assert!(err.to_string().contains("steer_levels"), "{bad}: {err}");
    }
}

#[test]
fn a_throttle_level_holds_the_car_at_its_no_load_speed() {
    // With a level of 0.15 the back-EMF holds the wheels, and so the car on a straight, at
    // about 0.15 * 22.88 = 3.43 m/s; the paper's levels hold 2.29 or 11.4 m/s.
    let mut config = RacingConfig {
        throttle_levels: vec![0.1, 0.15, 0.5, 1.0],
        ..RacingConfig::default()
    };
    let (mut env, mut b) = scene(config.clone());
    assert_eq!(env.spec().action_space.branches(), &[4, 3]);
    let held = 0.15 * env.drive_top_speed();
    let mut top: f64 = 0.0;
    for _ in 0..100 {
        env.step(Actions::discrete(&[1, 1, 0, 1]), b.output())
            .unwrap();
        assert!(!b.terminated[0], "car 0 crashed");
        top = top.max(env.cars()[0].car().vehicle().forward_speed());
    }
    let speed = env.cars()[0].car().vehicle().forward_speed();
    assert!((speed - held).abs() < 0.15, "{speed} m/s, held {held} m/s");
    assert!(top < held + 0.15, "overshoot to {top} m/s");
    assert!(
        env.step(Actions::discrete(&[4, 1, 0, 1]), b.output())
            .is_err()
    );
    for bad in [
        vec![0.5],
        vec![0.5, 0.1],
        vec![0.1, 0.1, 1.0],
        vec![0.1, 1.5],
        vec![-0.1, 0.5],
        vec![0.1, f64::NAN],
        (0..17).map(|k| f64::from(k) / 16.0).collect(),
    ] {
        config.throttle_levels = bad.clone();
        let err = RacingEnv::with_track(config.clone(), rectangle_track()).unwrap_err();
        assert!(
            err.to_string().contains("throttle_levels"),
            "{bad:?}: {err}"
        );
    }
    // The most levels, from 0 (the holding brake) to 1, and the fewest.
    for good in [
        (0..16).map(|k| f64::from(k) / 15.0).collect(),
        vec![0.0, 1.0],
    ] {
        config.throttle_levels = good;
        let env = RacingEnv::with_track(config.clone(), rectangle_track()).unwrap();
        let levels = env.config().throttle_levels.len();
        assert_eq!(env.spec().action_space.branches(), &[levels, 3]);
    }
}

#[test]
fn bang_bang_throttle_laps_porto_faster_than_nearest_level_rounding() {
    // Rounding the pure-pursuit throttle to the nearest of {0.1, 0.5, 1.0} picks 0.1 nearly
    // everywhere on Porto (the drive's throttle is about the no-load speed / 22.88 m/s), so that
    // driver crawls at about 2.3 m/s; holding the profile's speed with a bang-bang throttle
    // {0.1, 0.5} on the true speed and a 0.2 s speed preview laps cleanly and much faster.
    // Both steer straight below 0.2 of full lock: with 0.1 the bang-bang driver's full-lock
    // pulses build up a yaw oscillation that ends in the wall after Porto's gate I.
    const STEER_DEADBAND: f64 = 0.2;
    let track = Arc::new(Track::porto().unwrap());
    let lap = |bang_bang: bool| {
        let mut env = env_on(&track, 1);
        let config = PurePursuitConfig {
            speed_preview: if bang_bang { 0.2 } else { 0.0 },
            ..PurePursuitConfig::default()
        };
        let mut driver = PurePursuit::new(track.centerline(), config).unwrap();
        let mut b = StepBuffers::new(env.spec());
        env.reset(1, &mut b.observations).unwrap();
        let mut collisions = 0;
        while env.cars()[0].lap_times().len() < 3 && env.time() < 60.0 {
            let car = env.cars()[0].car();
            let p = car.pose();
            let pose = Pose2::new(p.x, p.y, p.yaw);
            let a = if bang_bang {
                let v = car.state().forward_speed();
                driver.control(&pose, v).discretize_on_speed(
                    v,
                    &THROTTLE_LEVELS,
                    env.drive_top_speed(),
                    3,
                    STEER_DEADBAND,
                )
            } else {
                driver.control(&pose, car.readings().speed).discretize(
                    &THROTTLE_LEVELS,
                    3,
                    STEER_DEADBAND,
                )
            };
            env.step(Actions::discrete(&a), b.output()).unwrap();
            collisions += usize::from(b.terminated[0]);
        }
        (env.cars()[0].lap_times().to_vec(), collisions)
    };
    let (rounded_laps, c0) = lap(false);
    let (bang_laps, c1) = lap(true);
    println!(
        "Porto through the action space: nearest level {:?} s, bang-bang {:?} s",
        rounded(&rounded_laps),
        rounded(&bang_laps)
    );
    assert_eq!((c0, c1), (0, 0));
    assert_eq!((rounded_laps.len(), bang_laps.len()), (3, 3));
    let best = |l: &[f64]| l.iter().copied().fold(f64::INFINITY, f64::min);
    assert!(
        best(&bang_laps) < 0.85 * best(&rounded_laps),
        "{bang_laps:?} vs {rounded_laps:?}"
    );
}

#[test]
fn noisy_sub_optimal_demonstration_laps_are_slower_but_clean() {
    // The demonstration driver: steer and throttle noise from a seeded generator, and a line that
    // swings wide in corners and apexes late. It still laps Porto without a collision, more slowly
    // than the clean driver.
    let track = Arc::new(Track::porto().unwrap());
    let config = PurePursuitConfig {
        steer_noise: 0.2,
        throttle_noise: 0.05,
        corner_offset: 0.1,
        apex_delay: 0.3,
        ..PurePursuitConfig::default()
    };
    let lap = |config: PurePursuitConfig, seed: u64| {
        let mut env = env_on(&track, 1);
        let mut driver = PurePursuit::new(track.centerline(), config).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut b = StepBuffers::new(env.spec());
        env.reset(seed, &mut b.observations).unwrap();
        let mut actions = Vec::new();
        let mut collisions = 0;
        while env.cars()[0].lap_times().len() < 2 && env.time() < 60.0 {
            let car = env.cars()[0].car();
            let p = car.pose();
            let command =
                driver.control_noisy(&Pose2::new(p.x, p.y, p.yaw), car.readings().speed, &mut rng);
            let a = command.discretize(&THROTTLE_LEVELS, 3, 0.1);
            actions.extend(a);
            env.step(Actions::discrete(&a), b.output()).unwrap();
            collisions += usize::from(b.terminated[0]);
        }
        (env.cars()[0].lap_times().to_vec(), collisions, actions)
    };
    let (clean, _, _) = lap(PurePursuitConfig::default(), 1);
    let (noisy, collisions, actions) = lap(config, 1);
    let (_, _, again) = lap(config, 1);
    println!(
        "Porto demonstration laps {:?} s (clean {:?} s)",
        rounded(&noisy),
        rounded(&clean)
    );
    assert_eq!(collisions, 0);
    assert_eq!(noisy.len(), 2);
    assert!(noisy[1] > clean[1], "{noisy:?} vs {clean:?}");
    assert_eq!(actions, again, "same seed, same demonstration");
}

/// Car 0 passes car 1 on the rectangle's lower straight: car 1 ahead at 1 m/s in the right lane,
/// car 0 2 m behind at 3 m/s in the left lane; both hold their speed and go straight for 2 s (the
/// time limit). Returns both cars' episode stats.
fn overtake_scene(rewards: RacingRewards) -> (EpisodeStats, EpisodeStats) {
    let (mut env, mut b) = scene(RacingConfig {
        time_limit_s: 2.0,
        rewards,
        ..RacingConfig::default()
    });
    env.place_car(1, Pose2::new(10.0, 0.6, 0.0), 1.0, LapCounter::new());
    env.place_car(0, Pose2::new(8.0, 1.4, 0.0), 3.0, LapCounter::new());
    assert_eq!((env.position(0), env.position(1)), (2, 1));
    for _ in 0..100 {
        env.step_controls(&[[3.0 / 22.88, 0.0], [1.0 / 22.88, 0.0]], b.output())
            .unwrap();
        assert!(!b.terminated[0] && !b.terminated[1]);
    }
    assert!(b.truncated[0] && b.truncated[1]);
    (
        b.infos[0].episode.clone().unwrap(),
        b.infos[1].episode.clone().unwrap(),
    )
}

#[test]
fn overtakes_and_race_position_are_reported() {
    let (a, c) = overtake_scene(RacingRewards::default());
    assert_eq!(a.metric("overtakes"), Some(1.0));
    assert_eq!(a.metric("position"), Some(1.0));
    assert_eq!(c.metric("overtakes"), Some(0.0));
    assert_eq!(c.metric("position"), Some(2.0));
    let driven = a.metric("distance_m").unwrap();
    assert!((driven - 6.0).abs() < 0.5, "{driven}");
}

#[test]
fn a_track_from_files_matches_the_f1tenth_loader() {
    let Some((name, dir)) = shared_tracks().into_iter().next() else {
        println!("skipped: no f1tenth_racetracks tracks in ../shared/tracks");
        return;
    };
    let source = av_marl::TrackSource::Files {
        map_yaml: dir.join(format!("{name}_map.yaml")),
        centerline_csv: Some(dir.join(format!("{name}_centerline.csv"))),
    };
    let from_files = source.load().unwrap();
    let reference = Track::load_f1tenth(&dir, &name).unwrap();
    assert_eq!(from_files.lap_length(), reference.lap_length());
    assert_eq!(
        from_files.checkpoints().gates(),
        reference.checkpoints().gates()
    );
}

/// Car 0's observation rows (speed, then the 27 ranges of the default observation) at its placement and after each of
/// `decisions` decisions holding 3 m/s, driving along the lower straight towards the far wall,
/// 30° off the axis so that every scan differs from the last; and its pose at the end.
fn rows_while_driving(config: RacingConfig, decisions: usize) -> (Vec<Vec<f32>>, Isometry3<f64>) {
    let (mut env, mut b) = scene(config);
    env.place_car(0, Pose2::new(8.0, 1.0, 0.3), 3.0, LapCounter::new());
    let d = env.spec().obs_dim();
    let mut row = vec![0.0f32; d];
    env.write_observation(0, &mut row);
    let mut rows = vec![row];
    for _ in 0..decisions {
        hold(&mut env, &mut b, 3.0);
        rows.push(b.observations[..d].to_vec());
    }
    (rows, env.cars()[0].car().state().pose)
}

#[test]
fn the_lidar_holds_its_scan_between_40_hz_scans() {
    let (rows, _) = rows_while_driving(RacingConfig::default(), 2);
    // Physics steps at t = 0.01, 0.02 (no scan: the next is due at 0.025 s), then 0.03 (scan) and
    // 0.04; so the first decision holds the placement's scan and the second has a new one.
    assert_eq!(rows[1][1..], rows[0][1..], "held");
    assert_ne!(rows[1][0], 0.0);
    assert_ne!(rows[2][1..], rows[0][1..], "a new scan at t = 0.03 s");
}

#[test]
fn lidar_noise_is_on_every_scan_the_policy_sees_not_only_on_placements() {
    // The same drive, exact and noisy: the poses match (noise touches only what the policy
    // sees), so every difference in the ranges is the noise, on the placement's scan and on
    // each 40 Hz scan after it.
    let noisy_config = RacingConfig {
        lidar_noise_std: 0.05,
        ..RacingConfig::default()
    };
    let (exact, exact_pose) = rows_while_driving(RacingConfig::default(), 6);
    let (noisy, noisy_pose) = rows_while_driving(noisy_config, 6);
    assert_eq!(exact_pose, noisy_pose);
    // From the second decision on, each holds a 40 Hz scan (the test above), not the placement's.
    assert_ne!(exact[2][1..], exact[0][1..]);
    for (d, (exact, noisy)) in exact.iter().zip(&noisy).enumerate() {
        let (exact, noisy) = (&exact[1..], &noisy[1..]);
        let hits = exact.iter().filter(|e| **e < 9.5).count();
        let changed = exact
            .iter()
            .zip(noisy)
            .filter(|(e, n)| **e < 9.5 && e != n)
            .count();
        assert!(
            hits > 10 && changed == hits,
            "decision {d}: {changed} of {hits} hits noisy"
        );
        assert!(
            exact
                .iter()
                .zip(noisy)
                .all(|(e, n)| (e - n).abs() < 0.3 && (0.0..=10.0).contains(n)),
            "decision {d}"
        );
    }
}

/// Car 0 alone, placed in the hand-built scene's lower corridor, and its observed ranges.
fn ranges_in_the_corridor(config: RacingConfig, seed: u64) -> Vec<f32> {
    let mut env = RacingEnv::with_track(config, rectangle_track()).unwrap();
    let mut obs = vec![0.0; env.spec().n_agents() * env.spec().obs_dim()];
    env.reset(seed, &mut obs).unwrap();
    env.place_car(0, Pose2::new(10.0, 0.7, 0.0), 0.0, LapCounter::new());
    let mut row = vec![0.0f32; env.spec().obs_dim()];
    env.write_observation(0, &mut row);
    row[1..28].to_vec()
}

#[test]
fn lidar_noise_perturbs_every_range_within_the_sensor_range_and_follows_the_seed() {
    let alone = RacingConfig {
        cars: 1,
        ..RacingConfig::default()
    };
    let exact = ranges_in_the_corridor(alone.clone(), 3);
    let noisy_config = RacingConfig {
        lidar_noise_std: 0.05,
        ..alone.clone()
    };
    // Over many scans of the same pose, each beam's error has the configured spread and no bias;
    // the beams that miss (10 m, the range) read at most the range.
    let (scans, mut sum, mut sum_sq) = (200, vec![0.0f64; 27], vec![0.0f64; 27]);
    for seed in 0..scans {
        let noisy = ranges_in_the_corridor(noisy_config.clone(), seed);
        assert!(
            noisy.iter().all(|&r| (0.0..=10.0).contains(&r)),
            "{noisy:?}"
        );
        for k in 0..27 {
            let error = f64::from(noisy[k] - exact[k]);
            sum[k] += error;
            sum_sq[k] += error * error;
        }
    }
    let hits: Vec<usize> = (0..27).filter(|&k| exact[k] < 9.5).collect();
    assert!(hits.len() > 10, "{exact:?}");
    for &k in &hits {
        let mean = sum[k] / scans as f64;
        let std = (sum_sq[k] / scans as f64 - mean * mean).sqrt();
        assert!(mean.abs() < 0.015, "beam {k}: bias {mean}");
        assert!((std - 0.05).abs() < 0.01, "beam {k}: spread {std}");
    }
    // The same seed draws the same noise; without noise the ranges are exact whatever the seed.
    assert_eq!(
        ranges_in_the_corridor(noisy_config.clone(), 7),
        ranges_in_the_corridor(noisy_config, 7)
    );
    assert_eq!(ranges_in_the_corridor(alone, 7), exact);
    for bad in [-0.01, f64::NAN, f64::INFINITY] {
        let config = RacingConfig {
            lidar_noise_std: bad,
            ..RacingConfig::default()
        };
        assert!(
            matches!(
                config.validate(),
                Err(av_marl::RacingError::Config {
                    field: "lidar_noise_std",
                    ..
                })
            ),
            "{bad}"
        );
    }
}

#[test]
fn the_overtake_reward_pays_the_passing_car_once_per_pass() {
    let (plain_a, plain_c) = overtake_scene(RacingRewards::default());
    let rewards = RacingRewards {
        overtake: 2.5,
        ..RacingRewards::default()
    };
    let (a, c) = overtake_scene(rewards);
    assert_eq!(a.metric("overtakes"), Some(1.0));
    assert!(
        (a.total_reward - plain_a.total_reward - 2.5).abs() < 1e-4,
        "{} vs {}",
        a.total_reward,
        plain_a.total_reward
    );
    // The passed car is not penalised.
    assert_eq!(c.total_reward, plain_c.total_reward);
}

/// The rewards of the step in which car 0 runs into car 1 ([`drive_car_0_into_car_1`]; car 2
/// parked on the upper straight), and car 0's of the step in which it hits a wall.
fn contact_and_wall_rewards(rewards: RacingRewards) -> ([f32; 3], f32) {
    let config = RacingConfig {
        cars: 3,
        rewards,
        ..RacingConfig::default()
    };
    let three_cars = || {
        let (mut env, b) = scene(config.clone());
        env.place_car(
            2,
            Pose2::new(5.0, 11.0, std::f64::consts::PI),
            0.0,
            LapCounter::new(),
        );
        (env, b)
    };
    let (mut env, mut b) = three_cars();
    drive_car_0_into_car_1(&mut env, &mut b);
    assert!(b.terminated[1] && !b.terminated[2]);
    let stats = b.infos[0].episode.as_ref().unwrap();
    assert_eq!(stats.metric("collision_opponent"), Some(1.0));
    let contact = [b.rewards[0], b.rewards[1], b.rewards[2]];
    let (mut env, mut b) = three_cars();
    drive_car_0_into_the_lower_wall(&mut env, &mut b);
    assert!(b.terminated[0] && !b.terminated[1] && !b.terminated[2]);
    (contact, b.rewards[0])
}

#[test]
fn the_contact_penalty_adds_to_the_collision_for_both_cars_of_a_contact_only() {
    let (plain_contact, plain_wall) = contact_and_wall_rewards(RacingRewards::default());
    let (contact, wall) = contact_and_wall_rewards(RacingRewards {
        contact: -3.0,
        ..RacingRewards::default()
    });
    for car in 0..2 {
        assert!(
            (contact[car] - plain_contact[car] + 3.0).abs() < 1e-5,
            "car {car}: {contact:?} vs {plain_contact:?}"
        );
        // The collision term (-1) and no speed term on the step of the contact.
        assert!(plain_contact[car] <= -1.0 + 0.011, "{plain_contact:?}");
    }
    assert_eq!(
        contact[2], plain_contact[2],
        "a car outside the contact pays nothing"
    );
    assert_eq!(wall, plain_wall, "a wall costs the collision penalty only");
    let e = RacingEnv::with_track(
        RacingConfig {
            rewards: RacingRewards {
                contact: f64::NAN,
                ..RacingRewards::default()
            },
            ..RacingConfig::default()
        },
        rectangle_track(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("rewards.contact"), "{e}");
}

#[test]
fn a_shuffled_grid_draws_both_orders_and_cars_restart_in_their_own_slot() {
    let track = rectangle_track();
    let shuffled = RacingConfig {
        shuffle_grid: true,
        ..RacingConfig::default()
    };
    let mut env = RacingEnv::with_track(shuffled, track.clone()).unwrap();
    let mut fixed = RacingEnv::with_track(RacingConfig::default(), track).unwrap();
    let mut b = StepBuffers::new(env.spec());
    let mut on_pole = [0usize; 2];
    let mut reversed_seed = None;
    for seed in 0..40 {
        env.reset(seed, &mut b.observations).unwrap();
        fixed.reset(seed, &mut b.observations).unwrap();
        assert_eq!((fixed.grid_slot(0), fixed.grid_slot(1)), (0, 1));
        let grid = [env.grid_slot(0), env.grid_slot(1)];
        assert!(grid == [0, 1] || grid == [1, 0], "{grid:?}");
        for (car, &slot) in grid.iter().enumerate() {
            assert!(in_slot(&env, car, slot));
        }
        on_pole[grid.iter().position(|&s| s == 0).unwrap()] += 1;
        if grid == [1, 0] {
            reversed_seed.get_or_insert(seed);
        }
    }
    // Fair within a wide margin (binomial, n = 40: 20 ± 3.2).
    assert!(
        on_pole.iter().all(|&n| (10..=30).contains(&n)),
        "{on_pole:?}"
    );
    // Both cars truncated in the same step: a new standing start, in a new order.
    let mut short = RacingEnv::with_track(
        RacingConfig {
            shuffle_grid: true,
            time_limit_s: 0.04,
            ..RacingConfig::default()
        },
        rectangle_track(),
    )
    .unwrap();
    short.reset(3, &mut b.observations).unwrap();
    let mut orders = std::collections::BTreeSet::new();
    for _ in 0..40 {
        short
            .step_controls(&[[0.0, 0.0], [0.0, 0.0]], b.output())
            .unwrap();
        if b.truncated[0] {
            assert!(b.truncated[1]);
            let grid = [short.grid_slot(0), short.grid_slot(1)];
            assert!(in_slot(&short, 0, grid[0]));
            orders.insert(grid);
        }
    }
    assert_eq!(orders.len(), 2, "{orders:?}");
    // Car 0 starts behind, crashes, and restarts in its own (second) slot.
    env.reset(reversed_seed.unwrap(), &mut b.observations)
        .unwrap();
    drive_car_0_into_the_lower_wall(&mut env, &mut b);
    assert!(b.terminated[0]);
    assert!(in_slot(&env, 0, 1));
}

/// Controls that drive car 0 at `speed` m/s straight ahead and hold every other car still.
fn car_0_at(env: &RacingEnv, speed: f64) -> Vec<[f64; 2]> {
    let mut controls = vec![[0.0, 0.0]; env.cars().len()];
    controls[0] = [speed / 22.88, 0.0];
    controls
}

/// Sends car 0 at 2 m/s into the rectangle's lower wall for one decision (the others still).
fn drive_car_0_into_the_lower_wall(env: &mut RacingEnv, b: &mut StepBuffers) {
    env.place_car(
        0,
        Pose2::new(10.0, 0.45, -std::f64::consts::FRAC_PI_2),
        2.0,
        LapCounter::new(),
    );
    env.step_controls(&car_0_at(env, 2.0), b.output()).unwrap();
}

/// Drives car 0 at 2 m/s into car 1, standing across the lower straight 1.6 m ahead of it (the
/// others still), until car 0's episode ends.
fn drive_car_0_into_car_1(env: &mut RacingEnv, b: &mut StepBuffers) {
    env.place_car(1, Pose2::new(19.6, 1.0, 0.0), 0.0, counter_at(env, 4.6));
    env.place_car(0, Pose2::new(18.0, 1.0, 0.0), 2.0, counter_at(env, 3.0));
    let controls = car_0_at(env, 2.0);
    for _ in 0..200 {
        env.step_controls(&controls, b.output()).unwrap();
        if b.terminated[0] {
            return;
        }
    }
    panic!("car 0 did not reach car 1 in 200 decisions");
}

/// Whether car `car` stands exactly in grid slot `slot`.
fn in_slot(env: &RacingEnv, car: usize, slot: usize) -> bool {
    let (pose, want) = (env.cars()[car].car().pose(), env.start_slots()[slot]);
    (pose.x - want.x).abs() < 1e-9 && (pose.y - want.y).abs() < 1e-9
}

#[test]
fn the_pole_car_starts_in_slot_0_and_restarts_in_its_own_slot() {
    let config = RacingConfig {
        pole: 1,
        ..RacingConfig::default()
    };
    let mut env = RacingEnv::with_track(config.clone(), rectangle_track()).unwrap();
    let mut b = StepBuffers::new(env.spec());
    env.reset(5, &mut b.observations).unwrap();
    assert_eq!((env.grid_slot(0), env.grid_slot(1)), (1, 0));
    assert!(in_slot(&env, 1, 0) && in_slot(&env, 0, 1));
    assert_eq!((env.position(0), env.position(1)), (2, 1));
    drive_car_0_into_the_lower_wall(&mut env, &mut b);
    assert!(b.terminated[0] && in_slot(&env, 0, 1));
    let bad = RacingConfig { pole: 2, ..config };
    assert!(RacingEnv::with_track(bad, rectangle_track()).is_err());
}

/// Both cars restart in the same step, car 1 from where it stood just ahead of car 0's slot: car
/// 0 takes its own slot anyway (car 1 is about to leave), and car 1 its own. Before the respawn
/// fix car 0 stepped back on the grid for car 1's old position.
#[test]
fn cars_restarting_together_take_their_own_slots() {
    let (mut env, mut b) = scene(RacingConfig::default());
    let slot = env.start_slots()[0];
    let (c, s) = (slot.yaw.cos(), slot.yaw.sin());
    // Car 1 a car length and 2 cm ahead of the pole slot, car 0 in it at 2 m/s: they touch in
    // the first decision, with car 1 well within the 0.8 m respawn clearance of the slot.
    let ahead = env.footprint().length() + 0.02;
    env.place_car(
        1,
        Pose2::new(slot.x + ahead * c, slot.y + ahead * s, slot.yaw),
        0.0,
        LapCounter::new(),
    );
    env.place_car(0, slot, 2.0, LapCounter::new());
    env.step_controls(&[[2.0 / 22.88, 0.0], [0.0, 0.0]], b.output())
        .unwrap();
    assert!(b.terminated[0] && b.terminated[1], "the cars must touch");
    assert!(in_slot(&env, 0, 0) && in_slot(&env, 1, 1));
}

#[test]
fn with_restart_together_a_collision_sends_every_car_back_to_the_grid() {
    for together in [false, true] {
        let (mut env, mut b) = scene(RacingConfig {
            restart_together: together,
            ..RacingConfig::default()
        });
        drive_car_0_into_the_lower_wall(&mut env, &mut b);
        assert!(b.terminated[0] && !b.terminated[1]);
        // Car 1, on the far straight, is truncated (not terminated: it did nothing wrong) and
        // lines up in its own slot behind car 0: a standing start.
        assert_eq!(b.truncated[1], together);
        assert_eq!(b.infos[1].episode.is_some(), together);
        assert!(in_slot(&env, 0, 0));
        assert_eq!(in_slot(&env, 1, 1), together);
        if together {
            let stats = b.infos[1].episode.as_ref().unwrap();
            assert!(stats.truncated);
            assert_eq!(stats.metric("collision"), Some(0.0));
        }
    }
}

/// With one-lap episodes too: car 1 completes its lap (a termination, not a truncation) in the
/// decision in which car 0 hits the wall, and goes back to the grid all the same.
#[test]
fn with_restart_together_a_car_finishing_its_lap_as_another_collides_restarts_too() {
    let (mut env, mut b) = scene(RacingConfig {
        restart_together: true,
        one_lap_episodes: true,
        ..RacingConfig::default()
    });
    env.place_car(1, Pose2::new(14.99, 1.0, 0.0), 2.0, counter_at(&env, 75.99));
    env.place_car(
        0,
        Pose2::new(10.0, 0.45, -std::f64::consts::FRAC_PI_2),
        2.0,
        LapCounter::new(),
    );
    env.step_controls(&[[2.0 / 22.88, 0.0], [2.0 / 22.88, 0.0]], b.output())
        .unwrap();
    assert!(b.terminated[0] && b.terminated[1]);
    assert_eq!(
        b.infos[1].episode.as_ref().unwrap().metric("laps"),
        Some(1.0)
    );
    assert!(in_slot(&env, 0, 0) && in_slot(&env, 1, 1));
}

#[test]
fn a_restarted_car_avoids_a_car_sitting_in_its_slot() {
    let (mut env, mut b) = scene(RacingConfig::default());
    let slot = env.start_slots()[0];
    env.place_car(1, slot, 0.0, LapCounter::new());
    drive_car_0_into_the_lower_wall(&mut env, &mut b);
    assert!(b.terminated[0] && !b.terminated[1]);
    let (p0, p1) = (env.cars()[0].car().pose(), env.cars()[1].car().pose());
    let gap = ((p0.x - p1.x).powi(2) + (p0.y - p1.y).powi(2)).sqrt();
    assert!(gap > 0.8, "restarted {gap} m from the parked car");
    // Further back on the grid, so behind the line, and on the track.
    assert!(env.cars()[0].race_distance() < -1.0);
    assert!(env.track().clearance(Point2::new(p0.x, p0.y)) > 0.2);
    // And the next step is collision free.
    env.step_controls(&[[0.0, 0.0], [0.0, 0.0]], b.output())
        .unwrap();
    assert!(!b.terminated[0] && !b.terminated[1]);
}

/// Parks car 1 on the rectangle's upper straight, heading −x, at s = 38 (half a lap).
fn park_car_1_at_38(env: &mut RacingEnv) {
    let laps = counter_at(env, 38.0);
    env.place_car(1, Pose2::new(15.0, 11.0, std::f64::consts::PI), 0.0, laps);
}

#[test]
fn a_restart_behind_another_car_is_not_an_overtake_for_it() {
    let (mut env, mut b) = scene(RacingConfig {
        rewards: RacingRewards {
            overtake: 1.0,
            ..RacingRewards::default()
        },
        time_limit_s: 1.0,
        ..RacingConfig::default()
    });
    park_car_1_at_38(&mut env);
    // Car 0 ahead at s = 50 on the upper straight, 0.45 m from its wall and heading into it.
    env.place_car(
        0,
        Pose2::new(3.0, 11.55, std::f64::consts::FRAC_PI_2),
        2.0,
        counter_at(&env, 50.0),
    );
    assert_eq!((env.position(0), env.position(1)), (1, 2));
    env.step_controls(&[[2.0 / 22.88, 0.0], [0.0, 0.0]], b.output())
        .unwrap();
    assert!(b.terminated[0] && !b.terminated[1]);
    // Back on the grid, behind car 1, which moves up to first. The step's rewards are settled
    // before the restart, so a pass taken for one would show in car 1's episode count (the time
    // limit ends that episode 1 s after its placing) and, had the order been left stale, in
    // a later step's reward.
    assert_eq!((env.position(0), env.position(1)), (2, 1));
    for _ in 1..50 {
        env.step_controls(&[[0.0, 0.0], [0.0, 0.0]], b.output())
            .unwrap();
        assert!(b.rewards[1].abs() < 1e-9, "{}", b.rewards[1]);
    }
    assert!(b.truncated[1]);
    let episode = b.infos[1].episode.as_ref().unwrap();
    assert_eq!(episode.metric("position"), Some(1.0));
    assert_eq!(episode.metric("overtakes"), Some(0.0));
}

/// A config restarting cars `[low, high]` m ahead of a running one.
fn respawn_ahead(low: f64, high: f64) -> RacingConfig {
    RacingConfig {
        respawn_ahead: Some([low, high]),
        ..RacingConfig::default()
    }
}

#[test]
fn with_respawn_ahead_a_crashed_car_restarts_just_ahead_of_the_running_one() {
    for seed in 0..8 {
        let (mut env, mut b) = scene(respawn_ahead(2.0, 3.0));
        env.reset(seed, &mut b.observations).unwrap();
        // Car 1 parked on the upper straight, heading −x, at s = 38.
        park_car_1_at_38(&mut env);
        drive_car_0_into_the_lower_wall(&mut env, &mut b);
        assert!(b.terminated[0] && !b.terminated[1]);
        let p = env.cars()[0].car().pose();
        let s = env.track().frenet(Point2::new(p.x, p.y)).s;
        assert!(
            (40.0 - 1e-6..=41.0 + 1e-6).contains(&s),
            "seed {seed}: s {s}"
        );
        assert!((p.y - 11.0).abs() <= 0.3 + 1e-9, "seed {seed}: {p:?}");
        assert!((p.yaw.abs() - std::f64::consts::PI).abs() < 0.05, "{p:?}");
        assert_eq!(env.cars()[0].car().state().forward_speed(), 0.0);
        // Ahead in the race by the gap, its gates counted from where it stands.
        let gap = env.cars()[0].race_distance() - env.cars()[1].race_distance();
        assert!(
            (gap - (s - 38.0)).abs() < 1e-6,
            "seed {seed}: gap {gap}, s {s}"
        );
        assert_eq!(
            env.cars()[0].lap_counter().gates_passed(),
            counter_at(&env, s).gates_passed()
        );
        assert_eq!(env.position(0), 1);
    }
}

#[test]
fn with_respawn_ahead_the_first_crossing_of_the_line_is_neither_timed_nor_paid_as_a_lap() {
    // Car 1 at s = 38: the restart spot is 37.6–37.9 m ahead, just behind the line at s = 76.
    let (mut env, mut b) = scene(respawn_ahead(37.6, 37.9));
    park_car_1_at_38(&mut env);
    drive_car_0_into_the_lower_wall(&mut env, &mut b);
    assert!(b.terminated[0]);
    let p = env.cars()[0].car().pose();
    assert!(
        p.x > 14.5 && p.x < 15.0 && (p.y - 1.0).abs() <= 0.3 + 1e-9,
        "{p:?}"
    );
    let gates_before = env.cars()[0].lap_counter().gates_passed();
    let mut paid = 0.0;
    for _ in 0..100 {
        hold(&mut env, &mut b, 2.0);
        assert!(!b.terminated[0] && !b.truncated[0]);
        paid += f64::from(b.rewards[0]) - f64::from(speed_term(&env, 0));
        if env.cars()[0].lap_counter().gates_passed() > gates_before {
            break;
        }
    }
    let car = &env.cars()[0];
    assert_eq!(
        car.lap_counter().gates_passed(),
        gates_before + 1,
        "gate A passed"
    );
    assert!(car.lap_times().is_empty() && car.best_lap_s().is_none());
    // The gate's reward only: no lap, no best lap.
    assert!((paid - 0.01).abs() < 1e-6, "paid {paid}");
}

#[test]
fn with_respawn_ahead_cars_restarting_together_line_up_on_the_grid() {
    let (mut env, mut b) = scene(RacingConfig {
        time_limit_s: 0.1,
        ..respawn_ahead(2.0, 3.0)
    });
    env.reset(3, &mut b.observations).unwrap();
    for _ in 0..5 {
        env.step_controls(&[[0.0, 0.0], [0.0, 0.0]], b.output())
            .unwrap();
    }
    assert!(b.truncated[0] && b.truncated[1]);
    assert!(in_slot(&env, 0, 0) && in_slot(&env, 1, 1));
}

#[test]
fn respawn_ahead_is_checked() {
    let track = rectangle_track();
    for (range, says) in [
        ([3.0, 2.0], "low <= high"),
        ([0.0, 2.0], "low <= high"),
        ([2.0, f64::NAN], "finite"),
        ([2.0, 38.0], "half a lap"),
    ] {
        let e = RacingEnv::with_track(respawn_ahead(range[0], range[1]), track.clone())
            .unwrap_err()
            .to_string();
        assert!(e.contains("respawn_ahead") && e.contains(says), "{e}");
    }
}

#[test]
fn with_respawn_ahead_passing_the_restarted_car_is_an_overtake() {
    let (mut env, mut b) = scene(RacingConfig {
        rewards: RacingRewards {
            overtake: 1.0,
            ..RacingRewards::default()
        },
        ..respawn_ahead(2.0, 2.0)
    });
    park_car_1_at_38(&mut env);
    drive_car_0_into_the_lower_wall(&mut env, &mut b);
    assert!(b.terminated[0]);
    assert_eq!(env.position(0), 1);
    // Car 1 drives by on the other side of the corridor (the upper straight spans y = 10…12).
    let y0 = env.cars()[0].car().pose().y;
    let y1 = if y0 > 11.0 { 10.35 } else { 11.65 };
    let s1 = env.track().frenet(Point2::new(15.0, y1)).s;
    env.place_car(
        1,
        Pose2::new(15.0, y1, std::f64::consts::PI),
        3.0,
        counter_at(&env, s1),
    );
    assert_eq!(env.position(0), 1, "the restarted car is still ahead");
    let mut paid = 0.0;
    for _ in 0..60 {
        env.step_controls(&[[0.0, 0.0], [3.0 / 22.88, 0.0]], b.output())
            .unwrap();
        assert!(!b.terminated[0] && !b.terminated[1]);
        paid += f64::from(b.rewards[1]) - f64::from(speed_term(&env, 1));
    }
    assert_eq!(env.position(1), 1, "car 1 is past");
    // One overtake (1.0) and the gates on the way (0.01 each, one per 4 m).
    assert!(paid > 1.0 && paid < 1.1, "paid {paid}");
}

#[test]
fn restart_ahead_puts_a_car_ahead_of_another_between_steps() {
    for (config, moved) in [
        (respawn_ahead(2.0, 3.0), true),
        (RacingConfig::default(), false),
    ] {
        let (mut env, _) = scene(config);
        park_car_1_at_38(&mut env);
        env.place_car(0, Pose2::new(10.0, 1.0, 0.0), 2.0, LapCounter::new());
        assert_eq!(env.restart_ahead(0), moved);
        let p = env.cars()[0].car().pose();
        let s = env.track().frenet(Point2::new(p.x, p.y)).s;
        if moved {
            assert!((40.0 - 1e-6..=41.0 + 1e-6).contains(&s), "s {s}");
            assert_eq!(env.cars()[0].car().state().forward_speed(), 0.0);
            assert_eq!(env.position(0), 1);
        } else {
            assert!(
                (p.x - 10.0).abs() < 1e-9 && (p.y - 1.0).abs() < 1e-9,
                "{p:?}"
            );
        }
    }
}

#[test]
fn with_respawn_ahead_a_spot_past_the_line_wraps_round_the_lap() {
    let (mut env, mut b) = scene(respawn_ahead(2.0, 3.0));
    // Car 1 on the lower straight, 1 m before the line (s = 75 of 76), heading +x.
    let laps = counter_at(&env, 75.0);
    env.place_car(1, Pose2::new(14.0, 1.0, 0.0), 0.0, laps);
    drive_car_0_into_the_lower_wall(&mut env, &mut b);
    assert!(b.terminated[0] && !b.terminated[1]);
    let p = env.cars()[0].car().pose();
    let s = env.track().frenet(Point2::new(p.x, p.y)).s;
    assert!((1.0 - 1e-6..=2.0 + 1e-6).contains(&s), "s {s}");
    assert!(p.x > 15.9 && p.x < 17.1, "{p:?}");
    // Past gate A (at s = 0) only, and ahead of car 1 by the gap.
    assert_eq!(env.cars()[0].lap_counter().gates_passed(), 1);
    let gap = env.cars()[0].race_distance() - env.cars()[1].race_distance();
    assert!((gap - (s + 1.0)).abs() < 1e-6, "gap {gap}, s {s}");
}

#[test]
fn with_respawn_ahead_no_car_restarts_ahead_of_a_blind_one() {
    for blind in [false, true] {
        let (mut env, mut b) = scene(respawn_ahead(2.0, 3.0));
        park_car_1_at_38(&mut env);
        env.set_blind(1, blind);
        drive_car_0_into_the_lower_wall(&mut env, &mut b);
        assert!(b.terminated[0]);
        // Ahead of car 1, or, car 1 being blind, on the grid.
        assert_eq!(in_slot(&env, 0, 0), blind);
        assert_eq!(env.position(0), if blind { 2 } else { 1 });
    }
}

#[test]
fn the_opponent_observation_reports_the_nearest_car_in_the_cars_frame() {
    let config = RacingConfig {
        cars: 3,
        opponent_observation: true,
        ..RacingConfig::default()
    };
    let mut env = RacingEnv::with_track(config, rectangle_track()).unwrap();
    assert_eq!(env.spec().obs_dim(), 1 + 27 + 4);
    let mut obs = vec![0.0; 3 * 32];
    env.reset(5, &mut obs).unwrap();
    // Car 1 2 m ahead and 0.5 m to the left of car 0, turned 0.3 rad left, at 1 m/s; car 2
    // farther ahead on the same straight.
    env.place_car(0, Pose2::new(10.0, 0.7, 0.0), 2.5, LapCounter::new());
    env.place_car(1, Pose2::new(12.0, 1.2, 0.3), 1.0, LapCounter::new());
    env.place_car(2, Pose2::new(16.0, 1.0, 0.0), 0.0, LapCounter::new());
    let mut row = vec![0.0f32; 32];
    env.write_observation(0, &mut row);
    let expected = [1.0, 2.0, 0.5, 0.3f64.cos() - 2.5];
    for (k, (&got, want)) in row[28..].iter().zip(expected).enumerate() {
        assert!(
            (f64::from(got) - want).abs() < 1e-5,
            "input {k}: {got} vs {want}"
        );
    }
    // Car 1 sees car 0 behind and just to its left, in its own turned frame, gaining on it.
    env.write_observation(1, &mut row);
    let (sin, cos) = 0.3f64.sin_cos();
    let expected = [
        1.0,
        cos * -2.0 + sin * -0.5,
        cos * -0.5 - sin * -2.0,
        2.5 * cos - 1.0,
    ];
    for (k, (&got, want)) in row[28..].iter().zip(expected).enumerate() {
        assert!(
            (f64::from(got) - want).abs() < 1e-5,
            "input {k}: {got} vs {want}"
        );
    }
    // A blind car reads zeros, with car 1 4 m behind it.
    env.write_observation(2, &mut row);
    assert_eq!(row[28], 1.0);
    env.set_blind(2, true);
    env.write_observation(2, &mut row);
    assert_eq!(row[28..], [0.0; 4]);
    // Nobody within the LIDAR's 10 m: four zeros.
    use std::f64::consts::{FRAC_PI_2, PI};
    let (right, top) = (Pose2::new(29.0, 6.0, FRAC_PI_2), Pose2::new(3.0, 11.0, PI));
    env.place_car(0, right, 0.0, LapCounter::new());
    env.place_car(1, top, 0.0, LapCounter::new());
    env.write_observation(0, &mut row);
    assert_eq!(row[28..], [0.0; 4]);
}

#[test]
fn the_feedback_observation_reports_the_slewing_steering_and_the_yaw_rate() {
    let config = RacingConfig {
        feedback_observation: true,
        opponent_observation: true,
        ..RacingConfig::default()
    };
    let (mut env, mut b) = scene(config);
    // Speed, 27 ranges, the two feedback inputs, then the opponent's four.
    assert_eq!(env.spec().obs_dim(), 1 + 27 + 2 + 4);
    let av_marl::Space::Box { low, high } = &env.spec().observation_space else {
        panic!("a box observation space")
    };
    assert_eq!(low[28..31], [-1.0, f32::NEG_INFINITY, 0.0]);
    assert_eq!(high[28..31], [1.0, f32::INFINITY, 1.0]);
    env.place_car(0, Pose2::new(10.0, 1.0, 0.0), 2.0, LapCounter::new());
    env.place_car(1, Pose2::new(13.0, 1.0, 0.0), 0.0, LapCounter::new());
    let mut row = vec![0.0f32; 34];
    env.write_observation(0, &mut row);
    assert_eq!(row[28..30], [0.0, 0.0], "wheels straight, not turning");
    // Full left for three decisions (0.06 s): the wheels slew at 3.2 rad/s, to 0.192 rad of the
    // limit (30°), and the car turns left.
    for _ in 0..3 {
        env.step_controls(&[[0.1, 1.0], [0.0, 0.0]], b.output())
            .unwrap();
    }
    env.write_observation(0, &mut row);
    let limit = av_actuators::SteeringParams::f1tenth().max_angle;
    let slewed = 3.2 * 0.06 / limit;
    assert!(
        (f64::from(row[28]) - slewed).abs() < 1e-5,
        "{} vs {slewed}",
        row[28]
    );
    let yaw_rate = env.cars()[0].car().state().angular_velocity.z;
    assert!(yaw_rate > 0.1, "{yaw_rate}");
    assert!(
        (f64::from(row[29]) - yaw_rate).abs() < 0.01 * yaw_rate,
        "{} vs {yaw_rate}",
        row[29]
    );
    // The opponent's inputs follow: car 1 seen about 3 m ahead.
    assert_eq!(row[30], 1.0);
    assert!(row[31] > 2.5 && row[31] < 3.0, "{}", row[31]);
    // Held long enough, the feedback reaches full lock and stays there; steering right brings
    // it back through zero.
    for _ in 0..10 {
        env.step_controls(&[[0.1, 1.0], [0.0, 0.0]], b.output())
            .unwrap();
    }
    env.write_observation(0, &mut row);
    assert_eq!(row[28], 1.0);
    for _ in 0..5 {
        env.step_controls(&[[0.1, -1.0], [0.0, 0.0]], b.output())
            .unwrap();
    }
    env.write_observation(0, &mut row);
    let back = 1.0 - 3.2 * 0.1 / limit;
    assert!((f64::from(row[28]) - back).abs() < 1e-5, "{}", row[28]);
}

#[test]
fn invalid_car_parts_are_typed_errors_naming_the_part() {
    let track = rectangle_track();
    let walls = Arc::new(av_marl::wall_grid(&track).unwrap());
    let mut heavy = av_marl::CarConfig::f1tenth();
    heavy.vehicle.sprung_masses[0].mass = -1.0;
    let mut weak = av_marl::CarConfig::f1tenth();
    weak.drive.max_torque = f64::NAN;
    let refused = |car| {
        RacingEnv::with_parts(RacingConfig::default(), track.clone(), walls.clone(), car).err()
    };
    let heavy = refused(heavy);
    assert!(
        matches!(
            heavy,
            Some(av_marl::RacingError::Car(av_marl::CarError::Vehicle(_)))
        ),
        "{heavy:?}"
    );
    let weak = refused(weak);
    assert!(
        matches!(
            weak,
            Some(av_marl::RacingError::Car(av_marl::CarError::Actuators(_)))
        ),
        "{weak:?}"
    );
    assert!(
        weak.unwrap()
            .to_string()
            .starts_with("racing car: actuators: ")
    );
}

fn rewind(seconds: f64) -> RacingConfig {
    RacingConfig {
        rewind_s: Some(seconds),
        ..RacingConfig::default()
    }
}

/// What a rewind restores of car 0 after each decision: pose, forward speed, race distance and
/// gates passed.
fn car_0_state(env: &RacingEnv) -> (Pose2, f64, f64, u64) {
    let car = &env.cars()[0];
    let p = car.car().pose();
    (
        Pose2::new(p.x, p.y, p.yaw),
        car.car().state().forward_speed(),
        car.race_distance(),
        car.lap_counter().gates_passed(),
    )
}

/// Car 0 on the rectangle's lower straight at `x` (y = 1, heading +x; the line is at x = 15) at
/// 2 m/s, held there for `straight` decisions, then at full right lock into the lower wall;
/// returns the state after every decision before the one that ended its episode.
fn swerve_into_the_lower_wall(
    env: &mut RacingEnv,
    b: &mut StepBuffers,
    x: f64,
    straight: usize,
) -> Vec<(Pose2, f64, f64, u64)> {
    let laps = if x >= 15.0 {
        counter_at(env, x - 15.0)
    } else {
        LapCounter::new()
    };
    env.place_car(0, Pose2::new(x, 1.0, 0.0), 2.0, laps);
    let mut states = Vec::new();
    for k in 0..straight + 200 {
        let steer = if k < straight { 0.0 } else { -1.0 };
        env.step_controls(&[[2.0 / 22.88, steer], [0.0, 0.0]], b.output())
            .unwrap();
        if b.terminated[0] {
            return states;
        }
        states.push(car_0_state(env));
    }
    panic!("car 0 never reached the wall");
}

#[test]
fn with_rewind_a_car_that_hits_a_wall_restarts_where_it_was_that_long_before() {
    // From behind the line (no gate passed, a negative race distance) and from past it.
    for x in [13.0, 18.0] {
        let (mut env, mut b) = scene(rewind(0.5));
        let states = swerve_into_the_lower_wall(&mut env, &mut b, x, 30);
        assert!(b.terminated[0] && !b.terminated[1]);
        let stats = b.infos[0].episode.as_ref().unwrap();
        assert_eq!(stats.metric("collision_wall"), Some(1.0));
        // The crash decision is the one after the last state kept; 0.5 s is 25 decisions before
        // its end.
        let (pose, speed, distance, gates) = states[states.len() - 25];
        let (now, now_speed, now_distance, now_gates) = car_0_state(&env);
        assert!(
            (now.x - pose.x).abs() < 1e-12 && (now.y - pose.y).abs() < 1e-12,
            "{now:?} {pose:?}"
        );
        assert!((now.yaw - pose.yaw).abs() < 1e-12);
        assert!(
            speed > 1.5 && (now_speed - speed).abs() < 1e-9,
            "{now_speed} {speed}"
        );
        assert!((now_distance - distance).abs() < 1e-9);
        assert_eq!(now_gates, gates, "x {x}");
        assert_eq!(gates == 0, x < 15.0, "x {x}");
        assert!(!in_slot(&env, 0, 0));
        // A second chance only: a wall from the rewound state, after more than the rewind's
        // 26 decisions, sends the car to the grid.
        for _ in 0..30 {
            hold(&mut env, &mut b, 2.0);
        }
        for _ in 0..200 {
            env.step_controls(&[[2.0 / 22.88, -1.0], [0.0, 0.0]], b.output())
                .unwrap();
            if b.terminated[0] {
                break;
            }
        }
        assert!(b.terminated[0] && in_slot(&env, 0, 0), "x {x}");
        assert!(b.infos[0].episode.as_ref().unwrap().length > 30);
    }
}

#[test]
fn with_rewind_a_young_episode_a_contact_or_restart_together_goes_to_the_grid() {
    let together = RacingConfig {
        restart_together: true,
        ..rewind(0.5)
    };
    for (config, straight) in [
        (rewind(2.0), 0),
        (RacingConfig::default(), 30),
        (together, 30),
    ] {
        let (mut env, mut b) = scene(config.clone());
        let states = swerve_into_the_lower_wall(&mut env, &mut b, 18.0, straight);
        assert!(b.terminated[0]);
        if config.rewind_s == Some(2.0) {
            assert!(states.len() < 100, "{} decisions", states.len());
        }
        assert!(in_slot(&env, 0, 0), "{config:?}");
    }
    let (mut env, mut b) = scene(rewind(0.2));
    drive_car_0_into_car_1(&mut env, &mut b);
    assert!(b.terminated[0] && b.terminated[1]);
    let stats = b.infos[0].episode.as_ref().unwrap();
    assert_eq!(stats.metric("collision_opponent"), Some(1.0));
    assert!(stats.length > 10);
    assert!(in_slot(&env, 0, 0) && in_slot(&env, 1, 1));
}

#[test]
fn rewind_is_checked() {
    // Less than one decision (0.02 s) would rewind to the crash itself.
    for seconds in [0.0, 0.01, -1.0, f64::NAN, f64::INFINITY, 10.5] {
        let e = RacingEnv::with_track(rewind(seconds), rectangle_track())
            .unwrap_err()
            .to_string();
        assert!(e.contains("rewind_s"), "{e}");
    }
    for seconds in [0.02, 10.0] {
        assert!(RacingEnv::with_track(rewind(seconds), rectangle_track()).is_ok());
    }
}
