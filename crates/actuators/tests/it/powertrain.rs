use av_actuators::{
    Actuator, CommandError, DriveLayout, DriveParams, Powertrain, PowertrainCommand,
    SteeringActuator, SteeringParams,
};
use proptest::prelude::*;

#[test]
fn powertrain_fills_every_wheel_of_the_vehicle_input() {
    let mut powertrain = Powertrain::nigel();
    let input = powertrain.hold(
        PowertrainCommand {
            throttle: 1.0,
            steer: -1.0,
            forward_speed: 0.1,
        },
        0.01,
        50,
    );
    let [fl, fr, rl, rr] = input.wheels;
    // Rear-wheel drive, no idle brake while driving.
    assert_eq!([fl.drive_torque, fr.drive_torque], [0.0, 0.0]);
    assert_eq!([rl.drive_torque, rr.drive_torque], [2.352, 2.352]);
    assert!(input.wheels.iter().all(|w| w.brake_torque == 0.0));
    // Right turn at full lock: the right wheel is inner; the rear wheels are straight.
    assert!(fr.steer_angle < fl.steer_angle && fl.steer_angle < 0.0);
    assert_eq!([rl.steer_angle, rr.steer_angle], [0.0, 0.0]);
    assert!((input.front_steer() + 0.5236).abs() < 0.05);
}

#[test]
fn releasing_the_throttle_brakes_all_four_wheels() {
    let mut powertrain = Powertrain::f1tenth();
    let input = powertrain.step(PowertrainCommand::default(), 0.01);
    assert!(input.wheels.iter().all(|w| w.brake_torque == 85.6));
    assert!(input.wheels.iter().all(|w| w.drive_torque == 0.0));
}

#[test]
fn documented_torque_preset_is_the_original_428() {
    let params = DriveParams::f1tenth_documented();
    assert_eq!(params.max_torque, 428.0);
    assert_eq!(params.layout, DriveLayout::AllWheel);
}

#[test]
fn steering_step_reaches_its_target_after_distance_over_rate() {
    let mut steering = SteeringActuator::new(SteeringParams::f1tenth()).unwrap();
    // From -full lock to +full lock: 1.0472 rad at 3.2 rad/s = 0.32725 s.
    steering.hold(-1.0, 0.01, 100);
    let dt = 1e-3;
    let mut steps = 0;
    while steering.angle() < 0.5236 && steps < 10_000 {
        steering.step(1.0, dt);
        steps += 1;
    }
    assert_eq!(steps, (1.0472f64 / 3.2 / dt).ceil() as usize);
}

#[test]
fn strict_step_reports_which_command_was_bad() {
    let mut powertrain = Powertrain::f1tenth();
    let err = powertrain
        .try_step(
            PowertrainCommand {
                throttle: 0.0,
                steer: 2.0,
                forward_speed: 0.0,
            },
            0.01,
        )
        .unwrap_err();
    assert_eq!(
        err,
        CommandError::OutOfRange {
            name: "steer",
            value: 2.0
        }
    );
    assert!(err.to_string().contains("steer"));
}

proptest! {
    #[test]
    fn any_command_gives_finite_bounded_outputs(
        throttle in prop_oneof![any::<f64>(), -2.0f64..2.0],
        steer in prop_oneof![any::<f64>(), -2.0f64..2.0],
        forward_speed in any::<f64>(),
        dt in prop_oneof![any::<f64>(), 0.0f64..0.1],
    ) {
        let mut powertrain = Powertrain::f1tenth();
        for _ in 0..3 {
            let input = powertrain.step(PowertrainCommand { throttle, steer, forward_speed }, dt);
            for wheel in input.wheels {
                prop_assert!(wheel.drive_torque.is_finite() && wheel.drive_torque.abs() <= 85.6);
                prop_assert!(wheel.brake_torque.is_finite() && wheel.brake_torque >= 0.0);
                prop_assert!(wheel.steer_angle.is_finite() && wheel.steer_angle.abs() < 1.0);
            }
        }
    }
}

/// A saved powertrain reads back as it was; a saved one edited out of its limits does not.
#[cfg(feature = "serde")]
#[test]
fn saved_actuators_are_checked_as_they_are_read_back() {
    let mut powertrain = Powertrain::f1tenth();
    powertrain.hold(
        PowertrainCommand {
            throttle: 0.6,
            steer: 0.5,
            forward_speed: 1.0,
        },
        0.01,
        5,
    );
    let saved = serde_json::to_value(&powertrain).unwrap();
    let back: Powertrain = serde_json::from_value(saved.clone()).unwrap();
    assert_eq!(back, powertrain);
    let edited = |path: &[&str], value: f64| {
        let mut v = saved.clone();
        let mut at = &mut v;
        for key in path {
            at = &mut at[*key];
        }
        *at = serde_json::json!(value);
        serde_json::from_value::<Powertrain>(v)
            .unwrap_err()
            .to_string()
    };
    let e = edited(&["drive", "params", "top_speed"], 0.0);
    assert!(e.contains("top_speed"), "{e}");
    let e = edited(&["drive", "torque"], 1e6);
    assert!(e.contains("torque") && e.contains("85.6"), "{e}");
    let e = edited(&["steering", "angle"], 2.0);
    assert!(e.contains("angle"), "{e}");
    let e = edited(&["steering", "params", "max_angle"], 1.56);
    assert!(e.contains("Ackermann"), "{e}");
}
