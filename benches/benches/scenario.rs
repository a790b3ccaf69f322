//! av-scenario: loading and wall extraction of a 2000 × 2000 map, clearance queries, ray casts
//! against both wall models, Frenet projection, and collision checks of 2 and 16 cars.
//!
//! `cargo bench -p av-benches --bench scenario -- --warm-up-time 1 --measurement-time 3`
//!
//! The 2000 × 2000 map is Spielberg from `../shared/tracks` (GPL-3.0, read in place, never copied);
//! without it a synthetic 2000 × 2000 ring of the same kind (thin walls on white) is used.

use std::hint::black_box;
use std::path::{Path, PathBuf};

use av_scenario::{
    CollisionWorld, DistanceField, DrivableRegion, Footprint, LoadOptions, MapMetadata,
    OccupancyGrid, RayCast2d, StartGrid, Track, WallOptions, Walls,
};
use criterion::{Criterion, criterion_main};
use nalgebra::{Point2, Vector2};

struct BigMap {
    meta: MapMetadata,
    image: Vec<u8>,
    seed: Point2<f64>,
    label: &'static str,
}

/// Spielberg's map files, or a synthetic ring encoded as a PNG.
fn big_map() -> BigMap {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/tracks/Spielberg");
    if dir.is_dir() {
        let yaml = dir.join("Spielberg_map.yaml");
        let text = std::fs::read_to_string(&yaml).unwrap();
        let meta = MapMetadata::parse(&text, &yaml).unwrap();
        return BigMap {
            image: std::fs::read(dir.join(&meta.image)).unwrap(),
            meta,
            seed: Point2::new(0.0, 0.0),
            label: "spielberg",
        };
    }
    println!("../shared/tracks/Spielberg not found: benchmarking a synthetic 2000 x 2000 ring");
    let n = 2000usize;
    let mut pixels = vec![255u8; n * n];
    for r in 0..n {
        for c in 0..n {
            let (x, y) = (c as f64 - 1000.0, r as f64 - 1000.0);
            let d = (x * x / 1.6 + y * y).sqrt();
            if (d - 600.0).abs() < 1.0 || (d - 640.0).abs() < 1.0 {
                pixels[r * n + c] = 0;
            }
        }
    }
    let mut image = Vec::new();
    {
        let mut e = png::Encoder::new(&mut image, n as u32, n as u32);
        e.set_color(png::ColorType::Grayscale);
        e.set_depth(png::BitDepth::Eight);
        e.write_header().unwrap().write_image_data(&pixels).unwrap();
    }
    let text = "image: ring.png\nresolution: 0.05\norigin: [-50.0, -50.0, 0.0]\nnegate: 0\noccupied_thresh: 0.45\nfree_thresh: 0.196\n";
    BigMap {
        meta: MapMetadata::parse(text, Path::new("ring.yaml")).unwrap(),
        image,
        seed: Point2::new(620.0 * 1.6f64.sqrt() * 0.05, 0.0),
        label: "synthetic",
    }
}

fn map_loading(c: &mut Criterion) {
    let map = big_map();
    let opts = LoadOptions::default();
    let mut g = c.benchmark_group("scenario_map_2000");
    g.sample_size(10);
    g.bench_function(format!("decode_{}", map.label), |b| {
        b.iter(|| {
            OccupancyGrid::from_image_bytes(
                &map.meta,
                black_box(&map.image),
                Path::new("m.png"),
                &opts,
            )
            .unwrap()
        })
    });
    let grid =
        OccupancyGrid::from_image_bytes(&map.meta, &map.image, Path::new("m.png"), &opts).unwrap();
    g.bench_function("flood_fill", |b| {
        b.iter(|| DrivableRegion::flood_fill(black_box(&grid), &[map.seed]).unwrap())
    });
    let region = DrivableRegion::flood_fill(&grid, &[map.seed]).unwrap();
    g.bench_function("distance_field", |b| {
        b.iter(|| DistanceField::new(black_box(&region)))
    });
    let field = DistanceField::new(&region);
    g.bench_function("walls_trace_simplify", |b| {
        b.iter(|| Walls::trace(black_box(&field), &WallOptions::default()).unwrap())
    });
    g.bench_function("decode_fill_field_walls", |b| {
        b.iter(|| {
            let grid =
                OccupancyGrid::from_image_bytes(&map.meta, &map.image, Path::new("m.png"), &opts)
                    .unwrap();
            let region = DrivableRegion::flood_fill(&grid, &[map.seed]).unwrap();
            let field = DistanceField::new(&region);
            Walls::trace(&field, &WallOptions::default()).unwrap()
        })
    });
    g.finish();
}

fn queries(c: &mut Criterion) {
    let track = Track::porto().unwrap();
    let path = track.centerline();
    let points: Vec<Point2<f64>> = (0..1000)
        .map(|k| {
            path.pose_at(
                k as f64 * path.length() / 1000.0,
                0.3 * ((k % 7) as f64 - 3.0) / 3.0,
            )
            .position()
        })
        .collect();
    c.bench_function("scenario/clearance_x1000", |b| {
        b.iter(|| {
            points
                .iter()
                .map(|&p| track.field().clearance(black_box(p)))
                .sum::<f64>()
        })
    });
    c.bench_function("scenario/frenet_projection_x1000", |b| {
        b.iter(|| {
            points
                .iter()
                .map(|&p| track.frenet(black_box(p)).s)
                .sum::<f64>()
        })
    });
    // 27 beams over ±135° to 10 m (the racing study's rays), from 1000 poses along the lap.
    let pose = path.pose_at(3.0, 0.0);
    let dirs: Vec<Vector2<f64>> = (0..27)
        .map(|k| {
            let a = pose.yaw + (-135.0 + 270.0 * f64::from(k) / 26.0f64).to_radians();
            Vector2::new(a.cos(), a.sin())
        })
        .collect();
    c.bench_function("scenario/raycast_walls_27_beams", |b| {
        b.iter(|| {
            dirs.iter()
                .filter_map(|&d| track.walls().cast_ray(black_box(pose.position()), d, 10.0))
                .sum::<f64>()
        })
    });
    c.bench_function("scenario/raycast_field_27_beams", |b| {
        b.iter(|| {
            dirs.iter()
                .filter_map(|&d| track.field().cast_ray(black_box(pose.position()), d, 10.0))
                .sum::<f64>()
        })
    });
}

fn collisions(c: &mut Criterion) {
    let track = Track::porto().unwrap();
    let mut world = CollisionWorld::new(track.walls().clone());
    for n in [2usize, 16] {
        // A crowded grid (0.4 m phase shift, ±0.1 m: less than a car's 0.50 × 0.27 m) so that every
        // neighbour pair reaches the narrow phase and touches: the worst case.
        let grid = StartGrid {
            first_s: -0.5,
            spacing: 0.4,
            lateral_offset: 0.1,
        };
        let poses = track.start_poses(&grid, n);
        let feet = vec![Footprint::f1tenth(); n];
        let mut out = Vec::new();
        world.check(&feet, &poses, &mut out);
        println!("{n} cars: {} contacts", out.len());
        c.bench_function(&format!("scenario/collisions_{n}_cars"), |b| {
            b.iter(|| {
                world.check(black_box(&feet), black_box(&poses), &mut out);
                out.len()
            })
        });
    }
}

mod group {
    //! criterion's generated group function has no doc comment.
    #![allow(missing_docs)]
    use super::{collisions, map_loading, queries};
    criterion::criterion_group!(benches, map_loading, queries, collisions);
}
criterion_main!(group::benches);
