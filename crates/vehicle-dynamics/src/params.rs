//! Parameter sets of the full model and the presets of the two digital twins.

use nalgebra::Vector3;

use crate::error::{ParamsError, check};
use crate::{FrictionCurve, SplineTire};

/// Standard gravity, m/s².
pub const STANDARD_GRAVITY: f64 = 9.80665;

/// One sprung mass `^iM` at `^iX`, a corner of the chassis in the paper's model.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct SprungMass {
    /// Mass `^iM`, kg (> 0).
    pub mass: f64,
    /// Position `^iX` in the vehicle frame (origin at the rear-axle centre, x forward, y left, z up), m.
    pub position: Vector3<f64>,
}

/// The spring-damper between a corner of the chassis and its wheel.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct SuspensionParams {
    /// Spring stiffness `^iK`, N/m (> 0).
    pub stiffness: f64,
    /// Damper coefficient `^iB`, N·s/m (>= 0).
    pub damping: f64,
    /// Free length of the spring, m: the suspension length at which the spring force is zero.
    /// The suspension length is the distance from the hardpoint down to the wheel centre along
    /// the chassis' −z axis.
    pub rest_length: f64,
    /// Shortest suspension length (bump stop), m (> 0).
    pub min_length: f64,
    /// Longest suspension length (droop limit), m (> `min_length`).
    pub max_length: f64,
}

/// One wheel: its mount, its rigid body and its tire.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct WheelParams {
    /// Suspension hardpoint in the vehicle frame, m; the wheel centre hangs below it along −z.
    pub hardpoint: Vector3<f64>,
    /// Wheel radius `r_w`, m (> 0).
    pub radius: f64,
    /// Unsprung mass `^im` of the wheel, kg (> 0); its spin inertia is `½·m_w·r_w²`.
    pub mass: f64,
    /// The suspension of this corner.
    pub suspension: SuspensionParams,
    /// The tire's friction curves.
    pub tire: SplineTire,
}

impl WheelParams {
    /// Spin inertia of the wheel about its axle, `I_w = ½·m_w·r_w²` (a solid disc), kg·m².
    pub fn spin_inertia(&self) -> f64 {
        0.5 * self.mass * self.radius * self.radius
    }
}

/// Settings of the integrator (see the crate documentation for the scheme).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct IntegratorParams {
    /// Longest internal substep, s (>= 1e-6). A call to `step(dt)` takes `ceil(dt / max_substep)`
    /// equal substeps, at most [`MAX_SUBSTEPS`](crate::MAX_SUBSTEPS).
    pub max_substep: f64,
    /// Speed `v_min` below which the slip denominator `max(|v_x|, v_min)` stops shrinking, m/s (> 0).
    pub min_slip_speed: f64,
}

impl Default for IntegratorParams {
    /// 5 ms substeps (two per 100 Hz step) and `v_min = 0.1 m/s`.
    fn default() -> Self {
        Self {
            max_substep: 0.005,
            min_slip_speed: 0.1,
        }
    }
}

/// Every parameter of the full vehicle model, in SI units, in the vehicle frame (origin at the
/// rear-axle centre at wheel-centre height, x forward, y left, z up).
///
/// Build one from a preset ([`VehicleParams::f1tenth`], [`VehicleParams::nigel`]), edit fields,
/// or deserialize one from TOML or JSON (feature `serde`); [`VehicleParams::validate`] (called by
/// the vehicle's constructor) names the first field that is out of range.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct VehicleParams {
    /// The sprung masses `^iM` at `^iX`, one per corner in [`WheelId`](crate::WheelId) order.
    /// The chassis is one rigid body with `M = Σ ^iM` and `X_COM = Σ ^iM·^iX / Σ ^iM`.
    pub sprung_masses: [SprungMass; 4],
    /// Principal moments of inertia of the sprung body about its centre of mass, along the
    /// vehicle axes (roll, pitch, yaw), kg·m² (each > 0). The wheels add their own yaw inertia as
    /// point masses at their hardpoints ([`VehicleParams::yaw_inertia`] is the sum).
    pub inertia: Vector3<f64>,
    /// The wheels in [`WheelId`](crate::WheelId) order.
    pub wheels: [WheelParams; 4],
    /// Linear drag rate, 1/s (>= 0): a force `−M·c·v` on the chassis (Unity's `Rigidbody.drag`).
    pub linear_drag: f64,
    /// Angular drag rate, 1/s (>= 0): a torque `−I·c·ω` (Unity's `Rigidbody.angularDrag`).
    pub angular_drag: f64,
    /// Gravitational acceleration, m/s² (>= 0), along world −z.
    pub gravity: f64,
    /// Integrator settings.
    pub integrator: IntegratorParams,
}

fn corner_positions(wheelbase: f64, track: f64, z: f64) -> [Vector3<f64>; 4] {
    let y = 0.5 * track;
    [
        Vector3::new(wheelbase, y, z),
        Vector3::new(wheelbase, -y, z),
        Vector3::new(0.0, y, z),
        Vector3::new(0.0, -y, z),
    ]
}

/// Splits a sprung mass over the four corners so that `Σ ^iM·^iX / Σ ^iM` is the given centre of
/// mass (on the centreline), and sets each spring's free length so that, settled, every wheel
/// centre sits at vehicle-frame height 0 with the suspension at `ride_length`.
struct TwinGeometry {
    sprung_mass: f64,
    com: Vector3<f64>,
    wheelbase: f64,
    track: f64,
    ride_length: f64,
    gravity: f64,
}

impl TwinGeometry {
    fn sprung_masses(&self) -> [SprungMass; 4] {
        let front_share = self.com.x / self.wheelbase;
        let corners = corner_positions(self.wheelbase, self.track, self.com.z);
        let mut out = [SprungMass {
            mass: 0.0,
            position: Vector3::zeros(),
        }; 4];
        for (i, position) in corners.into_iter().enumerate() {
            let share = if i < 2 {
                front_share
            } else {
                1.0 - front_share
            };
            out[i] = SprungMass {
                mass: 0.5 * share * self.sprung_mass,
                position,
            };
        }
        out
    }

    /// Spring free length that carries a corner mass at the ride length.
    fn rest_length(&self, corner_mass: f64, stiffness: f64) -> f64 {
        self.ride_length + corner_mass * self.gravity / stiffness
    }
}

impl VehicleParams {
    /// The F1TENTH digital twin (AutoDRIVE sim-racing guide, 2024; `PARAMETERS.md`).
    ///
    /// | value | source |
    /// |---|---|
    /// | sprung 3.470 kg, unsprung 0.436 kg (0.109 kg per wheel) | guide |
    /// | COM (0.15532, 0, 0.01434) m from the rear-axle centre | guide |
    /// | wheelbase 0.3240 m, track 0.2360 m, wheel radius 0.0590 m | guide (it also lists the front wheels at x = 0.33 m; we use the wheelbase so the Ackermann geometry is exact) |
    /// | spring 500 N/m, damper 100 N·s/m | guide |
    /// | longitudinal curve extremum (0.15, 0.72), asymptote (0.25, 0.464) | guide |
    /// | lateral curve extremum (0.01, 1.00), asymptote (0.10, 0.50) | guide |
    /// | yaw inertia 0.04712 kg·m² (whole car, [`VehicleParams::yaw_inertia`]) | f1tenth_gym's identified `I`; the sprung body gets it less the wheels' `m·(x² + y²)` about the COM (0.0175), so 0.0296 |
    /// | roll and pitch inertia 0.0121, 0.0379 kg·m² | the whole-car yaw inertia scaled by a 0.50 × 0.27 × 0.10 m box's ratios (assumed; kept when the yaw inertia was fixed, so the sprung pitch now exceeds the sprung yaw, which no flat box's would) |
    /// | ride length 0.04 m, travel 0.02–`rest_length` m | assumed (not published) |
    /// | drags 0.05 1/s | Unity's default `angularDrag` (assumed for both) |
    pub fn f1tenth() -> Self {
        let geometry = TwinGeometry {
            sprung_mass: 3.470,
            com: Vector3::new(0.15532, 0.0, 0.01434),
            wheelbase: 0.3240,
            track: 0.2360,
            ride_length: 0.04,
            gravity: STANDARD_GRAVITY,
        };
        let tire = SplineTire {
            longitudinal: FrictionCurve::new(0.15, 0.72, 0.25, 0.464, 1.0)
                .expect("the F1TENTH longitudinal curve is valid"),
            lateral: FrictionCurve::new(0.01, 1.00, 0.10, 0.50, 1.0)
                .expect("the F1TENTH lateral curve is valid"),
        };
        let body = InertiaBox {
            whole_car_yaw: 0.04712,
            size: Vector3::new(0.50, 0.27, 0.10),
        };
        Self::twin(&geometry, 0.0590, 0.436 / 4.0, (500.0, 100.0), tire, &body)
    }

    /// The Nigel digital twin (1:14 scale; AutoDRIVE scripts and system identification,
    /// `PARAMETERS.md`).
    ///
    /// | value | source |
    /// |---|---|
    /// | total mass 2.68 kg, l_f 0.06226 m, l_r 0.07929 m, yaw inertia 0.01944 kg·m² (whole car) | sys-id; the sprung body gets the yaw inertia less the wheels' 0.0022, so 0.0173 |
    /// | wheelbase 0.1415 m, track 0.153 m, wheel radius 0.0325 m | AutoDRIVE scripts |
    /// | μ 0.4 (curve peaks), cornering stiffness 22.48 N/rad per axle | sys-id |
    /// | lateral extremum slip 0.35: `F'(0) = 1.5·F_e/S_e` equals 22.48 N/rad over the static axle load 13.1 N | derived |
    /// | unsprung 0.05 kg per wheel, COM height 0.02 m | assumed (not published) |
    /// | spring 360 N/m, damper 72 N·s/m: F1TENTH's natural frequency and damping ratio | assumed (not published) |
    /// | curve shapes other than the peaks, ride length 0.03 m | assumed (not published) |
    pub fn nigel() -> Self {
        let unsprung = 0.05;
        let geometry = TwinGeometry {
            sprung_mass: 2.68 - 4.0 * unsprung,
            com: Vector3::new(0.07929, 0.0, 0.02),
            wheelbase: 0.1415,
            track: 0.153,
            ride_length: 0.03,
            gravity: STANDARD_GRAVITY,
        };
        let mu = 0.4;
        let tire = SplineTire {
            longitudinal: FrictionCurve::new(0.15, mu, 0.25, mu * 0.464 / 0.72, 1.0)
                .expect("the Nigel longitudinal curve is valid"),
            lateral: FrictionCurve::new(0.35, mu, 0.70, 0.75 * mu, 1.0)
                .expect("the Nigel lateral curve is valid"),
        };
        Self::twin(
            &geometry,
            0.0325,
            unsprung,
            (360.0, 72.0),
            tire,
            &InertiaBox {
                whole_car_yaw: 0.01944,
                size: Vector3::new(0.31847, 0.175, 0.10),
            },
        )
    }

    fn twin(
        geometry: &TwinGeometry,
        wheel_radius: f64,
        wheel_mass: f64,
        (stiffness, damping): (f64, f64),
        tire: SplineTire,
        body: &InertiaBox,
    ) -> Self {
        let sprung_masses = geometry.sprung_masses();
        let hardpoints = corner_positions(geometry.wheelbase, geometry.track, geometry.ride_length);
        let wheels = std::array::from_fn(|i| WheelParams {
            hardpoint: hardpoints[i],
            radius: wheel_radius,
            mass: wheel_mass,
            suspension: {
                let rest_length = geometry.rest_length(sprung_masses[i].mass, stiffness);
                SuspensionParams {
                    stiffness,
                    damping,
                    rest_length,
                    min_length: geometry.ride_length - 0.02,
                    max_length: rest_length,
                }
            },
            tire,
        });
        let mut params = Self {
            sprung_masses,
            inertia: Vector3::zeros(),
            wheels,
            linear_drag: 0.05,
            angular_drag: 0.05,
            gravity: geometry.gravity,
            integrator: IntegratorParams::default(),
        };
        // The identified yaw inertia is the whole car's, wheels included; the model adds the
        // wheels' share itself, so the sprung body carries the rest.
        params.inertia = body.sprung_inertia(params.wheel_yaw_inertia());
        params
    }

    /// The wheels' yaw inertia about the sprung centre of mass, as point masses at their
    /// hardpoints: `Σ ^im·(x_i² + y_i²)`, with `(x_i, y_i)` measured from `X_COM`, kg·m².
    pub fn wheel_yaw_inertia(&self) -> f64 {
        let com = self.center_of_mass();
        self.wheels
            .iter()
            .map(|w| {
                let d = w.hardpoint - com;
                w.mass * (d.x * d.x + d.y * d.y)
            })
            .sum()
    }

    /// The yaw inertia the car turns with: the sprung body's `inertia.z` plus
    /// [`wheel_yaw_inertia`](Self::wheel_yaw_inertia), kg·m². For the presets this is the
    /// identified whole-car value (0.04712 for the F1TENTH, 0.01944 for Nigel).
    pub fn yaw_inertia(&self) -> f64 {
        self.inertia.z + self.wheel_yaw_inertia()
    }

    /// Total sprung mass `M = Σ ^iM`, kg.
    pub fn sprung_mass(&self) -> f64 {
        self.sprung_masses.iter().map(|m| m.mass).sum()
    }

    /// Total mass of the vehicle, sprung and unsprung, kg.
    pub fn total_mass(&self) -> f64 {
        self.sprung_mass() + self.wheels.iter().map(|w| w.mass).sum::<f64>()
    }

    /// Centre of mass of the sprung body, `X_COM = Σ ^iM·^iX / Σ ^iM`, in the vehicle frame, m.
    pub fn center_of_mass(&self) -> Vector3<f64> {
        let weighted: Vector3<f64> = self.sprung_masses.iter().map(|m| m.position * m.mass).sum();
        weighted / self.sprung_mass()
    }

    /// Wheelbase: distance along x between the front and rear hardpoints, m.
    pub fn wheelbase(&self) -> f64 {
        0.5 * (self.wheels[0].hardpoint.x + self.wheels[1].hardpoint.x)
            - 0.5 * (self.wheels[2].hardpoint.x + self.wheels[3].hardpoint.x)
    }

    /// Front track width: distance along y between the front hardpoints, m.
    pub fn track_width(&self) -> f64 {
        self.wheels[0].hardpoint.y - self.wheels[1].hardpoint.y
    }

    /// Checks every value and names the first one out of range.
    ///
    /// # Errors
    /// [`ParamsError`] naming the field, its value and what it must satisfy.
    pub fn validate(&self) -> Result<(), ParamsError> {
        for (i, m) in self.sprung_masses.iter().enumerate() {
            check(
                || format!("sprung_masses[{i}].mass"),
                m.mass,
                m.mass > 0.0,
                "must be > 0 kg",
            )?;
            for k in 0..3 {
                let v = m.position[k];
                check(
                    || format!("sprung_masses[{i}].position[{k}]"),
                    v,
                    true,
                    "must be finite",
                )?;
            }
        }
        for k in 0..3 {
            let v = self.inertia[k];
            check(|| format!("inertia[{k}]"), v, v > 0.0, "must be > 0 kg·m²")?;
        }
        for (i, w) in self.wheels.iter().enumerate() {
            for k in 0..3 {
                let v = w.hardpoint[k];
                check(
                    || format!("wheels[{i}].hardpoint[{k}]"),
                    v,
                    true,
                    "must be finite",
                )?;
            }
            check(
                || format!("wheels[{i}].radius"),
                w.radius,
                w.radius > 0.0,
                "must be > 0 m",
            )?;
            check(
                || format!("wheels[{i}].mass"),
                w.mass,
                w.mass > 0.0,
                "must be > 0 kg",
            )?;
            let s = &w.suspension;
            check(
                || format!("wheels[{i}].suspension.stiffness"),
                s.stiffness,
                s.stiffness > 0.0,
                "must be > 0 N/m",
            )?;
            check(
                || format!("wheels[{i}].suspension.damping"),
                s.damping,
                s.damping >= 0.0,
                "must be >= 0 N·s/m",
            )?;
            check(
                || format!("wheels[{i}].suspension.rest_length"),
                s.rest_length,
                s.rest_length > 0.0,
                "must be > 0 m",
            )?;
            check(
                || format!("wheels[{i}].suspension.min_length"),
                s.min_length,
                s.min_length > 0.0,
                "must be > 0 m",
            )?;
            check(
                || format!("wheels[{i}].suspension.max_length"),
                s.max_length,
                s.max_length > s.min_length,
                "must be > min_length",
            )?;
        }
        let scalars = [
            (
                "linear_drag",
                self.linear_drag,
                self.linear_drag >= 0.0,
                "must be >= 0 1/s",
            ),
            (
                "angular_drag",
                self.angular_drag,
                self.angular_drag >= 0.0,
                "must be >= 0 1/s",
            ),
            (
                "gravity",
                self.gravity,
                self.gravity >= 0.0,
                "must be >= 0 m/s²",
            ),
            (
                "integrator.max_substep",
                self.integrator.max_substep,
                // The constructor's settling runs 3 s in substeps of at most this.
                self.integrator.max_substep >= 1e-6,
                "must be >= 1e-6 s",
            ),
            (
                "integrator.min_slip_speed",
                self.integrator.min_slip_speed,
                self.integrator.min_slip_speed > 0.0,
                "must be > 0 m/s",
            ),
        ];
        for (field, value, ok, requirement) in scalars {
            check(|| field.to_string(), value, ok, requirement)?;
        }
        Ok(())
    }
}

/// A preset's inertia: the identified whole-car yaw inertia and the size of the uniform box whose
/// ratios give the sprung body's roll and pitch.
struct InertiaBox {
    /// Yaw inertia of the whole car, wheels included, kg·m².
    whole_car_yaw: f64,
    /// Box length, width and height, m.
    size: Vector3<f64>,
}

impl InertiaBox {
    /// The sprung body's roll, pitch and yaw inertia: roll and pitch those of a uniform box with
    /// the whole car's yaw inertia, yaw the whole car's less the wheels' share.
    fn sprung_inertia(&self, wheel_yaw: f64) -> Vector3<f64> {
        let [l2, w2, h2] = [0, 1, 2].map(|k| self.size[k] * self.size[k]);
        let scale = self.whole_car_yaw / (l2 + w2);
        Vector3::new(
            scale * (w2 + h2),
            scale * (l2 + h2),
            self.whole_car_yaw - wheel_yaw,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn presets_are_valid_and_match_the_published_figures() {
        let f = VehicleParams::f1tenth();
        f.validate().unwrap();
        assert_relative_eq!(f.sprung_mass(), 3.470, epsilon = 1e-12);
        assert_relative_eq!(f.total_mass(), 3.906, epsilon = 1e-12);
        let com = f.center_of_mass();
        assert_relative_eq!(com.x, 0.15532, epsilon = 1e-12);
        assert_relative_eq!(com.z, 0.01434, epsilon = 1e-12);
        assert_relative_eq!(f.wheelbase(), 0.3240, epsilon = 1e-12);
        assert_relative_eq!(f.track_width(), 0.2360, epsilon = 1e-12);
        let n = VehicleParams::nigel();
        n.validate().unwrap();
        assert_relative_eq!(n.total_mass(), 2.68, epsilon = 1e-12);
        assert_relative_eq!(n.center_of_mass().x, 0.07929, epsilon = 1e-12);
    }

    #[test]
    fn presets_turn_with_the_identified_whole_car_yaw_inertia() {
        // f1tenth_gym's I and the Nigel sys-id's are the whole car's (PARAMETERS.md).
        for (params, identified) in [
            (VehicleParams::f1tenth(), 0.04712),
            (VehicleParams::nigel(), 0.01944),
        ] {
            assert_relative_eq!(params.yaw_inertia(), identified, epsilon = 1e-12);
            assert!(params.wheel_yaw_inertia() > 0.0);
            assert!(params.inertia.z < identified);
        }
        let f = VehicleParams::f1tenth();
        assert_relative_eq!(f.wheel_yaw_inertia(), 0.0175, epsilon = 1e-4);
        // Roll and pitch are a 0.50 × 0.27 × 0.10 m box's with the whole car's yaw inertia:
        // yaw · (w² + h²) / (l² + w²) and yaw · (l² + h²) / (l² + w²).
        let (l2, w2, h2) = (0.25, 0.0729, 0.01);
        assert_relative_eq!(
            f.inertia.x,
            0.04712 * (w2 + h2) / (l2 + w2),
            epsilon = 1e-12
        );
        assert_relative_eq!(
            f.inertia.y,
            0.04712 * (l2 + h2) / (l2 + w2),
            epsilon = 1e-12
        );
    }

    #[test]
    fn validation_names_the_field() {
        let mut p = VehicleParams::f1tenth();
        p.sprung_masses[1].mass = -1.0;
        let err = p.validate().unwrap_err();
        assert!(err.to_string().contains("sprung_masses[1].mass"), "{err}");
        let mut p = VehicleParams::f1tenth();
        p.wheels[3].suspension.max_length = 0.0;
        assert!(
            p.validate()
                .unwrap_err()
                .to_string()
                .contains("wheels[3].suspension.max_length")
        );
        let mut p = VehicleParams::nigel();
        p.integrator.max_substep = f64::NAN;
        assert!(
            p.validate()
                .unwrap_err()
                .to_string()
                .contains("max_substep")
        );
    }
}
