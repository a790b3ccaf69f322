//! The paper's cooperative scenario: a 4-way intersection of two-lane-each-way roads
//! ("4-lane, 4-way"), scaled to Nigel.
//!
//! Frame: the intersection's centre is the origin, roads run along x (East–West) and y
//! (North–South); traffic keeps **right**. Each arm (South, East, North, West) has two incoming
//! lanes (inner next to the centre line, outer next to the curb) and two outgoing ones. The
//! conflict zone is the square where the roads overlap, `|x|, |y| <= 2·lane_width`; the curbs
//! round its corners with `corner_radius`.
//!
//! Routes are rear-axle paths (the vehicle frame's origin) of straight lines and circular arcs:
//! from the inner lane Left and Straight, from the outer lane Straight and Right, each ending in
//! the same lane index on the exit arm. A route's turning radius must be at least
//! `wheelbase / tan(max_steer)` (0.245 m for Nigel), which the builder checks.

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Point2, Vector2};

use crate::collision::Footprint;
use crate::pose::Pose2;
use crate::walls::{WallError, Walls};

/// Why an intersection could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum IntersectionError {
    /// A dimension is not positive and finite.
    #[error("{name} must be positive and finite, got {value}")]
    BadParameter {
        /// The parameter.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// A dimension is longer than [`Intersection::MAX_DIMENSION_M`] (the routes are sampled every
    /// 2 cm, so a mistaken unit would otherwise build billions of points).
    #[error("{name} must be at most {max} m, got {value}")]
    TooLarge {
        /// The parameter.
        name: &'static str,
        /// Its value, m.
        value: f64,
        /// The largest allowed, m.
        max: f64,
    },
    /// A route turns tighter than the car can.
    #[error(
        "the {movement:?} turn needs a radius of {radius:.3} m, the car can turn no tighter than {min_radius:.3} m"
    )]
    TooTight {
        /// The movement.
        movement: Movement,
        /// The route's rear-axle radius, m.
        radius: f64,
        /// `wheelbase / tan(max_steer)`, m.
        min_radius: f64,
    },
    /// The approach is too short for the curb radius plus spawn and goal regions.
    #[error(
        "approach_length {approach_length} m must exceed corner_radius + spawn_offset + goal_length ({needed} m)"
    )]
    ApproachTooShort {
        /// The approach length, m.
        approach_length: f64,
        /// The minimum, m.
        needed: f64,
    },
    /// The outline is degenerate.
    #[error(transparent)]
    Walls(#[from] WallError),
}

/// An arm of the intersection, named by compass direction; as an approach, where a car comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum Arm {
    /// The arm along −y (cars from it head north, +y).
    South,
    /// The arm along +x (cars from it head west).
    East,
    /// The arm along +y (cars from it head south).
    North,
    /// The arm along −x (cars from it head east).
    West,
}

impl Arm {
    /// All arms, counter-clockwise from South.
    pub const ALL: [Arm; 4] = [Arm::South, Arm::East, Arm::North, Arm::West];

    fn index(self) -> usize {
        self as usize
    }

    fn from_index(i: usize) -> Self {
        Self::ALL[i % 4]
    }

    /// Rotation, rad, from the South arm's geometry to this arm's.
    fn rotation(self) -> f64 {
        self.index() as f64 * FRAC_PI_2
    }
}

/// Which incoming lane.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum Lane {
    /// Next to the centre line.
    Inner,
    /// Next to the curb.
    Outer,
}

impl Lane {
    fn offset(self) -> f64 {
        match self {
            Lane::Inner => 0.5,
            Lane::Outer => 1.5,
        }
    }
}

/// A turning movement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum Movement {
    /// Turn left (from the inner lane).
    Left,
    /// Go straight (from either lane).
    Straight,
    /// Turn right (from the outer lane).
    Right,
}

/// A route's identity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct RouteId {
    /// Where the car comes from.
    pub approach: Arm,
    /// The lane it starts in.
    pub lane: Lane,
    /// What it does.
    pub movement: Movement,
}

impl RouteId {
    /// The arm the route leaves by.
    pub fn exit(&self) -> Arm {
        let base = match self.movement {
            Movement::Straight => 2,
            Movement::Right => 1,
            Movement::Left => 3,
        };
        Arm::from_index(self.approach.index() + base)
    }
}

/// Dimensions and the car the intersection is built for.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct IntersectionConfig {
    /// Lane width, m.
    pub lane_width: f64,
    /// Length of each arm beyond the conflict zone, m.
    pub approach_length: f64,
    /// Curb radius at the four corners, m.
    pub corner_radius: f64,
    /// Distance from an arm's far end to the spawn pose's reference point, m.
    pub spawn_offset: f64,
    /// Length of a goal region at an exit arm's far end, m.
    pub goal_length: f64,
    /// The car's footprint.
    pub footprint: Footprint,
    /// The car's wheelbase, m.
    pub wheelbase: f64,
    /// The car's steering limit, rad.
    pub max_steer: f64,
}

impl Default for IntersectionConfig {
    /// Not published (PARAMETERS.md); chosen for Nigel (0.31847 × 0.175 m, wheelbase 0.1415 m,
    /// steering 30°): lane 0.40 m (2.3 car widths, as a 3.5–4 m lane is for a 1.8 m car), arms
    /// 2.0 m (6 car lengths to the conflict zone), curb radius 0.30 m (so the right turn's
    /// rear-axle radius, 0.30 + 0.20 = 0.50 m, is twice Nigel's 0.245 m minimum), spawn 0.25 m
    /// from the arm's end, goal regions 0.5 m long.
    fn default() -> Self {
        Self {
            lane_width: 0.40,
            approach_length: 2.0,
            corner_radius: 0.30,
            spawn_offset: 0.25,
            goal_length: 0.5,
            footprint: Footprint::nigel(),
            wheelbase: 0.1415,
            max_steer: 30f64.to_radians(),
        }
    }
}

/// What a boundary line is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum BoundaryKind {
    /// The curb (with its corner arc) or an arm's far end: the edge of the road.
    RoadEdge,
    /// The line between the two directions of an arm.
    CenterLine,
    /// The line between the two lanes of one direction of an arm.
    LaneDivider,
}

/// A boundary: an open polyline in the world.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Boundary {
    /// What it is.
    pub kind: BoundaryKind,
    /// The arm it belongs to (`None` for curbs, which join two arms).
    pub arm: Option<Arm>,
    /// Vertices, m.
    pub points: Vec<Point2<f64>>,
}

/// An oriented rectangle a car's reference point must reach.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct GoalRegion {
    /// Centre, m.
    pub center: Point2<f64>,
    /// Orientation of its length (the direction of travel), rad.
    pub yaw: f64,
    /// Half length along the lane, m.
    pub half_length: f64,
    /// Half width across the lane, m.
    pub half_width: f64,
}

impl GoalRegion {
    /// True if `p` is inside.
    pub fn contains(&self, p: Point2<f64>) -> bool {
        let d = p - self.center;
        let (c, s) = (self.yaw.cos(), self.yaw.sin());
        let (u, v) = (c * d.x + s * d.y, -s * d.x + c * d.y);
        u.abs() <= self.half_length && v.abs() <= self.half_width
    }

    /// The four corners, m.
    pub fn corners(&self) -> [Point2<f64>; 4] {
        let pose = Pose2::new(self.center.x, self.center.y, self.yaw);
        let (l, w) = (self.half_length, self.half_width);
        [(-l, -w), (l, -w), (l, w), (-l, w)].map(|(x, y)| pose.transform_point(Point2::new(x, y)))
    }
}

/// A spawn-to-goal route.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Route {
    /// Which route.
    pub id: RouteId,
    /// The start pose (rear axle), in the middle of its lane.
    pub spawn: Pose2,
    /// Where it ends.
    pub goal: GoalRegion,
    /// Rear-axle poses every 2 cm from spawn to the goal's centre, heading along the path.
    pub poses: Vec<Pose2>,
    /// Smallest turning radius on the route, m (infinite for straight routes).
    pub min_radius: f64,
}

impl Route {
    /// Path length, m.
    pub fn length(&self) -> f64 {
        self.poses
            .windows(2)
            .map(|w| (w[1].position() - w[0].position()).norm())
            .sum()
    }
}

/// The square where the roads overlap.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct ConflictZone {
    /// Half the side, m (two lane widths).
    pub half_size: f64,
}

impl ConflictZone {
    /// True if `p` is inside.
    pub fn contains(&self, p: Point2<f64>) -> bool {
        p.x.abs() <= self.half_size && p.y.abs() <= self.half_size
    }

    /// True if any part of a footprint at `pose` is inside.
    pub fn overlaps(&self, footprint: &Footprint, pose: &Pose2) -> bool {
        let h = self.half_size;
        let square = [
            Point2::new(-h, -h),
            Point2::new(h, -h),
            Point2::new(h, h),
            Point2::new(-h, h),
        ];
        obb_overlap(&footprint.corners(pose), &square)
    }
}

/// A lane violation: the footprint touches a boundary its route may not cross.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaneViolation {
    /// Index into [`Intersection::boundaries`].
    pub boundary: usize,
    /// Its kind.
    pub kind: BoundaryKind,
}

/// The built intersection.
#[derive(Debug, Clone)]
pub struct Intersection {
    config: IntersectionConfig,
    boundaries: Vec<Boundary>,
    routes: Vec<Route>,
    walls: Walls,
    outline: Vec<Point2<f64>>,
}

fn rotate(p: Point2<f64>, angle: f64) -> Point2<f64> {
    let (s, c) = angle.sin_cos();
    Point2::new(c * p.x - s * p.y, s * p.x + c * p.y)
}

fn arc(
    center: Point2<f64>,
    radius: f64,
    from: f64,
    to: f64,
    step: f64,
) -> impl Iterator<Item = Point2<f64>> {
    let n = (((to - from).abs() * radius / step).ceil() as usize).max(1);
    (0..=n).map(move |k| {
        let a = from + (to - from) * k as f64 / n as f64;
        center + Vector2::new(a.cos(), a.sin()) * radius
    })
}

/// Appends a straight line to `out` at `step` spacing (excluding its start if `out` ends there).
fn line_to(out: &mut Vec<Point2<f64>>, to: Point2<f64>, step: f64) {
    let Some(&from) = out.last() else {
        out.push(to);
        return;
    };
    let n = (((to - from).norm() / step).ceil() as usize).max(1);
    for k in 1..=n {
        out.push(from + (to - from) * (k as f64 / n as f64));
    }
}

const STEP: f64 = 0.02;

impl Intersection {
    /// The longest dimension [`Intersection::new`] accepts, m: a kilometre.
    pub const MAX_DIMENSION_M: f64 = 1000.0;

    /// Builds the intersection; checks the dimensions and that every turn is drivable.
    pub fn new(config: IntersectionConfig) -> Result<Self, IntersectionError> {
        let c = &config;
        for (name, value) in [
            ("lane_width", c.lane_width),
            ("approach_length", c.approach_length),
            ("corner_radius", c.corner_radius),
            ("spawn_offset", c.spawn_offset),
            ("goal_length", c.goal_length),
            ("wheelbase", c.wheelbase),
            ("max_steer", c.max_steer),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(IntersectionError::BadParameter { name, value });
            }
            if name != "max_steer" && value > Self::MAX_DIMENSION_M {
                return Err(IntersectionError::TooLarge {
                    name,
                    value,
                    max: Self::MAX_DIMENSION_M,
                });
            }
        }
        if c.max_steer >= FRAC_PI_2 {
            return Err(IntersectionError::BadParameter {
                name: "max_steer",
                value: c.max_steer,
            });
        }
        let needed = c.corner_radius + c.spawn_offset + c.goal_length;
        if c.approach_length <= needed {
            return Err(IntersectionError::ApproachTooShort {
                approach_length: c.approach_length,
                needed,
            });
        }
        let min_radius = c.wheelbase / c.max_steer.tan();
        let (w, a, rc) = (c.lane_width, c.approach_length, c.corner_radius);
        let h = 2.0 * w;
        let end = h + a;

        for (movement, radius) in [
            (Movement::Right, rc + (2.0 - Lane::Outer.offset()) * w),
            (Movement::Left, h + Lane::Inner.offset() * w),
        ] {
            if radius < min_radius {
                return Err(IntersectionError::TooTight {
                    movement,
                    radius,
                    min_radius,
                });
            }
        }

        // South arm (base) geometry, rotated to each arm.
        let mut boundaries = Vec::new();
        let mut outline = Vec::new();
        for arm in Arm::ALL {
            let r = arm.rotation();
            let line = |x: f64| {
                vec![
                    rotate(Point2::new(x, -h), r),
                    rotate(Point2::new(x, -end), r),
                ]
            };
            boundaries.push(Boundary {
                kind: BoundaryKind::CenterLine,
                arm: Some(arm),
                points: line(0.0),
            });
            for x in [w, -w] {
                boundaries.push(Boundary {
                    kind: BoundaryKind::LaneDivider,
                    arm: Some(arm),
                    points: line(x),
                });
            }
            let far_end = vec![
                rotate(Point2::new(-h, -end), r),
                rotate(Point2::new(h, -end), r),
            ];
            // The curb between this arm and the next (counter-clockwise), road on its left.
            let mut curb = vec![Point2::new(h, -end), Point2::new(h, -(h + rc))];
            curb.extend(arc(Point2::new(h + rc, -(h + rc)), rc, PI, FRAC_PI_2, STEP).skip(1));
            curb.push(Point2::new(end, -h));
            let curb: Vec<Point2<f64>> = curb.into_iter().map(|p| rotate(p, r)).collect();
            outline.extend_from_slice(&far_end[..1]);
            outline.extend_from_slice(&curb[..curb.len() - 1]);
            boundaries.push(Boundary {
                kind: BoundaryKind::RoadEdge,
                arm: Some(arm),
                points: far_end,
            });
            boundaries.push(Boundary {
                kind: BoundaryKind::RoadEdge,
                arm: None,
                points: curb,
            });
        }
        let walls = Walls::from_loops(vec![outline.clone()])?;

        let mut routes = Vec::new();
        for approach in Arm::ALL {
            for (lane, movement) in [
                (Lane::Inner, Movement::Left),
                (Lane::Inner, Movement::Straight),
                (Lane::Outer, Movement::Straight),
                (Lane::Outer, Movement::Right),
            ] {
                let id = RouteId {
                    approach,
                    lane,
                    movement,
                };
                routes.push(Self::build_route(&config, id));
            }
        }
        Ok(Self {
            config,
            boundaries,
            routes,
            walls,
            outline,
        })
    }

    fn build_route(c: &IntersectionConfig, id: RouteId) -> Route {
        let (w, rc) = (c.lane_width, c.corner_radius);
        let h = 2.0 * w;
        let end = h + c.approach_length;
        let x = id.lane.offset() * w;
        let goal_center_along = end - 0.5 * c.goal_length;
        let spawn = Point2::new(x, -end + c.spawn_offset);
        let mut pts = vec![spawn];
        let (goal_center, goal_yaw, min_radius) = match id.movement {
            Movement::Straight => {
                let g = Point2::new(x, goal_center_along);
                line_to(&mut pts, g, STEP);
                (g, FRAC_PI_2, f64::INFINITY)
            }
            Movement::Right => {
                let center = Point2::new(h + rc, -(h + rc));
                let radius = h + rc - x;
                line_to(&mut pts, Point2::new(x, -(h + rc)), STEP);
                pts.extend(arc(center, radius, PI, FRAC_PI_2, STEP).skip(1));
                let g = Point2::new(goal_center_along, -x);
                line_to(&mut pts, g, STEP);
                (g, 0.0, radius)
            }
            Movement::Left => {
                let radius = h + x;
                let center = Point2::new(x - radius, -h);
                line_to(&mut pts, Point2::new(x, -h), STEP);
                pts.extend(arc(center, radius, 0.0, FRAC_PI_2, STEP).skip(1));
                let g = Point2::new(-goal_center_along, x);
                line_to(&mut pts, g, STEP);
                (g, PI, radius)
            }
        };
        let r = id.approach.rotation();
        let world: Vec<Point2<f64>> = pts.iter().map(|&p| rotate(p, r)).collect();
        let mut poses = Vec::with_capacity(world.len());
        for k in 0..world.len() {
            let (a, b) = if k + 1 < world.len() {
                (world[k], world[k + 1])
            } else {
                (world[k - 1], world[k])
            };
            let d = b - a;
            poses.push(Pose2::new(world[k].x, world[k].y, d.y.atan2(d.x)));
        }
        let g = rotate(goal_center, r);
        Route {
            id,
            spawn: poses[0],
            goal: GoalRegion {
                center: g,
                yaw: crate::pose::wrap_angle(goal_yaw + r),
                half_length: 0.5 * c.goal_length,
                half_width: 0.5 * w,
            },
            poses,
            min_radius,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &IntersectionConfig {
        &self.config
    }

    /// The conflict zone.
    pub fn conflict_zone(&self) -> ConflictZone {
        ConflictZone {
            half_size: 2.0 * self.config.lane_width,
        }
    }

    /// All boundary lines: per arm a centre line, two lane dividers and its far end; four curbs.
    pub fn boundaries(&self) -> &[Boundary] {
        &self.boundaries
    }

    /// The 16 routes: per approach inner-Left, inner-Straight, outer-Straight, outer-Right.
    pub fn routes(&self) -> &[Route] {
        &self.routes
    }

    /// The route with this identity, if it exists (Left only from the inner lane, Right only from
    /// the outer).
    pub fn route(&self, id: RouteId) -> Option<&Route> {
        self.routes.iter().find(|r| r.id == id)
    }

    /// The spawn pose of an approach's lane.
    pub fn spawn_pose(&self, approach: Arm, lane: Lane) -> Pose2 {
        let c = &self.config;
        let end = 2.0 * c.lane_width + c.approach_length;
        let p = rotate(
            Point2::new(lane.offset() * c.lane_width, -end + c.spawn_offset),
            approach.rotation(),
        );
        Pose2::new(
            p.x,
            p.y,
            crate::pose::wrap_angle(FRAC_PI_2 + approach.rotation()),
        )
    }

    /// The road's outline (curbs and arm ends) as a closed wall loop, road on its left: for ray
    /// casts and collisions.
    pub fn walls(&self) -> &Walls {
        &self.walls
    }

    /// The road's outline as a closed polygon, counter-clockwise.
    pub fn outline(&self) -> &[Point2<f64>] {
        &self.outline
    }

    /// True if `p` is on the road.
    pub fn on_road(&self, p: Point2<f64>) -> bool {
        // Even-odd rule on the outline.
        let n = self.outline.len();
        let mut inside = false;
        for i in 0..n {
            let (a, b) = (self.outline[i], self.outline[(i + 1) % n]);
            if (a.y > p.y) != (b.y > p.y) {
                let x = a.x + (p.y - a.y) / (b.y - a.y) * (b.x - a.x);
                if p.x < x {
                    inside = !inside;
                }
            }
        }
        inside
    }

    /// Indices of the boundaries a route may not cross: every road edge and centre line, and the
    /// lane dividers of its entry and exit arms (no route changes lanes).
    pub fn forbidden_boundaries(&self, route: RouteId) -> impl Iterator<Item = usize> + '_ {
        let (entry, exit) = (route.approach, route.exit());
        self.boundaries
            .iter()
            .enumerate()
            .filter(move |(_, b)| match b.kind {
                BoundaryKind::RoadEdge | BoundaryKind::CenterLine => true,
                BoundaryKind::LaneDivider => b.arm == Some(entry) || b.arm == Some(exit),
            })
            .map(|(i, _)| i)
    }

    /// The first boundary that a footprint at `pose` touches among those `route` may not cross.
    pub fn lane_violation(
        &self,
        route: RouteId,
        footprint: &Footprint,
        pose: &Pose2,
    ) -> Option<LaneViolation> {
        self.forbidden_boundaries(route).find_map(|i| {
            let b = &self.boundaries[i];
            b.points
                .windows(2)
                .any(|s| segment_touches_box(s[0], s[1], footprint, pose))
                .then_some(LaneViolation {
                    boundary: i,
                    kind: b.kind,
                })
        })
    }

    /// True if cars following routes `a` and `b` could touch: their swept footprints overlap.
    pub fn routes_conflict(&self, a: &Route, b: &Route) -> bool {
        let f = &self.config.footprint;
        let reach = f.length().hypot(f.width());
        let boxes = |r: &Route| -> Vec<(Point2<f64>, [Point2<f64>; 4])> {
            r.poses
                .iter()
                .step_by(2)
                .chain(r.poses.last())
                .map(|p| (f.isometry(p).translation.vector.into(), f.corners(p)))
                .collect()
        };
        let (ba, bb) = (boxes(a), boxes(b));
        ba.iter().any(|(ca, qa)| {
            bb.iter()
                .any(|(cb, qb)| (ca - cb).norm() <= reach && obb_overlap(qa, qb))
        })
    }

    /// Every pair of routes from different spawn lanes whose swept footprints overlap.
    pub fn conflicting_routes(&self) -> Vec<(RouteId, RouteId)> {
        let mut out = Vec::new();
        for (i, a) in self.routes.iter().enumerate() {
            for b in &self.routes[i + 1..] {
                let same_spawn = a.id.approach == b.id.approach && a.id.lane == b.id.lane;
                if !same_spawn && self.routes_conflict(a, b) {
                    out.push((a.id, b.id));
                }
            }
        }
        out
    }
}

/// Separating-axis test of two convex quadrilaterals (corners in order).
fn obb_overlap(a: &[Point2<f64>; 4], b: &[Point2<f64>; 4]) -> bool {
    for poly in [a, b] {
        for i in 0..4 {
            let e = poly[(i + 1) % 4] - poly[i];
            let axis = Vector2::new(-e.y, e.x);
            let project = |q: &[Point2<f64>; 4]| {
                q.iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                        let v = axis.dot(&p.coords);
                        (lo.min(v), hi.max(v))
                    })
            };
            let (a0, a1) = project(a);
            let (b0, b1) = project(b);
            if a1 < b0 || b1 < a0 {
                return false;
            }
        }
    }
    true
}

/// Segment versus the footprint's box (Liang–Barsky clipping in the box frame).
fn segment_touches_box(
    p: Point2<f64>,
    q: Point2<f64>,
    footprint: &Footprint,
    pose: &Pose2,
) -> bool {
    let to_body = |w: Point2<f64>| {
        let d = w - pose.position();
        Point2::new(d.dot(&pose.heading()), d.dot(&pose.left()))
    };
    let (a, b) = (to_body(p), to_body(q));
    let lo = Point2::new(-footprint.rear_overhang(), -0.5 * footprint.width());
    let hi = Point2::new(
        footprint.length() - footprint.rear_overhang(),
        0.5 * footprint.width(),
    );
    let d = b - a;
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (pk, qk) in [
        (-d.x, a.x - lo.x),
        (d.x, hi.x - a.x),
        (-d.y, a.y - lo.y),
        (d.y, hi.y - a.y),
    ] {
        if pk == 0.0 {
            if qk < 0.0 {
                return false;
            }
        } else {
            let t = qk / pk;
            if pk < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
            if t0 > t1 {
                return false;
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_build_and_bad_ones_fail() {
        let i = Intersection::new(IntersectionConfig::default()).unwrap();
        assert_eq!(i.routes().len(), 16);
        assert_eq!(i.boundaries().len(), 4 * 5);
        let tight = IntersectionConfig {
            corner_radius: 0.01,
            lane_width: 0.2,
            ..IntersectionConfig::default()
        };
        assert!(matches!(
            Intersection::new(tight),
            Err(IntersectionError::TooTight {
                movement: Movement::Right,
                ..
            })
        ));
        let bad = IntersectionConfig {
            lane_width: f64::NAN,
            ..IntersectionConfig::default()
        };
        assert!(Intersection::new(bad).is_err());
        // Finite but absurd: refused before sampling the routes every 2 cm.
        let huge = IntersectionConfig {
            approach_length: 1e300,
            ..IntersectionConfig::default()
        };
        assert_eq!(
            Intersection::new(huge).err(),
            Some(IntersectionError::TooLarge {
                name: "approach_length",
                value: 1e300,
                max: Intersection::MAX_DIMENSION_M
            })
        );
    }

    #[test]
    fn box_segment_test() {
        let f = Footprint::new(0.4, 0.2, 0.1).unwrap();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        assert!(segment_touches_box(
            Point2::new(0.0, -1.0),
            Point2::new(0.0, 1.0),
            &f,
            &pose
        ));
        assert!(!segment_touches_box(
            Point2::new(0.35, -1.0),
            Point2::new(0.35, 1.0),
            &f,
            &pose
        ));
        assert!(segment_touches_box(
            Point2::new(0.0, 0.0),
            Point2::new(0.01, 0.0),
            &f,
            &pose
        ));
        assert!(!segment_touches_box(
            Point2::new(-0.5, 0.15),
            Point2::new(0.5, 0.15),
            &f,
            &pose
        ));
    }
}
