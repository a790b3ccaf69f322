//! Per-wheel inputs: what an actuator model hands to the vehicle.

/// Index of a wheel (and of its suspension corner) in every per-wheel array of this crate.
///
/// The order is front-left, front-right, rear-left, rear-right.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum WheelId {
    /// Front-left wheel, index 0.
    FrontLeft = 0,
    /// Front-right wheel, index 1.
    FrontRight = 1,
    /// Rear-left wheel, index 2.
    RearLeft = 2,
    /// Rear-right wheel, index 3.
    RearRight = 3,
}

impl WheelId {
    /// All four wheels in array order.
    pub const ALL: [WheelId; 4] = [
        WheelId::FrontLeft,
        WheelId::FrontRight,
        WheelId::RearLeft,
        WheelId::RearRight,
    ];

    /// The index of this wheel in per-wheel arrays.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// Whether the wheel is on the front axle.
    pub const fn is_front(self) -> bool {
        matches!(self, WheelId::FrontLeft | WheelId::FrontRight)
    }

    /// Whether the wheel is on the left side (y > 0).
    pub const fn is_left(self) -> bool {
        matches!(self, WheelId::FrontLeft | WheelId::RearLeft)
    }
}

/// The command to one wheel for one step.
///
/// Sign conventions: a positive drive torque accelerates the wheel in the forward rolling direction;
/// the brake torque is a magnitude (>= 0) that opposes the spin and can never reverse it; a positive
/// steer angle turns the wheel to the left (counter-clockwise seen from above, about +z).
///
/// The torque the drive puts on the wheel is `drive_torque − drive_damping·ω`: an electric motor's
/// torque falls linearly with its speed (back-EMF), and the vehicle model integrates that term
/// implicitly, so a stiff motor is as stable as a weak one.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct WheelInput {
    /// Drive torque about the wheel's axle at zero spin, N·m (positive drives forward).
    pub drive_torque: f64,
    /// Fall of the drive torque with the wheel's spin, N·m·s/rad (>= 0; negative values are
    /// treated as 0): the motor's back-EMF. 0 for a pure torque source.
    pub drive_damping: f64,
    /// Brake torque magnitude, N·m (>= 0; negative values are treated as 0).
    pub brake_torque: f64,
    /// Steer angle of the wheel about the chassis z axis, rad (positive = left).
    pub steer_angle: f64,
}

/// The command to all four wheels for one step, indexed by [`WheelId`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct VehicleInput {
    /// Per-wheel commands, in [`WheelId`] order (FL, FR, RL, RR).
    pub wheels: [WheelInput; 4],
}

impl VehicleInput {
    /// The command to one wheel.
    pub fn wheel(&self, id: WheelId) -> &WheelInput {
        &self.wheels[id.index()]
    }

    /// The mean steer angle of the two front wheels, rad: the bicycle-model steer angle that the
    /// reduced models use.
    pub fn front_steer(&self) -> f64 {
        0.5 * (self.wheels[0].steer_angle + self.wheels[1].steer_angle)
    }
}
