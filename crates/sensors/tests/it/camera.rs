use av_sensors::{
    BodyState, CameraConfig, CameraImage, CameraTruth, GaussianNoise, MAX_CAMERA_PIXELS,
    PinholeCamera, RadialDistortion, Scene3d, Sensor, SensorError, SensorFit,
};
use nalgebra::{Isometry3, Point2, Point3, Vector3};
use parry3d_f64::shape::SharedShape;
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn paper_camera() -> PinholeCamera {
    PinholeCamera::new(CameraConfig::autodrive()).unwrap()
}

#[test]
fn frustum_follows_the_paper_relations() {
    let camera = paper_camera();
    let f = camera.frustum();
    // R = N·s_x/(2f) = 0.01 · 3.68 / 6.08 mm/mm, T = N·s_y/(2f) = 0.01 · 2.76 / 6.08.
    assert!((f.right - 0.006_052_631_578_947).abs() < 1e-15);
    assert!((f.top - 0.004_539_473_684_211).abs() < 1e-15);
    assert_eq!((f.left, f.bottom), (-f.right, -f.top));
    let (horizontal, vertical) = camera.field_of_view();
    assert!(
        (vertical.to_degrees() - 48.83).abs() < 0.01,
        "{}",
        vertical.to_degrees()
    );
    assert!(
        (horizontal.to_degrees() - 62.4).abs() < 0.1,
        "{}",
        horizontal.to_degrees()
    );
    // Unity's vertical gate fit keeps the 48.83° and widens to 16:9.
    let unity = PinholeCamera::new(CameraConfig {
        fit: SensorFit::Vertical,
        ..CameraConfig::autodrive()
    })
    .unwrap();
    let (horizontal, vertical) = unity.field_of_view();
    assert!((vertical.to_degrees() - 48.83).abs() < 0.01);
    assert!(
        (horizontal.to_degrees() - 77.9).abs() < 0.1,
        "{}",
        horizontal.to_degrees()
    );
}

#[test]
fn projection_of_a_known_point_matches_a_hand_computation() {
    let camera = paper_camera();
    // Camera at the world origin looking along +x: the point is 2 m ahead, 0.05 m right, 0.1 m up.
    let pose = Isometry3::identity();
    let projection = camera
        .project(&pose, &Point3::new(2.0, -0.05, 0.1))
        .unwrap();
    // Normalised image coordinates x_n = 0.05 / 2 = 0.025 (right), y_n = 0.1 / 2 = 0.05 (up);
    // NDC x = x_n · 2f/s_x = 0.025 · 1.652174 = 0.0413043, y = y_n · 2f/s_y = 0.05 · 2.202899
    // = 0.1101449; pixels u = (1 + 0.0413043)/2 · 1280 = 666.4348, v = (1 − 0.1101449)/2 · 720
    // = 320.3478. NDC z = ((F+N)/(F−N)·d − 2FN/(F−N)) / d at d = 2 m = 0.9900100.
    assert!((projection.ndc.x - 0.041_304_348).abs() < 1e-8);
    assert!((projection.ndc.y - 0.110_144_928).abs() < 1e-8);
    assert!((projection.pixel.x - 666.434_783).abs() < 1e-5);
    assert!((projection.pixel.y - 320.347_826).abs() < 1e-5);
    let (n, f) = (0.01, 1000.0);
    let z = ((f + n) / (f - n) * 2.0 - 2.0 * f * n / (f - n)) / 2.0;
    assert!((projection.ndc.z - z).abs() < 1e-12);
    assert!((projection.depth - 2.0).abs() < 1e-12);
    assert!(projection.in_frustum());
    // Behind the camera: nothing.
    assert!(
        camera
            .project(&pose, &Point3::new(-1.0, 0.0, 0.0))
            .is_none()
    );
}

#[test]
fn clip_matrix_is_p_times_v_times_w() {
    let camera = paper_camera();
    let camera_pose = camera.camera_pose(&BodyState::planar(1.0, 2.0, 0.3).pose);
    let model = Isometry3::new(Vector3::new(4.0, 2.5, 0.2), Vector3::new(0.0, 0.0, 1.0));
    let local = Point3::new(0.1, -0.2, 0.05);
    let clip = camera.clip_matrix(&camera_pose, &model) * local.to_homogeneous();
    let direct = camera.project(&camera_pose, &(model * local)).unwrap();
    assert!((clip.x / clip.w - direct.ndc.x).abs() < 1e-12);
    assert!((clip.y / clip.w - direct.ndc.y).abs() < 1e-12);
}

#[test]
fn the_mount_pitches_the_optical_axis_down() {
    let camera = paper_camera();
    let pose = camera.camera_pose(&Isometry3::identity());
    // The image centre looks 10° below the horizon.
    let (_, direction) = camera.pixel_ray(&pose, &Point2::new(640.0, 360.0));
    let pitch = (-direction.z).atan2(direction.x);
    assert!((pitch - 10f64.to_radians()).abs() < 1e-12);
}

#[test]
fn a_wall_square_to_the_optical_axis_has_one_depth_everywhere() {
    let config = CameraConfig {
        mount: Isometry3::identity(),
        ..CameraConfig::autodrive().with_resolution(64, 36)
    };
    let camera = PinholeCamera::new(config).unwrap();
    let mut scene = Scene3d::new();
    scene.add_box(
        Isometry3::translation(3.5, 0.0, 0.0),
        Vector3::new(1.0, 100.0, 100.0),
        7,
    );
    scene.add(
        Isometry3::translation(1.5, 0.0, 0.0),
        SharedShape::ball(0.1),
        9,
    );
    let mut image = CameraImage::new(&camera);
    camera
        .render_into(&Isometry3::identity(), &scene, &mut image)
        .unwrap();
    let centre = 18 * 64 + 32;
    assert_eq!(image.labels[centre], 9);
    // Half a pixel off the axis, the sphere surface is a little deeper than 1.4 m.
    assert!(
        (image.depth[centre] - 1.4).abs() < 5e-3,
        "{}",
        image.depth[centre]
    );
    let corner = 0;
    assert_eq!(image.labels[corner], 7);
    assert!(
        (image.depth[corner] - 3.0).abs() < 1e-5,
        "{}",
        image.depth[corner]
    );
    let wall_pixels = image.labels.iter().filter(|&&l| l == 7).count();
    assert!(wall_pixels > 64 * 36 - 40);
    for (depth, label) in image.depth.iter().zip(&image.labels) {
        if *label == 7 {
            assert!((depth - 3.0).abs() < 1e-5);
        }
    }
}

#[test]
fn depth_noise_perturbs_hits_only_by_its_size_and_keeps_labels() {
    // A wall 3 m ahead across the lower part of the view, nothing above the horizon.
    let config = CameraConfig {
        mount: Isometry3::identity(),
        ..CameraConfig::autodrive().with_resolution(64, 36)
    };
    let sigma = 0.05;
    let mut noisy = PinholeCamera::new(config)
        .unwrap()
        .with_depth_noise(GaussianNoise::new(sigma).unwrap());
    let exact = PinholeCamera::new(config).unwrap();
    let mut scene = Scene3d::new();
    scene.add_box(
        Isometry3::translation(3.5, 0.0, -50.0),
        Vector3::new(1.0, 100.0, 100.0),
        7,
    );
    let mut reference = CameraImage::new(&exact);
    exact
        .render_into(&Isometry3::identity(), &scene, &mut reference)
        .unwrap();
    let state = BodyState::default();
    let truth = CameraTruth {
        state: &state,
        scene: &scene,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let image = noisy.measure(&truth, &mut rng);
    assert_eq!(image.labels, reference.labels);
    let mut errors = Vec::new();
    for (noisy_depth, exact_depth) in image.depth.iter().zip(&reference.depth) {
        if exact_depth.is_finite() {
            errors.push(f64::from(noisy_depth - exact_depth));
        } else {
            assert_eq!(*noisy_depth, f32::INFINITY, "a miss stays a miss");
        }
    }
    let hits = errors.len();
    assert!(hits > 500 && hits < 64 * 36, "{hits} pixels hit the wall");
    let (mean, std) = crate::mean_and_std(&errors);
    assert!(mean.abs() < 0.01, "mean error {mean} m");
    assert!((std - sigma).abs() < 0.01, "error std {std} m");
}

#[test]
fn the_camera_sensor_renders_at_its_rate_without_reallocating() {
    let config = CameraConfig {
        rate_hz: 10.0,
        ..CameraConfig::autodrive().with_resolution(16, 9)
    };
    let mut camera = PinholeCamera::new(config).unwrap();
    let mut scene = Scene3d::new();
    scene.add_box(
        Isometry3::translation(0.0, 0.0, -0.5),
        Vector3::new(100.0, 100.0, 1.0),
        1,
    );
    let state = BodyState::default();
    let truth = CameraTruth {
        state: &state,
        scene: &scene,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let frames = (0..20)
        .filter(|_| camera.update(0.01, &truth, &mut rng).is_some())
        .count();
    assert_eq!(frames, 2);
    let image = camera.measure(&truth, &mut rng);
    // The ground fills the lower half (the camera pitches down, so more than half).
    let ground = image.labels.iter().filter(|&&l| l == 1).count();
    assert!(ground > 16 * 9 / 2, "{ground}");
}

#[test]
fn bad_configurations_are_errors() {
    let bad = CameraConfig {
        near: 0.0,
        ..CameraConfig::autodrive()
    };
    assert!(PinholeCamera::new(bad).is_err());
    let bad = CameraConfig {
        image_width: 0,
        ..CameraConfig::autodrive()
    };
    assert!(PinholeCamera::new(bad).is_err());
    // An image too large to allocate is refused, not attempted.
    let huge = CameraConfig {
        image_width: u32::MAX,
        image_height: 2,
        ..CameraConfig::autodrive()
    };
    assert_eq!(
        PinholeCamera::new(huge).err(),
        Some(SensorError::TooLarge {
            name: "image_width x image_height",
            value: 2 * u32::MAX as usize,
            max: MAX_CAMERA_PIXELS
        })
    );
}

proptest! {
    #[test]
    fn project_then_unproject_round_trips(
        x in 0.05f64..50.0, y in -1.0f64..1.0, z in -1.0f64..1.0,
        yaw in -3.0f64..3.0, k1 in -0.2f64..0.2, k2 in -0.05f64..0.05, distort in any::<bool>(),
    ) {
        let config = CameraConfig {
            distortion: distort.then_some(RadialDistortion { k1, k2 }),
            ..CameraConfig::autodrive()
        };
        let camera = PinholeCamera::new(config).unwrap();
        let pose = camera.camera_pose(&BodyState::planar(1.0, -2.0, yaw).pose);
        // A point in the field of view, by construction in the camera frame.
        let point = pose * Point3::new(x, y * 0.5 * x, z * 0.4 * x);
        let projection = camera.project(&pose, &point).unwrap();
        prop_assert!(projection.pixel.x.is_finite() && projection.pixel.y.is_finite());
        let back = camera.unproject(&pose, &projection.pixel, projection.depth);
        prop_assert!((back - point).norm() < 1e-9 * x.max(1.0), "{} vs {}", back, point);
    }

    #[test]
    fn projections_are_finite_for_points_in_front(
        p in prop::array::uniform3(-1e3f64..1e3),
    ) {
        let camera = paper_camera();
        let pose = Isometry3::identity();
        if let Some(projection) = camera.project(&pose, &Point3::from(p)) {
            prop_assert!(projection.depth > 0.0);
            prop_assert!(projection.ndc.iter().all(|c| c.is_finite()));
        }
    }
}
