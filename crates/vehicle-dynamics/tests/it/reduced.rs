//! The reduced models: exact arcs for the kinematic bicycle, f1tenth_gym behaviour for the
//! single-track model.

use av_vehicle_dynamics::{
    KinematicBicycle, KinematicBicycleParams, Pose2, SingleTrack, SingleTrackParams, Vehicle,
    VehicleInput, VehicleModel, VehicleParams, WheelInput,
};

fn steer_and_torque(delta: f64, torque: f64) -> VehicleInput {
    VehicleInput {
        wheels: std::array::from_fn(|i| WheelInput {
            drive_torque: torque / 4.0,
            drive_damping: 0.0,
            brake_torque: 0.0,
            steer_angle: if i < 2 { delta } else { 0.0 },
        }),
    }
}

/// The kinematic bicycle drives an exact circle of radius `l / tan δ` about its rear axle.
#[test]
fn kinematic_bicycle_circle_is_exact() {
    let params = KinematicBicycleParams::f1tenth();
    let mut car = KinematicBicycle::new(params).unwrap();
    car.set_forward_speed(1.0);
    let delta: f64 = 0.2;
    let radius = params.wheelbase / delta.tan();
    for _ in 0..1000 {
        car.step(&steer_and_torque(delta, 0.0), 0.01).unwrap();
        let t = car.state().pose.translation.vector;
        // Centre of the circle is at (0, R) from the start at the origin heading +x.
        let r = (t.x * t.x + (t.y - radius) * (t.y - radius)).sqrt();
        assert!((r - radius).abs() < 1e-9, "radius {r}, expected {radius}");
    }
}

/// Below 0.5 m/s the single-track model is kinematic; it reports the rear axle, `lr` behind the
/// centre of gravity, and keeps f1tenth_gym's steering limit.
#[test]
fn single_track_follows_f1tenth_gym_conventions() {
    let params = SingleTrackParams::default();
    let mut car = SingleTrack::new(params).unwrap();
    car.reset(Pose2::new(1.0, 2.0, 0.5));
    let t = car.state().pose.translation.vector;
    assert!((t.x - 1.0).abs() < 1e-12 && (t.y - 2.0).abs() < 1e-12);
    let cg = car.raw_state();
    assert!((cg[0] - (1.0 + params.lr * 0.5f64.cos())).abs() < 1e-12);
    // A steering request beyond the limit stops at s_max, reached at the rate limit.
    car.step(&steer_and_torque(1.0, 0.0), 0.1).unwrap();
    assert!(
        (car.raw_state()[2] - 0.32).abs() < 1e-9,
        "δ after 0.1 s: {}",
        car.raw_state()[2]
    );
    for _ in 0..10 {
        car.step(&steer_and_torque(1.0, 0.0), 0.1).unwrap();
    }
    // Held there: RK4 alone would overshoot to about 0.432 rad.
    assert!((car.raw_state()[2] - params.s_max).abs() < 1e-12);
}

/// At speed, the single-track model's steady-state yaw rate is close to the kinematic `v·tan δ / l`
/// for a small steer (F1TENTH's C_Sf, C_Sr give a near-neutral car).
#[test]
fn single_track_steady_state_is_near_kinematic_for_small_steer() {
    let params = SingleTrackParams::default();
    let mut car = SingleTrack::new(params).unwrap();
    car.set_forward_speed(2.0);
    let delta: f64 = 0.05;
    for _ in 0..300 {
        car.step(&steer_and_torque(delta, 0.0), 0.01).unwrap();
    }
    let v = car.raw_state()[3];
    let kinematic = v * delta.tan() / (params.lf + params.lr);
    let yaw_rate = car.raw_state()[5];
    assert!(
        (yaw_rate - kinematic).abs() < 0.15 * kinematic,
        "yaw rate {yaw_rate}, kinematic {kinematic}"
    );
}

/// Accelerating hard, the single-track model stays below f1tenth_gym's v_max.
#[test]
fn single_track_respects_speed_limits() {
    let params = SingleTrackParams::default();
    let mut car = SingleTrack::new(params).unwrap();
    for _ in 0..3000 {
        car.step(&steer_and_torque(0.0, 100.0), 0.01).unwrap();
    }
    let v = car.raw_state()[3];
    assert!(v <= params.v_max + 1e-9 && v > 19.0, "v = {v}");
}

/// Checks over 60 steps of changing steer, from 3 m/s, that `car` reports `Δω / Δt` of its last
/// step, and none at rest after a reset.
fn reports_the_last_steps_change_of_rate(car: &mut dyn VehicleModel) {
    let dt = 0.01;
    let mut turned = false;
    for k in 0..60 {
        let before = car.state().angular_velocity;
        let delta = if k < 30 { 0.3 } else { -0.2 };
        car.step(&steer_and_torque(delta, 0.5), dt).unwrap();
        let state = car.state();
        let expected = (state.angular_velocity - before) / dt;
        assert!(
            (state.angular_acceleration - expected).norm() <= 1e-9 * (1.0 + expected.norm()),
            "step {k}: {:?} vs {expected:?}",
            state.angular_acceleration
        );
        turned |= expected.z.abs() > 1.0;
    }
    assert!(turned, "the steer changes must change the yaw rate");
    car.reset(Pose2::default());
    assert_eq!(car.state().angular_acceleration.norm(), 0.0);
}

/// Every model reports the angular acceleration of its last step (what an IMU off the vehicle
/// origin needs for its tangential term).
#[test]
fn angular_acceleration_is_the_last_steps_change_of_rate() {
    let mut full = Vehicle::new(VehicleParams::f1tenth()).unwrap();
    full.set_forward_speed(3.0);
    reports_the_last_steps_change_of_rate(&mut full);
    let mut bicycle = KinematicBicycle::new(KinematicBicycleParams::f1tenth()).unwrap();
    bicycle.set_forward_speed(3.0);
    reports_the_last_steps_change_of_rate(&mut bicycle);
    let mut single = SingleTrack::new(SingleTrackParams::default()).unwrap();
    single.set_forward_speed(3.0);
    reports_the_last_steps_change_of_rate(&mut single);
}
