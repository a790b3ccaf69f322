use std::f64::consts::{PI, TAU};

use av_sensors::{Direction, IncrementalEncoder, Sensor};
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[test]
fn known_rotations_give_ppr_times_gr_times_revolutions() {
    let encoder = IncrementalEncoder::autodrive();
    assert_eq!(encoder.ticks_per_revolution(), 1920.0);
    assert_eq!(encoder.ticks_at(0.0), 0);
    assert_eq!(encoder.ticks_at(TAU), 1920);
    assert_eq!(encoder.ticks_at(10.0 * TAU), 19_200);
    assert_eq!(encoder.ticks_at(PI), 960);
    assert_eq!(encoder.ticks_at(-PI), -960);
    assert_eq!(encoder.ticks_at(-3.0 * TAU), -5760);
    // Whole ticks: a third of a tick is not a tick yet.
    let tick = TAU / 1920.0;
    assert_eq!(encoder.ticks_at(2.34 * tick), 2);
    assert_eq!(encoder.ticks_at(-2.34 * tick), -3);
}

#[test]
fn reverse_rotation_counts_down_with_direction() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut encoder = IncrementalEncoder::autodrive();
    let dt = 0.01;
    let speed = -2.0 * TAU; // two revolutions per second backwards
    let mut angle = 0.0;
    let mut last = None;
    for _ in 0..100 {
        angle += speed * dt;
        last = encoder.update(dt, &angle, &mut rng);
    }
    let reading = last.unwrap();
    assert_eq!(reading.ticks, -3840);
    assert_eq!(reading.direction, Direction::Reverse);
    assert!(
        (reading.tick_rate + 3840.0).abs() < 1.0,
        "{}",
        reading.tick_rate
    );
    assert!((reading.angular_speed - speed).abs() < 0.01);
}

#[test]
fn speed_estimate_is_a_five_sample_moving_average() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut encoder = IncrementalEncoder::autodrive();
    let tick = TAU / 1920.0;
    let dt = 0.1;
    // 10 ticks per reading for 5 readings (100 ticks/s), then standing still.
    let mut angle = 0.5 * tick;
    encoder.update(dt, &angle, &mut rng); // baseline reading
    for _ in 0..5 {
        angle += 10.0 * tick;
        encoder.update(dt, &angle, &mut rng);
    }
    let reading = encoder.update(dt, &angle, &mut rng).unwrap();
    assert_eq!(reading.direction, Direction::Stopped);
    // Window holds [100, 100, 100, 100, 0] ticks/s.
    assert!(
        (reading.tick_rate - 80.0).abs() < 1e-6,
        "{}",
        reading.tick_rate
    );
}

proptest! {
    #[test]
    fn ticks_are_monotone_and_close_to_the_continuous_count(a in -1e4f64..1e4, b in -1e4f64..1e4) {
        let encoder = IncrementalEncoder::autodrive();
        let (lo, hi) = if a <= b { (a, b) } else { (b, a) };
        prop_assert!(encoder.ticks_at(lo) <= encoder.ticks_at(hi));
        let continuous = 1920.0 * a / TAU;
        prop_assert!((encoder.ticks_at(a) as f64 - continuous).abs() <= 1.0);
    }

    #[test]
    fn readings_are_finite_for_any_angle(angles in prop::collection::vec(any::<f64>(), 1..20)) {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut encoder = IncrementalEncoder::autodrive();
        for angle in angles {
            let reading = encoder.update(0.01, &angle, &mut rng).unwrap();
            prop_assert!(reading.tick_rate.is_finite() && reading.angular_speed.is_finite());
        }
    }
}
