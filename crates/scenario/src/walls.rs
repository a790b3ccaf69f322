//! Wall geometry: the contours of the drivable region as simplified closed polylines (parry2d
//! [`Polyline`] shapes, each with its BVH), answering ray casts for LIDARs and contacts for
//! collisions.
//!
//! Contours are traced by marching squares on the [`DistanceField`] between cell centres (the zero
//! level set, linear on cell edges: on a binary region this is the cell boundary, with diagonal
//! staircases chamfered) and simplified by Douglas–Peucker. **Error bound:** every traced contour
//! point lies within `tolerance` metres of the simplified polyline (default
//! [`WallOptions::default`]: a quarter of a cell), and the traced contour is the field's zero
//! level set along cell edges.
//!
//! Orientation: every loop runs with the drivable region on its **left** (outer boundaries
//! counter-clockwise, islands clockwise).

use std::collections::HashMap;

use av_sensors::RayCast2d;
use nalgebra::{Point2, Vector2};
use parry2d_f64::query::Ray;
use parry2d_f64::shape::{CompositeShapeRef, Polyline};

use crate::field::DistanceField;

/// Why walls could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum WallError {
    /// The simplification tolerance is not a positive finite number of metres.
    #[error("tolerance must be positive and finite, got {0} m")]
    BadTolerance(f64),
    /// A loop has fewer than 3 vertices, a non-finite coordinate, or all its vertices within a
    /// micrometre of each other in x and y ([`av_sensors::checked_polyline`]).
    #[error(
        "loop {index} is degenerate (fewer than 3 vertices, non-finite points, or smaller than a micrometre)"
    )]
    DegenerateLoop {
        /// Index of the loop.
        index: usize,
    },
}

/// Options of [`Walls::trace`].
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct WallOptions {
    /// Douglas–Peucker tolerance as a fraction of the cell size (the bound in metres is this times
    /// the resolution).
    pub tolerance_cells: f64,
}

impl Default for WallOptions {
    /// A quarter of a cell.
    fn default() -> Self {
        Self {
            tolerance_cells: 0.25,
        }
    }
}

/// Closed wall loops with the drivable region on their left.
#[derive(Clone)]
pub struct Walls {
    loops: Vec<Polyline>,
    tolerance: f64,
}

impl std::fmt::Debug for Walls {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Walls")
            .field("loops", &self.loops.len())
            .field("segments", &self.segment_count())
            .field("tolerance", &self.tolerance)
            .finish()
    }
}

impl Walls {
    /// Traces and simplifies the contours of the field's drivable region.
    pub fn trace(field: &DistanceField, options: &WallOptions) -> Result<Self, WallError> {
        let tolerance = options.tolerance_cells * field.frame().resolution();
        if !(tolerance.is_finite() && tolerance > 0.0) {
            return Err(WallError::BadTolerance(tolerance));
        }
        let raw = marching_squares(field);
        let loops: Vec<Vec<Point2<f64>>> = raw
            .into_iter()
            .map(|l| {
                let s = simplify_closed(&l, tolerance);
                if s.len() >= 3 { s } else { l }
            })
            .collect();
        let mut walls = Self::from_loops(loops)?;
        walls.tolerance = tolerance;
        Ok(walls)
    }

    /// Walls from closed loops of points (the last point connects back to the first), each with
    /// the drivable side on its left.
    ///
    /// # Errors
    /// [`WallError::DegenerateLoop`] naming the first loop that
    /// [`av_sensors::checked_polyline`] refuses (fewer than 3 vertices, a non-finite point, or
    /// an extent under a micrometre).
    pub fn from_loops(loops: Vec<Vec<Point2<f64>>>) -> Result<Self, WallError> {
        let mut out = Vec::with_capacity(loops.len());
        for (index, l) in loops.into_iter().enumerate() {
            let polyline = av_sensors::checked_polyline(l, true)
                .map_err(|_| WallError::DegenerateLoop { index })?;
            out.push(polyline);
        }
        Ok(Self {
            loops: out,
            tolerance: 0.0,
        })
    }

    /// The loops as parry polylines (closed: the last segment returns to the first vertex).
    pub fn polylines(&self) -> &[Polyline] {
        &self.loops
    }

    /// The simplification bound, m (0 for walls built from explicit loops).
    pub fn tolerance(&self) -> f64 {
        self.tolerance
    }

    /// Total number of segments.
    pub fn segment_count(&self) -> usize {
        self.loops.iter().map(Polyline::num_segments).sum()
    }

    /// Total wall length, m.
    pub fn length(&self) -> f64 {
        self.loops
            .iter()
            .flat_map(|p| p.segments())
            .map(|s| s.length())
            .sum()
    }

    /// Distance, m, from `p` to the nearest wall.
    pub fn distance_to(&self, p: Point2<f64>) -> f64 {
        use parry2d_f64::query::PointQuery;
        self.loops
            .iter()
            .map(|l| l.distance_to_local_point(&p, false))
            .fold(f64::INFINITY, f64::min)
    }

    /// First hit along a ray: (distance, true if the ray crossed from the non-drivable side).
    fn first_hit(&self, origin: Point2<f64>, dir: Vector2<f64>, max: f64) -> Option<(f64, bool)> {
        let ray = Ray::new(origin, dir);
        let mut best: Option<(f64, bool)> = None;
        for l in &self.loops {
            let limit = best.map_or(max, |b| b.0);
            if let Some((seg, toi)) = CompositeShapeRef(l).cast_local_ray(&ray, limit, true) {
                if best.is_some_and(|b| b.0 <= toi) {
                    continue;
                }
                let s = l.segment(seg);
                let u = s.b - s.a;
                // Left normal (-u.y, u.x) points to the drivable side; a ray entering the wall
                // moves against it, one leaving the solid moves along it.
                let from_solid = dir.dot(&Vector2::new(-u.y, u.x)) > 0.0;
                best = Some((toi, from_solid));
            }
        }
        best
    }
}

impl RayCast2d for Walls {
    /// A BVH ray cast against every loop; an origin on the non-drivable side returns `Some(0.0)`
    /// (detected from the side the first wall is hit from).
    fn cast_ray(
        &self,
        origin: Point2<f64>,
        direction: Vector2<f64>,
        max_range: f64,
    ) -> Option<f64> {
        if !(origin.x.is_finite() && origin.y.is_finite()) || max_range.is_nan() {
            return None;
        }
        match self.first_hit(origin, direction, max_range.max(0.0)) {
            Some((_, true)) => Some(0.0),
            Some((t, false)) => Some(t),
            None => match self.first_hit(origin, direction, f64::MAX) {
                Some((_, false)) => None,
                // Crossing from the solid side, or no wall at all ahead: outside every loop.
                _ if self.loops.is_empty() => None,
                _ => Some(0.0),
            },
        }
    }
}

/// Traces the zero level set of the field (drivable on the left) into closed loops of world points.
fn marching_squares(field: &DistanceField) -> Vec<Vec<Point2<f64>>> {
    let (pw, ph) = field.padded_size();
    let frame = *field.frame();
    // Padded index k has its centre at grid coordinate k - 0.5.
    trace_level_set(
        pw,
        ph,
        |i, j| field.padded_value(i, j),
        |u, v| frame.grid_to_world(u - 0.5, v - 0.5),
    )
}

/// Marching squares on a `pw × ph` lattice of values: closed loops of the zero level set with the
/// positive side on the left, mapped to the world by `to_world(lattice_u, lattice_v)`. The
/// lattice border must be negative for every loop to close.
pub(crate) fn trace_level_set(
    pw: usize,
    ph: usize,
    v: impl Fn(usize, usize) -> f64,
    to_world: impl Fn(f64, f64) -> Point2<f64>,
) -> Vec<Vec<Point2<f64>>> {
    let edge_id = |i: usize, j: usize, vertical: bool| 2 * (j * pw + i) + usize::from(vertical);
    let mut next: HashMap<usize, usize> = HashMap::new();
    for j in 0..ph.saturating_sub(1) {
        for i in 0..pw.saturating_sub(1) {
            let corners = [v(i, j), v(i + 1, j), v(i + 1, j + 1), v(i, j + 1)];
            let inside = corners.map(|c| c > 0.0);
            let count = inside.iter().filter(|&&b| b).count();
            if count == 0 || count == 4 {
                continue;
            }
            // CCW edges a→b, b→c, c→d, d→a.
            let edges = [
                edge_id(i, j, false),
                edge_id(i + 1, j, true),
                edge_id(i, j + 1, false),
                edge_id(i, j, true),
            ];
            let exit = |k: usize| inside[k] && !inside[(k + 1) % 4];
            let enter = |k: usize| !inside[k] && inside[(k + 1) % 4];
            let saddle = count == 2 && inside[0] == inside[2];
            let centre_inside = corners.iter().sum::<f64>() > 0.0;
            for k in 0..4 {
                if !exit(k) {
                    continue;
                }
                let target = if saddle && !centre_inside {
                    (1..4).map(|s| (k + 4 - s) % 4).find(|&m| enter(m))
                } else {
                    (1..4).map(|s| (k + s) % 4).find(|&m| enter(m))
                };
                if let Some(m) = target {
                    next.insert(edges[k], edges[m]);
                }
            }
        }
    }
    let point = |id: usize| -> Point2<f64> {
        let vertical = id % 2 == 1;
        let cell = id / 2;
        let (i, j) = (cell % pw, cell / pw);
        let (i2, j2) = if vertical { (i, j + 1) } else { (i + 1, j) };
        let (a, b) = (v(i, j), v(i2, j2));
        let t = if a == b { 0.5 } else { a / (a - b) };
        to_world(
            i as f64 + t * (i2 as f64 - i as f64),
            j as f64 + t * (j2 as f64 - j as f64),
        )
    };
    let mut loops = Vec::new();
    let mut starts: Vec<usize> = next.keys().copied().collect();
    starts.sort_unstable();
    for start in starts {
        if !next.contains_key(&start) {
            continue;
        }
        let mut l = Vec::new();
        let mut e = start;
        while let Some(n) = next.remove(&e) {
            l.push(point(e));
            e = n;
            if e == start {
                break;
            }
        }
        if l.len() >= 3 {
            loops.push(l);
        }
    }
    loops
}

fn point_segment_distance(p: Point2<f64>, a: Point2<f64>, b: Point2<f64>) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    if len2 == 0.0 {
        return (p - a).norm();
    }
    let t = ((p - a).dot(&ab) / len2).clamp(0.0, 1.0);
    (p - (a + ab * t)).norm()
}

/// Douglas–Peucker of an open polyline: indices of kept points (always the two ends).
fn simplify_open(points: &[Point2<f64>], tolerance: f64, keep: &mut [bool]) {
    let n = points.len();
    if n < 3 {
        return;
    }
    let mut stack = vec![(0usize, n - 1)];
    while let Some((a, b)) = stack.pop() {
        let mut far = (0.0, a);
        for (k, p) in points.iter().enumerate().take(b).skip(a + 1) {
            let d = point_segment_distance(*p, points[a], points[b]);
            if d > far.0 {
                far = (d, k);
            }
        }
        if far.0 > tolerance {
            keep[far.1] = true;
            stack.push((a, far.1));
            stack.push((far.1, b));
        }
    }
}

/// Douglas–Peucker of a closed loop, split at its first point and the point farthest from it.
pub(crate) fn simplify_closed(points: &[Point2<f64>], tolerance: f64) -> Vec<Point2<f64>> {
    let n = points.len();
    if n < 4 {
        return points.to_vec();
    }
    let far = (1..n)
        .max_by(|&a, &b| {
            (points[a] - points[0])
                .norm_squared()
                .total_cmp(&(points[b] - points[0]).norm_squared())
        })
        .unwrap_or(n / 2);
    let mut keep = vec![false; n + 1];
    keep[0] = true;
    keep[far] = true;
    let mut closed: Vec<Point2<f64>> = points.to_vec();
    closed.push(points[0]);
    let mut k1 = vec![false; far + 1];
    simplify_open(&closed[..=far], tolerance, &mut k1);
    let mut k2 = vec![false; n + 1 - far];
    simplify_open(&closed[far..], tolerance, &mut k2);
    for (i, k) in k1.iter().enumerate() {
        keep[i] |= *k;
    }
    for (i, k) in k2.iter().enumerate() {
        keep[far + i] |= *k;
    }
    (0..n).filter(|&i| keep[i]).map(|i| points[i]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::GridFrame;
    use crate::region::DrivableRegion;

    #[test]
    fn degenerate_loops_are_refused_by_index() {
        let p = Point2::new;
        let square = vec![p(0.0, 0.0), p(1.0, 0.0), p(1.0, 1.0), p(0.0, 1.0)];
        let speck = vec![p(0.0, 0.0), p(1e-310, 0.0), p(0.0, 1e-310)];
        let open = vec![p(0.0, 0.0), p(f64::NAN, 0.0), p(0.0, 1.0)];
        assert!(Walls::from_loops(vec![square.clone()]).is_ok());
        for bad in [speck, open, square[..2].to_vec()] {
            assert_eq!(
                Walls::from_loops(vec![square.clone(), bad]).err(),
                Some(WallError::DegenerateLoop { index: 1 })
            );
        }
    }

    fn square_ring() -> (DistanceField, Walls) {
        // 40 x 40 cells of 0.1 m: drivable ring between |x|,|y| in cells [5, 35) minus [15, 25).
        let frame = GridFrame::new(40, 40, 0.1, [0.0, 0.0, 0.0]);
        let mask = (0..1600)
            .map(|i| {
                let (c, r) = (i % 40, i / 40);
                let outer = (5..35).contains(&c) && (5..35).contains(&r);
                let inner = (15..25).contains(&c) && (15..25).contains(&r);
                outer && !inner
            })
            .collect();
        let region = DrivableRegion::from_mask(frame, mask).unwrap();
        let field = DistanceField::new(&region);
        let walls = Walls::trace(&field, &WallOptions::default()).unwrap();
        (field, walls)
    }

    #[test]
    fn ring_has_two_loops_of_the_right_length() {
        let (_, walls) = square_ring();
        assert_eq!(walls.polylines().len(), 2);
        // Outer 3.0 m square and inner 1.0 m square, corners chamfered by half a cell.
        let chamfer = 4.0 * (2.0 - 2f64.sqrt()) * 0.05;
        assert!(
            (walls.length() - (12.0 + 4.0 - 2.0 * chamfer)).abs() < 1e-6,
            "{}",
            walls.length()
        );
        // Simplified down to the corners (8 per loop).
        assert_eq!(walls.segment_count(), 16);
    }

    #[test]
    fn rays_agree_with_the_field() {
        let (field, walls) = square_ring();
        let o = Point2::new(1.0, 2.0);
        for k in 0..360 {
            let a = f64::from(k).to_radians();
            let d = Vector2::new(a.cos(), a.sin());
            let p = walls.cast_ray(o, d, 10.0);
            let f = field.cast_ray(o, d, 10.0);
            match (p, f) {
                (Some(p), Some(f)) => assert!((p - f).abs() < 0.1, "{k}: {p} vs {f}"),
                other => panic!("{k}: {other:?}"),
            }
        }
        // Straight up from (1.0, 2.0): the outer wall at y = 3.5.
        let up = walls.cast_ray(o, Vector2::new(0.0, 1.0), 10.0).unwrap();
        assert!((up - 1.5).abs() < 1e-9);
        // Origin inside the infield (solid) or outside the track.
        assert_eq!(
            walls.cast_ray(Point2::new(2.0, 2.0), Vector2::new(1.0, 0.0), 10.0),
            Some(0.0)
        );
        assert_eq!(
            walls.cast_ray(Point2::new(0.1, 0.1), Vector2::new(-1.0, 0.0), 1.0),
            Some(0.0)
        );
        assert_eq!(walls.cast_ray(o, Vector2::new(0.0, 1.0), 1.0), None);
    }

    #[test]
    fn douglas_peucker_respects_tolerance() {
        let pts: Vec<Point2<f64>> = (0..100)
            .map(|k| {
                let a = f64::from(k) * std::f64::consts::TAU / 100.0;
                Point2::new(a.cos(), a.sin())
            })
            .collect();
        let s = simplify_closed(&pts, 0.01);
        assert!(s.len() < 40 && s.len() >= 8);
        let n = s.len();
        for p in &pts {
            let d = (0..n)
                .map(|i| point_segment_distance(*p, s[i], s[(i + 1) % n]))
                .fold(f64::INFINITY, f64::min);
            assert!(d <= 0.01 + 1e-12);
        }
    }
}
