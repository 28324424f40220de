//! The bed linked as a library: no network, no clock.

use bed_sim::{Bed, BedInput};
use ptb_protocol::precondition::{BedConditions, PreconditionCommand};
use ptb_protocol::{DriveMode, DriverPedals, DynoMeasurement, DynoSetpoint, PowertrainTelemetry};

use super::{BedLink, LinkError};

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

    /// The bed (its state beyond the measurements: conditions, preconditioning status).
    pub fn bed(&self) -> &Bed {
        &self.bed
    }
}

/// The bed's input for the pedals and set-point of a step.
pub fn bed_input(pedals: &DriverPedals, setpoint: &DynoSetpoint) -> BedInput {
    BedInput {
        setpoint_speed_rad_s: setpoint.speed_rad_s,
        setpoint_acceleration_rad_s2: setpoint.acceleration_rad_s2,
        accelerator: pedals.accelerator,
        brake: pedals.brake,
        drive: pedals.drive_mode == DriveMode::Drive,
    }
}

impl BedLink for InProcess {
    fn exchange(
        &mut self,
        pedals: &DriverPedals,
        setpoint: &DynoSetpoint,
    ) -> Result<DynoMeasurement, LinkError> {
        let out = self.bed.step(&bed_input(pedals, setpoint), setpoint.hold_s);
        let sequence = setpoint.header.sequence_number;
        self.telemetry =
            Some(
                out.telemetry
                    .message(sequence, self.bed.time_s(), 0, setpoint.run_id),
            );
        self.unread = self.telemetry;
        Ok(DynoMeasurement {
            header: ptb_protocol::Header::new(sequence, 0),
            setpoint_sequence: sequence,
            bed_time_s: self.bed.time_s(),
            shaft_torque_nm: out.shaft_torque_nm,
            speed_rad_s: out.dyno_speed_rad_s,
            status: out.status,
            run_id: setpoint.run_id,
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

    /// Carried out to its end in the bed's virtual time (a SOC precondition steps the bed).
    fn precondition(&mut self, command: &PreconditionCommand) -> Result<BedConditions, LinkError> {
        Ok(bed_sim::procedure::carry_out(&mut self.bed, command)?)
    }
}
