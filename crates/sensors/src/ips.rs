//! The indoor positioning system: where the vehicle is.

use nalgebra::{Point3, Vector3};
use rand::Rng;

use crate::error::{SensorError, finite};
use crate::sensor::{GaussianNoise, Sensor, UpdateClock, add_noise};
use crate::state::BodyState;

/// The IPS: the world position (x, y, z), m, of a point fixed on the vehicle, from the vehicle
/// transform: p = ^wT_v · ^vp_ips.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Ips {
    mount: Vector3<f64>,
    noise: Option<GaussianNoise>,
    clock: UpdateClock,
}

impl Ips {
    /// An IPS at `mount` (vehicle frame, m), reporting on every update, without noise.
    pub fn new(mount: Vector3<f64>) -> Result<Self, SensorError> {
        for value in mount.iter() {
            finite("mount", *value)?;
        }
        Ok(Ips {
            mount,
            noise: None,
            clock: UpdateClock::every_update(),
        })
    }

    /// The F1TENTH twin's IPS at (0.08, 0, 0.055) m from the rear-axle centre (PARAMETERS.md).
    pub fn f1tenth() -> Self {
        Self::new(Vector3::new(0.08, 0.0, 0.055)).expect("the F1TENTH IPS preset is valid")
    }

    /// An IPS at the vehicle-frame origin (Nigel's mount is not published).
    pub fn at_origin() -> Self {
        Self::new(Vector3::zeros()).expect("the origin is a valid mount")
    }

    /// With independent Gaussian noise on each coordinate, m.
    pub fn with_noise(mut self, noise: GaussianNoise) -> Self {
        self.noise = Some(noise);
        self
    }

    /// With its own update clock.
    pub fn with_clock(mut self, clock: UpdateClock) -> Self {
        self.clock = clock;
        self
    }

    /// The mount point in the vehicle frame, m.
    pub fn mount(&self) -> Vector3<f64> {
        self.mount
    }
}

impl Sensor<BodyState> for Ips {
    type Measurement<'s> = Point3<f64>;

    fn clock(&self) -> &UpdateClock {
        &self.clock
    }

    fn clock_mut(&mut self) -> &mut UpdateClock {
        &mut self.clock
    }

    fn measure<R: Rng + ?Sized>(&mut self, truth: &BodyState, rng: &mut R) -> Point3<f64> {
        let exact = truth.pose * Point3::from(self.mount);
        exact.map(|c| add_noise(c, self.noise, rng))
    }
}
