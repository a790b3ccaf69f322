//! Drive and steering together: normalised commands to the vehicle model's per-wheel input.

use av_vehicle_dynamics::{VehicleInput, WheelId, WheelInput};

use crate::actuator::Actuator;
use crate::drive::{DriveActuator, DriveCommand, DriveParams};
use crate::error::{CommandError, ParamError, check_normalized};
use crate::steering::{SteeringActuator, SteeringParams};

/// One step's command to a [`Powertrain`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct PowertrainCommand {
    /// Normalised throttle in [-1, 1].
    pub throttle: f64,
    /// Normalised steer in [-1, 1] (positive = left).
    pub steer: f64,
    /// The vehicle's forward speed, m/s, for the top-speed limit.
    pub forward_speed: f64,
}

/// The drive and steering actuators of one car, producing the [`VehicleInput`] the vehicle model of
/// `av-vehicle-dynamics` consumes: drive and brake torque from the [`DriveActuator`], and steer angles
/// on the two front wheels from the [`SteeringActuator`]'s Ackermann geometry (the rear wheels do not
/// steer).
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Powertrain {
    /// The drive actuator.
    pub drive: DriveActuator,
    /// The steering actuator.
    pub steering: SteeringActuator,
}

impl Powertrain {
    /// A powertrain from checked drive and steering parameters.
    pub fn new(drive: DriveParams, steering: SteeringParams) -> Result<Self, ParamError> {
        Ok(Powertrain {
            drive: DriveActuator::new(drive)?,
            steering: SteeringActuator::new(steering)?,
        })
    }

    /// The F1TENTH digital twin's presets ([`DriveParams::f1tenth`], [`SteeringParams::f1tenth`]).
    pub fn f1tenth() -> Self {
        Self::new(DriveParams::f1tenth(), SteeringParams::f1tenth())
            .expect("the F1TENTH presets are valid")
    }

    /// The Nigel digital twin's presets ([`DriveParams::nigel`], [`SteeringParams::nigel`]).
    pub fn nigel() -> Self {
        Self::new(DriveParams::nigel(), SteeringParams::nigel())
            .expect("the Nigel presets are valid")
    }

    /// Like [`Actuator::step`], but rejects NaN or out-of-range commands instead of clamping them.
    pub fn try_step(
        &mut self,
        command: PowertrainCommand,
        dt: f64,
    ) -> Result<VehicleInput, CommandError> {
        check_normalized("steer", command.steer)?;
        let drive = self.drive.try_step(
            DriveCommand {
                throttle: command.throttle,
                forward_speed: command.forward_speed,
            },
            dt,
        )?;
        let steering = self.steering.step(command.steer, dt);
        Ok(Self::assemble(&drive, &steering))
    }

    fn assemble(
        drive: &crate::drive::DriveOutput,
        steering: &crate::steering::SteeringOutput,
    ) -> VehicleInput {
        let mut input = VehicleInput::default();
        for wheel in WheelId::ALL {
            let i = wheel.index();
            let steer_angle = match wheel {
                WheelId::FrontLeft => steering.wheels.left,
                WheelId::FrontRight => steering.wheels.right,
                WheelId::RearLeft | WheelId::RearRight => 0.0,
            };
            input.wheels[i] = WheelInput {
                drive_torque: drive.drive_torque[i],
                drive_damping: drive.drive_damping[i],
                brake_torque: drive.brake_torque[i],
                steer_angle,
            };
        }
        input
    }
}

impl Actuator for Powertrain {
    type Command = PowertrainCommand;
    type Output = VehicleInput;

    fn step(&mut self, command: PowertrainCommand, dt: f64) -> VehicleInput {
        let drive = self.drive.step(
            DriveCommand {
                throttle: command.throttle,
                forward_speed: command.forward_speed,
            },
            dt,
        );
        let steering = self.steering.step(command.steer, dt);
        Self::assemble(&drive, &steering)
    }

    fn reset(&mut self) {
        self.drive.reset();
        self.steering.reset();
    }
}
