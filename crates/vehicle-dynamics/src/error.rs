//! Typed errors of the crate.

use thiserror::Error;

/// Why a [`FrictionCurve`](crate::FrictionCurve) could not be built.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum FrictionCurveError {
    /// A value is NaN or infinite.
    #[error("friction curve `{field}` must be finite, got {value}")]
    NotFinite {
        /// The offending field.
        field: &'static str,
        /// Its value.
        value: f64,
    },
    /// The extremum slip is zero or negative.
    #[error("friction curve `extremum_slip` must be > 0, got {extremum_slip}")]
    NonPositiveExtremumSlip {
        /// The offending extremum slip.
        extremum_slip: f64,
    },
    /// The asymptote does not lie beyond the extremum.
    #[error(
        "friction curve `asymptote_slip` ({asymptote_slip}) must be greater than `extremum_slip` ({extremum_slip})"
    )]
    AsymptoteBeforeExtremum {
        /// The extremum slip.
        extremum_slip: f64,
        /// The asymptote slip.
        asymptote_slip: f64,
    },
    /// A force value or the stiffness is negative.
    #[error("friction curve `{field}` must be >= 0, got {value}")]
    Negative {
        /// The offending field.
        field: &'static str,
        /// Its value.
        value: f64,
    },
}

/// Why a parameter set was rejected.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum ParamsError {
    /// A parameter is out of its valid range (or not finite).
    #[error("parameter `{field}` = {value} is invalid: {requirement}")]
    Invalid {
        /// Path of the parameter, such as `wheels[2].radius`.
        field: String,
        /// Its value.
        value: f64,
        /// What it must satisfy.
        requirement: &'static str,
    },
    /// A friction curve inside the parameters is invalid.
    #[error("friction curve `{field}`: {source}")]
    FrictionCurve {
        /// Path of the curve, such as `wheels[0].tire.lateral`.
        field: String,
        /// What is wrong with it.
        source: FrictionCurveError,
    },
}

/// Why a step (or a strict reset) was refused. The state is left unchanged.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum StepError {
    /// The time step is not a positive finite number.
    #[error("time step must be positive and finite, got {dt} s")]
    InvalidTimeStep {
        /// The offending time step, s.
        dt: f64,
    },
    /// The step would take more than [`MAX_SUBSTEPS`](crate::MAX_SUBSTEPS) internal substeps
    /// (a `dt` far longer than the integrator's substep).
    #[error(
        "a {dt} s step would take {substeps} substeps of at most {max_substep} s (at most 1e6)"
    )]
    TooManySubsteps {
        /// The time step, s.
        dt: f64,
        /// The substeps it would take.
        substeps: f64,
        /// The model's longest substep, s.
        max_substep: f64,
    },
    /// A reset pose is NaN or infinite ([`VehicleModel::try_reset`](crate::VehicleModel::try_reset)).
    #[error("reset pose must be finite, got x {x} m, y {y} m, yaw {yaw} rad")]
    NonFinitePose {
        /// x, m.
        x: f64,
        /// y, m.
        y: f64,
        /// Heading, rad.
        yaw: f64,
    },
    /// An input value is NaN or infinite.
    #[error("input `{field}` of wheel {wheel} must be finite, got {value}")]
    NonFiniteInput {
        /// Wheel index (0 = front-left, 1 = front-right, 2 = rear-left, 3 = rear-right).
        wheel: usize,
        /// Which input: `drive_torque`, `drive_damping`, `brake_torque` or `steer_angle`.
        field: &'static str,
        /// Its value.
        value: f64,
    },
}

pub(crate) fn check(
    field: impl FnOnce() -> String,
    value: f64,
    ok: bool,
    requirement: &'static str,
) -> Result<(), ParamsError> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(ParamsError::Invalid {
            field: field(),
            value,
            requirement,
        })
    }
}
