//! Helpers shared by the tests: a minimal powertrain and steering so the tests drive the model
//! with realistic per-wheel inputs without depending on the actuator crate.

use av_vehicle_dynamics::{VehicleInput, VehicleParams, WheelInput};

/// Ackermann front steer angles for a bicycle angle `delta` (positive left): the left wheel is the
/// inner one in a left turn.
pub fn ackermann(params: &VehicleParams, delta: f64) -> (f64, f64) {
    let l = params.wheelbase();
    let w = params.track_width();
    let t = delta.tan();
    let left = (2.0 * l * t / (2.0 * l - w * t)).atan();
    let right = (2.0 * l * t / (2.0 * l + w * t)).atan();
    (left, right)
}

/// All-wheel torque `torque` (split evenly), brake `brake` on every wheel, Ackermann steer `delta`.
pub fn input(params: &VehicleParams, torque: f64, brake: f64, delta: f64) -> VehicleInput {
    let (left, right) = ackermann(params, delta);
    let steer = [left, right, 0.0, 0.0];
    VehicleInput {
        wheels: std::array::from_fn(|i| WheelInput {
            drive_torque: torque / 4.0,
            drive_damping: 0.0,
            brake_torque: brake,
            steer_angle: steer[i],
        }),
    }
}
