//! The ground the wheels stand on.

use nalgebra::Vector3;

/// The ground under the vehicle: its height, its normal and its grip at a point of the plane.
///
/// One required method; the default normal is straight up and the default grip 1. Implement it
/// for a height field, an inclined plane or a low-grip patch.
pub trait Ground {
    /// Height of the ground surface at world `(x, y)`, m.
    fn height(&self, x: f64, y: f64) -> f64;

    /// Unit normal of the surface at `(x, y)` (pointing up, `z > 0`). Default: `+z`.
    fn normal(&self, _x: f64, _y: f64) -> Vector3<f64> {
        Vector3::z()
    }

    /// Multiplier of the tire friction at `(x, y)` (>= 0). Default: 1.
    fn friction_scale(&self, _x: f64, _y: f64) -> f64 {
        1.0
    }
}

/// The default ground: the plane `z = 0`, full grip.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct FlatGround;

impl Ground for FlatGround {
    #[inline]
    fn height(&self, _x: f64, _y: f64) -> f64 {
        0.0
    }
}

/// A plane `z = height + slope_x·x + slope_y·y`, with a uniform grip multiplier. The default is
/// flat ground at z = 0 with full grip (friction 1).
///
/// ```
/// use av_vehicle_dynamics::{Ground, InclinedPlane};
///
/// let ramp = InclinedPlane {
///     slope_x: 0.1,
///     ..InclinedPlane::default()
/// };
/// assert_eq!(ramp.height(2.0, 5.0), 0.2);
/// assert_eq!(ramp.friction_scale(2.0, 5.0), 1.0);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct InclinedPlane {
    /// Height at the origin, m.
    pub height: f64,
    /// Rise per metre along world x.
    pub slope_x: f64,
    /// Rise per metre along world y.
    pub slope_y: f64,
    /// Tire friction multiplier (>= 0).
    pub friction: f64,
}

impl Default for InclinedPlane {
    fn default() -> Self {
        Self {
            height: 0.0,
            slope_x: 0.0,
            slope_y: 0.0,
            friction: 1.0,
        }
    }
}

impl Ground for InclinedPlane {
    fn height(&self, x: f64, y: f64) -> f64 {
        self.height + self.slope_x * x + self.slope_y * y
    }

    fn normal(&self, _x: f64, _y: f64) -> Vector3<f64> {
        Vector3::new(-self.slope_x, -self.slope_y, 1.0).normalize()
    }

    fn friction_scale(&self, _x: f64, _y: f64) -> f64 {
        self.friction
    }
}

impl<G: Ground + ?Sized> Ground for &G {
    fn height(&self, x: f64, y: f64) -> f64 {
        (**self).height(x, y)
    }
    fn normal(&self, x: f64, y: f64) -> Vector3<f64> {
        (**self).normal(x, y)
    }
    fn friction_scale(&self, x: f64, y: f64) -> f64 {
        (**self).friction_scale(x, y)
    }
}
