//! The physics core: friction-curve evaluation, one full four-wheel step of the F1TENTH preset,
//! one single-track and one kinematic-bicycle step.
//!
//! `cargo bench -p av-benches --bench vehicle_dynamics`

use std::hint::black_box;

use av_vehicle_dynamics::{
    FrictionCurve, KinematicBicycle, KinematicBicycleParams, SingleTrack, SingleTrackParams,
    Vehicle, VehicleInput, VehicleModel, VehicleParams, WheelInput,
};
use criterion::{Criterion, criterion_main};

/// A cornering, accelerating input: a realistic step, neither at rest nor in a straight line.
fn cornering_input() -> VehicleInput {
    VehicleInput {
        wheels: std::array::from_fn(|i| WheelInput {
            drive_torque: 0.05,
            drive_damping: 0.0,
            brake_torque: 0.0,
            steer_angle: if i < 2 { 0.2 } else { 0.0 },
        }),
    }
}

fn friction_curve(c: &mut Criterion) {
    let curve = FrictionCurve::new(0.15, 0.72, 0.25, 0.464, 1.0).unwrap();
    let slips: Vec<f64> = (0..64).map(|i| -0.4 + 0.8 * f64::from(i) / 63.0).collect();
    c.bench_function("friction_curve/eval_x64", |b| {
        b.iter(|| {
            let mut sum = 0.0;
            for &s in black_box(&slips) {
                sum += curve.eval(s);
            }
            sum
        })
    });
}

fn full_model(c: &mut Criterion) {
    let input = cornering_input();
    for (name, max_substep) in [
        ("f1tenth_step_10ms", 0.005),
        ("f1tenth_step_10ms_one_substep", 0.01),
    ] {
        let mut params = VehicleParams::f1tenth();
        params.integrator.max_substep = max_substep;
        let mut car = Vehicle::new(params).unwrap();
        car.set_forward_speed(3.0);
        c.bench_function(&format!("vehicle/{name}"), |b| {
            b.iter(|| {
                car.step(black_box(&input), 0.01).unwrap();
                if car.state().time > 20.0 {
                    car.reset(Default::default());
                    car.set_forward_speed(3.0);
                }
            })
        });
    }
}

fn reduced_models(c: &mut Criterion) {
    let input = cornering_input();
    let mut st = SingleTrack::new(SingleTrackParams::default()).unwrap();
    st.set_forward_speed(3.0);
    c.bench_function("single_track/step_10ms", |b| {
        b.iter(|| {
            st.step(black_box(&input), 0.01).unwrap();
        })
    });
    let mut kb = KinematicBicycle::new(KinematicBicycleParams::f1tenth()).unwrap();
    kb.set_forward_speed(3.0);
    c.bench_function("kinematic_bicycle/step_10ms", |b| {
        b.iter(|| {
            kb.step(black_box(&input), 0.01).unwrap();
        })
    });
}

mod group {
    //! criterion's generated group function has no doc comment.
    #![allow(missing_docs)]
    use super::{friction_curve, full_model, reduced_models};
    criterion::criterion_group!(benches, friction_curve, full_model, reduced_models);
}
criterion_main!(group::benches);
