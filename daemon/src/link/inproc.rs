//! The bed linked as a library: no network, no clock.

use bed_sim::{Bed, BedInput};
use ptb_protocol::PowertrainTelemetry;

use super::{BedLink, BedReply, LinkError};
use ptbd_core::controller::Command;

/// bed-sim in the same process.
pub struct InProcess {
    bed: Bed,
    telemetry: Option<PowertrainTelemetry>,
    unread: Option<PowertrainTelemetry>,
}

impl InProcess {
    /// Wraps a bed.
    pub fn new(bed: Bed) -> Self {
        Self {
            bed,
            telemetry: None,
            unread: None,
        }
    }
}

/// The bed's input for a command.
pub fn bed_input(command: &Command) -> BedInput {
    BedInput {
        setpoint_speed_rad_s: command.setpoint_speed_rad_s,
        setpoint_acceleration_rad_s2: command.setpoint_acceleration_rad_s2,
        accelerator: command.pedals.accelerator,
        brake: command.pedals.brake,
        drive: true,
    }
}

impl BedLink for InProcess {
    fn exchange(&mut self, command: &Command, dt_s: f64) -> Result<BedReply, LinkError> {
        let out = self.bed.step(&bed_input(command), dt_s);
        self.telemetry = Some(out.telemetry.message(command.step, self.bed.time_s(), 0));
        self.unread = self.telemetry;
        Ok(BedReply {
            shaft_torque_nm: out.shaft_torque_nm,
            speed_rad_s: out.dyno_speed_rad_s,
            status: out.status,
            bed_time_s: self.bed.time_s(),
        })
    }

    fn telemetry(&mut self) -> Option<PowertrainTelemetry> {
        self.telemetry
    }

    fn drain_telemetry(&mut self, each: &mut dyn FnMut(PowertrainTelemetry)) {
        if let Some(t) = self.unread.take() {
            each(t);
        }
    }

    fn rejected_messages(&self) -> u64 {
        0
    }
}
