//! The world as a 2D LIDAR sees it: anything that can answer a ray cast.

use nalgebra::{Point2, Vector2};

/// A 2D world that answers ray casts, in the world frame (metres, x/y in the ground plane).
///
/// Implemented in this crate for parry2d shapes, and by `av-scenario` for occupancy-grid
/// distance fields; a LIDAR scan is a sequence of calls to [`RayCast2d::cast_ray`].
pub trait RayCast2d {
    /// The distance, m, from `origin` along the unit vector `direction` to the first surface hit,
    /// if one is hit at a distance `<= max_range`; `None` otherwise.
    ///
    /// An origin inside a solid returns `Some(0.0)`. A direction that is zero or not finite is
    /// outside the contract; the grid walkers ([`SegmentGrid`](crate::SegmentGrid) and
    /// av-scenario's distance field) return `None` for it rather than walk for ever.
    fn cast_ray(&self, origin: Point2<f64>, direction: Vector2<f64>, max_range: f64)
    -> Option<f64>;
}

impl<T: RayCast2d + ?Sized> RayCast2d for &T {
    fn cast_ray(
        &self,
        origin: Point2<f64>,
        direction: Vector2<f64>,
        max_range: f64,
    ) -> Option<f64> {
        (**self).cast_ray(origin, direction, max_range)
    }
}
