//! Renders what the F1TENTH twin's camera sees in a small scene, as two PNG files: a depth image
//! and a segmentation image.
//!
//! ```text
//! cargo run --release -p av-sensors --example camera -- [OUTPUT_DIR]
//! ```
//!
//! OUTPUT_DIR defaults to `target/camera`; the files are `depth.png` (8-bit grey, white at the
//! camera, black at 12 m and beyond) and `segmentation.png` (one colour per label).

use std::error::Error;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use av_sensors::{BodyState, CameraConfig, CameraImage, PinholeCamera, Scene3d};
use nalgebra::{Isometry3, Vector3};
use parry3d_f64::shape::SharedShape;

const GROUND: u16 = 1;
const WALL: u16 = 2;
const CAR: u16 = 3;
const OTHER_CAR: u16 = 4;
const CONE: u16 = 5;

/// A straight track 2.2 m wide between two 0.3 m walls, two other cars and a traffic cone.
fn scene() -> Scene3d {
    let mut scene = Scene3d::new();
    scene.add_box(
        Isometry3::translation(20.0, 0.0, -0.05),
        Vector3::new(60.0, 60.0, 0.1),
        GROUND,
    );
    for side in [-1.0, 1.0] {
        scene.add_box(
            Isometry3::translation(20.0, side * 1.25, 0.15),
            Vector3::new(60.0, 0.3, 0.3),
            WALL,
        );
    }
    // Other cars: 0.5 × 0.27 × 0.15 m boxes (the F1TENTH's footprint) on their wheels.
    scene.add_box(
        Isometry3::new(Vector3::new(2.5, 0.4, 0.1), Vector3::new(0.0, 0.0, 0.2)),
        Vector3::new(0.5, 0.27, 0.15),
        CAR,
    );
    scene.add_box(
        Isometry3::translation(5.0, -0.5, 0.1),
        Vector3::new(0.5, 0.27, 0.15),
        OTHER_CAR,
    );
    scene.add(
        Isometry3::translation(1.6, -0.6, 0.1),
        SharedShape::cone(0.1, 0.08),
        CONE,
    );
    // The cone's axis is y in parry; stand it up.
    let cone = scene.objects().len() - 1;
    scene.set_pose(
        cone,
        Isometry3::new(
            Vector3::new(1.6, -0.6, 0.1),
            Vector3::new(std::f64::consts::FRAC_PI_2, 0.0, 0.0),
        ),
    );
    scene
}

fn write_png(
    path: &Path,
    width: u32,
    height: u32,
    color: png::ColorType,
    data: &[u8],
) -> Result<(), Box<dyn Error>> {
    let mut encoder = png::Encoder::new(BufWriter::new(File::create(path)?), width, height);
    encoder.set_color(color);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.write_header()?.write_image_data(data)?;
    Ok(())
}

fn main() -> Result<(), Box<dyn Error>> {
    let output = std::env::args()
        .nth(1)
        .map_or_else(|| PathBuf::from("target/camera"), PathBuf::from);
    std::fs::create_dir_all(&output)?;

    let camera = PinholeCamera::new(CameraConfig::autodrive())?;
    let vehicle = BodyState::planar(0.0, 0.0, 0.0);
    let camera_pose = camera.camera_pose(&vehicle.pose);
    let mut image = CameraImage::new(&camera);
    let start = std::time::Instant::now();
    camera.render_into(&camera_pose, &scene(), &mut image)?;
    let elapsed = start.elapsed();

    let far = 12.0f32;
    let depth: Vec<u8> = image
        .depth
        .iter()
        .map(|&d| (255.0 * (1.0 - (d / far).min(1.0))).round() as u8)
        .collect();
    let palette: [[u8; 3]; 6] = [
        [135, 190, 235], // nothing: sky
        [90, 90, 90],    // ground
        [220, 60, 40],   // walls
        [40, 120, 220],  // car
        [250, 200, 30],  // other car
        [250, 120, 0],   // cone
    ];
    let segmentation: Vec<u8> = image
        .labels
        .iter()
        .flat_map(|&label| palette[usize::from(label).min(palette.len() - 1)])
        .collect();
    write_png(
        &output.join("depth.png"),
        image.width,
        image.height,
        png::ColorType::Grayscale,
        &depth,
    )?;
    write_png(
        &output.join("segmentation.png"),
        image.width,
        image.height,
        png::ColorType::Rgb,
        &segmentation,
    )?;
    println!(
        "rendered {} × {} in {:.0} ms; wrote {} and {}",
        image.width,
        image.height,
        elapsed.as_secs_f64() * 1e3,
        output.join("depth.png").display(),
        output.join("segmentation.png").display(),
    );
    Ok(())
}
