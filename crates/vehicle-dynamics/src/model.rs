//! The trait that the full model and the reduced models share.

use crate::{Pose2, StepError, VehicleInput, VehicleState};

/// A vehicle model advanced by a fixed time step.
///
/// The full sprung-mass model ([`Vehicle`](crate::Vehicle)) and the reduced ones
/// ([`KinematicBicycle`](crate::KinematicBicycle), [`SingleTrack`](crate::SingleTrack)) all take
/// the same per-wheel input and report the same state, so a caller can swap one for another.
pub trait VehicleModel {
    /// Advances the model by `dt` seconds under `input`.
    ///
    /// # Errors
    /// [`StepError`] if `dt` is not positive and finite, would take more than [`MAX_SUBSTEPS`]
    /// internal substeps, or an input is not finite; the state is then unchanged.
    fn step(&mut self, input: &VehicleInput, dt: f64) -> Result<(), StepError>;

    /// The current state.
    fn state(&self) -> VehicleState;

    /// Puts the vehicle at rest at `pose` on the ground, settled on its suspension. A pose that is
    /// not finite gives a state that is not either; [`VehicleModel::try_reset`] refuses one.
    fn reset(&mut self, pose: Pose2);

    /// Like [`VehicleModel::reset`], but refuses a pose that is not finite.
    ///
    /// # Errors
    /// [`StepError::NonFinitePose`]; the state is then unchanged.
    fn try_reset(&mut self, pose: Pose2) -> Result<(), StepError> {
        if !(pose.x.is_finite() && pose.y.is_finite() && pose.yaw.is_finite()) {
            return Err(StepError::NonFinitePose {
                x: pose.x,
                y: pose.y,
                yaw: pose.yaw,
            });
        }
        self.reset(pose);
        Ok(())
    }
}

/// The most internal substeps one [`VehicleModel::step`] takes; a longer step is refused with
/// [`StepError::TooManySubsteps`] rather than left to run for minutes.
pub const MAX_SUBSTEPS: f64 = 1e6;

/// The substeps of a `dt` s step (already checked positive and finite) at most `max_substep` s
/// long: `ceil(dt / max_substep)`, at least 1.
pub(crate) fn substeps(dt: f64, max_substep: f64) -> Result<f64, StepError> {
    let substeps = (dt / max_substep).ceil().max(1.0);
    if substeps > MAX_SUBSTEPS {
        return Err(StepError::TooManySubsteps {
            dt,
            substeps,
            max_substep,
        });
    }
    Ok(substeps)
}

/// Checks a step's arguments, the common first line of every [`VehicleModel::step`].
pub(crate) fn validate_step(input: &VehicleInput, dt: f64) -> Result<(), StepError> {
    if !(dt.is_finite() && dt > 0.0) {
        return Err(StepError::InvalidTimeStep { dt });
    }
    // Fast path: a sum of finite numbers is finite unless it overflows, so a finite sum means
    // every input is finite; only a non-finite sum needs the per-field search.
    let sum: f64 = input
        .wheels
        .iter()
        .map(|w| w.drive_torque + w.drive_damping + w.brake_torque + w.steer_angle)
        .sum();
    if sum.is_finite() {
        return Ok(());
    }
    for (wheel, w) in input.wheels.iter().enumerate() {
        for (field, value) in [
            ("drive_torque", w.drive_torque),
            ("drive_damping", w.drive_damping),
            ("brake_torque", w.brake_torque),
            ("steer_angle", w.steer_angle),
        ] {
            if !value.is_finite() {
                return Err(StepError::NonFiniteInput {
                    wheel,
                    field,
                    value,
                });
            }
        }
    }
    Ok(())
}
