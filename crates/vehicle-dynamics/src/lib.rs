//! Vehicle dynamics of the AutoDRIVE digital twins: a sprung rigid body on four spring-damper
//! corners, wheels as rigid bodies, and tire forces from the paper's two-piece cubic-spline
//! friction curve, with the F1TENTH and Nigel presets.
//!
//! ```
//! use av_vehicle_dynamics::{Vehicle, VehicleInput, VehicleModel, VehicleParams, WheelInput};
//!
//! let mut car = Vehicle::new(VehicleParams::f1tenth())?;
//! // 0.2 N·m on each wheel and a slight left steer on the front pair, for two seconds at 100 Hz.
//! let mut input = VehicleInput::default();
//! for (i, wheel) in input.wheels.iter_mut().enumerate() {
//!     *wheel = WheelInput { drive_torque: 0.2, steer_angle: if i < 2 { 0.1 } else { 0.0 }, ..WheelInput::default() };
//! }
//! for _ in 0..200 {
//!     car.step(&input, 0.01)?;
//! }
//! let state = car.state();
//! assert!(state.forward_speed() > 1.0);
//! assert!(state.yaw() > 0.1); // positive steer turns left (counter-clockwise)
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! # Design
//!
//! The crate is built around three small pieces that are useful alone:
//!
//! * [`FrictionCurve`]: the spline `F(S)` with its coefficients `a_k, b_k, c_k, d_k` exposed, a
//!   validating constructor and an evaluation that cannot fail;
//! * [`TireModel`]: slips and load in, force out; [`SplineTire`] is the paper's tire, [`LinearTire`]
//!   the reference implementation;
//! * [`VehicleModel`]: `step(input, dt)`, `state()`, `reset(pose)`, implemented by the full
//!   [`Vehicle`] and by two reduced models for comparison and speed, the [`KinematicBicycle`] and
//!   the f1tenth_gym [`SingleTrack`] (CommonRoad ST).
//!
//! Inputs are per wheel ([`VehicleInput`]: drive torque, brake torque, steer angle), which is what an
//! actuator model (the `av-actuators` crate) produces. The ground is a [`Ground`] (height, normal,
//! grip at a point); [`FlatGround`] by default.
//!
//! # The paper's equations, and where they live
//!
//! | equation | function |
//! |---|---|
//! | friction curve `F(S) = a_k + b_k(S−S_k) + c_k(S−S_k)² + d_k(S−S_k)³` | [`FrictionCurve::eval`], [`CubicPiece`] |
//! | `S_x = (r·ω − v_x)/v_x`, `S_y = tan α = v_y/|v_x|` | [`Slip::from_velocities`] |
//! | `M = Σ ^iM`, `X_COM = Σ ^iM·^iX / Σ ^iM` | [`VehicleParams::sprung_mass`], [`VehicleParams::center_of_mass`] |
//! | sprung/unsprung spring-damper `^iK(^iz − ^iz_u) + ^iB(^iż − ^iż_u)` | `Vehicle` substep (corner terms) |
//! | `I_w = ½·m_w·r_w²`, `I_w·ω̇ = τ_drive − τ_brake − r·F_x` | [`WheelParams::spin_inertia`], `Vehicle` substep |
//!
//! # Conventions
//!
//! SI units throughout (m, s, kg, N, rad). Frames are right-handed with x forward, y left, z up;
//! the vehicle frame has its origin at the rear-axle centre at wheel-centre height. Angles are
//! counter-clockwise positive about +z: a positive steer angle turns left, a positive yaw rate is
//! a left turn. Wheel arrays are ordered front-left, front-right, rear-left, rear-right
//! ([`WheelId`]). A positive drive torque drives forward; brake torques are magnitudes.
//! Longitudinal slip is positive when driving; the tire force always opposes the sliding of its
//! contact patch (the curve is odd).
//!
//! # Features
//!
//! * `serde`: `Serialize`/`Deserialize` for parameters, inputs and states, so parameter sets load
//!   from TOML or JSON.
#![forbid(unsafe_code)]
#![deny(missing_docs)]

mod error;
mod friction;
mod ground;
mod input;
mod model;
mod params;
mod reduced;
mod state;
mod tire;
mod vehicle;

pub use error::{FrictionCurveError, ParamsError, StepError};
pub use friction::{CubicPiece, FrictionCurve, FrictionCurveSpec};
pub use ground::{FlatGround, Ground, InclinedPlane};
pub use input::{VehicleInput, WheelId, WheelInput};
pub use model::{MAX_SUBSTEPS, VehicleModel};
pub use params::{
    IntegratorParams, STANDARD_GRAVITY, SprungMass, SuspensionParams, VehicleParams, WheelParams,
};
pub use reduced::{KinematicBicycle, KinematicBicycleParams, SingleTrack, SingleTrackParams};
pub use state::{Pose2, VehicleState};
pub use tire::{LinearTire, Slip, SplineTire, TireForce, TireModel};
pub use vehicle::{Vehicle, WheelState};

/// The README's examples, compiled and run as doc tests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
