//! Criterion benches of av-sensors: LIDAR scans against a real track's walls (Austin, from f1tenth_racetracks in ../shared/tracks).
//!
//! The walls are the closed centreline offset by its track half-widths to the left and right. The
//! track files are GPL-3.0 and are read from /work/shared at run time, never copied; without them the
//! bench prints a message and measures nothing.

// `criterion_group!` generates an undocumented public function.
#![allow(missing_docs)]

use std::hint::black_box;
use std::path::Path;

use av_sensors::{Lidar2d, LidarConfig, SegmentGrid, World2d};
use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Isometry3, Point2, Vector2, Vector3};

const CENTERLINE: &str = "/work/shared/tracks/Austin/Austin_centerline.csv";

/// The track: left wall, right wall, and centreline poses (x, y, heading) to scan from.
struct Track {
    left: Vec<Point2<f64>>,
    right: Vec<Point2<f64>>,
    poses: Vec<(f64, f64, f64)>,
}

fn load_track(path: &Path) -> Option<Track> {
    let text = std::fs::read_to_string(path).ok()?;
    let rows: Vec<[f64; 4]> = text
        .lines()
        .filter(|line| !line.trim_start().starts_with('#') && !line.trim().is_empty())
        .filter_map(|line| {
            let values: Vec<f64> = line
                .split(',')
                .filter_map(|v| v.trim().parse().ok())
                .collect();
            (values.len() == 4).then(|| [values[0], values[1], values[2], values[3]])
        })
        .collect();
    let n = rows.len();
    if n < 3 {
        return None;
    }
    let mut track = Track {
        left: Vec::with_capacity(n),
        right: Vec::with_capacity(n),
        poses: Vec::with_capacity(n),
    };
    for i in 0..n {
        let [x, y, w_right, w_left] = rows[i];
        let next = rows[(i + 1) % n];
        let prev = rows[(i + n - 1) % n];
        let tangent = Vector2::new(next[0] - prev[0], next[1] - prev[1]).normalize();
        let normal_left = Vector2::new(-tangent.y, tangent.x);
        let centre = Point2::new(x, y);
        track.left.push(centre + normal_left * w_left);
        track.right.push(centre - normal_left * w_right);
        track.poses.push((x, y, tangent.y.atan2(tangent.x)));
    }
    Some(track)
}

/// Which LIDAR scan to time.
#[derive(Clone, Copy)]
enum Method {
    /// `Lidar2d::scan_into` against parry2d polylines in a `World2d` (a BVH walk per beam).
    ParryPolylines,
    /// `Lidar2d::scan_into` against a `SegmentGrid` (a grid walk per beam).
    GridPerBeam,
    /// `Lidar2d::scan_grid_into`: the scan swept per wall segment (from 100 beams; fewer beams
    /// walk the grid per beam as `GridPerBeam`).
    GridScan,
}

fn bench_lidar(c: &mut Criterion) {
    let Some(track) = load_track(Path::new(CENTERLINE)) else {
        eprintln!(
            "sensors_lidar: {CENTERLINE} is missing or unreadable; skipping the LIDAR benches"
        );
        return;
    };
    let mut world = World2d::new();
    world.add_polyline(track.left.clone(), true).unwrap();
    world.add_polyline(track.right.clone(), true).unwrap();
    let walls = [(&track.left[..], true), (&track.right[..], true)];
    let grid = SegmentGrid::from_polylines(walls, 1.0).unwrap();
    let pose = |&(x, y, yaw): &(f64, f64, f64)| {
        Isometry3::new(Vector3::new(x, y, 0.0), Vector3::new(0.0, 0.0, yaw))
    };
    // "driving": every centreline point in order (0.38 m apart), as a car scanning each step sees
    // the map; "scattered": every 10th point (3.8 m apart), so each scan starts with a colder cache.
    let driving: Vec<Isometry3<f64>> = track.poses.iter().map(pose).collect();
    let scattered: Vec<Isometry3<f64>> = track.poses.iter().step_by(10).map(pose).collect();

    for (sequence, poses) in [("driving", &driving), ("scattered", &scattered)] {
        let mut group = c.benchmark_group(format!("lidar_austin_{sequence}"));
        for (name, config) in [
            ("racing_27_beams", LidarConfig::racing_27()),
            ("f1tenth_1080_beams", LidarConfig::f1tenth()),
        ] {
            let lidar = Lidar2d::new(config).unwrap();
            let mut ranges = vec![0.0; lidar.beam_count()];
            for (method_name, method) in [
                ("parry_polylines", Method::ParryPolylines),
                ("grid_per_beam", Method::GridPerBeam),
                ("grid_scan_grid_into", Method::GridScan),
            ] {
                let mut next = 0;
                group.bench_function(format!("{method_name}/{name}"), |b| {
                    b.iter(|| {
                        let pose = black_box(&poses[next % poses.len()]);
                        next += 1;
                        match method {
                            Method::ParryPolylines => {
                                lidar.scan_into(pose, black_box(&world), &mut ranges)
                            }
                            Method::GridPerBeam => {
                                lidar.scan_into(pose, black_box(&grid), &mut ranges)
                            }
                            Method::GridScan => {
                                lidar.scan_grid_into(pose, black_box(&grid), &mut ranges)
                            }
                        }
                        .unwrap();
                        black_box(&ranges);
                    })
                });
            }
        }
        group.finish();
    }
}

criterion_group!(benches, bench_lidar);
criterion_main!(benches);
