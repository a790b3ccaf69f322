//! The drive actuator: normalised throttle to per-wheel drive and brake torques.

use av_vehicle_dynamics::WheelId;

use crate::actuator::{Actuator, clamp_normalized, sanitize_dt};
use crate::error::{CommandError, ParamError, check_dt, check_normalized, non_negative, positive};

/// Which wheels the motor drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum DriveLayout {
    /// Rear-wheel drive (Nigel).
    RearWheel,
    /// Front-wheel drive.
    FrontWheel,
    /// All-wheel drive (F1TENTH digital twin).
    AllWheel,
}

impl DriveLayout {
    /// Whether this layout drives `wheel`.
    pub const fn drives(self, wheel: WheelId) -> bool {
        match self {
            DriveLayout::RearWheel => !wheel.is_front(),
            DriveLayout::FrontWheel => wheel.is_front(),
            DriveLayout::AllWheel => true,
        }
    }
}

/// How the drive reaches its top speed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum SpeedLimit {
    /// An electric motor's back-EMF: the duty cycle `u` sets the motor's no-load speed, and the
    /// torque falls linearly with the wheel's speed, `τ = τ_max·(u − r·ω / v_top)`, reaching zero at a
    /// tread speed of `u·v_top`. The throttle then behaves like a PWM duty cycle on a DC motor: half
    /// throttle settles at half the top speed. The speed-dependent part goes to the vehicle model as
    /// [`drive_damping`](av_vehicle_dynamics::WheelInput::drive_damping), which integrates it
    /// implicitly. The default.
    #[default]
    BackEmf,
    /// The original's hard cut-off: `u·τ_max` below the top speed, nothing at or above it. With the
    /// twins' torques (far above what the tires transmit) every throttle above a few per cent
    /// accelerates the car alike, with the wheels spinning, until the cut-off.
    CutOff,
}

/// Parameters of a [`DriveActuator`]. Build presets with [`DriveParams::f1tenth`],
/// [`DriveParams::f1tenth_documented`] or [`DriveParams::nigel`]; check custom ones with
/// [`DriveActuator::new`].
///
/// Torques are per driven wheel, as Unity's `WheelCollider.motorTorque` (which the digital twins set
/// on each driven wheel) is.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct DriveParams {
    /// Drive torque on each driven wheel at full throttle, N·m (the torque limit, > 0).
    pub max_torque: f64,
    /// Top speed, m/s (> 0): at or above it the motor gives no torque in the direction of motion.
    pub top_speed: f64,
    /// Time constant of the first-order response of the torque to the throttle, s (>= 0; 0 is an
    /// instantaneous response).
    pub time_constant: f64,
    /// Brake torque applied to every wheel while the throttle is exactly zero, N·m (>= 0).
    pub idle_brake_torque: f64,
    /// Which wheels are driven.
    pub layout: DriveLayout,
    /// How the top speed is enforced.
    pub speed_limit: SpeedLimit,
    /// Radius of the driven wheels, m (> 0): turns `top_speed` into the motor's no-load wheel speed
    /// for [`SpeedLimit::BackEmf`].
    pub wheel_radius: f64,
}

impl DriveParams {
    /// The F1TENTH digital twin with the paper's torque-limited actuator: all-wheel drive,
    /// 85.6 N·m per wheel, top speed 22.88 m/s, idle brake equal to the motor torque
    /// (PARAMETERS.md, "F1TENTH digital twin", drive).
    ///
    /// Why this and not the documented 428 N·m ([`DriveParams::f1tenth_documented`]): the paper is
    /// our specification, and it reports the torque-limited value. Neither value is close to what the
    /// tires can transmit: with wheel radius 0.059 m and mass 3.906 kg, the largest useful torque per
    /// wheel is about μ_peak·(m·g/4)·r = 0.72 · 9.58 N · 0.059 m ≈ 0.41 N·m, so at either setting
    /// the car is traction-limited from standstill and its acceleration is set by the tire model, and
    /// its speed by the motor's back-EMF ([`SpeedLimit::BackEmf`]: throttle `u` settles at
    /// `u · 22.88 m/s`; [`SpeedLimit::CutOff`] restores the original's hard cut-off). The torque
    /// value mainly sets how fast a wheel
    /// spins up when it slips (ω̇ = τ/I_w, see [`free_wheel_acceleration`]); the lower of the two is
    /// the less stiff for the vehicle integrator, which is a second reason to prefer it.
    ///
    /// No response delay is published, so `time_constant` is 0 (the original sets the wheel torque
    /// directly).
    pub const fn f1tenth() -> Self {
        DriveParams {
            max_torque: 85.6,
            top_speed: 22.88,
            time_constant: 0.0,
            idle_brake_torque: 85.6,
            layout: DriveLayout::AllWheel,
            speed_limit: SpeedLimit::BackEmf,
            wheel_radius: 0.0590,
        }
    }

    /// The F1TENTH digital twin with the motor torque as the sim-racing guide documents it:
    /// 428 N·m per wheel (otherwise as [`DriveParams::f1tenth`]; PARAMETERS.md). The original code's
    /// variant, offered as an option.
    pub const fn f1tenth_documented() -> Self {
        DriveParams {
            max_torque: 428.0,
            idle_brake_torque: 428.0,
            ..Self::f1tenth()
        }
    }

    /// The Nigel digital twin: rear-wheel drive, 2.352 N·m per driven wheel, and when the throttle is
    /// zero a brake torque equal to the motor torque holds all wheels (PARAMETERS.md, "Nigel digital
    /// twin"). The top speed is the real car's linear speed limit, 0.267 m/s (PARAMETERS.md notes the
    /// simulator may allow more: raise `top_speed` for that). No response delay is published.
    pub const fn nigel() -> Self {
        DriveParams {
            max_torque: 2.352,
            top_speed: 0.267,
            time_constant: 0.0,
            idle_brake_torque: 2.352,
            layout: DriveLayout::RearWheel,
            speed_limit: SpeedLimit::BackEmf,
            wheel_radius: 0.0325,
        }
    }

    /// Checks that the parameters describe a physical drive.
    pub fn validate(&self) -> Result<(), ParamError> {
        positive("max_torque", self.max_torque)?;
        positive("top_speed", self.top_speed)?;
        non_negative("time_constant", self.time_constant)?;
        non_negative("idle_brake_torque", self.idle_brake_torque)?;
        positive("wheel_radius", self.wheel_radius)?;
        Ok(())
    }
}

/// What the drive actuator is told each step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct DriveCommand {
    /// Normalised throttle (PWM duty cycle) in [-1, 1]; negative drives backwards.
    pub throttle: f64,
    /// The vehicle's current forward speed, m/s (signed, along the vehicle x axis): the feedback the
    /// top-speed limit needs.
    pub forward_speed: f64,
}

/// The drive actuator's output: per-wheel torques in [`WheelId`] order (FL, FR, RL, RR).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct DriveOutput {
    /// Drive torque per wheel at zero wheel speed, N·m (positive drives forward; 0 on undriven
    /// wheels).
    pub drive_torque: [f64; 4],
    /// Fall of the drive torque with wheel speed per wheel, N·m·s/rad (the back-EMF; 0 on undriven
    /// wheels and with [`SpeedLimit::CutOff`]).
    pub drive_damping: [f64; 4],
    /// Brake torque magnitude per wheel, N·m (>= 0).
    pub brake_torque: [f64; 4],
}

/// The spin-up of a wheel with no load on it: ω̇ = τ_drive / I_w, rad/s², the paper's drive relation
/// τ_drive = I_w·ω̇ (the "Actuator Models" section).
///
/// It holds exactly for a wheel off the ground; on the ground the vehicle model adds the tire's
/// reaction, I_w·ω̇ = τ_drive − τ_brake − r·F_x. Returns 0 for a non-positive or NaN inertia.
pub fn free_wheel_acceleration(drive_torque: f64, wheel_inertia: f64) -> f64 {
    if wheel_inertia > 0.0 {
        drive_torque / wheel_inertia
    } else {
        0.0
    }
}

/// Throttle to wheel torque, with a torque limit, a top-speed limit, a first-order delay and an idle
/// holding brake.
///
/// Each step:
/// 1. the throttle is clamped to [-1, 1] (NaN counts as 0);
/// 2. the target torque is `throttle · max_torque`; with [`SpeedLimit::CutOff`] it is 0 when the
///    forward speed has reached `top_speed` in the direction the throttle pushes (the original's
///    hard cut-off), with [`SpeedLimit::BackEmf`] the driven wheels also get the back-EMF damping
///    `max_torque · wheel_radius / top_speed`, so the wheel torque is `τ − c·ω`;
/// 3. the torque follows the target with the first-order lag τ̇ = (τ_target − τ)/T, integrated
///    exactly over the step: τ ← τ_target + (τ − τ_target)·e^(−dt/T);
/// 4. the torque saturates at ±`max_torque` and goes to the driven wheels of the layout (with
///    [`SpeedLimit::BackEmf`] the wheel's `τ − c·ω` is not capped: an ideal DC motor without a
///    current limit, so reversing the throttle at speed brakes with up to twice `max_torque`);
/// 5. while the throttle is exactly 0, every wheel also gets `idle_brake_torque` of brake.
///
/// With the `serde` feature a saved actuator is checked as it is read back: its parameters as
/// [`DriveActuator::new`] checks them, its torque finite and within ±`max_torque`.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(try_from = "DriveActuatorState"))]
pub struct DriveActuator {
    params: DriveParams,
    torque: f64,
}

/// What a saved [`DriveActuator`] holds, before its checks.
#[cfg(feature = "serde")]
#[derive(serde::Deserialize)]
struct DriveActuatorState {
    params: DriveParams,
    torque: f64,
}

#[cfg(feature = "serde")]
impl TryFrom<DriveActuatorState> for DriveActuator {
    type Error = ParamError;

    fn try_from(state: DriveActuatorState) -> Result<Self, ParamError> {
        let mut actuator = Self::new(state.params)?;
        actuator.torque = crate::error::within("torque", state.torque, actuator.params.max_torque)?;
        Ok(actuator)
    }
}

impl DriveActuator {
    /// A drive actuator at rest (zero torque), after checking `params`.
    pub fn new(params: DriveParams) -> Result<Self, ParamError> {
        params.validate()?;
        Ok(DriveActuator {
            params,
            torque: 0.0,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &DriveParams {
        &self.params
    }

    /// The current (delayed, saturated) torque on each driven wheel, N·m.
    pub fn torque(&self) -> f64 {
        self.torque
    }

    /// The torque the motor aims at for `command`, before the delay, N·m (steps 1–2 above).
    pub fn target_torque(&self, command: DriveCommand) -> f64 {
        let throttle = clamp_normalized(command.throttle);
        let speed = if command.forward_speed.is_nan() {
            0.0
        } else {
            command.forward_speed
        };
        let pushing_past_top_speed = (throttle > 0.0 && speed >= self.params.top_speed)
            || (throttle < 0.0 && speed <= -self.params.top_speed);
        if pushing_past_top_speed && self.params.speed_limit == SpeedLimit::CutOff {
            0.0
        } else {
            throttle * self.params.max_torque
        }
    }

    /// Like [`Actuator::step`], but rejects a NaN or out-of-range throttle, a NaN speed and a
    /// negative or NaN `dt` instead of clamping them.
    pub fn try_step(
        &mut self,
        command: DriveCommand,
        dt: f64,
    ) -> Result<DriveOutput, CommandError> {
        check_normalized("throttle", command.throttle)?;
        if !command.forward_speed.is_finite() {
            return Err(CommandError::NotFinite {
                name: "forward_speed",
                value: command.forward_speed,
            });
        }
        check_dt(dt)?;
        Ok(self.step(command, dt))
    }

    fn output(&self, idle: bool) -> DriveOutput {
        let mut output = DriveOutput::default();
        let damping = match self.params.speed_limit {
            SpeedLimit::BackEmf => {
                self.params.max_torque * self.params.wheel_radius / self.params.top_speed
            }
            SpeedLimit::CutOff => 0.0,
        };
        for wheel in WheelId::ALL {
            if self.params.layout.drives(wheel) {
                output.drive_torque[wheel.index()] = self.torque;
                output.drive_damping[wheel.index()] = damping;
            }
            if idle {
                output.brake_torque[wheel.index()] = self.params.idle_brake_torque;
            }
        }
        output
    }
}

impl Actuator for DriveActuator {
    type Command = DriveCommand;
    type Output = DriveOutput;

    fn step(&mut self, command: DriveCommand, dt: f64) -> DriveOutput {
        let dt = sanitize_dt(dt);
        let target = self.target_torque(command);
        // A zero (or rejected) step leaves the torque where it is, even without a delay.
        if self.params.time_constant > 0.0 {
            let decay = (-dt / self.params.time_constant).exp();
            self.torque = target + (self.torque - target) * decay;
        } else if dt > 0.0 {
            self.torque = target;
        }
        let limit = self.params.max_torque;
        self.torque = self.torque.clamp(-limit, limit);
        self.output(clamp_normalized(command.throttle) == 0.0)
    }

    fn reset(&mut self) {
        self.torque = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lagged(time_constant: f64) -> DriveActuator {
        DriveActuator::new(DriveParams {
            time_constant,
            ..DriveParams::f1tenth()
        })
        .unwrap()
    }

    #[test]
    fn full_throttle_gives_the_torque_limit_on_all_wheels() {
        let mut drive = DriveActuator::new(DriveParams::f1tenth()).unwrap();
        let out = drive.step(
            DriveCommand {
                throttle: 1.0,
                forward_speed: 0.0,
            },
            0.01,
        );
        assert_eq!(out.drive_torque, [85.6; 4]);
        assert_eq!(out.brake_torque, [0.0; 4]);
    }

    #[test]
    fn rear_wheel_drive_leaves_the_front_wheels_free() {
        let mut drive = DriveActuator::new(DriveParams::nigel()).unwrap();
        let out = drive.step(
            DriveCommand {
                throttle: -0.5,
                forward_speed: 0.0,
            },
            0.01,
        );
        assert_eq!(out.drive_torque, [0.0, 0.0, -1.176, -1.176]);
    }

    #[test]
    fn zero_throttle_holds_every_wheel_with_the_idle_brake() {
        let mut drive = DriveActuator::new(DriveParams::nigel()).unwrap();
        let out = drive.step(DriveCommand::default(), 0.01);
        assert_eq!(out.drive_torque, [0.0; 4]);
        assert_eq!(out.brake_torque, [2.352; 4]);
    }

    #[test]
    fn top_speed_cuts_the_torque_in_the_direction_of_motion_only() {
        let drive = DriveActuator::new(DriveParams {
            speed_limit: SpeedLimit::CutOff,
            ..DriveParams::f1tenth()
        })
        .unwrap();
        let at = |throttle, forward_speed| {
            drive.target_torque(DriveCommand {
                throttle,
                forward_speed,
            })
        };
        assert_eq!(at(1.0, 22.88), 0.0);
        assert_eq!(at(1.0, 22.0), 85.6);
        assert_eq!(at(-1.0, 22.88), -85.6);
        assert_eq!(at(-1.0, -22.88), 0.0);
    }

    #[test]
    fn back_emf_torque_reaches_zero_at_the_duty_cycles_share_of_top_speed() {
        let mut drive = DriveActuator::new(DriveParams::f1tenth()).unwrap();
        let out = drive.step(
            DriveCommand {
                throttle: 0.5,
                forward_speed: 30.0,
            },
            0.01,
        );
        // No cut-off: the motor's own back-EMF limits the speed.
        assert_eq!(out.drive_torque, [42.8; 4]);
        let c = out.drive_damping[0];
        assert!((c - 85.6 * 0.059 / 22.88).abs() < 1e-12);
        // τ − c·ω = 0 at a tread speed of half the top speed.
        let omega = 0.5 * 22.88 / 0.059;
        assert!((out.drive_torque[0] - c * omega).abs() < 1e-9);
        let nigel = DriveActuator::new(DriveParams::nigel()).unwrap().step(
            DriveCommand {
                throttle: 1.0,
                forward_speed: 0.0,
            },
            0.01,
        );
        assert_eq!(
            nigel.drive_damping[..2],
            [0.0, 0.0],
            "front wheels are not driven"
        );
    }

    #[test]
    fn first_order_delay_reaches_63_percent_after_one_time_constant() {
        let time_constant = 0.05;
        let dt = 0.001;
        let mut drive = lagged(time_constant);
        let command = DriveCommand {
            throttle: 1.0,
            forward_speed: 0.0,
        };
        let out = drive.hold(command, dt, 50);
        let expected = 85.6 * (1.0 - (-1.0f64).exp());
        assert!((out.drive_torque[0] - expected).abs() < 1e-9);
        // Five time constants: within 1% of the step.
        let out = drive.hold(command, dt, 200);
        assert!(out.drive_torque[0] > 0.99 * 85.6);
    }

    #[test]
    fn a_zero_or_rejected_step_leaves_the_torque_even_without_a_delay() {
        let mut drive = DriveActuator::new(DriveParams::f1tenth()).unwrap();
        let half = DriveCommand {
            throttle: 0.5,
            forward_speed: 0.0,
        };
        drive.step(half, 0.01);
        assert_eq!(drive.torque(), 0.5 * 85.6);
        let full = DriveCommand {
            throttle: 1.0,
            ..half
        };
        for dt in [0.0, -0.01, f64::NAN, f64::INFINITY] {
            drive.step(full, dt);
            assert_eq!(drive.torque(), 0.5 * 85.6, "dt {dt}");
        }
        assert_eq!(drive.hold(full, 0.01, 0).drive_torque[0], 0.5 * 85.6);
        drive.step(full, 0.01);
        assert_eq!(drive.torque(), 85.6);
    }

    #[test]
    fn the_exact_lag_does_not_depend_on_the_step_size() {
        let command = DriveCommand {
            throttle: 0.7,
            forward_speed: 0.0,
        };
        let coarse = lagged(0.03).hold(command, 0.02, 5).drive_torque[0];
        let fine = lagged(0.03).hold(command, 0.001, 100).drive_torque[0];
        assert!((coarse - fine).abs() < 1e-9);
    }

    #[test]
    fn nan_commands_are_clamped_by_step_and_rejected_by_try_step() {
        let mut drive = lagged(0.05);
        let nan = DriveCommand {
            throttle: f64::NAN,
            forward_speed: f64::NAN,
        };
        let out = drive.step(nan, f64::NAN);
        assert_eq!(out.drive_torque, [0.0; 4]);
        assert_eq!(out.brake_torque, [85.6; 4]);
        assert!(matches!(
            drive.try_step(nan, 0.01),
            Err(CommandError::NotFinite {
                name: "throttle",
                ..
            })
        ));
        let too_much = DriveCommand {
            throttle: 1.5,
            forward_speed: 0.0,
        };
        assert!(matches!(
            drive.try_step(too_much, 0.01),
            Err(CommandError::OutOfRange { .. })
        ));
        let torque = drive.step(too_much, 0.1).drive_torque[0];
        assert!((torque - 85.6 * (1.0 - (-2.0f64).exp())).abs() < 1e-12);
    }

    #[test]
    fn bad_parameters_are_typed_errors() {
        let bad = DriveParams {
            max_torque: -1.0,
            ..DriveParams::nigel()
        };
        assert!(matches!(
            DriveActuator::new(bad),
            Err(ParamError::NotPositive {
                name: "max_torque",
                ..
            })
        ));
        let bad = DriveParams {
            time_constant: f64::NAN,
            ..DriveParams::nigel()
        };
        assert!(matches!(
            DriveActuator::new(bad),
            Err(ParamError::NotFinite { .. })
        ));
    }

    #[test]
    fn free_wheel_spin_up_is_torque_over_inertia() {
        assert_eq!(free_wheel_acceleration(2.0, 0.5), 4.0);
        assert_eq!(free_wheel_acceleration(2.0, 0.0), 0.0);
    }
}
