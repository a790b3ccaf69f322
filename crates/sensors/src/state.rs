//! The true state of a rigid body, as the sensors observe it.

use nalgebra::{Isometry3, Vector3};

/// The true kinematic state of the vehicle body, all in the world frame (x, y in the ground plane,
/// z up), with the pose of the vehicle frame (origin at the rear-axle centre, x forward, y left,
/// z up).
///
/// A plain type so that this crate stands alone; the vehicle model exposes the same fields.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct BodyState {
    /// ^wT_v: the vehicle frame in the world frame (rotation and translation, m).
    pub pose: Isometry3<f64>,
    /// Velocity of the vehicle-frame origin, world frame, m/s.
    pub linear_velocity: Vector3<f64>,
    /// Angular velocity of the body, world frame, rad/s.
    pub angular_velocity: Vector3<f64>,
    /// Coordinate acceleration of the vehicle-frame origin (d²x/dt², no gravity), world frame, m/s².
    pub linear_acceleration: Vector3<f64>,
    /// Angular acceleration of the body (dω/dt), world frame, rad/s².
    /// (Zero when read from a file written before the field existed.)
    #[cfg_attr(feature = "serde", serde(default))]
    pub angular_acceleration: Vector3<f64>,
}

impl BodyState {
    /// A body at rest at `pose`.
    pub fn at_rest(pose: Isometry3<f64>) -> Self {
        BodyState {
            pose,
            linear_velocity: Vector3::zeros(),
            angular_velocity: Vector3::zeros(),
            linear_acceleration: Vector3::zeros(),
            angular_acceleration: Vector3::zeros(),
        }
    }

    /// A body at rest on the ground plane at (x, y) with heading `yaw` (rad, counter-clockwise from
    /// the world x axis).
    pub fn planar(x: f64, y: f64, yaw: f64) -> Self {
        Self::at_rest(Isometry3::new(
            Vector3::new(x, y, 0.0),
            Vector3::new(0.0, 0.0, yaw),
        ))
    }

    /// Whether every field is finite.
    pub fn is_finite(&self) -> bool {
        let pose = self.pose.translation.vector.iter().all(|v| v.is_finite())
            && self.pose.rotation.coords.iter().all(|v| v.is_finite());
        pose && [
            self.linear_velocity,
            self.angular_velocity,
            self.linear_acceleration,
            self.angular_acceleration,
        ]
        .iter()
        .all(|v| v.iter().all(|c| c.is_finite()))
    }
}

impl Default for BodyState {
    /// At rest at the world origin.
    fn default() -> Self {
        Self::at_rest(Isometry3::identity())
    }
}
