//! A uniform grid over wall segments: the fast [`RayCast2d`] world for LIDAR scans of a fixed map.

use nalgebra::{Point2, Vector2};

use crate::error::{SensorError, finite, positive};
use crate::raycast::RayCast2d;

/// The most cells a grid may have (2^24, 64 MiB of cell offsets).
const MAX_CELLS: usize = 1 << 24;

/// Line segments (walls) binned in a uniform grid, ray cast by walking the grid cell by cell
/// (Amanatides & Woo's 3D-DDA in 2D) and testing only the segments of the cells the ray crosses.
///
/// The hit distances are exact (one ray-segment intersection in `f64`, as parry's), but the walk
/// visits only the cells near the ray, so a scan of a race track costs tens of nanoseconds per beam
/// rather than a BVH traversal per beam; see BENCHMARKS.md. Build it once per map; it does not
/// support moving objects: combine it with a [`World2d`](crate::World2d) of other cars as the tuple
/// `(grid, cars)`, which is itself a [`RayCast2d`].
///
/// Segments have no interior: a ray that starts on a wall reads 0 only if it starts exactly on it.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentGrid {
    origin: Point2<f64>,
    cell_size: f64,
    inverse_cell_size: f64,
    columns: usize,
    rows: usize,
    /// `cell_start[c]..cell_start[c + 1]` indexes `cell_segments` for cell c (row-major).
    cell_start: Vec<u32>,
    /// The segments of each cell, stored inline as (start, end − start) so that a cell's segments
    /// are contiguous in memory (a segment in several cells is stored several times).
    cell_segments: Vec<(Point2<f64>, Vector2<f64>)>,
    segment_count: usize,
    /// A coarser grid in which each segment appears once, in the cell of its midpoint: what a whole
    /// scan ([`SegmentGrid::sweep`]) gathers its candidate segments from.
    owners: OwnerGrid,
}

/// Each segment exactly once, binned by midpoint, for gathering the segments near a point.
#[derive(Debug, Clone, PartialEq)]
struct OwnerGrid {
    origin: Point2<f64>,
    cell_size: f64,
    columns: usize,
    rows: usize,
    cell_start: Vec<u32>,
    segments: Vec<(Point2<f64>, Vector2<f64>)>,
    /// Half the longest segment, m: how far a segment reaches out of its owner cell.
    reach: f64,
}

/// Largest error of [`atan2_approx`], rad (checked by a unit test over the whole circle).
const ATAN2_APPROX_ERROR: f64 = 2.5e-4;

/// atan2 to within [`ATAN2_APPROX_ERROR`], several times faster than `f64::atan2`: a degree-7
/// polynomial for atan on [0, 1] and octant reflections.
#[inline]
fn atan2_approx(y: f64, x: f64) -> f64 {
    use std::f64::consts::{FRAC_PI_2, PI};
    let (ax, ay) = (x.abs(), y.abs());
    let (small, large) = if ax < ay { (ax, ay) } else { (ay, ax) };
    if large == 0.0 {
        return 0.0;
    }
    let a = small / large;
    let s = a * a;
    let mut r = ((-0.046_496_474_9 * s + 0.159_314_22) * s - 0.327_622_764) * s * a + a;
    if ay > ax {
        r = FRAC_PI_2 - r;
    }
    if x < 0.0 {
        r = PI - r;
    }
    if y < 0.0 { -r } else { r }
}

impl OwnerGrid {
    fn new(
        segments: &[(Point2<f64>, Point2<f64>)],
        lo: Point2<f64>,
        hi: Point2<f64>,
        cell_size: f64,
    ) -> Self {
        let origin = lo - Vector2::repeat(cell_size);
        let columns = ((hi.x - origin.x) / cell_size).floor() as usize + 2;
        let rows = ((hi.y - origin.y) / cell_size).floor() as usize + 2;
        let cell_of = |p: Point2<f64>| -> usize {
            let column =
                (((p.x - origin.x) / cell_size).floor().max(0.0) as usize).min(columns - 1);
            let row = (((p.y - origin.y) / cell_size).floor().max(0.0) as usize).min(rows - 1);
            row * columns + column
        };
        let cells: Vec<usize> = segments
            .iter()
            .map(|(a, b)| cell_of(nalgebra::center(a, b)))
            .collect();
        let mut cell_start = vec![0u32; columns * rows + 1];
        for &cell in &cells {
            cell_start[cell + 1] += 1;
        }
        for i in 1..cell_start.len() {
            cell_start[i] += cell_start[i - 1];
        }
        let mut fill = cell_start.clone();
        let mut binned = vec![(Point2::origin(), Vector2::zeros()); segments.len()];
        for ((a, b), &cell) in segments.iter().zip(&cells) {
            binned[fill[cell] as usize] = (*a, b - a);
            fill[cell] += 1;
        }
        let reach = segments
            .iter()
            .map(|(a, b)| 0.5 * (b - a).norm())
            .fold(0.0, f64::max);
        OwnerGrid {
            origin,
            cell_size,
            columns,
            rows,
            cell_start,
            segments: binned,
            reach,
        }
    }

    /// Calls `visit` on every segment (start, end − start) whose midpoint cell overlaps the square of
    /// half-size `radius + reach` around `centre`: every segment that comes within `radius` of it.
    #[inline]
    fn for_each_near(
        &self,
        centre: Point2<f64>,
        radius: f64,
        mut visit: impl FnMut(Point2<f64>, Vector2<f64>),
    ) {
        let half = radius + self.reach;
        let index = |v: f64, o: f64, n: usize| -> usize {
            (((v - o) / self.cell_size).floor().max(0.0) as usize).min(n - 1)
        };
        let (c0, c1) = (
            index(centre.x - half, self.origin.x, self.columns),
            index(centre.x + half, self.origin.x, self.columns),
        );
        let (r0, r1) = (
            index(centre.y - half, self.origin.y, self.rows),
            index(centre.y + half, self.origin.y, self.rows),
        );
        for row in r0..=r1 {
            let first = self.cell_start[row * self.columns + c0] as usize;
            let last = self.cell_start[row * self.columns + c1 + 1] as usize;
            for &(start, along) in &self.segments[first..last] {
                visit(start, along);
            }
        }
    }
}

impl SegmentGrid {
    /// A grid of `cell_size` m (> 0) square cells over `segments` (pairs of end points, world frame).
    ///
    /// A cell size near the wall-to-wall distance or the segment length works well (1 m for an
    /// F1TENTH track). Errors on non-finite points, a bad cell size, or more than 2^24 cells.
    pub fn new(
        segments: impl IntoIterator<Item = (Point2<f64>, Point2<f64>)>,
        cell_size: f64,
    ) -> Result<Self, SensorError> {
        positive("cell_size", cell_size)?;
        let segments: Vec<(Point2<f64>, Point2<f64>)> = segments.into_iter().collect();
        let mut lo = Point2::new(f64::INFINITY, f64::INFINITY);
        let mut hi = Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
        for (a, b) in &segments {
            for p in [a, b] {
                finite("segment point", p.x)?;
                finite("segment point", p.y)?;
                lo = lo.inf(p);
                hi = hi.sup(p);
            }
        }
        if segments.is_empty() {
            lo = Point2::origin();
            hi = Point2::origin();
        }
        // One spare cell on every side, so end points never sit on the outer boundary.
        let origin = lo - Vector2::repeat(cell_size);
        let columns = (((hi.x - origin.x) / cell_size).floor() as usize).saturating_add(2);
        let rows = (((hi.y - origin.y) / cell_size).floor() as usize).saturating_add(2);
        let cells = columns.saturating_mul(rows);
        if cells > MAX_CELLS {
            return Err(SensorError::GridTooLarge { cells });
        }
        let inverse_cell_size = 1.0 / cell_size;
        let cell_of = |p: f64, o: f64, n: usize| -> usize {
            (((p - o) * inverse_cell_size).floor().max(0.0) as usize).min(n - 1)
        };
        // Each segment goes into every cell its bounding box touches (a superset of the cells it
        // crosses: cheap to build, and the walk's termination rule keeps the result exact).
        let ranges: Vec<(usize, usize, usize, usize)> = segments
            .iter()
            .map(|(a, b)| {
                let (x0, x1) = (a.x.min(b.x), a.x.max(b.x));
                let (y0, y1) = (a.y.min(b.y), a.y.max(b.y));
                (
                    cell_of(x0, origin.x, columns),
                    cell_of(x1, origin.x, columns),
                    cell_of(y0, origin.y, rows),
                    cell_of(y1, origin.y, rows),
                )
            })
            .collect();
        let mut counts = vec![0u32; cells + 1];
        for &(c0, c1, r0, r1) in &ranges {
            for row in r0..=r1 {
                for column in c0..=c1 {
                    counts[row * columns + column + 1] += 1;
                }
            }
        }
        for i in 1..counts.len() {
            counts[i] += counts[i - 1];
        }
        let cell_start = counts;
        let mut fill = cell_start.clone();
        let mut cell_segments =
            vec![(Point2::origin(), Vector2::zeros()); cell_start[cells] as usize];
        for ((a, b), &(c0, c1, r0, r1)) in segments.iter().zip(&ranges) {
            for row in r0..=r1 {
                for column in c0..=c1 {
                    let cell = row * columns + column;
                    cell_segments[fill[cell] as usize] = (*a, b - a);
                    fill[cell] += 1;
                }
            }
        }
        // Owner cells a few times larger than the walk's cells: few cells to visit per scan, while
        // still culling most of a large map.
        let owners = OwnerGrid::new(&segments, lo, hi, 4.0 * cell_size.max(0.25));
        Ok(SegmentGrid {
            owners,
            origin,
            cell_size,
            inverse_cell_size,
            columns,
            rows,
            cell_start,
            cell_segments,
            segment_count: segments.len(),
        })
    }

    /// A grid over the segments of polylines; `closed` polylines also join their last point to the
    /// first.
    pub fn from_polylines<'a>(
        polylines: impl IntoIterator<Item = (&'a [Point2<f64>], bool)>,
        cell_size: f64,
    ) -> Result<Self, SensorError> {
        let mut segments = Vec::new();
        for (points, closed) in polylines {
            segments.extend(points.windows(2).map(|w| (w[0], w[1])));
            if closed && points.len() > 2 {
                segments.push((points[points.len() - 1], points[0]));
            }
        }
        Self::new(segments, cell_size)
    }

    /// The number of segments.
    pub fn segment_count(&self) -> usize {
        self.segment_count
    }

    /// The cell size, m.
    pub fn cell_size(&self) -> f64 {
        self.cell_size
    }
}

/// A fan of rays for [`SegmentGrid::sweep`]; see there.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Fan<'a> {
    pub(crate) origin: Point2<f64>,
    pub(crate) heading: f64,
    pub(crate) angle_min: f64,
    pub(crate) angle_increment: f64,
    pub(crate) beams: &'a [Vector2<f64>],
    pub(crate) max_range: f64,
}

impl SegmentGrid {
    /// A whole fan of rays from `origin`: beam i points at `heading` + θ_min + i·Δθ (world frame, rad)
    /// with unit direction `beams[i]` in the fan's own frame, and `ranges[i]` becomes the nearest hit
    /// within `max_range`, or infinity.
    ///
    /// The result is the same as one [`RayCast2d::cast_ray`] per beam (within rounding, 1e-12 m),
    /// but the work is organised per segment rather than per beam: the segments within `max_range`
    /// are gathered once, and each is intersected only with the beams inside the angle it subtends
    /// (widened by a beam or more to absorb the fast angle approximation). For hundreds of beams this
    /// is several times faster than walking the grid once per beam.
    pub(crate) fn sweep(&self, fan: &Fan<'_>, ranges: &mut [f64]) {
        let Fan {
            origin,
            heading,
            angle_min,
            angle_increment,
            beams,
            max_range,
        } = *fan;
        use std::f64::consts::{PI, TAU};
        ranges.fill(f64::INFINITY);
        let count = beams.len().min(ranges.len());
        if count == 0 || max_range.is_nan() || max_range < 0.0 {
            return;
        }
        let last = count as isize - 1;
        // Beam angles are the same modulo 2π: with the first in [−π, π) the offsets below need at
        // most two corrections each, however large the configured angle.
        let angle_min = (angle_min + PI).rem_euclid(TAU) - PI;
        let margin = 1 + (ATAN2_APPROX_ERROR / angle_increment).ceil() as isize;
        let (sin, cos) = heading.sin_cos();
        // Into the fan's frame: rotate by −heading.
        let to_fan = |v: Vector2<f64>| Vector2::new(cos * v.x + sin * v.y, cos * v.y - sin * v.x);
        let max_range_squared = max_range * max_range;
        let test = |i: usize, start: Vector2<f64>, along: Vector2<f64>, ranges: &mut [f64]| {
            let direction = beams[i];
            let denominator = direction.perp(&along);
            let sign = denominator.signum();
            let scale = denominator.abs();
            let t_scaled = sign * start.perp(&along);
            let s_scaled = sign * start.perp(&direction);
            const EDGE: f64 = 1e-12;
            let limit = ranges[i].min(max_range);
            if scale > 0.0
                && t_scaled >= 0.0
                && t_scaled <= limit * scale
                && s_scaled >= -EDGE * scale
                && s_scaled <= (1.0 + EDGE) * scale
            {
                ranges[i] = t_scaled / scale;
            }
        };
        self.owners
            .for_each_near(origin, max_range, |segment_start, along| {
                let start = segment_start - origin;
                // Skip segments that stay beyond the range.
                let length_squared = along.norm_squared();
                let foot = if length_squared > 0.0 {
                    (-start.dot(&along) / length_squared).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let closest = start + along * foot;
                let closest_squared = closest.norm_squared();
                if closest_squared > max_range_squared {
                    return;
                }
                let start = to_fan(start);
                let along = to_fan(along);
                if closest_squared < 1e-18 {
                    // The segment passes through the origin: every beam may hit it.
                    for i in 0..count {
                        test(i, start, along, ranges);
                    }
                    return;
                }
                let end = start + along;
                let start_angle = atan2_approx(start.y, start.x);
                let mut sweep = atan2_approx(end.y, end.x) - start_angle;
                if sweep > PI {
                    sweep -= TAU;
                } else if sweep < -PI {
                    sweep += TAU;
                }
                let low = if sweep >= 0.0 {
                    start_angle
                } else {
                    start_angle + sweep
                };
                let width = sweep.abs();
                // The offset from the first beam in [0, 2π), without `rem_euclid` (a libm call) per
                // segment: the difference of two angles in (−2π, π] and [−π, π).
                let mut offset = low - angle_min;
                while offset < 0.0 {
                    offset += TAU;
                }
                while offset >= TAU {
                    offset -= TAU;
                }
                // `as isize` truncates (a floor for the non-negative values here, and never below
                // the floor); the margin covers the angle approximation and the rounding.
                let first = ((offset / angle_increment) as isize - margin).max(0);
                let final_beam = (((offset + width) / angle_increment) as isize + margin).min(last);
                for i in first..=final_beam {
                    test(i as usize, start, along, ranges);
                }
                // The part of the arc past 2π wraps around to the first beams.
                if offset + width + margin as f64 * angle_increment >= TAU {
                    let wrapped_end = offset + width - TAU;
                    let final_beam = ((wrapped_end / angle_increment) as isize + margin).min(last);
                    for i in 0..=final_beam {
                        test(i as usize, start, along, ranges);
                    }
                }
            });
    }
}

impl RayCast2d for SegmentGrid {
    #[inline]
    fn cast_ray(
        &self,
        origin: Point2<f64>,
        direction: Vector2<f64>,
        max_range: f64,
    ) -> Option<f64> {
        let finite = direction.x.is_finite() && direction.y.is_finite();
        // A zero direction would walk no cell, for ever with an infinite range.
        if self.segment_count == 0
            || !finite
            || direction == Vector2::zeros()
            || max_range.is_nan()
            || max_range < 0.0
        {
            return None;
        }
        let size_x = self.columns as f64 * self.cell_size;
        let size_y = self.rows as f64 * self.cell_size;
        let local = origin - self.origin;
        let inside = local.x >= 0.0 && local.y >= 0.0 && local.x < size_x && local.y < size_y;
        // Reciprocals once per ray: the walk below only multiplies.
        let inverse = Vector2::new(1.0 / direction.x, 1.0 / direction.y);
        let (mut t_enter, mut t_leave) = (0.0f64, max_range);
        if !inside {
            // Clip the ray to the grid's box (the ray starts outside the map).
            for (o, d, inv, size) in [
                (local.x, direction.x, inverse.x, size_x),
                (local.y, direction.y, inverse.y, size_y),
            ] {
                if d == 0.0 {
                    if o < 0.0 || o > size {
                        return None;
                    }
                } else {
                    let (a, b) = (-o * inv, (size - o) * inv);
                    t_enter = t_enter.max(a.min(b));
                    t_leave = t_leave.min(a.max(b));
                }
            }
            if t_enter > t_leave || !t_enter.is_finite() {
                return None;
            }
        }
        let entry = local + direction * t_enter;
        let last_column = self.columns as isize - 1;
        let last_row = self.rows as isize - 1;
        // `as isize` truncates, a floor for the non-negative coordinates inside the box (and cheaper
        // than `floor`, a libm call on baseline x86-64).
        let mut column = ((entry.x * self.inverse_cell_size) as isize).clamp(0, last_column);
        let mut row = ((entry.y * self.inverse_cell_size) as isize).clamp(0, last_row);
        // Per axis: the step between cells, the ray distance per cell, and the distance to the next
        // cell boundary.
        let setup = |d: f64, inv: f64, o: f64, index: isize| -> (isize, f64, f64) {
            if d > 0.0 {
                let boundary = (index + 1) as f64 * self.cell_size;
                (1, self.cell_size * inv, (boundary - o) * inv)
            } else if d < 0.0 {
                let boundary = index as f64 * self.cell_size;
                (-1, -self.cell_size * inv, (boundary - o) * inv)
            } else {
                (0, f64::INFINITY, f64::INFINITY)
            }
        };
        let (step_x, delta_x, mut next_x) = setup(direction.x, inverse.x, local.x, column);
        let (step_y, delta_y, mut next_y) = setup(direction.y, inverse.y, local.y, row);
        // The nearest hit so far (initially the range limit: farther hits are not wanted).
        let mut best = max_range;
        let mut found = false;
        loop {
            let cell = row as usize * self.columns + column as usize;
            let (start, end) = (
                self.cell_start[cell] as usize,
                self.cell_start[cell + 1] as usize,
            );
            for (segment_start, along) in &self.cell_segments[start..end] {
                // Ray o + t·d against segment a + s·e: t = ((a − o) × e) / (d × e) and
                // s = ((a − o) × d) / (d × e). The conditions combine without short-circuits and
                // a select updates `best`: a scan's rays hit and miss segments in no pattern a
                // branch predictor could learn, and mispredictions cost more than the arithmetic.
                let denominator = direction.perp(along);
                let to_start = segment_start - origin;
                let t = to_start.perp(along) / denominator;
                let s = to_start.perp(&direction) / denominator;
                const EDGE: f64 = 1e-12;
                // `&` on bools, not `contains` (which short-circuits): no branches here.
                #[allow(clippy::manual_range_contains)]
                let hit = (t >= 0.0) & (t <= best) & (s >= -EDGE) & (s <= 1.0 + EDGE);
                best = if hit { t } else { best };
                found |= hit;
            }
            let cell_exit = next_x.min(next_y);
            // Every hit nearer than the cell exit lies in a cell already visited.
            if (found && best <= cell_exit) || cell_exit > t_leave {
                break;
            }
            if next_x < next_y {
                column += step_x;
                if column < 0 || column > last_column {
                    break;
                }
                next_x += delta_x;
            } else {
                row += step_y;
                if row < 0 || row > last_row {
                    break;
                }
                next_y += delta_y;
            }
        }
        found.then_some(best)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atan2_approx_is_within_its_error_bound() {
        let mut worst: f64 = 0.0;
        for i in 0..=100_000 {
            let angle = -std::f64::consts::PI + std::f64::consts::TAU * f64::from(i) / 100_000.0;
            for radius in [1e-3, 1.0, 50.0] {
                let (y, x) = (radius * angle.sin(), radius * angle.cos());
                let error = (atan2_approx(y, x) - y.atan2(x)).abs();
                // At ±π both branches are right.
                let error = error.min((error - std::f64::consts::TAU).abs());
                worst = worst.max(error);
            }
        }
        assert!(worst < ATAN2_APPROX_ERROR, "{worst}");
        assert_eq!(atan2_approx(0.0, 0.0), 0.0);
    }

    #[test]
    fn a_zero_or_non_finite_direction_is_no_ray() {
        let grid =
            SegmentGrid::new([(Point2::new(1.0, -1.0), Point2::new(1.0, 1.0))], 0.5).unwrap();
        let origin = Point2::new(0.0, 0.0);
        for direction in [Vector2::zeros(), Vector2::new(f64::NAN, 0.0)] {
            assert_eq!(grid.cast_ray(origin, direction, f64::INFINITY), None);
        }
        assert_eq!(
            grid.cast_ray(origin, Vector2::x(), f64::INFINITY),
            Some(1.0)
        );
    }

    /// A wall across the first beam's direction subtends an arc that starts just before the fan
    /// does, so its offset from the first beam comes out just under 2π: the beams it covers at the
    /// start of the fan are reached only through the wrap-around pass.
    #[test]
    fn a_wall_across_the_first_beam_is_seen_by_the_first_beams() {
        use std::f64::consts::{FRAC_PI_4, PI, TAU};
        let origin = Point2::new(0.3, -0.2);
        // A 270° scan (the F1TENTH's), and full circles starting behind and just left of behind.
        let fans = [
            (-3.0 * FRAC_PI_4, 1.5 * PI / 1080.0, 1081),
            (-PI, TAU / 720.0, 720),
            (PI - 0.05, TAU / 360.0, 360),
        ];
        for (angle_min, angle_increment, beams) in fans {
            let directions: Vec<Vector2<f64>> = (0..beams)
                .map(|i| {
                    let a = angle_min + i as f64 * angle_increment;
                    Vector2::new(a.cos(), a.sin())
                })
                .collect();
            for heading in [0.0, 0.7, -2.0] {
                // A wall 2 m out, square to the first beam and 1.2 m long either side of it.
                let first = heading + angle_min;
                let along = Vector2::new(-first.sin(), first.cos());
                let centre = origin + 2.0 * Vector2::new(first.cos(), first.sin());
                let wall = (centre - 1.2 * along, centre + 1.2 * along);
                let grid = SegmentGrid::new([wall], 0.5).unwrap();
                let fan = Fan {
                    origin,
                    heading,
                    angle_min,
                    angle_increment,
                    beams: &directions,
                    max_range: 10.0,
                };
                let mut ranges = vec![0.0; beams];
                grid.sweep(&fan, &mut ranges);
                let mut seen_at_the_start = 0;
                for (i, &range) in ranges.iter().enumerate() {
                    let a = heading + angle_min + i as f64 * angle_increment;
                    let expected = grid
                        .cast_ray(origin, Vector2::new(a.cos(), a.sin()), 10.0)
                        .unwrap_or(f64::INFINITY);
                    assert!(
                        range == expected || (range - expected).abs() < 1e-12,
                        "fan from {angle_min}, heading {heading}: beam {i} reads {range}, \
                         a ray {expected}"
                    );
                    if i < beams / 8 && range.is_finite() {
                        seen_at_the_start += 1;
                    }
                }
                assert!(seen_at_the_start > 10, "{seen_at_the_start}");
            }
        }
    }
}
