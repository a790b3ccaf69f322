//! Checkpoint gates, lap counting and start grids.
//!
//! Gates are segments across the track, wall to wall, perpendicular to the centerline at evenly
//! spaced arc lengths; gate 0 (`A`) is the start/finish line at `s = 0`. The [`LapCounter`] counts
//! gates passed **in order**: crossing the next gate forwards advances it, crossing the last gate
//! passed backwards takes it back, and every other crossing is ignored. A lap is `n` gates in order
//! ending at `A`, so driving back and forth over the line, reversing around the track or cutting
//! the infield (skipping gates) earns nothing.

use av_sensors::RayCast2d;
use nalgebra::{Point2, Vector2};

use crate::path::ClosedPath;
use crate::pose::Pose2;

/// Why checkpoints could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CheckpointError {
    /// No gates requested.
    #[error("at least one checkpoint is needed")]
    NoGates,
    /// A length parameter is out of range: `max_half_width` must be positive and finite,
    /// `margin` finite and not negative.
    #[error("{name} must be {must_be}, got {value}")]
    BadParameter {
        /// The parameter.
        name: &'static str,
        /// What it must be.
        must_be: &'static str,
        /// Its value.
        value: f64,
    },
}

/// The name of gate `index`: A..Z, then AA, AB, ... (bijective base 26).
pub fn gate_name(index: usize) -> String {
    let mut n = index + 1;
    let mut out = Vec::new();
    while n > 0 {
        n -= 1;
        out.push(b'A' + (n % 26) as u8);
        n /= 26;
    }
    out.reverse();
    String::from_utf8(out).unwrap_or_default()
}

/// A checkpoint gate: a segment across the track.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Gate {
    /// Name (A, B, ...).
    pub name: String,
    /// Arc length on the centerline, m.
    pub s: f64,
    /// Centerline point, m.
    pub center: Point2<f64>,
    /// Direction of travel (unit).
    pub tangent: Vector2<f64>,
    /// End on the right-hand wall, m.
    pub right: Point2<f64>,
    /// End on the left-hand wall, m.
    pub left: Point2<f64>,
}

/// How a motion crossed a gate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Crossing {
    /// In the direction of travel.
    Forward,
    /// Against it.
    Backward,
}

fn cross(a: Vector2<f64>, b: Vector2<f64>) -> f64 {
    a.x * b.y - a.y * b.x
}

impl Gate {
    /// Which side of the gate's line `p` is on: `true` at or past it (in the direction of travel).
    fn is_past(&self, p: Point2<f64>) -> bool {
        // The gate runs right → left, i.e. along the left normal, so points ahead have a negative
        // cross product with it.
        cross(self.left - self.right, p - self.right) <= 0.0
    }

    /// Whether the motion `from → to` crosses this gate, and which way. A point exactly on the
    /// gate counts as past it, so a motion ending on the gate and the next one starting there
    /// cross it exactly once.
    pub fn crossing(&self, from: Point2<f64>, to: Point2<f64>) -> Option<Crossing> {
        let (a, b) = (self.is_past(from), self.is_past(to));
        if a == b {
            return None;
        }
        let s = self.left - self.right;
        let (ca, cb) = (cross(s, from - self.right), cross(s, to - self.right));
        let t = if ca == cb { 0.0 } else { ca / (ca - cb) };
        let hit = from + (to - from) * t.clamp(0.0, 1.0);
        let u = (hit - self.right).dot(&s) / s.norm_squared();
        if !(0.0..=1.0).contains(&u) {
            return None;
        }
        Some(if b {
            Crossing::Forward
        } else {
            Crossing::Backward
        })
    }
}

/// Gates around a track. With the `serde` feature a saved set is checked as it is read back: at
/// least one gate, and a positive, finite lap length.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(try_from = "CheckpointsData"))]
pub struct Checkpoints {
    gates: Vec<Gate>,
    lap_length: f64,
}

/// What a saved [`Checkpoints`] holds, before its checks.
#[cfg(feature = "serde")]
#[derive(serde::Deserialize)]
struct CheckpointsData {
    gates: Vec<Gate>,
    lap_length: f64,
}

#[cfg(feature = "serde")]
impl TryFrom<CheckpointsData> for Checkpoints {
    type Error = CheckpointError;

    fn try_from(d: CheckpointsData) -> Result<Self, CheckpointError> {
        if d.gates.is_empty() {
            return Err(CheckpointError::NoGates);
        }
        if !(d.lap_length.is_finite() && d.lap_length > 0.0) {
            return Err(CheckpointError::BadParameter {
                name: "lap_length",
                must_be: "positive and finite",
                value: d.lap_length,
            });
        }
        Ok(Self {
            gates: d.gates,
            lap_length: d.lap_length,
        })
    }
}

impl Checkpoints {
    /// The default number of gates (A to S).
    pub const DEFAULT_COUNT: usize = 19;

    /// `count` gates evenly spaced by arc length from `s = 0`, each reaching from the centerline to
    /// the walls of `world` (ray casts along the normal, plus `margin` m, at most `max_half_width` m
    /// each side).
    pub fn evenly_spaced(
        path: &ClosedPath,
        count: usize,
        world: &impl RayCast2d,
        margin: f64,
        max_half_width: f64,
    ) -> Result<Self, CheckpointError> {
        let step = path.length() / count.max(1) as f64;
        let s: Vec<f64> = (0..count).map(|k| k as f64 * step).collect();
        Self::at(path, &s, world, margin, max_half_width)
    }

    /// Gates at the given arc lengths (sorted into increasing order).
    pub fn at(
        path: &ClosedPath,
        s_values: &[f64],
        world: &impl RayCast2d,
        margin: f64,
        max_half_width: f64,
    ) -> Result<Self, CheckpointError> {
        if s_values.is_empty() {
            return Err(CheckpointError::NoGates);
        }
        if !(max_half_width.is_finite() && max_half_width > 0.0) {
            return Err(CheckpointError::BadParameter {
                name: "max_half_width",
                must_be: "positive and finite",
                value: max_half_width,
            });
        }
        // A negative margin would turn a gate round where a wall is nearer than it.
        if !(margin.is_finite() && margin >= 0.0) {
            return Err(CheckpointError::BadParameter {
                name: "margin",
                must_be: "finite and not negative",
                value: margin,
            });
        }
        let mut s: Vec<f64> = s_values.iter().map(|&v| path.wrap_s(v)).collect();
        s.sort_by(f64::total_cmp);
        let gates = s
            .iter()
            .enumerate()
            .map(|(i, &s)| {
                let center = path.point_at(s);
                let tangent = path.tangent_at(s);
                let left_dir = Vector2::new(-tangent.y, tangent.x);
                let reach = |dir: Vector2<f64>| {
                    world
                        .cast_ray(center, dir, max_half_width)
                        .map_or(max_half_width, |d| (d + margin).min(max_half_width))
                };
                Gate {
                    name: gate_name(i),
                    s,
                    center,
                    tangent,
                    right: center - left_dir * reach(-left_dir),
                    left: center + left_dir * reach(left_dir),
                }
            })
            .collect();
        Ok(Self {
            gates,
            lap_length: path.length(),
        })
    }

    /// The gates in order; gate 0 is the start/finish line.
    pub fn gates(&self) -> &[Gate] {
        &self.gates
    }

    /// Number of gates.
    pub fn len(&self) -> usize {
        self.gates.len()
    }

    /// Never true: there is at least one gate.
    pub fn is_empty(&self) -> bool {
        self.gates.is_empty()
    }

    /// Length of the lap the gates were placed on, m.
    pub fn lap_length(&self) -> f64 {
        self.lap_length
    }
}

/// What a [`LapCounter::update`] observed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LapEvent {
    /// The next gate was passed forwards (its index).
    GatePassed(usize),
    /// The last gate passed was crossed backwards and no longer counts (its index).
    GateUnpassed(usize),
    /// Gate A was passed after all others in order: laps completed so far.
    LapCompleted(u32),
}

/// Counts laps by gates passed in order (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct LapCounter {
    /// Gates passed in order since the start, net of gates taken back.
    passed: u64,
}

impl LapCounter {
    /// A counter for a car behind the start line (its first crossing of A starts lap 1).
    pub fn new() -> Self {
        Self::default()
    }

    /// A counter for a car starting at arc length `s`: `s < 0` (or past the last gate) is behind
    /// the line; otherwise the gates at or before `s` count as passed.
    pub fn at_progress(checkpoints: &Checkpoints, s: f64) -> Self {
        if s < 0.0 || s >= checkpoints.lap_length {
            return Self::new();
        }
        let passed = checkpoints.gates.iter().filter(|g| g.s <= s).count() as u64;
        Self { passed }
    }

    /// Index of the next gate to pass.
    pub fn next_gate(&self, checkpoints: &Checkpoints) -> usize {
        (self.passed % checkpoints.len() as u64) as usize
    }

    /// Gates passed in order, net.
    pub fn gates_passed(&self) -> u64 {
        self.passed
    }

    /// Completed laps.
    pub fn laps(&self, checkpoints: &Checkpoints) -> u32 {
        (self.passed.saturating_sub(1) / checkpoints.len() as u64) as u32
    }

    /// Moves the car from `from` to `to` (one step; assumes it crosses at most one of the next
    /// and previous gates). Tests only those two gates.
    pub fn update(
        &mut self,
        checkpoints: &Checkpoints,
        from: Point2<f64>,
        to: Point2<f64>,
    ) -> Option<LapEvent> {
        let n = checkpoints.len() as u64;
        let next = (self.passed % n) as usize;
        if checkpoints.gates[next].crossing(from, to) == Some(Crossing::Forward) {
            let laps_before = self.laps(checkpoints);
            self.passed += 1;
            let laps = self.laps(checkpoints);
            return Some(if laps > laps_before {
                LapEvent::LapCompleted(laps)
            } else {
                LapEvent::GatePassed(next)
            });
        }
        if self.passed > 0 {
            let prev = ((self.passed - 1) % n) as usize;
            if checkpoints.gates[prev].crossing(from, to) == Some(Crossing::Backward) {
                self.passed -= 1;
                return Some(LapEvent::GateUnpassed(prev));
            }
        }
        None
    }
}

/// A start grid: cars in a staggered column behind the start line, as F1TENTH head-to-head
/// races start (one car's length of phase shift between cars, alternating sides).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct StartGrid {
    /// Arc length of the first car, m (negative: behind the line at `s = 0`).
    pub first_s: f64,
    /// Longitudinal phase shift between consecutive cars, m.
    pub spacing: f64,
    /// Lateral offset, m: car 0 on the left (`+`), car 1 on the right (`−`), and so on; 0 for a
    /// single file.
    pub lateral_offset: f64,
}

impl Default for StartGrid {
    /// Not published; chosen for the F1TENTH car (0.50 × 0.27 m) on tracks 1.2 m (Porto's narrowest)
    /// to 2.6 m wide: first car 0.5 m behind the line, 1.0 m (two car lengths) between cars,
    /// ±0.3 m from the centerline.
    fn default() -> Self {
        Self {
            first_s: -0.5,
            spacing: 1.0,
            lateral_offset: 0.3,
        }
    }
}

impl StartGrid {
    /// Arc length and lateral offset, m, of grid slot `k` (0 = pole): `first_s − k·spacing`,
    /// left of the centerline for even `k` and right for odd.
    pub fn slot(&self, k: usize) -> (f64, f64) {
        let s = self.first_s - k as f64 * self.spacing;
        let d = if k.is_multiple_of(2) {
            self.lateral_offset
        } else {
            -self.lateral_offset
        };
        (s, d)
    }

    /// Poses of `count` cars on `path`, heading along it.
    pub fn poses(&self, path: &ClosedPath, count: usize) -> Vec<Pose2> {
        (0..count)
            .map(|k| {
                let (s, d) = self.slot(k);
                path.pose_at(s, d)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names() {
        assert_eq!(gate_name(0), "A");
        assert_eq!(gate_name(18), "S");
        assert_eq!(gate_name(25), "Z");
        assert_eq!(gate_name(26), "AA");
    }

    struct Open;
    impl RayCast2d for Open {
        fn cast_ray(&self, _: Point2<f64>, _: Vector2<f64>, _: f64) -> Option<f64> {
            None
        }
    }

    fn circle() -> ClosedPath {
        ClosedPath::new(
            (0..400)
                .map(|k| {
                    let a = f64::from(k) * std::f64::consts::TAU / 400.0;
                    Point2::new(5.0 * a.cos(), 5.0 * a.sin())
                })
                .collect(),
        )
        .unwrap()
    }

    fn drive(counter: &mut LapCounter, cp: &Checkpoints, path: &ClosedPath, s: &[f64]) -> u32 {
        for w in s.windows(2) {
            counter.update(cp, path.point_at(w[0]), path.point_at(w[1]));
        }
        counter.laps(cp)
    }

    #[test]
    fn gate_parameters_out_of_range_are_named() {
        let path = circle();
        for (margin, max_half_width, name) in [
            (-0.5, 1.0, "margin"),
            (f64::NAN, 1.0, "margin"),
            (0.0, 0.0, "max_half_width"),
            (0.0, f64::INFINITY, "max_half_width"),
        ] {
            let e =
                Checkpoints::evenly_spaced(&path, 19, &Open, margin, max_half_width).unwrap_err();
            assert!(
                matches!(e, CheckpointError::BadParameter { name: n, .. } if n == name),
                "{e}"
            );
            assert!(e.to_string().starts_with(name), "{e}");
        }
        assert!(Checkpoints::evenly_spaced(&path, 19, &Open, 0.0, 1.0).is_ok());
    }

    #[test]
    fn laps_count_only_in_order() {
        let path = circle();
        let cp = Checkpoints::evenly_spaced(&path, 19, &Open, 0.0, 1.0).unwrap();
        let l = path.length();
        let forward: Vec<f64> = (0..=2100).map(|k| -0.5 + f64::from(k) * 0.05).collect();
        let mut c = LapCounter::new();
        // -0.5 to 104.5 m on a 31.4 m lap: 3 laps (A is crossed at 0, L, 2L, 3L).
        assert_eq!(drive(&mut c, &cp, &path, &forward), 3);

        // Back and forth over the line a hundred times: no lap.
        let mut c = LapCounter::new();
        let mut wiggle = Vec::new();
        for _ in 0..100 {
            wiggle.extend([-0.2, 0.2]);
        }
        assert_eq!(drive(&mut c, &cp, &path, &wiggle), 0);
        assert!(c.gates_passed() <= 1);

        // Reversing around the whole track: no lap.
        let mut c = LapCounter::new();
        let backward: Vec<f64> = (0..=1000).map(|k| 0.5 - f64::from(k) * 0.05).collect();
        assert_eq!(drive(&mut c, &cp, &path, &backward), 0);

        // Cutting across the infield from just after A to just before A: no lap.
        let mut c = LapCounter::new();
        c.update(&cp, path.point_at(-0.2), path.point_at(0.2));
        c.update(&cp, path.point_at(0.2), Point2::new(0.0, 0.0));
        c.update(&cp, Point2::new(0.0, 0.0), path.point_at(l - 0.2));
        c.update(&cp, path.point_at(l - 0.2), path.point_at(0.2));
        assert_eq!(c.laps(&cp), 0);
        assert_eq!(c.next_gate(&cp), 1);
    }

    proptest::proptest! {
        /// Whatever the driving, forwards and backwards, the count equals the gates lying between
        /// the start and where the car is now along the unwrapped track: nothing to game.
        #[test]
        fn gates_passed_is_a_function_of_position(steps in proptest::collection::vec(-0.6f64..1.0, 1..400)) {
            let path = circle();
            let cp = Checkpoints::evenly_spaced(&path, 19, &Open, 0.0, 1.0).unwrap();
            let l = path.length();
            let mut counter = LapCounter::new();
            let mut u = -0.5;
            for ds in steps {
                let next = u + ds;
                counter.update(&cp, path.point_at(u), path.point_at(next));
                u = next;
                let expected = if u < 0.0 {
                    0
                } else {
                    let laps = (u / l).floor();
                    let within = u - laps * l;
                    19 * laps as u64 + cp.gates().iter().filter(|g| g.s <= within).count() as u64
                };
                proptest::prop_assert_eq!(counter.gates_passed(), expected, "at u = {}", u);
            }
        }
    }

    #[test]
    fn grid_is_behind_the_line_and_staggered() {
        let path = circle();
        let poses = StartGrid::default().poses(&path, 4);
        for (i, p) in poses.iter().enumerate() {
            let f = path.project(p.position());
            assert!(path.delta_s(0.0, f.s) < 0.0);
            assert!((f.d.abs() - 0.3).abs() < 1e-3);
            assert_eq!(f.d > 0.0, i % 2 == 0);
        }
        // Slot 3: 0.5 m + 3 × 1.0 m behind the line, on the right.
        assert_eq!(StartGrid::default().slot(3), (-3.5, -0.3));
        let cp = Checkpoints::evenly_spaced(&path, 19, &Open, 0.0, 1.0).unwrap();
        assert_eq!(LapCounter::at_progress(&cp, 0.1).gates_passed(), 1);
        assert_eq!(LapCounter::at_progress(&cp, -0.1).gates_passed(), 0);
    }
}
