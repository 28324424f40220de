//! The controlled stop in lock-step (virtual time): a bed that reports DYNO_FAULT from a step
//! on is ramped down through the core — every value sent checked: pedals released with drive
//! mode READY, SAFE_STOP set-points after the last SPEED one, falling by exactly the safe
//! stop's deceleration per step, within the limits, down to 0 and held there.

use ptb_protocol::{
    status, DriveMode, DriverPedals, DynoMeasurement, DynoSetpoint, PowertrainTelemetry,
    SetpointMode,
};
use ptbd::link::inproc::InProcess;
use ptbd::link::{BedLink, LinkError};
use ptbd_integration::{bed_config, controller, cwtvc, rated_power_kw, run_lockstep, HYBRID};

/// The in-process bed, reporting DYNO_FAULT from step `fault_at` on, and what was sent to it.
struct FaultyBed {
    bed: InProcess,
    fault_at: u64,
    sent: Vec<(DriverPedals, DynoSetpoint)>,
}

impl BedLink for FaultyBed {
    fn exchange(
        &mut self,
        pedals: &DriverPedals,
        setpoint: &DynoSetpoint,
    ) -> Result<DynoMeasurement, LinkError> {
        self.sent.push((*pedals, *setpoint));
        let mut m = self.bed.exchange(pedals, setpoint)?;
        if setpoint.header.sequence_number >= self.fault_at {
            m.status |= status::DYNO_FAULT;
        }
        Ok(m)
    }

    fn telemetry(&mut self) -> Option<PowertrainTelemetry> {
        self.bed.telemetry()
    }

    fn drain_telemetry(&mut self, each: &mut dyn FnMut(PowertrainTelemetry)) {
        self.bed.drain_telemetry(each)
    }

    fn rejected_messages(&self) -> u64 {
        self.bed.rejected_messages()
    }

    fn precondition(
        &mut self,
        command: &ptb_protocol::precondition::PreconditionCommand,
    ) -> Result<ptb_protocol::precondition::BedConditions, LinkError> {
        self.bed.precondition(command)
    }
}

#[test]
fn a_dyno_fault_in_lockstep_ramps_down_value_by_value() {
    let config = bed_config(HYBRID);
    let rated = rated_power_kw(&config);
    let mut controller = controller(cwtvc(rated, Some(90.0)), rated, 0.01);
    // 2 m/s² at the shaft (final drive 3.5, tyre 0.5 m): 14 rad/s², 0.14 rad/s per 10 ms step.
    let per_step = 2.0 * controller.chassis().drivetrain().shaft_per_vehicle() * 0.01;
    let mut link = FaultyBed {
        bed: InProcess::new(bed_sim::Bed::new(&config).unwrap()),
        fault_at: 7000,
        sent: Vec::new(),
    };
    let summary = run_lockstep(&mut controller, &mut link, "inproc", "f");
    let w = summary.fault.as_ref().expect("the fault stops the run");
    assert_eq!(w.code, "bed_dyno_fault", "{w:?}");
    // The answer to step 7000 came with the flag; the next tick saw it, before completing that
    // step: 7000 steps (0-6999) done.
    assert_eq!(w.step, 7000);
    assert!(!summary.valid);
    let first = link
        .sent
        .iter()
        .position(|(_, s)| s.mode == SetpointMode::SafeStop)
        .expect("a ramp");
    let (last_pedals, last_speed) = link.sent[first - 1];
    assert_eq!(last_speed.mode, SetpointMode::Speed);
    assert_eq!(last_pedals.drive_mode, DriveMode::Drive);
    let stop: Vec<_> = link.sent[first..].to_vec();
    assert!(stop.iter().all(|(_, s)| s.mode == SetpointMode::SafeStop));
    // Sequence numbers go on after the last SPEED set-point, one per step.
    for (k, (p, s)) in stop.iter().enumerate() {
        assert_eq!(
            s.header.sequence_number,
            last_speed.header.sequence_number + 1 + k as u64
        );
        assert_eq!(
            (p.accelerator, p.brake, p.drive_mode),
            (0.0, 0.0, DriveMode::Ready)
        );
    }
    // The ramp: from within one step of the last set-point, then exactly 0.14 rad/s per step.
    let v0 = stop[0].1.speed_rad_s;
    assert!(v0 > 10.0, "moving at the fault: {v0}");
    assert!((v0 - last_speed.speed_rad_s).abs() <= 300.0 * 0.01 + 1e-9);
    for (k, (_, s)) in stop.iter().enumerate() {
        let want = (v0 - per_step * k as f64).max(0.0);
        assert!(
            (s.speed_rad_s - want).abs() < 1e-9,
            "step {k}: {} vs {want}",
            s.speed_rad_s
        );
        let accel = if want > 0.0 { -per_step / 0.01 } else { 0.0 };
        assert!(
            (s.acceleration_rad_s2 - accel).abs() < 1e-9,
            "step {k}: {s:?}"
        );
    }
    // Zero held half a second (50 steps) before the run ends.
    let zeros = stop.iter().filter(|(_, s)| s.speed_rad_s == 0.0).count();
    assert!((50..=52).contains(&zeros), "{zeros} set-points at zero");
}
