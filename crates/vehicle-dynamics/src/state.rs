//! The state every vehicle model reports, and the planar pose it is reset to.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// A pose in the ground plane: position of the vehicle frame's origin (the rear-axle centre) and
/// heading, the angle from world +x to the vehicle's +x, counter-clockwise (rad).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Pose2 {
    /// World x, m.
    pub x: f64,
    /// World y, m.
    pub y: f64,
    /// Heading (yaw), rad.
    pub yaw: f64,
}

impl Pose2 {
    /// A pose from its parts.
    pub const fn new(x: f64, y: f64, yaw: f64) -> Self {
        Self { x, y, yaw }
    }
}

/// What a vehicle model reports after a step: the rigid-body state of the vehicle frame and the
/// wheels' rotation, the true state that sensors turn into measurements.
///
/// All vectors are in the world frame (x east/forward at yaw 0, y left, z up).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct VehicleState {
    /// Pose of the vehicle frame (origin at the rear-axle centre at wheel-centre height) in the world.
    pub pose: Isometry3<f64>,
    /// Velocity of the vehicle frame's origin, world frame, m/s.
    pub linear_velocity: Vector3<f64>,
    /// Angular velocity of the vehicle body, world frame, rad/s.
    pub angular_velocity: Vector3<f64>,
    /// Coordinate acceleration of the vehicle frame's origin over the last step
    /// (`Δv / Δt`), world frame, m/s². Gravity is not included: an IMU adds it.
    pub linear_acceleration: Vector3<f64>,
    /// Angular acceleration of the vehicle body over the last step (`Δω / Δt`), world frame,
    /// rad/s².
    /// (Zero when read from a file written before the field existed.)
    #[cfg_attr(feature = "serde", serde(default))]
    pub angular_acceleration: Vector3<f64>,
    /// Accumulated rotation angle of each wheel about its axle, rad (positive rolling forward),
    /// in [`WheelId`](crate::WheelId) order.
    pub wheel_angle: [f64; 4],
    /// Spin rate of each wheel, rad/s (positive rolling forward).
    pub wheel_speed: [f64; 4],
    /// Simulated time since construction or reset, s.
    pub time: f64,
}

impl VehicleState {
    /// A state at rest at `pose`, with the vehicle frame at height `z`.
    pub fn at_rest(pose: Pose2, z: f64) -> Self {
        Self {
            pose: Isometry3::from_parts(
                Translation3::new(pose.x, pose.y, z),
                UnitQuaternion::from_euler_angles(0.0, 0.0, pose.yaw),
            ),
            linear_velocity: Vector3::zeros(),
            angular_velocity: Vector3::zeros(),
            linear_acceleration: Vector3::zeros(),
            angular_acceleration: Vector3::zeros(),
            wheel_angle: [0.0; 4],
            wheel_speed: [0.0; 4],
            time: 0.0,
        }
    }

    /// Forward speed: the velocity along the vehicle's x axis, m/s.
    pub fn forward_speed(&self) -> f64 {
        (self.pose.rotation.inverse() * self.linear_velocity).x
    }

    /// The velocity in the vehicle frame (x forward, y left, z up), m/s.
    pub fn body_velocity(&self) -> Vector3<f64> {
        self.pose.rotation.inverse() * self.linear_velocity
    }

    /// Heading: the yaw angle of the vehicle frame (the z-y-x Euler yaw), rad in (−π, π].
    pub fn yaw(&self) -> f64 {
        // The yaw of `euler_angles()` with one atan2 instead of three.
        let q = self.pose.rotation.quaternion();
        (2.0 * (q.w * q.k + q.i * q.j)).atan2(1.0 - 2.0 * (q.j * q.j + q.k * q.k))
    }

    /// The planar pose (x, y, yaw) of the vehicle frame.
    pub fn pose2(&self) -> Pose2 {
        let t = self.pose.translation.vector;
        Pose2::new(t.x, t.y, self.yaw())
    }
}
