//! Renders Porto, one f1tenth_racetracks track (if ../shared/tracks exists) and the intersection
//! to PNG files: `cargo run -p av-scenario --release --features render --example render -- /tmp`.

use std::path::PathBuf;

use av_scenario::{
    Arm, Canvas, Footprint, Intersection, IntersectionConfig, Lane, Movement, Pose2, RayCast2d,
    Rgb, RouteId, StartGrid, Track,
};
use nalgebra::{Point2, Vector2};

/// Draws a 27-beam scan (13 per side and the centre, ±135°, 10 m: the racing study's rays).
fn scan(canvas: &mut Canvas, world: &impl RayCast2d, pose: &Pose2, color: Rgb) {
    for k in 0..27 {
        let a = pose.yaw + (-135.0 + 270.0 * f64::from(k) / 26.0).to_radians();
        let d = Vector2::new(a.cos(), a.sin());
        canvas.ray(
            pose.position(),
            d,
            world.cast_ray(pose.position(), d, 10.0),
            10.0,
            color,
        );
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "/tmp".into()));

    // Porto: two F1TENTH cars on the start grid, their LIDAR rays, and a trail along the lap.
    let porto = Track::porto()?;
    let mut canvas = Canvas::for_track(&porto, 40.0, 1.0);
    let poses = porto.start_poses(&StartGrid::default(), 2);
    let c = porto.centerline();
    let trail: Vec<Point2<f64>> = (0..200)
        .map(|k| c.pose_at(f64::from(k) * 0.05, 0.4).position())
        .collect();
    canvas.trail(&trail, Rgb::car(0));
    for (i, p) in poses.iter().enumerate() {
        scan(&mut canvas, porto.walls(), p, Rgb::car(i));
        canvas.car(p, &Footprint::f1tenth(), Rgb::car(i));
    }
    canvas.save_png(out.join("porto.png"))?;
    println!(
        "Porto: lap {:.2} m -> {}",
        porto.lap_length(),
        out.join("porto.png").display()
    );

    // One GPL track, read from ../shared/tracks (never copied into the repository).
    let shared = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/tracks/Spielberg");
    if shared.is_dir() {
        let t = Track::load_f1tenth(&shared, "Spielberg")?;
        let mut canvas = Canvas::for_track(&t, 8.0, 2.0);
        for (i, p) in t.start_poses(&StartGrid::default(), 2).iter().enumerate() {
            scan(&mut canvas, t.field(), p, Rgb::car(i));
            canvas.car(p, &Footprint::f1tenth(), Rgb::car(i));
        }
        canvas.save_png(out.join("spielberg.png"))?;
        // A close-up following the first car.
        let p = t.start_poses(&StartGrid::default(), 2)[0].position();
        let half = Vector2::new(6.0, 4.0);
        let mut zoom = Canvas::for_track_window(&t, p - half, p + half, 60.0);
        for (i, p) in t.start_poses(&StartGrid::default(), 2).iter().enumerate() {
            scan(&mut zoom, t.walls(), p, Rgb::car(i));
            zoom.car(p, &Footprint::f1tenth(), Rgb::car(i));
        }
        zoom.save_png(out.join("spielberg_start.png"))?;
        println!(
            "Spielberg: lap {:.2} m -> {}",
            t.lap_length(),
            out.join("spielberg.png").display()
        );
    } else {
        println!("skipping Spielberg: {} not found", shared.display());
    }

    // The intersection: four Nigels part-way along crossing routes, with their trails.
    let x = Intersection::new(IntersectionConfig::default())?;
    let mut canvas = Canvas::for_intersection(&x, 150.0);
    let f = x.config().footprint;
    let routes = [
        (Arm::South, Lane::Inner, Movement::Left),
        (Arm::North, Lane::Inner, Movement::Straight),
        (Arm::East, Lane::Outer, Movement::Right),
        (Arm::West, Lane::Outer, Movement::Straight),
    ];
    for (i, (approach, lane, movement)) in routes.into_iter().enumerate() {
        let r = x
            .route(RouteId {
                approach,
                lane,
                movement,
            })
            .expect("route exists");
        let k = r.poses.len() * 3 / 5;
        let trail: Vec<Point2<f64>> = r.poses[..k].iter().map(Pose2::position).collect();
        canvas.trail(&trail, Rgb::car(i));
        scan(&mut canvas, x.walls(), &r.poses[k], Rgb::car(i));
        canvas.car(&r.poses[k], &f, Rgb::car(i));
        canvas.car(&r.spawn, &f, Rgb([200, 200, 200]));
    }
    canvas.save_png(out.join("intersection.png"))?;
    println!("intersection -> {}", out.join("intersection.png").display());
    Ok(())
}
