//! Collisions: vehicle footprints as oriented boxes, vehicle–wall and vehicle–vehicle contacts.
//!
//! Narrow phase: parry2d's contact queries (GJK/EPA for box–box, the polyline's BVH for box–wall).
//! Broad phase: cars' axis-aligned boxes are sorted by `min x` and swept (sort-and-sweep), so only
//! overlapping pairs reach the narrow phase; against walls, each loop's AABB is tested first and
//! then its BVH. [`CollisionWorld::check`] reuses its buffers: no allocation per step once warm.

use nalgebra::{Isometry2, Point2, Translation2, Vector2};
use parry2d_f64::query;
use parry2d_f64::shape::Cuboid;

use crate::pose::Pose2;
use crate::walls::Walls;

/// Why a footprint is invalid.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum FootprintError {
    /// A dimension is not positive and finite, or the overhang is outside the body.
    #[error(
        "invalid footprint: length {length} m, width {width} m, rear overhang {rear_overhang} m"
    )]
    Invalid {
        /// Length, m.
        length: f64,
        /// Width, m.
        width: f64,
        /// Rear overhang, m.
        rear_overhang: f64,
    },
}

/// A vehicle's footprint: a `length × width` box around its reference point (the rear-axle
/// centre, x forward, y left), extending `rear_overhang` m behind it.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Footprint {
    length: f64,
    width: f64,
    rear_overhang: f64,
}

impl Footprint {
    /// A footprint; errors unless `length`, `width` are positive and `0 <= rear_overhang < length`.
    pub fn new(length: f64, width: f64, rear_overhang: f64) -> Result<Self, FootprintError> {
        let ok = length.is_finite()
            && width.is_finite()
            && rear_overhang.is_finite()
            && length > 0.0
            && width > 0.0
            && (0.0..length).contains(&rear_overhang);
        if ok {
            Ok(Self {
                length,
                width,
                rear_overhang,
            })
        } else {
            Err(FootprintError::Invalid {
                length,
                width,
                rear_overhang,
            })
        }
    }

    /// Nigel (PARAMETERS.md, AutoDRIVE): 0.31847 m × 0.175 m, wheelbase 0.1415 m; the overhangs
    /// are not published and are taken equal: (0.31847 − 0.1415) / 2 = 0.088485 m.
    pub fn nigel() -> Self {
        Self {
            length: 0.31847,
            width: 0.175,
            rear_overhang: (0.31847 - 0.1415) / 2.0,
        }
    }

    /// The F1TENTH car (AutoDRIVE sim-racing guide): 0.50 m × 0.27 m, rear overhang 0.08 m.
    pub fn f1tenth() -> Self {
        Self {
            length: 0.50,
            width: 0.27,
            rear_overhang: 0.08,
        }
    }

    /// Length, m.
    pub fn length(&self) -> f64 {
        self.length
    }

    /// Width, m.
    pub fn width(&self) -> f64 {
        self.width
    }

    /// Distance from the rear bumper to the reference point, m.
    pub fn rear_overhang(&self) -> f64 {
        self.rear_overhang
    }

    /// Body-frame x of the box centre, m.
    pub fn center_offset(&self) -> f64 {
        0.5 * self.length - self.rear_overhang
    }

    /// The box as a parry shape (centred on its own origin).
    pub fn cuboid(&self) -> Cuboid {
        Cuboid::new(Vector2::new(0.5 * self.length, 0.5 * self.width))
    }

    /// The box centre's pose in the world for a vehicle at `pose`.
    pub fn isometry(&self, pose: &Pose2) -> Isometry2<f64> {
        pose.isometry() * Translation2::new(self.center_offset(), 0.0)
    }

    /// Corners in the world, counter-clockwise from rear-right.
    pub fn corners(&self, pose: &Pose2) -> [Point2<f64>; 4] {
        let (r, f) = (-self.rear_overhang, self.length - self.rear_overhang);
        let h = 0.5 * self.width;
        [
            pose.transform_point(Point2::new(r, -h)),
            pose.transform_point(Point2::new(f, -h)),
            pose.transform_point(Point2::new(f, h)),
            pose.transform_point(Point2::new(r, h)),
        ]
    }

    /// Axis-aligned bounds (min, max) in the world.
    pub fn aabb(&self, pose: &Pose2) -> (Point2<f64>, Point2<f64>) {
        let c = self.corners(pose);
        let mut lo = c[0];
        let mut hi = c[0];
        for p in &c[1..] {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        (lo, hi)
    }
}

/// A contact between a car and a wall or another car.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Contact {
    /// Deepest point of the first car's footprint in the other body, m (world).
    pub point_on_car: Point2<f64>,
    /// Corresponding point on the other body's surface, m (world).
    pub point_on_other: Point2<f64>,
    /// Unit normal pointing from the first car towards the other body: pushing the car along
    /// `-normal` by `depth` separates them.
    pub normal: Vector2<f64>,
    /// Penetration depth, m (≥ 0).
    pub depth: f64,
}

impl Contact {
    fn from_parry(c: query::Contact) -> Self {
        Self {
            point_on_car: c.point1,
            point_on_other: c.point2,
            normal: *c.normal1,
            depth: (-c.dist).max(0.0),
        }
    }
}

/// A collision found by [`CollisionWorld::check`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Collision {
    /// Car `car` touches a wall loop.
    Wall {
        /// Index of the car.
        car: usize,
        /// Index of the wall loop.
        wall: usize,
        /// The contact.
        contact: Contact,
    },
    /// Cars `a < b` touch; the contact is seen from `a`.
    Car {
        /// First car.
        a: usize,
        /// Second car.
        b: usize,
        /// The contact.
        contact: Contact,
    },
}

/// Walls plus buffers for per-step collision checks of many cars.
#[derive(Debug, Clone)]
pub struct CollisionWorld {
    walls: Walls,
    wall_boxes: Vec<(Point2<f64>, Point2<f64>)>,
    /// (min x, max x, min y, max y, car) per car, sorted by min x.
    boxes: Vec<(f64, f64, f64, f64, usize)>,
}

impl CollisionWorld {
    /// A world with these walls.
    pub fn new(walls: Walls) -> Self {
        let wall_boxes = walls
            .polylines()
            .iter()
            .map(|p| {
                let a = p.local_aabb();
                (a.mins, a.maxs)
            })
            .collect();
        Self {
            walls,
            wall_boxes,
            boxes: Vec::new(),
        }
    }

    /// The walls.
    pub fn walls(&self) -> &Walls {
        &self.walls
    }

    /// All contacts between the cars (footprint `footprints[i]` at `poses[i]`) and the walls and
    /// each other, into `out` (cleared first). Cars beyond the shorter of the two slices are ignored.
    /// The walls are polylines without an inside, so a car wholly within a solid region (placed
    /// there, not driven: a driven car touches a wall first) has no wall contact; test such a
    /// placement with the track's distance field or region.
    pub fn check(&mut self, footprints: &[Footprint], poses: &[Pose2], out: &mut Vec<Collision>) {
        out.clear();
        let n = footprints.len().min(poses.len());
        self.boxes.clear();
        for i in 0..n {
            if !poses[i].is_finite() {
                continue;
            }
            let (lo, hi) = footprints[i].aabb(&poses[i]);
            self.boxes.push((lo.x, hi.x, lo.y, hi.y, i));
        }
        // Cars versus walls.
        for &(x0, x1, y0, y1, i) in &self.boxes {
            let iso = footprints[i].isometry(&poses[i]);
            let cuboid = footprints[i].cuboid();
            for (w, (lo, hi)) in self.wall_boxes.iter().enumerate() {
                if x1 < lo.x || x0 > hi.x || y1 < lo.y || y0 > hi.y {
                    continue;
                }
                let wall = &self.walls.polylines()[w];
                if let Ok(Some(c)) =
                    query::contact(&iso, &cuboid, &Isometry2::identity(), wall, 0.0)
                {
                    out.push(Collision::Wall {
                        car: i,
                        wall: w,
                        contact: Contact::from_parry(c),
                    });
                }
            }
        }
        // Cars versus cars: sort and sweep along x.
        self.boxes.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        for k in 0..self.boxes.len() {
            let (_, x1, y0, y1, i) = self.boxes[k];
            for &(bx0, _, by0, by1, j) in &self.boxes[k + 1..] {
                if bx0 > x1 {
                    break;
                }
                if by1 < y0 || by0 > y1 {
                    continue;
                }
                let (a, b) = (i.min(j), i.max(j));
                let (ia, ib) = (
                    footprints[a].isometry(&poses[a]),
                    footprints[b].isometry(&poses[b]),
                );
                if let Ok(Some(c)) = query::contact(
                    &ia,
                    &footprints[a].cuboid(),
                    &ib,
                    &footprints[b].cuboid(),
                    0.0,
                ) {
                    out.push(Collision::Car {
                        a,
                        b,
                        contact: Contact::from_parry(c),
                    });
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square_walls() -> Walls {
        // A 4 m square room, drivable inside (counter-clockwise).
        Walls::from_loops(vec![vec![
            Point2::new(0.0, 0.0),
            Point2::new(4.0, 0.0),
            Point2::new(4.0, 4.0),
            Point2::new(0.0, 4.0),
        ]])
        .unwrap()
    }

    #[test]
    fn presets_and_validation() {
        let n = Footprint::nigel();
        assert!((n.center_offset() - 0.1415 / 2.0).abs() < 1e-12);
        assert!(Footprint::new(0.3, -0.1, 0.0).is_err());
        assert!(Footprint::new(0.3, 0.1, 0.3).is_err());
        assert!(Footprint::new(f64::NAN, 0.1, 0.0).is_err());
    }

    #[test]
    fn wall_contact_has_point_normal_and_depth() {
        let mut world = CollisionWorld::new(square_walls());
        let f = Footprint::new(0.4, 0.2, 0.1).unwrap();
        // Facing +x with the front bumper 0.05 m past the wall at x = 4.
        let pose = Pose2::new(3.75, 2.0, 0.0);
        let mut out = Vec::new();
        world.check(&[f], &[pose], &mut out);
        assert_eq!(out.len(), 1);
        let Collision::Wall {
            car: 0, contact, ..
        } = out[0]
        else {
            panic!("{out:?}")
        };
        assert!((contact.depth - 0.05).abs() < 1e-9, "{contact:?}");
        assert!((contact.point_on_other.x - 4.0).abs() < 1e-9);
        assert!(contact.normal.x.abs() > 0.99);
        world.check(&[f], &[Pose2::new(2.0, 2.0, 0.3)], &mut out);
        assert!(out.is_empty());
    }

    #[test]
    fn car_car_contact_matches_the_generic_query() {
        let mut world = CollisionWorld::new(square_walls());
        let f = Footprint::new(0.4, 0.2, 0.1).unwrap();
        // Side by side, 0.15 m apart centre to centre: 0.05 m overlap along y.
        let poses = [Pose2::new(2.0, 2.0, 0.0), Pose2::new(2.0, 2.15, 0.0)];
        let mut out = Vec::new();
        world.check(&[f, f], &poses, &mut out);
        let Some(Collision::Car {
            a: 0,
            b: 1,
            contact,
        }) = out.first().copied()
        else {
            panic!("{out:?}")
        };
        assert!((contact.depth - 0.05).abs() < 1e-9, "{contact:?}");
        assert!((contact.normal - Vector2::new(0.0, 1.0)).norm() < 1e-9);
        // Rotated by 90° about its reference point, car 1 pokes its nose into car 0.
        let poses = [
            Pose2::new(2.0, 2.0, 0.0),
            Pose2::new(2.1, 2.35, -std::f64::consts::FRAC_PI_2),
        ];
        world.check(&[f, f], &poses, &mut out);
        let Some(Collision::Car { contact, .. }) = out.first().copied() else {
            panic!("{out:?}")
        };
        // Car 1's nose reaches y = 2.35 - 0.3 = 2.05, car 0's side is at y = 2.1.
        assert!((contact.depth - 0.05).abs() < 1e-6, "{contact:?}");
        assert!((contact.normal - Vector2::new(0.0, 1.0)).norm() < 1e-6);
    }

    #[test]
    fn car_contacts_match_brute_force() {
        let mut world = CollisionWorld::new(square_walls());
        let f = Footprint::nigel();
        let poses: Vec<Pose2> = (0..16)
            .map(|k| {
                let k = f64::from(k);
                Pose2::new(1.0 + (k * 0.37) % 1.5, 1.0 + (k * 0.61) % 1.5, k)
            })
            .collect();
        let feet = vec![f; 16];
        let mut out = Vec::new();
        world.check(&feet, &poses, &mut out);
        let mut pairs: Vec<(usize, usize)> = out
            .iter()
            .filter_map(|c| match c {
                Collision::Car { a, b, .. } => Some((*a, *b)),
                _ => None,
            })
            .collect();
        pairs.sort_unstable();
        let mut brute = Vec::new();
        for a in 0..16 {
            for b in a + 1..16 {
                let hit = query::intersection_test(
                    &f.isometry(&poses[a]),
                    &f.cuboid(),
                    &f.isometry(&poses[b]),
                    &f.cuboid(),
                )
                .unwrap();
                if hit {
                    brute.push((a, b));
                }
            }
        }
        assert_eq!(pairs, brute);
        assert!(!brute.is_empty());
    }
}
