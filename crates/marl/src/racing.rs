//! The racing environment: F1TENTH cars head to head on a race track (the paper's "Competitive
//! Multi-Agent Scenario").

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::Arc;

use av_scenario::{
    Collision, CollisionWorld, Footprint, LapCounter, OccupancyGrid, Pose2 as TrackPose,
    ProgressTracker, StartGrid, Track, TrackError, TrackOptions, read_centerline_csv,
};
use av_sensors::{
    GaussianNoise, Lidar2d, LidarConfig, RayCast2d, SegmentGrid, SensorError, UpdateClock,
};
use av_vehicle_dynamics::Pose2;
use nalgebra::{Isometry3, Point2, Vector2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::car::MAX_PHYSICS_DT;
use crate::{
    ActionError, Actions, Car, CarConfig, CarError, EnvSpec, EpisodeStats, Info, ParallelEnv,
    Space, SpeedObservation, StepOutput,
};

/// Throttle of each index of the action's first branch with the paper's levels
/// ({0.1, 0.5, 1.0}); [`RacingConfig::throttle_levels`] can change them.
pub const THROTTLE_LEVELS: [f64; 3] = [0.1, 0.5, 1.0];

/// The most throttle levels [`RacingConfig::throttle_levels`] accepts.
pub const MAX_THROTTLE_LEVELS: usize = 16;
/// Normalised steer of each index of the action's second branch with the paper's three levels
/// (positive = left); [`RacingConfig::steer_levels`] can make the branch finer ([`steer_level`]).
pub const STEER_LEVELS: [f64; 3] = [-1.0, 0.0, 1.0];

/// The most steer levels [`RacingConfig::steer_levels`] accepts.
pub const MAX_STEER_LEVELS: usize = 101;

/// Normalised steer (positive = left) of index `index` of a steer branch of `levels` levels
/// (odd, at least 3): evenly spaced from full right (index 0, −1) through straight ahead (the
/// middle index, 0) to full left (index `levels − 1`, +1). With 3 levels: [`STEER_LEVELS`].
/// An index past the end gives full left; `levels` below 3 is taken as 3, and an even count as
/// the odd one below it (so that the middle index is straight ahead).
pub fn steer_level(index: usize, levels: usize) -> f64 {
    let last = 2 * ((levels.max(3) - 1) / 2);
    -1.0 + 2.0 * index.min(last) as f64 / last as f64
}

/// How many inputs [`RacingConfig::opponent_observation`] adds at the end of the observation.
pub const OPPONENT_INPUTS: usize = 4;

/// How many inputs [`RacingConfig::feedback_observation`] adds after the LIDAR's.
pub const FEEDBACK_INPUTS: usize = 2;

/// Where the track comes from.
#[derive(Debug, Clone, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum TrackSource {
    /// The embedded Porto map with its derived centerline (the paper's track).
    #[default]
    Porto,
    /// An f1tenth_racetracks folder: `dir/NAME_map.yaml`, `dir/NAME_centerline.csv` (and
    /// `NAME_raceline.csv` if present), as [`Track::load_f1tenth`] reads it.
    F1tenth {
        /// The folder.
        dir: PathBuf,
        /// The track's name.
        name: String,
    },
    /// Any map_server map (YAML + image) with, optionally, a centerline CSV (`x, y, w_tr_right,
    /// w_tr_left`, as f1tenth_racetracks writes it); without one the centerline is derived from
    /// the map ([`Track::from_map`]).
    Files {
        /// The map's YAML file.
        map_yaml: PathBuf,
        /// The centerline CSV, if any.
        centerline_csv: Option<PathBuf>,
    },
}

impl TrackSource {
    /// Loads the track.
    ///
    /// # Errors
    /// The scenario crate's [`TrackError`].
    pub fn load(&self) -> Result<Track, TrackError> {
        match self {
            TrackSource::Porto => Track::porto(),
            TrackSource::F1tenth { dir, name } => Track::load_f1tenth(dir, name),
            TrackSource::Files {
                map_yaml,
                centerline_csv,
            } => {
                let name = map_yaml
                    .file_stem()
                    .map_or_else(|| "track".to_string(), |s| s.to_string_lossy().into_owned());
                let grid = OccupancyGrid::load(map_yaml)?;
                let options = TrackOptions::default();
                match centerline_csv {
                    Some(csv) => {
                        let centerline = read_centerline_csv(csv)?;
                        Track::from_map_and_centerline(&name, grid, &centerline, &options)
                    }
                    None => Track::from_map(&name, grid, &options),
                }
            }
        }
    }
}

/// Reward terms (see [`RacingEnv`] for how they combine).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default))]
pub struct RacingRewards {
    /// Per checkpoint gate passed (paper: +0.01).
    pub checkpoint: f64,
    /// Per lap completed (paper: +0.1).
    pub lap: f64,
    /// For a lap faster than every earlier one (paper: +0.7).
    pub best_lap: f64,
    /// On a collision with a wall or another car (paper: −1).
    pub collision: f64,
    /// Extension: added to [`collision`](Self::collision) on a contact with another car, paid to
    /// both cars of the contact (the paper has none: 0). Negative makes contacts cost more than
    /// walls, so that a car learns to keep clear of the other one without fearing the walls more.
    /// A decision with a wall and a contact pays `collision` once plus `contact`; a car stopped
    /// by a wall and then hit by another car in the same decision is in a contact too.
    pub contact: f64,
    /// Per m/s of speed on every step without a collision (paper: 0.01·v).
    pub speed: f64,
    /// Extension: per overtake, paid to the car that moved ahead (the paper has none: 0). Counted
    /// as the `overtakes` metric is: from behind another car by race distance to ahead of it,
    /// neither having just restarted. The passed car loses nothing, so defending does not pay.
    pub overtake: f64,
}

impl Default for RacingRewards {
    /// The paper's values.
    fn default() -> Self {
        Self {
            checkpoint: 0.01,
            lap: 0.1,
            best_lap: 0.7,
            collision: -1.0,
            contact: 0.0,
            speed: 0.01,
            overtake: 0.0,
        }
    }
}

/// Configuration of a [`RacingEnv`]; a serialized configuration may leave out any field (the
/// default's is taken).
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default))]
pub struct RacingConfig {
    /// The track (Porto by default).
    pub track: TrackSource,
    /// Number of cars, each with its own policy (2).
    pub cars: usize,
    /// Physics step, s (0.01, the F1TENTH preset's).
    pub physics_dt: f64,
    /// Time between decisions, s (0.02: 50 Hz); a whole number of physics steps.
    pub decision_period: f64,
    /// LIDAR scan rate, Hz (40, the Hokuyo UST-10LX twin's; PARAMETERS.md).
    pub lidar_rate_hz: f64,
    /// LIDAR beams, evenly over the field of view, both ends included (27).
    pub lidar_beams: usize,
    /// LIDAR field of view, degrees, centred ahead (270; below 360 with more than one beam).
    pub lidar_fov_deg: f64,
    /// LIDAR range, m; a miss reads this (10).
    pub lidar_range: f64,
    /// Episode time limit, s: an episode this long is truncated (60).
    pub time_limit_s: f64,
    /// End a car's episode when it completes a lap (the original's one-lap episodes; off).
    pub one_lap_episodes: bool,
    /// Reward terms (the paper's).
    pub rewards: RacingRewards,
    /// Arc length of the first grid slot, m (negative: behind the line; −0.5).
    pub grid_first_s: f64,
    /// Phase shift between grid slots along the centerline, m (1.0: two car lengths).
    pub grid_spacing: f64,
    /// Lateral offset of the slots, m, alternating left and right (0.3).
    pub grid_lateral_offset: f64,
    /// The observed speed (the encoders').
    pub speed_observation: SpeedObservation,
    /// Extension: draw the cars' grid order at random at every [`ParallelEnv::reset`] and every
    /// standing start of all the cars (off: car `i` always starts, and restarts, in slot `i`).
    /// With it on, every policy trains from pole and from behind; without it, car 0 starts every
    /// standing start on pole and is behind another car only after its own restarts.
    pub shuffle_grid: bool,
    /// The car that starts on pole (0); the others follow in turn (car `pole + k` in slot `k`).
    /// Ignored with `shuffle_grid`.
    pub pole: usize,
    /// Extension: a top-speed governor, m/s. At every restart each car draws its limit uniformly
    /// from `[low, high]`, and its throttle is capped at `limit / top_speed` of its drive
    /// ([`DriveParams::top_speed`](av_actuators::DriveParams), 22.88 m/s on the F1TENTH), so
    /// that the motor's back-EMF holds its wheels, and the car, to about the limit: a car with a
    /// slower motor. Cars of different pace in training give the one behind a slower car to
    /// pass. [`RacingEnv::place_car`] draws a new limit too. It needs the drive's back-EMF speed
    /// limit ([`SpeedLimit::BackEmf`](av_actuators::SpeedLimit), the presets') and `high` at most
    /// the drive's top speed; building the environment checks both. `None` (the default, and the
    /// paper): no governor.
    pub top_speed_range: Option<[f64; 2]>,
    /// Extension: a collision restarts every car. The cars that collided terminate, the others
    /// are truncated (or terminate, if a one-lap episode ends in that step), and all line up on
    /// the grid again: a standing start, the part of a race where the cars are closest. Off (the
    /// default): only the cars that collided restart.
    pub restart_together: bool,
    /// Extension: restart a car ahead of a running one, m. A car that restarts while another car
    /// runs (after its collision or its time limit) restarts at rest a gap drawn uniformly from
    /// `[low, high]` ahead of a running car (one drawn at random) along the centerline, at a
    /// lateral offset drawn from ±`grid_lateral_offset` (the centerline if that is too near a
    /// wall), so that the running car comes up behind a slower car anywhere on the track, not only
    /// after a standing start. If the spot is within 0.8 m of another car, or near a wall, the
    /// grid rule applies. The restarted car's gates count from its arc length, its first crossing
    /// of the line is not timed (nor paid as a lap), and its race distance is the running car's
    /// plus the gap: it is ahead, so passing it is an overtake. When every car restarts in the
    /// same step they line up on the grid. `high` must be below half a lap (building the
    /// environment checks). `None` (the default, and the paper): the grid.
    pub respawn_ahead: Option<[f64; 2]>,
    /// Extension: after a wall collision, restart the car where it was this many seconds
    /// before the end of the decision in which it hit the wall, s (rounded to whole
    /// decisions, at least one), at the forward speed it had then (steering centred, its
    /// gates and race distance as they were then, its first crossing of the line not timed),
    /// so that it meets again the states that led into the wall instead of driving the lap up
    /// to them from the grid. An episode that began with a rewind goes to the grid (or ahead,
    /// with [`respawn_ahead`](Self::respawn_ahead)) after its own wall collision, as does a
    /// car whose episode has not yet run that long, one whose earlier spot is within 0.8 m of
    /// another car, and every car after a contact between cars or with
    /// [`restart_together`](Self::restart_together): one second chance per crash, just
    /// before the spot where the policy crashed, which it otherwise reaches once a lap. On
    /// Porto, with 0.5 s and 1.0 s, it did not make the trained policies crash less alone
    /// (their crashes come nearly all at one spot, the infield's end after gate G;
    /// examples/EXPERIMENTS.md).
    /// At most [`MAX_REWIND_S`]. `None` (the default, and the paper): the grid.
    pub rewind_s: Option<f64>,
    /// Extension: four more observations, after the LIDAR's (and the feedback inputs of
    /// [`feedback_observation`](Self::feedback_observation) when on), of the nearest other car whose rear
    /// axle is within `lidar_range` of this car's: 1 (0 if there is none, and then the other three
    /// are 0 too); its rear axle's position in this car's frame, m (x forward, y left); and its
    /// forward speed projected on this car's x minus this car's forward speed, m/s (negative for
    /// a car ahead: this car gains on it).
    /// What a tracker on the car would report, without occlusion or noise: the paper's 27 beams
    /// are 10.4° apart, so beyond about 1.5 m a car's 0.27 m width can fall between two of them.
    /// A blind car ([`RacingEnv::set_blind`]) reads four zeros. Off (the default, and the paper).
    pub opponent_observation: bool,
    /// Extension: two more observations, after the LIDAR's and before the opponent's: the
    /// steering feedback ([`Car::steering_feedback`]: the steered angle as a fraction of the
    /// limit, positive left) and the IMU's yaw rate, rad/s (positive counter-clockwise). The
    /// paper's observation has neither, so a policy choosing full lock or straight ahead cannot
    /// tell where the rate-limited steering is (it takes 0.16 s to slew from centre to lock) nor
    /// how fast the car is already turning. Off (the default, and the paper).
    pub feedback_observation: bool,
    /// Extension: the number of steer levels of the action's second branch, odd, 3 to
    /// [`MAX_STEER_LEVELS`], evenly spaced over [−1, 1] ([`steer_level`]). 3 (the default, and
    /// the paper): full lock either way or straight ahead, so that a policy holds a partial lock
    /// only by alternating, and each full-lock pulse slews the rate-limited steering (3.2 rad/s)
    /// towards the limit.
    pub steer_levels: usize,
    /// Extension: the throttle of each index of the action's first branch, strictly increasing,
    /// each in [0, 1], 2 to [`MAX_THROTTLE_LEVELS`] of them. With the F1TENTH drive's back-EMF a
    /// throttle `u` holds the wheels at about `u · 22.88 m/s`, and its torque is far above what
    /// the tires transmit, so every level above the car's speed accelerates it at the grip's
    /// limit until that speed, and every level below brakes it as hard: the paper's levels
    /// ([`THROTTLE_LEVELS`], the default) hold 2.29, 11.4 or 22.9 m/s and nothing between, so
    /// a corner's exit speed is set by how long the policy holds 0.5, not by a level. Finer
    /// levels (such as 0.1, 0.15, 0.2, 0.25, 0.3, 0.5, 1.0) give it speeds to hold in between.
    pub throttle_levels: Vec<f64>,
    /// Extension: Gaussian noise on every LIDAR range, m (its standard deviation), drawn from
    /// the environment's generator at every scan (at a placement and at the LIDAR's rate); a
    /// noisy hit is clamped to [0, [`lidar_range`](Self::lidar_range)] and a miss stays a miss
    /// ([`Lidar2d::add_noise`](av_sensors::Lidar2d::add_noise)), which the observation reads
    /// as the range.
    /// 0 (the default, and the paper's twin): exact ranges. f1tenth_gym's LIDAR adds σ 0.01 m
    /// (PARAMETERS.md). Noise in training is a randomisation of the sensor: the policy cannot
    /// rely on ranges being exact, and its own driving varies more, so it meets more of the
    /// states that small perturbations lead into.
    pub lidar_noise_std: f64,
}

impl Default for RacingConfig {
    fn default() -> Self {
        let grid = StartGrid::default();
        Self {
            track: TrackSource::Porto,
            cars: 2,
            physics_dt: 0.01,
            decision_period: 0.02,
            lidar_rate_hz: 40.0,
            lidar_beams: 27,
            lidar_fov_deg: 270.0,
            lidar_range: 10.0,
            time_limit_s: 60.0,
            one_lap_episodes: false,
            rewards: RacingRewards::default(),
            grid_first_s: grid.first_s,
            grid_spacing: grid.spacing,
            grid_lateral_offset: grid.lateral_offset,
            speed_observation: SpeedObservation::Encoder,
            shuffle_grid: false,
            pole: 0,
            top_speed_range: None,
            restart_together: false,
            respawn_ahead: None,
            rewind_s: None,
            opponent_observation: false,
            feedback_observation: false,
            steer_levels: STEER_LEVELS.len(),
            throttle_levels: THROTTLE_LEVELS.to_vec(),
            lidar_noise_std: 0.0,
        }
    }
}

impl RacingConfig {
    /// The start grid these settings describe.
    pub fn start_grid(&self) -> StartGrid {
        StartGrid {
            first_s: self.grid_first_s,
            spacing: self.grid_spacing,
            lateral_offset: self.grid_lateral_offset,
        }
    }

    /// Physics steps per decision.
    fn substeps(&self) -> usize {
        (self.decision_period / self.physics_dt).round() as usize
    }

    /// Checks every setting.
    ///
    /// # Errors
    /// [`RacingError::Config`] naming the first bad setting.
    pub fn validate(&self) -> Result<(), RacingError> {
        let bad = |field: &'static str, reason: String| Err(RacingError::Config { field, reason });
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if self.cars == 0 {
            return bad("cars", "at least one car is needed".into());
        }
        for (field, value) in [
            ("physics_dt", self.physics_dt),
            ("decision_period", self.decision_period),
            ("lidar_rate_hz", self.lidar_rate_hz),
            ("lidar_fov_deg", self.lidar_fov_deg),
            ("lidar_range", self.lidar_range),
            ("time_limit_s", self.time_limit_s),
            ("grid_spacing", self.grid_spacing),
        ] {
            if !positive(value) {
                return bad(field, format!("must be positive and finite, got {value}"));
            }
        }
        let k = self.substeps();
        if k == 0 || (k as f64 * self.physics_dt - self.decision_period).abs() > 1e-9 {
            return bad(
                "decision_period",
                format!(
                    "{} s is not a whole number of physics steps of {} s",
                    self.decision_period, self.physics_dt
                ),
            );
        }
        if self.pole >= self.cars {
            return bad(
                "pole",
                format!("a car index below {}, got {}", self.cars, self.pole),
            );
        }
        if self.lidar_beams == 0 {
            return bad("lidar_beams", "at least one beam is needed".into());
        }
        if !(self.lidar_noise_std.is_finite() && self.lidar_noise_std >= 0.0) {
            return bad(
                "lidar_noise_std",
                format!(
                    "a finite standard deviation >= 0 m, got {}",
                    self.lidar_noise_std
                ),
            );
        }
        if self.steer_levels < 3
            || self.steer_levels > MAX_STEER_LEVELS
            || self.steer_levels.is_multiple_of(2)
        {
            return bad(
                "steer_levels",
                format!(
                    "an odd number from 3 to {MAX_STEER_LEVELS} (straight ahead is a level), got {}",
                    self.steer_levels
                ),
            );
        }
        let levels = &self.throttle_levels;
        if levels.len() < 2
            || levels.len() > MAX_THROTTLE_LEVELS
            || !levels.iter().all(|u| (0.0..=1.0).contains(u))
            || !levels.windows(2).all(|w| w[0] < w[1])
        {
            return bad(
                "throttle_levels",
                format!(
                    "2 to {MAX_THROTTLE_LEVELS} throttles in [0, 1], strictly increasing, got {levels:?}"
                ),
            );
        }
        if self.lidar_fov_deg >= 360.0 && self.lidar_beams > 1 {
            return bad(
                "lidar_fov_deg",
                format!(
                    "below 360 (the last beam would repeat the first), got {}",
                    self.lidar_fov_deg
                ),
            );
        }
        if self.physics_dt > MAX_PHYSICS_DT {
            return bad(
                "physics_dt",
                format!("at most {MAX_PHYSICS_DT} s, got {}", self.physics_dt),
            );
        }
        for (field, value) in [
            ("grid_first_s", self.grid_first_s),
            ("grid_lateral_offset", self.grid_lateral_offset),
        ] {
            if !value.is_finite() {
                return bad(field, format!("must be finite, got {value}"));
            }
        }
        for (field, range) in [
            ("top_speed_range", self.top_speed_range),
            ("respawn_ahead", self.respawn_ahead),
        ] {
            if let Some([low, high]) = range
                && !(positive(low) && high.is_finite() && low <= high)
            {
                return bad(
                    field,
                    format!("needs 0 < low <= high, both finite, got [{low}, {high}]"),
                );
            }
        }
        if let Some(seconds) = self.rewind_s
            && !(seconds >= self.decision_period && seconds <= MAX_REWIND_S)
        {
            return bad(
                "rewind_s",
                format!(
                    "needs one decision ({} s) <= seconds <= {MAX_REWIND_S}, got {seconds}",
                    self.decision_period
                ),
            );
        }
        let r = self.rewards;
        for (field, value) in [
            ("rewards.checkpoint", r.checkpoint),
            ("rewards.lap", r.lap),
            ("rewards.best_lap", r.best_lap),
            ("rewards.collision", r.collision),
            ("rewards.contact", r.contact),
            ("rewards.speed", r.speed),
            ("rewards.overtake", r.overtake),
        ] {
            if !value.is_finite() {
                return bad(field, format!("must be finite, got {value}"));
            }
        }
        Ok(())
    }
}

/// Why a [`RacingEnv`] could not be built.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RacingError {
    /// A setting is out of range.
    #[error("racing config: {field}: {reason}")]
    Config {
        /// The setting.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// The track could not be loaded.
    #[error("racing track: {0}")]
    Track(#[from] TrackError),
    /// The LIDAR or the wall grid could not be built.
    #[error("racing LIDAR: {0}")]
    Sensor(#[from] SensorError),
    /// The car's parameters are invalid.
    #[error("racing car: {0}")]
    Car(#[from] CarError),
}

/// One racing car: the simulated car, its LIDAR scan and its race.
#[derive(Debug, Clone)]
pub struct RaceCar {
    car: Car,
    ranges: Vec<f64>,
    lidar_clock: UpdateClock,
    laps: LapCounter,
    /// Highest in-order gate count of this lap counter: what pays.
    best_passed: u64,
    progress: ProgressTracker,
    start_s: f64,
    lap_start: Option<f64>,
    last_lap: Option<f64>,
    best_lap: Option<f64>,
    lap_times: Vec<f64>,
    collided_wall: bool,
    collided_car: bool,
    episode: EpisodeCounters,
    step: StepEvents,
    restarted: bool,
    /// The governor's limit this episode, m/s (infinite without one).
    top_speed: f64,
    /// Where the car was at each decision of this episode, the oldest first, at most
    /// [`RacingConfig::rewind_s`] back (empty without it).
    trail: VecDeque<TrailPoint>,
    /// This episode began with a rewind ([`RacingConfig::rewind_s`]).
    rewound: bool,
}

/// A car's state at one decision, as a rewind restarts it.
#[derive(Debug, Clone, Copy)]
struct TrailPoint {
    pose: TrackPose,
    speed: f64,
    race_distance: f64,
    laps: LapCounter,
}

/// Per-episode tallies.
#[derive(Debug, Clone, Copy, Default)]
struct EpisodeCounters {
    steps: u32,
    reward: f64,
    gates: u64,
    laps: u32,
    last_lap: Option<f64>,
    best_lap: Option<f64>,
    overtakes: u32,
    /// Race distance driven before this episode began (non-zero only after a one-lap episode).
    start_distance: f64,
}

/// What happened to a car during one decision.
#[derive(Debug, Clone, Copy, Default)]
struct StepEvents {
    gates: u32,
    laps: u32,
    best_laps: u32,
    overtakes: u32,
}

impl RaceCar {
    /// The simulated car (vehicle, actuators, sensors).
    pub fn car(&self) -> &Car {
        &self.car
    }

    /// The top-speed governor's limit for this episode, m/s ([`RacingConfig::top_speed_range`]);
    /// `None` without a governor.
    pub fn top_speed(&self) -> Option<f64> {
        self.top_speed.is_finite().then_some(self.top_speed)
    }

    /// The held LIDAR scan, m (infinity for a miss).
    pub fn scan(&self) -> &[f64] {
        &self.ranges
    }

    /// The lap counter of the current episode (in-order gates).
    pub fn lap_counter(&self) -> &LapCounter {
        &self.laps
    }

    /// Lap times, s, of every lap completed since the last reset (all episodes), in order.
    pub fn lap_times(&self) -> &[f64] {
        &self.lap_times
    }

    /// The last lap time, s, since the last reset.
    pub fn last_lap_s(&self) -> Option<f64> {
        self.last_lap
    }

    /// The best lap time, s, since the last reset.
    pub fn best_lap_s(&self) -> Option<f64> {
        self.best_lap
    }

    /// Race distance, m: the start slot's arc length (or, after a restart ahead of another car
    /// with [`RacingConfig::respawn_ahead`], that car's race distance plus the gap) plus the arc
    /// length driven along the centerline in this episode.
    pub fn race_distance(&self) -> f64 {
        self.start_s + self.progress.total()
    }

    /// Steps in the current episode.
    pub fn episode_steps(&self) -> u32 {
        self.episode.steps
    }
}

/// A box another car's LIDAR can hit: centre, heading and half extents.
#[derive(Debug, Clone, Copy, Default)]
struct CarBox {
    center: Point2<f64>,
    axis: Vector2<f64>,
    half_length: f64,
    half_width: f64,
}

impl CarBox {
    fn of(footprint: &Footprint, pose: &TrackPose) -> Self {
        let axis = pose.heading();
        Self {
            center: pose.position() + axis * footprint.center_offset(),
            axis,
            half_length: 0.5 * footprint.length(),
            half_width: 0.5 * footprint.width(),
        }
    }

    /// Radius of the circle around the centre that holds the box.
    fn bounding_radius(&self) -> f64 {
        (self.half_length * self.half_length + self.half_width * self.half_width).sqrt()
    }

    /// Slab test in the box frame; a ray starting inside reads 0.
    fn cast(&self, origin: Point2<f64>, direction: Vector2<f64>, max_range: f64) -> Option<f64> {
        let rel = origin - self.center;
        let normal = Vector2::new(-self.axis.y, self.axis.x);
        let (o, d) = (
            [rel.dot(&self.axis), rel.dot(&normal)],
            [direction.dot(&self.axis), direction.dot(&normal)],
        );
        let half = [self.half_length, self.half_width];
        let (mut enter, mut exit) = (0.0f64, max_range);
        for k in 0..2 {
            if d[k].abs() < 1e-15 {
                if o[k].abs() > half[k] {
                    return None;
                }
            } else {
                let inv = 1.0 / d[k];
                let (a, b) = ((-half[k] - o[k]) * inv, (half[k] - o[k]) * inv);
                let (a, b) = if a < b { (a, b) } else { (b, a) };
                enter = enter.max(a);
                exit = exit.min(b);
                if enter > exit {
                    return None;
                }
            }
        }
        Some(enter)
    }
}

/// The world one car's LIDAR sees: the walls and every other car.
struct LidarView<'a> {
    walls: &'a SegmentGrid,
    boxes: &'a [CarBox],
    ego: usize,
}

impl RayCast2d for LidarView<'_> {
    fn cast_ray(
        &self,
        origin: Point2<f64>,
        direction: Vector2<f64>,
        max_range: f64,
    ) -> Option<f64> {
        let mut best = self.walls.cast_ray(origin, direction, max_range);
        for (j, b) in self.boxes.iter().enumerate() {
            if j == self.ego {
                continue;
            }
            if let Some(d) = b.cast(origin, direction, best.unwrap_or(max_range))
                && best.is_none_or(|w| d < w)
            {
                best = Some(d);
            }
        }
        best
    }
}

/// The racing environment (the paper's "Competitive Multi-Agent Scenario"): `cars` F1TENTH cars
/// head to head, car `i` being agent `car_i` with policy `i`.
///
/// # Observation
///
/// o_t^i = [v_t^i, m_t^i] ∈ R^{1 + beams} (R^28 by default), `f32`:
///
/// * `v` — the car's forward speed as its rear-wheel encoders estimate it
///   ([`CarReadings::speed`](crate::CarReadings::speed), m/s), not the true speed, or with
///   [`SpeedObservation::True`] the true forward speed;
/// * `m` — the LIDAR ranges, m: 27 beams evenly over −135°..+135° (13 per side and one straight
///   ahead), to 10 m, a miss reading 10 m (PARAMETERS.md, "racing in the code"). Beams are cast
///   from the F1TENTH LIDAR mount (0.2733, 0, 0.096) m against the track walls **and the other
///   cars' footprint boxes** (0.50 × 0.27 m), not against the ego car. Unlike the Hokuyo preset,
///   there is no range floor: a wall 3 cm away reads 3 cm (the original's Unity ray casts had none,
///   and a policy should not see a wall it is touching as open space).
///
/// The LIDAR scans at 40 Hz on the physics clock ([`UpdateClock`] phase, so at 0.01 s physics steps
/// it fires at t = 0, 0.03, 0.05, 0.08, 0.10, …) and the observation holds its last scan between
/// scans; a car that restarts scans at once.
///
/// With [`RacingConfig::feedback_observation`] two more inputs follow the ranges: the steering
/// feedback (the steered angle over its limit, positive left) and the IMU's yaw rate, rad/s.
///
/// With [`RacingConfig::opponent_observation`] four more inputs follow (R^{5 + beams} without the
/// feedback inputs):
/// whether another car's rear axle is within the LIDAR's range of this car's (1 or 0), the
/// nearest one's rear-axle position in the car's frame (x forward, y left, m) and its forward
/// speed projected on the car's x minus the car's own true forward speed (m/s), computed when
/// the observation is written.
///
/// # Action
///
/// `MultiDiscrete([3, 3])`: throttle index into [`THROTTLE_LEVELS`] = {0.1, 0.5, 1.0} and steer
/// index into [`STEER_LEVELS`] = {−1, 0, 1} (positive steers left; with
/// [`RacingConfig::throttle_levels`] of `m` levels and [`RacingConfig::steer_levels`] `n`,
/// `MultiDiscrete([m, n])` and [`steer_level`]), held through
/// [`Car::drive`] for `decision_period / physics_dt` physics steps (0.02 s / 0.01 s = 2).
/// [`RacingEnv::step_controls`] takes continuous (throttle, steer) instead, for scripted drivers.
///
/// # Reward
///
/// Per decision, with the default [`RacingRewards`]:
///
/// ```text
/// r_t = 0.01·(gates passed) + 0.1·(laps completed) + 0.7·(new best laps) − 1·[collision]
///       + contact·[contact with a car] + 0.01·v_t·[no collision] + overtake·(overtakes made)
/// ```
///
/// (`contact` and `overtake` are extensions and 0 by default: the paper penalises a contact as
/// a wall and pays nothing for passing.)
///
/// All terms that occur in the same step **add**: a step that passes gate A, completes a lap and
/// sets a best lap earns 0.01 + 0.1 + 0.7 + 0.01·v. The speed term is the "otherwise" of the paper:
/// it is paid on every step that does not end in a collision; a collision step pays −1 (plus
/// `contact` if it was a contact with a car) plus any gate or lap earned in that step. (The original's Unity code set the reward with overwrite semantics,
/// so a checkpoint passed on the same step as the speed reward was lost; ours is not.)
///
/// * Gates are the track's 19 checkpoints A..S ([`Checkpoints`](av_scenario::Checkpoints)),
///   counted in order by the scenario crate's [`LapCounter`]; gate A (the start/finish line) counts
///   every time it is passed, including the first crossing after the start.
/// * Lap counting cannot be gamed: a gate pays only when the car's in-order gate count exceeds its
///   highest so far in the episode, so backing over a gate and passing it again, driving backwards
///   round the track or cutting the infield pays nothing, and a lap pays once.
/// * A lap is timed from the car's crossing of gate A to its next in-order crossing, to the physics
///   step (0.01 s). A **new best lap** beats every earlier lap of that car since the last
///   [`ParallelEnv::reset`] (across its episodes); the first lap is a new best.
/// * v_t is the car's true forward speed, m/s (the body's, as the original read its rigid body's
///   velocity), not the encoder estimate of the observation: at full throttle the wheels spin well
///   ahead of the car, and wheel spin should not pay.
///
/// # Episodes
///
/// * A collision with a wall or another car (the scenario crate's [`CollisionWorld`], checked
///   after every physics step) ends the car's episode (`terminated`); a car that collides is held
///   still for the rest of that decision. Both cars of a car–car collision terminate.
/// * The per-episode time limit (`time_limit_s`, 60 s = 3000 decisions by default) truncates.
/// * With `one_lap_episodes` (the original's setting), completing a lap also terminates.
/// * With [`RacingConfig::restart_together`], a collision also truncates every car that did not
///   collide, so that all restart together.
/// * **Respawn.** After a collision or a truncation the car restarts at rest in its own start-grid
///   slot, behind the line, with a fresh lap counter; if another car's footprint is within 0.8 m of
///   that slot, the next slots further back on the grid (same phase shift, alternating sides) are
///   tried in turn. With [`RacingConfig::shuffle_grid`] the grid order is drawn again at every
///   [`ParallelEnv::reset`] and whenever every car restarts in the same step (all truncated at
///   the time limit, say: a new standing start), and "its own slot" is the one drawn
///   ([`RacingEnv::grid_slot`]).
///   With [`RacingConfig::respawn_ahead`], a car that restarts while another runs restarts
///   instead a short gap ahead of it, anywhere on the track.
///   With [`RacingConfig::rewind_s`], a car that hit a wall restarts instead where it was that
///   long before, at the speed it had then (once per crash).
///   After a one-lap termination the car is **not** moved: it is on the line, where
///   its next lap starts, and its next episode continues from there (a flying lap).
///
/// # Metrics
///
/// When a car's episode ends, its [`EpisodeStats::metrics`] hold `laps`, `checkpoints` (gates
/// passed in order), `last_lap_s` and `best_lap_s` (of the episode, only if a lap was completed),
/// `collision`, `collision_wall`, `collision_opponent` (0 or 1), `position` (1 = leading, by race
/// distance), `overtakes` (times the car went from behind another car to ahead of it, neither
/// having just restarted) and `distance_m` (driven along the centerline in the episode, net).
///
/// Race distance is the arc length driven along the centerline since the car's episode began, from
/// its start slot's (negative) arc length; a restarted car falls back in the order (with
/// [`RacingConfig::respawn_ahead`], it starts from the race distance of the car it restarts ahead
/// of, plus the gap, and is ahead of that car).
///
/// # Example
///
/// ```
/// use av_marl::{ParallelEnv, RacingConfig, RacingEnv};
///
/// let mut env = RacingEnv::new(RacingConfig::default())?;
/// assert_eq!(env.spec().obs_dim(), 28);
/// let mut obs = vec![0.0; 2 * 28];
/// env.reset(1, &mut obs)?;
/// assert!(obs[1..28].iter().all(|&r| r > 0.0 && r <= 10.0));
/// // A buffer of another length is refused, and the environment is left as it was.
/// assert!(env.reset(1, &mut obs[..28]).is_err());
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Debug, Clone)]
pub struct RacingEnv {
    config: RacingConfig,
    track: Arc<Track>,
    walls: Arc<SegmentGrid>,
    collisions: CollisionWorld,
    footprint: Footprint,
    lidar: Lidar2d,
    spec: EnvSpec,
    cars: Vec<RaceCar>,
    /// The start-grid slots, pole first.
    slots: Vec<TrackPose>,
    /// `grid[i]`: car i's slot since the last standing start.
    grid: Vec<usize>,
    rng: ChaCha8Rng,
    time: f64,
    substeps: usize,
    /// The cars' drive top speed, m/s: what a throttle of 1 holds the wheels to.
    motor_top_speed: f64,
    time_limit_steps: u32,
    /// `ahead[i * n + j]`: car i was ahead of car j after the last step.
    ahead: Vec<bool>,
    poses: Vec<TrackPose>,
    footprints: Vec<Footprint>,
    boxes: Vec<CarBox>,
    contacts: Vec<Collision>,
    frozen: Vec<bool>,
    respawn: Vec<bool>,
    /// Decisions each car's trail holds ([`RacingConfig::rewind_s`]; 0 without it).
    trail_len: usize,
    /// `blind[i]`: car i does not see other cars, and no car restarts ahead of it.
    blind: Vec<bool>,
    controls: Vec<[f64; 2]>,
}

/// How close, m, another car's footprint centre may be to a respawn slot's.
const RESPAWN_CLEARANCE: f64 = 0.8;

/// The longest [`RacingConfig::rewind_s`], s: the trail it keeps per car is preallocated.
pub const MAX_REWIND_S: f64 = 10.0;

impl RacingEnv {
    /// Loads the configured track and builds the environment.
    ///
    /// # Errors
    /// [`RacingError`] for a bad setting or a track that cannot be loaded.
    pub fn new(config: RacingConfig) -> Result<Self, RacingError> {
        config.validate()?;
        let track = Arc::new(config.track.load()?);
        Self::with_track(config, track)
    }

    /// Builds the environment on an already loaded track (the `track` setting is ignored), so that
    /// many copies share one track.
    ///
    /// # Errors
    /// [`RacingError`] for a bad setting.
    pub fn with_track(config: RacingConfig, track: Arc<Track>) -> Result<Self, RacingError> {
        let walls = Arc::new(wall_grid(&track)?);
        Self::with_parts(config, track, walls, CarConfig::f1tenth())
    }

    /// Builds the environment from a loaded track, its wall grid (see [`wall_grid`]) and the
    /// cars' parts: the cheapest way to make many copies.
    ///
    /// # Errors
    /// [`RacingError`] for a bad setting or invalid car parameters.
    pub fn with_parts(
        config: RacingConfig,
        track: Arc<Track>,
        walls: Arc<SegmentGrid>,
        car: CarConfig,
    ) -> Result<Self, RacingError> {
        config.validate()?;
        let n = config.cars;
        let half_fov = 0.5 * config.lidar_fov_deg.to_radians();
        let lidar = Lidar2d::new(LidarConfig::evenly_spaced(
            -half_fov,
            half_fov,
            config.lidar_beams,
            0.0,
            config.lidar_range,
            config.lidar_rate_hz,
            Isometry3::translation(0.2733, 0.0, 0.096),
        )?)?;
        let lidar = if config.lidar_noise_std > 0.0 {
            lidar.with_noise(GaussianNoise::new(config.lidar_noise_std)?)
        } else {
            lidar
        };
        let motor_top_speed = car.drive.top_speed;
        if let Some([_, high]) = config.top_speed_range {
            let reason = if car.drive.speed_limit != av_actuators::SpeedLimit::BackEmf {
                Some("needs the drive's back-EMF speed limit, which holds the capped wheels".into())
            } else if high > motor_top_speed {
                Some(format!(
                    "high {high} m/s is above the drive's top speed, {motor_top_speed} m/s"
                ))
            } else {
                None
            };
            if let Some(reason) = reason {
                return Err(RacingError::Config {
                    field: "top_speed_range",
                    reason,
                });
            }
        }
        if let Some([_, high]) = config.respawn_ahead
            && high >= 0.5 * track.lap_length()
        {
            return Err(RacingError::Config {
                field: "respawn_ahead",
                reason: format!(
                    "high {high} m is not below half a lap of {} m",
                    track.lap_length()
                ),
            });
        }
        let template = Car::new(car)?;
        let lidar_clock = UpdateClock::new(config.lidar_rate_hz)?;
        let slots = track.start_poses(&config.start_grid(), n);
        let trail_capacity = config.rewind_s.map_or(0, |seconds| {
            (seconds / config.decision_period).round() as usize + 1
        });
        let cars = slots
            .iter()
            .map(|slot| RaceCar {
                car: template.clone(),
                ranges: vec![f64::INFINITY; config.lidar_beams],
                lidar_clock,
                laps: LapCounter::new(),
                best_passed: 0,
                progress: ProgressTracker::new(track.centerline(), slot.position()),
                start_s: 0.0,
                lap_start: None,
                last_lap: None,
                best_lap: None,
                lap_times: Vec::new(),
                collided_wall: false,
                collided_car: false,
                episode: EpisodeCounters::default(),
                step: StepEvents::default(),
                restarted: false,
                top_speed: f64::INFINITY,
                trail: VecDeque::with_capacity(trail_capacity),
                rewound: false,
            })
            .collect();
        let beams = config.lidar_beams;
        let mut low = vec![0.0f32; 1 + beams];
        low[0] = f32::NEG_INFINITY;
        let mut high = vec![config.lidar_range as f32; 1 + beams];
        high[0] = f32::INFINITY;
        if config.feedback_observation {
            low.extend([-1.0, f32::NEG_INFINITY]);
            high.extend([1.0, f32::INFINITY]);
        }
        if config.opponent_observation {
            let range = config.lidar_range as f32;
            low.extend([0.0, -range, -range, f32::NEG_INFINITY]);
            high.extend([1.0, range, range, f32::INFINITY]);
        }
        let spec = EnvSpec {
            agents: (0..n).map(|i| format!("car_{i}")).collect(),
            policies: (0..n).collect(),
            observation_space: Space::Box { low, high },
            action_space: Space::MultiDiscrete(vec![
                config.throttle_levels.len(),
                config.steer_levels,
            ]),
        };
        let footprint = Footprint::f1tenth();
        let mut env = Self {
            substeps: config.substeps(),
            motor_top_speed,
            time_limit_steps: (config.time_limit_s / config.decision_period)
                .round()
                .max(1.0) as u32,
            collisions: CollisionWorld::new(track.walls().clone()),
            footprint,
            lidar,
            spec,
            cars,
            slots,
            grid: (0..n).collect(),
            rng: ChaCha8Rng::seed_from_u64(0),
            time: 0.0,
            ahead: vec![false; n * n],
            poses: vec![TrackPose::new(0.0, 0.0, 0.0); n],
            footprints: vec![footprint; n],
            boxes: vec![CarBox::default(); n],
            contacts: Vec::new(),
            frozen: vec![false; n],
            respawn: vec![false; n],
            trail_len: trail_capacity,
            blind: vec![false; n],
            controls: vec![[0.0; 2]; n],
            config,
            track,
            walls,
        };
        env.restart_all(0);
        Ok(env)
    }

    /// The configuration.
    pub fn config(&self) -> &RacingConfig {
        &self.config
    }

    /// The cars' drive top speed, m/s: the no-load wheel speed of a throttle of 1, so that a
    /// throttle `u` holds the wheels at about `u` times it (22.88 m/s on the F1TENTH).
    pub fn drive_top_speed(&self) -> f64 {
        self.motor_top_speed
    }

    /// The track.
    pub fn track(&self) -> &Track {
        &self.track
    }

    /// The track, shareable with other copies.
    pub fn shared_track(&self) -> &Arc<Track> {
        &self.track
    }

    /// The cars, in agent order.
    pub fn cars(&self) -> &[RaceCar] {
        &self.cars
    }

    /// Simulated time since the last reset, s.
    pub fn time(&self) -> f64 {
        self.time
    }

    /// The start-grid slots, pole first.
    pub fn start_slots(&self) -> &[TrackPose] {
        &self.slots
    }

    /// Car `i`'s start-grid slot (0 = pole) since the last standing start: `i` with the default
    /// [`RacingConfig::pole`], unless [`RacingConfig::shuffle_grid`].
    ///
    /// # Panics
    /// If `i` is not a car index.
    pub fn grid_slot(&self, i: usize) -> usize {
        self.grid[i]
    }

    /// The footprint every car has.
    pub fn footprint(&self) -> &Footprint {
        &self.footprint
    }

    /// The race order, 1-based, of car `i` by race distance (ties go to the lower index).
    ///
    /// # Panics
    /// If `i` is not a car index.
    pub fn position(&self, i: usize) -> usize {
        let d = self.cars[i].race_distance();
        1 + self
            .cars
            .iter()
            .enumerate()
            .filter(|&(j, c)| {
                let e = c.race_distance();
                e > d || (e == d && j < i)
            })
            .count()
    }

    /// Puts car `i` at `pose` with forward `speed`, m/s, and lap counter `laps`, starting a
    /// fresh episode for it without reporting the old one (for hand-built scenes and tests), and
    /// scans every car's LIDAR again, so that each observation sees the car where it now is.
    /// Build `laps` with [`LapCounter::new`] (behind the line) or [`LapCounter::at_progress`]; if
    /// it has passed gate A, the current lap is timed from now.
    /// Its race distance starts from the pose's arc length (negative within half a lap behind the
    /// line if no gate is passed).
    ///
    /// # Panics
    /// If `i` is not a car index.
    pub fn place_car(&mut self, i: usize, pose: TrackPose, speed: f64, laps: LapCounter) {
        let s = self.track.frenet(pose.position()).s;
        let length = self.track.lap_length();
        let signed = if laps.gates_passed() == 0 && s > 0.5 * length {
            s - length
        } else {
            s
        };
        self.restart_car(i, pose, speed, signed);
        let car = &mut self.cars[i];
        car.laps = laps;
        car.best_passed = laps.gates_passed();
        car.lap_start = (laps.gates_passed() > 0).then_some(self.time);
        self.refresh_boxes();
        for j in 0..self.cars.len() {
            self.scan(j);
        }
        self.reset_order();
    }

    /// Marks car `i` as driven by something that does not see other cars (a scripted driver that
    /// follows a line), or not: with [`RacingConfig::respawn_ahead`] no car restarts ahead of a
    /// blind car, where it would be run into from behind. No car is blind after building.
    ///
    /// # Panics
    /// If `i` is not a car index.
    pub fn set_blind(&mut self, i: usize, blind: bool) {
        self.blind[i] = blind;
    }

    /// Restarts car `i` now, at rest, where a restart with [`RacingConfig::respawn_ahead`] puts it:
    /// a gap drawn from that range ahead of one of the other cars (drawn at random), starting a
    /// fresh episode for it without reporting the old one, as [`Self::place_car`] does. For
    /// scripted traffic that a training loop puts in the learners' way. Returns `false`, and
    /// leaves the car where it is, without the setting, without another car, or when the spot
    /// drawn is not clear.
    ///
    /// # Panics
    /// If `i` is not a car index.
    pub fn restart_ahead(&mut self, i: usize) -> bool {
        assert!(i < self.cars.len(), "car {i} of {}", self.cars.len());
        // Between steps every other car runs.
        self.respawn.fill(false);
        let Some(spot) = self.spot_ahead(i) else {
            return false;
        };
        self.restart_at(i, spot);
        self.scan(i);
        self.reset_order();
        true
    }

    /// Writes car `i`'s observation into `row` (`obs_dim` long).
    ///
    /// # Panics
    /// If `i` is not a car index or `row` is too short.
    pub fn write_observation(&self, i: usize, row: &mut [f32]) {
        let car = &self.cars[i];
        row[0] = car.car.speed(self.config.speed_observation) as f32;
        let range = self.config.lidar_range;
        for (o, &r) in row[1..].iter_mut().zip(&car.ranges) {
            *o = r.min(range) as f32;
        }
        let mut next = 1 + car.ranges.len();
        if self.config.feedback_observation {
            row[next] = car.car.steering_feedback() as f32;
            row[next + 1] = car.car.readings().yaw_rate as f32;
            next += FEEDBACK_INPUTS;
        }
        if self.config.opponent_observation {
            row[next..next + OPPONENT_INPUTS].copy_from_slice(&self.nearest_car(i));
        }
    }

    /// [`RacingConfig::opponent_observation`] for car `i`: `[seen, x, y, relative speed]`.
    fn nearest_car(&self, i: usize) -> [f32; OPPONENT_INPUTS] {
        if self.blind[i] {
            return [0.0; OPPONENT_INPUTS];
        }
        let me = self.cars[i].car.pose();
        let (sin, cos) = me.yaw.sin_cos();
        let my_speed = self.cars[i].car.vehicle().forward_speed();
        let range = self.config.lidar_range;
        let mut nearest: Option<(f64, [f32; OPPONENT_INPUTS])> = None;
        for (j, other) in self.cars.iter().enumerate() {
            if j == i {
                continue;
            }
            let pose = other.car.pose();
            let (dx, dy) = (pose.x - me.x, pose.y - me.y);
            let distance = dx.hypot(dy);
            if distance > range || nearest.is_some_and(|(d, _)| d <= distance) {
                continue;
            }
            let relative_speed =
                other.car.vehicle().forward_speed() * (pose.yaw - me.yaw).cos() - my_speed;
            let seen = [
                1.0,
                (cos * dx + sin * dy) as f32,
                (cos * dy - sin * dx) as f32,
                relative_speed as f32,
            ];
            nearest = Some((distance, seen));
        }
        nearest.map_or([0.0; 4], |(_, seen)| seen)
    }

    /// Steps with continuous controls, one `[throttle, steer]` per car (normalised, clamped to
    /// [−1, 1]), for scripted drivers; everything else is as [`ParallelEnv::step`].
    ///
    /// # Errors
    /// [`ActionError::WrongCount`] or [`ActionError::NotFinite`]; the environment is then unchanged
    /// ([`ActionError::Drive`], which checked controls leave no way to, may leave it part-way).
    pub fn step_controls(
        &mut self,
        controls: &[[f64; 2]],
        out: StepOutput<'_>,
    ) -> Result<(), ActionError> {
        let n = self.cars.len();
        if controls.len() != n {
            return Err(ActionError::WrongCount {
                kind: "continuous",
                agents: n,
                expected: 2 * n,
                got: 2 * controls.len(),
            });
        }
        for (agent, c) in controls.iter().enumerate() {
            for (index, &value) in c.iter().enumerate() {
                if !value.is_finite() {
                    return Err(ActionError::NotFinite {
                        agent,
                        index,
                        value: value as f32,
                    });
                }
            }
        }
        out.validate(&self.spec)?;
        for (slot, c) in self.controls.iter_mut().zip(controls) {
            *slot = [c[0].clamp(-1.0, 1.0), c[1].clamp(-1.0, 1.0)];
        }
        self.advance(out)
    }

    fn restart_all(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.time = 0.0;
        // From the configured order, so that a reset's order depends on its seed alone.
        let n = self.grid.len();
        for (car, slot) in self.grid.iter_mut().enumerate() {
            *slot = (car + n - self.config.pole) % n;
        }
        if self.config.shuffle_grid {
            self.shuffle_grid();
        }
        let grid = self.config.start_grid();
        for i in 0..self.cars.len() {
            let slot = self.grid[i];
            self.restart_car(i, self.slots[slot], 0.0, grid.slot(slot).0);
            let car = &mut self.cars[i];
            car.lap_times.clear();
            car.last_lap = None;
            car.best_lap = None;
        }
        self.refresh_boxes();
        for i in 0..self.cars.len() {
            self.scan(i);
        }
        self.reset_order();
    }

    /// Draws the grid order again (Fisher–Yates, from the environment's generator).
    fn shuffle_grid(&mut self) {
        for i in (1..self.grid.len()).rev() {
            let j = self.rng.random_range(0..=i);
            self.grid.swap(i, j);
        }
    }

    /// A fresh episode for car `i` at `pose`, whose arc length (signed, negative behind the line)
    /// is `start_s`. Does not scan.
    fn restart_car(&mut self, i: usize, pose: TrackPose, speed: f64, start_s: f64) {
        let centerline = self.track.centerline();
        let car = &mut self.cars[i];
        car.car
            .reset(Pose2::new(pose.x, pose.y, pose.yaw), speed, &mut self.rng);
        car.laps = LapCounter::new();
        car.best_passed = 0;
        car.progress = ProgressTracker::new(centerline, pose.position());
        car.start_s = start_s;
        car.lap_start = None;
        car.collided_wall = false;
        car.collided_car = false;
        car.episode = EpisodeCounters::default();
        car.lidar_clock.reset();
        car.restarted = true;
        car.trail.clear();
        car.rewound = false;
        car.top_speed = match self.config.top_speed_range {
            Some([low, high]) => self.rng.random_range(low..=high),
            None => f64::INFINITY,
        };
    }

    /// Car `i`'s pose and box from its car.
    fn refresh_box(&mut self, i: usize) {
        let p = self.cars[i].car.pose();
        self.poses[i] = TrackPose::new(p.x, p.y, p.yaw);
        self.boxes[i] = CarBox::of(&self.footprint, &self.poses[i]);
    }

    /// Restarts car `i` at rest at a spot found by [`Self::spot_ahead`]. Does not scan.
    fn restart_at(&mut self, i: usize, (pose, s, distance): (TrackPose, f64, f64)) {
        let laps = LapCounter::at_progress(self.track.checkpoints(), s);
        self.restart_mid_lap(i, pose, 0.0, distance, laps);
    }

    /// A fresh episode for car `i` at `pose` and forward `speed` away from the grid: its race
    /// distance starts from `distance` and its gates count (and pay) from `laps`. Does not scan.
    fn restart_mid_lap(
        &mut self,
        i: usize,
        pose: TrackPose,
        speed: f64,
        distance: f64,
        laps: LapCounter,
    ) {
        self.restart_car(i, pose, speed, distance);
        let car = &mut self.cars[i];
        car.laps = laps;
        car.best_passed = laps.gates_passed();
        self.refresh_box(i);
    }

    /// Where car `i`, about to restart, rewinds to with [`RacingConfig::rewind_s`]: only for a
    /// car that hit a wall (and no car) in an episode that did not begin with a rewind and has
    /// run the rewind's decisions, when the earlier spot is clear of the other cars, and never
    /// under [`RacingConfig::restart_together`].
    fn rewind_point(&self, i: usize) -> Option<TrailPoint> {
        let car = &self.cars[i];
        let rewinds = self.trail_len > 0
            && !self.config.restart_together
            && car.collided_wall
            && !car.collided_car
            && !car.rewound
            && car.trail.len() == self.trail_len;
        let point = *car.trail.front().filter(|_| rewinds)?;
        self.clear_of_other_cars(i, &CarBox::of(&self.footprint, &point.pose))
            .then_some(point)
    }

    /// Restarts car `i` from `point` of its trail. Does not scan.
    fn rewind(&mut self, i: usize, point: TrailPoint) {
        self.restart_mid_lap(i, point.pose, point.speed, point.race_distance, point.laps);
        self.cars[i].rewound = true;
    }

    fn refresh_boxes(&mut self) {
        for i in 0..self.cars.len() {
            self.refresh_box(i);
        }
    }

    /// Scans car `i`'s LIDAR now (a placement: the scan the car starts from) and restarts its
    /// scan clock from it.
    fn scan(&mut self, i: usize) {
        self.cars[i].lidar_clock.tick(0.0);
        self.scan_due(i);
    }

    /// Car `i`'s LIDAR scan against the walls and the cars' current boxes, with the configured
    /// range noise: every scan the policy sees, at a placement and at the LIDAR's rate.
    fn scan_due(&mut self, i: usize) {
        let car = &mut self.cars[i];
        let view = LidarView {
            walls: &self.walls,
            boxes: &self.boxes,
            ego: i,
        };
        // The buffer has one entry per beam by construction: the scan cannot fail.
        let _ = self
            .lidar
            .scan_into(&car.car.state().pose, &view, &mut car.ranges);
        self.lidar.add_noise(&mut car.ranges, &mut self.rng);
    }

    fn reset_order(&mut self) {
        let n = self.cars.len();
        for i in 0..n {
            for j in 0..n {
                self.ahead[i * n + j] =
                    i != j && self.cars[i].race_distance() > self.cars[j].race_distance();
            }
        }
        for car in &mut self.cars {
            car.restarted = false;
        }
    }

    /// Counts overtakes since the last order and records the new one.
    fn update_order(&mut self) {
        let n = self.cars.len();
        for i in 0..n {
            for j in 0..n {
                if i == j {
                    continue;
                }
                let now = self.cars[i].race_distance() > self.cars[j].race_distance();
                let fresh = self.cars[i].restarted || self.cars[j].restarted;
                if now && !self.ahead[i * n + j] && !fresh {
                    self.cars[i].episode.overtakes += 1;
                    self.cars[i].step.overtakes += 1;
                }
                self.ahead[i * n + j] = now;
            }
        }
        for car in &mut self.cars {
            car.restarted = false;
        }
    }

    /// Lap bookkeeping for car `i` moving `from → to` at time `t` (end of the physics step).
    fn count_gates(&mut self, i: usize, from: Point2<f64>, to: Point2<f64>, t: f64) {
        let checkpoints = self.track.checkpoints();
        let car = &mut self.cars[i];
        car.laps.update(checkpoints, from, to);
        let passed = car.laps.gates_passed();
        if passed <= car.best_passed {
            return;
        }
        car.best_passed = passed;
        car.step.gates += 1;
        car.episode.gates += 1;
        // Gate A is passed at counts 1, n + 1, 2n + 1, …
        if (passed - 1).is_multiple_of(checkpoints.len() as u64) {
            if passed > 1
                && let Some(start) = car.lap_start
            {
                let lap = t - start;
                car.step.laps += 1;
                car.episode.laps += 1;
                car.last_lap = Some(lap);
                car.episode.last_lap = Some(lap);
                car.episode.best_lap = Some(car.episode.best_lap.map_or(lap, |b| b.min(lap)));
                if car.best_lap.is_none_or(|b| lap < b) {
                    car.best_lap = Some(lap);
                    car.step.best_laps += 1;
                }
                car.lap_times.push(lap);
            }
            car.lap_start = Some(t);
        }
    }

    fn advance(&mut self, out: StepOutput<'_>) -> Result<(), ActionError> {
        let n = self.cars.len();
        let d = self.spec.obs_dim();
        let dt = self.config.physics_dt;
        self.frozen.fill(false);
        for car in &mut self.cars {
            car.step = StepEvents::default();
        }
        for _ in 0..self.substeps {
            let t = self.time + dt;
            for i in 0..n {
                if self.frozen[i] {
                    continue;
                }
                let from = self.poses[i].position();
                let [throttle, steer] = self.controls[i];
                // The back-EMF holds wheels driven at `u` to `u · motor_top_speed`.
                let throttle = throttle.min(self.cars[i].top_speed / self.motor_top_speed);
                self.cars[i]
                    .car
                    .drive(throttle, steer, dt, 1, &mut self.rng)
                    .map_err(|source| ActionError::Drive { agent: i, source })?;
                let p = self.cars[i].car.pose();
                self.poses[i] = TrackPose::new(p.x, p.y, p.yaw);
                self.boxes[i] = CarBox::of(&self.footprint, &self.poses[i]);
                self.count_gates(i, from, self.poses[i].position(), t);
            }
            self.time = t;
            if self.may_collide() {
                self.collisions
                    .check(&self.footprints, &self.poses, &mut self.contacts);
            } else {
                self.contacts.clear();
            }
            for c in &self.contacts {
                match *c {
                    Collision::Wall { car, .. } => {
                        self.cars[car].collided_wall = true;
                        self.frozen[car] = true;
                    }
                    Collision::Car { a, b, .. } => {
                        for k in [a, b] {
                            self.cars[k].collided_car = true;
                            self.frozen[k] = true;
                        }
                    }
                }
            }
            for i in 0..n {
                if self.cars[i].lidar_clock.tick(dt) {
                    self.scan_due(i);
                }
            }
        }
        let centerline = self.track.centerline();
        for i in 0..n {
            let p = self.poses[i].position();
            let car = &mut self.cars[i];
            car.progress.update(centerline, p);
            if self.trail_len > 0 {
                if car.trail.len() == self.trail_len {
                    car.trail.pop_front();
                }
                car.trail.push_back(TrailPoint {
                    pose: self.poses[i],
                    speed: car.car.state().forward_speed(),
                    race_distance: car.race_distance(),
                    laps: car.laps,
                });
            }
        }
        self.update_order();
        let rewards = self.config.rewards;
        let red_flag = self.config.restart_together
            && self
                .cars
                .iter()
                .any(|car| car.collided_wall || car.collided_car);
        for i in 0..n {
            let position = self.position(i) as f64;
            let car = &mut self.cars[i];
            let collided = car.collided_wall || car.collided_car;
            let speed = car.car.state().forward_speed();
            let mut reward = rewards.checkpoint * f64::from(car.step.gates)
                + rewards.lap * f64::from(car.step.laps)
                + rewards.best_lap * f64::from(car.step.best_laps)
                + rewards.overtake * f64::from(car.step.overtakes);
            if collided {
                reward += rewards.collision;
                if car.collided_car {
                    reward += rewards.contact;
                }
            } else {
                reward += rewards.speed * speed;
            }
            car.episode.steps += 1;
            car.episode.reward += reward;
            let terminated = collided || (self.config.one_lap_episodes && car.step.laps > 0);
            let truncated = !terminated && (red_flag || car.episode.steps >= self.time_limit_steps);
            out.rewards[i] = reward as f32;
            out.terminated[i] = terminated;
            out.truncated[i] = truncated;
            out.infos[i] = Info::default();
            if terminated || truncated {
                let e = car.episode;
                let mut metrics = vec![
                    ("laps".to_string(), f64::from(e.laps)),
                    ("checkpoints".to_string(), e.gates as f64),
                ];
                if let Some(l) = e.last_lap {
                    metrics.push(("last_lap_s".to_string(), l));
                }
                if let Some(b) = e.best_lap {
                    metrics.push(("best_lap_s".to_string(), b));
                }
                let flag = |b: bool| if b { 1.0 } else { 0.0 };
                metrics.extend([
                    ("collision".to_string(), flag(collided)),
                    ("collision_wall".to_string(), flag(car.collided_wall)),
                    ("collision_opponent".to_string(), flag(car.collided_car)),
                    ("position".to_string(), position),
                    ("overtakes".to_string(), f64::from(e.overtakes)),
                    (
                        "distance_m".to_string(),
                        car.progress.total() - e.start_distance,
                    ),
                ]);
                out.infos[i].episode = Some(EpisodeStats {
                    length: e.steps,
                    total_reward: e.reward,
                    truncated,
                    metrics,
                });
                self.write_observation(i, &mut out.final_observations[i * d..(i + 1) * d]);
                // A car that finished a one-lap episode as another collided goes back too.
                self.respawn[i] = collided || truncated || red_flag;
                if !self.respawn[i] {
                    // One-lap episode over: continue in place with a fresh episode (whose
                    // rewinds, too, start afresh).
                    let car = &mut self.cars[i];
                    car.episode = EpisodeCounters {
                        start_distance: car.progress.total(),
                        ..EpisodeCounters::default()
                    };
                    car.trail.clear();
                    car.rewound = false;
                }
            } else {
                self.respawn[i] = false;
            }
        }
        // Every car restarting at once is a new standing start: a new grid order.
        if self.config.shuffle_grid && self.respawn.iter().all(|&r| r) {
            self.shuffle_grid();
        }
        for i in 0..n {
            if self.respawn[i] {
                if let Some(point) = self.rewind_point(i) {
                    self.rewind(i, point);
                } else if let Some(spot) = self.spot_ahead(i) {
                    self.restart_at(i, spot);
                } else {
                    let (pose, s) = self.respawn_slot(i);
                    self.restart_car(i, pose, 0.0, s);
                    self.refresh_box(i);
                }
            }
        }
        for i in 0..n {
            if self.respawn[i] {
                self.scan(i);
            }
        }
        // Restarted cars take their new place in the order without counting as overtaken.
        self.update_order();
        for i in 0..n {
            self.write_observation(i, &mut out.observations[i * d..(i + 1) * d]);
        }
        Ok(())
    }

    /// Whether any car may touch a wall or another car: a cheap test on the distance field and the
    /// cars' bounding circles, so that the exact contact query runs only near walls and cars.
    fn may_collide(&self) -> bool {
        let n = self.boxes.len();
        for i in 0..n {
            if !self.clear_of_walls(&self.boxes[i]) {
                return true;
            }
            for j in i + 1..n {
                let reach = self.boxes[i].bounding_radius() + self.boxes[j].bounding_radius();
                if (self.boxes[i].center - self.boxes[j].center).norm_squared() <= reach * reach {
                    return true;
                }
            }
        }
        false
    }

    /// Whether a car box is certainly clear of the walls: the field's clearance at its centre
    /// exceeds its bounding radius plus two cells (the bilinear field is within about 1.5 cells of
    /// the true distance to the zero level set) plus the walls' simplification tolerance.
    fn clear_of_walls(&self, b: &CarBox) -> bool {
        let margin = 2.0 * self.track.grid().resolution() + self.track.walls().tolerance();
        self.track.clearance(b.center) > b.bounding_radius() + margin
    }

    /// Whether a restart spot for car `i` with box `b` is more than [`RESPAWN_CLEARANCE`] from
    /// every other car. Cars that restart in this step after car `i` do not count: they are about
    /// to move.
    fn clear_of_other_cars(&self, i: usize, b: &CarBox) -> bool {
        (0..self.cars.len()).all(|k| {
            k == i
                || (self.respawn[k] && k > i)
                || (self.boxes[k].center - b.center).norm() > RESPAWN_CLEARANCE
        })
    }

    /// Where car `i` restarts with [`RacingConfig::respawn_ahead`]: its pose, the pose's arc
    /// length and the race distance it starts from; `None` without the setting, when no other car
    /// runs, or when the spot drawn is not clear.
    fn spot_ahead(&mut self, i: usize) -> Option<(TrackPose, f64, f64)> {
        let [low, high] = self.config.respawn_ahead?;
        let n = self.cars.len();
        let runs = |j: usize| j != i && !self.respawn[j] && !self.blind[j];
        let running = (0..n).filter(|&j| runs(j)).count();
        if running == 0 {
            return None;
        }
        let pick = self.rng.random_range(0..running);
        let j = (0..n).filter(|&j| runs(j)).nth(pick)?;
        let gap = self.rng.random_range(low..=high);
        let offset = self.config.grid_lateral_offset.abs();
        let d = self.rng.random_range(-offset..=offset);
        let s = (self.track.frenet(self.poses[j].position()).s + gap)
            .rem_euclid(self.track.lap_length());
        let centerline = self.track.centerline();
        [d, 0.0].into_iter().find_map(|d| {
            let pose = centerline.pose_at(s, d);
            let b = CarBox::of(&self.footprint, &pose);
            (self.clear_of_other_cars(i, &b) && self.clear_of_walls(&b))
                .then(|| (pose, s, self.cars[j].race_distance() + gap))
        })
    }

    /// The first grid slot, from car `i`'s own backwards, that no other car is near. Cars that
    /// restart in this step after car `i` do not count: they are about to move.
    fn respawn_slot(&self, i: usize) -> (TrackPose, f64) {
        let n = self.cars.len();
        let own = self.grid[i];
        let grid = self.config.start_grid();
        let centerline = self.track.centerline();
        let clear =
            |pose: &TrackPose| self.clear_of_other_cars(i, &CarBox::of(&self.footprint, pose));
        for k in 0..(2 * n + 4) {
            let (s, d) = grid.slot(own + k * n.max(2));
            let pose = if k == 0 {
                self.slots[own]
            } else {
                centerline.pose_at(s, d)
            };
            if clear(&pose) {
                return (pose, s);
            }
        }
        (self.slots[own], grid.first_s - own as f64 * grid.spacing)
    }
}

/// The track's walls as a [`SegmentGrid`] with 0.5 m cells (what the LIDAR casts against; on Porto a
/// whole racing step is about 15% faster with 0.5 m cells than with 1 m, 30% than with 2 m).
///
/// # Errors
/// [`SensorError`] if the walls hold non-finite points or the grid would be too large.
pub fn wall_grid(track: &Track) -> Result<SegmentGrid, SensorError> {
    let loops: Vec<&[Point2<f64>]> = track
        .walls()
        .polylines()
        .iter()
        .map(|p| p.vertices())
        .collect();
    SegmentGrid::from_polylines(loops.iter().map(|l| (*l, true)), 0.5)
}

impl ParallelEnv for RacingEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64, observations: &mut [f32]) -> Result<(), ActionError> {
        self.spec.validate_observations(observations)?;
        self.restart_all(seed);
        let d = self.spec.obs_dim();
        for i in 0..self.cars.len() {
            self.write_observation(i, &mut observations[i * d..(i + 1) * d]);
        }
        Ok(())
    }

    fn step(&mut self, actions: Actions<'_>, out: StepOutput<'_>) -> Result<(), ActionError> {
        actions.validate(&self.spec)?;
        out.validate(&self.spec)?;
        for (i, c) in self.controls.iter_mut().enumerate() {
            let row = actions.discrete_row(i, 2);
            *c = [
                self.config.throttle_levels[row[0]],
                steer_level(row[1], self.config.steer_levels),
            ];
        }
        self.advance(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_cast_hits_faces_and_reads_zero_inside() {
        let b = CarBox {
            center: Point2::new(2.0, 0.0),
            axis: Vector2::new(1.0, 0.0),
            half_length: 0.25,
            half_width: 0.135,
        };
        let hit = b.cast(Point2::origin(), Vector2::new(1.0, 0.0), 10.0);
        assert!((hit.unwrap() - 1.75).abs() < 1e-12);
        assert!(
            b.cast(Point2::origin(), Vector2::new(0.0, 1.0), 10.0)
                .is_none()
        );
        assert!(
            b.cast(Point2::origin(), Vector2::new(1.0, 0.0), 1.0)
                .is_none()
        );
        assert_eq!(
            b.cast(Point2::new(2.0, 0.0), Vector2::new(0.0, 1.0), 10.0),
            Some(0.0)
        );
    }

    #[test]
    fn the_wall_early_out_never_hides_a_contact() {
        use rand::Rng;
        let env = RacingEnv::new(RacingConfig::default()).unwrap();
        let mut world = env.collisions.clone();
        let footprint = [Footprint::f1tenth()];
        let mut contacts = Vec::new();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let path = env.track.centerline();
        let (mut skipped, mut touching) = (0, 0);
        for _ in 0..20_000 {
            let s = rng.random_range(0.0..path.length());
            let d = rng.random_range(-1.0..1.0);
            let mut pose = path.pose_at(s, d);
            pose.yaw += rng.random_range(-1.5..1.5);
            world.check(&footprint, &[pose], &mut contacts);
            let clear = env.clear_of_walls(&CarBox::of(&footprint[0], &pose));
            touching += usize::from(!contacts.is_empty());
            skipped += usize::from(clear);
            assert!(!clear || contacts.is_empty(), "{pose:?}");
        }
        // Both cases occur often, so the test exercises the margin.
        assert!(skipped > 2_000 && touching > 2_000, "{skipped} {touching}");
    }

    #[test]
    fn bad_settings_are_named() {
        let mut c = RacingConfig {
            decision_period: 0.025,
            ..RacingConfig::default()
        };
        assert!(matches!(
            c.validate(),
            Err(RacingError::Config {
                field: "decision_period",
                ..
            })
        ));
        c.decision_period = 0.02;
        c.cars = 0;
        assert!(matches!(
            c.validate(),
            Err(RacingError::Config { field: "cars", .. })
        ));
        for (edit, field) in [
            (
                (|c: &mut RacingConfig| c.lidar_fov_deg = 360.0) as fn(&mut RacingConfig),
                "lidar_fov_deg",
            ),
            (
                |c| {
                    c.physics_dt = 2.0;
                    c.decision_period = 4.0;
                },
                "physics_dt",
            ),
        ] {
            let mut c = RacingConfig::default();
            edit(&mut c);
            assert!(
                matches!(c.validate(), Err(RacingError::Config { field: f, .. }) if f == field),
                "{field}: {:?}",
                c.validate()
            );
        }
    }
}
