//! Integration tests of av-sensors (one binary, see the workspace guide).

mod camera;
mod encoder;
mod imu_ips;
mod lidar;
