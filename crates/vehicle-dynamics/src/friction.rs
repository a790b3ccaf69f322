//! The two-piece cubic-spline friction curve of the paper (Unity's `WheelFrictionCurve`).

use crate::error::FrictionCurveError;

/// One cubic piece of the friction curve, in the paper's form
/// `F(S) = a + b·(S − S_k) + c·(S − S_k)² + d·(S − S_k)³` for `S` in `[S_k, S_{k+1}]`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct CubicPiece {
    /// Left knot `S_k` of the piece (slip, dimensionless).
    pub knot: f64,
    /// Right end `S_{k+1}` of the piece (slip, dimensionless).
    pub end: f64,
    /// Constant coefficient `a_k` (normalised force).
    pub a: f64,
    /// Linear coefficient `b_k` (normalised force per unit slip).
    pub b: f64,
    /// Quadratic coefficient `c_k`.
    pub c: f64,
    /// Cubic coefficient `d_k`.
    pub d: f64,
}

impl CubicPiece {
    /// `F(S) = a + b·t + c·t² + d·t³` with `t = S − S_k` (Horner form).
    #[inline]
    pub fn eval(&self, slip: f64) -> f64 {
        let t = slip - self.knot;
        self.a + t * (self.b + t * (self.c + t * self.d))
    }

    /// `F'(S) = b + 2c·t + 3d·t²` with `t = S − S_k`.
    #[inline]
    pub fn slope(&self, slip: f64) -> f64 {
        let t = slip - self.knot;
        self.b + t * (2.0 * self.c + t * 3.0 * self.d)
    }
}

/// The tire friction curve `F(S)`: normalised force (force per newton of normal load) against slip.
///
/// As the paper and Unity's `WheelFrictionCurve` describe it, the curve is a two-piece cubic spline:
///
/// * piece 0 runs from `(0, 0)` to the extremum `(S_e, F_e)`, where its slope is zero;
/// * piece 1 runs from the extremum to the asymptote `(S_a, F_a)`, where its slope is zero again;
/// * beyond `S_a` the curve is flat at `F_a`;
/// * the whole curve is multiplied by `stiffness`;
/// * the curve is odd: `F(−S) = −F(S)`, so the force always has the sign of the slip.
///
/// Piece 0 has three conditions from the description (`F(0) = 0`, `F(S_e) = F_e`, `F'(S_e) = 0`);
/// the fourth is the natural-spline end condition `F''(0) = 0`, which makes the curve linear
/// near zero slip with the well-defined initial stiffness `F'(0) = 3·F_e / (2·S_e)`:
///
/// ```text
/// piece 0: a₀ = 0,  b₀ = 3F_e/(2S_e),  c₀ = 0,             d₀ = −F_e/(2S_e³)
/// piece 1: a₁ = F_e, b₁ = 0,           c₁ = 3(F_a−F_e)/h², d₁ = −2(F_a−F_e)/h³,  h = S_a − S_e
/// ```
///
/// Piece 0 is monotone on `[0, S_e]` (`F' = b₀(1 − S²/S_e²) ≥ 0`) and piece 1 is monotone
/// between the two values, so `|F| ≤ stiffness·max(F_e, F_a)` everywhere.
///
/// ```
/// use av_vehicle_dynamics::FrictionCurve;
/// // F1TENTH longitudinal curve (AutoDRIVE sim-racing guide): extremum (0.15, 0.72), asymptote (0.25, 0.464).
/// let curve = FrictionCurve::new(0.15, 0.72, 0.25, 0.464, 1.0)?;
/// assert_eq!(curve.eval(0.0), 0.0);
/// assert!((curve.eval(0.15) - 0.72).abs() < 1e-12);
/// assert!((curve.eval(-0.15) + 0.72).abs() < 1e-12);
/// assert!((curve.eval(3.0) - 0.464).abs() < 1e-12);
/// # Ok::<(), av_vehicle_dynamics::FrictionCurveError>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(
    feature = "serde",
    serde(try_from = "FrictionCurveSpec", into = "FrictionCurveSpec")
)]
pub struct FrictionCurve {
    spec: FrictionCurveSpec,
    pieces: [CubicPiece; 2],
}

/// The five numbers that define a [`FrictionCurve`], named as in Unity's `WheelFrictionCurve`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct FrictionCurveSpec {
    /// Slip at the extremum, `S_e` (> 0).
    pub extremum_slip: f64,
    /// Normalised force at the extremum, `F_e` (>= 0).
    pub extremum_value: f64,
    /// Slip at the asymptote, `S_a` (> `S_e`).
    pub asymptote_slip: f64,
    /// Normalised force at and beyond the asymptote, `F_a` (>= 0).
    pub asymptote_value: f64,
    /// Multiplier of the whole curve (>= 0), Unity's `stiffness`.
    pub stiffness: f64,
}

impl TryFrom<FrictionCurveSpec> for FrictionCurve {
    type Error = FrictionCurveError;

    fn try_from(spec: FrictionCurveSpec) -> Result<Self, Self::Error> {
        FrictionCurve::new(
            spec.extremum_slip,
            spec.extremum_value,
            spec.asymptote_slip,
            spec.asymptote_value,
            spec.stiffness,
        )
    }
}

impl From<FrictionCurve> for FrictionCurveSpec {
    fn from(curve: FrictionCurve) -> Self {
        curve.spec
    }
}

impl FrictionCurve {
    /// Builds the curve from the extremum `(S_e, F_e)`, the asymptote `(S_a, F_a)` and the
    /// stiffness multiplier.
    ///
    /// # Errors
    /// [`FrictionCurveError`] if any value is not finite, if `S_e <= 0`, if `S_a <= S_e`, or if
    /// `F_e`, `F_a` or `stiffness` is negative.
    pub fn new(
        extremum_slip: f64,
        extremum_value: f64,
        asymptote_slip: f64,
        asymptote_value: f64,
        stiffness: f64,
    ) -> Result<Self, FrictionCurveError> {
        let named = [
            ("extremum_slip", extremum_slip),
            ("extremum_value", extremum_value),
            ("asymptote_slip", asymptote_slip),
            ("asymptote_value", asymptote_value),
            ("stiffness", stiffness),
        ];
        for (field, value) in named {
            if !value.is_finite() {
                return Err(FrictionCurveError::NotFinite { field, value });
            }
        }
        if extremum_slip <= 0.0 {
            return Err(FrictionCurveError::NonPositiveExtremumSlip { extremum_slip });
        }
        if asymptote_slip <= extremum_slip {
            return Err(FrictionCurveError::AsymptoteBeforeExtremum {
                extremum_slip,
                asymptote_slip,
            });
        }
        for (field, value) in [
            ("extremum_value", extremum_value),
            ("asymptote_value", asymptote_value),
            ("stiffness", stiffness),
        ] {
            if value < 0.0 {
                return Err(FrictionCurveError::Negative { field, value });
            }
        }
        let (se, fe, sa, fa) = (
            extremum_slip,
            extremum_value * stiffness,
            asymptote_slip,
            asymptote_value * stiffness,
        );
        let h = sa - se;
        let rise = CubicPiece {
            knot: 0.0,
            end: se,
            a: 0.0,
            b: 1.5 * fe / se,
            c: 0.0,
            d: -0.5 * fe / (se * se * se),
        };
        let fall = CubicPiece {
            knot: se,
            end: sa,
            a: fe,
            b: 0.0,
            c: 3.0 * (fa - fe) / (h * h),
            d: -2.0 * (fa - fe) / (h * h * h),
        };
        Ok(Self {
            spec: FrictionCurveSpec {
                extremum_slip,
                extremum_value,
                asymptote_slip,
                asymptote_value,
                stiffness,
            },
            pieces: [rise, fall],
        })
    }

    /// The five defining numbers.
    pub fn spec(&self) -> FrictionCurveSpec {
        self.spec
    }

    /// The two cubic pieces with the stiffness already applied, as the paper writes them:
    /// index 0 on `[0, S_e]`, index 1 on `[S_e, S_a]`. The curve for negative slip is their
    /// odd mirror image.
    pub fn pieces(&self) -> [CubicPiece; 2] {
        self.pieces
    }

    /// `F(S)`, the normalised force at `slip`, with the sign of `slip`. Never fails: a NaN slip
    /// gives NaN, an infinite slip gives `±F_a·stiffness`.
    #[inline]
    pub fn eval(&self, slip: f64) -> f64 {
        let s = slip.abs();
        let f = if s <= self.spec.extremum_slip {
            self.pieces[0].eval(s)
        } else if s < self.spec.asymptote_slip {
            self.pieces[1].eval(s)
        } else {
            self.spec.asymptote_value * self.spec.stiffness
        };
        f.copysign(slip)
    }

    /// `dF/dS` at `slip` (even in `slip`); zero beyond the asymptote.
    #[inline]
    pub fn slope(&self, slip: f64) -> f64 {
        let s = slip.abs();
        if s <= self.spec.extremum_slip {
            self.pieces[0].slope(s)
        } else if s < self.spec.asymptote_slip {
            self.pieces[1].slope(s)
        } else {
            0.0
        }
    }

    /// The secant slope `F(S)/S` (>= 0, even in `slip`), with its limit `F'(0)` at zero slip.
    ///
    /// The vehicle model treats each tire as a nonlinear damper `F = k(S)·S` with this
    /// coefficient frozen over an integration step, which is what makes the stiff tire and
    /// wheel-spin dynamics stable at large time steps.
    #[inline]
    pub fn secant_slope(&self, slip: f64) -> f64 {
        let s = slip.abs();
        if s < 1e-9 {
            self.pieces[0].b
        } else if s <= self.spec.extremum_slip {
            // F/S on piece 0 is b + d·S², exact and without cancellation.
            self.pieces[0].b + self.pieces[0].d * s * s
        } else {
            self.eval(s) / s
        }
    }

    /// The largest value `|F|` takes: `stiffness·max(F_e, F_a)`.
    pub fn peak(&self) -> f64 {
        self.spec.stiffness * self.spec.extremum_value.max(self.spec.asymptote_value)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn curve() -> FrictionCurve {
        FrictionCurve::new(0.15, 0.72, 0.25, 0.464, 1.0).unwrap()
    }

    #[test]
    fn coefficients_match_the_closed_form() {
        let [p0, p1] = curve().pieces();
        assert_relative_eq!(p0.b, 1.5 * 0.72 / 0.15);
        assert_relative_eq!(p0.d, -0.5 * 0.72 / 0.15f64.powi(3));
        assert_relative_eq!(p1.a, 0.72);
        assert_relative_eq!(p1.c, 3.0 * (0.464 - 0.72) / 0.01, epsilon = 1e-9);
        assert_eq!((p0.knot, p0.end, p1.knot, p1.end), (0.0, 0.15, 0.15, 0.25));
    }

    #[test]
    fn rejects_bad_input() {
        assert!(matches!(
            FrictionCurve::new(0.0, 1.0, 0.1, 0.5, 1.0),
            Err(FrictionCurveError::NonPositiveExtremumSlip { .. })
        ));
        assert!(matches!(
            FrictionCurve::new(0.2, 1.0, 0.2, 0.5, 1.0),
            Err(FrictionCurveError::AsymptoteBeforeExtremum { .. })
        ));
        assert!(matches!(
            FrictionCurve::new(0.1, -1.0, 0.2, 0.5, 1.0),
            Err(FrictionCurveError::Negative {
                field: "extremum_value",
                ..
            })
        ));
        assert!(matches!(
            FrictionCurve::new(0.1, 1.0, 0.2, 0.5, -0.1),
            Err(FrictionCurveError::Negative {
                field: "stiffness",
                ..
            })
        ));
        assert!(matches!(
            FrictionCurve::new(0.1, 1.0, f64::NAN, 0.5, 1.0),
            Err(FrictionCurveError::NotFinite {
                field: "asymptote_slip",
                ..
            })
        ));
        let message = FrictionCurve::new(0.3, 1.0, 0.2, 0.5, 1.0)
            .unwrap_err()
            .to_string();
        assert!(message.contains("asymptote_slip"), "{message}");
    }

    #[test]
    fn stiffness_scales_the_whole_curve() {
        let soft = FrictionCurve::new(0.15, 0.72, 0.25, 0.464, 0.5).unwrap();
        for s in [-1.0, -0.2, -0.01, 0.0, 0.05, 0.15, 0.2, 0.7] {
            assert_relative_eq!(soft.eval(s), 0.5 * curve().eval(s), epsilon = 1e-15);
        }
    }

    #[test]
    fn secant_matches_the_quotient() {
        let c = curve();
        for s in [1e-6, 0.01, 0.1, 0.15, 0.2, 0.25, 1.0, -0.3] {
            assert_relative_eq!(c.secant_slope(s), c.eval(s) / s, max_relative = 1e-9);
        }
        assert_relative_eq!(c.secant_slope(0.0), c.slope(0.0));
    }

    proptest! {
        #[test]
        fn spline_invariants(
            se in 1e-3f64..2.0,
            gap in 1e-3f64..2.0,
            fe in 0.0f64..3.0,
            fa in 0.0f64..3.0,
            k in 0.0f64..2.0,
            s in -10.0f64..10.0,
        ) {
            let sa = se + gap;
            let c = FrictionCurve::new(se, fe, sa, fa, k).unwrap();
            let tol = 1e-9 * (1.0 + fe.max(fa) * k);
            // F(0) = 0 and F(S_e) = F_e (scaled).
            prop_assert_eq!(c.eval(0.0), 0.0);
            prop_assert!((c.eval(se) - k * fe).abs() <= tol);
            // Continuity at both knots, from either side.
            let e = 1e-9 * se.min(gap);
            prop_assert!((c.eval(se - e) - c.eval(se + e)).abs() <= 1e-6 * (1.0 + k * fe));
            prop_assert!((c.eval(sa - e) - c.eval(sa + e)).abs() <= 1e-6 * (1.0 + k * fe));
            prop_assert!((c.pieces()[1].eval(sa) - k * fa).abs() <= tol);
            // Bounded, odd, force opposes/has the sign of the slip.
            prop_assert!(c.eval(s).abs() <= c.peak() + tol);
            prop_assert_eq!(c.eval(-s), -c.eval(s));
            prop_assert!(c.eval(s) * s >= 0.0);
            // Monotone on [0, S_e].
            let (s1, s2) = {
                let u = (s.abs() / 10.0) * se;
                let v = (u + 0.37 * se).min(se);
                (u.min(v), u.max(v))
            };
            prop_assert!(c.eval(s2) + tol >= c.eval(s1));
            prop_assert!(c.slope(s1) >= -tol);
            prop_assert!(c.secant_slope(s) >= 0.0);
        }
    }
}
