//! The 2D LIDAR by ray casting.

use nalgebra::{Isometry3, Point2, Vector2};
use rand::Rng;

use crate::error::{SensorError, buffer, finite, interval, positive};
use crate::raycast::RayCast2d;
use crate::segment_grid::{Fan, SegmentGrid};
use crate::sensor::{GaussianNoise, Sensor, UpdateClock};
use crate::state::BodyState;

/// The beam count from which [`Lidar2d::scan_grid_into`] sweeps the scan per segment rather than
/// walking the grid per beam: the crossover measured on the Austin track (BENCHMARKS.md), where a
/// sweep costs about 7 µs plus 7 ns per beam and a walk about 90 ns per beam.
pub const SWEEP_MIN_BEAMS: usize = 100;

/// The most beams a [`LidarConfig`] may have: 2^20, three orders of magnitude above real 2D
/// LIDARs (the F1TENTH's Hokuyo has 1,081).
pub const MAX_LIDAR_BEAMS: usize = 1 << 20;

/// The geometry and timing of a 2D LIDAR.
///
/// Beam i (0-based) points at θ_i = `angle_min` + i·`angle_increment` in the LIDAR frame (rad,
/// counter-clockwise from its x axis), for i < `beam_count`: the paper's θ ∈ [θ_min : θ_res : θ_max].
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct LidarConfig {
    /// Angle of the first beam, rad.
    pub angle_min: f64,
    /// Angle between consecutive beams, rad (> 0).
    pub angle_increment: f64,
    /// Number of beams (>= 1).
    pub beam_count: usize,
    /// Shortest range reported, m: closer hits read as infinity.
    pub range_min: f64,
    /// Longest range, m: farther surfaces read as infinity.
    pub range_max: f64,
    /// Scans per second, Hz.
    pub rate_hz: f64,
    /// ^vT_l: the LIDAR frame in the vehicle frame.
    pub mount: Isometry3<f64>,
}

impl LidarConfig {
    /// Beams for θ ∈ [θ_min : θ_res : θ_max], endpoints included (to 1e-9 of a step), as the paper
    /// writes it.
    pub fn from_range(
        angle_min: f64,
        angle_increment: f64,
        angle_max: f64,
        range_min: f64,
        range_max: f64,
        rate_hz: f64,
        mount: Isometry3<f64>,
    ) -> Result<Self, SensorError> {
        positive("angle_increment", angle_increment)?;
        interval("angle range", angle_min, angle_max)?;
        let steps = ((angle_max - angle_min) / angle_increment + 1e-9).floor();
        if steps >= MAX_LIDAR_BEAMS as f64 {
            return Err(SensorError::TooLarge {
                name: "beam_count",
                value: (steps as usize).saturating_add(1),
                max: MAX_LIDAR_BEAMS,
            });
        }
        let config = LidarConfig {
            angle_min,
            angle_increment,
            beam_count: steps as usize + 1,
            range_min,
            range_max,
            rate_hz,
            mount,
        };
        config.validate()?;
        Ok(config)
    }

    /// `beam_count` beams spread evenly from `angle_min` to `angle_max`, both included (like
    /// `linspace`; one beam points at `angle_min`).
    pub fn evenly_spaced(
        angle_min: f64,
        angle_max: f64,
        beam_count: usize,
        range_min: f64,
        range_max: f64,
        rate_hz: f64,
        mount: Isometry3<f64>,
    ) -> Result<Self, SensorError> {
        interval("angle range", angle_min, angle_max)?;
        if beam_count == 0 {
            return Err(SensorError::Zero { name: "beam_count" });
        }
        let gaps = (beam_count.max(2) - 1) as f64;
        let config = LidarConfig {
            angle_min,
            angle_increment: (angle_max - angle_min) / gaps,
            beam_count,
            range_min,
            range_max,
            rate_hz,
            mount,
        };
        config.validate()?;
        Ok(config)
    }

    /// The Nigel twin's RPLIDAR A1: 0°..359° at 1° (360 beams), 0.15–12 m, 7 Hz (PARAMETERS.md);
    /// mounted at the vehicle origin (the mount is not published).
    pub fn nigel() -> Self {
        let degree = 1f64.to_radians();
        LidarConfig {
            angle_min: 0.0,
            angle_increment: degree,
            beam_count: 360,
            range_min: 0.15,
            range_max: 12.0,
            rate_hz: 7.0,
            mount: Isometry3::identity(),
        }
    }

    /// The F1TENTH twin's Hokuyo UST-10LX: 1080 beams evenly over −135°..+135°, 0.06–10 m, 40 Hz,
    /// mounted at (0.2733, 0, 0.096) m (PARAMETERS.md). 1080 beams with both ends included make the
    /// step 270°/1079 ≈ 0.2502° (as f1tenth_gym spaces them), within 0.1% of the nominal 0.25°.
    pub fn f1tenth() -> Self {
        Self::evenly_spaced(
            (-135f64).to_radians(),
            135f64.to_radians(),
            1080,
            0.06,
            10.0,
            40.0,
            Isometry3::translation(0.2733, 0.0, 0.096),
        )
        .expect("the F1TENTH LIDAR preset is valid")
    }

    /// The racing study's observation: 27 beams over −135°..+135° (13 per side and one straight
    /// ahead, 10.38° apart), to 10 m (PARAMETERS.md). Range floor, rate and mount are the F1TENTH
    /// LIDAR's.
    pub fn racing_27() -> Self {
        Self::evenly_spaced(
            (-135f64).to_radians(),
            135f64.to_radians(),
            27,
            0.06,
            10.0,
            40.0,
            Isometry3::translation(0.2733, 0.0, 0.096),
        )
        .expect("the racing LIDAR preset is valid")
    }

    /// Checks the configuration: finite angles, a positive increment, at least one beam, beams
    /// spanning less than one turn (a beam at 2π from the first would repeat it), `0 <= range_min
    /// < range_max`, a positive rate and a finite mount.
    pub fn validate(&self) -> Result<(), SensorError> {
        finite("angle_min", self.angle_min)?;
        positive("angle_increment", self.angle_increment)?;
        if self.beam_count == 0 {
            return Err(SensorError::Zero { name: "beam_count" });
        }
        if self.beam_count > MAX_LIDAR_BEAMS {
            return Err(SensorError::TooLarge {
                name: "beam_count",
                value: self.beam_count,
                max: MAX_LIDAR_BEAMS,
            });
        }
        let span = (self.beam_count - 1) as f64 * self.angle_increment;
        if span >= std::f64::consts::TAU {
            return Err(SensorError::SpanOverOneTurn { span });
        }
        interval("range", self.range_min, self.range_max)?;
        if self.range_min < 0.0 {
            return Err(SensorError::Negative {
                name: "range_min",
                value: self.range_min,
            });
        }
        UpdateClock::new(self.rate_hz)?;
        for value in self
            .mount
            .translation
            .vector
            .iter()
            .chain(self.mount.rotation.coords.iter())
        {
            finite("mount", *value)?;
        }
        Ok(())
    }

    /// The angle of beam `i`, rad, in the LIDAR frame.
    pub fn beam_angle(&self, i: usize) -> f64 {
        self.angle_min + i as f64 * self.angle_increment
    }
}

/// What a LIDAR looks at: the vehicle's state and the world.
#[derive(Debug, Clone, Copy)]
pub struct LidarTruth<'a, W: ?Sized> {
    /// The vehicle's true state (only its pose is used).
    pub state: &'a BodyState,
    /// The world to cast rays against.
    pub world: &'a W,
}

/// A 2D LIDAR: casts one ray per beam against a [`RayCast2d`] world.
///
/// The LIDAR frame is ^wT_l = ^wT_v · ^vT_l; the scan plane is the world's ground plane through the
/// LIDAR origin, with the LIDAR's heading the yaw of its x axis (a tilted mount scans as if level).
/// Then, as the paper writes it, `ranges[i]` = d_i if the ray hits at distance d_i <= r_max and
/// d_i >= r_min, and infinity otherwise.
///
/// Beam directions are precomputed as (cos θ_i, sin θ_i) and rotated by the LIDAR heading at each
/// scan, so a scan costs one rotation and one ray cast per beam and allocates nothing:
/// [`Lidar2d::scan_into`] writes into the caller's buffer, and the [`Sensor`] implementation lends
/// its own.
#[derive(Debug, Clone, PartialEq)]
pub struct Lidar2d {
    config: LidarConfig,
    directions: Vec<Vector2<f64>>,
    noise: Option<GaussianNoise>,
    clock: UpdateClock,
    ranges: Vec<f64>,
}

impl Lidar2d {
    /// A LIDAR for a checked `config`, without noise.
    pub fn new(config: LidarConfig) -> Result<Self, SensorError> {
        config.validate()?;
        let directions = (0..config.beam_count)
            .map(|i| {
                let (sin, cos) = config.beam_angle(i).sin_cos();
                Vector2::new(cos, sin)
            })
            .collect();
        Ok(Lidar2d {
            config,
            directions,
            noise: None,
            clock: UpdateClock::new(config.rate_hz)?,
            ranges: vec![f64::INFINITY; config.beam_count],
        })
    }

    /// With Gaussian range noise, m, on every hit (misses stay infinite, noisy hits are clamped
    /// to the range: [`add_noise`](Self::add_noise)).
    pub fn with_noise(mut self, noise: GaussianNoise) -> Self {
        self.noise = Some(noise);
        self
    }

    /// The configuration.
    pub fn config(&self) -> &LidarConfig {
        &self.config
    }

    /// The number of beams (the length `scan_into` needs).
    pub fn beam_count(&self) -> usize {
        self.config.beam_count
    }

    /// The unit beam directions in the LIDAR frame, (cos θ_i, sin θ_i).
    pub fn directions(&self) -> &[Vector2<f64>] {
        &self.directions
    }

    /// The last scan the [`Sensor`] implementation took.
    pub fn last_scan(&self) -> &[f64] {
        &self.ranges
    }

    /// The LIDAR's origin and heading (rad) in the world's ground plane for a vehicle at
    /// `vehicle_pose` (^wT_v): from ^wT_l = ^wT_v · ^vT_l.
    pub fn scan_origin(&self, vehicle_pose: &Isometry3<f64>) -> (Point2<f64>, f64) {
        let lidar_pose = vehicle_pose * self.config.mount;
        let x_axis = lidar_pose.rotation * nalgebra::Vector3::x();
        let origin = lidar_pose.translation.vector;
        (Point2::new(origin.x, origin.y), x_axis.y.atan2(x_axis.x))
    }

    /// One exact scan from a vehicle at `vehicle_pose` into `ranges` (length
    /// [`beam_count`](Self::beam_count), else an error and nothing written).
    pub fn scan_into<W: RayCast2d + ?Sized>(
        &self,
        vehicle_pose: &Isometry3<f64>,
        world: &W,
        ranges: &mut [f64],
    ) -> Result<(), SensorError> {
        buffer("ranges", self.config.beam_count, ranges.len())?;
        let (origin, heading) = self.scan_origin(vehicle_pose);
        let (sin, cos) = heading.sin_cos();
        let (range_min, range_max) = (self.config.range_min, self.config.range_max);
        for (range, beam) in ranges.iter_mut().zip(&self.directions) {
            let direction = Vector2::new(cos * beam.x - sin * beam.y, sin * beam.x + cos * beam.y);
            *range = match world.cast_ray(origin, direction, range_max) {
                Some(distance) if distance >= range_min && distance <= range_max => distance,
                _ => f64::INFINITY,
            };
        }
        Ok(())
    }

    /// One exact scan against a [`SegmentGrid`] map into `ranges`, by the faster of two methods:
    /// with at least [`SWEEP_MIN_BEAMS`] beams the scan is swept per wall segment (each segment
    /// gathered once and intersected only with the beams inside the angle it subtends), with fewer
    /// it walks the grid once per beam as [`scan_into`](Self::scan_into) does. Both give the same
    /// ranges (within 1e-9 m, checked by a property test); see BENCHMARKS.md for the timings.
    pub fn scan_grid_into(
        &self,
        vehicle_pose: &Isometry3<f64>,
        grid: &SegmentGrid,
        ranges: &mut [f64],
    ) -> Result<(), SensorError> {
        if self.config.beam_count < SWEEP_MIN_BEAMS {
            return self.scan_into(vehicle_pose, grid, ranges);
        }
        buffer("ranges", self.config.beam_count, ranges.len())?;
        let (origin, heading) = self.scan_origin(vehicle_pose);
        let fan = Fan {
            origin,
            heading,
            angle_min: self.config.angle_min,
            angle_increment: self.config.angle_increment,
            beams: &self.directions,
            max_range: self.config.range_max,
        };
        grid.sweep(&fan, ranges);
        let range_min = self.config.range_min;
        for range in ranges.iter_mut() {
            if *range < range_min {
                *range = f64::INFINITY;
            }
        }
        Ok(())
    }

    /// [`Sensor::update`] on a [`SegmentGrid`] map through [`scan_grid_into`](Self::scan_grid_into)
    /// (the generic `update` walks any world once per beam): advances the clock by `dt` and, when a
    /// scan is due, returns it.
    pub fn update_on_grid<R: Rng + ?Sized>(
        &mut self,
        dt: f64,
        state: &BodyState,
        grid: &SegmentGrid,
        rng: &mut R,
    ) -> Option<&[f64]> {
        if !self.clock.tick(dt) {
            return None;
        }
        let mut ranges = std::mem::take(&mut self.ranges);
        // The buffer has beam_count entries by construction, so the scan cannot fail.
        let _ = self.scan_grid_into(&state.pose, grid, &mut ranges);
        self.add_noise(&mut ranges, rng);
        self.ranges = ranges;
        Some(&self.ranges)
    }

    /// Adds the configured noise, if any, to the hits (the finite entries) of `ranges`, each
    /// clamped to `[range_min, range_max]`: a noisy hit stays a hit the sensor can report, so a
    /// wall at the range's edge never reads beyond it nor as a miss. Misses stay infinite.
    pub fn add_noise<R: Rng + ?Sized>(&self, ranges: &mut [f64], rng: &mut R) {
        if let Some(noise) = self.noise {
            let (low, high) = (self.config.range_min, self.config.range_max);
            for range in ranges.iter_mut().filter(|r| r.is_finite()) {
                *range = (*range + noise.sample(rng)).clamp(low, high);
            }
        }
    }
}

impl<W: RayCast2d + ?Sized> Sensor<LidarTruth<'_, W>> for Lidar2d {
    type Measurement<'s> = &'s [f64];

    fn clock(&self) -> &UpdateClock {
        &self.clock
    }

    fn clock_mut(&mut self) -> &mut UpdateClock {
        &mut self.clock
    }

    fn measure<R: Rng + ?Sized>(&mut self, truth: &LidarTruth<'_, W>, rng: &mut R) -> &[f64] {
        let mut ranges = std::mem::take(&mut self.ranges);
        // The buffer has beam_count entries by construction, so the scan cannot fail.
        let _ = self.scan_into(&truth.state.pose, truth.world, &mut ranges);
        self.add_noise(&mut ranges, rng);
        self.ranges = ranges;
        &self.ranges
    }
}
