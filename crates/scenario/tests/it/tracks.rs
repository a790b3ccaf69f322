//! Every f1tenth_racetracks track in ../shared/tracks: region, walls, centerline, ray casts, laps.

use av_scenario::{
    CenterlineOptions, ClosedPath, LapCounter, RayCast2d, Track, derive_centerline,
    read_raceline_csv,
};
use nalgebra::Vector2;

use crate::common::{TRACKS, shared_tracks};

/// Statistics of the polyline-vs-field ray cast comparison.
pub struct RayAgreement {
    pub rays: usize,
    pub within_cell: usize,
    pub max_hit_offset: f64,
}

/// Casts rays from points along `path` against both wall models and compares them.
pub fn compare_ray_casts(
    track: &Track,
    path: &ClosedPath,
    origins: usize,
    beams: usize,
) -> RayAgreement {
    let res = track.grid().resolution();
    let mut out = RayAgreement {
        rays: 0,
        within_cell: 0,
        max_hit_offset: 0.0,
    };
    for k in 0..origins {
        let o = path.point_at(k as f64 * path.length() / origins as f64);
        for b in 0..beams {
            let a = b as f64 * std::f64::consts::TAU / beams as f64 + 0.01;
            let dir = Vector2::new(a.cos(), a.sin());
            let poly = track.walls().cast_ray(o, dir, 30.0);
            let field = track.field().cast_ray(o, dir, 30.0);
            out.rays += 1;
            match (poly, field) {
                (Some(p), Some(f)) => {
                    if (p - f).abs() <= res {
                        out.within_cell += 1;
                    }
                    // Wherever the polyline says the wall is, the field agrees within a cell.
                    let hit = o + dir * p;
                    out.max_hit_offset = out
                        .max_hit_offset
                        .max(track.field().signed_distance(hit).abs());
                }
                (None, None) => out.within_cell += 1,
                _ => {}
            }
        }
    }
    out
}

fn check(name: &str) {
    let Some(dir) = shared_tracks() else { return };
    let t0 = std::time::Instant::now();
    let track = Track::load_f1tenth(dir.join(name), name).unwrap();
    let load_time = t0.elapsed();
    let res = track.grid().resolution();
    let region = track.region();

    // The walls close around the track: the fill did not leak to the map border.
    assert!(
        !region.touches_border(),
        "{name}: drivable region leaks to the map border"
    );
    let map_area = track.grid().width() as f64 * track.grid().height() as f64 * res * res;
    assert!(
        region.area() < 0.2 * map_area,
        "{name}: region {} m² of {map_area}",
        region.area()
    );

    // The centerline lies inside with clearance > 0.3 m almost everywhere.
    let c = track.centerline();
    let clearances: Vec<f64> = c
        .points()
        .iter()
        .map(|&p| track.field().signed_distance(p))
        .collect();
    let min = clearances.iter().copied().fold(f64::INFINITY, f64::min);
    let above = clearances.iter().filter(|&&d| d > 0.3).count() as f64 / clearances.len() as f64;
    assert!(
        min > 0.0,
        "{name}: centerline leaves the drivable region (min clearance {min})"
    );
    assert!(
        above >= 0.99,
        "{name}: only {:.1}% of the centerline has > 0.3 m clearance",
        100.0 * above
    );

    // The wall polylines are closed loops around the centerline: a ray from the centerline to
    // either side hits a wall.
    for k in 0..100 {
        let s = k as f64 * c.length() / 100.0;
        let pose = c.pose_at(s, 0.0);
        for side in [pose.left(), -pose.left()] {
            assert!(
                track
                    .walls()
                    .cast_ray(pose.position(), side, 10.0)
                    .is_some(),
                "{name}: no wall beside s = {s}"
            );
        }
    }

    // Lap length: the centerline derived from the map alone matches the CSV's within 1%.
    let start = c.pose_at(0.0, 0.0);
    let derived = derive_centerline(
        track.field(),
        &CenterlineOptions {
            start: Some(start),
            ..CenterlineOptions::default()
        },
    )
    .unwrap();
    let ratio = derived.length() / c.length();
    assert!(
        (ratio - 1.0).abs() < 0.01,
        "{name}: derived lap {} m vs CSV {} m",
        derived.length(),
        c.length()
    );
    // Same direction: the derived loop starts where the CSV starts and runs the same way.
    assert!(derived.tangent_at(0.0).dot(&c.tangent_at(0.0)) > 0.9);

    // The raceline's own arc length (its last row repeats the first) agrees with its polyline.
    let raceline = track.raceline().expect("raceline");
    let rows = read_raceline_csv(dir.join(name).join(format!("{name}_raceline.csv"))).unwrap();
    let s_last = rows.last().unwrap().s;
    assert!(
        (raceline.length() - s_last).abs() / s_last < 0.01,
        "{name}: raceline {} m vs s {s_last} m",
        raceline.length()
    );
    assert!(raceline.length() < c.length());

    // Polyline and distance-field ray casts agree within one cell.
    let agreement = compare_ray_casts(&track, c, 200, 36);
    let frac = agreement.within_cell as f64 / agreement.rays as f64;
    assert!(
        frac >= 0.99,
        "{name}: only {:.2}% of rays agree within a cell",
        100.0 * frac
    );
    assert!(
        agreement.max_hit_offset <= res,
        "{name}: a polyline hit is {} m off the field's wall",
        agreement.max_hit_offset
    );

    // 19 gates in order; driving the centerline counts one lap.
    let cp = track.checkpoints();
    assert_eq!(cp.len(), 19);
    assert!(cp.gates().windows(2).all(|w| w[0].s < w[1].s));
    let mut counter = LapCounter::new();
    let steps = (c.length() / 0.05) as usize + 40;
    let mut prev = c.point_at(-0.5);
    for k in 1..=steps {
        let p = c.point_at(-0.5 + k as f64 * 0.05);
        counter.update(cp, prev, p);
        prev = p;
    }
    assert_eq!(counter.laps(cp), 1, "{name}");

    println!(
        "{name}: {}x{} @ {res} m, loaded in {:.2?}; lap {:.2} m (derived {:.2} m, {:+.2}%), raceline {:.2} m; \
         centerline clearance min {min:.3} m, {:.1}% > 0.3 m; walls {} loops / {} segments; \
         rays within one cell {:.2}% (max hit offset {:.3} m)",
        track.grid().width(),
        track.grid().height(),
        load_time,
        c.length(),
        derived.length(),
        100.0 * (ratio - 1.0),
        raceline.length(),
        100.0 * above,
        track.walls().polylines().len(),
        track.walls().segment_count(),
        100.0 * frac,
        agreement.max_hit_offset,
    );
}

#[test]
fn every_track_loads_and_has_a_coherent_geometry() {
    // One test per track would build them in parallel, but 2000x2000 maps on 2 shared cores are
    // better built one after the other.
    for name in TRACKS {
        check(name);
    }
}
