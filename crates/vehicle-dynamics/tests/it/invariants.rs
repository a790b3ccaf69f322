//! Invariants over random command sequences (proptest).

use av_vehicle_dynamics::{
    Pose2, SingleTrack, SingleTrackParams, StepError, Vehicle, VehicleInput, VehicleModel,
    VehicleParams,
};
use proptest::prelude::*;

use crate::common::input;

/// The F1TENTH twin's top speed, m/s (AutoDRIVE sim-racing guide, `PARAMETERS.md`).
const F1TENTH_TOP_SPEED: f64 = 22.88;
/// The paper's torque-limited F1TENTH actuator, N·m (`PARAMETERS.md`).
const F1TENTH_MOTOR_TORQUE: f64 = 85.6;
/// The F1TENTH steering limit, rad (0.5236 rad = 30°).
const STEER_LIMIT: f64 = std::f64::consts::FRAC_PI_6;

/// One held command: throttle in [-1, 1], steer in [-1, 1], brake on or off, held for `steps`.
fn command() -> impl Strategy<Value = (f64, f64, bool, usize)> {
    (
        -1.0f64..1.0,
        -1.0f64..1.0,
        prop::bool::weighted(0.15),
        5usize..100,
    )
}

/// A motor whose torque tapers to zero as the wheel's tread speed reaches the top speed, the way
/// a speed-limited drive actuator works.
fn drive_input(
    params: &VehicleParams,
    car: &Vehicle,
    throttle: f64,
    steer: f64,
    brake: bool,
) -> VehicleInput {
    let radius = params.wheels[0].radius;
    let mut command = input(
        params,
        0.0,
        if brake { 0.5 } else { 0.0 },
        steer * STEER_LIMIT,
    );
    for (w, s) in command.wheels.iter_mut().zip(car.wheels()) {
        let tread = s.spin * radius;
        let headroom = if throttle >= 0.0 {
            (1.0 - tread / F1TENTH_TOP_SPEED).clamp(0.0, 1.0)
        } else {
            (1.0 + tread / F1TENTH_TOP_SPEED).clamp(0.0, 1.0)
        };
        w.drive_torque = throttle * F1TENTH_MOTOR_TORQUE / 4.0 * headroom;
    }
    command
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    /// 10 s of random commands keep every state finite and the speed below the top speed + 10 %.
    #[test]
    fn random_commands_stay_finite_and_below_top_speed(commands in prop::collection::vec(command(), 40)) {
        let params = VehicleParams::f1tenth();
        let mut car = Vehicle::new(params.clone()).unwrap();
        let mut steps = 0;
        'outer: for (throttle, steer, brake, hold) in commands {
            for _ in 0..hold {
                let command = drive_input(&params, &car, throttle, steer, brake);
                car.step(&command, 0.01).unwrap();
                let s = car.state();
                let finite = s.pose.translation.vector.iter()
                    .chain(s.pose.rotation.coords.iter())
                    .chain(s.linear_velocity.iter())
                    .chain(s.angular_velocity.iter())
                    .chain(s.linear_acceleration.iter())
                    .chain(s.wheel_speed.iter())
                    .all(|v| v.is_finite());
                prop_assert!(finite, "non-finite state {s:?}");
                let speed = s.linear_velocity.norm();
                prop_assert!(speed < 1.1 * F1TENTH_TOP_SPEED, "speed {speed} m/s");
                steps += 1;
                if steps == 1000 { break 'outer; }
            }
        }
    }

    /// With no drive and no brake, mechanical energy never rises above its starting value,
    /// whatever the steering does, and rises by at most 1e-5 of it in any one step. Each substep
    /// freezes the suspension and contact geometry over its length, so energy can slosh back by
    /// a little within a run: at most 5.1e-6 J on 1.55 J in one step, a Nigel steering hard at
    /// 0.1 m/s, over 3,000 random runs of this shape; in none of them did it pass its start,
    /// since the dampers and tires take far more out over any stretch of steps.
    #[test]
    fn energy_never_increases_without_drive(
        speed in 0.0f64..8.0,
        steers in prop::collection::vec((-1.0f64..1.0, 5usize..60), 10),
        nigel in any::<bool>(),
    ) {
        let params = if nigel { VehicleParams::nigel() } else { VehicleParams::f1tenth() };
        let mut car = Vehicle::new(params.clone()).unwrap();
        car.set_forward_speed(speed);
        let start = car.mechanical_energy();
        let scale = start.abs().max(1.0);
        let mut energy = start;
        for (steer, hold) in steers {
            for _ in 0..hold {
                car.step(&input(&params, 0.0, 0.0, steer * STEER_LIMIT), 0.01).unwrap();
                let next = car.mechanical_energy();
                prop_assert!(
                    next <= energy + 1e-5 * scale,
                    "energy rose from {energy} to {next} J in a step"
                );
                prop_assert!(
                    next <= start + 1e-9 * scale,
                    "energy rose from {start} J at the start to {next} J"
                );
                energy = next;
            }
        }
    }
}

/// The step is refused, and the state left alone, for NaN inputs and bad time steps.
#[test]
fn bad_steps_are_typed_errors() {
    let params = VehicleParams::f1tenth();
    let mut car = Vehicle::new(params.clone()).unwrap();
    let before = car.state();
    let mut nan = input(&params, 0.0, 0.0, 0.0);
    nan.wheels[2].drive_torque = f64::NAN;
    let err = car.step(&nan, 0.01).unwrap_err();
    assert!(err.to_string().contains("drive_torque"), "{err}");
    assert!(car.step(&VehicleInput::default(), 0.0).is_err());
    assert!(car.step(&VehicleInput::default(), f64::INFINITY).is_err());
    // 1e4 s in 5 ms substeps is 2e6 of them: refused, not run for minutes.
    let err = car.step(&VehicleInput::default(), 1e4).unwrap_err();
    assert!(
        matches!(err, StepError::TooManySubsteps { substeps, .. } if substeps == 2e6),
        "{err}"
    );
    assert_eq!(car.state(), before);
    let mut single = SingleTrack::new(SingleTrackParams::default()).unwrap();
    assert!(matches!(
        single.step(&VehicleInput::default(), 1e5),
        Err(StepError::TooManySubsteps { .. })
    ));
    // A non-finite reset pose is refused by the strict reset (a provided method, the same code
    // for every model).
    let pose = Pose2::new(1.0, f64::NAN, 0.0);
    assert!(matches!(
        car.try_reset(pose),
        Err(StepError::NonFinitePose { .. })
    ));
    assert_eq!(car.state(), before);
    assert!(
        single
            .try_reset(Pose2::new(f64::INFINITY, 0.0, 0.0))
            .is_err()
    );
    assert!(car.try_reset(Pose2::new(1.0, 2.0, 0.5)).is_ok());
    // Nor can the constructor's settling be made to run for ever.
    let mut tiny = params;
    tiny.integrator.max_substep = 1e-9;
    let err = Vehicle::new(tiny).unwrap_err();
    assert!(err.to_string().contains("max_substep"), "{err}");
}

/// Large outer steps stay stable: the implicit corners do not need the caller to step fast.
#[test]
fn stable_at_large_steps() {
    for max_substep in [0.01, 0.02, 0.05] {
        let mut params = VehicleParams::f1tenth();
        params.integrator.max_substep = max_substep;
        let mut car = Vehicle::new(params.clone()).unwrap();
        car.set_forward_speed(5.0);
        for k in 0..200 {
            let steer = if (k / 20) % 2 == 0 { 0.3 } else { -0.3 };
            car.step(&input(&params, 0.5, 0.0, steer), 0.05).unwrap();
            let s = car.state();
            assert!(
                s.linear_velocity.norm() < 30.0,
                "substep {max_substep}: {s:?}"
            );
            assert!(
                s.pose.translation.z.abs() < 1.0,
                "substep {max_substep}: {s:?}"
            );
        }
    }
}

/// A motor with back-EMF (`τ = τ₀ − c·ω`, here the paper's 85.6 N·m F1TENTH motor at half duty) is
/// integrated implicitly: the wheels lock onto the no-load speed without oscillating, and the car
/// settles at it.
#[test]
fn back_emf_motor_settles_at_its_no_load_speed() {
    let params = VehicleParams::f1tenth();
    let radius = params.wheels[0].radius;
    let (max_torque, top_speed, duty) = (85.6, 22.88, 0.5);
    let mut command = input(&params, 0.0, 0.0, 0.0);
    for w in &mut command.wheels {
        w.drive_torque = duty * max_torque;
        w.drive_damping = max_torque * radius / top_speed;
    }
    let no_load = duty * top_speed;
    let mut car = Vehicle::new(params).unwrap();
    for _ in 0..600 {
        car.step(&command, 0.01).unwrap();
        let tread = car.wheels()[0].spin * radius;
        assert!(
            tread <= no_load * 1.001,
            "tread speed {tread} overshoots {no_load}"
        );
    }
    let speed = car.state().forward_speed();
    assert!(
        (speed - no_load).abs() < 0.02 * no_load,
        "speed {speed}, no-load {no_load}"
    );
}

/// The cheap planar pose agrees with the one derived from the full state.
#[test]
fn pose2_matches_the_state() {
    let params = VehicleParams::f1tenth();
    let mut car = Vehicle::new(params.clone()).unwrap();
    car.set_forward_speed(2.0);
    for _ in 0..150 {
        car.step(&input(&params, 0.1, 0.0, 0.3), 0.01).unwrap();
        let (a, b) = (car.pose2(), car.state().pose2());
        assert!((a.x - b.x).abs() < 1e-12 && (a.y - b.y).abs() < 1e-12);
        assert!((a.yaw - b.yaw).abs() < 1e-12);
    }
}
