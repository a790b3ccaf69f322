//! Sensor models of the digital twins (work in progress).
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
    CameraConfig, CameraImage, CameraTruth, Frustum, PinholeCamera, Projection, RadialDistortion,
    SensorFit,
};
pub use encoder::{Direction, EncoderReading, IncrementalEncoder};
pub use error::SensorError;
pub use feedback::FeedbackSensor;
pub use imu::{EulerAngles, GRAVITY, Imu, ImuReading, YawRange, wrap_angle};
pub use ips::Ips;
pub use lidar::{Lidar2d, LidarConfig, LidarTruth};
pub use raycast::RayCast2d;
pub use scene3d::{Hit3d, RayCast3d, Scene3d, SceneObject};
pub use segment_grid::SegmentGrid;
pub use sensor::{GaussianNoise, Sensor, UpdateClock};
pub use state::BodyState;
pub use world2d::{Boundary, World2d};
