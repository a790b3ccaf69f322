//! Incremental wheel encoders and the moving-average speed estimate.

use std::f64::consts::TAU;

use rand::Rng;

#[cfg(feature = "serde")]
use crate::error::finite;
use crate::error::{SensorError, positive};
use crate::sensor::{GaussianNoise, Sensor, UpdateClock};

/// The sense of the last tick change.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum Direction {
    /// Ticks increased: the wheel rolls forward.
    Forward,
    /// Ticks decreased: the wheel rolls backward.
    Reverse,
    /// No tick since the previous reading.
    Stopped,
}

/// One encoder reading.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct EncoderReading {
    /// Accumulated whole ticks since the wheel angle was zero (negative after net reverse rotation).
    pub ticks: i64,
    /// The sense of the tick change since the previous reading.
    pub direction: Direction,
    /// Moving average of Δticks/Δt over the last readings, ticks/s.
    pub tick_rate: f64,
    /// The same estimate as a wheel speed, rad/s.
    pub angular_speed: f64,
}

/// An incremental encoder on a wheel: ^iN_ticks = ^iPPR · ^iGR · ^iN_rev, counted as whole ticks.
///
/// `Truth` is the wheel's accumulated rotation angle, rad (positive rolling forward); N_rev is that
/// angle over 2π. The tick count is floor(PPR·GR·N_rev) (to 1e-6 tick, so that exactly half a
/// revolution backwards is exactly −PPR·GR/2 ticks). The speed estimate is the one the original
/// observation used: a moving average of Δticks/Δt over the last `window` readings (5 for Nigel,
/// PARAMETERS.md), with Δt the time between readings from the sensor's clock. The first reading has no
/// previous one and reports a zero rate.
///
/// Without noise its only error is the quantisation to whole ticks. [`IncrementalEncoder::with_tick_noise`]
/// adds a Gaussian error to each reading's count (edge-detection jitter), rounded to whole ticks;
/// it does not accumulate, and the speed estimate sees it through Δticks.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(try_from = "EncoderState"))]
pub struct IncrementalEncoder {
    ticks_per_revolution: f64,
    clock: UpdateClock,
    rates: Vec<f64>,
    next_rate: usize,
    rate_count: usize,
    last_ticks: Option<i64>,
    #[cfg_attr(feature = "serde", serde(default))]
    tick_noise: Option<GaussianNoise>,
}

/// What a saved [`IncrementalEncoder`] holds, before its checks: positive ticks per revolution, a
/// window of at least one finite rate, and positions inside it.
#[cfg(feature = "serde")]
#[derive(serde::Deserialize)]
struct EncoderState {
    ticks_per_revolution: f64,
    clock: UpdateClock,
    rates: Vec<f64>,
    next_rate: usize,
    rate_count: usize,
    last_ticks: Option<i64>,
    #[serde(default)]
    tick_noise: Option<GaussianNoise>,
}

#[cfg(feature = "serde")]
impl TryFrom<EncoderState> for IncrementalEncoder {
    type Error = SensorError;

    fn try_from(state: EncoderState) -> Result<Self, SensorError> {
        positive("ticks_per_revolution", state.ticks_per_revolution)?;
        let window = state.rates.len();
        if window == 0 {
            return Err(SensorError::Zero { name: "window" });
        }
        for &rate in &state.rates {
            finite("rates", rate)?;
        }
        for (name, at, most) in [
            ("next_rate", state.next_rate, window - 1),
            ("rate_count", state.rate_count, window),
        ] {
            if at > most {
                return Err(SensorError::StateOutOfRange {
                    name,
                    value: at as f64,
                    max: most as f64,
                });
            }
        }
        Ok(IncrementalEncoder {
            ticks_per_revolution: state.ticks_per_revolution,
            clock: state.clock,
            rates: state.rates,
            next_rate: state.next_rate,
            rate_count: state.rate_count,
            last_ticks: state.last_ticks,
            tick_noise: state.tick_noise,
        })
    }
}

impl IncrementalEncoder {
    /// An encoder with `pulses_per_revolution` pulses per motor revolution behind a gear ratio
    /// `gear_ratio` (> 0), averaging the speed over `window` (>= 1) readings, reporting on every
    /// update.
    pub fn new(
        pulses_per_revolution: u32,
        gear_ratio: f64,
        window: usize,
    ) -> Result<Self, SensorError> {
        positive("pulses_per_revolution", f64::from(pulses_per_revolution))?;
        positive("gear_ratio", gear_ratio)?;
        if window == 0 {
            return Err(SensorError::Zero { name: "window" });
        }
        Ok(IncrementalEncoder {
            ticks_per_revolution: f64::from(pulses_per_revolution) * gear_ratio,
            clock: UpdateClock::every_update(),
            rates: vec![0.0; window],
            next_rate: 0,
            rate_count: 0,
            last_ticks: None,
            tick_noise: None,
        })
    }

    /// The encoders of both twins: 16 pulses/rev × gear ratio 120 = 1920 ticks per wheel revolution,
    /// speed averaged over 5 readings (PARAMETERS.md: F1TENTH rear-wheel encoders, Nigel encoders).
    pub fn autodrive() -> Self {
        Self::new(16, 120.0, 5).expect("the AutoDRIVE encoder preset is valid")
    }

    /// With its own update clock.
    pub fn with_clock(mut self, clock: UpdateClock) -> Self {
        self.clock = clock;
        self
    }

    /// With Gaussian noise on each reading's tick count, in ticks (rounded to whole ticks). The
    /// error is per reading, not accumulated: the count stays the wheel angle's plus this reading's
    /// error, as when the edges of the pulse train are detected with jitter.
    pub fn with_tick_noise(mut self, noise: GaussianNoise) -> Self {
        self.tick_noise = Some(noise);
        self
    }

    /// Ticks per wheel revolution, PPR·GR.
    pub fn ticks_per_revolution(&self) -> f64 {
        self.ticks_per_revolution
    }

    /// The whole-tick count for a wheel angle, rad: floor(PPR·GR·angle/2π) (a non-finite angle
    /// counts as 0).
    pub fn ticks_at(&self, wheel_angle: f64) -> i64 {
        if !wheel_angle.is_finite() {
            return 0;
        }
        let ticks = (self.ticks_per_revolution * wheel_angle / TAU + 1e-6).floor();
        // Saturating float-to-int conversion: no panic on absurd angles.
        ticks as i64
    }

    /// Forgets the speed history (the tick count is a function of the angle and needs no reset).
    pub fn reset(&mut self) {
        self.rates.iter_mut().for_each(|r| *r = 0.0);
        self.next_rate = 0;
        self.rate_count = 0;
        self.last_ticks = None;
        self.clock.reset();
    }
}

impl Sensor<f64> for IncrementalEncoder {
    type Measurement<'s> = EncoderReading;

    fn clock(&self) -> &UpdateClock {
        &self.clock
    }

    fn clock_mut(&mut self) -> &mut UpdateClock {
        &mut self.clock
    }

    fn measure<R: Rng + ?Sized>(&mut self, wheel_angle: &f64, rng: &mut R) -> EncoderReading {
        let error = self
            .tick_noise
            .map_or(0, |noise| noise.sample(rng).round() as i64);
        let ticks = self.ticks_at(*wheel_angle).saturating_add(error);
        let interval = self.clock.last_interval();
        let delta = self.last_ticks.map_or(0, |last| ticks.saturating_sub(last));
        if self.last_ticks.is_some() && interval > 0.0 {
            self.rates[self.next_rate] = delta as f64 / interval;
            self.next_rate = (self.next_rate + 1) % self.rates.len();
            self.rate_count = (self.rate_count + 1).min(self.rates.len());
        }
        self.last_ticks = Some(ticks);
        let tick_rate = if self.rate_count == 0 {
            0.0
        } else {
            self.rates.iter().take(self.rate_count).sum::<f64>() / self.rate_count as f64
        };
        EncoderReading {
            ticks,
            direction: match delta.signum() {
                1 => Direction::Forward,
                -1 => Direction::Reverse,
                _ => Direction::Stopped,
            },
            tick_rate,
            angular_speed: tick_rate * TAU / self.ticks_per_revolution,
        }
    }
}
