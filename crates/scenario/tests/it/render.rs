//! The renderer (feature `render`): pictures of Porto and the intersection whose pixels show what
//! they should.

use av_scenario::{Canvas, Footprint, Intersection, IntersectionConfig, Pose2, Rgb, Track};
use nalgebra::Point2;

fn pixel_at(canvas: &Canvas, p: Point2<f64>) -> Rgb {
    let (x, y) = canvas.to_pixel(p);
    canvas.pixel(x as usize, y as usize).unwrap()
}

#[test]
fn porto_picture_shows_track_walls_and_a_car() {
    let track = Track::porto().unwrap();
    let mut canvas = Canvas::for_track(&track, 20.0, 0.5);
    // About 16 x 6 m of track plus margins at 20 px/m.
    assert!((300..400).contains(&canvas.width()) && (100..200).contains(&canvas.height()));
    // A wall vertex is drawn red; a drivable point away from lines is white.
    let wall = track.walls().polylines()[0].vertices()[0];
    assert_eq!(pixel_at(&canvas, wall), Rgb::RED);
    let pose = track.centerline().pose_at(5.0, 0.0);
    let beside = track.centerline().pose_at(5.3, 0.35).position();
    assert_eq!(pixel_at(&canvas, beside), Rgb::WHITE);
    canvas.car(&pose, &Footprint::f1tenth(), Rgb::BLUE);
    let body = pose.transform_point(Point2::new(0.1, 0.08));
    assert_ne!(pixel_at(&canvas, body), Rgb::WHITE);
    let png = canvas.encode_png();
    let dir = std::env::temp_dir().join(format!("av-scenario-render-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    canvas.save_png(dir.join("porto.png")).unwrap();
    assert_eq!(std::fs::read(dir.join("porto.png")).unwrap(), png);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn intersection_picture_has_road_and_lines() {
    let x = Intersection::new(IntersectionConfig::default()).unwrap();
    let canvas = Canvas::for_intersection(&x, 100.0);
    // Grass in the corner, road on an arm, a yellow centre line on the South arm.
    assert_eq!(canvas.pixel(0, 0), Some(Rgb([120, 170, 100])));
    assert_eq!(pixel_at(&canvas, Point2::new(0.6, -2.0)), Rgb([70, 70, 75]));
    assert_eq!(pixel_at(&canvas, Point2::new(0.0, -2.0)), Rgb::YELLOW);
}

#[test]
fn cars_with_trails_draw_each_car_in_its_colour_where_it_was() {
    let x = Intersection::new(IntersectionConfig::default()).unwrap();
    let blank = Canvas::for_intersection(&x, 100.0);
    let mut canvas = blank.clone();
    canvas.cars_with_trails(&[], &Footprint::nigel());
    assert_eq!(
        canvas.pixels(),
        blank.pixels(),
        "an empty history draws nothing"
    );
    // Two cars driving north on the South arm and west on the East arm, three instants each.
    let history: Vec<Vec<Pose2>> = (0..3)
        .map(|k| {
            let t = 0.5 * f64::from(k);
            vec![
                Pose2::new(0.6, -2.0 + t, std::f64::consts::FRAC_PI_2),
                Pose2::new(2.0 - t, 0.6, std::f64::consts::PI),
            ]
        })
        .collect();
    canvas.cars_with_trails(&history, &Footprint::nigel());
    // Each trail passes its car's first position, in the car's colour; each car is drawn where
    // it is last.
    assert_eq!(pixel_at(&canvas, Point2::new(0.6, -2.0)), Rgb::car(0));
    assert_eq!(pixel_at(&canvas, Point2::new(2.0, 0.6)), Rgb::car(1));
    for now in &history[2] {
        let body = now.transform_point(Point2::new(0.05, 0.04));
        assert_ne!(pixel_at(&canvas, body), pixel_at(&blank, body));
    }
}
