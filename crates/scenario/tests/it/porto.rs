//! The embedded Porto track and its derived centerline.

use av_scenario::{
    LapCounter, LapEvent, PORTO_START, RayCast2d, StartGrid, Track, TrackOptions, gate_name,
};

use crate::tracks::compare_ray_casts;

#[test]
fn porto_map_is_the_published_one() {
    let grid = Track::porto_map().unwrap();
    assert_eq!((grid.width(), grid.height()), (512, 512));
    assert_eq!(grid.resolution(), 0.05);
    let (free, unknown, occupied) = grid.census();
    assert_eq!(free + unknown + occupied, 512 * 512);
    // 254 is free, 205 unknown, 0 occupied (PARAMETERS.md); a few antialiased values in between.
    assert!(
        free > 21_000 && unknown > 230_000 && occupied > 2_400,
        "{free} {unknown} {occupied}"
    );
}

#[test]
fn porto_derived_centerline_closes_stays_inside_and_is_plausible() {
    let track = Track::porto().unwrap();
    let c = track.centerline();
    let res = track.grid().resolution();
    // Closed: the last vertex is one spacing from the first.
    let gap = (c.points()[c.len() - 1] - c.points()[0]).norm();
    assert!(gap < 0.15, "gap {gap}");
    // Inside the walls everywhere.
    let clearances: Vec<f64> = c
        .points()
        .iter()
        .map(|&p| track.field().signed_distance(p))
        .collect();
    let min = clearances.iter().copied().fold(f64::INFINITY, f64::min);
    let max = clearances.iter().copied().fold(0.0, f64::max);
    assert!(min > 0.3, "min clearance {min}");
    // The drivable region is a ring of roughly 1-2 m width around a 15 x 5 m figure: a lap of
    // 30-60 m (measured: see the printout).
    let l = c.length();
    assert!((30.0..60.0).contains(&l), "lap length {l}");
    assert!(!track.region().touches_border());
    // It starts near the default start pose and runs the way it faces (counter-clockwise).
    assert!((c.points()[0] - PORTO_START.position()).norm() < 1.0);
    assert!(c.tangent_at(0.0).dot(&PORTO_START.heading()) > 0.5);
    assert!(c.signed_area() > 0.0);
    // Polyline and field ray casts agree.
    let a = compare_ray_casts(&track, c, 100, 72);
    let frac = a.within_cell as f64 / a.rays as f64;
    assert!(
        frac >= 0.99 && a.max_hit_offset <= res,
        "{frac} {}",
        a.max_hit_offset
    );
    println!(
        "Porto: derived lap {l:.2} m ({} vertices), centerline clearance min {min:.3} m, max {max:.3} m; \
         region {:.1} m²; walls {} loops / {} segments; rays within one cell {:.2}%",
        c.len(),
        track.region().area(),
        track.walls().polylines().len(),
        track.walls().segment_count(),
        100.0 * frac
    );
}

#[test]
fn porto_has_19_gates_in_order_and_counts_laps() {
    let track = Track::porto().unwrap();
    let cp = track.checkpoints();
    assert_eq!(cp.len(), 19);
    for (i, g) in cp.gates().iter().enumerate() {
        assert_eq!(g.name, gate_name(i));
        let expected = i as f64 * track.lap_length() / 19.0;
        assert!((g.s - expected).abs() < 1e-9);
        // Each gate spans the track: both ends at a wall (within a cell; rays that graze a wall
        // end a little before it).
        for end in [g.left, g.right] {
            let d = track.field().signed_distance(end);
            assert!(
                d.abs() <= 1.5 * track.grid().resolution(),
                "gate {} end {d} m from a wall",
                g.name
            );
        }
    }
    assert_eq!(cp.gates()[18].name, "S");

    // Two laps from the start grid along the centerline, then back over the line.
    let c = track.centerline();
    let poses = track.start_poses(&StartGrid::default(), 2);
    let mut counter = LapCounter::new();
    let mut events = Vec::new();
    let mut prev = poses[0].position();
    let f0 = track.frenet(prev);
    let start_s = f0.s - c.length();
    let mut s = start_s;
    while s < 2.0 * c.length() + 0.2 {
        s += 0.05;
        let p = c.pose_at(s, f0.d).position();
        if let Some(e) = counter.update(cp, prev, p) {
            events.push(e);
        }
        prev = p;
    }
    assert_eq!(counter.laps(cp), 2);
    assert_eq!(
        events
            .iter()
            .filter(|e| matches!(e, LapEvent::LapCompleted(_)))
            .count(),
        2
    );
    // Reversing over the finish line takes the lap back.
    let back = c.pose_at(-0.5, 0.0).position();
    counter.update(cp, prev, back);
    assert_eq!(counter.laps(cp), 1);

    // Reversed direction option.
    let rev = Track::porto_with(&TrackOptions {
        reverse: true,
        ..TrackOptions::default()
    })
    .unwrap();
    assert!(rev.centerline().signed_area() < 0.0);
    assert!((rev.lap_length() - track.lap_length()).abs() < 1e-6);
    let _ = track
        .walls()
        .cast_ray(PORTO_START.position(), PORTO_START.heading(), 10.0);
}
