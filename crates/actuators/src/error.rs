//! Typed errors: bad parameters (caught by the validating constructors) and bad commands (caught by
//! the strict `try_step` forms; the plain `step` forms clamp instead).

/// A parameter set that cannot describe a physical actuator.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ParamError {
    /// A parameter is NaN or infinite where a finite value is required.
    #[error("actuator parameter `{name}` must be finite, got {value}")]
    NotFinite {
        /// The parameter's field name.
        name: &'static str,
        /// The rejected value.
        value: f64,
    },
    /// A parameter that must be strictly positive is zero or negative.
    #[error("actuator parameter `{name}` must be > 0, got {value}")]
    NotPositive {
        /// The parameter's field name.
        name: &'static str,
        /// The rejected value.
        value: f64,
    },
    /// A parameter that must be non-negative is negative.
    #[error("actuator parameter `{name}` must be >= 0, got {value}")]
    Negative {
        /// The parameter's field name.
        name: &'static str,
        /// The rejected value.
        value: f64,
    },
    /// The steering limit reaches the Ackermann singularity, where the inner wheel would turn 90°
    /// (`tan δ_max >= 2l / w`).
    #[error(
        "steering limit {max_angle} rad reaches the Ackermann singularity of this geometry \
         (must satisfy tan(max_angle) < 2 * wheelbase / track_width = {limit})"
    )]
    AckermannSingular {
        /// The rejected steering limit, rad.
        max_angle: f64,
        /// `2l / w` for the given wheelbase and track width.
        limit: f64,
    },
    /// A saved actuator state (read back with the `serde` feature) is not finite or lies beyond
    /// its parameters' limit.
    #[error("actuator state `{name}` must be finite and within ±{limit}, got {value}")]
    StateOutOfRange {
        /// The state's field name.
        name: &'static str,
        /// The rejected value.
        value: f64,
        /// The limit its parameters set.
        limit: f64,
    },
}

/// Checks a saved state value against its limit.
#[cfg(feature = "serde")]
pub(crate) fn within(name: &'static str, value: f64, limit: f64) -> Result<f64, ParamError> {
    if value.is_finite() && value.abs() <= limit {
        Ok(value)
    } else {
        Err(ParamError::StateOutOfRange { name, value, limit })
    }
}

/// A command rejected by a strict (`try_*`) step.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CommandError {
    /// The command is NaN or infinite.
    #[error("command `{name}` must be finite, got {value}")]
    NotFinite {
        /// Which command (`"throttle"`, `"steer"`, `"forward_speed"`, `"dt"`).
        name: &'static str,
        /// The rejected value.
        value: f64,
    },
    /// A normalised command lies outside [-1, 1].
    #[error("command `{name}` must lie in [-1, 1], got {value}")]
    OutOfRange {
        /// Which command.
        name: &'static str,
        /// The rejected value.
        value: f64,
    },
    /// The time step is negative.
    #[error("time step must be >= 0 s, got {value}")]
    NegativeTimeStep {
        /// The rejected time step, s.
        value: f64,
    },
}

pub(crate) fn finite(name: &'static str, value: f64) -> Result<f64, ParamError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(ParamError::NotFinite { name, value })
    }
}

pub(crate) fn positive(name: &'static str, value: f64) -> Result<f64, ParamError> {
    if finite(name, value)? > 0.0 {
        Ok(value)
    } else {
        Err(ParamError::NotPositive { name, value })
    }
}

pub(crate) fn non_negative(name: &'static str, value: f64) -> Result<f64, ParamError> {
    if finite(name, value)? >= 0.0 {
        Ok(value)
    } else {
        Err(ParamError::Negative { name, value })
    }
}

/// A rate or acceleration limit: strictly positive, `f64::INFINITY` meaning "unlimited".
pub(crate) fn positive_or_infinite(name: &'static str, value: f64) -> Result<f64, ParamError> {
    if value.is_nan() || value == f64::NEG_INFINITY {
        Err(ParamError::NotFinite { name, value })
    } else if value > 0.0 {
        Ok(value)
    } else {
        Err(ParamError::NotPositive { name, value })
    }
}

/// Checks a normalised command strictly: finite and within [-1, 1].
pub(crate) fn check_normalized(name: &'static str, value: f64) -> Result<f64, CommandError> {
    if !value.is_finite() {
        Err(CommandError::NotFinite { name, value })
    } else if !(-1.0..=1.0).contains(&value) {
        Err(CommandError::OutOfRange { name, value })
    } else {
        Ok(value)
    }
}

/// Checks a time step strictly: finite and >= 0.
pub(crate) fn check_dt(value: f64) -> Result<f64, CommandError> {
    if !value.is_finite() {
        Err(CommandError::NotFinite { name: "dt", value })
    } else if value < 0.0 {
        Err(CommandError::NegativeTimeStep { value })
    } else {
        Ok(value)
    }
}
