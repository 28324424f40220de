//! The real-time policies of both sides on the Pair harness: the daemon's and the bed's tick
//! state machines over a simulated link on a mock clock, so every reaction is checked in
//! virtual milliseconds, exactly, and value by value — what the wall-clock tests over real
//! Zenoh (tests/realtime.rs, bed-sim-node's tests/realtime.rs) cannot show.
//!
//! The standard pair: daemon and bed at 1 kHz, the bed's ticks 250 µs after the daemon's clock
//! origin, 200 µs each way, the daemon's loop starting 100 µs after the first measurement. The
//! first measurement (bed tick at 0.25 ms) arrives at 0.45 ms, so the daemon ticks at
//! 0.55 + k ms; its set-point of tick k arrives at 0.75 + k ms, the bed applies it at its tick
//! at 1.25 + k ms, and the echo arrives at 1.45 + k ms, seen at tick k + 1: a round trip of
//! 0.9 ms and a measurement age of 0.1 ms at every tick.

use bed_sim::realtime::{BedOptions, Mode, StopReason};
use ptb_protocol::{DriveMode, DynoSetpoint, RunPhase, SetpointMode};
use ptbd_core::fault::Alert;
use ptbd_core::realtime::stop::{StopCategory, POWER_OFF_TICKS};
use ptbd_core::realtime::LoopEnd;
use ptbd_core::realtime::RealtimeOptions;
use ptbd_integration::pair::{Pair, Tamper, RUN_ID};
use ptbd_integration::{bed_config, controller, cwtvc, rated_power_kw, HYBRID};

const MS: u64 = 1_000_000;
const S: u64 = 1_000_000_000;
/// Where the standard pair's daemon ticks lie: 0.55 ms + k ms.
const TICK0_NS: u64 = 550_000;

/// The standard pair on the first `until_s` of the C-WTVC.
fn pair(until_s: f64) -> Pair {
    pair_with(until_s, &RealtimeOptions::default())
}

/// The standard pair on the first `until_s` of the C-WTVC, the daemon under `options`.
fn pair_with(until_s: f64, options: &RealtimeOptions) -> Pair {
    let bed = bed_config(HYBRID);
    let rated = rated_power_kw(&bed);
    let controller = controller(cwtvc(rated, Some(until_s)), rated, 0.001);
    Pair::new(
        controller,
        options,
        &bed,
        &BedOptions::default(),
        250_000,
        200_000,
    )
}

/// The standard pair on 90 s whose bed's measurements `tamper` changes from 60 s on: how the
/// run ended, and the fault that ended it.
fn tampered_from_60_s(tamper: Tamper) -> (LoopEnd, Alert) {
    let mut p = pair(90.0);
    p.bed_tamper = Some((60 * S, tamper));
    let end = p.run_to_end(100 * S).clone();
    let w = end.fault.clone().expect("a fault");
    (end, w)
}

/// The deceleration of the daemon's safe-stop ramp at the shaft, rad/s².
fn ramp_decel(p: &Pair) -> f64 {
    let c = p.daemon().expect("running").controller();
    RealtimeOptions::default().safe_stop_decel_mps2 * c.chassis().drivetrain().shaft_per_vehicle()
}

/// The daemon's set-points of a mode, with their send times.
fn sent(p: &Pair, mode: SetpointMode) -> Vec<(u64, DynoSetpoint)> {
    p.sent
        .iter()
        .filter(|(_, s)| s.mode == mode)
        .copied()
        .collect()
}

/// Checks every safe-stop set-point against the ramp from `v0` that began at `t0_ns`:
/// `max(0, v0 − decel·(t − t0))`, computed from time.
fn assert_on_the_ramp(p: &Pair, t0_ns: u64, v0: f64, decel: f64) {
    for (t, sp) in sent(p, SetpointMode::SafeStop) {
        let elapsed_s = (t - t0_ns) as f64 * 1e-9;
        let want = (v0 - decel * elapsed_s).max(0.0);
        assert!(
            (sp.speed_rad_s - want).abs() < 1e-9,
            "set-point {} at {t} ns: {} rad/s, ramp {want}",
            sp.header.sequence_number,
            sp.speed_rad_s
        );
        let accel = if want > 0.0 { -decel } else { 0.0 };
        assert_eq!(sp.acceleration_rad_s2, accel, "{sp:?}");
    }
}

#[test]
fn a_clean_link_gives_the_exact_round_trip_and_a_valid_run() {
    let mut p = pair(30.0);
    let end = p.run_to_end(40 * S).clone();
    // One tick per step, then the ramp from the 19.24 km/h at which these 30 s end.
    assert!(end.stats.steps > 30_000);
    assert_eq!(end.controller.steps(), 30_000);
    assert_eq!(
        p.steps.len(),
        30_000,
        "every step handed over for the recording, the last too"
    );
    assert!(end.fault.is_none());
    assert_eq!(end.refused.total(), 0);
    assert_eq!(end.state.phase, RunPhase::Finished);
    assert!(end.controller.evaluation().violations().is_empty());
    let s = end.stats.summary(1000.0);
    // Three significant digits of the histogram: within 0.1 %.
    for (what, p50, p99, want_us) in [
        ("round trip", s.rtt_us.p50, s.rtt_us.p99, 900.0),
        (
            "measurement age",
            s.measurement_age_us.p50,
            s.measurement_age_us.p99,
            100.0,
        ),
    ] {
        assert!((p50 - want_us).abs() <= 1e-3 * want_us, "{what} p50 {p50}");
        assert!((p99 - want_us).abs() <= 1e-3 * want_us, "{what} p99 {p99}");
    }
    assert_eq!(s.missed_deadlines, 0);
    // Every tick lies on its deadline: 0.55 ms + k ms.
    for (k, tick) in p.ticks.iter().enumerate() {
        assert_eq!(tick.woke_ns, TICK0_NS + k as u64 * MS);
    }
    // The bed followed; its one safe stop is the daemon's ramp at the end, obeyed.
    let stops: Vec<_> = p.bed_ticks.iter().filter_map(|(_, t)| t.stopped).collect();
    assert_eq!(stops, [StopReason::Commanded]);
}

#[test]
fn a_killed_bed_stops_the_run_when_its_token_goes() {
    let mut p = pair(90.0);
    p.bed_killed_at_ns = Some(70 * S);
    let end = p.run_to_end(100 * S).clone();
    let w = end.fault.expect("the watchdog fired");
    // The token is gone 1 ms after the kill, at 70.001 s; the next tick is 70.00155 s, tick
    // 70001, before whose step 70 000 steps are complete.
    assert_eq!(w.code, "bed_token_lost", "{w:?}");
    assert_eq!(w.step, 70_000);
    assert_eq!(w.time_s, 70.0);
    assert_eq!(end.state.phase, RunPhase::Faulted);
    assert_eq!(end.controller.steps(), 70_000, "no step after the fault");
}

#[test]
fn a_hung_bed_fires_the_watchdog_on_the_age_and_the_ramp_follows_time_sample_by_sample() {
    let mut p = pair(90.0);
    p.bed_hung_at_ns = Some(70 * S);
    p.run_until(70 * S);
    let decel = ramp_decel(&p);
    let end = p.run_to_end(100 * S).clone();
    let w = end.fault.as_ref().expect("the watchdog fired");
    // The last measurement (bed tick 69.99925 s) arrived at 69.99945 s: older than 50 ms
    // first at the tick at 70.04955 s, tick 70 049.
    assert_eq!(w.code, "stale_measurement", "{w:?}");
    assert_eq!(w.step, 70_048);
    let t0 = TICK0_NS + 70_049 * MS;
    // The ramp begins at the shaft speed last measured, within a few rad/s of the set-point.
    let v0 = end.stop_from_rad_s.unwrap();
    let (_, last) = *sent(&p, SetpointMode::Speed)
        .last()
        .expect("set-points before the fault");
    assert!(v0 > 10.0, "moving at the fault: {v0} rad/s");
    assert!(
        (v0 - last.speed_rad_s).abs() < 3.0,
        "{v0} vs {}",
        last.speed_rad_s
    );
    assert_on_the_ramp(&p, t0, v0, decel);
    // One set-point per tick from the fault until the ramp plus 0.5 s at zero are over.
    let stop = sent(&p, SetpointMode::SafeStop);
    let ramp_s = v0 / decel;
    let ticks = ((ramp_s + 0.5) * 1000.0).floor() as usize + 1;
    assert!(
        stop.len().abs_diff(ticks) <= 1,
        "{} safe-stop set-points, {ticks} expected",
        stop.len()
    );
    assert_eq!(stop.first().expect("a ramp").0, t0);
    // Sequence numbers go on from the last step's.
    assert_eq!(
        stop[0].1.header.sequence_number, 70_049,
        "after the last SPEED set-point, 70 048"
    );
    assert!(stop
        .windows(2)
        .all(|w| w[1].1.header.sequence_number == w[0].1.header.sequence_number + 1));
}

#[test]
fn a_stall_during_the_ramp_neither_compresses_nor_delays_it() {
    let stopped = |stall: bool| {
        let mut p = pair(90.0);
        p.bed_hung_at_ns = Some(70 * S);
        let t0 = TICK0_NS + 70_049 * MS;
        if stall {
            // A 200 ms VM pause of the loop thread, 300 ms into the ramp.
            p.stalls.push((t0 + 300 * MS, t0 + 500 * MS));
        }
        p.run_until(70 * S);
        let decel = ramp_decel(&p);
        let end = p.run_to_end(100 * S).clone();
        (p, end, t0, decel)
    };
    let (plain, plain_end, t0, decel) = stopped(false);
    let (stalled, stalled_end, _, _) = stopped(true);
    let v0 = plain_end.stop_from_rad_s.unwrap();
    assert_eq!(stalled_end.stop_from_rad_s, Some(v0));
    assert_on_the_ramp(&stalled, t0, v0, decel);
    // The ticks whose deadlines fell into the stall ran back to back at its end, and all of
    // them commanded the ramp's value at that time: no burst down the ramp.
    let resume = t0 + 500 * MS;
    let burst: Vec<f64> = sent(&stalled, SetpointMode::SafeStop)
        .iter()
        .filter(|(t, _)| *t == resume)
        .map(|(_, s)| s.speed_rad_s)
        .collect();
    assert!(
        burst.len() >= 200,
        "{} set-points at the stall's end",
        burst.len()
    );
    assert!(burst.iter().all(|&v| v == burst[0]), "{burst:?}");
    assert!((burst[0] - (v0 - decel * 0.5).max(0.0)).abs() < 1e-9);
    // The ramp reaches zero and the run ends at the same time with and without the stall.
    let zero_at = |p: &Pair| {
        sent(p, SetpointMode::SafeStop)
            .iter()
            .find(|(_, s)| s.speed_rad_s == 0.0)
            .map(|(t, _)| *t)
            .unwrap()
    };
    assert_eq!(zero_at(&stalled), zero_at(&plain));
    let last_at = |p: &Pair| p.sent.last().unwrap().0;
    assert_eq!(last_at(&stalled), last_at(&plain));
    assert_eq!(
        stalled_end.stats.steps, plain_end.stats.steps,
        "same ticks, late or not"
    );
}

#[test]
fn a_stall_while_running_ends_the_run_on_the_bed_which_never_resumes_it() {
    let mut p = pair(75.0);
    // 200 ms without set-points: longer than the bed's 100 ms set-point timeout.
    let (from, to) = (TICK0_NS + 70_000 * MS - 1, TICK0_NS + 70_200 * MS - 1);
    p.stalls.push((from, to));
    let end = p.run_to_end(90 * S).clone();
    // The bed timed out 100 ms after the last set-point it had and ended the run: the last
    // set-point before the stall (tick 69 999 at 70.00055 s − 1 ms) arrived at 69.99975 s;
    // stale (> 100 ms) first at the bed tick at 70.10025 s.
    let stops: Vec<_> = p
        .bed_ticks
        .iter()
        .filter(|(_, t)| t.stopped.is_some())
        .collect();
    assert_eq!(stops.len(), 1);
    assert_eq!(stops[0].1.stopped, Some(StopReason::Timeout));
    assert_eq!(stops[0].0, 70_100 * MS + 250_000);
    assert_eq!(stops[0].1.ended, Some(RUN_ID));
    // It never follows again: the set-points that come after the stall are the ended run's.
    assert!(p
        .bed_ticks
        .iter()
        .filter(|(t, _)| *t > stops[0].0)
        .all(|(_, t)| matches!(t.mode, Mode::SafeStop { .. })));
    assert!(p.bed_rejected > 0);
    // The daemon's first tick after the stall (tick 70 000, after 69 999 steps) sees the bed's
    // measurement of no run: a fault at once.
    let w = end.fault.expect("the daemon stopped");
    assert_eq!(w.code, "bed_left_run", "{w:?}");
    assert_eq!(w.step, 69_999);
    assert_eq!(end.state.phase, RunPhase::Faulted);
}

#[test]
fn duplicated_and_reordered_measurements_are_refused_and_never_go_back() {
    let mut p = pair(30.0);
    p.seed(7);
    // Copies that arrive just after the next measurement (so the next tick sees the copy),
    // and measurements held back past two later ones (so a tick sees an older one).
    p.to_daemon.duplicate = 0.3;
    p.to_daemon.duplicate_delay_ns = 1_050_000;
    p.to_daemon.reorder = 0.1;
    p.to_daemon.reorder_delay_ns = 2_050_000;
    let end = p.run_to_end(40 * S).clone();
    assert!(end.refused.duplicate > 1000, "{:?}", end.refused);
    assert!(end.refused.reordered > 1000, "{:?}", end.refused);
    // The measurement in use never goes back to an older one.
    let held: Vec<u64> = p.ticks.iter().filter_map(|t| t.held_sequence).collect();
    assert!(
        held.windows(2).all(|w| w[1] >= w[0]),
        "the held sequence went back"
    );
    // Every refused measurement is counted in the state monitors see.
    assert_eq!(end.state.rejected_messages, end.refused.total());
    assert_eq!(end.controller.steps(), 30_000);
    assert!(end.fault.is_none());
    assert!(end.controller.evaluation().violations().is_empty());
}

#[test]
fn a_frozen_measurement_stream_is_refused_until_the_watchdog_fires() {
    let mut p = pair(90.0);
    // From 70 s the bed repeats its last measurement, sequence number and all.
    p.bed_frozen_at_ns = Some(70 * S);
    let end = p.run_to_end(100 * S).clone();
    let w = end.fault.expect("the watchdog fired");
    // Fresh until the bed tick at 69.99925 s, arrived 69.99945 s: as for a hung bed.
    assert_eq!(w.code, "stale_measurement", "{w:?}");
    assert_eq!(w.step, 70_048);
    // One copy per millisecond was refused as a duplicate until then (and after).
    assert!(end.refused.duplicate >= 49, "{:?}", end.refused);
}

#[test]
fn a_requested_stop_ramps_down_and_ends_the_run_incomplete() {
    let mut p = pair(90.0);
    p.stop_at_ns = Some(70 * S);
    p.run_until(70 * S);
    let decel = ramp_decel(&p);
    let end = p.run_to_end(100 * S).clone();
    assert!(end.fault.is_none());
    // The first tick at or after 70 s is tick 69 999 (70.00055 s − 1 ms = 69.99955 s is
    // before): tick 70 000 at 70.00055 s, after 69 999 steps.
    let t0 = TICK0_NS + 70_000 * MS;
    assert_eq!(end.interrupted_at_s, Some(69.999));
    let v0 = end.stop_from_rad_s.unwrap();
    assert_on_the_ramp(&p, t0, v0, decel);
    assert_eq!(
        end.state.phase,
        RunPhase::Stopped,
        "not FINISHED: the schedule was not driven to its end"
    );
}

/// The bed tick at which the bed's safe stop began: its index, time and what it did.
fn bed_stop(p: &Pair) -> (usize, u64, bed_sim::realtime::BedTick) {
    p.bed_ticks
        .iter()
        .enumerate()
        .find(|(_, (_, t))| t.stopped.is_some())
        .map(|(i, &(t, tick))| (i, t, tick))
        .expect("the bed stopped")
}

/// The bed's side: its safe-stop ramp input, tick by tick, after `from`.
fn assert_bed_ramp(p: &Pair, from: usize, decel: f64) {
    let ticks = &p.bed_ticks[from..];
    let v0 = ticks[0].1.input.setpoint_speed_rad_s;
    assert!(v0 > 5.0, "moving when it stopped: {v0}");
    let dt = 0.001;
    for (k, (_, t)) in ticks.iter().enumerate() {
        let want = (v0 - decel * dt * k as f64).max(0.0);
        let i = t.input;
        assert!(
            (i.setpoint_speed_rad_s - want).abs() < 1e-9,
            "tick {k}: {i:?}, ramp {want}"
        );
        assert_eq!(
            (i.accelerator, i.brake, i.drive),
            (0.0, 0.0, false),
            "released, neutral"
        );
    }
}

#[test]
fn a_hung_daemon_makes_the_bed_ramp_down_after_its_timeout() {
    let mut p = pair(90.0);
    p.daemon_hung_at_ns = Some(70 * S);
    p.run_until(72 * S);
    let (i, t, tick) = bed_stop(&p);
    assert_eq!(tick.stopped, Some(StopReason::Timeout));
    // The last set-point (tick at 69.99955 s) arrived at 69.99975 s; stale first at the bed
    // tick at 70.10025 s.
    assert_eq!(t, 70_100 * MS + 250_000);
    assert_bed_ramp(&p, i, BedOptions::default().safe_stop_decel_rad_s2);
    assert_eq!(p.bed().safe_stops(), 1);
}

#[test]
fn a_killed_daemon_makes_the_bed_ramp_down_when_its_token_goes() {
    let mut p = pair(90.0);
    p.daemon_killed_at_ns = Some(70 * S);
    p.run_until(72 * S);
    let (i, t, tick) = bed_stop(&p);
    assert_eq!(tick.stopped, Some(StopReason::DaemonLost));
    // Token gone at 70.001 s: the next bed tick, 70.00125 s.
    assert_eq!(t, 70_001 * MS + 250_000);
    assert_bed_ramp(&p, i, BedOptions::default().safe_stop_decel_rad_s2);
}

/// The set-point acceleration limit in force for the pair's vehicle, rad/s².
fn acceleration_limit(p: &Pair) -> f64 {
    p.daemon()
        .expect("running")
        .policy()
        .limits
        .setpoint_acceleration_rad_s2()
}

/// The largest change of the set-point from one sent to the next among the first `n` sent,
/// rad/s.
fn largest_step_rad_s(p: &Pair, n: usize) -> f64 {
    p.sent[..n]
        .windows(2)
        .map(|w| (w[1].1.speed_rad_s - w[0].1.speed_rad_s).abs())
        .fold(0.0, f64::max)
}

/// Every set-point the daemon sent: within ±300 rad/s (the default limit) and at most
/// `a_max_rad_s2` from the one before, however the model ran away.
fn assert_within_the_limits(p: &Pair, a_max_rad_s2: f64) {
    let mut last: Option<(u64, f64)> = None;
    for (t, sp) in &p.sent {
        assert!(sp.speed_rad_s.abs() <= 300.0, "{t}: {sp:?}");
        assert!(
            sp.acceleration_rad_s2.abs() <= a_max_rad_s2 + 1e-9,
            "{t}: {sp:?}"
        );
        if let Some((t0, v)) = last {
            let reach = a_max_rad_s2 * (t - t0) as f64 * 1e-9;
            assert!(
                (sp.speed_rad_s - v).abs() <= reach + 1e-9,
                "{t}: {v} -> {sp:?}"
            );
        }
        last = Some((*t, sp.speed_rad_s));
    }
}

#[test]
fn a_huge_finite_torque_is_an_alarm_after_its_persistence_and_the_setpoint_stays_in_its_limits() {
    let mut p = pair(90.0);
    // From 60 s the load cell reports 1e300 N·m.
    p.bed_tamper = Some((60 * S, |m| m.shaft_torque_nm = 1e300));
    p.run_until(60 * S);
    let decel = ramp_decel(&p);
    let a_max = acceleration_limit(&p);
    // Derived from the 200 kW generic vehicle: 1.5 × 5.80 m/s² (full brake) × 7 rad/m.
    assert!((a_max - 60.916).abs() < 1e-2, "{a_max}");
    let clean = p.sent.len();
    // The clean run's largest step at 1 kHz: 0.0099 rad/s (9.9 rad/s², 1.4 m/s²).
    let clean_step = largest_step_rad_s(&p, clean);
    assert!((0.0098..0.0099).contains(&clean_step), "{clean_step}");
    let end = p.run_to_end(100 * S).clone();
    // In the tick the spike is first held the model jumps by orders of magnitude; the
    // set-point by the limit's 1 ms: 0.061 rad/s, 6.2 times the clean run's largest step
    // (300 rad/s² allowed 0.3 rad/s, 30 times).
    let spike_step = largest_step_rad_s(&p, clean + 10);
    assert!((spike_step - a_max * 1e-3).abs() < 1e-9, "{spike_step}");
    assert!(
        spike_step < 6.5 * clean_step,
        "{spike_step} vs {clean_step}"
    );
    let w = end.fault.expect("the torque alarm");
    // First held at the tick at 60.00055 s; 20 ms later, the tick at 60.02055 s (tick 60 020,
    // after 60 019 steps).
    assert_eq!(w.code, "limit_measured_torque");
    assert_eq!(
        w.message,
        "limit measured_torque_nm: 1e300 N·m above the alarm level 30000 N·m for 20 ms"
    );
    assert_eq!(w.step, 60_019);
    assert_eq!(end.state.phase, RunPhase::Faulted);
    // The model ran away for 20 ms; what went out did not.
    assert_within_the_limits(&p, a_max);
    assert!(
        end.clamped_setpoints >= 19,
        "{} clamped",
        end.clamped_setpoints
    );
    let v0 = end.stop_from_rad_s.unwrap();
    assert_on_the_ramp(&p, TICK0_NS + 60_020 * MS, v0, decel);
}

#[test]
fn a_dyno_fault_flag_stops_at_once() {
    let (end, w) = tampered_from_60_s(|m| m.status |= ptb_protocol::status::DYNO_FAULT);
    assert_eq!(w.code, "bed_dyno_fault");
    assert_eq!(w.message, "the bed reports DYNO_FAULT");
    // Held first at the tick at 60.00055 s: tick 60 000, after 59 999 steps.
    assert_eq!(w.step, 59_999);
    assert_eq!(end.clamped_setpoints, 0, "a clean run clamps nothing");
}

#[test]
fn an_estop_ramps_down_with_the_fastest_deceleration() {
    let mut p = pair(90.0);
    p.estop_at_ns = Some(70 * S);
    p.run_until(70 * S);
    let c = p.daemon().unwrap().controller();
    let estop_decel = ptbd_core::realtime::limits::Limits::default().estop_decel_mps2
        * c.chassis().drivetrain().shaft_per_vehicle();
    assert!(estop_decel > ramp_decel(&p));
    let end = p.run_to_end(100 * S).clone();
    let w = end.fault.expect("the E-stop");
    assert_eq!(w.code, "estop");
    assert_eq!(w.message, "E-stop from the safety gateway");
    let t0 = TICK0_NS + 70_000 * MS;
    let v0 = end.stop_from_rad_s.unwrap();
    assert_on_the_ramp(&p, t0, v0, estop_decel);
    assert_eq!(end.state.phase, RunPhase::Faulted);
}

#[test]
fn a_failing_recording_is_a_fault_at_once() {
    let mut p = pair(90.0);
    p.recording_fails_at_ns = Some(70 * S);
    let end = p.run_to_end(100 * S).clone();
    let w = end.fault.expect("the recording's fault");
    assert_eq!(w.code, "recording_failed");
    assert_eq!(
        w.message,
        "the recording failed (nothing more reaches its file)"
    );
    // The first tick at or after 70 s: tick 70 000 at 70.00055 s, after 69 999 steps.
    assert_eq!(w.step, 69_999);
    assert_eq!(end.state.phase, RunPhase::Faulted);
}

#[test]
fn a_bed_whose_time_stands_still_under_new_measurements_is_frozen() {
    // From 60 s new measurements keep arriving (new sequence numbers), their bed time stuck.
    let (end, w) = tampered_from_60_s(|m| m.bed_time_s = 60.0);
    // Bed time 60 s first held at the tick at 60.00055 s; 200 ms later: tick 60 200.
    assert_eq!(w.code, "bed_frozen");
    assert_eq!(
        w.message,
        "the bed is frozen: new measurements keep bed time 60 s for 200 ms"
    );
    assert_eq!(w.step, 60_199);
    assert_eq!(
        end.refused.total(),
        0,
        "nothing went back: not a reordering"
    );
}

#[test]
fn a_run_that_ends_at_speed_ramps_down_first() {
    // The first 70 s of the C-WTVC end at 35.6 km/h.
    let mut p = pair(70.0);
    p.run_until(69 * S);
    let decel = ramp_decel(&p);
    let end = p.run_to_end(80 * S).clone();
    assert!(end.fault.is_none());
    assert_eq!(end.controller.steps(), 70_000);
    assert_eq!(
        end.state.phase,
        RunPhase::Finished,
        "the schedule was driven to its end"
    );
    let v0 = end.stop_from_rad_s.unwrap();
    assert!(v0 > 10.0, "{v0}");
    // The stop began at the tick that completed the last step: tick 70 000.
    assert_on_the_ramp(&p, TICK0_NS + 70_000 * MS, v0, decel);
    assert_eq!(p.sent.last().unwrap().1.speed_rad_s, 0.0);

    // Limited by a duration: the same ramp, and STOPPED.
    let options = RealtimeOptions {
        duration_s: Some(70.0),
        ..RealtimeOptions::default()
    };
    let mut q = pair_with(90.0, &options);
    let end = q.run_to_end(90 * S).clone();
    assert_eq!(end.controller.steps(), 70_000);
    assert_eq!(end.state.phase, RunPhase::Stopped);
    assert_eq!(q.sent.last().unwrap().1.speed_rad_s, 0.0);
}

#[test]
fn a_bed_that_leaves_the_run_is_a_fault_at_once() {
    // From 60 s the bed's measurements say it follows no run (it ended ours on its own).
    let (end, w) = tampered_from_60_s(|m| m.run_id = 0);
    assert_eq!(w.code, "bed_left_run");
    assert_eq!(
        w.message,
        format!("the bed left run {RUN_ID} (its measurements say run 0): it stopped on its own")
    );
    // As for the status flag: the first one seen at the tick at 60.00055 s, after 59 999 steps.
    assert_eq!(w.step, 59_999);
    assert_eq!(end.state.phase, RunPhase::Faulted);
    // Refused, not counted as bad data.
    assert_eq!(end.refused.foreign_run, 0);
}

#[test]
fn measurements_of_a_bed_bound_to_another_run_are_refused_until_the_watchdog_fires() {
    let mut p = pair(30.0);
    // The bed answers for another daemon's run from the start: nothing of it is used.
    p.bed_tamper = Some((0, |m| m.run_id = RUN_ID + 1));
    let end = p.run_to_end(40 * S).clone();
    let w = end.fault.expect("the watchdog fired");
    assert_eq!(w.code, "stale_measurement", "{w:?}");
    // Before a first measurement the age counts from the first tick: 50 ms, 51 ticks.
    assert_eq!(w.step, 50);
    assert!(end.refused.foreign_run >= 50, "{:?}", end.refused);
    assert_eq!(end.state.rejected_messages, end.refused.total());
}

#[test]
fn stop_category_1_powers_off_after_the_configured_hold() {
    let options = RealtimeOptions {
        stop_hold_s: 2.0,
        stop_category: 1,
        ..RealtimeOptions::default()
    };
    let mut p = pair_with(90.0, &options);
    // A fault follows `realtime.stop_category` (an operator's `stop` is always category 2).
    p.bed_tamper = Some((70 * S, |m| m.status |= ptb_protocol::status::DYNO_FAULT));
    let end = p.run_to_end(100 * S).clone();
    assert_eq!(end.state.phase, RunPhase::Faulted);
    // The ramp to zero, zero held for 2 s, then IDLE set-points with drive mode OFF at
    // POWER_OFF_TICKS ticks in a row.
    let (_, last) = *p.sent.last().unwrap();
    assert_eq!(last.mode, SetpointMode::Idle);
    assert_eq!(last.speed_rad_s, 0.0);
    let (_, pedals) = *p.pedals_sent.last().unwrap();
    assert_eq!(pedals.drive_mode, DriveMode::Off);
    assert_eq!((pedals.accelerator, pedals.brake), (0.0, 0.0));
    let idle: Vec<_> = p
        .sent
        .iter()
        .filter(|(_, s)| s.mode == SetpointMode::Idle)
        .collect();
    assert_eq!(idle.len(), POWER_OFF_TICKS as usize);
    assert!(idle
        .windows(2)
        .all(|w| w[1].1.header.sequence_number == w[0].1.header.sequence_number + 1));
    let first_zero = sent(&p, SetpointMode::SafeStop)
        .iter()
        .find(|(_, s)| s.speed_rad_s == 0.0)
        .map(|(t, _)| *t)
        .unwrap();
    let held_s = (idle[0].0 - first_zero) as f64 * 1e-9;
    assert!((2.0..2.002).contains(&held_s), "zero held {held_s} s");
    // The bed obeys: unpowered at standstill.
    let (_, after) = p.bed_ticks.last().unwrap();
    assert_eq!(after.mode, Mode::Idle);
}

/// What asks for a stop in the matrix of [`every_phase_and_every_stop_request`].
#[derive(Debug, Clone, Copy, PartialEq)]
enum Request {
    Estop,
    Abort,
    Stop,
}

/// Where a run is when the request comes.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// Driving the schedule.
    Running,
    /// On an operator's `stop` ramp (asked at 70 s).
    StopRamp,
    /// On an alarm's ramp (a DYNO_FAULT from 70 s).
    AlarmRamp,
    /// On the ramp at the end of a schedule that ends at speed.
    EndRamp,
    /// At zero, in the hold after a `stop` ramp.
    Hold,
}

/// The shaft's E-stop deceleration of the pair's vehicle, rad/s².
fn estop_decel(p: &Pair) -> f64 {
    let c = p.daemon().expect("running").controller();
    ptbd_core::realtime::limits::Limits::default().estop_decel_mps2
        * c.chassis().drivetrain().shaft_per_vehicle()
}

/// Every set-point sent at or after `t_ns` follows the ramp at `decel` from `from_rad_s`, or
/// from the set-point sent last before it (a request during a stop rebases the ramp there: no
/// jump, from that value).
fn assert_ramp_from(p: &Pair, t_ns: u64, decel: f64, from_rad_s: Option<f64>, what: &str) {
    let (_, before) = *p.sent.iter().rev().find(|(t, _)| *t < t_ns).unwrap();
    let after: Vec<_> = sent(p, SetpointMode::SafeStop)
        .into_iter()
        .filter(|(t, _)| *t >= t_ns)
        .collect();
    assert!(!after.is_empty());
    let t0 = after[0].0;
    let v0 = from_rad_s.unwrap_or(before.speed_rad_s);
    for (t, sp) in after {
        let want = (v0 - decel * (t - t0) as f64 * 1e-9).max(0.0);
        assert!(
            (sp.speed_rad_s - want).abs() < 1e-9,
            "{what}: {t} ns: {} rad/s, the ramp from {v0} at {decel} rad/s² gives {want}",
            sp.speed_rad_s
        );
    }
}

/// The stop ended in `category`: 1 with POWER_OFF_TICKS IDLE set-points and drive mode OFF
/// last; 2 at zero in SAFE_STOP with drive READY, never IDLE.
fn assert_ends_in_category(p: &Pair, category: u8) {
    let (_, last) = *p.sent.last().unwrap();
    let (_, pedals) = *p.pedals_sent.last().unwrap();
    let idle = p
        .sent
        .iter()
        .filter(|(_, s)| s.mode == SetpointMode::Idle)
        .count();
    assert_eq!(last.speed_rad_s, 0.0);
    assert_eq!((pedals.accelerator, pedals.brake), (0.0, 0.0));
    if category == 1 {
        assert_eq!(
            (last.mode, pedals.drive_mode, idle),
            (SetpointMode::Idle, DriveMode::Off, POWER_OFF_TICKS as usize)
        );
    } else {
        assert_eq!(
            (last.mode, pedals.drive_mode, idle),
            (SetpointMode::SafeStop, DriveMode::Ready, 0)
        );
    }
}

/// Each phase × {E-stop, abort, stop}, exact to the tick: the E-stop and `abort` switch at once
/// to the E-stop's ramp from the set-point last sent and end in category 1; a `stop` starts a
/// category-2 ramp while running and changes nothing on a ramp already under way (never
/// slower, never softer).
#[test]
fn every_phase_and_every_stop_request() {
    for phase in [
        Phase::Running,
        Phase::StopRamp,
        Phase::AlarmRamp,
        Phase::EndRamp,
        Phase::Hold,
    ] {
        for request in [Request::Estop, Request::Abort, Request::Stop] {
            let mut p = match phase {
                Phase::EndRamp => pair(70.0),
                // A hold long enough to ask in it.
                Phase::Hold => pair_with(
                    90.0,
                    &RealtimeOptions {
                        stop_hold_s: 2.0,
                        ..RealtimeOptions::default()
                    },
                ),
                _ => pair(90.0),
            };
            let at_ns = match phase {
                Phase::Running => 70 * S,
                Phase::StopRamp | Phase::AlarmRamp => 71 * S,
                // The end's ramp begins at the tick of step 70 000 (70.00055 s).
                Phase::EndRamp => 70 * S + 500 * MS,
                // At 70 s the C-WTVC is at 35.6 km/h: at 2 m/s² at rest after 5 s, then held.
                Phase::Hold => 76 * S,
            };
            match phase {
                Phase::StopRamp | Phase::Hold => p.stop_at_ns = Some(70 * S),
                Phase::AlarmRamp => {
                    p.bed_tamper = Some((70 * S, |m| m.status |= ptb_protocol::status::DYNO_FAULT))
                }
                Phase::Running | Phase::EndRamp => {}
            }
            match request {
                Request::Estop => p.estop_at_ns = Some(at_ns),
                Request::Abort => p.abort_at_ns = Some(at_ns),
                // A stop on its own during a stop ramp is the same request again.
                Request::Stop if p.stop_at_ns.is_none() => p.stop_at_ns = Some(at_ns),
                Request::Stop => {}
            }
            p.run_until(60 * S);
            let (slow, fast) = (ramp_decel(&p), estop_decel(&p));
            let a_max = acceleration_limit(&p);
            let end = p.run_to_end(120 * S).clone();
            let what = format!("{phase:?} × {request:?}");
            let was_ramping = phase != Phase::Running;
            // A stop that begins while running starts from the measured shaft speed (within a
            // step of the set-point sent); one under way ramps on from the set-point sent.
            let from = (!was_ramping).then(|| end.stop_from_rad_s.unwrap());
            if phase == Phase::Hold {
                let (t_zero, _) = *p
                    .sent
                    .iter()
                    .find(|(_, s)| s.mode == SetpointMode::SafeStop && s.speed_rad_s == 0.0)
                    .unwrap();
                assert!(t_zero < at_ns, "{what}: at rest before the request");
            }
            match request {
                Request::Estop | Request::Abort => {
                    if phase != Phase::Hold {
                        assert_ramp_from(&p, at_ns, fast, from, &what);
                    }
                    assert_ends_in_category(&p, 1);
                    assert_eq!(end.stop_category, Some(StopCategory::One), "{what}");
                }
                Request::Stop => {
                    // Running: the safe-stop ramp; on a ramp: the ramp under way, unchanged.
                    let t0 = if was_ramping {
                        p.sent
                            .iter()
                            .find(|(_, s)| s.mode == SetpointMode::SafeStop)
                            .unwrap()
                            .0
                    } else {
                        at_ns
                    };
                    if phase != Phase::Hold {
                        assert_ramp_from(&p, t0, slow, end.stop_from_rad_s, &what);
                    }
                    assert_ends_in_category(&p, 2);
                    assert_eq!(end.stop_category, Some(StopCategory::Two), "{what}");
                }
            }
            let expected = match (phase, request) {
                (_, Request::Estop) | (Phase::AlarmRamp, _) => RunPhase::Faulted,
                (Phase::EndRamp, _) => RunPhase::Finished,
                _ => RunPhase::Stopped,
            };
            assert_eq!(end.state.phase, expected, "{what}");
            if request == Request::Estop {
                assert_eq!(end.estop.as_ref().map(|e| e.code.as_str()), Some("estop"));
            }
            assert_within_the_limits(&p, a_max);
        }
    }
}

/// An E-stop before the run's first tick: no `SPEED` set-point ever goes out, the power goes
/// off (category 1).
#[test]
fn an_estop_at_the_start_sends_no_speed_setpoint() {
    let mut p = pair(30.0);
    p.estop_at_ns = Some(0);
    let end = p.run_to_end(10 * S).clone();
    assert_eq!(sent(&p, SetpointMode::Speed).len(), 0);
    assert!(p
        .sent
        .iter()
        .all(|(_, s)| s.speed_rad_s == 0.0 && s.mode != SetpointMode::Speed));
    assert_ends_in_category(&p, 1);
    assert_eq!(end.state.phase, RunPhase::Faulted);
    assert_eq!(end.fault.unwrap().code, "estop");
}
