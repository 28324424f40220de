//! Every shipped powertrain completes the full cycle with ptbd in lock-step (in process: the
//! daemon's runner and `LoopCore` in virtual time against bed-sim as a library, 100 Hz), and
//! each reports what the issue asks of the report's vehicles: system work, the engine's share
//! of it, the storage's net energy change, the largest speed deviation and the time at full
//! accelerator (the serial bus cannot follow the motorway part above 64 km/h, report 5.6.2, and
//! runs it at full accelerator; the deviation below the band is excused there).
//!
//! The cycle is the embedded C-WTVC with Minicycle gradients (`default` when the official WHVC
//! table is not installed), 1800 s. A cold start (after a 12 h soak) of the 130 kW truck is
//! compared with its hot start.

use bed_sim::Bed;
use ptb_protocol::{DriverPedals, DynoMeasurement, DynoSetpoint, PowertrainTelemetry};
use ptbd::link::inproc::InProcess;
use ptbd::link::{BedLink, LinkError};
use ptbd_core::realtime::RealtimeOptions;
use ptbd_integration::{
    bed_config, controller, cwtvc, rated_power_kw, run_lockstep, CONVENTIONAL, HYBRID, HYBRID_BUS,
    HYBRID_TRUCK, SERIAL_BUS,
};
use ptbd_report::summary::Summary;

/// The in-process bed with the integrals of its telemetry over the run.
struct Metered {
    inner: InProcess,
    /// Positive engine work (crankshaft, net torque × speed), J.
    engine_positive_j: f64,
    /// Positive and negative e-machine (P2 machine, traction motor) work, J.
    emachine_positive_j: f64,
    emachine_negative_j: f64,
    /// Time with the accelerator at or above 0.99, s.
    full_accelerator_s: f64,
    /// Storage energy at the first and the last step, J.
    storage_first_j: Option<f64>,
    storage_last_j: f64,
    /// Highest dyno speed, rad/s.
    top_speed_rad_s: f64,
    /// Every set-point speed sent, rad/s.
    setpoints_rad_s: Vec<f64>,
    /// From this bed time on, s, the load cell reports this torque, N·m (an independent bed
    /// that reported 1e6 N·m).
    spike: Option<(f64, f64)>,
}

impl Metered {
    /// bed-sim in process behind the meter; `spike` as [`Metered::spike`].
    fn new(plant: Bed, spike: Option<(f64, f64)>) -> Self {
        Self {
            inner: InProcess::new(plant),
            engine_positive_j: 0.0,
            emachine_positive_j: 0.0,
            emachine_negative_j: 0.0,
            full_accelerator_s: 0.0,
            storage_first_j: None,
            storage_last_j: 0.0,
            top_speed_rad_s: 0.0,
            setpoints_rad_s: Vec::new(),
            spike,
        }
    }

    /// The largest change of the set-point between two steps among `steps`, rad/s.
    fn largest_step_rad_s(&self, steps: std::ops::Range<usize>) -> f64 {
        self.setpoints_rad_s[steps]
            .windows(2)
            .map(|w| (w[1] - w[0]).abs())
            .fold(0.0, f64::max)
    }
}

impl BedLink for Metered {
    fn exchange(
        &mut self,
        pedals: &DriverPedals,
        setpoint: &DynoSetpoint,
    ) -> Result<DynoMeasurement, LinkError> {
        let mut measurement = self.inner.exchange(pedals, setpoint)?;
        self.setpoints_rad_s.push(setpoint.speed_rad_s);
        if let Some((from_s, torque_nm)) = self.spike {
            if measurement.bed_time_s >= from_s {
                measurement.shaft_torque_nm = torque_nm;
            }
        }
        let dt = setpoint.hold_s;
        if pedals.accelerator >= 0.99 {
            self.full_accelerator_s += dt;
        }
        self.top_speed_rad_s = self.top_speed_rad_s.max(measurement.speed_rad_s);
        if let Some(t) = self.inner.telemetry() {
            self.engine_positive_j += (t.engine_torque_nm * t.engine_speed_rad_s).max(0.0) * dt;
            let emachine_w = t.emachine_torque_nm * t.emachine_speed_rad_s;
            self.emachine_positive_j += emachine_w.max(0.0) * dt;
            self.emachine_negative_j += (-emachine_w).max(0.0) * dt;
            if t.present & bed_sim::Telemetry::STORAGE != 0 {
                self.storage_first_j.get_or_insert(t.storage_energy_j);
                self.storage_last_j = t.storage_energy_j;
            }
        }
        Ok(measurement)
    }

    fn telemetry(&mut self) -> Option<PowertrainTelemetry> {
        self.inner.telemetry()
    }

    fn drain_telemetry(&mut self, each: &mut dyn FnMut(PowertrainTelemetry)) {
        self.inner.drain_telemetry(each);
    }

    fn rejected_messages(&self) -> u64 {
        self.inner.rejected_messages()
    }

    fn precondition(
        &mut self,
        command: &ptb_protocol::precondition::PreconditionCommand,
    ) -> Result<ptb_protocol::precondition::BedConditions, LinkError> {
        self.inner.precondition(command)
    }
}

/// The full cycle at 100 Hz against the bed of `bed_toml`, with its telemetry integrals.
fn full_cycle(name: &str, bed_toml: &str) -> (Summary, Metered) {
    full_cycle_from(name, bed_toml, |_| {})
}

/// [`full_cycle`] on a bed `prepare` has preconditioned.
fn full_cycle_from(
    name: &str,
    bed_toml: &str,
    prepare: impl FnOnce(&mut Bed),
) -> (Summary, Metered) {
    let bed = bed_config(bed_toml);
    let rated = rated_power_kw(&bed);
    let mut controller = controller(cwtvc(rated, None), rated, 0.01);
    let mut plant = Bed::new(&bed).unwrap();
    prepare(&mut plant);
    let mut link = Metered::new(plant, None);
    let a_max = RealtimeOptions::default()
        .limits_in_force(&controller)
        .unwrap()
        .limits
        .setpoint_acceleration_rad_s2();
    let summary = run_lockstep(&mut controller, &mut link, "lockstep", name);
    // The limit derived from the vehicle never clamps a clean run: its largest step (0.10 to
    // 0.16 rad/s, the shipped powertrains' gear shifts and launches) is at most half the
    // limit's 10 ms (0.61 rad/s).
    let largest = link.largest_step_rad_s(0..link.setpoints_rad_s.len());
    eprintln!(
        "{name}: largest set-point step {largest:.4} rad/s of {:.4} rad/s",
        a_max * 0.01
    );
    assert_eq!(summary.clamped_setpoints, 0, "{name}");
    assert!(largest < 0.5 * a_max * 0.01, "{name}: {largest} rad/s");
    let system_kwh = summary.system_work_kwh;
    let storage_kwh = link
        .storage_first_j
        .map(|first| (link.storage_last_j - first) / 3.6e6);
    eprintln!(
        "| {name} | {rated:.1} | {system_kwh:.2} | {:.3} | {:.1} % | {:.1} % | {} | {:.2} | {:.1} | {:.1} | {:.4} | {:.1} |",
        summary.reference_work_kwh,
        100.0 * link.engine_positive_j / 3.6e6 / system_kwh,
        100.0 * link.emachine_positive_j / 3.6e6 / system_kwh,
        storage_kwh.map_or("-".to_owned(), |kwh| format!("{kwh:+.3}")),
        summary.max_speed_deviation_kmh,
        link.full_accelerator_s,
        summary.excused_s,
        summary.speed_r2,
        link.top_speed_rad_s / 3.5 * 0.5 * 3.6,
    );
    assert_eq!(summary.steps, 180_000, "{name}: the whole cycle");
    assert!(summary.completed, "{name}");
    assert_eq!(summary.rejected_messages, 0);
    (summary, link)
}

/// A parallel or conventional powertrain follows the whole cycle within the tolerance and
/// delivers the reference work.
fn check_follows(summary: &Summary) {
    assert_eq!(summary.tolerance_violations, 0, "{:?}", summary.violations);
    assert!(summary.speed_r2 >= 0.99, "R² {}", summary.speed_r2);
    assert!(
        (summary.work_ratio - 1.0).abs() < 0.05,
        "system work {} vs reference {} kWh",
        summary.system_work_kwh,
        summary.reference_work_kwh
    );
}

/// A hybrid sustains its charge: the storage's net change is small beside the system work.
fn check_charge_sustaining(summary: &Summary, link: &Metered) {
    let first = link.storage_first_j.expect("a hybrid reports its storage");
    let change_kwh = (link.storage_last_j - first) / 3.6e6;
    assert!(
        change_kwh.abs() < 0.05 * summary.system_work_kwh,
        "storage {change_kwh} kWh of {} kWh system work",
        summary.system_work_kwh
    );
    assert!(link.emachine_negative_j > 0.0, "the e-machine recuperates");
}

#[test]
fn every_shipped_powertrain_completes_the_full_cycle() {
    eprintln!(
        "| configuration | rated kW | system work kWh | reference kWh | engine positive work / system work | e-machine positive work / system work | storage net ΔE kWh | max speed deviation km/h | full accelerator s | excused s | speed R² | top speed km/h |"
    );
    eprintln!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    let (s, link) = full_cycle("conventional", CONVENTIONAL);
    check_follows(&s);
    assert!((link.engine_positive_j / 3.6e6 / s.system_work_kwh - 1.0).abs() < 0.1);
    for (name, text) in [
        ("parallel-hybrid", HYBRID),
        ("parallel-hybrid-truck", HYBRID_TRUCK),
        ("parallel-hybrid-bus", HYBRID_BUS),
    ] {
        let (s, link) = full_cycle(name, text);
        check_follows(&s);
        check_charge_sustaining(&s, &link);
    }
    let (s, link) = full_cycle("serial-hybrid-bus", SERIAL_BUS);
    check_charge_sustaining(&s, &link);
    // It cannot follow the motorway part: at full accelerator there, at most 64 km/h, the
    // deviation excused (report 5.6.2), and less work than the reference. The driver keeps the
    // accelerator fully pressed until the bus is back in the band: no stretch outside it.
    assert_eq!(s.violations, vec![]);
    assert!(
        link.full_accelerator_s > 200.0,
        "{} s",
        link.full_accelerator_s
    );
    assert!(s.excused_s > 100.0, "{} s", s.excused_s);
    assert!(link.top_speed_rad_s / 3.5 * 0.5 * 3.6 < 64.0);
    assert!(s.work_ratio < 0.97, "{}", s.work_ratio);
}

#[test]
fn a_cold_start_burns_more_fuel_for_the_same_cycle() {
    let fuel = |link: &Metered| link.inner.bed().conditions().fuel_mass_g.unwrap();
    let (hot, hot_link) = full_cycle("parallel-hybrid-truck hot", HYBRID_TRUCK);
    let (cold, cold_link) = full_cycle_from("parallel-hybrid-truck cold", HYBRID_TRUCK, |bed| {
        // A 12 h soak (coolant τ 3 h, after-treatment τ 40 min): the cold start.
        bed.precondition(bed_sim::PreconditionCommand::Soak {
            duration_s: 12.0 * 3600.0,
        })
        .unwrap();
    });
    let cold_end = cold_link.inner.bed().conditions();
    eprintln!(
        "hot start {:.0} g ({:.1} g/kWh of system work), cold start {:.0} g ({:.1} g/kWh); the cold engine ends at {:.1} °C coolant, {:.0} °C after-treatment",
        fuel(&hot_link),
        fuel(&hot_link) / hot.system_work_kwh,
        fuel(&cold_link),
        fuel(&cold_link) / cold.system_work_kwh,
        cold_end.coolant_temperature_degc.unwrap(),
        cold_end.aftertreatment_temperature_degc.unwrap(),
    );
    check_follows(&hot);
    // The same work, with more friction while the coolant is cold, and a full load limited
    // while the after-treatment is below light-off: more fuel, a larger speed deviation (the
    // cold start may leave the tolerance briefly where the cycle asks for full power early).
    assert!((cold.system_work_kwh / hot.system_work_kwh - 1.0).abs() < 0.01);
    assert!(fuel(&cold_link) > fuel(&hot_link));
    assert!(fuel(&cold_link) / cold.system_work_kwh > fuel(&hot_link) / hot.system_work_kwh);
    assert!(cold.max_speed_deviation_kmh > hot.max_speed_deviation_kmh);
    // Warm by the end: the thermostat holds the coolant, the after-treatment is lit.
    assert_eq!(cold_end.coolant_temperature_degc, Some(88.0));
    assert!(cold_end.aftertreatment_temperature_degc.unwrap() > 220.0);
}

#[test]
fn a_torque_of_1e6_nm_moves_the_setpoint_by_the_limit_only() {
    // The 200 kW hybrid at 100 Hz; its load cell reports 1e6 N·m from 30 s (its bed time).
    let bed = bed_config(HYBRID);
    let rated = rated_power_kw(&bed);
    let mut controller = controller(cwtvc(rated, Some(40.0)), rated, 0.01);
    let a_max = RealtimeOptions::default()
        .limits_in_force(&controller)
        .unwrap()
        .limits
        .setpoint_acceleration_rad_s2();
    // 1.5 × 5.80 m/s² (full brake) × 7 rad/m = 60.9 rad/s²: 0.609 rad/s per step.
    assert!((a_max - 60.916).abs() < 1e-2, "{a_max}");
    let mut link = Metered::new(Bed::new(&bed).unwrap(), Some((30.0, 1e6)));
    let summary = run_lockstep(&mut controller, &mut link, "lockstep", "spike");
    let w = summary.fault.as_ref().expect("the torque alarm");
    assert_eq!(w.code, "limit_measured_torque", "{}", w.message);
    // The clean 30 s: 0.094 rad/s at most (9.4 rad/s², 1.3 m/s²).
    let clean = link.largest_step_rad_s(0..3000);
    assert!((0.093..0.095).contains(&clean), "{clean}");
    // From the spike on: the model's vehicle jumps by 4 m/s in a step, the set-point by the
    // limit's 10 ms, 0.609 rad/s: 6.5 times the clean run's largest step (before:
    // 300 rad/s² · 10 ms = 3.0 rad/s, 32 times).
    let spiked = link.largest_step_rad_s(2999..link.setpoints_rad_s.len());
    eprintln!(
        "clean {clean:.4} rad/s, spiked {spiked:.4} rad/s, limit {:.4} rad/s",
        a_max * 0.01
    );
    assert!((spiked - a_max * 0.01).abs() < 1e-9, "{spiked}");
    assert!(spiked < 7.0 * clean, "{spiked} vs {clean}");
    assert!(
        summary.clamped_setpoints >= 2,
        "{}",
        summary.clamped_setpoints
    );
}
