//! The 4-lane 4-way intersection: routes stay in their lanes, conflicts are reported.

use av_scenario::{
    Arm, BoundaryKind, Collision, CollisionWorld, Footprint, Intersection, IntersectionConfig,
    Lane, Movement, Pose2, RayCast2d, RouteId,
};

fn id(approach: Arm, lane: Lane, movement: Movement) -> RouteId {
    RouteId {
        approach,
        lane,
        movement,
    }
}

#[test]
fn every_route_is_drivable_and_stays_in_its_lanes() {
    let config = IntersectionConfig::default();
    let x = Intersection::new(config).unwrap();
    let f = config.footprint;
    let min_radius = config.wheelbase / config.max_steer.tan();
    assert!((min_radius - 0.2451).abs() < 1e-3);
    for r in x.routes() {
        assert!(r.min_radius >= min_radius, "{:?}", r.id);
        assert_eq!(r.spawn, x.spawn_pose(r.id.approach, r.id.lane));
        // Curvature along the sampled path never exceeds what the car can steer.
        for w in r.poses.windows(2) {
            let ds = (w[1].position() - w[0].position()).norm();
            let dyaw = av_scenario::wrap_angle(w[1].yaw - w[0].yaw).abs();
            assert!(
                dyaw <= ds / min_radius + 1e-9,
                "{:?}: {dyaw} over {ds}",
                r.id
            );
        }
        for pose in &r.poses {
            assert!(x.on_road(pose.position()));
            if let Some(v) = x.lane_violation(r.id, &f, pose) {
                panic!("{:?} at {pose:?} touches {:?}", r.id, v);
            }
        }
        let last = r.poses.last().unwrap();
        assert!(r.goal.contains(last.position()));
        assert!(!r.goal.contains(r.spawn.position()));
    }
}

#[test]
fn leaving_the_lane_is_a_violation() {
    let x = Intersection::new(IntersectionConfig::default()).unwrap();
    let f = Footprint::nigel();
    let straight = id(Arm::South, Lane::Inner, Movement::Straight);
    let spawn = x.spawn_pose(Arm::South, Lane::Inner);
    // Drifting 0.15 m left puts the car on the centre line; 0.15 m right on the lane divider.
    let left = Pose2::new(spawn.x - 0.15, spawn.y + 0.5, spawn.yaw);
    assert_eq!(
        x.lane_violation(straight, &f, &left).map(|v| v.kind),
        Some(BoundaryKind::CenterLine)
    );
    let right = Pose2::new(spawn.x + 0.15, spawn.y + 0.5, spawn.yaw);
    assert_eq!(
        x.lane_violation(straight, &f, &right).map(|v| v.kind),
        Some(BoundaryKind::LaneDivider)
    );
    // Off the road at the curb.
    let outer = x.spawn_pose(Arm::South, Lane::Outer);
    let curb = Pose2::new(outer.x + 0.15, outer.y + 0.5, outer.yaw);
    assert_eq!(
        x.lane_violation(id(Arm::South, Lane::Outer, Movement::Right), &f, &curb)
            .map(|v| v.kind),
        Some(BoundaryKind::RoadEdge)
    );
}

#[test]
fn crossing_routes_conflict_and_parallel_ones_do_not() {
    let x = Intersection::new(IntersectionConfig::default()).unwrap();
    let conflicts = x.conflicting_routes();
    let has = |a: RouteId, b: RouteId| {
        conflicts
            .iter()
            .any(|&(p, q)| (p == a && q == b) || (p == b && q == a))
    };
    use Arm::*;
    use Lane::*;
    use Movement::*;
    // Opposite routes that cross: a left turn across oncoming straight traffic.
    assert!(has(id(South, Inner, Left), id(North, Inner, Straight)));
    assert!(has(id(South, Inner, Left), id(North, Outer, Straight)));
    assert!(has(id(East, Inner, Left), id(West, Outer, Straight)));
    // Perpendicular straights cross.
    assert!(has(id(South, Inner, Straight), id(East, Outer, Straight)));
    // Merging into the same exit lane.
    assert!(has(id(South, Outer, Right), id(West, Outer, Straight)));
    // Opposite straights, opposite rights, opposite lefts (which pass in front of each other)
    // and a right turn next to oncoming traffic do not conflict.
    assert!(!has(id(South, Inner, Straight), id(North, Inner, Straight)));
    assert!(!has(id(South, Outer, Right), id(North, Outer, Right)));
    assert!(!has(id(South, Inner, Left), id(North, Inner, Left)));
    assert!(!has(id(South, Outer, Right), id(North, Inner, Straight)));
    println!(
        "intersection: {} of {} route pairs conflict",
        conflicts.len(),
        16 * 15 / 2
    );
}

#[test]
fn walls_and_spawns() {
    let config = IntersectionConfig::default();
    let x = Intersection::new(config).unwrap();
    // From the South inner spawn straight ahead to the North arm's far end.
    let s = x.spawn_pose(Arm::South, Lane::Inner);
    let end = 2.0 * config.lane_width + config.approach_length;
    let range = x.walls().cast_ray(s.position(), s.heading(), 20.0).unwrap();
    assert!((range - (end - s.y)).abs() < 1e-9, "{range}");
    // All eight spawned cars are clear of the curbs and of each other.
    let poses: Vec<Pose2> = Arm::ALL
        .iter()
        .flat_map(|&a| [x.spawn_pose(a, Lane::Inner), x.spawn_pose(a, Lane::Outer)])
        .collect();
    let mut world = CollisionWorld::new(x.walls().clone());
    let mut out: Vec<Collision> = Vec::new();
    world.check(&vec![config.footprint; poses.len()], &poses, &mut out);
    assert!(out.is_empty(), "{out:?}");
    // The conflict zone is where the routes cross.
    let left = x
        .route(id(Arm::South, Lane::Inner, Movement::Left))
        .unwrap();
    assert!(
        left.poses
            .iter()
            .any(|p| x.conflict_zone().overlaps(&config.footprint, p))
    );
    assert!(!x.conflict_zone().overlaps(&config.footprint, &left.spawn));
}
