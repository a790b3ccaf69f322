//! The core trait and its trivial reference implementation.

/// A model that turns a command into an actuator output over one time step.
///
/// Implementations keep whatever internal state their dynamics need (a delayed torque, a steering
/// angle and rate); [`Actuator::step`] advances that state by `dt` seconds under a command held
/// constant over the step and returns the output at the end of the step. `step` never panics: every
/// implementation documents how it clamps NaN or out-of-range commands, and offers a strict
/// `try_step` that reports them as a [`CommandError`](crate::CommandError) instead.
pub trait Actuator {
    /// What the actuator is told to do (a normalised command, plus any feedback it needs).
    type Command;
    /// What the actuator produces.
    type Output;

    /// Advances the actuator by `dt` seconds (a `dt` that is not finite and positive leaves the state unchanged) and
    /// returns its output.
    fn step(&mut self, command: Self::Command, dt: f64) -> Self::Output;

    /// Returns the actuator to its initial rest state.
    fn reset(&mut self);

    /// Holds `command` for `steps` steps of `dt` seconds and returns the last output (or the
    /// output of a zero-length step when `steps == 0`).
    fn hold(&mut self, command: Self::Command, dt: f64, steps: usize) -> Self::Output
    where
        Self::Command: Clone,
    {
        let mut output = self.step(command.clone(), 0.0);
        for _ in 0..steps {
            output = self.step(command.clone(), dt);
        }
        output
    }
}

/// The trivial actuator: output = `gain · clamp(command, -1, 1)` at once, no dynamics.
///
/// A NaN command gives 0. Useful as a stand-in in tests of the crates above, and as the
/// documentation of [`Actuator`] by example.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct IdealActuator {
    /// Output at full command, in the output's unit.
    pub gain: f64,
}

impl Actuator for IdealActuator {
    type Command = f64;
    type Output = f64;

    fn step(&mut self, command: f64, _dt: f64) -> f64 {
        self.gain * clamp_normalized(command)
    }

    fn reset(&mut self) {}
}

/// The documented clamp applied by every non-strict `step` to a normalised command: NaN becomes 0
/// (the neutral, safe command: no throttle, straight wheels), everything else is clamped to [-1, 1]
/// (so ±∞ becomes ±1).
pub fn clamp_normalized(command: f64) -> f64 {
    if command.is_nan() {
        0.0
    } else {
        command.clamp(-1.0, 1.0)
    }
}

/// The time step a non-strict `step` actually uses: NaN, infinite and negative steps count as 0.
pub(crate) fn sanitize_dt(dt: f64) -> f64 {
    if dt.is_finite() && dt > 0.0 { dt } else { 0.0 }
}
