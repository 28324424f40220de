//! The page's data: a [`Fleet`] as JSON, each value either a number or `{"missing": reason}`
//! (the same reasons as the terminal's), the speed trace thinned to at most [`TRACE_POINTS`].

use std::path::{Path, PathBuf};

use serde_json::{json, Value};

use crate::monitor::{BedView, Fleet, Shown};

/// Points of the 60 s trace the page gets (every n-th of the daemon's views).
pub const TRACE_POINTS: usize = 300;

/// A number, or why it is missing.
fn shown(v: Shown<f64>) -> Value {
    match v {
        Ok(x) => json!(x),
        Err(why) => json!({ "missing": why.to_string() }),
    }
}

/// The run's `report.html`, when the run's directory is on this host.
pub fn report_of(bed: &BedView) -> Option<PathBuf> {
    let dir = &bed.status.as_ref()?.last_result.as_ref()?.directory;
    let path = Path::new(dir).join("report.html");
    path.is_file().then_some(path)
}

fn bed_json(id: &str, bed: &BedView, now_s: f64) -> Value {
    let view = bed.view();
    let status = bed.status.as_ref();
    let loaded = status.and_then(|s| s.loaded.as_ref());
    let of = |f: fn(&ptb_protocol::DaemonView) -> f64| shown(view.map(f));
    let step = bed.trace.len().div_ceil(TRACE_POINTS).max(1);
    let trace: Vec<[f64; 3]> = bed
        .trace
        .iter()
        .step_by(step)
        .map(|&(t, target, actual)| [t, target, actual])
        .collect();
    let work = view.map(|v| v.system_work_j / 3.6e6);
    let reference = bed.reference_work_so_far_kwh();
    let ratio = match (&work, &reference) {
        (Ok(w), Ok(r)) if *r > 0.0 => Ok(w / r),
        (Err(e), _) | (_, Err(e)) => Err(*e),
        _ => Err(crate::monitor::Missing::NoReferenceYet),
    };
    let last = status.and_then(|s| s.last_result.as_ref()).map(|r| {
        json!({
            "run_id": r.run_id,
            "state": r.state,
            "valid": r.valid,
            "completed": r.completed,
            "system_work_kwh": r.system_work_kwh,
            "work_ratio": r.work_ratio,
            "invalid_reasons": r.invalid_reasons,
            "directory": r.directory,
            "report": report_of(bed).map(|_| format!("report/{id}")),
        })
    });
    json!({
        "id": id,
        "daemon_alive": bed.alive,
        "state": status
            .map(|s| s.state.clone())
            .or_else(|| bed.view.map(|v| format!("{:?}", v.phase).to_uppercase())),
        "run_id": bed.view.map(|v| v.run_id).filter(|&r| r != 0),
        "schedule": loaded.map(|l| l.schedule.clone()),
        "rated_power_kw": loaded.map(|l| l.rated_power_kw),
        "duration_s": loaded.map(|l| l.duration_s),
        "view": view.err().map(|e| e.to_string()),
        "test_time_s": of(|v| v.test_time_s),
        "target_kmh": of(|v| v.target_speed_mps * 3.6),
        "actual_kmh": of(|v| v.vehicle_speed_mps * 3.6),
        "gradient_percent": of(|v| v.gradient_percent),
        "accelerator": shown(bed.commanded().map(|c| c.0)),
        "brake": shown(bed.commanded().map(|c| c.1)),
        "shaft_torque_nm": shown(bed.measured(now_s).map(|m| m.0)),
        "shaft_speed_rad_s": shown(bed.measured(now_s).map(|m| m.1)),
        "soc_percent": shown(bed.soc_percent()),
        "system_work_kwh": shown(work),
        "reference_kwh": shown(reference),
        "work_ratio": shown(ratio),
        "missed_deadlines": shown(bed.loop_stats().map(|l| l.missed_deadlines as f64)),
        "trace": trace,
        "alarms": status.map_or(vec![], |s| s.alarms.iter().rev().map(|a| a.to_string()).collect()),
        "warnings": status.map_or(vec![], |s| s.warnings.iter().rev().map(|w| w.to_string()).collect()),
        "status": status.is_some(),
        "last_result": last,
    })
}

/// The fleet at `now_s` (monitor time, s).
pub fn snapshot(fleet: &Fleet, now_s: f64) -> Value {
    let beds: Vec<Value> = fleet
        .beds
        .iter()
        .map(|(id, bed)| bed_json(id, bed, now_s))
        .collect();
    json!({ "beds": beds })
}

#[cfg(test)]
mod tests {
    use ptb_protocol::{DaemonView, Header, RunPhase};

    use super::*;
    use crate::monitor::Update;

    #[test]
    fn values_are_numbers_or_reasons_and_the_trace_is_thinned() {
        let mut fleet = Fleet::new();
        fleet.apply("b1", Update::Alive(true), 0.0);
        let empty = snapshot(&fleet, 0.0);
        let b = &empty["beds"][0];
        assert_eq!(b["id"], "b1");
        assert!(b["test_time_s"]["missing"]
            .as_str()
            .unwrap()
            .starts_with("no view from the daemon"));
        for i in 0..=1200 {
            let view = DaemonView {
                test_time_s: i as f64 * 0.05,
                target_speed_mps: 10.0,
                vehicle_speed_mps: 9.0,
                system_work_j: 3.6e6,
                bed_alive: true,
                ..DaemonView::empty(Header::new(i, 0), RunPhase::Running, 7)
            };
            fleet.apply("b1", Update::View(view), i as f64 * 0.05);
        }
        let s = snapshot(&fleet, 60.0);
        let b = &s["beds"][0];
        assert_eq!(b["state"], "RUNNING");
        assert_eq!(b["run_id"], 7);
        assert_eq!(b["target_kmh"], 36.0);
        assert_eq!(b["system_work_kwh"], 1.0);
        assert_eq!(
            b["shaft_torque_nm"]["missing"],
            "no measurement: the bed has sent none yet"
        );
        assert_eq!(
            b["reference_kwh"]["missing"],
            "no test loaded (or no status reply)"
        );
        let trace = b["trace"].as_array().unwrap();
        // 1201 views of 60 s, every 5th.
        assert_eq!(trace.len(), 241);
        assert_eq!(trace[1][0], 0.25);
    }
}
