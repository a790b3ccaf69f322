//! A race track: map, drivable region, distance field, walls, centerline, checkpoints.

use std::path::{Path, PathBuf};

use nalgebra::Point2;

use crate::checkpoints::{CheckpointError, Checkpoints, StartGrid};
use crate::csv::{CenterlinePoint, CsvError, read_centerline_csv, read_raceline_csv};
use crate::derive::{CenterlineError, CenterlineOptions, derive_centerline};
use crate::field::DistanceField;
use crate::map::{LoadOptions, MapError, MapMetadata, OccupancyGrid};
use crate::path::{ClosedPath, Frenet, PathError};
use crate::pose::Pose2;
use crate::region::{DrivableRegion, RegionError};
use crate::walls::{WallError, WallOptions, Walls};

/// The Porto map (BSD 2-Clause, AutoDRIVE / f1tenth_simulator), embedded.
pub const PORTO_PGM: &[u8] = include_bytes!("../assets/porto/Porto.pgm");
/// The Porto map's YAML, embedded.
pub const PORTO_YAML: &str = include_str!("../assets/porto/Porto.yaml");
/// The Porto map's licence notice.
pub const PORTO_LICENSE: &str = include_str!("../assets/porto/LICENSE");

/// Porto's default start pose: f1tenth_simulator's default (0, 0, 0), which lies on the lower
/// straight; facing +x gives a counter-clockwise lap.
pub const PORTO_START: Pose2 = Pose2::new(0.0, 0.0, 0.0);

/// Why a track could not be built.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrackError {
    /// The map could not be loaded.
    #[error(transparent)]
    Map(#[from] MapError),
    /// A CSV could not be read.
    #[error(transparent)]
    Csv(#[from] CsvError),
    /// No drivable region.
    #[error(transparent)]
    Region(#[from] RegionError),
    /// Walls could not be traced.
    #[error(transparent)]
    Walls(#[from] WallError),
    /// No centerline could be derived.
    #[error(transparent)]
    Centerline(#[from] CenterlineError),
    /// A path is degenerate.
    #[error(transparent)]
    Path(#[from] PathError),
    /// Checkpoints could not be placed.
    #[error(transparent)]
    Checkpoints(#[from] CheckpointError),
}

/// Options of track construction.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct TrackOptions {
    /// Wall tracing.
    pub walls: WallOptions,
    /// Centerline derivation (used when no centerline is given).
    pub centerline: CenterlineOptions,
    /// Number of checkpoint gates (19: A to S).
    pub checkpoint_count: usize,
    /// Drive the lap the other way.
    pub reverse: bool,
    /// Map loading.
    pub load: LoadOptions,
}

impl Default for TrackOptions {
    fn default() -> Self {
        Self {
            walls: WallOptions::default(),
            centerline: CenterlineOptions::default(),
            checkpoint_count: Checkpoints::DEFAULT_COUNT,
            reverse: false,
            load: LoadOptions::default(),
        }
    }
}

/// A race track built from an occupancy-grid map.
#[derive(Debug, Clone)]
pub struct Track {
    name: String,
    grid: OccupancyGrid,
    region: DrivableRegion,
    field: DistanceField,
    walls: Walls,
    centerline: ClosedPath,
    widths: Option<Vec<(f64, f64)>>,
    raceline: Option<ClosedPath>,
    checkpoints: Checkpoints,
}

impl Track {
    /// The embedded Porto track with its derived centerline (from [`PORTO_START`], counter-clockwise).
    pub fn porto() -> Result<Self, TrackError> {
        Self::porto_with(&TrackOptions::default())
    }

    /// The embedded Porto track with options.
    pub fn porto_with(options: &TrackOptions) -> Result<Self, TrackError> {
        let grid = Self::porto_map()?;
        let mut options = *options;
        options.centerline.start = options.centerline.start.or(Some(PORTO_START));
        Self::from_map("Porto", grid, &options)
    }

    /// The embedded Porto occupancy grid.
    pub fn porto_map() -> Result<OccupancyGrid, MapError> {
        let yaml = Path::new("assets/porto/Porto.yaml");
        let meta = MapMetadata::parse(PORTO_YAML, yaml)?;
        OccupancyGrid::from_checked_image_bytes(
            &meta,
            PORTO_PGM,
            Path::new("assets/porto/Porto.pgm"),
            &LoadOptions::default(),
        )
    }

    /// A track from a map alone: the drivable region is the largest free component (or the one
    /// holding the start pose, if given), which must not reach the map's border
    /// ([`RegionError::OpenToTheBorder`]); the centerline is derived (see [`derive_centerline`]).
    pub fn from_map(
        name: &str,
        grid: OccupancyGrid,
        options: &TrackOptions,
    ) -> Result<Self, TrackError> {
        let region = match options.centerline.start {
            Some(p) => DrivableRegion::flood_fill(&grid, &[p.position()])?,
            None => DrivableRegion::largest_free_component(&grid)?,
        }
        .enclosed()?;
        let field = DistanceField::new(&region);
        let walls = Walls::trace(&field, &options.walls)?;
        let mut centerline = derive_centerline(&field, &options.centerline)?;
        if options.reverse {
            centerline = centerline.reversed();
        }
        Self::assemble(
            name, grid, region, field, walls, centerline, None, None, options,
        )
    }

    /// A track from a map and a published centerline: the drivable region is flood-filled from the
    /// centerline points, and must not reach the map's border ([`RegionError::OpenToTheBorder`]).
    pub fn from_map_and_centerline(
        name: &str,
        grid: OccupancyGrid,
        centerline: &[CenterlinePoint],
        options: &TrackOptions,
    ) -> Result<Self, TrackError> {
        let seeds: Vec<Point2<f64>> = centerline.iter().map(|c| c.position).collect();
        let region = DrivableRegion::flood_fill(&grid, &seeds)?.enclosed()?;
        let field = DistanceField::new(&region);
        let walls = Walls::trace(&field, &options.walls)?;
        let mut path = ClosedPath::new(seeds)?;
        let mut widths: Vec<(f64, f64)> = centerline
            .iter()
            .map(|c| (c.width_right, c.width_left))
            .collect();
        if path.len() != widths.len() {
            // Duplicates were dropped: widths no longer line up with vertices.
            widths.clear();
        }
        if options.reverse {
            path = path.reversed();
            if !widths.is_empty() {
                widths[1..].reverse();
                for w in &mut widths {
                    *w = (w.1, w.0);
                }
            }
        }
        let widths = (!widths.is_empty()).then_some(widths);
        Self::assemble(
            name, grid, region, field, walls, path, widths, None, options,
        )
    }

    /// A track from an f1tenth_racetracks folder: `dir/NAME_map.yaml`, `dir/NAME_centerline.csv`
    /// and, if present, `dir/NAME_raceline.csv`.
    pub fn load_f1tenth(dir: impl AsRef<Path>, name: &str) -> Result<Self, TrackError> {
        Self::load_f1tenth_with(dir, name, &TrackOptions::default())
    }

    /// [`Track::load_f1tenth`] with options.
    pub fn load_f1tenth_with(
        dir: impl AsRef<Path>,
        name: &str,
        options: &TrackOptions,
    ) -> Result<Self, TrackError> {
        let dir = dir.as_ref();
        let file = |suffix: &str| -> PathBuf { dir.join(format!("{name}_{suffix}")) };
        let grid = OccupancyGrid::load_with(file("map.yaml"), &options.load)?;
        let centerline = read_centerline_csv(file("centerline.csv"))?;
        let mut track = Self::from_map_and_centerline(name, grid, &centerline, options)?;
        let raceline_file = file("raceline.csv");
        if raceline_file.exists() {
            let r = read_raceline_csv(raceline_file)?;
            let path = ClosedPath::new(r.iter().map(|p| p.position).collect())?;
            track.raceline = Some(if options.reverse {
                path.reversed()
            } else {
                path
            });
        }
        Ok(track)
    }

    #[allow(clippy::too_many_arguments)]
    fn assemble(
        name: &str,
        grid: OccupancyGrid,
        region: DrivableRegion,
        field: DistanceField,
        walls: Walls,
        centerline: ClosedPath,
        widths: Option<Vec<(f64, f64)>>,
        raceline: Option<ClosedPath>,
        options: &TrackOptions,
    ) -> Result<Self, TrackError> {
        let checkpoints = Checkpoints::evenly_spaced(
            &centerline,
            options.checkpoint_count,
            &field,
            grid.resolution(),
            10.0,
        )?;
        Ok(Self {
            name: name.to_string(),
            grid,
            region,
            field,
            walls,
            centerline,
            widths,
            raceline,
            checkpoints,
        })
    }

    /// The track's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The occupancy grid.
    pub fn grid(&self) -> &OccupancyGrid {
        &self.grid
    }

    /// The drivable region.
    pub fn region(&self) -> &DrivableRegion {
        &self.region
    }

    /// The signed distance field (implements `RayCast2d`).
    pub fn field(&self) -> &DistanceField {
        &self.field
    }

    /// The wall polylines (implement `RayCast2d`).
    pub fn walls(&self) -> &Walls {
        &self.walls
    }

    /// The centerline, in the racing direction, starting on the start/finish line.
    pub fn centerline(&self) -> &ClosedPath {
        &self.centerline
    }

    /// Published track widths (right, left), m, per centerline vertex, if any.
    pub fn widths(&self) -> Option<&[(f64, f64)]> {
        self.widths.as_deref()
    }

    /// The published raceline, if any.
    pub fn raceline(&self) -> Option<&ClosedPath> {
        self.raceline.as_ref()
    }

    /// The checkpoint gates.
    pub fn checkpoints(&self) -> &Checkpoints {
        &self.checkpoints
    }

    /// Lap length (centerline length), m.
    pub fn lap_length(&self) -> f64 {
        self.centerline.length()
    }

    /// Along-track coordinates of a point.
    pub fn frenet(&self, p: Point2<f64>) -> Frenet {
        self.centerline.project(p)
    }

    /// Clearance, m, at a point (0 outside the drivable region).
    pub fn clearance(&self, p: Point2<f64>) -> f64 {
        self.field.clearance(p)
    }

    /// Start poses of `count` cars.
    pub fn start_poses(&self, grid: &StartGrid, count: usize) -> Vec<Pose2> {
        grid.poses(&self.centerline, count)
    }
}
