//! Step-steer comparison of the three vehicle models of `av-vehicle-dynamics`.
//!
//! The F1TENTH twin drives straight at 2 m/s, then the front wheels step to a fixed angle; the
//! full sprung-mass model, the f1tenth_gym single-track model and the kinematic bicycle are
//! driven by the same inputs, with a proportional speed hold. Prints the yaw rate and lateral
//! acceleration of each (peak and steady state) and writes the time series as CSV.
//!
//! `cargo run --release -p av-examples --bin step_steer -- [--speed 2.0] [--steer 0.2] [--csv out.csv]`

use std::error::Error;
use std::fmt::Write as _;

use av_vehicle_dynamics::{
    KinematicBicycle, KinematicBicycleParams, SingleTrack, SingleTrackParams, Vehicle,
    VehicleInput, VehicleModel, VehicleParams, WheelInput,
};

struct Options {
    speed: f64,
    steer: f64,
    csv: Option<String>,
}

fn parse_options() -> Result<Options, String> {
    let mut options = Options {
        speed: 2.0,
        steer: 0.2,
        csv: None,
    };
    let mut args = std::env::args().skip(1);
    while let Some(flag) = args.next() {
        let mut value = || args.next().ok_or_else(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--speed" => options.speed = parse_number(&flag, &value()?)?,
            "--steer" => options.steer = parse_number(&flag, &value()?)?,
            "--csv" => options.csv = Some(value()?),
            "--help" | "-h" => {
                return Err(
                    "usage: step_steer [--speed M_PER_S] [--steer RAD] [--csv FILE]".into(),
                );
            }
            other => return Err(format!("unknown argument `{other}` (try --help)")),
        }
    }
    if !(options.speed > 0.0 && options.speed < 20.0) {
        return Err(format!(
            "--speed must be in (0, 20) m/s, got {}",
            options.speed
        ));
    }
    if options.steer.abs() > std::f64::consts::FRAC_PI_6 {
        return Err(format!(
            "--steer must be within ±0.5236 rad, got {}",
            options.steer
        ));
    }
    Ok(options)
}

fn parse_number(flag: &str, text: &str) -> Result<f64, String> {
    text.parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| format!("{flag} expects a number, got `{text}`"))
}

/// Ackermann angles for a bicycle steer `delta` (positive left: the left wheel is inner).
fn ackermann(wheelbase: f64, track: f64, delta: f64) -> [f64; 4] {
    let t = delta.tan();
    let left = (2.0 * wheelbase * t / (2.0 * wheelbase - track * t)).atan();
    let right = (2.0 * wheelbase * t / (2.0 * wheelbase + track * t)).atan();
    [left, right, 0.0, 0.0]
}

/// Yaw rate (rad/s) and lateral acceleration in the vehicle frame (m/s²).
fn response(model: &dyn VehicleModel) -> (f64, f64) {
    let s = model.state();
    let lateral = (s.pose.rotation.inverse() * s.linear_acceleration).y;
    (s.angular_velocity.z, lateral)
}

fn main() {
    if let Err(e) = run() {
        eprintln!("step_steer: {e}");
        std::process::exit(2);
    }
}

fn run() -> Result<(), Box<dyn Error>> {
    let options = parse_options()?;
    let params = VehicleParams::f1tenth();
    let (wheelbase, track) = (params.wheelbase(), params.track_width());
    let mass = params.total_mass();
    let radius = params.wheels[0].radius;
    let mut full = Vehicle::new(params)?;
    full.set_forward_speed(options.speed);
    let mut single = SingleTrack::new(SingleTrackParams::default())?;
    single.set_forward_speed(options.speed);
    let mut kinematic = KinematicBicycle::new(KinematicBicycleParams::f1tenth())?;
    kinematic.set_forward_speed(options.speed);
    let mut models: [(&str, &mut dyn VehicleModel); 3] = [
        ("full sprung-mass", &mut full),
        ("single-track (f1tenth_gym)", &mut single),
        ("kinematic bicycle", &mut kinematic),
    ];

    let (dt, step_at, duration) = (0.01, 0.5, 4.0);
    let mut csv = String::from("time_s,model,yaw_rate_rad_s,lateral_accel_m_s2,speed_m_s\n");
    let mut peaks = [(0.0f64, 0.0f64); 3];
    let mut k = 0;
    while f64::from(k) * dt < duration {
        let t = f64::from(k) * dt;
        let steer = if t >= step_at { options.steer } else { 0.0 };
        let angles = ackermann(wheelbase, track, steer);
        for (m, (name, model)) in models.iter_mut().enumerate() {
            let speed = model.state().forward_speed();
            let torque = (options.speed - speed) * 4.0 * mass * radius;
            let input = VehicleInput {
                wheels: std::array::from_fn(|i| WheelInput {
                    drive_torque: torque / 4.0,
                    drive_damping: 0.0,
                    brake_torque: 0.0,
                    steer_angle: angles[i],
                }),
            };
            model.step(&input, dt)?;
            let (yaw_rate, lateral) = response(&**model);
            peaks[m].0 = peaks[m].0.max(yaw_rate.abs());
            peaks[m].1 = peaks[m].1.max(lateral.abs());
            writeln!(
                csv,
                "{:.2},{name},{yaw_rate:.6},{lateral:.6},{speed:.6}",
                t + dt
            )?;
        }
        k += 1;
    }

    av_examples::outln!(
        "step steer {:.3} rad at {:.2} m/s (F1TENTH), after {:.1} s:",
        options.steer,
        options.speed,
        duration - step_at
    );
    av_examples::outln!(
        "{:<28} {:>14} {:>14} {:>14} {:>14}",
        "model",
        "yaw rate",
        "peak yaw rate",
        "lateral acc",
        "peak lat acc"
    );
    let reference = response(&*models[0].1);
    for (m, (name, model)) in models.iter().enumerate() {
        let (yaw_rate, lateral) = response(&**model);
        av_examples::outln!(
            "{name:<28} {yaw_rate:>10.4} rad/s {:>8.4} rad/s {lateral:>9.4} m/s² {:>9.4} m/s²",
            peaks[m].0,
            peaks[m].1
        );
        if m > 0 {
            av_examples::outln!(
                "{:<28} {:>+13.1}% {:>29.1}%",
                "  vs full model",
                100.0 * (yaw_rate - reference.0) / reference.0,
                100.0 * (lateral - reference.1) / reference.1
            );
        }
    }
    if let Some(path) = options.csv {
        std::fs::write(&path, csv).map_err(|e| format!("cannot write {path}: {e}"))?;
        av_examples::outln!("time series written to {path}");
    }
    Ok(())
}
