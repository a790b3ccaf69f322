//! Sensor models of the AutoDRIVE digital twins (F1TENTH and Nigel), after the paper's "Sensor
//! Models": actuator feedback, incremental wheel encoders, the indoor positioning system, the IMU, a
//! ray-cast 2D LIDAR and a pinhole camera that renders depth and segmentation images.
//!
//! ```rust
//! use av_sensors::{BodyState, Imu, Lidar2d, LidarConfig, LidarTruth, Sensor, World2d};
//! use nalgebra::Point2;
//! use rand::{SeedableRng, rngs::StdRng};
//!
//! fn main() -> Result<(), Box<dyn std::error::Error>> {
//!     // A 4 m × 3 m room, and an F1TENTH car whose LIDAR (0.2733 m ahead of the rear axle) sits at
//!     // the room's centre, facing +x.
//!     let mut world = World2d::new();
//!     let corners = [(-2.0, -1.5), (2.0, -1.5), (2.0, 1.5), (-2.0, 1.5)];
//!     world.add_polyline(corners.iter().map(|&(x, y)| Point2::new(x, y)).collect(), true)?;
//!     let state = BodyState::planar(-0.2733, 0.0, 0.0);
//!     let mut rng = StdRng::seed_from_u64(0); // only drawn from by sensors with noise
//!
//!     let mut lidar = Lidar2d::new(LidarConfig::f1tenth())?;
//!     let truth = LidarTruth { state: &state, world: &world };
//!     let scan = lidar.update(0.01, &truth, &mut rng).expect("the first update is due");
//!     // Beams 539 and 540 straddle straight ahead (±0.125°): the wall 2 m away.
//!     assert!((scan[540] - 2.0).abs() < 1e-3);
//!
//!     // An IMU at rest reads the reaction to gravity, +9.81 m/s² up, and no rotation.
//!     let mut imu = Imu::f1tenth();
//!     let reading = imu.update(0.01, &state, &mut rng).expect("due");
//!     assert!((reading.linear_acceleration.z - 9.81).abs() < 1e-12);
//!     assert_eq!(reading.angular_velocity.norm(), 0.0);
//!     Ok(())
//! }
//! ```
//!
//! # Design
//!
//! Every sensor implements the small [`Sensor`] trait: it owns an [`UpdateClock`] (its own rate),
//! and [`Sensor::update`] advances the clock by the simulation step and returns a measurement only
//! when one is due. What a sensor looks at is its `Truth` type parameter: the plain [`BodyState`]
//! (pose, velocities, acceleration; defined here so the crate stands alone) for the IPS and IMU, a
//! wheel angle for an encoder, the applied actuator value for a feedback sensor, the state plus a
//! [`RayCast2d`] world for the LIDAR, the state plus a [`RayCast3d`] scene for the camera.
//! Randomness is always passed in (`rng`), and only sensors configured with [`GaussianNoise`] draw
//! from it: without noise every sensor is exact.
//!
//! The LIDAR's world is the one-method [`RayCast2d`] trait, implemented here for parry2d shapes
//! (polylines, boxes, discs, …), the [`Boundary`] of a shape (a room), [`World2d`] (several shapes
//! with poses: walls plus other cars), slices and pairs of worlds, and [`SegmentGrid`] (a uniform
//! grid over wall segments, the fast choice for a fixed map); `av-scenario` implements it for its
//! maps. Scans write into a buffer (the caller's, or the sensor's own) and allocate nothing.
//!
//! # Conventions
//!
//! SI units (m, s, rad, m/s², rad/s). Frames are right-handed with x forward, y left, z up: the
//! world (z up, x and y in the ground plane), the vehicle frame (origin at the rear-axle centre)
//! and every sensor frame (the camera's optical axis is its x axis). A sensor's pose is
//! ^wT_s = ^wT_v · ^vT_s, with ^vT_s its `mount`. Angles are counter-clockwise about +z (yaw) and
//! follow the right-hand rule about x (roll) and y (pitch; positive tips the x axis down). LIDAR
//! beam angles are measured in the LIDAR frame from its x axis, counter-clockwise. The IMU reports
//! proper acceleration (what an accelerometer measures, +g up at rest), not coordinate
//! acceleration. Pixel coordinates run right (u) and down (v) from the top-left image corner.
//!
//! # Features
//!
//! - `serde`: `Serialize`/`Deserialize` for configurations, readings and [`BodyState`].
#![forbid(unsafe_code)]
#![deny(missing_docs)]

mod camera;
mod encoder;
mod error;
mod feedback;
mod imu;
mod ips;
mod lidar;
mod raycast;
mod scene3d;
mod segment_grid;
mod sensor;
mod state;
mod world2d;

pub use camera::{
    CameraConfig, CameraImage, CameraTruth, Frustum, MAX_CAMERA_PIXELS, PinholeCamera, Projection,
    RadialDistortion, SensorFit,
};
pub use encoder::{Direction, EncoderReading, IncrementalEncoder};
pub use error::SensorError;
pub use feedback::FeedbackSensor;
pub use imu::{EulerAngles, GRAVITY, Imu, ImuReading, YawRange, wrap_angle};
pub use ips::Ips;
pub use lidar::{Lidar2d, LidarConfig, LidarTruth, MAX_LIDAR_BEAMS, SWEEP_MIN_BEAMS};
pub use raycast::RayCast2d;
pub use scene3d::{Hit3d, RayCast3d, Scene3d, SceneObject};
pub use segment_grid::SegmentGrid;
pub use sensor::{GaussianNoise, Sensor, UpdateClock};
pub use state::BodyState;
pub use world2d::{Boundary, World2d, checked_polyline};

/// The README's examples, compiled and run as doc tests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
