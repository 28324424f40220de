//! A schedule file in the plain trace layout (`time_s,speed_kmh[,gradient_percent]`, e.g.
//! `configs/cycles/cwtvc.csv`) as `ptbd` resolves it: `trace::parse`, then, without a gradient
//! column, the Minicycle gradients for a 200 kW generic vehicle; the schedule is then sampled.
#![no_main]

use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use ptbd_core::reference::ReferenceWhtc;
use ptbd_core::schedule::minicycle::{self, MinicycleOptions};
use ptbd_core::schedule::{trace, Schedule};
use ptbd_core::vehicle::GenericVehicle;

fn reference() -> &'static ReferenceWhtc {
    static REFERENCE: OnceLock<ReferenceWhtc> = OnceLock::new();
    REFERENCE.get_or_init(ReferenceWhtc::embedded)
}

fn sample(schedule: &Schedule) {
    let (t0, t1) = (schedule.start_time_s(), schedule.end_time_s());
    for t in [t0 - 1.0, t0, 0.5 * (t0 + t1), t1, t1 + 1.0] {
        let _ = schedule.target(t);
    }
    let _ = schedule.speed_range_mps(t0, t1);
    let _ = schedule.distance_m();
}

fuzz_target!(|data: &[u8]| {
    let Some(text) = ptbd_fuzz::text(data) else {
        return;
    };
    let Ok(trace) = trace::parse(text, "fuzz") else {
        return;
    };
    sample(&trace);
    if text
        .lines()
        .next()
        .unwrap_or("")
        .contains("gradient_percent")
    {
        return;
    }
    let vehicle = GenericVehicle::from_rated_power_kw(200.0).expect("200 kW is in range");
    if let Ok(solved) =
        minicycle::apply(&trace, &vehicle, reference(), &MinicycleOptions::default())
    {
        sample(&solved.schedule);
    }
});
