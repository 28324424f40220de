//! The lock-step bed's run binding on the lock-step pair (virtual time, exact): the first run
//! bound, another run's set-points and pedals refused while it goes on, resends answered from
//! the cache, probes answered without advancing time, no resume on a restarted bed, a run
//! ended by its quiet time and another run begun on a fresh plant.
//!
//! Links of 50 µs each way and 20 µs for the daemon between an answer and its next step: a step
//! takes 120 µs, step k of a run from 0 is published at k·120 µs, handled by the bed at
//! k·120 + 50 µs and answered at the daemon at k·120 + 100 µs.

use bed_sim::lockstep::{Decision, Plant, Refusal, RUN_QUIET_NS};
use ptb_protocol::DynoMeasurement;
use ptbd_integration::lockstep_pair::{
    DaemonEnd, LockstepPair, Script, OBSERVER_SEQUENCE, RESEND_AFTER_NS,
};
use ptbd_integration::{bed_config, HYBRID};

const A: u64 = 1_765_000_000_001;
const B: u64 = 1_765_000_000_002;
const C: u64 = 1_765_000_000_003;
const LATENCY_NS: u64 = 50_000;
const STEP_NS: u64 = 120_000;
const MS: u64 = 1_000_000;

fn pair(scripts: &[Script]) -> LockstepPair {
    LockstepPair::new(&bed_config(HYBRID), scripts, LATENCY_NS)
}

/// The daemon's answers of a run alone on a fresh bed.
fn alone(script: Script) -> LockstepPair {
    let mut p = pair(&[script]);
    p.run();
    p
}

/// What a measurement says of the plant (not when it was published).
fn plant(m: &DynoMeasurement) -> (u64, u64, u64, u64, u32) {
    (
        m.setpoint_sequence,
        m.bed_time_s.to_bits(),
        m.shaft_torque_nm.to_bits(),
        m.speed_rad_s.to_bits(),
        m.status,
    )
}

fn plants(answers: &[(u64, DynoMeasurement)]) -> Vec<(u64, u64, u64, u64, u32)> {
    answers.iter().map(|(_, m)| plant(m)).collect()
}

/// The bed's counters: steps, runs, repeats, probes, refusals of another run going on, of a
/// run not begun here, and any other refusals.
fn tally(p: &LockstepPair) -> [u64; 7] {
    let c = p.bed().counters();
    let r = c.refused;
    [
        c.steps,
        c.runs,
        c.repeated,
        c.probes,
        r.other_run,
        r.not_begun_here,
        r.stale + r.superseded + r.no_hold + r.malformed,
    ]
}

/// The runs begun, in order: the bed (0, after a restart 1), the run, the run before, the
/// plant.
fn begun(p: &LockstepPair) -> Vec<(usize, u64, Option<u64>, Plant)> {
    p.decisions
        .iter()
        .filter_map(|(_, bed, d)| match d {
            Decision::Step { begun: Some(b), .. } => {
                Some((*bed, b.run_id, b.previous_run, b.plant))
            }
            _ => None,
        })
        .collect()
}

#[test]
fn the_bed_binds_to_the_first_run_and_answers_each_step_by_its_hold() {
    let p = alone(Script::new(A, 0, 100));
    let d = &p.daemons[0];
    assert_eq!(
        d.end,
        Some(DaemonEnd::Finished {
            at_ns: 99 * STEP_NS + 2 * LATENCY_NS
        })
    );
    assert_eq!(d.answers.len(), 100);
    for (k, (at_ns, m)) in d.answers.iter().enumerate() {
        let k = k as u64;
        assert_eq!(*at_ns, k * STEP_NS + 2 * LATENCY_NS);
        assert_eq!((m.setpoint_sequence, m.run_id), (k, A));
        assert!((m.bed_time_s - (k + 1) as f64 * 0.01).abs() < 1e-9, "{m:?}");
    }
    assert_eq!((d.resent, d.ignored), (0, 0));
    assert_eq!(begun(&p), [(0, A, None, Plant::Fresh)]);
    // Each step: its pedals held, then its set-point stepped.
    assert_eq!(p.decisions.len(), 200);
    assert_eq!(tally(&p), [100, 1, 0, 0, 0, 0, 0]);
    assert!((p.bed().bed().time_s() - 1.0).abs() < 1e-9);
}

#[test]
fn another_runs_set_points_and_pedals_are_refused_while_a_run_goes_on() {
    // A: 2000 steps, its last handled at 1999·120 + 50 µs = 239.93 ms. B publishes its step 0
    // at 10, 110 and 210 ms and times out at 310 ms; C probes first at 20 ms.
    let b = Script {
        timeout_ns: 300 * MS,
        ..Script::new(B, 10 * MS, 100)
    };
    let c = Script {
        probe_first: true,
        ..Script::new(C, 20 * MS, 100)
    };
    let mut p = pair(&[Script::new(A, 0, 2000), b, c]);
    p.run();
    let (a, b, c) = (&p.daemons[0], &p.daemons[1], &p.daemons[2]);
    assert_eq!(
        a.end,
        Some(DaemonEnd::Finished {
            at_ns: 1999 * STEP_NS + 2 * LATENCY_NS
        })
    );
    // A's run as if alone, to the bit.
    assert_eq!(
        a.answer_bytes,
        alone(Script::new(A, 0, 2000)).daemons[0].answer_bytes
    );
    assert_eq!(
        b.end,
        Some(DaemonEnd::TimedOut {
            step: 0,
            at_ns: 310 * MS
        })
    );
    assert_eq!((b.answers.len(), b.resent), (0, 2));
    // B saw A's answers to steps 83..=1999 (arriving from 10.06 ms on) and C's probe's, and
    // took none.
    assert_eq!(b.ignored, 1917 + 1);
    assert_eq!(
        c.end,
        Some(DaemonEnd::Refused {
            run_id: A,
            at_ns: 20 * MS + 2 * LATENCY_NS
        })
    );
    // Three publications of B's pedals and set-point, each refused: no measurement of theirs.
    let refused: Vec<_> = p
        .decisions
        .iter()
        .filter_map(|(at, _, d)| match d {
            Decision::Refused(r) => Some((*at, r.clone())),
            _ => None,
        })
        .collect();
    let other = Refusal::OtherRun {
        run_id: B,
        going_on: A,
    };
    let at = |ms: u64| ms * MS + LATENCY_NS;
    assert_eq!(
        refused,
        [
            (at(10), other.clone()),
            (at(10), other.clone()),
            (at(110), other.clone()),
            (at(110), other.clone()),
            (at(210), other.clone()),
            (at(210), other),
        ]
    );
    assert_eq!(p.published.len(), 2001);
    assert!(p.published.iter().all(|(_, bytes)| {
        ptb_protocol::decode::<DynoMeasurement>(bytes)
            .unwrap()
            .run_id
            == A
    }));
    assert_eq!(tally(&p), [2000, 1, 0, 1, 6, 0, 0]);
}

#[test]
fn a_resend_is_answered_from_the_cache_bit_identically_without_advancing_the_plant() {
    // The answers to steps 10 and 20 are lost on their way, and so is the set-point of step 30:
    // each costs the daemon one resend, 100 ms later.
    let mut p = pair(&[Script::new(A, 0, 50)]);
    p.lose_answers = vec![(A, 10), (A, 20)];
    p.lose_setpoints = vec![(A, 30)];
    p.run();
    let d = &p.daemons[0];
    assert_eq!(
        d.end,
        Some(DaemonEnd::Finished {
            at_ns: 49 * STEP_NS + 2 * LATENCY_NS + 3 * RESEND_AFTER_NS
        })
    );
    assert_eq!(d.resent, 3);
    // Step 10 answered twice: the resend's answer is the lost one, byte for byte.
    let tens: Vec<_> = p
        .published
        .iter()
        .filter(|(_, bytes)| {
            ptb_protocol::decode::<DynoMeasurement>(bytes)
                .unwrap()
                .setpoint_sequence
                == 10
        })
        .collect();
    assert_eq!(tens.len(), 2);
    assert_eq!(tens[0].0, 10 * STEP_NS + LATENCY_NS);
    assert_eq!(tens[1].0, 10 * STEP_NS + RESEND_AFTER_NS + LATENCY_NS);
    assert_eq!(tens[0].1, tens[1].1);
    assert_eq!(d.answer_bytes[10], tens[0].1);
    // The plant went as without a loss: the same values, the same bed time at the end.
    let clean = alone(Script::new(A, 0, 50));
    assert_eq!(plants(&d.answers), plants(&clean.daemons[0].answers));
    assert_eq!(
        p.bed().bed().time_s().to_bits(),
        clean.bed().bed().time_s().to_bits()
    );
    assert!((p.bed().bed().time_s() - 0.5).abs() < 1e-9);
    assert_eq!(tally(&p), [50, 1, 2, 0, 0, 0, 0]);
}

#[test]
fn a_probe_is_answered_with_the_present_state_without_advancing_time() {
    // A's last step (99) is handled at 11.93 ms: its run goes on until 211.93 ms.
    let last_step_ns = 99 * STEP_NS + LATENCY_NS;
    let quiet_over_ns = last_step_ns + RUN_QUIET_NS;
    let mut p = pair(&[Script::new(A, 0, 100)]);
    p.probes_at_ns = vec![
        0,
        50 * STEP_NS + 10_000,
        quiet_over_ns - LATENCY_NS - 1,
        quiet_over_ns - LATENCY_NS,
        500 * MS,
    ];
    p.run();
    let a = &p.daemons[0];
    assert_eq!(
        a.answer_bytes,
        alone(Script::new(A, 0, 100)).daemons[0].answer_bytes
    );
    let answers: Vec<_> = p
        .probe_answers
        .iter()
        .map(|(at, m)| (*at, m.run_id, m.bed_time_s.to_bits()))
        .collect();
    let bed_time = |k: usize| a.answers[k].1.bed_time_s.to_bits();
    assert_eq!(
        answers,
        [
            // Before the run: no run, bed time 0.
            (2 * LATENCY_NS, 0, 0.0f64.to_bits()),
            // After step 50 (handled at 6.05 ms): A's run, the state that step left.
            (50 * STEP_NS + 10_000 + 2 * LATENCY_NS, A, bed_time(50)),
            // 1 ns before the quiet time is over, and at its end.
            (quiet_over_ns + LATENCY_NS - 1, A, bed_time(99)),
            (quiet_over_ns + LATENCY_NS, 0, bed_time(99)),
            (500 * MS + 2 * LATENCY_NS, 0, bed_time(99)),
        ]
    );
    let mid = p.probe_answers[1].1;
    assert_eq!(mid.setpoint_sequence, OBSERVER_SEQUENCE);
    let step_50 = a.answers[50].1;
    assert_eq!(
        (mid.shaft_torque_nm, mid.speed_rad_s, mid.status),
        (step_50.shaft_torque_nm, step_50.speed_rad_s, step_50.status)
    );
    assert_eq!(tally(&p), [100, 1, 0, 5, 0, 0, 0]);
}

#[test]
fn a_restarted_bed_refuses_the_later_steps_of_the_run_and_begins_a_new_one_afresh() {
    // The bed restarts at 50 ms: steps 0..=416 were answered (416 handled at 49.97 ms); the
    // restarted bed refuses step 417 (published at 50.04 ms) and each of its nine resends, and
    // the daemon times out 1 s after its first publication. B's run at 1.1 s begins at once.
    let b = Script::new(B, 1100 * MS, 100);
    let mut p = pair(&[Script::new(A, 0, 1000), b]);
    p.bed_restart_at_ns = Some(50 * MS);
    p.run();
    let (a, b_run) = (&p.daemons[0], &p.daemons[1]);
    assert_eq!(a.answers.len(), 417);
    assert_eq!(
        a.end,
        Some(DaemonEnd::TimedOut {
            step: 417,
            at_ns: 417 * STEP_NS + 1000 * MS
        })
    );
    assert_eq!(a.resent, 9);
    let not_begun: Vec<_> = p
        .decisions
        .iter()
        .filter_map(|(at, bed, d)| match d {
            Decision::Refused(r) => Some((*at, *bed, r.clone())),
            _ => None,
        })
        .collect();
    let expected: Vec<_> = (0..10)
        .map(|i| {
            (
                417 * STEP_NS + i * RESEND_AFTER_NS + LATENCY_NS,
                1,
                Refusal::NotBegunHere {
                    run_id: A,
                    sequence: 417,
                },
            )
        })
        .collect();
    assert_eq!(not_begun, expected);
    // B's run on the restarted bed: its first, on a fresh plant, as if alone.
    assert_eq!(
        begun(&p),
        [(0, A, None, Plant::Fresh), (1, B, None, Plant::Fresh)]
    );
    assert_eq!(
        b_run.end,
        Some(DaemonEnd::Finished {
            at_ns: 1100 * MS + 99 * STEP_NS + 2 * LATENCY_NS
        })
    );
    assert_eq!(b_run.answer_bytes, alone(b).daemons[0].answer_bytes);
    assert_eq!(tally(&p), [100, 1, 0, 0, 0, 10, 0]);
}

#[test]
fn a_run_ended_by_its_quiet_time_lets_another_run_begin_on_a_fresh_plant() {
    // A's last step is handled at 11.93 ms; B publishes its step 0 at 50 and 150 ms (refused:
    // A's run goes on until 211.93 ms) and at 250 ms (begun).
    let mut p = pair(&[Script::new(A, 0, 100), Script::new(B, 50 * MS, 100)]);
    p.run();
    let (a, b) = (&p.daemons[0], &p.daemons[1]);
    assert_eq!(
        b.end,
        Some(DaemonEnd::Finished {
            at_ns: 250 * MS + 99 * STEP_NS + 2 * LATENCY_NS
        })
    );
    assert_eq!(b.resent, 2);
    assert_eq!(b.answers[0].0, 250 * MS + 2 * LATENCY_NS);
    assert!(b.answers.iter().all(|(_, m)| m.run_id == B));
    // The fresh plant: B's run measures as A's did, to the bit.
    assert_eq!(plants(&b.answers), plants(&a.answers));
    assert_eq!(begun(&p)[1], (0, B, Some(A), Plant::Fresh));
    assert_eq!(tally(&p), [200, 2, 0, 0, 4, 0, 0]);
}
