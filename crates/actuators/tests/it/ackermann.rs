use av_actuators::{SteeringParams, ackermann};
use proptest::prelude::*;

const F1TENTH: SteeringParams = SteeringParams::f1tenth();
const NIGEL: SteeringParams = SteeringParams::nigel();

/// The y coordinate where a front wheel's axle line (through the wheel centre (l, y_wheel),
/// perpendicular to its heading δ) crosses the rear-axle line x = 0: y_wheel + l / tan δ.
fn axle_meets_rear_axle(wheelbase: f64, y_wheel: f64, delta: f64) -> f64 {
    y_wheel + wheelbase / delta.tan()
}

fn check_identity(params: SteeringParams, delta: f64) {
    let angles = ackermann(delta, params.wheelbase, params.track_width);
    let half_track = 0.5 * params.track_width;
    let left = axle_meets_rear_axle(params.wheelbase, half_track, angles.left);
    let right = axle_meets_rear_axle(params.wheelbase, -half_track, angles.right);
    let centre = params.wheelbase / delta.tan();
    assert!(
        (left - right).abs() < 1e-9,
        "δ = {delta}: {left} vs {right}"
    );
    assert!(
        (left - centre).abs() < 1e-9,
        "δ = {delta}: {left} vs {centre}"
    );
}

#[test]
fn both_axles_meet_on_the_rear_axle_line_at_known_angles() {
    for params in [F1TENTH, NIGEL] {
        for delta in [0.05, 0.1, 0.25, 0.4, 0.5236, -0.05, -0.3, -0.5236] {
            check_identity(params, delta);
        }
    }
}

#[test]
fn full_lock_on_the_f1tenth_matches_a_hand_computation() {
    // tan(0.5236) = 0.577352; 2l = 0.648; w·tanδ = 0.136255:
    // δ_l = atan(0.37412 / 0.51174) = 0.63128, δ_r = atan(0.37412 / 0.78426) = 0.44511.
    let angles = ackermann(0.5236, 0.324, 0.236);
    assert!((angles.left - 0.631_28).abs() < 1e-4, "{}", angles.left);
    assert!((angles.right - 0.445_11).abs() < 1e-4, "{}", angles.right);
}

proptest! {
    #[test]
    fn inner_wheel_turns_more_than_outer(delta in 1e-6f64..0.5236) {
        let left_turn = ackermann(delta, F1TENTH.wheelbase, F1TENTH.track_width);
        prop_assert!(left_turn.left > delta && delta > left_turn.right && left_turn.right > 0.0);
        let right_turn = ackermann(-delta, F1TENTH.wheelbase, F1TENTH.track_width);
        prop_assert!(right_turn.right < -delta && -delta < right_turn.left && right_turn.left < 0.0);
    }

    #[test]
    fn mirror_symmetry(delta in -0.5236f64..0.5236) {
        let a = ackermann(delta, NIGEL.wheelbase, NIGEL.track_width);
        let b = ackermann(-delta, NIGEL.wheelbase, NIGEL.track_width);
        prop_assert_eq!(a.left, -b.right);
        prop_assert_eq!(a.right, -b.left);
    }

    #[test]
    fn kinematic_identity_within_1e_9(delta in prop_oneof![0.01f64..0.5236, -0.5236f64..-0.01]) {
        check_identity(F1TENTH, delta);
        check_identity(NIGEL, delta);
    }
}
