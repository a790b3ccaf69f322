//! Physics oracles: each test names its tolerance.

use av_vehicle_dynamics::{
    Pose2, STANDARD_GRAVITY, Vehicle, VehicleInput, VehicleModel, VehicleParams,
};

use crate::common::input;

fn presets() -> [(&'static str, VehicleParams); 2] {
    [
        ("f1tenth", VehicleParams::f1tenth()),
        ("nigel", VehicleParams::nigel()),
    ]
}

/// Settled at rest, the four normal loads carry the whole weight within 0.5 %.
#[test]
fn settled_normal_loads_sum_to_weight_within_half_percent() {
    for (name, params) in presets() {
        let weight = params.total_mass() * STANDARD_GRAVITY;
        let mut car = Vehicle::new(params).unwrap();
        car.step(&VehicleInput::default(), 0.01).unwrap();
        let sum: f64 = car.wheels().iter().map(|w| w.normal_load).sum();
        let error = (sum - weight).abs() / weight;
        println!(
            "{name}: loads {:?} sum {sum:.5} N, weight {weight:.5} N",
            car.wheels().map(|w| w.normal_load)
        );
        assert!(
            error < 0.005,
            "{name}: loads sum to {sum} N, weight {weight} N"
        );
    }
}

/// 60 s at rest with no input moves the vehicle frame less than 1 mm.
#[test]
fn sixty_seconds_at_rest_drift_below_one_millimetre() {
    for (name, params) in presets() {
        let mut car = Vehicle::new(params).unwrap();
        car.reset(Pose2::new(1.0, -2.0, 0.7));
        let start = car.state().pose.translation.vector;
        for _ in 0..6000 {
            car.step(&VehicleInput::default(), 0.01).unwrap();
        }
        let drift = (car.state().pose.translation.vector - start).norm();
        println!("{name}: drift {drift:e} m");
        assert!(drift < 1e-3, "{name}: drifted {drift} m");
    }
}

/// At 0.5 m/s with a fixed steer the path radius is within 5 % of the kinematic `l / tan δ`.
#[test]
fn low_speed_circle_radius_within_five_percent_of_kinematic() {
    for (name, params) in presets() {
        for delta in [0.15f64, 0.3] {
            let expected = params.wheelbase() / delta.tan();
            let mut car = Vehicle::new(params.clone()).unwrap();
            car.set_forward_speed(0.5);
            let mut points = Vec::new();
            let dt = 0.01;
            for k in 0..4000 {
                let speed = car.state().forward_speed();
                let torque = (0.5 - speed) * 2.0 * params.total_mass() * params.wheels[0].radius;
                car.step(&input(&params, torque, 0.0, delta), dt).unwrap();
                if k >= 1000 {
                    let t = car.state().pose.translation.vector;
                    points.push((t.x, t.y));
                }
            }
            let radius = fit_circle_radius(&points);
            let error = (radius - expected).abs() / expected;
            println!(
                "{name} δ={delta}: radius {radius:.4} m, kinematic {expected:.4} m ({:.2} %)",
                error * 100.0
            );
            assert!(
                error < 0.05,
                "{name} δ={delta}: radius {radius}, expected {expected}"
            );
        }
    }
}

/// From 3 m/s with brakes sized to 95 % of the peak friction under the ideal deceleration's load
/// transfer (as a brake-bias valve or ABS would), the stopping distance is within 20 % of
/// `v² / (2·μ_peak·g)`. (Equal brakes lock the unloaded rear wheels, which then slide at the
/// asymptote's 0.464 instead of the 0.72 peak: that is the model being right, not the oracle.)
#[test]
fn braking_from_three_metres_per_second_within_twenty_percent() {
    for (name, params) in presets() {
        let mu_peak = params.wheels[0].tire.longitudinal.peak();
        let v0 = 3.0;
        let expected = v0 * v0 / (2.0 * mu_peak * STANDARD_GRAVITY);
        let mut car = Vehicle::new(params.clone()).unwrap();
        car.set_forward_speed(v0);
        let start = car.state().pose.translation.vector;
        let (m, g, l) = (params.total_mass(), STANDARD_GRAVITY, params.wheelbase());
        let com = params.center_of_mass();
        let height = params.wheels[0].radius + com.z;
        let transfer = m * mu_peak * g * height / l / 2.0;
        let front = m * g * com.x / l / 2.0 + transfer;
        let rear = m * g * (l - com.x) / l / 2.0 - transfer;
        let r = params.wheels[0].radius;
        let mut command = input(&params, 0.0, 0.0, 0.0);
        for (i, w) in command.wheels.iter_mut().enumerate() {
            w.brake_torque = 0.95 * mu_peak * if i < 2 { front } else { rear } * r;
        }
        let mut steps = 0;
        while car.state().forward_speed() > 1e-3 && steps < 1000 {
            car.step(&command, 0.01).unwrap();
            steps += 1;
        }
        let distance = (car.state().pose.translation.vector - start).norm();
        let error = (distance - expected).abs() / expected;
        println!(
            "{name} braking: {distance:.4} m in {steps} steps, ideal {expected:.4} m ({:.1} %)",
            error * 100.0
        );
        assert!(
            error < 0.2,
            "{name}: stopped in {distance} m, ideal {expected} m"
        );
        // Stands still under the holding brake once the pitch has recovered: no creep, no jitter.
        for _ in 0..300 {
            car.step(&command, 0.01).unwrap();
        }
        let stop = car.state().pose.translation.vector;
        for _ in 0..1000 {
            car.step(&command, 0.01).unwrap();
        }
        let creep = (car.state().pose.translation.vector - stop).norm();
        println!("{name}: {creep:e} m in the 10 s after settling");
        assert!(creep < 1e-4, "{name}: crept {creep} m after stopping");
    }
}

/// Least-squares circle through points (Kåsa fit); returns the radius.
fn fit_circle_radius(points: &[(f64, f64)]) -> f64 {
    let n = points.len() as f64;
    let (mx, my) = points
        .iter()
        .fold((0.0, 0.0), |(a, b), p| (a + p.0 / n, b + p.1 / n));
    let (mut suu, mut svv, mut suv, mut suuu, mut svvv, mut suvv, mut svuu) =
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for &(x, y) in points {
        let (u, v) = (x - mx, y - my);
        suu += u * u;
        svv += v * v;
        suv += u * v;
        suuu += u * u * u;
        svvv += v * v * v;
        suvv += u * v * v;
        svuu += v * u * u;
    }
    let (b1, b2) = (0.5 * (suuu + suvv), 0.5 * (svvv + svuu));
    let det = suu * svv - suv * suv;
    let uc = (b1 * svv - b2 * suv) / det;
    let vc = (suu * b2 - suv * b1) / det;
    (uc * uc + vc * vc + (suu + svv) / n).sqrt()
}

/// The mean forward acceleration under `input` over the first 10 ms and the first 100 ms (10 ms
/// steps), with the elapsed time, s.
fn mean_accelerations(car: &mut Vehicle, input: &VehicleInput) -> [(f64, f64); 2] {
    let start = car.forward_speed();
    let mut elapsed = 0.0;
    [1, 9].map(|steps| {
        for _ in 0..steps {
            car.step(input, 0.01).unwrap();
            elapsed += 0.01;
        }
        (elapsed, (car.forward_speed() - start) / elapsed)
    })
}

/// The friction curve's peak `μ` along the tire (the presets use one tire on every wheel).
fn longitudinal_peak(params: &VehicleParams) -> f64 {
    params.wheels[0].tire.longitudinal.peak()
}

/// A launch from rest at each preset's full drive torque (F1TENTH 85.6 N·m, Nigel 2.352 N·m,
/// PARAMETERS.md; far above what the tires transmit) cannot accelerate the body faster than the
/// tires grip: over the first 10 ms and the first 100 ms the mean acceleration stays within 5 % of
/// the longitudinal curve's peak times g (all four wheels driven, no aerodynamics).
///
/// Regression: with the secant stiffness taken only at the start of each substep (slip ≈ 0 at
/// rest, the steepest part of the curve), the drive torque spun the wheel up within the substep
/// and the linearised force far exceeded μ·F_z: 6.4 m/s after one 10 ms step, about 640 m/s².
/// The step now re-evaluates the secant at the slip the predicted spin gives.
#[test]
fn launch_acceleration_is_limited_by_tire_grip() {
    for (name, params, torque) in [
        ("f1tenth", VehicleParams::f1tenth(), 85.6),
        ("nigel", VehicleParams::nigel(), 2.352),
    ] {
        let mut car = Vehicle::new(params.clone()).unwrap();
        car.reset(Pose2::new(0.0, 0.0, 0.0));
        let full = input(&params, torque, 0.0, 0.0);
        let limit = 1.05 * longitudinal_peak(&params) * STANDARD_GRAVITY;
        for (elapsed, acceleration) in mean_accelerations(&mut car, &full) {
            assert!(
                acceleration > 0.0 && acceleration < limit,
                "{name}: {acceleration:.2} m/s² over the first {elapsed:.2} s (limit {limit:.2})"
            );
        }
    }
}

/// A locked-wheel stop from 2 m/s (every wheel braked far beyond its grip) decelerates the body
/// no faster than the tires grip: within 5 % of the longitudinal peak times g over the first
/// 10 ms and 100 ms, and the car slows down.
#[test]
fn locked_wheel_stop_is_limited_by_tire_grip() {
    for (name, params) in presets() {
        let mut car = Vehicle::new(params.clone()).unwrap();
        car.reset(Pose2::new(0.0, 0.0, 0.0));
        car.set_forward_speed(2.0);
        let brake = 100.0 * params.total_mass() * params.wheels[0].radius;
        let stop = input(&params, 0.0, brake, 0.0);
        let limit = 1.05 * longitudinal_peak(&params) * STANDARD_GRAVITY;
        for (elapsed, acceleration) in mean_accelerations(&mut car, &stop) {
            let deceleration = -acceleration;
            assert!(
                deceleration > 0.0 && deceleration < limit,
                "{name}: {deceleration:.2} m/s² over the first {elapsed:.2} s (limit {limit:.2})"
            );
        }
    }
}

/// The F1TENTH's path and steady yaw rate in a 3 s step steer (2 m/s, 0.2 rad at 0.5 s, speed
/// held) at substep `max_substep`, s.
fn step_steer_at_substep(max_substep: f64) -> (Vec<(f64, f64)>, f64) {
    let mut params = VehicleParams::f1tenth();
    params.integrator.max_substep = max_substep;
    let torque_per_speed_error = 4.0 * params.total_mass() * params.wheels[0].radius;
    let mut car = Vehicle::new(params.clone()).unwrap();
    car.set_forward_speed(2.0);
    let mut path = Vec::new();
    for k in 0..350 {
        let steer = if k >= 50 { 0.2 } else { 0.0 };
        let speed_error = 2.0 - car.state().forward_speed();
        let command = input(&params, speed_error * torque_per_speed_error, 0.0, steer);
        car.step(&command, 0.01).unwrap();
        let p = car.state().pose.translation.vector;
        path.push((p.x, p.y));
    }
    (path, car.state().angular_velocity.z)
}

/// The integrator converges at first order in the substep `h`: against a 0.5 ms reference, the
/// largest position error of a step steer grows in proportion to `h − 0.5 ms` (first-order
/// errors of the run and of the reference), and the default 5 ms stays within 5 cm of path and
/// 0.5 % of steady yaw rate. Prints the table of the crate
/// README (`--nocapture`).
#[test]
fn step_steer_error_is_first_order_in_the_substep() {
    let reference_substep = 0.0005;
    let (reference, reference_yaw_rate) = step_steer_at_substep(reference_substep);
    let substeps = [0.001, 0.0025, 0.005, 0.01];
    let errors = substeps.map(|max_substep| {
        let (path, yaw_rate) = step_steer_at_substep(max_substep);
        let position = path
            .iter()
            .zip(&reference)
            .map(|(a, b)| (a.0 - b.0).hypot(a.1 - b.1))
            .fold(0.0, f64::max);
        let yaw = (yaw_rate - reference_yaw_rate).abs() / reference_yaw_rate.abs();
        println!(
            "substep {:.1} ms: max position error {:.1} mm, steady yaw-rate error {:.2} %",
            max_substep * 1e3,
            position * 1e3,
            yaw * 100.0
        );
        (position, yaw)
    });
    for k in 1..substeps.len() {
        let ratio = errors[k].0 / errors[k - 1].0;
        let step_ratio = (substeps[k] - reference_substep) / (substeps[k - 1] - reference_substep);
        assert!(
            ratio > 0.6 * step_ratio && ratio < 1.6 * step_ratio,
            "error ratio {ratio:.2} for a substep ratio {step_ratio}: {errors:?}"
        );
    }
    assert!(errors[2].0 < 0.05 && errors[2].1 < 0.005, "{errors:?}");
}
