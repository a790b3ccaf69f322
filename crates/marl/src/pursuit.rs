//! A pure-pursuit driver with a friction-limited speed profile (see [`PurePursuit`]).

use av_scenario::{ClosedPath, PathError, Pose2};
use nalgebra::{Point2, Vector2};
use rand::Rng;

/// Gravity, m/s².
const G: f64 = 9.81;

/// Settings of a [`PurePursuit`] driver. Defaults are for the F1TENTH twin.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct PurePursuitConfig {
    /// Wheelbase, m (F1TENTH: 0.324, PARAMETERS.md).
    pub wheelbase: f64,
    /// Steer angle at full command, rad (F1TENTH: 0.5236 = π/6, PARAMETERS.md).
    pub max_steer: f64,
    /// Shortest lookahead, m (1.3: shorter lookaheads track Porto's tightest bend too closely for
    /// the discretised driver, whose lowest throttle holds about 2.3 m/s there; 1.15–1.5 m work).
    pub lookahead_min: f64,
    /// Longest lookahead, m (2.5).
    pub lookahead_max: f64,
    /// Lookahead per m/s of measured speed, s (0.25).
    pub lookahead_time: f64,
    /// Usable friction coefficient μ of the speed profile (0.3: well below the tire's lateral peak
    /// of 1.0, PARAMETERS.md; the all-wheel-drive twin's tires also carry drive and brake slip and
    /// the steering is rate-limited, and at 0.6 the car runs wide in Porto's tightest bend, at 0.4
    /// in Monza's 0.8 m chicane).
    pub friction: f64,
    /// Acceleration limit along the line, m/s² (4).
    pub max_accel: f64,
    /// Braking limit along the line, m/s² (4).
    pub max_brake: f64,
    /// Speed cap, m/s (8, the f1tenth_racetracks racelines' cap).
    pub max_speed: f64,
    /// Multiplies the whole profile (1; below 1 for slower, safer laps).
    pub speed_scale: f64,
    /// Speed preview, s (0): the target speed is the lowest of the profile over the next
    /// `speed_preview·v` metres of the line, so that a controller that can only brake at the
    /// tires' limit (the discretised driver of [`PursuitCommand::discretize_on_speed`]) starts
    /// braking before the corner rather than in it. 0 reads the profile at the car's place.
    pub speed_preview: f64,
    /// Throttle per m/s of speed error (0.02). The measured speed is the rear encoders': on the
    /// back-EMF drive the wheels follow the throttle almost at once (u·v_top), so the loop gain is
    /// about `speed_gain·top_speed` and must stay below 1 (0.46 here) or the loop oscillates; the
    /// tire slip then pulls the car to the wheels' speed.
    pub speed_gain: f64,
    /// Speed a throttle of 1 is taken to hold, m/s, for the feedforward (22.88, the F1TENTH drive's
    /// top speed).
    pub top_speed: f64,
    /// Resampling step of the line, m (0.1).
    pub spacing: f64,
    /// Arc length over which curvature is measured, m (0.5): Menger curvature of the points this
    /// far either side, so the cell staircase of a derived centerline does not show while a 0.8 m
    /// bend still does.
    pub curvature_window: f64,
    /// Constant lateral offset of the followed line from the given path, m, positive left (0).
    pub line_offset: f64,
    /// Sub-optimal line: in corners the line moves this far towards the outside, m, in
    /// proportion to tanh(|κ|·1 m) (0: follow the path).
    pub corner_offset: f64,
    /// Sub-optimal line: the corner offset follows the curvature this far behind, m, so the car
    /// turns in late and apexes late (0).
    pub apex_delay: f64,
    /// Standard deviation of Gaussian noise on the normalised steer of [`PurePursuit::control_noisy`] (0).
    pub steer_noise: f64,
    /// Standard deviation of Gaussian noise on the throttle of [`PurePursuit::control_noisy`] (0).
    pub throttle_noise: f64,
}

impl Default for PurePursuitConfig {
    fn default() -> Self {
        Self {
            wheelbase: 0.324,
            max_steer: std::f64::consts::FRAC_PI_6,
            lookahead_min: 1.3,
            lookahead_max: 2.5,
            lookahead_time: 0.25,
            friction: 0.3,
            max_accel: 4.0,
            max_brake: 4.0,
            max_speed: 8.0,
            speed_scale: 1.0,
            speed_preview: 0.0,
            speed_gain: 0.02,
            top_speed: 22.88,
            spacing: 0.1,
            curvature_window: 0.5,
            line_offset: 0.0,
            corner_offset: 0.0,
            apex_delay: 0.0,
            steer_noise: 0.0,
            throttle_noise: 0.0,
        }
    }
}

/// Why a [`PurePursuit`] could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PursuitError {
    /// A setting is not positive and finite (or, for offsets and noise, not finite / negative).
    #[error("pure pursuit: {name} = {value} is out of range")]
    BadSetting {
        /// The setting.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// The line is degenerate.
    #[error("pure pursuit line: {0}")]
    Path(#[from] PathError),
}

/// What the driver asks for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PursuitCommand {
    /// Normalised throttle in [−1, 1].
    pub throttle: f64,
    /// Normalised steer in [−1, 1], positive left.
    pub steer: f64,
    /// The profile's speed at the car's place on the line, m/s.
    pub target_speed: f64,
}

impl PursuitCommand {
    /// The racing action `[throttle index, steer index]` for a throttle branch of
    /// `throttle_levels` ([`RacingConfig::throttle_levels`](crate::RacingConfig), such as the
    /// paper's [`THROTTLE_LEVELS`](crate::THROTTLE_LEVELS)) and a steer branch of `steer_levels`
    /// levels (odd, at least 3; [`steer_level`](crate::steer_level)): the nearest throttle level
    /// (negative throttle maps to the lowest level; index 0 if there are no levels), and
    /// straight ahead within `deadband` of zero, else the first level at least as far over as
    /// the steer asks, on its side. With the paper's 3 levels
    /// ([`STEER_LEVELS`](crate::STEER_LEVELS)) that is the sign of the steer outside the
    /// deadband. An even count is taken as the odd one below it, as
    /// [`steer_level`](crate::steer_level) takes it, so the index stays in the branch.
    pub fn discretize(
        &self,
        throttle_levels: &[f64],
        steer_levels: usize,
        deadband: f64,
    ) -> [usize; 2] {
        let throttle = throttle_levels
            .iter()
            .enumerate()
            .min_by(|a, b| {
                (a.1 - self.throttle)
                    .abs()
                    .total_cmp(&(b.1 - self.throttle).abs())
            })
            .map_or(0, |(i, _)| i);
        [throttle, self.steer_index(steer_levels, deadband)]
    }

    /// The steer index of [`discretize`](Self::discretize): straight ahead within `deadband`,
    /// else the first level at least as far over as the steer asks, on its side.
    fn steer_index(&self, steer_levels: usize, deadband: f64) -> usize {
        let per_side = (steer_levels.max(3) - 1) / 2;
        if self.steer.is_nan() || self.steer.abs() <= deadband {
            per_side
        } else {
            // Less a rounding margin, so that a steer that is a level (`steer_level` computes
            // 0.6000000000000001 for index 8 of 11) takes that level and not the next.
            let over = (self.steer.abs().min(1.0) * per_side as f64 - 1e-9).ceil() as usize;
            let over = over.clamp(1, per_side);
            if self.steer > 0.0 {
                per_side + over
            } else {
                per_side - over
            }
        }
    }

    /// The racing action with the throttle as a speed controller on the car's speed `speed`,
    /// m/s, through the drive's back-EMF (a throttle `u` holds the wheels at about
    /// `u · drive_top_speed`, [`RacingEnv::drive_top_speed`](crate::RacingEnv::drive_top_speed)),
    /// as a driver picks a gear: while `speed` is below [`target_speed`](Self::target_speed), the
    /// lowest of `throttle_levels` above the first whose no-load speed reaches the target (the
    /// top level if none does); otherwise the highest whose no-load speed does not exceed the
    /// target (the first if none). The first level is kept for braking, so that a target below
    /// its no-load speed still accelerates the car. Without levels the throttle index is 0.
    ///
    /// With the paper's levels ([`THROTTLE_LEVELS`](crate::THROTTLE_LEVELS)) and a target below
    /// 11.44 m/s (the no-load speed of 0.5; the demonstrator's profiles stay below 8 m/s) that
    /// is a bang-bang controller: 0.5 below the target, 0.1 (which brakes towards about 2.3 m/s)
    /// above it; the top level is then never
    /// used (it accelerates no faster: at either level the wheels spin and the tires' grip sets
    /// the drive force; measured on Porto, the same lap within 0.1 %). The steer, on
    /// `steer_levels` levels, is as in [`discretize`](Self::discretize).
    ///
    /// This is how a driver with only a few throttle levels holds a speed, as a human with a
    /// keyboard does; [`discretize`](Self::discretize) instead rounds the continuous throttle to
    /// the nearest level, which on the F1TENTH drive (throttle ≈ no-load speed / 22.88 m/s) with
    /// the paper's levels is the lowest level at every speed below about 6 m/s, so that driver
    /// crawls at 2.3 m/s. `speed` should be the car's true speed: the rear encoders read the
    /// wheels', which follow the throttle and slip.
    pub fn discretize_on_speed(
        &self,
        speed: f64,
        throttle_levels: &[f64],
        drive_top_speed: f64,
        steer_levels: usize,
        deadband: f64,
    ) -> [usize; 2] {
        let steer = self.steer_index(steer_levels, deadband);
        let Some(last) = throttle_levels.len().checked_sub(1) else {
            return [0, steer];
        };
        let no_load = |i: usize| throttle_levels[i] * drive_top_speed;
        let throttle = if speed < self.target_speed {
            (1..=last)
                .find(|&i| no_load(i) >= self.target_speed)
                .unwrap_or(last)
        } else {
            (0..=last)
                .rev()
                .find(|&i| no_load(i) <= self.target_speed)
                .unwrap_or(0)
        };
        [throttle, steer]
    }
}

/// A pure-pursuit driver following a closed line (a centerline or raceline) with a
/// friction-limited speed profile: the racing study's baseline lap time and, with noise and a
/// deliberately sub-optimal line, the source of demonstration laps.
///
/// # Steering (pure pursuit, Coulter 1992)
///
/// The car (reference point: rear-axle centre, wheelbase `W`) aims at the point of the line a
/// lookahead `L_d = clamp(t_L·v, L_min, L_max)` ahead of its nearest point. With `α` the bearing of
/// that point in the car frame and `ℓ` its distance, the steer angle is
///
/// δ = atan(2·W·sin α / ℓ),
///
/// normalised by the steering limit and clamped to [−1, 1] (positive = left).
///
/// # Speed
///
/// The speed profile on the line is limited by the friction circle in corners and by the
/// acceleration and braking limits along the line:
///
/// v_max(s) = min(v_cap, √(μ·g / |κ(s)|)),
/// then backwards: v_i ≤ √(v_{i+1}² + 2·a_brake·Δs), and forwards: v_i ≤ √(v_{i−1}² + 2·a_accel·Δs),
///
/// each pass run twice round the closed loop so that it wraps. The throttle is a feedforward plus
/// a P controller on the **measured** speed,
///
/// u = v*/v_top + k_p·(v* − v̂),
///
/// clamped to [−1, 1]: the feedforward is right for a drive whose throttle sets a no-load speed
/// u·v_top (a DC motor's back-EMF), and the feedback makes it work as well on a torque-limited
/// drive with a hard top-speed cut-off (there it becomes a bang-bang speed controller whose
/// negative throttle brakes).
///
/// # Example
///
/// ```
/// use av_marl::{PurePursuit, PurePursuitConfig};
/// use av_scenario::{ClosedPath, Pose2};
/// use nalgebra::Point2;
///
/// // A circle of radius 5 m, counter-clockwise.
/// let points = (0..200)
///     .map(|k| {
///         let a = k as f64 * std::f64::consts::TAU / 200.0;
///         Point2::new(5.0 * a.cos(), 5.0 * a.sin())
///     })
///     .collect();
/// let mut driver = PurePursuit::new(&ClosedPath::new(points)?, PurePursuitConfig::default())?;
/// // On the circle, heading along it: steer left, and the corner speed is √(μ·g·r).
/// let command = driver.control(&Pose2::new(5.0, 0.0, std::f64::consts::FRAC_PI_2), 3.0);
/// assert!(command.steer > 0.0);
/// assert!((command.target_speed - (0.3f64 * 9.81 * 5.0).sqrt()).abs() < 0.1);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Debug, Clone)]
pub struct PurePursuit {
    config: PurePursuitConfig,
    line: Vec<Point2<f64>>,
    curvature: Vec<f64>,
    speed: Vec<f64>,
    spacing: f64,
    hint: Option<usize>,
}

impl PurePursuit {
    /// A driver for `path` (a centerline or raceline, in the direction of travel).
    ///
    /// # Errors
    /// [`PursuitError`] for a setting out of range or a degenerate line.
    pub fn new(path: &ClosedPath, config: PurePursuitConfig) -> Result<Self, PursuitError> {
        let c = &config;
        for (name, value) in [
            ("wheelbase", c.wheelbase),
            ("max_steer", c.max_steer),
            ("lookahead_min", c.lookahead_min),
            ("lookahead_max", c.lookahead_max),
            ("friction", c.friction),
            ("max_accel", c.max_accel),
            ("max_brake", c.max_brake),
            ("max_speed", c.max_speed),
            ("speed_scale", c.speed_scale),
            ("top_speed", c.top_speed),
            ("spacing", c.spacing),
            ("curvature_window", c.curvature_window),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(PursuitError::BadSetting { name, value });
            }
        }
        for (name, value) in [
            ("lookahead_time", c.lookahead_time),
            ("speed_gain", c.speed_gain),
            ("steer_noise", c.steer_noise),
            ("throttle_noise", c.throttle_noise),
            ("apex_delay", c.apex_delay),
            ("speed_preview", c.speed_preview),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(PursuitError::BadSetting { name, value });
            }
        }
        for (name, value) in [
            ("line_offset", c.line_offset),
            ("corner_offset", c.corner_offset),
        ] {
            if !value.is_finite() {
                return Err(PursuitError::BadSetting { name, value });
            }
        }
        if c.lookahead_max < c.lookahead_min {
            return Err(PursuitError::BadSetting {
                name: "lookahead_max",
                value: c.lookahead_max,
            });
        }
        let base = path.resampled(c.spacing)?;
        let line = if c.line_offset != 0.0 || c.corner_offset != 0.0 {
            let step = base.length() / base.len() as f64;
            let window = window_points(c.curvature_window, step);
            let kappa = curvatures(base.points(), window);
            let delay = (c.apex_delay / step).round() as usize;
            let n = base.len();
            let moved: Vec<Point2<f64>> = (0..n)
                .map(|i| {
                    let k = kappa[(i + n - delay % n) % n];
                    let d = c.line_offset - c.corner_offset * k.signum() * (k.abs()).tanh();
                    let t = base.tangent_at(base.s_at_vertex(i));
                    base.points()[i] + Vector2::new(-t.y, t.x) * d
                })
                .collect();
            ClosedPath::new(moved)?.resampled(c.spacing)?
        } else {
            base
        };
        let spacing = line.length() / line.len() as f64;
        let points = line.points().to_vec();
        let curvature = curvatures(&points, window_points(c.curvature_window, spacing));
        let speed = speed_profile(&curvature, spacing, c);
        Ok(Self {
            config,
            line: points,
            curvature,
            speed,
            spacing,
            hint: None,
        })
    }

    /// The settings.
    pub fn config(&self) -> &PurePursuitConfig {
        &self.config
    }

    /// The followed line's points (evenly spaced, closed).
    pub fn line(&self) -> &[Point2<f64>] {
        &self.line
    }

    /// The speed profile, m/s, per line point.
    pub fn speed_profile(&self) -> &[f64] {
        &self.speed
    }

    /// The curvature, 1/m, per line point (positive = left).
    pub fn curvature(&self) -> &[f64] {
        &self.curvature
    }

    /// Forgets where the car was on the line (call after teleporting it).
    pub fn reset(&mut self) {
        self.hint = None;
    }

    /// Index of the line point nearest `p`: a local search from the last one, or a global search
    /// the first time.
    fn nearest(&mut self, p: Point2<f64>) -> usize {
        let n = self.line.len();
        let dist = |i: usize| (self.line[i] - p).norm_squared();
        let best = match self.hint {
            Some(h) => {
                let reach = (3.0 / self.spacing).ceil() as usize + 2;
                let mut best = h;
                for k in 0..=2 * reach {
                    let i = (h + n + k - reach.min(n)) % n;
                    if dist(i) < dist(best) {
                        best = i;
                    }
                }
                // Lost (moved far): search globally.
                if dist(best) > 4.0 {
                    (0..n)
                        .min_by(|&a, &b| dist(a).total_cmp(&dist(b)))
                        .unwrap_or(0)
                } else {
                    best
                }
            }
            None => (0..n)
                .min_by(|&a, &b| dist(a).total_cmp(&dist(b)))
                .unwrap_or(0),
        };
        self.hint = Some(best);
        best
    }

    /// The command for a car at `pose` (rear-axle centre) whose measured forward speed is
    /// `measured_speed`, m/s.
    pub fn control(&mut self, pose: &Pose2, measured_speed: f64) -> PursuitCommand {
        let c = self.config;
        let n = self.line.len();
        let i = self.nearest(pose.position());
        let v = if measured_speed.is_finite() {
            measured_speed
        } else {
            0.0
        };
        let lookahead = (c.lookahead_time * v.max(0.0)).clamp(c.lookahead_min, c.lookahead_max);
        // Modulo the line first: a lookahead of many laps (a finite but huge setting) would
        // overflow `i + ahead`.
        let ahead = (lookahead / self.spacing).round() as usize % n;
        let target = self.line[(i + ahead) % n];
        let rel = target - pose.position();
        let (x, y) = (rel.dot(&pose.heading()), rel.dot(&pose.left()));
        let distance = (x * x + y * y).sqrt().max(1e-6);
        let alpha = y.atan2(x);
        let delta = (2.0 * c.wheelbase * alpha.sin() / distance).atan();
        let steer = (delta / c.max_steer).clamp(-1.0, 1.0);
        let preview = (c.speed_preview * v.max(0.0) / self.spacing).round() as usize;
        let target_speed = (0..=preview.min(n - 1))
            .map(|k| self.speed[(i + k) % n])
            .fold(f64::INFINITY, f64::min);
        let throttle =
            (target_speed / c.top_speed + c.speed_gain * (target_speed - v)).clamp(-1.0, 1.0);
        PursuitCommand {
            throttle,
            steer,
            target_speed,
        }
    }

    /// [`control`](Self::control) with the configured Gaussian noise on steer and throttle (then
    /// clamped to [−1, 1]).
    pub fn control_noisy<R: Rng + ?Sized>(
        &mut self,
        pose: &Pose2,
        measured_speed: f64,
        rng: &mut R,
    ) -> PursuitCommand {
        let mut command = self.control(pose, measured_speed);
        if self.config.steer_noise > 0.0 {
            command.steer =
                (command.steer + self.config.steer_noise * standard_normal(rng)).clamp(-1.0, 1.0);
        }
        if self.config.throttle_noise > 0.0 {
            command.throttle = (command.throttle
                + self.config.throttle_noise * standard_normal(rng))
            .clamp(-1.0, 1.0);
        }
        command
    }
}

/// A standard normal sample (Box–Muller).
fn standard_normal<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    let u: f64 = 1.0 - rng.random::<f64>();
    let v: f64 = rng.random::<f64>();
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

fn window_points(window: f64, spacing: f64) -> usize {
    ((window / spacing).round() as usize).max(1)
}

/// Menger curvature of points `i − w`, `i`, `i + w` (positive = left).
fn curvatures(points: &[Point2<f64>], w: usize) -> Vec<f64> {
    let n = points.len();
    let w = w.min(n.saturating_sub(1) / 2).max(1);
    (0..n)
        .map(|i| {
            let (a, b, c) = (points[(i + n - w) % n], points[i], points[(i + w) % n]);
            let (ab, bc, ca) = (b - a, c - b, a - c);
            let cross = ab.x * bc.y - ab.y * bc.x;
            let denom = ab.norm() * bc.norm() * ca.norm();
            if denom > 0.0 {
                2.0 * cross / denom
            } else {
                0.0
            }
        })
        .collect()
}

/// The friction-circle, braking- and acceleration-limited speed profile (see [`PurePursuit`]).
fn speed_profile(curvature: &[f64], ds: f64, c: &PurePursuitConfig) -> Vec<f64> {
    let n = curvature.len();
    let cap = c.max_speed * c.speed_scale;
    let mut v: Vec<f64> = curvature
        .iter()
        .map(|k| {
            let corner = if k.abs() > 1e-9 {
                (c.friction * G / k.abs()).sqrt() * c.speed_scale
            } else {
                f64::INFINITY
            };
            corner.min(cap)
        })
        .collect();
    for _ in 0..2 {
        for i in (0..n).rev() {
            let next = v[(i + 1) % n];
            v[i] = v[i].min((next * next + 2.0 * c.max_brake * ds).sqrt());
        }
    }
    for _ in 0..2 {
        for i in 0..n {
            let prev = v[(i + n - 1) % n];
            v[i] = v[i].min((prev * prev + 2.0 * c.max_accel * ds).sqrt());
        }
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::THROTTLE_LEVELS;

    fn circle(r: f64) -> ClosedPath {
        ClosedPath::new(
            (0..400)
                .map(|k| {
                    let a = f64::from(k) * std::f64::consts::TAU / 400.0;
                    Point2::new(r * a.cos(), r * a.sin())
                })
                .collect(),
        )
        .unwrap()
    }

    #[test]
    fn profile_is_friction_limited_and_continuous() {
        let d = PurePursuit::new(&circle(4.0), PurePursuitConfig::default()).unwrap();
        let expected = (0.3 * G * 4.0f64).sqrt();
        for &v in d.speed_profile() {
            assert!((v - expected).abs() < 0.05, "{v} vs {expected}");
        }
        // A stadium: straights reach higher speed, and consecutive speeds respect the limits.
        let mut pts = Vec::new();
        for k in 0..100 {
            pts.push(Point2::new(f64::from(k) * 0.2, -3.0));
        }
        for k in 0..50 {
            let a = -std::f64::consts::FRAC_PI_2 + f64::from(k) * std::f64::consts::PI / 50.0;
            pts.push(Point2::new(20.0 + 3.0 * a.cos(), 3.0 * a.sin()));
        }
        for k in 0..100 {
            pts.push(Point2::new(20.0 - f64::from(k) * 0.2, 3.0));
        }
        for k in 0..50 {
            let a = std::f64::consts::FRAC_PI_2 + f64::from(k) * std::f64::consts::PI / 50.0;
            pts.push(Point2::new(3.0 * a.cos(), 3.0 * a.sin()));
        }
        let c = PurePursuitConfig::default();
        let d = PurePursuit::new(&ClosedPath::new(pts).unwrap(), c).unwrap();
        let v = d.speed_profile();
        let max = v.iter().cloned().fold(0.0, f64::max);
        let min = v.iter().cloned().fold(f64::INFINITY, f64::min);
        assert!(max > 6.0 && min < 4.5, "{min} {max}");
        let ds = d.spacing;
        for i in 0..v.len() {
            let next = v[(i + 1) % v.len()];
            assert!(next * next - v[i] * v[i] <= 2.0 * c.max_accel * ds + 1e-9);
            assert!(v[i] * v[i] - next * next <= 2.0 * c.max_brake * ds + 1e-9);
        }
    }

    #[test]
    fn steers_towards_the_line_and_controls_speed() {
        let mut d = PurePursuit::new(&circle(5.0), PurePursuitConfig::default()).unwrap();
        // Outside the circle heading tangentially: steer left (towards the centre).
        let left = d.control(&Pose2::new(5.5, 0.0, std::f64::consts::FRAC_PI_2), 2.0);
        assert!(left.steer > 0.0);
        // Inside, heading into the circle: steer right (back out to the line).
        d.reset();
        let right = d.control(
            &Pose2::new(4.5, 0.0, std::f64::consts::FRAC_PI_2 + 0.5),
            2.0,
        );
        assert!(right.steer < 0.0);
        // Too fast: less than the feedforward; too slow: more; on target: the feedforward.
        let pose = Pose2::new(5.0, 0.0, 1.57);
        let on = d.control(&pose, 0.0).target_speed;
        let feedforward = on / 22.88;
        assert!(d.control(&pose, 10.0).throttle < feedforward);
        assert!(d.control(&pose, 0.0).throttle > feedforward);
        assert!((d.control(&pose, on).throttle - feedforward).abs() < 1e-12);
    }

    #[test]
    fn discretized_action() {
        let c = |throttle, steer| PursuitCommand {
            throttle,
            steer,
            target_speed: 0.0,
        };
        assert_eq!(c(-0.5, 0.0).discretize(&THROTTLE_LEVELS, 3, 0.1), [0, 1]);
        assert_eq!(c(0.3, 0.05).discretize(&THROTTLE_LEVELS, 3, 0.1), [0, 1]);
        assert_eq!(c(0.31, 0.5).discretize(&THROTTLE_LEVELS, 3, 0.1), [1, 2]);
        assert_eq!(c(0.9, -0.5).discretize(&THROTTLE_LEVELS, 3, 0.1), [2, 0]);
        assert_eq!(c(0.9, -0.11).discretize(&THROTTLE_LEVELS, 3, 0.1), [2, 0]);
        // The nearest of other levels.
        let fine = [0.1, 0.15, 0.2, 0.25, 0.3, 0.5, 1.0];
        assert_eq!(c(0.16, 0.0).discretize(&fine, 3, 0.1), [1, 1]);
        assert_eq!(c(0.28, 0.0).discretize(&fine, 3, 0.1), [4, 1]);
        assert_eq!(c(0.41, 0.0).discretize(&fine, 3, 0.1), [5, 1]);
        assert_eq!(c(2.0, 0.0).discretize(&fine, 3, 0.1), [6, 1]);
    }

    #[test]
    fn a_finer_steer_branch_takes_the_first_level_at_least_as_far_over() {
        let steer = |s: f64| {
            PursuitCommand {
                throttle: 0.5,
                steer: s,
                target_speed: 0.0,
            }
            .discretize(&THROTTLE_LEVELS, 5, 0.1)[1]
        };
        // Levels −1, −0.5, 0, 0.5, 1.
        assert_eq!(steer(0.05), 2);
        assert_eq!(steer(-0.1), 2);
        assert_eq!(steer(0.2), 3);
        assert_eq!(steer(0.5), 3);
        assert_eq!(steer(0.51), 4);
        assert_eq!(steer(-0.3), 1);
        assert_eq!(steer(-0.7), 0);
        assert_eq!(steer(-3.0), 0);
        assert_eq!(steer(f64::NAN), 2);
        for (index, s) in [(0, -1.0), (1, -0.5), (2, 0.0), (3, 0.5), (4, 1.0)] {
            assert_eq!(crate::steer_level(index, 5), s);
            assert_eq!(steer(s), if s == 0.0 { 2 } else { index });
        }
        assert_eq!(crate::steer_level(9, 5), 1.0);
        for (index, s) in crate::STEER_LEVELS.iter().enumerate() {
            assert_eq!(crate::steer_level(index, 3), *s);
        }
        // Every level of every accepted count is its own index, however `steer_level` rounds.
        for levels in (3..=crate::MAX_STEER_LEVELS).step_by(2) {
            for index in 0..levels {
                let command = PursuitCommand {
                    throttle: 0.5,
                    steer: crate::steer_level(index, levels),
                    target_speed: 0.0,
                };
                assert_eq!(
                    command.discretize(&THROTTLE_LEVELS, levels, 0.0)[1],
                    index,
                    "{levels} levels"
                );
            }
        }
        // An even count is the odd one below it: the index stays inside the branch.
        for s in [-1.0, -0.4, 0.0, 0.4, 1.0] {
            let command = PursuitCommand {
                throttle: 0.5,
                steer: s,
                target_speed: 0.0,
            };
            let index = command.discretize(&THROTTLE_LEVELS, 4, 0.0)[1];
            assert_eq!(index, command.discretize(&THROTTLE_LEVELS, 3, 0.0)[1]);
            assert_eq!(crate::steer_level(index, 4), crate::steer_level(index, 3));
        }
    }

    #[test]
    fn bang_bang_throttle_and_speed_preview() {
        let c = PursuitCommand {
            throttle: 0.2,
            steer: -0.5,
            target_speed: 4.0,
        };
        let paper = |speed| c.discretize_on_speed(speed, &THROTTLE_LEVELS, 22.88, 3, 0.1);
        assert_eq!(paper(3.9), [1, 0]);
        assert_eq!(paper(4.1), [0, 0]);
        // Finer levels (no-load speeds 2.29, 3.43, 4.58, 5.72 and 22.9 m/s): below the target
        // the slowest that reaches it, above it the fastest that does not exceed it.
        let fine = [0.1, 0.15, 0.2, 0.25, 1.0];
        let geared = |speed, target_speed| {
            PursuitCommand { target_speed, ..c }.discretize_on_speed(speed, &fine, 22.88, 3, 0.1)[0]
        };
        assert_eq!(geared(3.9, 4.0), 2);
        assert_eq!(geared(4.1, 4.0), 1);
        assert_eq!(geared(3.0, 3.43), 1);
        assert_eq!(geared(5.0, 8.0), 4);
        assert_eq!(geared(9.0, 8.0), 3);
        // The first level brakes: a target below its no-load speed still accelerates, above
        // it the first level brakes.
        assert_eq!(geared(1.0, 2.0), 1);
        assert_eq!(geared(2.5, 2.0), 0);
        // One level is the only choice; without levels the index is 0, as `discretize` gives.
        for speed in [0.0, 5.0, f64::NAN] {
            let one = c.discretize_on_speed(speed, &[0.3], 22.88, 3, 0.1);
            assert_eq!(one[0], 0);
            assert_eq!(c.discretize_on_speed(speed, &[], 22.88, 3, 0.1), [0, 0]);
        }
        assert_eq!(c.discretize(&[], 3, 0.1), [0, 0]);
        // The paper's levels agree with the bang-bang driver below 0.5's 11.44 m/s.
        for target_speed in [1.0, 2.3, 4.0, 8.0, 11.4] {
            let command = PursuitCommand { target_speed, ..c };
            for speed in [0.0, target_speed - 0.1, target_speed + 0.1, 15.0] {
                let expected = usize::from(speed < target_speed);
                let action = command.discretize_on_speed(speed, &THROTTLE_LEVELS, 22.88, 3, 0.1);
                assert_eq!(action[0], expected, "{speed} m/s for {target_speed} m/s");
            }
        }
        // A straight into a tight circle: with a preview the target drops before the bend.
        let mut pts: Vec<Point2<f64>> = (0..100)
            .map(|k| Point2::new(f64::from(k) * 0.2 - 20.0, -2.0))
            .collect();
        for k in 0..60 {
            let a = -std::f64::consts::FRAC_PI_2 + f64::from(k) * std::f64::consts::PI / 60.0;
            pts.push(Point2::new(2.0 * a.cos(), 2.0 * a.sin()));
        }
        for k in 0..100 {
            pts.push(Point2::new(-f64::from(k) * 0.2, 2.0));
        }
        for k in 0..60 {
            let a = std::f64::consts::FRAC_PI_2 + f64::from(k) * std::f64::consts::PI / 60.0;
            pts.push(Point2::new(-20.0 + 2.0 * a.cos(), 2.0 * a.sin()));
        }
        let path = ClosedPath::new(pts).unwrap();
        let pose = Pose2::new(-3.0, -2.0, 0.0);
        let mut plain = PurePursuit::new(&path, PurePursuitConfig::default()).unwrap();
        let mut preview = PurePursuit::new(
            &path,
            PurePursuitConfig {
                speed_preview: 1.0,
                ..PurePursuitConfig::default()
            },
        )
        .unwrap();
        let at = plain.control(&pose, 5.0).target_speed;
        let ahead = preview.control(&pose, 5.0).target_speed;
        let corner = (0.3 * G * 2.0f64).sqrt();
        assert!(ahead < at - 0.5, "{ahead} vs {at}");
        assert!(ahead >= corner - 0.1, "{ahead} vs {corner}");
    }

    #[test]
    fn offset_line_moves_outwards_in_corners() {
        let config = PurePursuitConfig {
            corner_offset: 0.3,
            ..PurePursuitConfig::default()
        };
        let d = PurePursuit::new(&circle(5.0), config).unwrap();
        // Counter-clockwise circle: the outside is farther from the centre.
        for p in d.line() {
            assert!((p.coords.norm() - (5.0 + 0.3 * (0.2f64).tanh())).abs() < 0.02);
        }
        assert!(
            PurePursuit::new(
                &circle(5.0),
                PurePursuitConfig {
                    friction: -1.0,
                    ..PurePursuitConfig::default()
                }
            )
            .is_err()
        );
    }
}
