//! The common sensor trait, the update clock and the noise model.

use rand::Rng;
use rand_distr::StandardNormal;

use crate::error::{SensorError, non_negative};

/// A sensor: observes some truth at its own update rate and reports a measurement when one is due.
///
/// `Truth` is what the sensor looks at: the [`BodyState`](crate::BodyState) for the IPS and the IMU,
/// a wheel's rotation angle for an encoder, the state plus the world for a LIDAR. Implementations
/// provide their [`UpdateClock`] and [`Sensor::measure`]; [`Sensor::update`] is provided and is the
/// call a simulation loop makes every step.
///
/// Randomness is passed in: `rng` is drawn from only when the sensor has noise configured, so a
/// noise-free sensor is exact and its output does not depend on the generator.
pub trait Sensor<Truth: ?Sized> {
    /// What the sensor reports. It may borrow the sensor (a LIDAR lends its scan buffer).
    type Measurement<'s>
    where
        Self: 's;

    /// The sensor's update clock.
    fn clock(&self) -> &UpdateClock;

    /// The sensor's update clock, mutably.
    fn clock_mut(&mut self) -> &mut UpdateClock;

    /// Takes a measurement now, regardless of the clock.
    fn measure<R: Rng + ?Sized>(&mut self, truth: &Truth, rng: &mut R) -> Self::Measurement<'_>;

    /// Advances the clock by `dt` seconds and, if a measurement is due, takes it.
    fn update<R: Rng + ?Sized>(
        &mut self,
        dt: f64,
        truth: &Truth,
        rng: &mut R,
    ) -> Option<Self::Measurement<'_>> {
        if self.clock_mut().tick(dt) {
            Some(self.measure(truth, rng))
        } else {
            None
        }
    }

    /// The update rate, Hz (`f64::INFINITY` for a sensor that reports on every update).
    fn rate_hz(&self) -> f64 {
        self.clock().rate_hz()
    }
}

/// When a sensor is due: a fixed period, with the first measurement on the first update.
///
/// The clock keeps its phase (a 40 Hz sensor stepped at 100 Hz reports on 40 of every 100 steps, not
/// on every third), and drops measurements it missed rather than bursting when `dt` exceeds the
/// period.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct UpdateClock {
    period: f64,
    phase: f64,
    since_last: f64,
    last_interval: f64,
    started: bool,
}

impl UpdateClock {
    /// A clock for `rate_hz` measurements per second (> 0; `f64::INFINITY` for every update).
    pub fn new(rate_hz: f64) -> Result<Self, SensorError> {
        if rate_hz.is_nan() || rate_hz <= 0.0 {
            return Err(SensorError::NotPositive {
                name: "rate_hz",
                value: rate_hz,
            });
        }
        Ok(Self::with_period(1.0 / rate_hz))
    }

    /// A clock that reports on every update.
    pub const fn every_update() -> Self {
        Self::with_period(0.0)
    }

    const fn with_period(period: f64) -> Self {
        UpdateClock {
            period,
            phase: 0.0,
            since_last: 0.0,
            last_interval: 0.0,
            started: false,
        }
    }

    /// The period between measurements, s (0 for every update).
    pub fn period(&self) -> f64 {
        self.period
    }

    /// The update rate, Hz.
    pub fn rate_hz(&self) -> f64 {
        1.0 / self.period
    }

    /// The time between the last two measurements, s (the time since the clock started for the
    /// first measurement).
    pub fn last_interval(&self) -> f64 {
        self.last_interval
    }

    /// Advances the clock by `dt` s (NaN, infinite and negative steps count as 0) and returns
    /// whether a measurement is due.
    pub fn tick(&mut self, dt: f64) -> bool {
        let dt = if dt.is_finite() && dt > 0.0 { dt } else { 0.0 };
        self.phase += dt;
        self.since_last += dt;
        // A relative tolerance so that 0.025 s accumulated from 0.005 s steps counts as due.
        let due = !self.started || self.phase >= self.period * (1.0 - 1e-9);
        if due {
            if self.started {
                self.phase -= self.period;
                if self.phase >= self.period || self.phase < 0.0 {
                    self.phase = 0.0;
                }
            } else {
                self.phase = 0.0;
            }
            self.started = true;
            self.last_interval = self.since_last;
            self.since_last = 0.0;
        }
        due
    }

    /// Restarts the clock: the next update is due.
    pub fn reset(&mut self) {
        *self = Self::with_period(self.period);
    }
}

/// Zero-mean Gaussian noise with a fixed standard deviation.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct GaussianNoise {
    std_dev: f64,
}

impl GaussianNoise {
    /// Noise with standard deviation `std_dev` (>= 0, in the unit of the measured quantity).
    pub fn new(std_dev: f64) -> Result<Self, SensorError> {
        non_negative("std_dev", std_dev)?;
        Ok(GaussianNoise { std_dev })
    }

    /// The standard deviation.
    pub fn std_dev(&self) -> f64 {
        self.std_dev
    }

    /// One sample.
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> f64 {
        let unit: f64 = rng.sample(StandardNormal);
        self.std_dev * unit
    }
}

/// Adds a sample of `noise`, if any, to `value`.
pub(crate) fn add_noise<R: Rng + ?Sized>(
    value: f64,
    noise: Option<GaussianNoise>,
    rng: &mut R,
) -> f64 {
    match noise {
        Some(noise) => value + noise.sample(rng),
        None => value,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_40_hz_clock_stepped_at_200_hz_fires_every_fifth_step() {
        let mut clock = UpdateClock::new(40.0).unwrap();
        let fired: Vec<bool> = (0..11).map(|_| clock.tick(0.005)).collect();
        let expected = [
            true, false, false, false, false, true, false, false, false, false, true,
        ];
        assert_eq!(fired, expected);
        assert!((clock.last_interval() - 0.025).abs() < 1e-12);
    }

    #[test]
    fn a_7_hz_clock_keeps_its_phase_at_100_hz() {
        let mut clock = UpdateClock::new(7.0).unwrap();
        let count = (0..1000).filter(|_| clock.tick(0.01)).count();
        // 10 s at 7 Hz: the first at t = 0.01 s, then every 1/7 s.
        assert_eq!(count, 70);
    }

    #[test]
    fn bad_rates_are_errors() {
        assert!(UpdateClock::new(0.0).is_err());
        assert!(UpdateClock::new(f64::NAN).is_err());
        assert!(GaussianNoise::new(-1.0).is_err());
    }
}
