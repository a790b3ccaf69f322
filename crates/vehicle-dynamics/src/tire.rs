//! Slips, tire forces and the tire models that map one to the other.

use crate::FrictionCurve;

/// The two slips of a tire, as the paper defines them (dimensionless).
///
/// * longitudinal `S_x = (r·ω − v_x) / |v_x|`: positive when the tread moves backwards faster than
///   the ground passes (driving), negative when braking, `−1` for a locked wheel;
/// * lateral `S_y = tan(α) = v_y / |v_x|`: positive when the contact patch slides to the left.
///
/// `v_x` and `v_y` are the velocity of the contact point along the wheel's heading and its left,
/// `r·ω` the tread speed. The paper divides by `v_x`; dividing by `|v_x|` is the same when rolling
/// forward and keeps the sign meaningful in reverse. Near standstill the denominator is
/// regularised, see [`Slip::from_velocities`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Slip {
    /// Longitudinal slip ratio `S_x`.
    pub longitudinal: f64,
    /// Lateral slip `S_y = tan(α)`.
    pub lateral: f64,
}

impl Slip {
    /// The slips of a contact point moving at `v_long` (m/s, along the wheel heading) and `v_lat`
    /// (m/s, to the wheel's left) under a tread speed `tread_speed = r·ω` (m/s).
    ///
    /// Treatment of `v_x → 0`: the denominator is `max(|v_x|, v_min)`. Below `v_min` the slips grow
    /// linearly with the sliding velocity instead of diverging, so they stay finite at standstill,
    /// vanish when nothing slides (no creep, no jitter at rest) and still saturate the curve when a
    /// wheel spins up from rest (`S_x = r·ω / v_min`). `v_min` must be positive.
    #[inline]
    pub fn from_velocities(v_long: f64, v_lat: f64, tread_speed: f64, v_min: f64) -> Slip {
        let denominator = v_long.abs().max(v_min);
        Slip {
            longitudinal: (tread_speed - v_long) / denominator,
            lateral: v_lat / denominator,
        }
    }
}

/// The force of the ground on a tire at its contact point, in the wheel's frame (N).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct TireForce {
    /// Force along the wheel's heading, N (positive pushes the car forward).
    pub longitudinal: f64,
    /// Force along the wheel's left, N (positive pushes the car to the left).
    pub lateral: f64,
}

/// A tire: slips and a normal load in, contact force out.
///
/// Sign convention: the force opposes the sliding of the contact patch, so
/// `longitudinal` has the sign of `S_x` and `lateral` the opposite sign of `S_y`.
pub trait TireModel {
    /// The contact force under `slip` and a normal load `normal_load` (N, >= 0).
    fn force(&self, slip: Slip, normal_load: f64) -> TireForce;

    /// The secant stiffnesses `(F_x/S_x, −F_y/S_y)` in N per unit slip (both >= 0), with their
    /// limits at zero slip.
    ///
    /// The vehicle model writes each tire force as `k(S)·S` with `k` frozen over one step and the
    /// slip taken at the end of the step, a linearly implicit scheme that stays stable however stiff
    /// the tire. The default divides the force by the slip and falls back to a finite difference at
    /// zero slip; implementations with a closed form should override it.
    fn secant_stiffness(&self, slip: Slip, normal_load: f64) -> (f64, f64) {
        const PROBE: f64 = 1e-6;
        let sx = if slip.longitudinal.abs() < PROBE {
            PROBE
        } else {
            slip.longitudinal
        };
        let sy = if slip.lateral.abs() < PROBE {
            PROBE
        } else {
            slip.lateral
        };
        let probe = self.force(
            Slip {
                longitudinal: sx,
                lateral: sy,
            },
            normal_load,
        );
        (
            (probe.longitudinal / sx).max(0.0),
            (-probe.lateral / sy).max(0.0),
        )
    }
}

/// The paper's tire: separate longitudinal and lateral [`FrictionCurve`]s, each scaled by the
/// normal load and a friction multiplier (the ground's grip).
///
/// `F_x = μ·N·F_long(S_x)`, `F_y = −μ·N·F_lat(S_y)`, the two slips treated independently as in
/// Unity's `WheelCollider`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct SplineTire {
    /// Longitudinal (forward) friction curve.
    pub longitudinal: FrictionCurve,
    /// Lateral (sideways) friction curve.
    pub lateral: FrictionCurve,
}

impl TireModel for SplineTire {
    #[inline]
    fn force(&self, slip: Slip, normal_load: f64) -> TireForce {
        TireForce {
            longitudinal: normal_load * self.longitudinal.eval(slip.longitudinal),
            lateral: -normal_load * self.lateral.eval(slip.lateral),
        }
    }

    #[inline]
    fn secant_stiffness(&self, slip: Slip, normal_load: f64) -> (f64, f64) {
        (
            normal_load * self.longitudinal.secant_slope(slip.longitudinal),
            normal_load * self.lateral.secant_slope(slip.lateral),
        )
    }
}

/// A linear tire without saturation: `F_x = C_x·N·S_x`, `F_y = −C_y·N·S_y`. The reference
/// implementation of [`TireModel`], useful for small-slip analysis and tests.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct LinearTire {
    /// Longitudinal stiffness per newton of load, 1 per unit slip.
    pub longitudinal_stiffness: f64,
    /// Lateral (cornering) stiffness per newton of load, 1 per unit slip.
    pub lateral_stiffness: f64,
}

impl TireModel for LinearTire {
    fn force(&self, slip: Slip, normal_load: f64) -> TireForce {
        TireForce {
            longitudinal: self.longitudinal_stiffness * normal_load * slip.longitudinal,
            lateral: -self.lateral_stiffness * normal_load * slip.lateral,
        }
    }

    fn secant_stiffness(&self, _slip: Slip, normal_load: f64) -> (f64, f64) {
        (
            self.longitudinal_stiffness * normal_load,
            self.lateral_stiffness * normal_load,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn f1tenth() -> SplineTire {
        SplineTire {
            longitudinal: FrictionCurve::new(0.15, 0.72, 0.25, 0.464, 1.0).unwrap(),
            lateral: FrictionCurve::new(0.01, 1.0, 0.10, 0.5, 1.0).unwrap(),
        }
    }

    #[test]
    fn slips_follow_the_paper() {
        let s = Slip::from_velocities(2.0, 0.1, 2.2, 0.1);
        assert_relative_eq!(s.longitudinal, 0.1);
        assert_relative_eq!(s.lateral, 0.05);
        // Locked wheel, reversing.
        let s = Slip::from_velocities(-1.0, 0.0, 0.0, 0.1);
        assert_relative_eq!(s.longitudinal, 1.0);
        // Standstill: finite and zero.
        let s = Slip::from_velocities(0.0, 0.0, 0.0, 0.1);
        assert_eq!((s.longitudinal, s.lateral), (0.0, 0.0));
    }

    #[test]
    fn forces_oppose_sliding_and_scale_with_load() {
        let tire = f1tenth();
        let s = Slip {
            longitudinal: 0.15,
            lateral: 0.01,
        };
        let f = tire.force(s, 10.0);
        assert_relative_eq!(f.longitudinal, 7.2, epsilon = 1e-12);
        assert_relative_eq!(f.lateral, -10.0, epsilon = 1e-12);
        let f2 = tire.force(s, 20.0);
        assert_relative_eq!(f2.longitudinal, 2.0 * f.longitudinal);
    }

    #[test]
    fn default_secant_agrees_with_the_closed_form() {
        struct ViaDefault(SplineTire);
        impl TireModel for ViaDefault {
            fn force(&self, slip: Slip, load: f64) -> TireForce {
                self.0.force(slip, load)
            }
        }
        let tire = f1tenth();
        for s in [
            Slip {
                longitudinal: 0.0,
                lateral: 0.0,
            },
            Slip {
                longitudinal: 0.3,
                lateral: -0.05,
            },
        ] {
            let (a, b) = tire.secant_stiffness(s, 5.0);
            let (c, d) = ViaDefault(tire).secant_stiffness(s, 5.0);
            assert_relative_eq!(a, c, max_relative = 1e-6);
            assert_relative_eq!(b, d, max_relative = 1e-6);
        }
    }
}
