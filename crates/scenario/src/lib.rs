//! Worlds for the AutoDRIVE digital twins (work in progress).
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
pub use field::{DistanceField, squared_edt};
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
