use av_sensors::{
    BodyState, FeedbackSensor, GRAVITY, GaussianNoise, Imu, Ips, Sensor, UpdateClock, YawRange,
};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn rng() -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(7)
}

#[test]
fn gravity_must_be_a_finite_non_negative_magnitude() {
    assert!(Imu::nigel().with_gravity(-9.81).is_err());
    assert!(Imu::nigel().with_gravity(f64::NAN).is_err());
    let moon = Imu::nigel().with_gravity(1.62).unwrap();
    let reading = moon.exact(&BodyState::at_rest(Isometry3::identity()));
    assert!(
        (reading.linear_acceleration.z - 1.62).abs() < 1e-12,
        "{reading:?}"
    );
}

#[test]
fn imu_at_rest_reads_plus_g_up_and_zero_rates() {
    for imu in [Imu::f1tenth(), Imu::nigel()] {
        let mut imu = imu;
        let state = BodyState::planar(3.0, -2.0, 1.2);
        let reading = imu.update(0.01, &state, &mut rng()).unwrap();
        assert!((reading.linear_acceleration - Vector3::new(0.0, 0.0, GRAVITY)).norm() < 1e-12);
        assert_eq!(reading.angular_velocity, Vector3::zeros());
        assert!(reading.euler.roll.abs() < 1e-12 && reading.euler.pitch.abs() < 1e-12);
        assert!((reading.euler.yaw - 1.2).abs() < 1e-12);
        assert!((reading.orientation.angle_to(&state.pose.rotation)).abs() < 1e-12);
    }
}

#[test]
fn imu_on_a_banked_body_sees_gravity_in_its_own_frame() {
    // Rolled +90° about x: the body's +y axis now points up, so the reaction to gravity is on +y.
    let pose = Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_euler_angles(std::f64::consts::FRAC_PI_2, 0.0, 0.0),
    );
    let reading = Imu::nigel().exact(&BodyState::at_rest(pose));
    assert!((reading.linear_acceleration - Vector3::new(0.0, GRAVITY, 0.0)).norm() < 1e-12);
    assert!((reading.euler.roll - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
}

#[test]
fn imu_in_a_steady_turn_sees_the_centripetal_acceleration_at_its_lever_arm() {
    // Yawing at ω about the vehicle origin, at rest otherwise: the IMU, 0.08 m ahead, accelerates
    // by ω²·r toward the origin (−x in the vehicle frame).
    let omega = 2.0;
    let state = BodyState {
        angular_velocity: Vector3::new(0.0, 0.0, omega),
        ..BodyState::default()
    };
    let reading = Imu::f1tenth().exact(&state);
    let expected = Vector3::new(-omega * omega * 0.08, 0.0, GRAVITY);
    assert!((reading.linear_acceleration - expected).norm() < 1e-12);
    assert_eq!(reading.angular_velocity, Vector3::new(0.0, 0.0, omega));
}

#[test]
fn imu_acceleration_is_the_second_derivative_of_its_mount_point() {
    // A rigid motion with constant linear and angular acceleration about a tilted axis: the
    // reading, rotated back to the world with gravity removed, must be d²p/dt² of the mount point
    // (central differences), tangential term α × r included.
    let imu = Imu::f1tenth();
    let mount = Vector3::new(0.08, 0.0, 0.055);
    let (a0, v0) = (Vector3::new(0.7, -0.3, 0.1), Vector3::new(2.0, 0.5, 0.0));
    let axis = nalgebra::Unit::new_normalize(Vector3::new(0.2, -0.1, 1.0));
    let (w0, alpha) = (1.5, 12.0);
    let pose_at = |t: f64| {
        let rotation = UnitQuaternion::from_axis_angle(&axis, w0 * t + 0.5 * alpha * t * t);
        let origin = v0 * t + 0.5 * a0 * t * t;
        Isometry3::from_parts(Translation3::from(origin), rotation)
    };
    let t = 0.3;
    let state = BodyState {
        pose: pose_at(t),
        linear_velocity: v0 + a0 * t,
        angular_velocity: axis.into_inner() * (w0 + alpha * t),
        linear_acceleration: a0,
        angular_acceleration: axis.into_inner() * alpha,
    };
    let mount_point = |t: f64| (pose_at(t) * Point3::from(mount)).coords;
    let h = 1e-3;
    let expected = (mount_point(t + h) - 2.0 * mount_point(t) + mount_point(t - h)) / (h * h);
    let reading = imu.exact(&state);
    let world = state.pose.rotation * reading.linear_acceleration - Vector3::new(0.0, 0.0, GRAVITY);
    assert!(
        (world - expected).norm() < 1e-4,
        "{world:?} vs {expected:?}"
    );
    // Without the tangential term the reading is off by |α × r|, about 1 m/s² here.
    let without = BodyState {
        angular_acceleration: Vector3::zeros(),
        ..state
    };
    let off = state.pose.rotation * imu.exact(&without).linear_acceleration
        - Vector3::new(0.0, 0.0, GRAVITY);
    assert!((off - expected).norm() > 0.5);
}

#[test]
fn ips_reports_the_mount_point_in_the_world() {
    let mut ips = Ips::f1tenth();
    let state = BodyState::planar(1.0, 2.0, std::f64::consts::FRAC_PI_2);
    let position = ips.update(0.01, &state, &mut rng()).unwrap();
    assert!((position - Point3::new(1.0, 2.08, 0.055)).norm() < 1e-12);
}

#[test]
fn noise_is_seeded_and_off_means_exact() {
    let noise = GaussianNoise::new(0.05).unwrap();
    let state = BodyState::planar(1.0, 2.0, 0.3);
    let noisy = |seed| {
        let mut ips = Ips::f1tenth().with_noise(noise);
        ips.measure(&state, &mut ChaCha8Rng::seed_from_u64(seed))
    };
    assert_eq!(noisy(3), noisy(3));
    assert_ne!(noisy(3), noisy(4));
    let exact = Ips::f1tenth().measure(&state, &mut rng());
    assert!((noisy(3) - exact).norm() < 0.5);
    let mut imu = Imu::f1tenth().with_noise(noise, noise, noise);
    let reading = imu.measure(&state, &mut rng());
    assert!(reading.linear_acceleration.z != GRAVITY);
}

#[test]
fn sensors_run_at_their_own_rate() {
    let mut imu = Imu::nigel().with_clock(UpdateClock::new(50.0).unwrap());
    let state = BodyState::default();
    let count = (0..100)
        .filter(|_| imu.update(0.005, &state, &mut rng()).is_some())
        .count();
    assert_eq!(count, 25);
    assert_eq!(imu.rate_hz(), 50.0);
}

#[test]
fn feedback_reads_back_the_applied_value_within_range() {
    let mut throttle = FeedbackSensor::throttle();
    assert_eq!(throttle.measure(&0.4, &mut rng()), 0.4);
    assert_eq!(throttle.measure(&3.0, &mut rng()), 1.0);
    assert_eq!(throttle.measure(&f64::NAN, &mut rng()), 0.0);
    let mut steering = FeedbackSensor::steering(0.5).unwrap();
    assert_eq!(steering.measure(&-0.6, &mut rng()), -0.5);
    assert!(FeedbackSensor::steering(-1.0).is_err());
}

fn finite_state() -> impl Strategy<Value = BodyState> {
    let v = || prop::array::uniform3(-1e3f64..1e3);
    (v(), v(), v(), v(), v(), v()).prop_map(|(t, r, lv, av, la, aa)| BodyState {
        pose: Isometry3::new(Vector3::from(t), Vector3::from(r) * 1e-2),
        linear_velocity: Vector3::from(lv),
        angular_velocity: Vector3::from(av) * 1e-2,
        linear_acceleration: Vector3::from(la),
        angular_acceleration: Vector3::from(aa) * 1e-1,
    })
}

proptest! {
    #[test]
    fn feedback_is_finite_and_in_range_for_any_input(value in any::<f64>(), seed in any::<u64>()) {
        let noise = GaussianNoise::new(0.1).unwrap();
        let mut sensors = [
            FeedbackSensor::throttle(),
            FeedbackSensor::throttle().with_noise(noise),
            FeedbackSensor::steering(0.5).unwrap().with_noise(noise),
        ];
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for sensor in &mut sensors {
            let reading = sensor.update(0.01, &value, &mut rng).unwrap();
            prop_assert!(reading.is_finite() && reading.abs() <= 1.0);
        }
        if value.is_finite() && value.abs() <= 1.0 {
            prop_assert_eq!(sensors[0].measure(&value, &mut rng), value);
        }
    }

    #[test]
    fn imu_and_ips_are_finite_for_finite_states(state in finite_state(), nigel in any::<bool>()) {
        let imu = if nigel { Imu::nigel() } else { Imu::f1tenth() };
        let reading = imu.exact(&state);
        prop_assert!(reading.linear_acceleration.iter().all(|c| c.is_finite()));
        prop_assert!(reading.angular_velocity.iter().all(|c| c.is_finite()));
        let e = reading.euler;
        prop_assert!(e.roll.is_finite() && e.pitch.is_finite() && e.yaw.is_finite());
        if nigel {
            prop_assert!((0.0..std::f64::consts::TAU).contains(&e.yaw));
        } else {
            prop_assert!(e.yaw > -std::f64::consts::PI && e.yaw <= std::f64::consts::PI);
        }
        let position = Ips::f1tenth().measure(&state, &mut rng());
        prop_assert!(position.iter().all(|c| c.is_finite()));
    }
}

#[test]
fn yaw_range_is_part_of_the_configuration() {
    let imu = Imu::new(Isometry3::identity(), YawRange::Positive).unwrap();
    let reading = imu.exact(&BodyState::planar(0.0, 0.0, -std::f64::consts::FRAC_PI_2));
    assert!((reading.euler.yaw - 1.5 * std::f64::consts::PI).abs() < 1e-12);
}
