//! Actuator feedback: what the throttle and steering actuators report back.

use rand::Rng;

use crate::error::{SensorError, interval};
use crate::sensor::{GaussianNoise, Sensor, UpdateClock, add_noise};

/// Reads back an actuator's applied value (the paper's throttle and steering feedback that closes the
/// loop): the true value plus optional noise, clamped to the actuator's range.
///
/// `Truth` is the applied value itself (`f64`): the normalised throttle the drive actuator applies,
/// or the steer angle (rad) the steering actuator has reached.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(try_from = "FeedbackSensorState"))]
pub struct FeedbackSensor {
    min: f64,
    max: f64,
    noise: Option<GaussianNoise>,
    clock: UpdateClock,
}

/// What a saved [`FeedbackSensor`] holds, before its range is checked as [`FeedbackSensor::new`]
/// checks it.
#[cfg(feature = "serde")]
#[derive(serde::Deserialize)]
struct FeedbackSensorState {
    min: f64,
    max: f64,
    noise: Option<GaussianNoise>,
    clock: UpdateClock,
}

#[cfg(feature = "serde")]
impl TryFrom<FeedbackSensorState> for FeedbackSensor {
    type Error = SensorError;

    fn try_from(state: FeedbackSensorState) -> Result<Self, SensorError> {
        Ok(FeedbackSensor {
            noise: state.noise,
            clock: state.clock,
            ..Self::new(state.min, state.max)?
        })
    }
}

impl FeedbackSensor {
    /// A feedback sensor for values in [`min`, `max`], reporting on every update, without noise.
    pub fn new(min: f64, max: f64) -> Result<Self, SensorError> {
        interval("feedback range", min, max)?;
        Ok(FeedbackSensor {
            min,
            max,
            noise: None,
            clock: UpdateClock::every_update(),
        })
    }

    /// Throttle feedback: a normalised throttle in [-1, 1].
    pub fn throttle() -> Self {
        FeedbackSensor {
            min: -1.0,
            max: 1.0,
            noise: None,
            clock: UpdateClock::every_update(),
        }
    }

    /// Steering feedback: a steer angle in [-`max_angle`, `max_angle`], rad.
    pub fn steering(max_angle: f64) -> Result<Self, SensorError> {
        Self::new(-max_angle, max_angle)
    }

    /// With Gaussian noise on the reading (before the clamp).
    pub fn with_noise(mut self, noise: GaussianNoise) -> Self {
        self.noise = Some(noise);
        self
    }

    /// With its own update clock.
    pub fn with_clock(mut self, clock: UpdateClock) -> Self {
        self.clock = clock;
        self
    }
}

impl Sensor<f64> for FeedbackSensor {
    type Measurement<'s> = f64;

    fn clock(&self) -> &UpdateClock {
        &self.clock
    }

    fn clock_mut(&mut self) -> &mut UpdateClock {
        &mut self.clock
    }

    /// The applied value plus noise, clamped to the range; a NaN truth reads as the middle of the
    /// range.
    fn measure<R: Rng + ?Sized>(&mut self, truth: &f64, rng: &mut R) -> f64 {
        let value = if truth.is_nan() {
            0.5 * (self.min + self.max)
        } else {
            *truth
        };
        add_noise(value, self.noise, rng).clamp(self.min, self.max)
    }
}
