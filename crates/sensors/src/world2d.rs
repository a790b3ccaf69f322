//! [`RayCast2d`] for parry2d shapes, and a world of several shapes.

use nalgebra::{Isometry2, Point2, Vector2};
use parry2d_f64::query::{Ray, RayCast};
use parry2d_f64::shape::{Ball, Compound, ConvexPolygon, Cuboid, Polyline, Segment, SharedShape};

use crate::error::SensorError;
use crate::raycast::RayCast2d;

/// Casts against a parry shape in its local frame, solid (a ray from inside reads 0).
fn cast_local<S: RayCast + ?Sized>(
    shape: &S,
    origin: Point2<f64>,
    direction: Vector2<f64>,
    max_range: f64,
) -> Option<f64> {
    shape.cast_local_ray(&Ray::new(origin, direction), max_range, true)
}

macro_rules! ray_cast_2d_for_parry_shapes {
    ($($shape:ty: $what:literal),* $(,)?) => {$(
        #[doc = concat!("Ray casts against ", $what, " in its own frame (it is the world frame here; ")]
        #[doc = "place it elsewhere with [`World2d`]). Solid: a ray from inside reads 0."]
        impl RayCast2d for $shape {
            fn cast_ray(
                &self,
                origin: Point2<f64>,
                direction: Vector2<f64>,
                max_range: f64,
            ) -> Option<f64> {
                cast_local(self, origin, direction, max_range)
            }
        }
    )*};
}

ray_cast_2d_for_parry_shapes!(
    Polyline: "a polyline (track walls), through its BVH",
    Cuboid: "a box centred at the origin (another car)",
    Ball: "a disc centred at the origin",
    Segment: "a segment",
    ConvexPolygon: "a convex polygon",
    Compound: "a compound shape, through its BVH",
);

/// The boundary of a shape as a thin wall: a ray from inside travels to the boundary instead of
/// reading 0, so `Boundary(Ball::new(5.0))` is a circular room and `Boundary(Cuboid::new(..))` a
/// rectangular one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Boundary<S>(pub S);

impl<S: RayCast> RayCast2d for Boundary<S> {
    fn cast_ray(
        &self,
        origin: Point2<f64>,
        direction: Vector2<f64>,
        max_range: f64,
    ) -> Option<f64> {
        // Cast unbounded and filter: parry 0.25's non-solid box cast from inside clamps an exit
        // beyond `max_range` to `max_range` instead of reporting a miss.
        self.0
            .cast_local_ray(&Ray::new(origin, direction), f64::MAX, false)
            .filter(|&distance| distance <= max_range)
    }
}

/// Every element casts; the nearest hit wins.
impl<T: RayCast2d> RayCast2d for [T] {
    fn cast_ray(
        &self,
        origin: Point2<f64>,
        direction: Vector2<f64>,
        max_range: f64,
    ) -> Option<f64> {
        nearest(self.iter(), origin, direction, max_range)
    }
}

/// Every element casts; the nearest hit wins.
impl<T: RayCast2d> RayCast2d for Vec<T> {
    fn cast_ray(
        &self,
        origin: Point2<f64>,
        direction: Vector2<f64>,
        max_range: f64,
    ) -> Option<f64> {
        self.as_slice().cast_ray(origin, direction, max_range)
    }
}

/// Both worlds cast; the nearer hit wins (walls from one source, cars from another).
impl<A: RayCast2d, B: RayCast2d> RayCast2d for (A, B) {
    fn cast_ray(
        &self,
        origin: Point2<f64>,
        direction: Vector2<f64>,
        max_range: f64,
    ) -> Option<f64> {
        let first = self.0.cast_ray(origin, direction, max_range);
        let limit = first.unwrap_or(max_range);
        match self.1.cast_ray(origin, direction, limit) {
            Some(second) if first.is_none_or(|f| second < f) => Some(second),
            _ => first,
        }
    }
}

fn nearest<'a, T: RayCast2d + 'a>(
    items: impl Iterator<Item = &'a T>,
    origin: Point2<f64>,
    direction: Vector2<f64>,
    max_range: f64,
) -> Option<f64> {
    let mut best: Option<f64> = None;
    for item in items {
        let limit = best.unwrap_or(max_range);
        if let Some(distance) = item.cast_ray(origin, direction, limit)
            && best.is_none_or(|b| distance < b)
        {
            best = Some(distance);
        }
    }
    best
}

/// A world of parry2d shapes, each at its own pose (world frame): walls as polylines, other cars as
/// boxes that move with [`World2d::set_pose`].
#[derive(Clone, Default)]
pub struct World2d {
    objects: Vec<(Isometry2<f64>, SharedShape)>,
}

impl std::fmt::Debug for World2d {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("World2d")
            .field("objects", &self.objects.len())
            .finish()
    }
}

impl World2d {
    /// An empty world (every ray misses).
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds `shape` at `pose` and returns its index.
    pub fn add(&mut self, pose: Isometry2<f64>, shape: SharedShape) -> usize {
        self.objects.push((pose, shape));
        self.objects.len() - 1
    }

    /// Adds a car-sized box, `length` × `width` m, centred at `pose` (x along the car), and returns
    /// its index.
    pub fn add_box(&mut self, pose: Isometry2<f64>, length: f64, width: f64) -> usize {
        self.add(pose, SharedShape::cuboid(0.5 * length, 0.5 * width))
    }

    /// Adds an open or closed polyline through `points` (closed: the last point joins the first),
    /// at the identity pose, and returns its index.
    ///
    /// # Errors
    /// As [`checked_polyline`]; nothing is added then.
    pub fn add_polyline(
        &mut self,
        points: Vec<Point2<f64>>,
        closed: bool,
    ) -> Result<usize, SensorError> {
        let polyline = checked_polyline(points, closed)?;
        Ok(self.add(Isometry2::identity(), SharedShape::new(polyline)))
    }

    /// Moves object `index` to `pose`; returns false (and changes nothing) if there is no such
    /// object.
    pub fn set_pose(&mut self, index: usize, pose: Isometry2<f64>) -> bool {
        match self.objects.get_mut(index) {
            Some(object) => {
                object.0 = pose;
                true
            }
            None => false,
        }
    }

    /// The objects and their poses.
    pub fn objects(&self) -> &[(Isometry2<f64>, SharedShape)] {
        &self.objects
    }

    /// The number of objects.
    pub fn len(&self) -> usize {
        self.objects.len()
    }

    /// Whether the world has no objects.
    pub fn is_empty(&self) -> bool {
        self.objects.is_empty()
    }
}

impl RayCast2d for World2d {
    fn cast_ray(
        &self,
        origin: Point2<f64>,
        direction: Vector2<f64>,
        max_range: f64,
    ) -> Option<f64> {
        let ray = Ray::new(origin, direction);
        let mut best: Option<f64> = None;
        for (pose, shape) in &self.objects {
            let limit = best.unwrap_or(max_range);
            if let Some(distance) = shape.cast_ray(pose, &ray, limit, true)
                && best.is_none_or(|b| distance < b)
            {
                best = Some(distance);
            }
        }
        best
    }
}

/// A parry polyline through `points` (closed: the last point joins the first), checked so that
/// parry can build its tree: parry's binned build divides by the spread of the segments and
/// indexes out of bounds on a polyline under about 1e-300 m.
///
/// # Errors
/// [`SensorError::DegeneratePolyline`] for fewer than 2 points (3 closed), a non-finite point,
/// or points all within a micrometre of each other in x and y.
pub fn checked_polyline(points: Vec<Point2<f64>>, closed: bool) -> Result<Polyline, SensorError> {
    let degenerate = SensorError::DegeneratePolyline {
        points: points.len(),
    };
    let fewest = if closed { 3 } else { 2 };
    if points.len() < fewest || points.iter().any(|p| !(p.x.is_finite() && p.y.is_finite())) {
        return Err(degenerate);
    }
    let (lo, hi) = points.iter().fold(
        (
            Point2::new(f64::INFINITY, f64::INFINITY),
            Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
        ),
        |(lo, hi), p| (lo.inf(p), hi.sup(p)),
    );
    if (hi - lo).max() < 1e-6 {
        return Err(degenerate);
    }
    let count = points.len() as u32;
    let mut indices: Vec<[u32; 2]> = (1..count).map(|i| [i - 1, i]).collect();
    if closed {
        indices.push([count - 1, 0]);
    }
    Ok(Polyline::new(points, Some(indices)))
}
