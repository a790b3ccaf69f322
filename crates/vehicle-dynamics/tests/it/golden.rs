//! A seeded golden trajectory: pins the model's numbers so an accidental change of behaviour
//! shows. If you change the physics on purpose, rerun with `--nocapture` and update the values.

use av_vehicle_dynamics::{Vehicle, VehicleInput, VehicleModel, VehicleParams, WheelInput};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn run(params: VehicleParams, seed: u64) -> [f64; 6] {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // Torque per wheel for a given acceleration of the whole car, N·m per m/s².
    let torque_scale = params.total_mass() * params.wheels[0].radius / 4.0;
    let mut car = Vehicle::new(params).unwrap();
    let mut input = VehicleInput::default();
    for k in 0..500 {
        if k % 25 == 0 {
            let torque = torque_scale * rng.random_range(-3.0..5.0);
            let steer = rng.random_range(-0.4..0.4);
            let brake = if rng.random_bool(0.1) {
                torque_scale * 4.0
            } else {
                0.0
            };
            input = VehicleInput {
                wheels: std::array::from_fn(|i| WheelInput {
                    drive_torque: torque,
                    drive_damping: 0.0,
                    brake_torque: brake,
                    steer_angle: if i < 2 { steer } else { 0.0 },
                }),
            };
        }
        car.step(&input, 0.01).unwrap();
    }
    let s = car.state();
    let t = s.pose.translation.vector;
    [t.x, t.y, t.z, s.yaw(), s.forward_speed(), s.wheel_speed[0]]
}

fn assert_golden(name: &str, got: [f64; 6], expected: [f64; 6]) {
    println!("{name}: {got:?}");
    for (g, e) in got.iter().zip(&expected) {
        assert!(
            (g - e).abs() <= 1e-9 * (1.0 + e.abs()),
            "{name}: got {got:?}, expected {expected:?}"
        );
    }
}

#[test]
fn f1tenth_golden_trajectory() {
    assert_golden(
        "f1tenth",
        run(VehicleParams::f1tenth(), 3),
        [
            3.7118588831550534,
            -1.3426931358508958,
            0.06205385246991815,
            -0.5981633908346584,
            1.4807064397521148,
            23.16013970591625,
        ],
    );
}

#[test]
fn nigel_golden_trajectory() {
    assert_golden(
        "nigel",
        run(VehicleParams::nigel(), 11),
        [
            0.30347225011150036,
            -0.5565374595209706,
            0.03085440930227731,
            -1.027000559869466,
            0.49430110343825556,
            14.899096233207468,
        ],
    );
}
