//! Criterion benches of av-actuators: one powertrain step (drive + steering + Ackermann).

// `criterion_group!` generates an undocumented public function.
#![allow(missing_docs)]

use std::hint::black_box;

use av_actuators::{Actuator, Powertrain, PowertrainCommand};
use criterion::{Criterion, criterion_group, criterion_main};

fn bench_powertrain(c: &mut Criterion) {
    let mut powertrain = Powertrain::f1tenth();
    let mut k = 0u32;
    c.bench_function("actuators/f1tenth_powertrain_step", |b| {
        b.iter(|| {
            // A command that changes every step, so the steering is always slewing.
            k = k.wrapping_add(1);
            let phase = f64::from(k % 64) / 32.0 - 1.0;
            let command = PowertrainCommand {
                throttle: phase,
                steer: -phase,
                forward_speed: 5.0,
            };
            black_box(powertrain.step(black_box(command), 0.01))
        })
    });
}

criterion_group!(benches, bench_powertrain);
criterion_main!(benches);
