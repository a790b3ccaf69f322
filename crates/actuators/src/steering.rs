//! The steering actuator and the Ackermann geometry of the front wheels.

// 0.5236 rad is the steering limit exactly as the sources publish it, not an approximation of π/6.
#![allow(clippy::approx_constant)]

use crate::actuator::{Actuator, clamp_normalized, sanitize_dt};
use crate::error::{
    CommandError, ParamError, check_dt, check_normalized, positive, positive_or_infinite,
};

/// The steer angles of the two front wheels, rad (positive = left, about +z).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct AckermannAngles {
    /// Front-left wheel, rad.
    pub left: f64,
    /// Front-right wheel, rad.
    pub right: f64,
}

/// Ackermann steering: the two front-wheel angles for the bicycle-model steer angle `delta`, with
/// wheelbase `l` and track width `w` (m).
///
/// The paper writes δ_l = atan(2l·tanδ / (2l + w·tanδ)) and δ_r = atan(2l·tanδ / (2l − w·tanδ)).
/// That form is for the paper's (Unity's) sign convention, where a positive angle turns the wheels to
/// the right (clockwise seen from above), which makes the left wheel the outer one. This workspace
/// uses the right-handed convention: positive = left, about +z, where the left wheel is the inner one
/// and must turn more. Writing the paper's formula in its own convention and negating every angle
/// (δ_paper = −δ) gives, in ours:
///
/// δ_l = atan(2l·tanδ / (2l − w·tanδ)),  δ_r = atan(2l·tanδ / (2l + w·tanδ)),
///
/// the same pair of equations with the wheels' roles swapped. Both wheel axles then pass through the
/// turn centre (0, l / tanδ) on the rear-axle line (x = 0, the vehicle frame's origin at the rear-axle
/// centre). `delta = 0` gives exactly 0 on both wheels; the result is odd in `delta` (mirror
/// symmetry). Past the singularity tanδ = 2l/w (the inner wheel at 90°) the output stays finite but
/// meaningless; [`SteeringActuator::new`] rejects steering limits that reach it.
pub fn ackermann(delta: f64, wheelbase: f64, track_width: f64) -> AckermannAngles {
    let tan_delta = delta.tan();
    let two_l = 2.0 * wheelbase;
    let numerator = two_l * tan_delta;
    AckermannAngles {
        left: (numerator / (two_l - track_width * tan_delta)).atan(),
        right: (numerator / (two_l + track_width * tan_delta)).atan(),
    }
}

/// Parameters of a [`SteeringActuator`].
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct SteeringParams {
    /// Steering limit: the bicycle-model angle at command ±1, rad (> 0).
    pub max_angle: f64,
    /// Largest steering rate |δ̇|, rad/s (> 0; `f64::INFINITY` for none, saved as `null`).
    #[cfg_attr(
        feature = "serde",
        serde(with = "unlimited", default = "unlimited::none")
    )]
    pub max_rate: f64,
    /// Largest steering acceleration |δ̈| = τ_steer,max / I_steer, rad/s² (> 0; `f64::INFINITY` for
    /// a massless steering linkage, saved as `null`). See [`SteeringParams::with_servo`].
    #[cfg_attr(
        feature = "serde",
        serde(with = "unlimited", default = "unlimited::none")
    )]
    pub max_acceleration: f64,
    /// Wheelbase l, m (> 0), for the Ackermann geometry.
    pub wheelbase: f64,
    /// Track width w, m (> 0), for the Ackermann geometry.
    pub track_width: f64,
}

/// A limit whose `f64::INFINITY` ("none") is saved as a missing value (`null` in JSON, which has
/// no infinity); a `null` or a missing field reads back as no limit.
#[cfg(feature = "serde")]
mod unlimited {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub(super) fn none() -> f64 {
        f64::INFINITY
    }

    pub(super) fn serialize<S: Serializer>(limit: &f64, serializer: S) -> Result<S::Ok, S::Error> {
        (*limit != f64::INFINITY)
            .then_some(*limit)
            .serialize(serializer)
    }

    pub(super) fn deserialize<'de, D: Deserializer<'de>>(deserializer: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(deserializer)?.unwrap_or(f64::INFINITY))
    }
}

impl SteeringParams {
    /// The F1TENTH digital twin: limit 0.5236 rad (30°), rate 3.2 rad/s, wheelbase 0.324 m, track
    /// width 0.236 m (PARAMETERS.md, "F1TENTH digital twin"). No steering inertia is published, so
    /// the acceleration is unlimited: the angle slews at the rate limit.
    pub const fn f1tenth() -> Self {
        SteeringParams {
            max_angle: 0.5236,
            max_rate: 3.2,
            max_acceleration: f64::INFINITY,
            wheelbase: 0.3240,
            track_width: 0.2360,
        }
    }

    /// The Nigel digital twin: limit 30° (0.5236 rad), wheelbase 0.1415 m, track width 0.153 m
    /// (PARAMETERS.md, "Nigel digital twin"). No steering rate is published for Nigel, so this preset
    /// borrows the F1TENTH's 3.2 rad/s (the same class of hobby servo); set `max_rate` to
    /// `f64::INFINITY` for an instantaneous steer.
    pub const fn nigel() -> Self {
        SteeringParams {
            max_angle: 0.5236,
            max_rate: 3.2,
            max_acceleration: f64::INFINITY,
            wheelbase: 0.1415,
            track_width: 0.153,
        }
    }

    /// Sets the acceleration limit from the steering servo's peak torque and the steering inertia:
    /// τ_steer = I_steer·ω̇_steer (the paper's "Actuator Models"), so |ω̇| <= τ_max / I_steer.
    pub fn with_servo(self, max_torque: f64, inertia: f64) -> Self {
        SteeringParams {
            max_acceleration: max_torque / inertia,
            ..self
        }
    }

    /// Checks the parameters, including that the steering limit stays short of the Ackermann
    /// singularity (tan δ_max < 2l/w).
    pub fn validate(&self) -> Result<(), ParamError> {
        positive("max_angle", self.max_angle)?;
        positive_or_infinite("max_rate", self.max_rate)?;
        positive_or_infinite("max_acceleration", self.max_acceleration)?;
        positive("wheelbase", self.wheelbase)?;
        positive("track_width", self.track_width)?;
        let limit = 2.0 * self.wheelbase / self.track_width;
        if self.max_angle >= std::f64::consts::FRAC_PI_2 || self.max_angle.tan() >= limit {
            return Err(ParamError::AckermannSingular {
                max_angle: self.max_angle,
                limit,
            });
        }
        Ok(())
    }
}

/// The steering actuator's state after a step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct SteeringOutput {
    /// The bicycle-model steer angle δ, rad (positive = left).
    pub angle: f64,
    /// The steering rate δ̇, rad/s.
    pub rate: f64,
    /// The front-wheel angles from [`ackermann`].
    pub wheels: AckermannAngles,
}

/// Normalised steer command to a rate- and acceleration-limited steer angle, then Ackermann angles.
///
/// The command u ∈ [-1, 1] (NaN counts as 0, values outside are clamped) asks for δ* = u·δ_max. The
/// angle moves toward δ* as a servo with the torque balance τ_steer = I_steer·ω̇_steer: it accelerates
/// at most at `max_acceleration`, runs at most at `max_rate`, and brakes in time to stop at δ*
/// without overshoot (the time-optimal profile; with unlimited acceleration it is a pure slew at the
/// rate limit, so a step of Δ rad is reached after Δ / max_rate seconds).
///
/// With the `serde` feature a saved actuator is checked as it is read back: its parameters as
/// [`SteeringActuator::new`] checks them, its angle and rate finite and within their limits.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(try_from = "SteeringActuatorState"))]
pub struct SteeringActuator {
    params: SteeringParams,
    angle: f64,
    rate: f64,
}

/// What a saved [`SteeringActuator`] holds, before its checks.
#[cfg(feature = "serde")]
#[derive(serde::Deserialize)]
struct SteeringActuatorState {
    params: SteeringParams,
    angle: f64,
    rate: f64,
}

#[cfg(feature = "serde")]
impl TryFrom<SteeringActuatorState> for SteeringActuator {
    type Error = ParamError;

    fn try_from(state: SteeringActuatorState) -> Result<Self, ParamError> {
        let mut actuator = Self::new(state.params)?;
        let limits = actuator.params;
        actuator.angle = crate::error::within("angle", state.angle, limits.max_angle)?;
        actuator.rate = crate::error::within("rate", state.rate, limits.max_rate)?;
        Ok(actuator)
    }
}

impl SteeringActuator {
    /// A steering actuator with straight wheels at rest, after checking `params`.
    pub fn new(params: SteeringParams) -> Result<Self, ParamError> {
        params.validate()?;
        Ok(SteeringActuator {
            params,
            angle: 0.0,
            rate: 0.0,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &SteeringParams {
        &self.params
    }

    /// The current bicycle-model steer angle, rad.
    pub fn angle(&self) -> f64 {
        self.angle
    }

    /// The current output (angle, rate and wheel angles) without stepping.
    pub fn output(&self) -> SteeringOutput {
        SteeringOutput {
            angle: self.angle,
            rate: self.rate,
            wheels: ackermann(self.angle, self.params.wheelbase, self.params.track_width),
        }
    }

    /// Like [`Actuator::step`], but rejects a NaN or out-of-range command and a bad `dt`.
    pub fn try_step(&mut self, steer: f64, dt: f64) -> Result<SteeringOutput, CommandError> {
        check_normalized("steer", steer)?;
        check_dt(dt)?;
        Ok(self.step(steer, dt))
    }

    fn advance(&mut self, target: f64, dt: f64) {
        let error = target - self.angle;
        let max_rate = self.params.max_rate;
        let max_acceleration = self.params.max_acceleration;
        if max_acceleration.is_infinite() {
            let max_step = max_rate * dt;
            if error.abs() <= max_step {
                self.rate = error / dt;
                self.angle = target;
            } else {
                self.rate = max_step.copysign(error) / dt;
                self.angle += max_step.copysign(error);
            }
            return;
        }
        if error.abs() <= max_acceleration * dt * dt {
            self.angle = target;
            self.rate = 0.0;
            return;
        }
        // The fastest end-of-step rate v from which the servo can still stop at the target,
        // v² = 2·a·e', where e' is the error left after this step's trapezoidal move
        // e' = |e| − (r + v)·dt/2 (r the rate along the error now): the positive root of
        // v² + a·dt·v − (2·a·|e| − a·dt·r) = 0. Using e' rather than |e| keeps the discrete profile
        // from overshooting the braking curve at the switch from accelerating to braking.
        let direction = error.signum();
        let max_change = max_acceleration * dt;
        let rate_along_error = self.rate * direction;
        let discriminant = max_change * max_change
            + 4.0 * (2.0 * max_acceleration * error.abs() - max_change * rate_along_error).max(0.0);
        let stopping_rate = 0.5 * (discriminant.sqrt() - max_change);
        let desired_rate = direction * max_rate.min(stopping_rate);
        let new_rate = self.rate + (desired_rate - self.rate).clamp(-max_change, max_change);
        let new_angle = self.angle + 0.5 * (self.rate + new_rate) * dt;
        let overshoots = (target - new_angle) * error <= 0.0;
        if overshoots {
            self.angle = target;
            self.rate = 0.0;
        } else {
            self.angle = new_angle;
            self.rate = new_rate;
        }
    }
}

impl Actuator for SteeringActuator {
    type Command = f64;
    type Output = SteeringOutput;

    /// Steps toward `steer · max_angle`; see the type's documentation.
    fn step(&mut self, steer: f64, dt: f64) -> SteeringOutput {
        let dt = sanitize_dt(dt);
        let target = clamp_normalized(steer) * self.params.max_angle;
        if dt > 0.0 {
            self.advance(target, dt);
        }
        self.output()
    }

    fn reset(&mut self) {
        self.angle = 0.0;
        self.rate = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_in_zero_out() {
        let angles = ackermann(0.0, 0.324, 0.236);
        assert_eq!(angles.left, 0.0);
        assert_eq!(angles.right, 0.0);
    }

    #[test]
    fn left_turn_turns_the_left_wheel_more() {
        let angles = ackermann(0.3, 0.324, 0.236);
        assert!(angles.left > 0.3 && 0.3 > angles.right && angles.right > 0.0);
    }

    #[test]
    fn rate_limit_reaches_full_lock_in_limit_over_rate() {
        let mut steering = SteeringActuator::new(SteeringParams::f1tenth()).unwrap();
        let dt = 0.001;
        let expected_time: f64 = 0.5236 / 3.2; // 0.163625 s
        let steps_before = (expected_time / dt).floor() as usize;
        let out = steering.hold(1.0, dt, steps_before);
        assert!(out.angle < 0.5236);
        assert!((out.rate - 3.2).abs() < 1e-9);
        let out = steering.step(1.0, dt);
        assert_eq!(out.angle, 0.5236);
    }

    #[test]
    fn acceleration_limit_gives_the_time_optimal_profile() {
        // A short move that never reaches the rate limit: Δ = a·(T/2)², so T = 2·sqrt(Δ/a).
        let params = SteeringParams::f1tenth().with_servo(0.5, 0.01); // 50 rad/s²
        let mut steering = SteeringActuator::new(params).unwrap();
        let target = 0.2 * 0.5236;
        let expected_time = 2.0 * (target / 50.0f64).sqrt();
        let dt = 1e-4;
        let mut time = 0.0;
        let mut peak_rate: f64 = 0.0;
        while steering.angle() != target && time < 1.0 {
            let out = steering.step(0.2, dt);
            peak_rate = peak_rate.max(out.rate);
            assert!(out.angle <= target);
            time += dt;
        }
        assert!(
            (time - expected_time).abs() < 0.01 * expected_time,
            "{time} vs {expected_time}"
        );
        assert!(peak_rate <= 3.2);
    }

    #[test]
    fn singular_limits_are_rejected() {
        let params = SteeringParams {
            max_angle: 1.4,
            ..SteeringParams::f1tenth()
        };
        assert!(matches!(
            SteeringActuator::new(params),
            Err(ParamError::AckermannSingular { .. })
        ));
    }

    #[test]
    fn nan_steer_is_straight_and_try_step_rejects_it() {
        let mut steering = SteeringActuator::new(SteeringParams::f1tenth()).unwrap();
        steering.hold(1.0, 0.01, 100);
        let out = steering.hold(f64::NAN, 0.01, 100);
        assert_eq!(out.angle, 0.0);
        assert!(steering.try_step(f64::NAN, 0.01).is_err());
        assert!(steering.try_step(-1.01, 0.01).is_err());
        assert!(steering.try_step(0.5, -0.01).is_err());
    }
}
