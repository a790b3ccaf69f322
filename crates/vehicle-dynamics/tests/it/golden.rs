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
            3.696673181367461,
            -1.3217934374273739,
            0.062053921700481796,
            -0.6004561017373854,
            1.4646872928484407,
            22.907629344724352,
        ],
    );
}

#[test]
fn nigel_golden_trajectory() {
    assert_golden(
        "nigel",
        run(VehicleParams::nigel(), 11),
        [
            0.3065924839783817,
            -0.5505254744711076,
            0.03086065072788119,
            -1.035261562273027,
            0.4907961652640519,
            14.823685484053877,
        ],
    );
}
