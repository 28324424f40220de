//! An ideal powertrain for tests, benchmarks and the driver's yardstick: it delivers exactly
//! the wheel force the accelerator asks for through the driver's own vehicle model (power
//! limited, constant force below the corner speed), converted to torque at the connection.

use crate::chassis::{Connection, Drivetrain};
use crate::driver::{Pedals, VehicleModel};

/// Torque at the connection that an ideal powertrain delivers for the pedals at a speed, N·m.
pub fn shaft_torque_nm(
    model: &VehicleModel,
    drivetrain: &Drivetrain,
    pedals: Pedals,
    speed_mps: f64,
) -> f64 {
    let force_n = pedals.accelerator.clamp(0.0, 1.0) * model.max_drive_force_n(speed_mps);
    let efficiency = match drivetrain.connection {
        Connection::GearboxOutput => drivetrain.final_drive_efficiency,
        Connection::WheelHub => 1.0,
    };
    force_n / (drivetrain.shaft_per_vehicle() * efficiency)
}
