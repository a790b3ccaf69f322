//! Worlds for the AutoDRIVE digital twins (work in progress).
#![forbid(unsafe_code)]
#![deny(missing_docs)]

mod field;
mod image;
mod map;
mod pose;
mod region;
mod walls;

pub use field::{DistanceField, squared_edt};
pub use map::{
    CellState, ColorHandling, GridFrame, LoadOptions, MapError, MapMetadata, MapMode, MapProblem,
    OccupancyGrid,
};
pub use pose::{Pose2, wrap_angle};
pub use region::{DrivableRegion, RegionError};
pub use walls::{WallError, WallOptions, Walls};
