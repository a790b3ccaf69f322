//! Worlds for the AutoDRIVE digital twins: race tracks built from the occupancy-grid maps of real
//! F1TENTH tracks, the paper's 4-lane 4-way intersection, collisions and a top-down renderer.
//!
//! ```
//! use av_scenario::{Footprint, LapCounter, RayCast2d, StartGrid, Track};
//!
//! fn main() -> Result<(), Box<dyn std::error::Error>> {
//!     // The embedded Porto map (BSD 2-Clause) with a centerline derived from the map alone.
//!     let track = Track::porto()?;
//!     assert_eq!(track.checkpoints().len(), 19); // gates A to S
//!     let start = track.start_poses(&StartGrid::default(), 2)[0];
//!
//!     // Either wall model answers the LIDAR's ray casts: polylines (BVH) or the distance field.
//!     let ahead = track.walls().cast_ray(start.position(), start.heading(), 10.0);
//!     let marched = track.field().cast_ray(start.position(), start.heading(), 10.0);
//!     assert!((ahead.unwrap() - marched.unwrap()).abs() < track.grid().resolution());
//!
//!     // Along-track coordinates and lap counting by gates passed in order.
//!     let f = track.frenet(start.position());
//!     assert!(f.d > 0.0); // the first car starts left of the centerline
//!     let mut laps = LapCounter::new();
//!     let next = start.position() + start.heading() * 0.6; // over the start line
//!     laps.update(track.checkpoints(), start.position(), next);
//!     assert_eq!(laps.next_gate(track.checkpoints()), 1);
//!     assert!(track.clearance(start.position()) > 0.5 * Footprint::f1tenth().width());
//!     Ok(())
//! }
//! ```
//!
//! # Design
//!
//! A map is read the way ROS `map_server` reads it ([`OccupancyGrid`]: YAML + PGM/PNG, trinary
//! interpretation), because every F1TENTH track is published that way. On the
//! f1tenth_racetracks maps the outside of the track is free space too, so the **drivable region**
//! is a 4-connected flood fill from the start pose or the published centerline
//! ([`DrivableRegion`]); unknown cells are never drivable. Two wall models are derived from it and
//! both implement [`RayCast2d`] (av-sensors' LIDAR trait), so a LIDAR can use either and tests can
//! compare them:
//! - [`Walls`]: the region's contours, traced by marching squares and simplified by
//!   Douglas–Peucker to within a quarter cell, as parry2d [`Polyline`](parry2d_f64::shape::Polyline)s
//!   with their BVH: exact ray casts and contacts;
//! - [`DistanceField`]: the exact Euclidean distance transform (Felzenszwalb–Huttenlocher), signed,
//!   for O(1) clearance queries and ray marching as in f1tenth_gym.
//!
//! When a track publishes no centerline (Porto), [`derive_centerline`] finds the curve equidistant
//! from the outer wall and the infield (a Voronoi split: no skeleton spurs), smooths it without
//! shrinkage and orients it by a start pose. [`ClosedPath`] gives arc length and Frenet
//! coordinates; [`Checkpoints`] and [`LapCounter`] count laps by gates passed in order, which
//! cannot be gamed by reversing over the line or cutting the infield.
//!
//! The [`Intersection`] builder lays out the cooperative study's 4-lane 4-way intersection for
//! Nigel (defaults documented on [`IntersectionConfig`]); [`CollisionWorld`] checks oriented-box
//! [`Footprint`]s against walls and each other with a sort-and-sweep broad phase.
//!
//! # Units, frames, signs
//!
//! SI units throughout (m, rad, s). World frame: x, y in the ground plane, z up; a [`Pose2`]'s yaw
//! is counter-clockwise from +x. Vehicle frame at the rear-axle centre: x forward, y left. Frenet
//! offset `d` is positive to the **left** of the direction of travel. Grids: row 0 is the bottom
//! (min y) row, as in `nav_msgs/OccupancyGrid`; row 0 of a map *image* is its top.
//!
//! # Features
//!
//! - `serde`: `Serialize`/`Deserialize` for maps' metadata, grids, poses, options, gates and the
//!   intersection's configuration and routes.
//! - `render`: `Canvas`, a top-down PNG renderer of tracks, intersections, cars, LIDAR rays,
//!   checkpoints and trails (see `examples/render.rs`).
//!
//! # Data
//!
//! Porto is embedded ([`PORTO_PGM`], [`PORTO_YAML`], licence [`PORTO_LICENSE`]: BSD 2-Clause,
//! Copyright (c) 2025, AutoDRIVE). The f1tenth_racetracks maps are GPL-3.0 and are not part of this
//! crate: load them from a folder with [`Track::load_f1tenth`].
#![forbid(unsafe_code)]
#![deny(missing_docs)]

mod checkpoints;
mod collision;
mod csv;
mod derive;
mod field;
mod image;
mod intersection;
mod map;
mod path;
mod pose;
mod region;
#[cfg(feature = "render")]
mod render;
mod track;
mod walls;

pub use av_sensors::RayCast2d;
pub use checkpoints::{
    CheckpointError, Checkpoints, Crossing, Gate, LapCounter, LapEvent, StartGrid, gate_name,
};
pub use collision::{Collision, CollisionWorld, Contact, Footprint, FootprintError};
pub use csv::{
    CenterlinePoint, CsvError, RacelinePoint, parse_centerline_csv, parse_raceline_csv,
    read_centerline_csv, read_raceline_csv,
};
pub use derive::{CenterlineError, CenterlineOptions, derive_centerline, orient};
pub use field::{DistanceField, GridSizeError, squared_edt};
pub use intersection::{
    Arm, Boundary, BoundaryKind, ConflictZone, GoalRegion, Intersection, IntersectionConfig,
    IntersectionError, Lane, LaneViolation, Movement, Route, RouteId,
};
pub use map::{
    CellState, ColorHandling, GridFrame, LoadOptions, MapError, MapMetadata, MapMode, MapProblem,
    OccupancyGrid,
};
pub use path::{ClosedPath, Frenet, PathError, ProgressTracker};
pub use pose::{Pose2, wrap_angle};
pub use region::{DrivableRegion, RegionError};
#[cfg(feature = "render")]
pub use render::{Canvas, Rgb};
pub use track::{
    PORTO_LICENSE, PORTO_PGM, PORTO_START, PORTO_YAML, Track, TrackError, TrackOptions,
};
pub use walls::{WallError, WallOptions, Walls};

/// The README's examples, compiled and run as doc tests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
