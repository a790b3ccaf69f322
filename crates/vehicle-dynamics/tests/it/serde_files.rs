//! Parameter sets round-trip through TOML and JSON; bad files give errors that name the field.

use av_vehicle_dynamics::{Vehicle, VehicleModel, VehicleParams};

#[test]
fn presets_round_trip_through_toml_and_json() {
    for params in [VehicleParams::f1tenth(), VehicleParams::nigel()] {
        let text = toml::to_string(&params).unwrap();
        let back: VehicleParams = toml::from_str(&text).unwrap();
        assert_eq!(back, params);
        let json = serde_json::to_string_pretty(&params).unwrap();
        let back: VehicleParams = serde_json::from_str(&json).unwrap();
        assert_eq!(back, params);
    }
}

#[test]
fn an_edited_file_is_validated() {
    let text = toml::to_string(&VehicleParams::f1tenth()).unwrap();
    // A friction curve whose asymptote comes before its extremum is refused while parsing.
    let bad_curve = text.replacen("asymptote_slip = 0.25", "asymptote_slip = 0.05", 1);
    assert_ne!(bad_curve, text, "the TOML layout changed; update the test");
    let err = toml::from_str::<VehicleParams>(&bad_curve)
        .unwrap_err()
        .to_string();
    assert!(err.contains("asymptote_slip"), "{err}");
    // A negative mass parses, and the vehicle refuses it, naming the field.
    let mut params: VehicleParams = toml::from_str(&text).unwrap();
    params.wheels[1].mass = -0.1;
    let err = Vehicle::new(params).unwrap_err().to_string();
    assert!(err.contains("wheels[1].mass"), "{err}");
}

#[test]
fn a_state_saved_before_the_angular_acceleration_reads_as_zero() {
    use av_vehicle_dynamics::{VehicleInput, VehicleState, WheelInput};
    let mut car = Vehicle::new(VehicleParams::f1tenth()).unwrap();
    car.set_forward_speed(2.0);
    // Steer into a turn so that the state carries a non-zero angular acceleration.
    let input = VehicleInput {
        wheels: std::array::from_fn(|i| WheelInput {
            drive_torque: 0.0,
            drive_damping: 0.0,
            brake_torque: 0.0,
            steer_angle: if i < 2 { 0.3 } else { 0.0 },
        }),
    };
    for _ in 0..5 {
        car.step(&input, 0.01).unwrap();
    }
    let state = car.state();
    assert!(state.angular_acceleration.norm() > 0.1);
    let mut json = serde_json::to_value(state).unwrap();
    let kept: VehicleState = serde_json::from_value(json.clone()).unwrap();
    assert_eq!(kept.angular_acceleration, state.angular_acceleration);
    json.as_object_mut().unwrap().remove("angular_acceleration");
    let back: VehicleState = serde_json::from_value(json).unwrap();
    assert_eq!(back.angular_acceleration.norm(), 0.0);
    assert_eq!(back.linear_velocity, state.linear_velocity);
}
