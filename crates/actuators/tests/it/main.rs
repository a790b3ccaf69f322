//! Integration tests of av-actuators (one binary, see the workspace guide).

// 0.5236 rad is the steering limit as the sources publish it, not an approximation of π/6.
#![allow(clippy::approx_constant)]

mod ackermann;
mod powertrain;
