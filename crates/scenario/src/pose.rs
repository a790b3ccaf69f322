//! Planar poses.

use nalgebra::{Isometry2, Point2, Vector2};

/// A pose in the ground plane: position, m, and heading (yaw), rad, counter-clockwise from +x.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Pose2 {
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// Heading, rad, counter-clockwise from +x (0 = facing +x).
    pub yaw: f64,
}

impl Pose2 {
    /// A pose from its position, m, and heading, rad.
    pub const fn new(x: f64, y: f64, yaw: f64) -> Self {
        Self { x, y, yaw }
    }

    /// The position as a point, m.
    pub fn position(&self) -> Point2<f64> {
        Point2::new(self.x, self.y)
    }

    /// The unit heading vector (the body's +x axis in the world frame).
    pub fn heading(&self) -> Vector2<f64> {
        Vector2::new(self.yaw.cos(), self.yaw.sin())
    }

    /// The unit vector to the body's left (its +y axis in the world frame).
    pub fn left(&self) -> Vector2<f64> {
        Vector2::new(-self.yaw.sin(), self.yaw.cos())
    }

    /// The rigid transform from the body frame to the world frame.
    pub fn isometry(&self) -> Isometry2<f64> {
        Isometry2::new(Vector2::new(self.x, self.y), self.yaw)
    }

    /// A body-frame point expressed in the world frame.
    pub fn transform_point(&self, body: Point2<f64>) -> Point2<f64> {
        self.position() + self.heading() * body.x + self.left() * body.y
    }

    /// True if every component is finite.
    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.yaw.is_finite()
    }
}

/// Wraps an angle, rad, into (-π, π].
pub fn wrap_angle(angle: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let mut a = angle.rem_euclid(TAU);
    if a > PI {
        a -= TAU;
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn body_left_is_world_plus_y_at_zero_yaw() {
        let p = Pose2::new(1.0, 2.0, 0.0);
        let q = p.transform_point(Point2::new(0.0, 1.0));
        assert_relative_eq!(q, Point2::new(1.0, 3.0));
        let r = Pose2::new(0.0, 0.0, std::f64::consts::FRAC_PI_2)
            .transform_point(Point2::new(1.0, 0.0));
        assert_relative_eq!(r, Point2::new(0.0, 1.0), epsilon = 1e-12);
    }

    #[test]
    fn wrap_is_in_half_open_interval() {
        use std::f64::consts::PI;
        assert_relative_eq!(wrap_angle(3.0 * PI), PI, epsilon = 1e-12);
        assert_relative_eq!(wrap_angle(-PI), PI, epsilon = 1e-12);
        assert_relative_eq!(wrap_angle(0.5), 0.5);
    }
}
