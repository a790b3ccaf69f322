//! Reduced models behind the same trait: the kinematic bicycle and the single-track model of
//! f1tenth_gym (CommonRoad ST).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::error::{ParamsError, check};
use crate::model::{substeps, validate_step};
use crate::{Pose2, StepError, VehicleInput, VehicleModel, VehicleState};

/// What the per-wheel torques do to a rigid car of mass `mass` on wheels of radius `radius`
/// rolling without slip: acceleration at zero speed (m/s²), the motors' speed damping (1/s, so that
/// the drive acceleration at speed `v` is `drive − damping·v`) and the braking deceleration
/// magnitude (m/s²).
struct TorqueAcceleration {
    drive: f64,
    damping: f64,
    brake: f64,
}

fn torque_acceleration(input: &VehicleInput, mass: f64, radius: f64) -> TorqueAcceleration {
    let drive: f64 = input.wheels.iter().map(|w| w.drive_torque).sum();
    let damping: f64 = input.wheels.iter().map(|w| w.drive_damping.max(0.0)).sum();
    let brake: f64 = input.wheels.iter().map(|w| w.brake_torque.max(0.0)).sum();
    TorqueAcceleration {
        drive: drive / (radius * mass),
        damping: damping / (radius * radius * mass),
        brake: brake / (radius * mass),
    }
}

/// Applies a braking deceleration `brake` (>= 0) over `dt` to `speed` without reversing it.
fn apply_brake(speed: f64, brake: f64, dt: f64) -> f64 {
    let dv = brake * dt;
    if speed.abs() <= dv {
        0.0
    } else {
        speed - dv.copysign(speed)
    }
}

/// The planar motion a reduced model reports, turned into the common [`VehicleState`].
struct PlanarMotion {
    pose: Pose2,
    velocity: Vector3<f64>,
    yaw_rate: f64,
    acceleration: Vector3<f64>,
    yaw_acceleration: f64,
    speed: f64,
    wheel_radius: f64,
    wheel_angle: f64,
    time: f64,
}

impl From<PlanarMotion> for VehicleState {
    fn from(m: PlanarMotion) -> Self {
        VehicleState {
            pose: Isometry3::from_parts(
                Translation3::new(m.pose.x, m.pose.y, m.wheel_radius),
                UnitQuaternion::from_euler_angles(0.0, 0.0, m.pose.yaw),
            ),
            linear_velocity: m.velocity,
            angular_velocity: Vector3::new(0.0, 0.0, m.yaw_rate),
            linear_acceleration: m.acceleration,
            angular_acceleration: Vector3::new(0.0, 0.0, m.yaw_acceleration),
            wheel_angle: [m.wheel_angle; 4],
            wheel_speed: [m.speed / m.wheel_radius; 4],
            time: m.time,
        }
    }
}

/// Parameters of the [`KinematicBicycle`].
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct KinematicBicycleParams {
    /// Wheelbase `l`, m (> 0).
    pub wheelbase: f64,
    /// Mass, kg (> 0), to turn wheel torques into acceleration.
    pub mass: f64,
    /// Wheel radius, m (> 0).
    pub wheel_radius: f64,
}

impl KinematicBicycleParams {
    /// The F1TENTH twin's wheelbase, mass and wheel radius (`PARAMETERS.md`).
    pub fn f1tenth() -> Self {
        Self {
            wheelbase: 0.3240,
            mass: 3.906,
            wheel_radius: 0.0590,
        }
    }

    /// The Nigel twin's wheelbase, mass and wheel radius (`PARAMETERS.md`).
    pub fn nigel() -> Self {
        Self {
            wheelbase: 0.1415,
            mass: 2.68,
            wheel_radius: 0.0325,
        }
    }
}

/// The kinematic bicycle about the rear axle: `ẋ = v·cos ψ`, `ẏ = v·sin ψ`, `ψ̇ = v·tan δ / l`,
/// `v̇ = Στ / (r·m)`, with `δ` the mean front steer angle and no tire slip.
///
/// Integrated exactly for constant inputs over a step (arcs of constant curvature).
#[derive(Debug, Clone, PartialEq)]
pub struct KinematicBicycle {
    params: KinematicBicycleParams,
    pose: Pose2,
    speed: f64,
    yaw_rate: f64,
    acceleration: Vector3<f64>,
    yaw_acceleration: f64,
    wheel_angle: f64,
    time: f64,
}

impl KinematicBicycle {
    /// A bicycle at rest at the origin.
    ///
    /// # Errors
    /// [`ParamsError`] if a parameter is not positive and finite.
    pub fn new(params: KinematicBicycleParams) -> Result<Self, ParamsError> {
        check(
            || "wheelbase".into(),
            params.wheelbase,
            params.wheelbase > 0.0,
            "must be > 0 m",
        )?;
        check(
            || "mass".into(),
            params.mass,
            params.mass > 0.0,
            "must be > 0 kg",
        )?;
        check(
            || "wheel_radius".into(),
            params.wheel_radius,
            params.wheel_radius > 0.0,
            "must be > 0 m",
        )?;
        Ok(Self {
            params,
            pose: Pose2::default(),
            speed: 0.0,
            yaw_rate: 0.0,
            acceleration: Vector3::zeros(),
            yaw_acceleration: 0.0,
            wheel_angle: 0.0,
            time: 0.0,
        })
    }

    /// Sets the forward speed, m/s.
    pub fn set_forward_speed(&mut self, speed: f64) {
        if speed.is_finite() {
            self.speed = speed;
        }
    }

    fn velocity(&self) -> Vector3<f64> {
        Vector3::new(self.pose.yaw.cos(), self.pose.yaw.sin(), 0.0) * self.speed
    }
}

impl VehicleModel for KinematicBicycle {
    fn step(&mut self, input: &VehicleInput, dt: f64) -> Result<(), StepError> {
        validate_step(input, dt)?;
        let p = self.params;
        let before = self.velocity();
        let yaw_rate_before = self.yaw_rate;
        let torque = torque_acceleration(input, p.mass, p.wheel_radius);
        let v0 = self.speed;
        // The motors' damping implicitly, then the brake, which cannot reverse the car.
        let v1 = apply_brake(
            (v0 + torque.drive * dt) / (1.0 + torque.damping * dt),
            torque.brake,
            dt,
        );
        let curvature = input.front_steer().tan() / p.wheelbase;
        // Distance along the arc with the speed changing linearly over the step.
        let distance = 0.5 * (v0 + v1) * dt;
        let turn = curvature * distance;
        let (x, y, yaw) = (self.pose.x, self.pose.y, self.pose.yaw);
        let (dx, dy) = if turn.abs() < 1e-9 {
            (distance * yaw.cos(), distance * yaw.sin())
        } else {
            (
                ((yaw + turn).sin() - yaw.sin()) / curvature,
                (yaw.cos() - (yaw + turn).cos()) / curvature,
            )
        };
        self.pose = Pose2::new(x + dx, y + dy, wrap_angle(yaw + turn));
        self.speed = v1;
        self.yaw_rate = curvature * v1;
        self.wheel_angle += distance / p.wheel_radius;
        self.acceleration = (self.velocity() - before) / dt;
        self.yaw_acceleration = (self.yaw_rate - yaw_rate_before) / dt;
        self.time += dt;
        Ok(())
    }

    fn state(&self) -> VehicleState {
        PlanarMotion {
            pose: self.pose,
            velocity: self.velocity(),
            yaw_rate: self.yaw_rate,
            acceleration: self.acceleration,
            yaw_acceleration: self.yaw_acceleration,
            speed: self.speed,
            wheel_radius: self.params.wheel_radius,
            wheel_angle: self.wheel_angle,
            time: self.time,
        }
        .into()
    }

    fn reset(&mut self, pose: Pose2) {
        self.pose = pose;
        self.speed = 0.0;
        self.yaw_rate = 0.0;
        self.acceleration = Vector3::zeros();
        self.yaw_acceleration = 0.0;
        self.wheel_angle = 0.0;
        self.time = 0.0;
    }
}

/// Parameters of the [`SingleTrack`] model, named as in f1tenth_gym.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct SingleTrackParams {
    /// Friction coefficient `mu`.
    pub mu: f64,
    /// Front cornering stiffness coefficient `C_Sf`, 1/rad.
    pub c_sf: f64,
    /// Rear cornering stiffness coefficient `C_Sr`, 1/rad.
    pub c_sr: f64,
    /// Distance from the centre of gravity to the front axle `lf`, m.
    pub lf: f64,
    /// Distance from the centre of gravity to the rear axle `lr`, m.
    pub lr: f64,
    /// Height of the centre of gravity `h`, m.
    pub h: f64,
    /// Mass `m`, kg.
    pub m: f64,
    /// Yaw moment of inertia `I`, kg·m².
    pub i: f64,
    /// Minimum steer angle `s_min`, rad.
    pub s_min: f64,
    /// Maximum steer angle `s_max`, rad.
    pub s_max: f64,
    /// Minimum steering velocity `sv_min`, rad/s.
    pub sv_min: f64,
    /// Maximum steering velocity `sv_max`, rad/s.
    pub sv_max: f64,
    /// Speed above which the acceleration limit falls as `a_max·v_switch/v`, m/s.
    pub v_switch: f64,
    /// Maximum acceleration magnitude `a_max`, m/s².
    pub a_max: f64,
    /// Minimum speed `v_min`, m/s.
    pub v_min: f64,
    /// Maximum speed `v_max`, m/s.
    pub v_max: f64,
    /// Wheel radius, m, to turn wheel torques into acceleration (not an f1tenth_gym parameter;
    /// the F1TENTH twin's 0.059 m by default).
    pub wheel_radius: f64,
    /// Gravitational acceleration, m/s² (f1tenth_gym uses 9.81).
    pub g: f64,
}

impl Default for SingleTrackParams {
    /// f1tenth_gym's defaults (`PARAMETERS.md`): mu 1.0489, C_Sf 4.718, C_Sr 5.4562, lf 0.15875,
    /// lr 0.17145, h 0.074, m 3.74, I 0.04712, steer ±0.4189 rad, steer rate ±3.2 rad/s,
    /// v_switch 7.319, a_max 9.51, v in [−5, 20] m/s.
    fn default() -> Self {
        Self {
            mu: 1.0489,
            c_sf: 4.718,
            c_sr: 5.4562,
            lf: 0.15875,
            lr: 0.17145,
            h: 0.074,
            m: 3.74,
            i: 0.04712,
            s_min: -0.4189,
            s_max: 0.4189,
            sv_min: -3.2,
            sv_max: 3.2,
            v_switch: 7.319,
            a_max: 9.51,
            v_min: -5.0,
            v_max: 20.0,
            wheel_radius: 0.0590,
            g: 9.81,
        }
    }
}

/// Speed below which the single-track model switches to its kinematic form, m/s (f1tenth_gym).
const KINEMATIC_BELOW: f64 = 0.5;
/// Longest RK4 step, s (f1tenth_gym's 0.01 s).
const RK4_STEP: f64 = 0.01;

/// The CommonRoad single-track (ST) model as f1tenth_gym integrates it: state
/// `[x, y, δ, v, ψ, ψ̇, β]` of the centre of gravity, kinematic below 0.5 m/s, RK4 in steps of at
/// most 0.01 s, with f1tenth_gym's acceleration and steering constraints.
///
/// Inputs: the mean front steer angle of the [`VehicleInput`] is the steering target, reached at
/// the steering-rate limit (f1tenth_gym's controller is bang-bang at `sv_max`; here the rate is
/// `clamp((δ_cmd − δ)/dt, sv_min, sv_max)`, which reaches the target without chattering); the
/// wheel torques give the acceleration `Σ(τ − c·v/r) / (r·m)` and the brake torques a deceleration that
/// cannot reverse the car; the speed is clamped to `[v_min, v_max]` after each RK4 step.
/// [`VehicleModel::state`] reports the vehicle frame at the rear axle,
/// `lr` behind the centre of gravity.
#[derive(Debug, Clone, PartialEq)]
pub struct SingleTrack {
    params: SingleTrackParams,
    /// `[x, y, δ, v, ψ, ψ̇, β]`.
    x: [f64; 7],
    /// Sine and cosine of `ψ` and of `ψ + β`, kept in step with `x`.
    trig: Trig,
    /// `1/(lf + lr)`, `μ·m/(I·l)` and `μ/l`: the derivative's constant factors.
    inv_lwb: f64,
    yaw_gain: f64,
    slip_gain: f64,
    acceleration: Vector3<f64>,
    yaw_acceleration: f64,
    wheel_angle: f64,
    time: f64,
}

/// `sin` and `cos` of the heading `ψ` and of the course `ψ + β` of a state.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Trig {
    yaw: (f64, f64),
    course: (f64, f64),
}

impl Trig {
    fn of(x: &[f64; 7]) -> Self {
        Self {
            yaw: x[4].sin_cos(),
            course: (x[4] + x[6]).sin_cos(),
        }
    }

    /// The same for a state whose heading and course differ from this one's by `d_yaw` and
    /// `d_course` (small within an RK4 step).
    #[inline]
    fn shifted(&self, d_yaw: f64, d_course: f64) -> Self {
        Self {
            yaw: rotate(self.yaw, d_yaw),
            course: rotate(self.course, d_course),
        }
    }
}

/// `(sin(a + d), cos(a + d))` from `(sin a, cos a)`: angle addition with `sin d`, `cos d` from
/// their Taylor series when `|d| < 0.25` (truncation error below 1e-13), `sin_cos` otherwise.
#[inline]
fn rotate((sin_a, cos_a): (f64, f64), d: f64) -> (f64, f64) {
    let (sin_d, cos_d) = if d.abs() < 0.25 {
        let d2 = d * d;
        let sin_d =
            d * (1.0 - d2 / 6.0 * (1.0 - d2 / 20.0 * (1.0 - d2 / 42.0 * (1.0 - d2 / 72.0))));
        let cos_d = 1.0
            - d2 / 2.0
                * (1.0 - d2 / 12.0 * (1.0 - d2 / 30.0 * (1.0 - d2 / 56.0 * (1.0 - d2 / 90.0))));
        (sin_d, cos_d)
    } else {
        d.sin_cos()
    };
    (sin_a * cos_d + cos_a * sin_d, cos_a * cos_d - sin_a * sin_d)
}

impl SingleTrack {
    /// A car at rest at the origin.
    ///
    /// # Errors
    /// [`ParamsError`] if a mass, length, inertia or limit is out of range.
    pub fn new(params: SingleTrackParams) -> Result<Self, ParamsError> {
        let p = &params;
        let positive = [
            ("mu", p.mu),
            ("c_sf", p.c_sf),
            ("c_sr", p.c_sr),
            ("lf", p.lf),
            ("lr", p.lr),
            ("m", p.m),
            ("i", p.i),
            ("sv_max", p.sv_max),
            ("v_switch", p.v_switch),
            ("a_max", p.a_max),
            ("v_max", p.v_max),
            ("wheel_radius", p.wheel_radius),
            ("g", p.g),
        ];
        for (field, value) in positive {
            check(|| field.to_string(), value, value > 0.0, "must be > 0")?;
        }
        check(|| "h".into(), p.h, p.h >= 0.0, "must be >= 0 m")?;
        check(
            || "s_max".into(),
            p.s_max,
            p.s_max > p.s_min,
            "must be > s_min",
        )?;
        check(|| "sv_min".into(), p.sv_min, p.sv_min < 0.0, "must be < 0")?;
        check(
            || "v_min".into(),
            p.v_min,
            p.v_min < p.v_max,
            "must be < v_max",
        )?;
        let lwb = params.lf + params.lr;
        Ok(Self {
            params,
            x: [0.0; 7],
            trig: Trig::of(&[0.0; 7]),
            inv_lwb: 1.0 / lwb,
            yaw_gain: params.mu * params.m / (params.i * lwb),
            slip_gain: params.mu / lwb,
            acceleration: Vector3::zeros(),
            yaw_acceleration: 0.0,
            wheel_angle: 0.0,
            time: 0.0,
        })
    }

    /// Sets the forward speed of the centre of gravity, m/s.
    pub fn set_forward_speed(&mut self, speed: f64) {
        if speed.is_finite() {
            self.x[3] = speed;
        }
    }

    /// The model's own state `[x, y, δ, v, ψ, ψ̇, β]` (centre of gravity; m, rad, m/s, rad/s).
    pub fn raw_state(&self) -> [f64; 7] {
        self.x
    }

    /// f1tenth_gym's `accl_constraints`.
    fn constrain_acceleration(&self, v: f64, a: f64) -> f64 {
        let p = &self.params;
        let positive_limit = if v > p.v_switch {
            p.a_max * p.v_switch / v
        } else {
            p.a_max
        };
        if (v <= p.v_min && a <= 0.0) || (v >= p.v_max && a >= 0.0) {
            0.0
        } else {
            a.clamp(-p.a_max, positive_limit)
        }
    }

    /// f1tenth_gym's `steering_constraint`.
    fn constrain_steering(&self, delta: f64, rate: f64) -> f64 {
        let p = &self.params;
        if (delta <= p.s_min && rate <= 0.0) || (delta >= p.s_max && rate >= 0.0) {
            0.0
        } else {
            rate.clamp(p.sv_min, p.sv_max)
        }
    }

    /// The time derivative of the state (f1tenth_gym's `vehicle_dynamics_st`), with the constant
    /// factors `μ·m/(I·l)` and `μ/l` hoisted and each angle's sine and cosine taken once.
    fn derivative(
        &self,
        x: &[f64; 7],
        trig: &Trig,
        steer_rate: f64,
        torque: &TorqueAcceleration,
    ) -> [f64; 7] {
        let p = &self.params;
        let sv = self.constrain_steering(x[2], steer_rate);
        let a = self.constrain_acceleration(x[3], torque.drive - torque.damping * x[3]);
        let inv_lwb = self.inv_lwb;
        let (delta, v, yaw_rate, beta) = (x[2], x[3], x[5], x[6]);
        if v.abs() < KINEMATIC_BELOW {
            let tan_d = delta.tan();
            let (sin_y, cos_y) = trig.yaw;
            return [
                v * cos_y,
                v * sin_y,
                sv,
                a,
                v * inv_lwb * tan_d,
                // 1/cos²δ = 1 + tan²δ
                a * inv_lwb * tan_d + v * inv_lwb * (1.0 + tan_d * tan_d) * sv,
                0.0,
            ];
        }
        let (g, h, lf, lr) = (p.g, p.h, p.lf, p.lr);
        let (yaw_gain, slip_gain) = (self.yaw_gain, self.slip_gain);
        let front = p.c_sf * (g * lr - a * h);
        let rear = p.c_sr * (g * lf + a * h);
        let inv_v = 1.0 / v;
        let (sin_c, cos_c) = trig.course;
        [
            v * cos_c,
            v * sin_c,
            sv,
            a,
            yaw_rate,
            yaw_gain
                * (-(lf * lf * front + lr * lr * rear) * inv_v * yaw_rate
                    + (lr * rear - lf * front) * beta
                    + lf * front * delta),
            (slip_gain * inv_v * inv_v * (rear * lr - front * lf) - 1.0) * yaw_rate
                - slip_gain * inv_v * (rear + front) * beta
                + slip_gain * inv_v * front * delta,
        ]
    }

    fn rear_axle_pose(&self) -> Pose2 {
        let (x, y, yaw) = (self.x[0], self.x[1], self.x[4]);
        Pose2::new(
            x - self.params.lr * yaw.cos(),
            y - self.params.lr * yaw.sin(),
            yaw,
        )
    }

    /// Velocity of the rear-axle point, world frame.
    fn rear_axle_velocity(&self) -> Vector3<f64> {
        let (v, yaw_rate) = (self.x[3], self.x[5]);
        let lr = self.params.lr;
        let ((sin_y, cos_y), (sin_c, cos_c)) = (self.trig.yaw, self.trig.course);
        Vector3::new(
            v * cos_c + yaw_rate * lr * sin_y,
            v * sin_c - yaw_rate * lr * cos_y,
            0.0,
        )
    }
}

impl VehicleModel for SingleTrack {
    fn step(&mut self, input: &VehicleInput, dt: f64) -> Result<(), StepError> {
        validate_step(input, dt)?;
        let before = self.rear_axle_velocity();
        let yaw_rate_before = self.x[5];
        let p = self.params;
        let torque = torque_acceleration(input, p.m, p.wheel_radius);
        let target = input.front_steer();
        let substeps = substeps(dt, RK4_STEP)?;
        let h = dt / substeps;
        for _ in 0..substeps as usize {
            let steer_rate = (target - self.x[2]) / h;
            let (x0, t0) = (self.x, self.trig);
            // Each stage's heading and course differ from the step's start by a small angle:
            // their sines and cosines by angle addition, not four more `sin_cos` calls.
            let stage = |x: &[f64; 7]| t0.shifted(x[4] - x0[4], x[4] + x[6] - x0[4] - x0[6]);
            let k1 = self.derivative(&x0, &t0, steer_rate, &torque);
            let x1 = axpy(&x0, 0.5 * h, &k1);
            let k2 = self.derivative(&x1, &stage(&x1), steer_rate, &torque);
            let x2 = axpy(&x0, 0.5 * h, &k2);
            let k3 = self.derivative(&x2, &stage(&x2), steer_rate, &torque);
            let x3 = axpy(&x0, h, &k3);
            let k4 = self.derivative(&x3, &stage(&x3), steer_rate, &torque);
            for k in 0..7 {
                self.x[k] = x0[k] + h / 6.0 * (k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k]);
            }
            self.trig = stage(&self.x);
            // The constraints act on the RK4 stages; clamping the result keeps RK4 from
            // overshooting the speed and steer limits by a stage's worth of rate.
            self.x[3] = apply_brake(self.x[3], torque.brake, h).clamp(p.v_min, p.v_max);
            self.x[2] = self.x[2].clamp(p.s_min, p.s_max);
            self.wheel_angle += h * self.x[3] / p.wheel_radius;
        }
        // Bounded angles keep the trigonometry fast and accurate over long runs; the sines and
        // cosines are refreshed exactly once per step so the angle additions cannot drift.
        self.x[4] = wrap_angle(self.x[4]);
        self.trig = Trig::of(&self.x);
        self.acceleration = (self.rear_axle_velocity() - before) / dt;
        self.yaw_acceleration = (self.x[5] - yaw_rate_before) / dt;
        self.time += dt;
        Ok(())
    }

    fn state(&self) -> VehicleState {
        PlanarMotion {
            pose: self.rear_axle_pose(),
            velocity: self.rear_axle_velocity(),
            yaw_rate: self.x[5],
            acceleration: self.acceleration,
            yaw_acceleration: self.yaw_acceleration,
            speed: self.x[3],
            wheel_radius: self.params.wheel_radius,
            wheel_angle: self.wheel_angle,
            time: self.time,
        }
        .into()
    }

    fn reset(&mut self, pose: Pose2) {
        let lr = self.params.lr;
        self.x = [
            pose.x + lr * pose.yaw.cos(),
            pose.y + lr * pose.yaw.sin(),
            0.0,
            0.0,
            pose.yaw,
            0.0,
            0.0,
        ];
        self.trig = Trig::of(&self.x);
        self.acceleration = Vector3::zeros();
        self.yaw_acceleration = 0.0;
        self.wheel_angle = 0.0;
        self.time = 0.0;
    }
}

#[inline]
fn axpy(x: &[f64; 7], a: f64, k: &[f64; 7]) -> [f64; 7] {
    std::array::from_fn(|i| x[i] + a * k[i])
}

/// `angle` wrapped to (−π, π].
#[inline]
fn wrap_angle(angle: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    if angle > -PI && angle <= PI {
        angle
    } else {
        let wrapped = angle.rem_euclid(TAU);
        if wrapped > PI { wrapped - TAU } else { wrapped }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn angle_addition_matches_sin_cos(a in -4.0f64..4.0, d in -0.6f64..0.6) {
            let (s, c) = rotate(a.sin_cos(), d);
            prop_assert!((s - (a + d).sin()).abs() < 1e-13);
            prop_assert!((c - (a + d).cos()).abs() < 1e-13);
        }
    }
}
