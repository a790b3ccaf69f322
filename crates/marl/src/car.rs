//! One simulated car: the full vehicle model driven through its actuators and observed through its
//! sensors, the unit both study environments are built from.

use av_actuators::{Actuator, DriveParams, Powertrain, PowertrainCommand, SteeringParams};
use av_sensors::{BodyState, Imu, IncrementalEncoder, Ips, Sensor};
use av_vehicle_dynamics::{Pose2, Vehicle, VehicleModel, VehicleParams, VehicleState, WheelId};
use rand::{Rng, SeedableRng};

use crate::{CarError, DriveError};

/// Which speed an observation reads from a [`Car`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum SpeedObservation {
    /// The rear encoders' estimate (the default). On both twins' drives the motor's torque is far
    /// above what the tires transmit, so the driven wheels follow the throttle almost at once and
    /// slip against the road: during a launch or a lift the encoders read about the commanded
    /// level's wheel speed, not the car's. The F1TENTH reads 2.3, 11.4 or 22.9 m/s for the paper's
    /// three levels while the car is much slower; a Nigel launching at full throttle reads 0.97 m/s
    /// from the first 40 ms decision while the car takes 0.3 s to reach 0.93 m/s.
    #[default]
    Encoder,
    /// The body's true forward speed, m/s (what the original's Unity agents could read from their
    /// rigid bodies; the paper's "velocity").
    True,
}

/// The parts a [`Car`] is built from.
#[derive(Debug, Clone, PartialEq)]
pub struct CarConfig {
    /// Vehicle dynamics parameters.
    pub vehicle: VehicleParams,
    /// Drive actuator.
    pub drive: DriveParams,
    /// Steering actuator.
    pub steering: SteeringParams,
    /// The IMU (its yaw range is what the observation reads).
    pub imu: Imu,
    /// The indoor positioning system.
    pub ips: Ips,
}

impl CarConfig {
    /// The Nigel twin (full model, Nigel actuators, IMU with yaw in [0, 2π), IPS at the origin).
    pub fn nigel() -> Self {
        Self {
            vehicle: VehicleParams::nigel(),
            drive: DriveParams::nigel(),
            steering: SteeringParams::nigel(),
            imu: Imu::nigel(),
            ips: Ips::at_origin(),
        }
    }

    /// The F1TENTH twin.
    pub fn f1tenth() -> Self {
        Self {
            vehicle: VehicleParams::f1tenth(),
            drive: DriveParams::f1tenth(),
            steering: SteeringParams::f1tenth(),
            imu: Imu::f1tenth(),
            ips: Ips::f1tenth(),
        }
    }
}

/// What a car's sensors last reported.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CarReadings {
    /// IPS position, world frame, m.
    pub position: [f64; 3],
    /// IMU yaw in the IMU's yaw range, rad.
    pub yaw: f64,
    /// IMU yaw rate (angular velocity about the IMU's z axis, up), rad/s, positive
    /// counter-clockwise.
    pub yaw_rate: f64,
    /// Speed estimate from the rear encoders (5-sample moving average of Δticks/Δt, mean of both
    /// wheels), m/s.
    pub speed: f64,
}

/// A car: vehicle model, powertrain, rear-wheel encoders, IMU and IPS.
#[derive(Debug, Clone)]
pub struct Car {
    vehicle: Vehicle,
    powertrain: Powertrain,
    /// The powertrain as built, at rest: what every reset restores.
    powertrain_at_rest: Powertrain,
    encoders: [IncrementalEncoder; 2],
    imu: Imu,
    ips: Ips,
    readings: CarReadings,
    command: PowertrainCommand,
}

/// The rear wheels, which carry the encoders on both twins.
const ENCODER_WHEELS: [WheelId; 2] = [WheelId::RearLeft, WheelId::RearRight];

/// The longest physics step a [`Car`] takes and the environments accept, s. The vehicle refuses
/// a step of more than [`av_vehicle_dynamics::MAX_SUBSTEPS`] of its substeps (5 ms each for the
/// twins, so 5,000 s); checked at 1 s before anything moves, a refused step leaves the car
/// unchanged, and a physics step of a second is no simulation anyway.
pub(crate) const MAX_PHYSICS_DT: f64 = 1.0;

impl Car {
    /// Builds a car at rest at the origin.
    ///
    /// # Errors
    /// [`CarError`] naming the part whose parameters are invalid.
    pub fn new(config: CarConfig) -> Result<Self, CarError> {
        let vehicle = Vehicle::new(config.vehicle)?;
        let powertrain = Powertrain::new(config.drive, config.steering)?;
        let mut car = Self {
            vehicle,
            powertrain_at_rest: powertrain.clone(),
            powertrain,
            encoders: [
                IncrementalEncoder::autodrive(),
                IncrementalEncoder::autodrive(),
            ],
            imu: config.imu,
            ips: config.ips,
            readings: CarReadings::default(),
            command: PowertrainCommand::default(),
        };
        car.reset(
            Pose2::default(),
            0.0,
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(0),
        );
        Ok(car)
    }

    /// Puts the car at rest (or at `speed` m/s forward) at `pose`, settled, with fresh sensors and
    /// actuators.
    pub fn reset<R: Rng + ?Sized>(&mut self, pose: Pose2, speed: f64, rng: &mut R) {
        self.vehicle.reset(pose);
        if speed != 0.0 {
            self.vehicle.set_forward_speed(speed);
        }
        self.powertrain = self.powertrain_at_rest.clone();
        for e in &mut self.encoders {
            e.reset();
        }
        self.imu.clock_mut().reset();
        self.ips.clock_mut().reset();
        self.command = PowertrainCommand::default();
        self.sense(0.0, rng);
        self.readings.speed = speed;
    }

    /// Holds `throttle` and `steer` (normalised, clamped to [-1, 1]) for `steps` physics steps of
    /// `dt` seconds. The encoders count every physics step (their speed estimate averages over
    /// readings); the IMU and the IPS are read once, at the end, which is when a decision uses them.
    ///
    /// # Errors
    /// [`DriveError::NonFiniteCommand`] for a NaN or infinite throttle or steer, and
    /// [`DriveError::TimeStep`] for a `dt` that is not positive and finite or is over 1 s, both
    /// before anything moves: a refused command leaves the car unchanged.
    /// [`DriveError::Vehicle`] if the vehicle model refuses a physics step, which the checks
    /// leave no way to; the car may then be part-way through the `steps`.
    pub fn drive<R: Rng + ?Sized>(
        &mut self,
        throttle: f64,
        steer: f64,
        dt: f64,
        steps: usize,
        rng: &mut R,
    ) -> Result<(), DriveError> {
        for (field, value) in [("throttle", throttle), ("steer", steer)] {
            if !value.is_finite() {
                return Err(DriveError::NonFiniteCommand { field, value });
            }
        }
        if !(dt.is_finite() && dt > 0.0 && dt <= MAX_PHYSICS_DT) {
            return Err(DriveError::TimeStep {
                dt,
                max: MAX_PHYSICS_DT,
            });
        }
        for _ in 0..steps {
            self.command = PowertrainCommand {
                throttle,
                steer,
                forward_speed: self.vehicle.forward_speed(),
            };
            let input = self.powertrain.step(self.command, dt);
            // The actuators' outputs for finite commands are finite and `dt` is checked, so
            // this does not fail: were it to, the error is not dropped.
            self.vehicle.step(&input, dt)?;
            self.count_ticks(dt, rng);
        }
        self.locate(dt * steps as f64, rng);
        Ok(())
    }

    fn sense<R: Rng + ?Sized>(&mut self, dt: f64, rng: &mut R) {
        self.count_ticks(dt, rng);
        self.locate(dt, rng);
    }

    /// Reads the IPS and the IMU.
    fn locate<R: Rng + ?Sized>(&mut self, dt: f64, rng: &mut R) {
        let body = body_state(&self.vehicle.state());
        if let Some(p) = self.ips.update(dt, &body, rng) {
            self.readings.position = [p.x, p.y, p.z];
        }
        if let Some(r) = self.imu.update(dt, &body, rng) {
            self.readings.yaw = r.euler.yaw;
            self.readings.yaw_rate = r.angular_velocity.z;
        }
    }

    /// Reads the rear encoders.
    fn count_ticks<R: Rng + ?Sized>(&mut self, dt: f64, rng: &mut R) {
        let wheels = self.vehicle.wheels();
        let angles: [f64; 4] = std::array::from_fn(|i| wheels[i].angle);
        let radius = self.vehicle.params().wheels[WheelId::RearLeft.index()].radius;
        let mut speed = 0.0;
        let mut fresh = false;
        for (encoder, wheel) in self.encoders.iter_mut().zip(ENCODER_WHEELS) {
            if let Some(r) = encoder.update(dt, &angles[wheel.index()], rng) {
                speed += 0.5 * r.angular_speed * radius;
                fresh = true;
            }
        }
        if fresh {
            self.readings.speed = speed;
        }
    }

    /// The true state of the vehicle.
    pub fn state(&self) -> VehicleState {
        self.vehicle.state()
    }

    /// The vehicle model.
    pub fn vehicle(&self) -> &Vehicle {
        &self.vehicle
    }

    /// The car's forward speed as `observation` reads it, m/s.
    pub fn speed(&self, observation: SpeedObservation) -> f64 {
        match observation {
            SpeedObservation::Encoder => self.readings.speed,
            SpeedObservation::True => self.vehicle.forward_speed(),
        }
    }

    /// What the sensors last reported.
    pub fn readings(&self) -> &CarReadings {
        &self.readings
    }

    /// The steering feedback: the steered angle the actuator holds, as a fraction of its limit
    /// (in [−1, 1], positive left). The steering slews at a limited rate, so after a change of
    /// command this lags the command ([`command`](Self::command)'s `steer`).
    pub fn steering_feedback(&self) -> f64 {
        let steering = &self.powertrain.steering;
        steering.angle() / steering.params().max_angle
    }

    /// The command last applied.
    pub fn command(&self) -> &PowertrainCommand {
        &self.command
    }

    /// The true planar pose (rear-axle centre, heading).
    pub fn pose(&self) -> Pose2 {
        self.vehicle.pose2()
    }
}

/// The sensors' view of a vehicle state.
pub fn body_state(state: &VehicleState) -> BodyState {
    BodyState {
        pose: state.pose,
        linear_velocity: state.linear_velocity,
        angular_velocity: state.angular_velocity,
        linear_acceleration: state.linear_acceleration,
        angular_acceleration: state.angular_acceleration,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_chacha::ChaCha8Rng;

    /// Everything of a car, its sensors' and actuators' inner state included, and of the noise
    /// source it draws from.
    fn everything(car: &Car, rng: &ChaCha8Rng) -> (String, ChaCha8Rng) {
        (format!("{car:?}"), rng.clone())
    }

    /// A car that has driven a little, so that a refusal has state to leave alone.
    fn moving_car(rng: &mut ChaCha8Rng) -> Car {
        let mut car = Car::new(CarConfig::f1tenth()).expect("the twin's parameters are valid");
        car.drive(0.5, 0.3, 0.01, 20, rng)
            .expect("a finite command of 10 ms steps");
        car
    }

    #[test]
    fn a_non_finite_command_is_refused_and_leaves_the_car_unchanged() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut car = moving_car(&mut rng);
        let before = everything(&car, &rng);
        let cases = [
            (f64::NAN, 0.0, "throttle"),
            (f64::INFINITY, 0.0, "throttle"),
            (0.5, f64::NAN, "steer"),
            (0.5, f64::NEG_INFINITY, "steer"),
        ];
        for (throttle, steer, field) in cases {
            let error = car.drive(throttle, steer, 0.01, 5, &mut rng).unwrap_err();
            match error {
                DriveError::NonFiniteCommand { field: f, .. } => assert_eq!(f, field),
                other => panic!("{throttle}, {steer}: {other}"),
            }
            assert_eq!(everything(&car, &rng), before);
        }
    }

    #[test]
    fn a_bad_time_step_is_refused_and_leaves_the_car_unchanged() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut car = moving_car(&mut rng);
        let before = everything(&car, &rng);
        for dt in [0.0, -0.01, f64::NAN, f64::INFINITY, 1.5, 1e4] {
            let error = car.drive(0.5, 0.0, dt, 1, &mut rng).unwrap_err();
            assert!(
                matches!(error, DriveError::TimeStep { max, .. } if max == MAX_PHYSICS_DT),
                "dt {dt}: {error}"
            );
            assert!(error.to_string().contains("physics step"), "{error}");
            assert_eq!(everything(&car, &rng), before);
        }
        // The longest accepted step is the limit itself.
        car.drive(0.0, 0.0, MAX_PHYSICS_DT, 1, &mut rng)
            .expect("a 1 s step is accepted");
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
        #[test]
        fn every_finite_command_and_step_up_to_the_limit_drives(
            // The normal range and its edges, and any finite value (clamped).
            throttle in proptest::prop_oneof![-1.5..1.5f64, -f64::MAX..=f64::MAX],
            steer in proptest::prop_oneof![-1.5..1.5f64, -f64::MAX..=f64::MAX],
            // Steps from the smallest positive one to the limit, tiny ones drawn as often.
            dt in proptest::prop_oneof![
                f64::MIN_POSITIVE..1e-6,
                1e-6..=MAX_PHYSICS_DT,
                proptest::strategy::Just(MAX_PHYSICS_DT),
            ],
            steps in 1usize..4,
            seed in 0u64..1000,
        ) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut car = Car::new(CarConfig::f1tenth()).expect("valid parameters");
            proptest::prop_assert!(car.drive(throttle, steer, dt, steps, &mut rng).is_ok());
            let state = car.state();
            proptest::prop_assert!(state.pose.translation.vector.iter().all(|v| v.is_finite()));
            proptest::prop_assert!(state.linear_velocity.iter().all(|v| v.is_finite()));
            proptest::prop_assert!(car.steering_feedback().abs() <= 1.0 + 1e-12);
            let readings = car.readings();
            proptest::prop_assert!(
                readings.position.iter().chain([&readings.yaw, &readings.yaw_rate, &readings.speed])
                    .all(|v| v.is_finite()),
                "{:?}", readings
            );
        }
    }

    #[test]
    fn a_throttle_drives_the_car_forward_and_a_left_steer_turns_it_left() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut car = Car::new(CarConfig::f1tenth()).expect("valid parameters");
        // 0.3 s: long enough for the steering to slew to 0.3 of lock (3.2 rad/s), short enough
        // that the heading stays well inside (−π, π].
        car.drive(0.5, 0.3, 0.01, 30, &mut rng)
            .expect("a finite command");
        let pose = car.pose();
        assert!(pose.x > 0.1, "x {} m after 0.3 s at half throttle", pose.x);
        assert!(pose.y > 0.0, "y {} m steered left", pose.y);
        assert!(
            (0.0..1.0).contains(&pose.yaw),
            "yaw {} rad steered left",
            pose.yaw
        );
        assert!(car.readings().yaw_rate > 0.0, "{:?}", car.readings());
        assert!(
            (car.steering_feedback() - 0.3).abs() < 1e-9,
            "{}",
            car.steering_feedback()
        );
        assert!(car.speed(SpeedObservation::True) > 0.3);
    }
}
