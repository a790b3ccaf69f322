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

#[test]
fn tick_noise_is_per_reading_unbiased_and_of_its_size() {
    use av_sensors::GaussianNoise;
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let sigma = 3.0;
    let mut encoder =
        IncrementalEncoder::autodrive().with_tick_noise(GaussianNoise::new(sigma).unwrap());
    let dt = 0.01;
    let speed = TAU; // one revolution per second
    let (mut angle, mut errors, mut last) = (0.0, Vec::new(), None);
    for _ in 0..20_000 {
        angle += speed * dt;
        let reading = encoder.update(dt, &angle, &mut rng).unwrap();
        errors.push((reading.ticks - encoder.ticks_at(angle)) as f64);
        last = Some(reading);
    }
    let (mean, std) = crate::mean_and_std(&errors);
    let worst = errors.iter().fold(0.0f64, |w, e| w.max(e.abs()));
    // Rounding adds 1/12 tick² of variance to σ².
    let expected = (sigma * sigma + 1.0 / 12.0).sqrt();
    assert!(mean.abs() < 0.1, "mean error {mean} ticks");
    assert!(
        (std - expected).abs() < 0.1,
        "error std {std}, expected {expected}"
    );
    // Not accumulated: after 200 revolutions the error is still a few σ.
    assert!(worst <= 6.0 * sigma, "worst error {worst} ticks");
    // The speed estimate, a 5-reading average of Δticks/Δt, telescopes to the difference of two
    // noisy counts over 5·Δt: its error has std σ·√2 / (5·Δt) ≈ 85 ticks/s here.
    let rate = last.unwrap().tick_rate;
    let rate_std = sigma * 2f64.sqrt() / (5.0 * dt);
    assert!((rate - 1920.0).abs() < 5.0 * rate_std, "rate {rate}");
}

#[test]
fn zero_tick_noise_reads_like_no_noise() {
    use av_sensors::GaussianNoise;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut exact = IncrementalEncoder::autodrive();
    let mut zero =
        IncrementalEncoder::autodrive().with_tick_noise(GaussianNoise::new(0.0).unwrap());
    let mut angle = 0.0;
    for _ in 0..500 {
        angle += 0.037;
        assert_eq!(
            exact.update(0.01, &angle, &mut rng),
            zero.update(0.01, &angle, &mut rng)
        );
    }
}

/// A saved encoder or feedback sensor reads back as it was; one edited out of range does not.
#[cfg(feature = "serde")]
#[test]
fn saved_sensors_are_checked_as_they_are_read_back() {
    use av_sensors::FeedbackSensor;
    let encoder = IncrementalEncoder::autodrive();
    let saved = serde_json::to_value(&encoder).unwrap();
    let back: IncrementalEncoder = serde_json::from_value(saved.clone()).unwrap();
    assert_eq!(back, encoder);
    let read = |key: &str, value: serde_json::Value| {
        let mut v = saved.clone();
        v[key] = value;
        serde_json::from_value::<IncrementalEncoder>(v)
            .unwrap_err()
            .to_string()
    };
    assert!(read("rates", serde_json::json!([])).contains("window"));
    assert!(read("next_rate", serde_json::json!(5)).contains("next_rate"));
    assert!(read("ticks_per_revolution", serde_json::json!(0.0)).contains("ticks_per_revolution"));

    let feedback = FeedbackSensor::throttle();
    let mut saved = serde_json::to_value(&feedback).unwrap();
    assert_eq!(
        serde_json::from_value::<FeedbackSensor>(saved.clone()).unwrap(),
        feedback
    );
    saved["min"] = serde_json::json!(2.0);
    let e = serde_json::from_value::<FeedbackSensor>(saved).unwrap_err();
    assert!(e.to_string().contains("feedback range"), "{e}");
}
