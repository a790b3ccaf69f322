use std::f64::consts::{FRAC_PI_2, PI, TAU};

use av_sensors::{
    BodyState, Boundary, Lidar2d, LidarConfig, LidarTruth, MAX_LIDAR_BEAMS, RayCast2d,
    SWEEP_MIN_BEAMS, SegmentGrid, Sensor, SensorError, World2d,
};
use nalgebra::{Isometry2, Isometry3, Point2, Vector2, Vector3};
use parry2d_f64::shape::{Ball, Cuboid};
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// A LIDAR at the vehicle origin with `beams` beams over the full circle.
fn ring(beams: usize, range_min: f64, range_max: f64) -> Lidar2d {
    let config = LidarConfig::from_range(
        -PI,
        TAU / beams as f64,
        PI - 0.5 * TAU / beams as f64,
        range_min,
        range_max,
        10.0,
        Isometry3::identity(),
    )
    .unwrap();
    assert_eq!(config.beam_count, beams);
    Lidar2d::new(config).unwrap()
}

/// Distance from (px, py) inside the box [-a, a] × [-b, b] to its wall along angle θ.
fn box_distance(px: f64, py: f64, a: f64, b: f64, theta: f64) -> f64 {
    let (s, c) = theta.sin_cos();
    let mut best = f64::INFINITY;
    if c.abs() > 1e-12 {
        for t in [(a - px) / c, (-a - px) / c] {
            if t > 0.0 {
                best = best.min(t);
            }
        }
    }
    if s.abs() > 1e-12 {
        for t in [(b - py) / s, (-b - py) / s] {
            if t > 0.0 {
                best = best.min(t);
            }
        }
    }
    best
}

/// Distance from p inside a circle of radius r at the origin to the circle along angle θ.
fn circle_distance(px: f64, py: f64, r: f64, theta: f64) -> f64 {
    let (s, c) = theta.sin_cos();
    let pd = px * c + py * s;
    -pd + (pd * pd - (px * px + py * py) + r * r).sqrt()
}

fn box_room_polyline(a: f64, b: f64) -> World2d {
    let mut world = World2d::new();
    let corners = vec![
        Point2::new(-a, -b),
        Point2::new(a, -b),
        Point2::new(a, b),
        Point2::new(-a, b),
    ];
    world.add_polyline(corners, true).unwrap();
    world
}

#[test]
fn box_room_matches_the_analytic_distances() {
    let (a, b) = (4.0, 2.5);
    let lidar = ring(360, 0.0, 100.0);
    let polyline_room = box_room_polyline(a, b);
    let cuboid_room = Boundary(Cuboid::new(Vector2::new(a, b)));
    let corners = [
        Point2::new(-a, -b),
        Point2::new(a, -b),
        Point2::new(a, b),
        Point2::new(-a, b),
    ];
    let grid_room = SegmentGrid::from_polylines([(&corners[..], true)], 0.7).unwrap();
    let mut ranges = vec![0.0; 360];
    for (px, py, yaw) in [(0.0, 0.0, 0.0), (1.3, -0.7, 0.4), (-3.1, 2.0, -2.0)] {
        let pose = BodyState::planar(px, py, yaw).pose;
        let mut swept = vec![0.0; 360];
        lidar.scan_grid_into(&pose, &grid_room, &mut swept).unwrap();
        for (i, range) in swept.iter().enumerate() {
            let expected = box_distance(px, py, a, b, yaw + lidar.config().beam_angle(i));
            assert!(
                (range - expected).abs() < 1e-6,
                "beam {i}: {range} vs {expected}"
            );
        }
        for world in [&polyline_room as &dyn RayCast2d, &cuboid_room, &grid_room] {
            lidar.scan_into(&pose, world, &mut ranges).unwrap();
            for (i, range) in ranges.iter().enumerate() {
                let expected = box_distance(px, py, a, b, yaw + lidar.config().beam_angle(i));
                assert!(
                    (range - expected).abs() < 1e-6,
                    "beam {i}: {range} vs {expected}"
                );
            }
        }
    }
}

#[test]
fn circle_room_matches_the_analytic_distances() {
    let radius = 5.0;
    let lidar = ring(720, 0.0, 20.0);
    let room = Boundary(Ball::new(radius));
    let mut ranges = vec![0.0; 720];
    for (px, py, yaw) in [(0.0, 0.0, 0.0), (2.0, 1.0, 1.0), (-4.5, 0.2, 3.0)] {
        let pose = BodyState::planar(px, py, yaw).pose;
        lidar.scan_into(&pose, &room, &mut ranges).unwrap();
        for (i, range) in ranges.iter().enumerate() {
            let expected = circle_distance(px, py, radius, yaw + lidar.config().beam_angle(i));
            assert!(
                (range - expected).abs() < 1e-6,
                "beam {i}: {range} vs {expected}"
            );
        }
    }
}

#[test]
fn beyond_range_max_and_below_range_min_read_infinity() {
    // A 24 m wide room seen from 1 m off its left wall by a 0.15–12 m LIDAR: beams to the right
    // wall (23 m) are beyond r_max; a 0.5 m range floor hides the near wall.
    let room = Boundary(Cuboid::new(Vector2::new(12.0, 12.0)));
    let pose = BodyState::planar(-11.0, 0.0, 0.0).pose;
    let lidar = ring(4, 0.5, 12.0); // beams at −180°, −90°, 0°, 90°
    let mut ranges = vec![0.0; 4];
    lidar.scan_into(&pose, &room, &mut ranges).unwrap();
    assert!((ranges[0] - 1.0).abs() < 1e-9); // behind: the near wall at 1 m
    assert!((ranges[1] - 12.0).abs() < 1e-9); // exactly at r_max still counts
    assert_eq!(ranges[2], f64::INFINITY); // 23 m ahead
    let close = ring(4, 1.5, 12.0);
    close.scan_into(&pose, &room, &mut ranges).unwrap();
    assert_eq!(ranges[0], f64::INFINITY); // 1 m < r_min
    assert_eq!(ranges[2], f64::INFINITY);
}

#[test]
fn presets_have_the_published_geometry() {
    let nigel = LidarConfig::nigel();
    assert_eq!(nigel.beam_count, 360);
    assert!((nigel.beam_angle(359) - 359f64.to_radians()).abs() < 1e-12);
    assert_eq!(
        (nigel.range_min, nigel.range_max, nigel.rate_hz),
        (0.15, 12.0, 7.0)
    );
    let f1tenth = LidarConfig::f1tenth();
    assert_eq!(f1tenth.beam_count, 1080);
    assert!((f1tenth.beam_angle(0) + 135f64.to_radians()).abs() < 1e-12);
    assert!((f1tenth.beam_angle(1079) - 135f64.to_radians()).abs() < 1e-12);
    assert_eq!(
        (f1tenth.range_min, f1tenth.range_max, f1tenth.rate_hz),
        (0.06, 10.0, 40.0)
    );
    let racing = LidarConfig::racing_27();
    assert_eq!(racing.beam_count, 27);
    assert!(racing.beam_angle(13).abs() < 1e-12); // the centre beam looks straight ahead
    let paper = LidarConfig::from_range(
        0.0,
        1f64.to_radians(),
        359f64.to_radians(),
        0.15,
        12.0,
        7.0,
        Isometry3::identity(),
    )
    .unwrap();
    assert_eq!(paper.beam_count, 360);
}

#[test]
fn the_mount_offset_moves_the_scan_origin() {
    // F1TENTH LIDAR 0.2733 m ahead of the rear axle, car facing +y at (1, 1): the LIDAR is at
    // (1, 1.2733), so the wall at y = 3 is 1.7267 m straight ahead (the centre beam of 27).
    let mut world = World2d::new();
    world
        .add_polyline(vec![Point2::new(-10.0, 3.0), Point2::new(10.0, 3.0)], false)
        .unwrap();
    let mut lidar = Lidar2d::new(LidarConfig::racing_27()).unwrap();
    let state = BodyState::planar(1.0, 1.0, FRAC_PI_2);
    let truth = LidarTruth {
        state: &state,
        world: &world,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let scan = lidar.update(0.01, &truth, &mut rng).unwrap();
    assert!((scan[13] - 1.7267).abs() < 1e-9, "{}", scan[13]);
    // 40 Hz: not due again 0.01 s later.
    assert!(lidar.update(0.01, &truth, &mut rng).is_none());
}

#[test]
fn other_cars_are_boxes_that_move() {
    let mut world = box_room_polyline(10.0, 10.0);
    let car = world.add_box(Isometry2::translation(3.0, 0.0), 0.5, 0.27);
    let lidar = ring(4, 0.06, 20.0);
    let mut ranges = vec![0.0; 4];
    let pose = Isometry3::identity();
    lidar.scan_into(&pose, &world, &mut ranges).unwrap();
    assert!((ranges[2] - 2.75).abs() < 1e-9);
    assert!(world.set_pose(car, Isometry2::new(Vector2::new(0.0, 4.0), FRAC_PI_2)));
    lidar.scan_into(&pose, &world, &mut ranges).unwrap();
    assert!((ranges[2] - 10.0).abs() < 1e-9);
    assert!((ranges[3] - 3.75).abs() < 1e-9);
    assert!(!world.set_pose(99, Isometry2::identity()));
}

#[test]
fn update_on_grid_matches_the_generic_update() {
    let outer = wiggly_loop(400, 10.0, 1.0);
    let grid = SegmentGrid::from_polylines([(&outer[..], true)], 1.0).unwrap();
    let state = BodyState::planar(1.0, -2.0, 0.7);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut generic = Lidar2d::new(LidarConfig::f1tenth()).unwrap();
    let mut on_grid = generic.clone();
    let truth = LidarTruth {
        state: &state,
        world: &grid,
    };
    let a = generic.update(0.01, &truth, &mut rng).unwrap().to_vec();
    let b = on_grid
        .update_on_grid(0.01, &state, &grid, &mut rng)
        .unwrap();
    for (a, b) in a.iter().zip(b) {
        assert!(a == b || (a - b).abs() < 1e-9);
    }
    assert!(
        on_grid
            .update_on_grid(0.01, &state, &grid, &mut rng)
            .is_none()
    );
}

#[test]
fn range_noise_is_seeded_and_leaves_misses_infinite() {
    let room = Boundary(Cuboid::new(Vector2::new(3.0, 30.0)));
    let state = BodyState::planar(0.0, 0.0, 0.0);
    let truth = LidarTruth {
        state: &state,
        world: &room,
    };
    let noise = av_sensors::GaussianNoise::new(0.01).unwrap();
    let scan = |seed| {
        let mut lidar = ring(8, 0.0, 10.0).with_noise(noise);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        lidar.update(0.01, &truth, &mut rng).unwrap().to_vec()
    };
    let mut exact = ring(8, 0.0, 10.0);
    let exact = exact
        .update(0.01, &truth, &mut ChaCha8Rng::seed_from_u64(0))
        .unwrap()
        .to_vec();
    assert_eq!(scan(1), scan(1));
    assert_ne!(scan(1), scan(2));
    for (noisy, exact) in scan(1).iter().zip(&exact) {
        if exact.is_finite() {
            assert!((noisy - exact).abs() < 0.1 && *noisy != *exact);
        } else {
            assert_eq!(*noisy, f64::INFINITY);
        }
    }
    // The beams along ±y see the far walls 30 m away: beyond the 10 m range.
    assert_eq!(exact.iter().filter(|r| r.is_infinite()).count(), 2);
}

#[test]
fn noisy_hits_stay_within_the_range_and_misses_stay_misses() {
    let config = LidarConfig {
        range_min: 0.5,
        range_max: 10.0,
        ..LidarConfig::nigel()
    };
    let lidar = Lidar2d::new(config)
        .unwrap()
        .with_noise(av_sensors::GaussianNoise::new(1.0).unwrap());
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (mut at_min, mut at_max) = (0, 0);
    for _ in 0..200 {
        let mut ranges = [0.6, 5.0, 9.9, f64::INFINITY];
        lidar.add_noise(&mut ranges, &mut rng);
        assert!(
            ranges[..3].iter().all(|r| (0.5..=10.0).contains(r)),
            "{ranges:?}"
        );
        assert_eq!(ranges[3], f64::INFINITY);
        at_min += usize::from(ranges[0] == 0.5);
        at_max += usize::from(ranges[2] == 10.0);
    }
    // About half the draws near each end fall outside it and read the end.
    assert!(
        (60..140).contains(&at_min) && (60..140).contains(&at_max),
        "{at_min} {at_max}"
    );
}

#[test]
fn a_wrong_buffer_length_is_an_error() {
    let lidar = Lidar2d::new(LidarConfig::racing_27()).unwrap();
    let mut short = vec![0.0; 26];
    assert!(
        lidar
            .scan_into(&Isometry3::identity(), &World2d::new(), &mut short)
            .is_err()
    );
    assert!(
        LidarConfig {
            range_min: 5.0,
            range_max: 1.0,
            ..LidarConfig::nigel()
        }
        .validate()
        .is_err()
    );
}

#[test]
fn beams_spanning_a_whole_turn_are_refused() {
    // 361 beams at 1°: the last would repeat the first.
    let e = LidarConfig {
        beam_count: 361,
        ..LidarConfig::nigel()
    }
    .validate()
    .unwrap_err();
    assert!(matches!(e, SensorError::SpanOverOneTurn { .. }), "{e}");
    assert!(
        LidarConfig::evenly_spaced(-PI, PI, 100, 0.1, 5.0, 10.0, Isometry3::identity()).is_err()
    );
    assert!(LidarConfig::nigel().validate().is_ok());
}

#[test]
fn degenerate_polylines_are_refused_and_not_added() {
    let mut world = World2d::new();
    let p = Point2::new;
    for bad in [
        vec![p(0.0, 0.0)],
        vec![p(0.0, 0.0), p(f64::NAN, 1.0)],
        vec![p(0.0, 0.0), p(1e-310, 0.0), p(0.0, 1e-310)],
    ] {
        let points = bad.len();
        assert_eq!(
            world.add_polyline(bad, true),
            Err(SensorError::DegeneratePolyline { points })
        );
    }
    assert_eq!(
        world.add_polyline(vec![p(0.0, 0.0), p(1.0, 0.0)], false),
        Ok(0)
    );
}

#[test]
fn more_beams_than_a_lidar_may_have_are_refused_before_allocating() {
    let too_many = |e: SensorError| {
        matches!(
            e,
            SensorError::TooLarge {
                name: "beam_count",
                ..
            }
        )
    };
    // A step this fine would ask for more beams than `usize` holds.
    let e = LidarConfig::from_range(-1.0, 1e-300, 1.0, 0.1, 5.0, 10.0, Isometry3::identity());
    assert!(too_many(e.unwrap_err()));
    let e = LidarConfig::evenly_spaced(
        -1.0,
        1.0,
        MAX_LIDAR_BEAMS + 1,
        0.1,
        5.0,
        10.0,
        Isometry3::identity(),
    );
    assert!(too_many(e.unwrap_err()));
    let most = LidarConfig::evenly_spaced(
        -1.0,
        1.0,
        MAX_LIDAR_BEAMS,
        0.1,
        5.0,
        10.0,
        Isometry3::identity(),
    );
    assert!(most.is_ok());
}

/// A closed wiggly loop (a crude track wall) with `n` vertices.
fn wiggly_loop(n: usize, radius: f64, wiggle: f64) -> Vec<Point2<f64>> {
    (0..n)
        .map(|i| {
            let phi = TAU * i as f64 / n as f64;
            let r = radius + wiggle * (5.0 * phi).sin() + 0.3 * wiggle * (13.0 * phi).cos();
            Point2::new(r * phi.cos(), r * phi.sin())
        })
        .collect()
}

#[test]
fn segment_grid_outside_its_box_and_empty_grids_miss() {
    let square = [Point2::new(0.0, 0.0), Point2::new(1.0, 0.0)];
    let grid = SegmentGrid::from_polylines([(&square[..], false)], 0.5).unwrap();
    // From far outside, towards the segment: still hits.
    let hit = grid.cast_ray(Point2::new(0.5, -50.0), Vector2::new(0.0, 1.0), 100.0);
    assert!((hit.unwrap() - 50.0).abs() < 1e-9);
    // Away from it: misses; too short: misses.
    assert_eq!(
        grid.cast_ray(Point2::new(0.5, -50.0), Vector2::new(0.0, -1.0), 100.0),
        None
    );
    assert_eq!(
        grid.cast_ray(Point2::new(0.5, -50.0), Vector2::new(0.0, 1.0), 49.0),
        None
    );
    let empty = SegmentGrid::new([], 1.0).unwrap();
    assert_eq!(empty.cast_ray(Point2::origin(), Vector2::x(), 10.0), None);
    assert!(SegmentGrid::new([], 0.0).is_err());
    let huge = [Point2::new(0.0, 0.0), Point2::new(1e9, 1e9)];
    assert!(SegmentGrid::from_polylines([(&huge[..], false)], 0.01).is_err());
}

proptest! {
    #[test]
    fn segment_grid_agrees_with_parry_polylines(
        cell_size in 0.2f64..5.0,
        x in -8.0f64..8.0, y in -8.0f64..8.0, angle in -PI..PI, max_range in 0.0f64..30.0,
    ) {
        let outer = wiggly_loop(400, 10.0, 1.0);
        let inner = wiggly_loop(300, 6.0, 0.8);
        let grid = SegmentGrid::from_polylines([(&outer[..], true), (&inner[..], true)], cell_size)
            .unwrap();
        let mut world = World2d::new();
        world.add_polyline(outer.clone(), true).unwrap();
        world.add_polyline(inner.clone(), true).unwrap();
        let origin = Point2::new(x, y);
        let direction = Vector2::new(angle.cos(), angle.sin());
        let ours = grid.cast_ray(origin, direction, max_range);
        let parry = world.cast_ray(origin, direction, max_range);
        match (ours, parry) {
            (Some(a), Some(b)) => prop_assert!((a - b).abs() < 1e-9, "{a} vs {b}"),
            (None, None) => {}
            // Grazing a vertex exactly at max_range may round either way.
            (a, b) => prop_assert!(
                (a.or(b).unwrap() - max_range).abs() < 1e-9,
                "{a:?} vs {b:?}"
            ),
        }
    }

    #[test]
    fn whole_scan_sweep_equals_ray_by_ray_casts(
        cell_size in 0.3f64..3.0,
        x in -9.0f64..9.0, y in -9.0f64..9.0, yaw in -7.0f64..7.0,
        preset in 0usize..3,
    ) {
        let outer = wiggly_loop(400, 10.0, 1.0);
        let inner = wiggly_loop(300, 6.0, 0.8);
        let grid = SegmentGrid::from_polylines([(&outer[..], true), (&inner[..], true)], cell_size)
            .unwrap();
        // The third: 135 beams over 270° (enough to be swept, unlike the 27 of `racing_27`, which
        // `scan_grid_into` casts ray by ray) whose first beam is given as about 1e6 rad, the same
        // angle as −3π/4 modulo 2π: the sweep's wrap of it must pick the same beams.
        let turns = (1e6 / TAU).round();
        let fan = LidarConfig::evenly_spaced(
            -0.75 * PI, 0.75 * PI, 135, 0.06, 10.0, 40.0, Isometry3::identity(),
        )
        .unwrap();
        let far = LidarConfig {
            angle_min: -0.75 * PI + turns * TAU,
            ..fan
        };
        let config = [LidarConfig::f1tenth(), LidarConfig::nigel(), far][preset];
        assert!(config.beam_count >= SWEEP_MIN_BEAMS);
        let lidar = Lidar2d::new(config).unwrap();
        let pose = BodyState::planar(x, y, yaw).pose;
        let mut by_ray = vec![0.0; lidar.beam_count()];
        let mut swept = vec![0.0; lidar.beam_count()];
        lidar.scan_into(&pose, &grid, &mut by_ray).unwrap();
        lidar.scan_grid_into(&pose, &grid, &mut swept).unwrap();
        for (i, (a, b)) in by_ray.iter().zip(&swept).enumerate() {
            prop_assert!(a == b || (a - b).abs() < 1e-9, "beam {}: {} vs {}", i, a, b);
        }
    }

    #[test]
    fn scans_are_positive_or_infinite_for_finite_poses(
        x in -100.0f64..100.0, y in -100.0f64..100.0, yaw in -10.0f64..10.0,
        roll in -0.3f64..0.3, z in -1.0f64..1.0,
    ) {
        let world = (box_room_polyline(6.0, 4.0), Boundary(Ball::new(3.0)));
        let lidar = Lidar2d::new(LidarConfig::f1tenth()).unwrap();
        let pose = Isometry3::new(Vector3::new(x, y, z), Vector3::new(roll, 0.0, yaw));
        let mut ranges = vec![0.0; 1080];
        lidar.scan_into(&pose, &world, &mut ranges).unwrap();
        for range in ranges {
            prop_assert!(range == f64::INFINITY || (0.06..=10.0).contains(&range));
        }
    }
}
