//! Closed paths and along-track (Frenet) coordinates.
//!
//! A [`ClosedPath`] is a closed polyline with cumulative arc length `s` (m, from its first vertex,
//! increasing in the racing direction). Projection gives progress `s ∈ [0, L)` and lateral offset
//! `d`, m, **positive to the left** of the direction of travel (y left, as in the vehicle frame).
//! Projection uses the polyline's BVH (parry2d), so it is O(log n).

use nalgebra::{Point2, Vector2};
use parry2d_f64::shape::{CompositeShapeRef, Polyline, SegmentPointLocation};

use crate::pose::Pose2;

/// Why a path could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PathError {
    /// Fewer than 3 distinct points.
    #[error("a closed path needs at least 3 distinct points, got {0}")]
    TooFewPoints(usize),
    /// A coordinate is NaN or infinite.
    #[error("point {0} is not finite")]
    NotFinite(usize),
    /// A spacing or length parameter is not positive and finite.
    #[error("{name} must be positive and finite, got {value}")]
    BadParameter {
        /// The parameter.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// A resampling spacing so fine that the path would hold more than
    /// [`ClosedPath::MAX_RESAMPLED_POINTS`] points.
    #[error("a spacing of {spacing} m along {length} m gives more than {max} points")]
    TooManyPoints {
        /// The spacing asked for, m.
        spacing: f64,
        /// The path's length, m.
        length: f64,
        /// The most points a resampled path may hold.
        max: usize,
    },
}

/// Along-track coordinates of a point.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Frenet {
    /// Progress along the path, m, in [0, length).
    pub s: f64,
    /// Signed lateral offset, m: positive left of the direction of travel.
    pub d: f64,
    /// Index of the segment the point projects onto.
    pub segment: usize,
}

/// A closed polyline with arc length.
#[derive(Clone)]
pub struct ClosedPath {
    points: Vec<Point2<f64>>,
    /// cumulative[i] = arc length at vertex i; cumulative[n] = total length.
    cumulative: Vec<f64>,
    polyline: Polyline,
}

impl std::fmt::Debug for ClosedPath {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClosedPath")
            .field("points", &self.points.len())
            .field("length", &self.length())
            .finish()
    }
}

impl ClosedPath {
    /// A closed path through `points` (the last connects back to the first). A last point equal
    /// to the first (as in raceline CSVs) and consecutive duplicates are dropped.
    pub fn new(points: Vec<Point2<f64>>) -> Result<Self, PathError> {
        if let Some(i) = points
            .iter()
            .position(|p| !(p.x.is_finite() && p.y.is_finite()))
        {
            return Err(PathError::NotFinite(i));
        }
        let mut pts: Vec<Point2<f64>> = Vec::with_capacity(points.len());
        for p in points {
            if pts.last().is_none_or(|q| (p - q).norm() > 1e-9) {
                pts.push(p);
            }
        }
        while pts.len() > 1 && (pts[0] - pts[pts.len() - 1]).norm() <= 1e-9 {
            pts.pop();
        }
        if pts.len() < 3 {
            return Err(PathError::TooFewPoints(pts.len()));
        }
        let n = pts.len();
        let mut cumulative = Vec::with_capacity(n + 1);
        let mut s = 0.0;
        cumulative.push(0.0);
        for i in 0..n {
            s += (pts[(i + 1) % n] - pts[i]).norm();
            cumulative.push(s);
        }
        let indices = (0..n as u32).map(|i| [i, (i + 1) % n as u32]).collect();
        let polyline = Polyline::new(pts.clone(), Some(indices));
        Ok(Self {
            points: pts,
            cumulative,
            polyline,
        })
    }

    /// The vertices.
    pub fn points(&self) -> &[Point2<f64>] {
        &self.points
    }

    /// Number of vertices (= segments).
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Never true (a path has at least 3 vertices); for API symmetry with `len`.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Total length, m.
    pub fn length(&self) -> f64 {
        self.cumulative[self.points.len()]
    }

    /// Arc length, m, at vertex `i`.
    pub fn s_at_vertex(&self, i: usize) -> f64 {
        self.cumulative[i.min(self.points.len())]
    }

    /// The parry polyline (closed) for geometric queries.
    pub fn polyline(&self) -> &Polyline {
        &self.polyline
    }

    /// Wraps an arc length into [0, length).
    pub fn wrap_s(&self, s: f64) -> f64 {
        let l = self.length();
        let w = s.rem_euclid(l);
        if w >= l { 0.0 } else { w }
    }

    /// Signed difference `b - a` of two arc lengths, wrapped into (-L/2, L/2].
    pub fn delta_s(&self, a: f64, b: f64) -> f64 {
        let l = self.length();
        let mut d = (b - a).rem_euclid(l);
        if d > 0.5 * l {
            d -= l;
        }
        d
    }

    /// The segment holding arc length `s` (wrapped) and the fraction along it. A NaN `s` (either
    /// sign: `total_cmp` puts a negative NaN before every length) gives segment 0 or the last
    /// with a NaN fraction: a NaN point, not a panic.
    fn locate(&self, s: f64) -> (usize, f64) {
        let s = self.wrap_s(s);
        let i = match self.cumulative.binary_search_by(|c| c.total_cmp(&s)) {
            Ok(i) => i,
            Err(i) => i.saturating_sub(1),
        }
        .min(self.points.len() - 1);
        let seg_len = self.cumulative[i + 1] - self.cumulative[i];
        let t = if seg_len > 0.0 {
            (s - self.cumulative[i]) / seg_len
        } else {
            0.0
        };
        (i, t)
    }

    /// The point at arc length `s` (wrapped).
    pub fn point_at(&self, s: f64) -> Point2<f64> {
        let (i, t) = self.locate(s);
        let a = self.points[i];
        let b = self.points[(i + 1) % self.points.len()];
        a + (b - a) * t
    }

    /// The unit tangent (direction of travel) at arc length `s`.
    pub fn tangent_at(&self, s: f64) -> Vector2<f64> {
        let (i, _) = self.locate(s);
        self.segment_direction(i)
    }

    fn segment_direction(&self, i: usize) -> Vector2<f64> {
        let n = self.points.len();
        let d = self.points[(i + 1) % n] - self.points[i % n];
        d / d.norm()
    }

    /// The pose on the path at `s`, heading along the direction of travel, offset `d` m to the left.
    pub fn pose_at(&self, s: f64, d: f64) -> Pose2 {
        let p = self.point_at(s);
        let t = self.tangent_at(s);
        let left = Vector2::new(-t.y, t.x);
        let q = p + left * d;
        Pose2::new(q.x, q.y, t.y.atan2(t.x))
    }

    /// Along-track coordinates of `p` (global nearest point). A non-finite `p` gives `d = NaN`.
    pub fn project(&self, p: Point2<f64>) -> Frenet {
        let Some((seg, (proj, loc))) = CompositeShapeRef(&self.polyline)
            .project_local_point_and_get_location(&p, f64::MAX, false)
        else {
            return Frenet {
                s: 0.0,
                d: f64::NAN,
                segment: 0,
            };
        };
        let seg = seg as usize;
        let n = self.points.len();
        let (t, tangent) = match loc {
            SegmentPointLocation::OnEdge([_, w1]) => (w1, self.segment_direction(seg)),
            SegmentPointLocation::OnVertex(v) => {
                // At a vertex, the side is decided by the bisector of the two segments meeting there.
                let vertex = (seg + v as usize) % n;
                let b =
                    self.segment_direction((vertex + n - 1) % n) + self.segment_direction(vertex);
                let tangent = if b.norm() > 1e-12 {
                    b.normalize()
                } else {
                    self.segment_direction(vertex)
                };
                (f64::from(v), tangent)
            }
        };
        let s = self
            .wrap_s(self.cumulative[seg] + t * (self.cumulative[seg + 1] - self.cumulative[seg]));
        let offset = p - proj.point;
        let cross = tangent.x * offset.y - tangent.y * offset.x;
        let d = offset
            .norm()
            .copysign(if cross == 0.0 { 1.0 } else { cross });
        Frenet { s, d, segment: seg }
    }

    /// Signed area, m² (positive if the path runs counter-clockwise).
    pub fn signed_area(&self) -> f64 {
        let n = self.points.len();
        0.5 * (0..n)
            .map(|i| {
                let (a, b) = (self.points[i], self.points[(i + 1) % n]);
                a.x * b.y - b.x * a.y
            })
            .sum::<f64>()
    }

    /// The same loop traversed the other way, starting at the same point.
    pub fn reversed(&self) -> Self {
        let mut pts = self.points.clone();
        pts[1..].reverse();
        Self::new(pts).unwrap_or_else(|_| self.clone())
    }

    /// The same loop starting at arc length `s` (a vertex is inserted there).
    pub fn starting_at(&self, s: f64) -> Self {
        let (i, t) = self.locate(s);
        let n = self.points.len();
        let mut pts = Vec::with_capacity(n + 1);
        pts.push(self.point_at(s));
        for k in 1..=n {
            let v = (i + k) % n;
            if k == n && t <= 1e-9 {
                break;
            }
            pts.push(self.points[v]);
        }
        Self::new(pts).unwrap_or_else(|_| self.clone())
    }

    /// The most points [`ClosedPath::resampled`] builds: 1 mm apart along 10 km.
    pub const MAX_RESAMPLED_POINTS: usize = 10_000_000;

    /// Points evenly spaced by arc length, about `spacing` m apart (an integer number per lap).
    ///
    /// # Errors
    /// [`PathError::BadParameter`] for a spacing that is not positive and finite,
    /// [`PathError::TooManyPoints`] for one that would give more than
    /// [`ClosedPath::MAX_RESAMPLED_POINTS`] points.
    pub fn resampled(&self, spacing: f64) -> Result<Self, PathError> {
        if !(spacing.is_finite() && spacing > 0.0) {
            return Err(PathError::BadParameter {
                name: "spacing",
                value: spacing,
            });
        }
        let points = (self.length() / spacing).round();
        if points > Self::MAX_RESAMPLED_POINTS as f64 {
            return Err(PathError::TooManyPoints {
                spacing,
                length: self.length(),
                max: Self::MAX_RESAMPLED_POINTS,
            });
        }
        let count = (points as usize).max(3);
        let step = self.length() / count as f64;
        Self::new((0..count).map(|k| self.point_at(k as f64 * step)).collect())
    }

    /// Taubin λ|μ smoothing (λ = 0.5, μ = −0.53): `passes` pairs of Laplacian steps
    /// `p ← p + k·(mean of neighbours − p)`, the second inflating back what the first shrank, so
    /// the cell staircase goes while bends keep their radius. Use on evenly sampled paths.
    pub fn smoothed(&self, passes: usize) -> Self {
        let n = self.points.len();
        let mut pts = self.points.clone();
        let mut tmp = pts.clone();
        for _ in 0..passes {
            for k in [0.5, -0.53] {
                for i in 0..n {
                    let a = pts[(i + n - 1) % n];
                    let b = pts[(i + 1) % n];
                    let mid = Point2::from((a.coords + b.coords) * 0.5);
                    tmp[i] = pts[i] + (mid - pts[i]) * k;
                }
                std::mem::swap(&mut pts, &mut tmp);
            }
        }
        Self::new(pts).unwrap_or_else(|_| self.clone())
    }

    /// Curvature, 1/m, at vertex `i` (Menger curvature of it and its neighbours; positive = left).
    pub fn curvature_at_vertex(&self, i: usize) -> f64 {
        let n = self.points.len();
        let (a, b, c) = (
            self.points[(i + n - 1) % n],
            self.points[i % n],
            self.points[(i + 1) % n],
        );
        let (ab, bc, ca) = (b - a, c - b, a - c);
        let cross = ab.x * bc.y - ab.y * bc.x;
        let denom = ab.norm() * bc.norm() * ca.norm();
        if denom > 0.0 {
            2.0 * cross / denom
        } else {
            0.0
        }
    }
}

/// Follows a car's progress along a path across steps, unwrapping laps: the along-track distance
/// driven (negative when driving backwards). Not a lap counter: see [`crate::LapCounter`].
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct ProgressTracker {
    last_s: f64,
    total: f64,
}

impl ProgressTracker {
    /// Starts at the projection of `p`.
    pub fn new(path: &ClosedPath, p: Point2<f64>) -> Self {
        Self {
            last_s: path.project(p).s,
            total: 0.0,
        }
    }

    /// Moves to `p`; returns the progress made since the last update, m (wrapped: assumes less
    /// than half a lap per step).
    pub fn update(&mut self, path: &ClosedPath, p: Point2<f64>) -> f64 {
        let s = path.project(p).s;
        let ds = path.delta_s(self.last_s, s);
        self.last_s = s;
        self.total += ds;
        ds
    }

    /// Distance driven along the path since the start, m.
    pub fn total(&self) -> f64 {
        self.total
    }

    /// The last projected progress, m, in [0, length).
    pub fn s(&self) -> f64 {
        self.last_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn circle(r: f64, n: usize) -> ClosedPath {
        ClosedPath::new(
            (0..n)
                .map(|k| {
                    let a = k as f64 * std::f64::consts::TAU / n as f64;
                    Point2::new(r * a.cos(), r * a.sin())
                })
                .collect(),
        )
        .unwrap()
    }

    #[test]
    fn a_spacing_too_fine_to_hold_is_an_error_not_an_allocation() {
        let c = circle(2.0, 16);
        let length = c.length();
        for spacing in [1e-300, 1e-9] {
            assert_eq!(
                c.resampled(spacing).err(),
                Some(PathError::TooManyPoints {
                    spacing,
                    length,
                    max: ClosedPath::MAX_RESAMPLED_POINTS
                })
            );
        }
        // 10 µm along the 12.5 m polygon is within the cap.
        let fine = c.resampled(1e-5).unwrap();
        assert_eq!(fine.points().len(), (length / 1e-5).round() as usize);
    }

    #[test]
    fn a_nan_arc_length_gives_a_nan_point_not_a_panic() {
        let c = circle(2.0, 16);
        for s in [f64::NAN, -f64::NAN, f64::INFINITY] {
            assert!(c.point_at(s).x.is_nan(), "{s}");
            assert!(c.pose_at(s, 0.1).x.is_nan(), "{s}");
        }
        // A negative NaN sorts before every length: segment 0, whose tangent is the start's (the
        // old `i - 1` panicked in debug builds and wrapped round to the last segment in release).
        assert_eq!(c.tangent_at(-f64::NAN), c.tangent_at(0.0));
        assert_eq!(c.tangent_at(f64::NAN), c.tangent_at(c.length() - 1e-9));
    }

    #[test]
    fn square_lengths_and_projection() {
        let sq = ClosedPath::new(vec![
            Point2::new(0.0, 0.0),
            Point2::new(1.0, 0.0),
            Point2::new(1.0, 1.0),
            Point2::new(0.0, 1.0),
            Point2::new(0.0, 0.0),
        ])
        .unwrap();
        assert_eq!(sq.len(), 4);
        assert_relative_eq!(sq.length(), 4.0);
        assert_relative_eq!(sq.signed_area(), 1.0);
        let f = sq.project(Point2::new(0.5, 0.2));
        assert_relative_eq!(f.s, 0.5);
        assert_relative_eq!(f.d, 0.2);
        let f = sq.project(Point2::new(0.5, -0.3));
        assert_relative_eq!(f.d, -0.3);
        assert_relative_eq!(sq.point_at(2.5), Point2::new(0.5, 1.0));
        assert_relative_eq!(sq.point_at(-0.5), Point2::new(0.0, 0.5));
        let r = sq.reversed();
        assert_relative_eq!(r.signed_area(), -1.0);
        let st = sq.starting_at(1.5);
        assert_relative_eq!(st.points()[0], Point2::new(1.0, 0.5));
        assert_relative_eq!(st.length(), 4.0);
        // Outside corner: on the right (outside) of a CCW loop.
        assert!(sq.project(Point2::new(1.2, -0.2)).d < 0.0);
        assert!(sq.project(Point2::new(0.9, 0.1)).d > 0.0);
    }

    #[test]
    fn progress_tracker_unwraps_laps() {
        let c = circle(1.0, 200);
        let mut t = ProgressTracker::new(&c, Point2::new(1.0, 0.0));
        for k in 1..=400 {
            let a = f64::from(k) * std::f64::consts::TAU / 200.0;
            t.update(&c, Point2::new(a.cos(), a.sin()));
        }
        assert_relative_eq!(t.total(), 2.0 * c.length(), epsilon = 1e-6);
    }

    proptest! {
        #[test]
        fn pose_at_projects_back(s in 0.0f64..6.0, d in -0.5f64..0.5) {
            let c = circle(1.0, 300);
            let s = s.min(c.length() - 1e-6);
            let pose = c.pose_at(s, d);
            let f = c.project(pose.position());
            prop_assert!(c.delta_s(s, f.s).abs() < 0.05);
            prop_assert!((f.d - d).abs() < 1e-3);
        }

        #[test]
        fn resampling_keeps_length(n in 10usize..200, spacing in 0.01f64..0.3) {
            let c = circle(2.0, n);
            let r = c.resampled(spacing).unwrap();
            prop_assert!((r.length() - c.length()).abs() / c.length() < 0.01);
        }
    }
}
