//! The full model: a sprung rigid body on four spring-damper corners with spinning wheels and
//! spline tires.

use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};

use crate::model::{substeps, validate_step};
use crate::{
    FlatGround, Ground, ParamsError, Pose2, Slip, StepError, TireForce, TireModel, VehicleInput,
    VehicleModel, VehicleParams, VehicleState,
};

/// Stiffness of the bump stop, as a multiple of the spring stiffness.
const BUMP_STOP_STIFFNESS_RATIO: f64 = 20.0;
/// Corrections of the longitudinal secant per wheel and substep (see `Vehicle::substep`).
const SPIN_CORRECTIONS: usize = 4;
/// A suspension axis tilted more than this from the ground normal (cosine) cannot touch the ground.
const MIN_CONTACT_COSINE: f64 = 0.2;
/// Simulated time the constructor lets the vehicle settle to find its rest state, s.
const SETTLE_TIME: f64 = 3.0;

/// What one corner reports after a step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct WheelState {
    /// Suspension length: hardpoint to wheel centre along the chassis' −z, m.
    pub suspension_length: f64,
    /// Rate of change of the suspension length, m/s (positive extending).
    pub suspension_velocity: f64,
    /// Whether the tire touches the ground.
    pub in_contact: bool,
    /// Normal load on the tire, N (>= 0).
    pub normal_load: f64,
    /// Slips of the tire.
    pub slip: Slip,
    /// Ground force on the tire in the wheel's frame, N.
    pub force: TireForce,
    /// Spin rate, rad/s (positive rolling forward).
    pub spin: f64,
    /// Accumulated rotation, rad.
    pub angle: f64,
    /// Steer angle, rad (positive left).
    pub steer: f64,
}

/// Constants derived once from the parameters.
#[derive(Debug, Clone)]
struct Derived {
    /// Mass for horizontal motion: sprung plus the wheels the chassis carries along, kg.
    planar_mass: f64,
    /// Mass for vertical motion: the sprung mass alone, kg.
    sprung_mass: f64,
    /// Body-frame inertia about the centre of mass (the wheels add to yaw), kg·m².
    inertia: Matrix3<f64>,
    /// Centre of mass in the vehicle frame, m.
    com: Vector3<f64>,
    /// Hardpoints relative to the centre of mass, vehicle frame, m.
    hardpoints: [Vector3<f64>; 4],
    /// Spin inertia of each wheel, kg·m².
    spin_inertia: [f64; 4],
}

impl Derived {
    fn new(p: &VehicleParams) -> Self {
        let com = p.center_of_mass();
        let hardpoints = std::array::from_fn(|i| p.wheels[i].hardpoint - com);
        let inertia =
            Matrix3::from_diagonal(&Vector3::new(p.inertia.x, p.inertia.y, p.yaw_inertia()));
        Self {
            planar_mass: p.total_mass(),
            sprung_mass: p.sprung_mass(),
            inertia,
            com,
            hardpoints,
            spin_inertia: std::array::from_fn(|i| p.wheels[i].spin_inertia()),
        }
    }
}

/// The chassis as integrated: centre-of-mass position and velocity, orientation, angular velocity
/// (all world frame).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Body {
    position: Vector3<f64>,
    orientation: UnitQuaternion<f64>,
    velocity: Vector3<f64>,
    angular_velocity: Vector3<f64>,
}

/// The rest state relative to the ground found by settling, reused by every reset.
#[derive(Debug, Clone, Copy)]
struct Settled {
    height: f64,
    tilt: UnitQuaternion<f64>,
    wheels: [WheelState; 4],
}

/// How one corner enters the implicit solve of a substep.
#[derive(Debug, Clone, Copy, Default)]
struct CornerTerms {
    contact: bool,
    locked: bool,
    /// Jacobians mapping the body twist `[v; ω]` to the contact point's velocity along the
    /// wheel heading, the wheel's lateral, and the hardpoint's velocity along the ground normal.
    j_long: Vector6<f64>,
    j_lat: Vector6<f64>,
    j_normal: Vector6<f64>,
    /// Velocity-damping coefficients of the tire, N·s/m.
    k_long: f64,
    k_lat: f64,
    /// `1 + h·r²·k_long / I_w`: the wheel-spin coupling.
    spin_coupling: f64,
    /// Spin after drive and brake torques, before the tire force, rad/s.
    spin_free: f64,
    /// Suspension force along the normal at the start of the substep and its implicit damping.
    spring_force: f64,
    normal_damping: f64,
    cosine: f64,
    /// Weight of the wheel along the ground normal, N.
    wheel_weight: f64,
    slip: Slip,
}

/// The full vehicle model of the paper.
///
/// A sprung rigid body (mass `M = Σ ^iM`, centre of mass `Σ ^iM·^iX / Σ ^iM`, 3D pose as a unit
/// quaternion) rides on four spring-damper corners; each wheel is a rigid body with spin
/// `I_w·ω̇ = τ_drive − τ_brake − r·F_x`, and each tire's forces come from its spline friction
/// curves, scaled by the normal load that the corner's suspension and the ground give.
///
/// Integration (fixed step, no allocation): each call to [`VehicleModel::step`] takes
/// `ceil(dt / max_substep)` equal substeps of a linearly implicit Euler scheme. In each substep the
/// suspension spring-dampers, the tire forces (written as `k(S)·S` with the secant stiffness
/// `k` frozen at the start of the substep) and the wheel spins are solved implicitly together with
/// the body's six velocities, one 6 × 6 symmetric positive definite system; gravity and the
/// gyroscopic torque are explicit. The scheme is stable at any substep for the stiff F1TENTH
/// corners (500 N/m and 100 N·s/m on 0.109 kg wheels, where explicit Euler at 10 ms diverges) and
/// numerically dissipative; accuracy, not stability, sets the default 5 ms substep (see the
/// crate README for the measured convergence).
///
/// Generic over the [`Ground`]; [`FlatGround`] by default.
#[derive(Debug, Clone)]
pub struct Vehicle<G: Ground = FlatGround> {
    params: VehicleParams,
    ground: G,
    derived: Derived,
    body: Body,
    wheels: [WheelState; 4],
    settled: Settled,
    /// Acceleration of the vehicle frame's origin over the last step, world frame.
    linear_acceleration: Vector3<f64>,
    /// Angular acceleration of the body over the last step, world frame.
    angular_acceleration: Vector3<f64>,
    time: f64,
}

impl Vehicle<FlatGround> {
    /// A vehicle on flat ground, at rest at the origin, settled on its suspension.
    ///
    /// # Errors
    /// [`ParamsError`] if the parameters do not validate.
    pub fn new(params: VehicleParams) -> Result<Self, ParamsError> {
        Self::with_ground(params, FlatGround)
    }
}

impl<G: Ground> Vehicle<G> {
    /// A vehicle on `ground`, at rest at the origin, settled on its suspension.
    ///
    /// The constructor simulates a few seconds at rest on flat ground to find the settled ride
    /// height, pitch and roll; every [`VehicleModel::reset`] reuses that state.
    ///
    /// # Errors
    /// [`ParamsError`] if the parameters do not validate.
    pub fn with_ground(params: VehicleParams, ground: G) -> Result<Self, ParamsError> {
        params.validate()?;
        let derived = Derived::new(&params);
        let design = Settled {
            height: params.wheels.iter().map(|w| w.radius).sum::<f64>() / 4.0,
            tilt: UnitQuaternion::identity(),
            wheels: std::array::from_fn(|i| WheelState {
                suspension_length: params.wheels[i].hardpoint.z,
                in_contact: true,
                ..WheelState::default()
            }),
        };
        let mut settling = Vehicle {
            params: params.clone(),
            ground: FlatGround,
            derived: derived.clone(),
            body: Body {
                position: Vector3::zeros(),
                orientation: UnitQuaternion::identity(),
                velocity: Vector3::zeros(),
                angular_velocity: Vector3::zeros(),
            },
            wheels: design.wheels,
            settled: design,
            linear_acceleration: Vector3::zeros(),
            angular_acceleration: Vector3::zeros(),
            time: 0.0,
        };
        settling.place(Pose2::default(), &design);
        let idle = VehicleInput::default();
        let dt = 0.01;
        // Never refused: `validate` holds `max_substep` to at least 1e-6 s, 1e4 substeps here.
        let substeps =
            substeps(dt, params.integrator.max_substep).map_err(|_| ParamsError::Invalid {
                field: "integrator.max_substep".into(),
                value: params.integrator.max_substep,
                requirement: "must be >= 1e-6 s",
            })?;
        for _ in 0..(SETTLE_TIME / dt) as usize {
            settling.advance(&idle, dt, substeps);
        }
        let state = settling.state();
        let t = state.pose.translation.vector;
        let (roll, pitch, _) = state.pose.rotation.euler_angles();
        let mut wheels = settling.wheels;
        for w in &mut wheels {
            w.suspension_velocity = 0.0;
            w.spin = 0.0;
            w.angle = 0.0;
            w.slip = Slip::default();
            w.force = TireForce::default();
        }
        let settled = Settled {
            height: t.z,
            tilt: UnitQuaternion::from_euler_angles(roll, pitch, 0.0),
            wheels,
        };
        let mut vehicle = Vehicle {
            params,
            ground,
            derived,
            body: settling.body,
            wheels,
            settled,
            linear_acceleration: Vector3::zeros(),
            angular_acceleration: Vector3::zeros(),
            time: 0.0,
        };
        vehicle.reset(Pose2::default());
        Ok(vehicle)
    }

    /// The parameters the vehicle was built with.
    pub fn params(&self) -> &VehicleParams {
        &self.params
    }

    /// The ground the vehicle drives on.
    pub fn ground(&self) -> &G {
        &self.ground
    }

    /// Per-corner state after the last step, in [`WheelId`](crate::WheelId) order.
    pub fn wheels(&self) -> &[WheelState; 4] {
        &self.wheels
    }

    /// The planar pose of the vehicle frame: `state().pose2()` without building the whole state.
    pub fn pose2(&self) -> Pose2 {
        let q = self.body.orientation;
        let origin = self.body.position - q * self.derived.com;
        let c = q.quaternion();
        let yaw = (2.0 * (c.w * c.k + c.i * c.j)).atan2(1.0 - 2.0 * (c.j * c.j + c.k * c.k));
        Pose2::new(origin.x, origin.y, yaw)
    }

    /// Forward speed of the vehicle frame's origin, m/s: `state().forward_speed()` without
    /// building the whole state.
    pub fn forward_speed(&self) -> f64 {
        (self.body.orientation.inverse() * self.origin_velocity()).x
    }

    /// Position of the centre of mass in the world, m.
    pub fn center_of_mass(&self) -> Vector3<f64> {
        self.body.position
    }

    /// Sets the velocity of the settled vehicle: forward speed `speed` (m/s) along its heading, with
    /// the wheels rolling at that speed. Use after [`VehicleModel::reset`] to start moving.
    pub fn set_forward_speed(&mut self, speed: f64) {
        if !speed.is_finite() {
            return;
        }
        let forward = self.body.orientation * Vector3::x();
        self.body.velocity = forward * speed;
        self.body.angular_velocity = Vector3::zeros();
        for (w, p) in self.wheels.iter_mut().zip(&self.params.wheels) {
            w.spin = speed / p.radius;
        }
    }

    /// Mechanical energy, J: kinetic energy of the body and the wheels' spin, gravitational
    /// potential energy of the sprung and unsprung masses, and the energy stored in the springs
    /// and bump stops. With no drive or brake torque it does not increase, beyond the substep's
    /// frozen-geometry error (measured at most 2.5e-7 of itself per step).
    pub fn mechanical_energy(&self) -> f64 {
        let d = &self.derived;
        let v = self.body.velocity;
        let w = self.body.angular_velocity;
        let r = self.body.orientation.to_rotation_matrix();
        let inertia_world = r.matrix() * d.inertia * r.matrix().transpose();
        let kinetic = 0.5 * d.planar_mass * (v.x * v.x + v.y * v.y)
            + 0.5 * d.sprung_mass * v.z * v.z
            + 0.5 * w.dot(&(inertia_world * w))
            + self
                .wheels
                .iter()
                .zip(&d.spin_inertia)
                .map(|(s, i)| 0.5 * i * s.spin * s.spin)
                .sum::<f64>();
        let g = self.params.gravity;
        let mut potential = d.sprung_mass * g * self.body.position.z;
        let down = -(r * Vector3::z());
        for (i, (s, p)) in self.wheels.iter().zip(&self.params.wheels).enumerate() {
            let hardpoint = self.body.position + r * d.hardpoints[i];
            let centre = hardpoint + down * s.suspension_length;
            potential += p.mass * g * centre.z;
            let sp = &p.suspension;
            let x = sp.rest_length - s.suspension_length;
            potential += 0.5 * sp.stiffness * x * x;
            let bump = sp.min_length - s.suspension_length;
            if bump > 0.0 {
                potential += 0.5 * BUMP_STOP_STIFFNESS_RATIO * sp.stiffness * bump * bump;
            }
        }
        kinetic + potential
    }

    fn place(&mut self, pose: Pose2, settled: &Settled) {
        let orientation = UnitQuaternion::from_euler_angles(0.0, 0.0, pose.yaw) * settled.tilt;
        let origin = Vector3::new(
            pose.x,
            pose.y,
            self.ground.height(pose.x, pose.y) + settled.height,
        );
        self.body = Body {
            position: origin + orientation * self.derived.com,
            orientation,
            velocity: Vector3::zeros(),
            angular_velocity: Vector3::zeros(),
        };
        self.wheels = settled.wheels;
        self.linear_acceleration = Vector3::zeros();
        self.angular_acceleration = Vector3::zeros();
        self.time = 0.0;
    }

    fn origin_velocity(&self) -> Vector3<f64> {
        let arm = self.body.orientation * self.derived.com;
        self.body.velocity - self.body.angular_velocity.cross(&arm)
    }

    /// Advances by `dt` in `substeps` equal substeps (from [`substeps`]).
    fn advance(&mut self, input: &VehicleInput, dt: f64, substeps: f64) {
        let before = self.origin_velocity();
        let omega_before = self.body.angular_velocity;
        let h = dt / substeps;
        // The steer angles are constant over the step: their unit headings once, not per substep.
        let headings: [(f64, f64); 4] = std::array::from_fn(|i| {
            let angle = input.wheels[i].steer_angle;
            if angle == 0.0 {
                (0.0, 1.0)
            } else {
                angle.sin_cos()
            }
        });
        for _ in 0..substeps as usize {
            self.substep(input, &headings, h);
        }
        // Keep the quaternion unit to machine precision over millions of steps.
        self.body.orientation.renormalize_fast();
        self.linear_acceleration = (self.origin_velocity() - before) / dt;
        self.angular_acceleration = (self.body.angular_velocity - omega_before) / dt;
        self.time += dt;
    }

    /// One linearly implicit Euler substep of length `h`.
    fn substep(&mut self, input: &VehicleInput, headings: &[(f64, f64); 4], h: f64) {
        let params = &self.params;
        let d = &self.derived;
        let g = params.gravity;
        let v_min = params.integrator.min_slip_speed;
        let rotation = self.body.orientation.to_rotation_matrix();
        let r = rotation.matrix();
        let inertia_world = r * d.inertia * r.transpose();
        let v = self.body.velocity;
        let w = self.body.angular_velocity;

        // Momentum form: A·[v'; ω'] = b, with mass, drag and every implicit corner term in A.
        let mut a = Matrix6::zeros();
        let linear_drag = 1.0 + h * params.linear_drag;
        a[(0, 0)] = d.planar_mass * linear_drag;
        a[(1, 1)] = d.planar_mass * linear_drag;
        a[(2, 2)] = d.sprung_mass * linear_drag;
        a.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(inertia_world * (1.0 + h * params.angular_drag)));
        let mut b = Vector6::zeros();
        b[0] = d.planar_mass * v.x;
        b[1] = d.planar_mass * v.y;
        b[2] = d.sprung_mass * (v.z - h * g);
        let momentum = inertia_world * w;
        b.fixed_rows_mut::<3>(3)
            .copy_from(&(momentum - h * w.cross(&momentum)));

        let down = -(r * Vector3::z());
        let mut terms = [CornerTerms::default(); 4];
        for (i, t) in terms.iter_mut().enumerate() {
            let wp = &params.wheels[i];
            let sp = &wp.suspension;
            let state = &mut self.wheels[i];
            let command = &input.wheels[i];
            let arm = r * d.hardpoints[i];
            let hardpoint = self.body.position + arm;
            let normal = self.ground.normal(hardpoint.x, hardpoint.y);
            let cosine = -normal.dot(&down);
            let height = normal.z * (hardpoint.z - self.ground.height(hardpoint.x, hardpoint.y));
            let hardpoint_velocity = v + w.cross(&arm);
            let inv_i = 1.0 / d.spin_inertia[i];
            state.steer = command.steer_angle;

            // Length the suspension would have with the tire on the ground.
            let ground_length = if cosine > MIN_CONTACT_COSINE {
                (height - wp.radius) / cosine
            } else {
                f64::INFINITY
            };
            let ground_rate = normal.dot(&hardpoint_velocity) / cosine;
            let j_normal = twist_jacobian(&normal, &arm);

            // Spring force along the axis at the start of the substep, with the bump stop, and the
            // coefficient of its implicit (velocity) part.
            let spring = |length: f64| {
                let mut force = sp.stiffness * (sp.rest_length - length);
                let mut stiffness = sp.stiffness;
                if length < sp.min_length {
                    force += BUMP_STOP_STIFFNESS_RATIO * sp.stiffness * (sp.min_length - length);
                    stiffness *= 1.0 + BUMP_STOP_STIFFNESS_RATIO;
                }
                (force, stiffness)
            };

            let reaches_ground = ground_length <= sp.max_length
                && (state.in_contact || ground_length <= state.suspension_length);
            let mut contact = false;
            if reaches_ground {
                let (force, stiffness) = spring(ground_length);
                let damping = sp.damping + h * stiffness;
                let predicted_load =
                    cosine * (force - damping * ground_rate) + wp.mass * g * normal.z;
                if predicted_load > 0.0 {
                    contact = true;
                    state.suspension_length = ground_length;
                    state.suspension_velocity = ground_rate;
                    let normal_load = predicted_load.max(0.0);
                    t.contact = true;
                    t.cosine = cosine;
                    t.spring_force = force;
                    t.normal_damping = damping;
                    t.j_normal = j_normal;
                    a.syger(h * damping, &j_normal, &j_normal, 1.0);
                    b += j_normal * (h * cosine * force);

                    // Tire: heading of the wheel projected on the ground plane.
                    let (sin_s, cos_s) = headings[i];
                    let heading = r * Vector3::new(cos_s, sin_s, 0.0);
                    let e_long = (heading - normal * normal.dot(&heading)).normalize();
                    let e_lat = normal.cross(&e_long);
                    let contact_arm = arm + down * ground_length - normal * wp.radius;
                    let contact_velocity = v + w.cross(&contact_arm);
                    let v_long = e_long.dot(&contact_velocity);
                    let v_lat = e_lat.dot(&contact_velocity);
                    let slip = Slip::from_velocities(v_long, v_lat, wp.radius * state.spin, v_min);
                    let grip = self
                        .ground
                        .friction_scale(hardpoint.x, hardpoint.y)
                        .max(0.0);
                    let load = normal_load * grip;
                    let (kx, ky) = wp.tire.secant_stiffness(slip, load);
                    let denominator = v_long.abs().max(v_min);
                    let (mut k_long, k_lat) = (kx / denominator, ky / denominator);
                    let j_long = twist_jacobian(&e_long, &contact_arm);
                    let j_lat = twist_jacobian(&e_lat, &contact_arm);

                    let motor = h * command.drive_damping.max(0.0) * inv_i;
                    let mut spin_free = state.spin + h * command.drive_torque * inv_i;
                    let spin_after = |k: f64| {
                        let coupling = 1.0 + h * wp.radius * wp.radius * k * inv_i + motor;
                        (
                            (spin_free + h * wp.radius * k * inv_i * v_long) / coupling,
                            coupling,
                        )
                    };
                    // Predictor-corrector on the spin: the secant at the start slip is the
                    // curve's steepest part when the slip is small, and a drive torque that spins
                    // the wheel up within the substep would then push far more than μ·F_z. The
                    // secant is re-evaluated at the slip the predicted spin gives and the smaller
                    // one kept, which approaches the curve's value from above (the brake is left
                    // out of the prediction: with it, a brake near the grip would predict a lock
                    // that the smaller secant then makes happen).
                    // The longitudinal damping at tread speed `r·ω`: the secant of the
                    // longitudinal curve alone (the lateral one does not depend on the spin).
                    let k_at = |tread_speed: f64| {
                        let slip = (tread_speed - v_long) / denominator;
                        load * wp.tire.longitudinal.secant_slope(slip) / denominator
                    };
                    for _ in 0..SPIN_CORRECTIONS {
                        let (spin, _) = spin_after(k_long);
                        let corrected = k_at(wp.radius * spin);
                        if corrected >= k_long {
                            break;
                        }
                        k_long = corrected;
                    }
                    let (predicted_spin, coupling) = spin_after(k_long);
                    let brake = h * command.brake_torque.max(0.0) * inv_i;
                    t.locked = predicted_spin.abs() * coupling <= brake;
                    if t.locked {
                        // A held wheel does not turn: its slip is the sliding slip, whatever
                        // the spin's prediction was, and the curve there bounds the force.
                        k_long = k_long.min(k_at(0.0));
                        a.syger(h * k_long, &j_long, &j_long, 1.0);
                    } else {
                        spin_free -= brake.copysign(predicted_spin);
                        // Eliminating the spin leaves the tire in series with the wheel's inertia
                        // and motor: the effective longitudinal damping is k·(1 + m)/D.
                        let k = k_long * (1.0 + motor) / coupling;
                        a.syger(h * k, &j_long, &j_long, 1.0);
                        b += j_long * (h * k * wp.radius * spin_free / (1.0 + motor));
                    }
                    a.syger(h * k_lat, &j_lat, &j_lat, 1.0);
                    t.j_long = j_long;
                    t.j_lat = j_lat;
                    t.k_long = k_long;
                    t.k_lat = k_lat;
                    t.spin_coupling = coupling;
                    t.spin_free = spin_free;
                    t.wheel_weight = wp.mass * g * normal.z;
                    t.slip = slip;
                }
            }
            if !contact {
                // Wheel in the air: its suspension length is its own degree of freedom,
                // `m_w·l̈ = K(L₀ − l) − B·l̇ + m_w·g_axis`, integrated implicitly; the spring pushes
                // the chassis explicitly.
                if state.in_contact || !state.suspension_length.is_finite() {
                    state.suspension_length = ground_length.min(sp.max_length);
                    state.suspension_velocity = 0.0;
                }
                let (force, stiffness) = spring(state.suspension_length);
                let gravity_along_axis = -g * down.z;
                let m = wp.mass;
                let rate = (state.suspension_velocity
                    + h * ((force - sp.damping * state.suspension_velocity) / m
                        + gravity_along_axis))
                    / (1.0 + h * sp.damping / m + h * h * stiffness / m);
                let chassis_force = -down * (force - sp.damping * state.suspension_velocity);
                b += twist_jacobian(&chassis_force, &arm) * h;
                let length = state.suspension_length + h * rate;
                let (length, rate) = if length > sp.max_length {
                    (sp.max_length, rate.min(0.0))
                } else {
                    (length, rate)
                };
                state.suspension_length = length;
                state.suspension_velocity = rate;
                state.in_contact = false;
                state.normal_load = 0.0;
                state.slip = Slip::default();
                state.force = TireForce::default();
                let brake = h * command.brake_torque.max(0.0) * inv_i;
                let motor = h * command.drive_damping.max(0.0) * inv_i;
                let spun = (state.spin + h * command.drive_torque * inv_i) / (1.0 + motor);
                state.spin = if spun.abs() <= brake {
                    0.0
                } else {
                    spun - brake.copysign(spun)
                };
            }
        }

        // `syger` maintains the lower triangle only, which is all the factorisation reads.
        let twist = match a.cholesky() {
            Some(cholesky) => cholesky.solve(&b),
            // Unreachable for valid parameters (A is mass plus positive semi-definite terms);
            // keeping the old velocities is the safe fallback.
            None => Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z),
        };

        for (i, t) in terms.iter().enumerate() {
            if !t.contact {
                continue;
            }
            let wp = &params.wheels[i];
            let state = &mut self.wheels[i];
            let v_long = t.j_long.dot(&twist);
            let v_lat = t.j_lat.dot(&twist);
            let (spin, f_long) = if t.locked {
                (0.0, -t.k_long * v_long)
            } else {
                let spin = (t.spin_free + h * wp.radius * t.k_long / d.spin_inertia[i] * v_long)
                    / t.spin_coupling;
                (spin, t.k_long * (wp.radius * spin - v_long))
            };
            let normal_rate = t.j_normal.dot(&twist) / t.cosine;
            state.suspension_velocity = normal_rate;
            state.in_contact = true;
            state.normal_load = (t.cosine * (t.spring_force - t.normal_damping * normal_rate)
                + t.wheel_weight)
                .max(0.0);
            state.spin = spin;
            state.slip = t.slip;
            state.force = TireForce {
                longitudinal: f_long,
                lateral: -t.k_lat * v_lat,
            };
        }

        self.body.velocity = twist.fixed_rows::<3>(0).into_owned();
        self.body.angular_velocity = twist.fixed_rows::<3>(3).into_owned();
        self.body.position += h * self.body.velocity;
        self.body.orientation =
            rotation_exp(self.body.angular_velocity * h) * self.body.orientation;
        for s in &mut self.wheels {
            s.angle += h * s.spin;
        }
    }
}

/// The unit quaternion of the rotation vector `theta` (axis × angle, rad): the exact exponential
/// map, from its Taylor series when the half angle is below 0.1 rad (truncation below 1e-16, as
/// accurate as `from_scaled_axis` and without its `sin`, `cos` and square root), otherwise from
/// `from_scaled_axis`.
#[inline]
fn rotation_exp(theta: Vector3<f64>) -> UnitQuaternion<f64> {
    let half = theta * 0.5;
    let p2 = half.norm_squared();
    if p2 >= 0.01 {
        return UnitQuaternion::from_scaled_axis(theta);
    }
    let w = 1.0 - p2 / 2.0 * (1.0 - p2 / 12.0 * (1.0 - p2 / 30.0 * (1.0 - p2 / 56.0)));
    let s = 1.0 - p2 / 6.0 * (1.0 - p2 / 20.0 * (1.0 - p2 / 42.0 * (1.0 - p2 / 72.0)));
    UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(
        w,
        s * half.x,
        s * half.y,
        s * half.z,
    ))
}

/// The row that maps a body twist `[v; ω]` to the velocity, along `direction`, of the point at
/// `arm` from the centre of mass: `[direction; arm × direction]`. It also maps a force along
/// `direction` at that point to the generalised force on the body.
#[inline]
fn twist_jacobian(direction: &Vector3<f64>, arm: &Vector3<f64>) -> Vector6<f64> {
    let moment = arm.cross(direction);
    Vector6::new(
        direction.x,
        direction.y,
        direction.z,
        moment.x,
        moment.y,
        moment.z,
    )
}

impl<G: Ground> VehicleModel for Vehicle<G> {
    fn step(&mut self, input: &VehicleInput, dt: f64) -> Result<(), StepError> {
        validate_step(input, dt)?;
        let substeps = substeps(dt, self.params.integrator.max_substep)?;
        self.advance(input, dt, substeps);
        Ok(())
    }

    fn state(&self) -> VehicleState {
        let orientation = self.body.orientation;
        let origin = self.body.position - orientation * self.derived.com;
        VehicleState {
            pose: Isometry3::from_parts(Translation3::from(origin), orientation),
            linear_velocity: self.origin_velocity(),
            angular_velocity: self.body.angular_velocity,
            linear_acceleration: self.linear_acceleration,
            angular_acceleration: self.angular_acceleration,
            wheel_angle: std::array::from_fn(|i| self.wheels[i].angle),
            wheel_speed: std::array::from_fn(|i| self.wheels[i].spin),
            time: self.time,
        }
    }

    fn reset(&mut self, pose: Pose2) {
        let settled = self.settled;
        self.place(pose, &settled);
    }
}

#[cfg(test)]
mod tests {
    use super::rotation_exp;
    use nalgebra::{UnitQuaternion, Vector3};
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn rotation_exp_matches_from_scaled_axis(
            x in -0.3f64..0.3, y in -0.3f64..0.3, z in -0.3f64..0.3,
        ) {
            let theta = Vector3::new(x, y, z);
            let ours = rotation_exp(theta);
            let exact = UnitQuaternion::from_scaled_axis(theta);
            prop_assert!((ours.coords - exact.coords).norm() < 1e-15);
        }
    }
}
