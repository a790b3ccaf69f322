//! The inertial measurement unit.

use std::f64::consts::{PI, TAU};

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use rand::Rng;

use crate::error::{SensorError, finite, non_negative};
use crate::sensor::{GaussianNoise, Sensor, UpdateClock, add_noise};
use crate::state::BodyState;

/// Standard gravity as the digital twins' physics engine applies it (Unity's default), m/s².
pub const GRAVITY: f64 = 9.81;

/// How the IMU reports yaw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum YawRange {
    /// (−π, π].
    Signed,
    /// [0, 2π), as the Nigel twin reports it (PARAMETERS.md). Differences of such yaws must be
    /// wrapped (see [`wrap_angle`]); the original observation did not, which is a defect.
    Positive,
}

/// Wraps an angle to (−π, π], rad; use it on yaw differences. NaN stays NaN.
pub fn wrap_angle(angle: f64) -> f64 {
    let wrapped = angle - TAU * ((angle + PI) / TAU).floor();
    // `wrapped` is in [−π, π); move −π to π.
    if wrapped <= -PI {
        wrapped + TAU
    } else {
        wrapped
    }
}

/// Roll, pitch and yaw, rad: the rotation is yaw about z, then pitch about the new y, then roll about
/// the new x (intrinsic z-y'-x'', the aerospace convention).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct EulerAngles {
    /// Rotation about x, rad, in (−π, π].
    pub roll: f64,
    /// Rotation about y, rad, in [−π/2, π/2].
    pub pitch: f64,
    /// Rotation about z, rad, in the IMU's [`YawRange`].
    pub yaw: f64,
}

/// One IMU reading; vectors are in the IMU's own frame.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct ImuReading {
    /// Proper acceleration (specific force) f = R^T·(a − g), m/s²: what an accelerometer measures, so
    /// an IMU at rest reads +9.81 along its up axis.
    pub linear_acceleration: Vector3<f64>,
    /// Angular velocity, rad/s.
    pub angular_velocity: Vector3<f64>,
    /// Orientation of the IMU frame in the world frame.
    pub orientation: UnitQuaternion<f64>,
    /// The same orientation as Euler angles.
    pub euler: EulerAngles,
}

/// The IMU: proper acceleration, angular velocity and orientation of a frame fixed on the vehicle.
///
/// All three come from one [`BodyState`], so they are temporally coherent. With R the rotation of
/// the IMU frame in the world (^wT_v · ^vT_imu) and r the lever arm from the vehicle origin to the IMU
/// (world frame), the reading is
/// - acceleration: R^T·(a_v + α × r + ω × (ω × r) − g), with g = (0, 0, −9.81) m/s² and α the
///   angular acceleration (the rigid-body acceleration of the mount point: tangential plus
///   centripetal terms);
/// - angular velocity: R^T·ω;
/// - orientation: R as a quaternion and as [`EulerAngles`].
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Imu {
    mount: Isometry3<f64>,
    gravity: f64,
    yaw_range: YawRange,
    acceleration_noise: Option<GaussianNoise>,
    gyro_noise: Option<GaussianNoise>,
    angle_noise: Option<GaussianNoise>,
    clock: UpdateClock,
}

impl Imu {
    /// An IMU at `mount` (^vT_imu) reporting yaw in `yaw_range`, on every update, without noise.
    pub fn new(mount: Isometry3<f64>, yaw_range: YawRange) -> Result<Self, SensorError> {
        for value in mount
            .translation
            .vector
            .iter()
            .chain(mount.rotation.coords.iter())
        {
            finite("mount", *value)?;
        }
        Ok(Imu {
            mount,
            gravity: GRAVITY,
            yaw_range,
            acceleration_noise: None,
            gyro_noise: None,
            angle_noise: None,
            clock: UpdateClock::every_update(),
        })
    }

    /// The F1TENTH twin's IMU at (0.08, 0, 0.055) m, aligned with the vehicle frame, yaw in (−π, π]
    /// (PARAMETERS.md).
    pub fn f1tenth() -> Self {
        Self::new(Isometry3::translation(0.08, 0.0, 0.055), YawRange::Signed)
            .expect("the F1TENTH IMU preset is valid")
    }

    /// The Nigel twin's IMU, at the vehicle origin (its mount is not published), yaw in [0, 2π)
    /// (PARAMETERS.md).
    pub fn nigel() -> Self {
        Self::new(Isometry3::identity(), YawRange::Positive).expect("the Nigel IMU preset is valid")
    }

    /// With Gaussian noise: on each acceleration axis (m/s²), each rate axis (rad/s) and each Euler
    /// angle (rad; the quaternion is built from the noisy angles).
    pub fn with_noise(
        mut self,
        acceleration: GaussianNoise,
        gyro: GaussianNoise,
        angles: GaussianNoise,
    ) -> Self {
        self.acceleration_noise = Some(acceleration);
        self.gyro_noise = Some(gyro);
        self.angle_noise = Some(angles);
        self
    }

    /// With its own update clock.
    pub fn with_clock(mut self, clock: UpdateClock) -> Self {
        self.clock = clock;
        self
    }

    /// With a different gravity magnitude, m/s² (finite and not negative: gravity pulls along
    /// −z).
    pub fn with_gravity(mut self, gravity: f64) -> Result<Self, SensorError> {
        self.gravity = non_negative("gravity", gravity)?;
        Ok(self)
    }

    /// The exact (noise-free) reading for `truth`.
    pub fn exact(&self, truth: &BodyState) -> ImuReading {
        let imu_pose = truth.pose * self.mount;
        let rotation = imu_pose.rotation;
        let lever_arm = truth.pose.rotation * self.mount.translation.vector;
        let omega = truth.angular_velocity;
        let acceleration = truth.linear_acceleration
            + truth.angular_acceleration.cross(&lever_arm)
            + omega.cross(&omega.cross(&lever_arm));
        let gravity = Vector3::new(0.0, 0.0, -self.gravity);
        let (roll, pitch, yaw) = rotation.euler_angles();
        ImuReading {
            linear_acceleration: rotation.inverse_transform_vector(&(acceleration - gravity)),
            angular_velocity: rotation.inverse_transform_vector(&omega),
            orientation: rotation,
            euler: EulerAngles {
                roll,
                pitch,
                yaw: self.report_yaw(yaw),
            },
        }
    }

    fn report_yaw(&self, yaw: f64) -> f64 {
        match self.yaw_range {
            YawRange::Signed => wrap_angle(yaw),
            YawRange::Positive => {
                let positive = yaw.rem_euclid(TAU);
                // rem_euclid can round up to exactly 2π for tiny negative yaws.
                if positive >= TAU { 0.0 } else { positive }
            }
        }
    }
}

impl Sensor<BodyState> for Imu {
    type Measurement<'s> = ImuReading;

    fn clock(&self) -> &UpdateClock {
        &self.clock
    }

    fn clock_mut(&mut self) -> &mut UpdateClock {
        &mut self.clock
    }

    fn measure<R: Rng + ?Sized>(&mut self, truth: &BodyState, rng: &mut R) -> ImuReading {
        let mut reading = self.exact(truth);
        if self.acceleration_noise.is_none()
            && self.gyro_noise.is_none()
            && self.angle_noise.is_none()
        {
            return reading;
        }
        let accel = self.acceleration_noise;
        let gyro = self.gyro_noise;
        reading.linear_acceleration = reading
            .linear_acceleration
            .map(|c| add_noise(c, accel, rng));
        reading.angular_velocity = reading.angular_velocity.map(|c| add_noise(c, gyro, rng));
        if let Some(noise) = self.angle_noise {
            let (roll, pitch, yaw) = reading.orientation.euler_angles();
            let noisy = UnitQuaternion::from_euler_angles(
                roll + noise.sample(rng),
                pitch + noise.sample(rng),
                yaw + noise.sample(rng),
            );
            let (roll, pitch, yaw) = noisy.euler_angles();
            reading.orientation = noisy;
            reading.euler = EulerAngles {
                roll,
                pitch,
                yaw: self.report_yaw(yaw),
            };
        }
        reading
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_angle_lands_in_minus_pi_to_pi() {
        assert_eq!(wrap_angle(0.0), 0.0);
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(TAU - 0.1) + 0.1).abs() < 1e-12);
    }

    #[test]
    fn nigel_yaw_is_in_zero_to_two_pi() {
        let imu = Imu::nigel();
        let reading = imu.exact(&BodyState::planar(0.0, 0.0, -0.5));
        assert!((reading.euler.yaw - (TAU - 0.5)).abs() < 1e-12);
        let reading = Imu::f1tenth().exact(&BodyState::planar(0.0, 0.0, -0.5));
        assert!((reading.euler.yaw + 0.5).abs() < 1e-12);
    }
}
