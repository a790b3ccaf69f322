//! Integration tests of av-sensors (one binary, see the workspace guide).

mod camera;
mod encoder;
mod imu_ips;
mod lidar;

/// Mean and standard deviation of `samples` (the noise tests' error statistics).
pub fn mean_and_std(samples: &[f64]) -> (f64, f64) {
    let n = samples.len() as f64;
    let mean = samples.iter().sum::<f64>() / n;
    let variance = samples.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    (mean, variance.sqrt())
}
