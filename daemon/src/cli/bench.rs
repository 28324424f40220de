//! `ptbd bench`: the real-time loop against bed-sim in real time on loopback, then a raw Zenoh
//! ping-pong at the same rate with the set-point's payload size and QoS, in the same run on
//! the same machine, so ptbd's overhead over the transport is a ratio.
//!
//! The loop runs once per bed publication policy (both by default, one after the other): with
//! the bed publishing on its own clock a set-point waits for the bed's next tick, with the bed
//! answering each set-point it does not, so the difference is the bed's sampling phase.
//!
//! `--recording unsynced,synced` runs each of those phases once per recording mode (in the
//! order given, repeats allowed), recording as `ptbd run` does, with or without the sync of
//! every chunk: the cost of durability to the loop, side by side, and the time of each sync.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{anyhow, Context, Result};
use bed_sim::realtime::{BedOptions, Publish};
use bed_sim_node::realtime::RealtimeStats;
use ptb_protocol::Qos;
use ptb_zenoh::ZenohConfig;
use ptbd_core::realtime::stats::{LatencyHistogram, Percentiles};
use ptbd_core::realtime::RealtimeOptions;
use ptbd_record::RunInfo;
use ptbd_record::{ChunkPolicy, Finished, Recorder, RunMeta};
use ptbd_report::summary::{RecordingInfo, Summary};
use ptbd_rt::{monotonic_ns, setup_current_thread, PeriodTimer};
use zenoh::Wait;

/// Set-point payload size on the wire, bytes.
const PAYLOAD_BYTES: usize = 76;

/// Arguments of `ptbd bench`.
#[derive(clap::Args)]
pub struct Args {
    /// Test time of each phase, s.
    #[arg(long, default_value_t = 20.0)]
    duration_s: f64,
    /// Control rate (and ping rate), Hz.
    #[arg(long, default_value_t = 1000.0)]
    rate_hz: f64,
    /// The bed's rate, Hz (default: the control rate).
    #[arg(long)]
    bed_rate_hz: Option<f64>,
    /// SCHED_FIFO priority for the loop threads (0: normal scheduling; on 2 cores FIFO starves
    /// Zenoh's I/O threads).
    #[arg(long, default_value_t = 0)]
    rt_priority: i32,
    /// How the bed publishes measurements: `clock` (each period) or `setpoint` (also in answer
    /// to each set-point). Default: both, one after the other.
    #[arg(long, value_parser = str::parse::<Publish>)]
    bed_publish: Option<Publish>,
    /// How the loop phases record, comma-separated, one phase per entry: `off`, `unsynced`
    /// (chunks written, not synced), `synced` (each chunk synced to the disk, as in `ptbd run`).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "off")]
    recording: Vec<Recording>,
    /// Output directory: summary.json of each loop phase in `<out>/<bed-publish>/` (and its
    /// recording in `<out>/<bed-publish>/<n>-<recording>/`).
    #[arg(long, default_value = "out/bench")]
    out: PathBuf,
    /// Soak instead: one recorded loop phase of this much test time (e.g. 1800, the whole
    /// cycle), reporting the memory at start and end, missed deadlines, rejections and the
    /// recording's size (`<out>/soak/`).
    #[arg(long)]
    soak_s: Option<f64>,
}

/// Resident memory of this process, kB (`VmRSS` of /proc/self/status).
fn rss_kb() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// How a loop phase records.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Recording {
    /// Not at all.
    Off,
    /// Every record, chunks written but not synced.
    Unsynced,
    /// Every record, each chunk synced to the disk when it ends.
    Synced,
}

impl Recording {
    fn label(self) -> &'static str {
        match self {
            Recording::Off => "",
            Recording::Unsynced => ", recording",
            Recording::Synced => ", recording + sync",
        }
    }
}

/// CPU time of this process (user + system), s.
fn cpu_time_s() -> f64 {
    // SAFETY: getrusage fills a zeroed rusage for RUSAGE_SELF.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 / 1e6;
    tv(u.ru_utime) + tv(u.ru_stime)
}

/// What the raw ping-pong measured.
pub struct PingPong {
    /// Ping to pong.
    pub rtt: LatencyHistogram,
    /// Period jitter of the ping loop (the same timer as the control loop, one put per tick).
    pub jitter: LatencyHistogram,
    /// Ticks of the ping loop whose put ended after the next deadline.
    pub missed: u64,
    /// Pings sent.
    pub sent: u64,
}

/// The raw Zenoh ping-pong, the transport's own cost: two sessions on a loopback port of their
/// own, pings of the set-point's size with the control QoS at `rate_hz` for `duration_s` on the
/// control loop's timer, each echoed at once from the other session's callback.
pub fn ping_pong(rate_hz: f64, duration_s: f64, rt_priority: i32) -> Result<PingPong> {
    let e = |e: zenoh::Error| anyhow!("{e}");
    let (a, endpoint) =
        ptb_zenoh::loopback::open(ptb_zenoh::loopback::Role::Peer).map_err(|e| anyhow!(e))?;
    let b = ptb_zenoh::open(&ZenohConfig::connecting(vec![endpoint])).map_err(|e| anyhow!(e))?;
    let pong = ptb_zenoh::raw_publisher(&b, "ptb/bench/pong".into(), Qos::CONTROL).map_err(e)?;
    let _echo = b
        .declare_subscriber("ptb/bench/ping")
        .callback(move |s| {
            let _ = pong.put(s.payload().clone()).wait();
        })
        .wait()
        .map_err(e)?;
    let hist = Arc::new(Mutex::new(LatencyHistogram::default()));
    let _replies = {
        let hist = hist.clone();
        a.declare_subscriber("ptb/bench/pong")
            .callback(move |s| {
                let now = monotonic_ns();
                let bytes = s.payload().to_bytes();
                if let Some(sent) = bytes
                    .get(..8)
                    .and_then(|b| b.try_into().ok())
                    .map(u64::from_le_bytes)
                {
                    if let Ok(mut h) = hist.lock() {
                        h.record_ns(now.saturating_sub(sent));
                    }
                }
            })
            .wait()
            .map_err(e)?
    };
    let ping = ptb_zenoh::raw_publisher(&a, "ptb/bench/ping".into(), Qos::CONTROL).map_err(e)?;
    std::thread::sleep(Duration::from_millis(500)); // let the sessions connect
    let _ = setup_current_thread(rt_priority, None);
    let n = (duration_s * rate_hz).round() as u64;
    let mut timer = PeriodTimer::new(
        Duration::from_secs_f64(1.0 / rate_hz),
        Duration::from_micros(50),
    );
    let period_ns = (1e9 / rate_hz).round() as u64;
    let (mut jitter, mut missed) = (LatencyHistogram::default(), 0);
    let mut payload = [0u8; PAYLOAD_BYTES];
    for _ in 0..n {
        let tick = timer.wait();
        jitter.record_ns(tick.jitter_ns());
        payload[..8].copy_from_slice(&monotonic_ns().to_le_bytes());
        let _ = ping.put(&payload[..]).wait();
        missed += u64::from(monotonic_ns() > tick.deadline_ns + period_ns);
    }
    std::thread::sleep(Duration::from_millis(200));
    let rtt = hist
        .lock()
        .map_err(|_| anyhow!("histogram poisoned"))?
        .clone();
    Ok(PingPong {
        rtt,
        jitter,
        missed,
        sent: n,
    })
}

/// A row of percentiles, and their ratios to `raw` when given.
fn row(name: &str, p: Percentiles, raw: Option<Percentiles>) {
    let ratios = raw.map_or(String::new(), |r| {
        format!(
            "   x raw: p50 {:.2}, p99 {:.2}",
            p.p50 / r.p50,
            p.p99 / r.p99
        )
    });
    println!(
        "  {name:<42} p50 {:>7.1}  p99 {:>7.1}  p99.9 {:>7.1}  max {:>8.1} µs{ratios}",
        p.p50, p.p99, p.p999, p.max
    );
}

/// What the bench calls a loop phase of `publish` recording as `recording`.
fn label(publish: Publish, recording: Recording) -> String {
    let bed = match publish {
        Publish::Clock => "ptbd, bed on its clock",
        Publish::Setpoint => "ptbd, bed answering set-points",
    };
    format!("{bed}{}", recording.label())
}

/// One loop phase: ptbd against the embedded bed publishing as `publish`.
struct LoopPhase {
    publish: Publish,
    recording: Recording,
    summary: Summary,
    bed: RealtimeStats,
    /// What the recorder wrote, when the phase recorded.
    recorder: Option<Finished>,
    /// CPU time of the whole process per wall time, cores.
    cpu_cores: f64,
}

impl LoopPhase {
    fn label(&self) -> String {
        label(self.publish, self.recording)
    }
}

/// The bed's options for a phase, checked.
fn bed_options(args: &Args, publish: Publish) -> Result<BedOptions> {
    let options = BedOptions {
        rate_hz: args.bed_rate_hz.unwrap_or(args.rate_hz),
        rt_priority: args.rt_priority,
        publish,
        ..BedOptions::default()
    };
    options.validate().map_err(|e| anyhow!("bed: {e}"))?;
    Ok(options)
}

/// How long a soak tolerates a stall of the machine (a shared VM pauses 60-170 ms): the
/// daemon's measurement age and the bed's set-point timeout, s. A soak measures the long run
/// (memory, recording, counts), not the watchdog, which the Pair harness checks exactly.
const SOAK_STALL_TOLERANCE_S: f64 = 1.0;

/// Runs the daemon's real-time loop for `args.duration_s` (a soak: `soak_s`, tolerating stalls
/// of [`SOAK_STALL_TOLERANCE_S`]) against an embedded real-time bed publishing as `publish`,
/// on a loopback port of its own, recording as `recording` into `dir`.
fn loop_phase(
    args: &Args,
    publish: Publish,
    recording: Recording,
    dir: &std::path::Path,
    soak_s: Option<f64>,
) -> Result<LoopPhase> {
    let (bed_config, rated_power_kw) = super::demo::embedded_bed()?;
    let config =
        super::demo::embedded_run_config(rated_power_kw, "default", args.rate_hz, "bench")?;
    let controller = super::run::controller_for(&config)?;
    let options = RealtimeOptions {
        rate_hz: args.rate_hz,
        duration_s: Some(soak_s.unwrap_or(args.duration_s)),
        rt_priority: args.rt_priority,
        max_measurement_age_ms: if soak_s.is_some() {
            SOAK_STALL_TOLERANCE_S * 1e3
        } else {
            RealtimeOptions::default().max_measurement_age_ms
        },
        ..RealtimeOptions::default()
    };
    let bed_options = BedOptions {
        setpoint_timeout_s: if soak_s.is_some() {
            SOAK_STALL_TOLERANCE_S
        } else {
            BedOptions::default().setpoint_timeout_s
        },
        ..bed_options(args, publish)?
    };

    let daemon = ptb_zenoh::open(&config.zenoh).map_err(|e| anyhow!(e))?;
    let endpoint = ptb_zenoh::loopback::listening_endpoint(&daemon).map_err(|e| anyhow!(e))?;
    let bed = bed_sim_node::spawn::realtime(
        &bed_config,
        &ZenohConfig::connecting(vec![endpoint]),
        "bench",
        &bed_options,
    )
    .map_err(|e| anyhow!("bed: {e}"))?;
    let (cpu0, t0) = (cpu_time_s(), monotonic_ns());
    let info = RunInfo {
        mode: "realtime".into(),
        bed: format!("bench (bed-sim parallel hybrid, real time, publish = {publish})"),
        rate_hz: args.rate_hz,
        run_id: ptbd::runner::new_run_id(),
    };
    let path = dir.join("recording.mcap");
    let recorder = (recording != Recording::Off)
        .then(|| {
            std::fs::create_dir_all(dir)
                .map_err(|e| anyhow!("cannot create {}: {e}", dir.display()))?;
            let policy = ChunkPolicy {
                sync: recording == Recording::Synced,
                ..ChunkPolicy::default()
            };
            let meta = RunMeta::new(&controller, &info, &config, false);
            let schedule = controller.schedule().clone();
            Ok::<_, anyhow::Error>(Recorder::start_with(&path, meta, schedule, policy))
        })
        .transpose()?;
    let stop = Arc::new(ptbd::stop::StopFlags::default());
    let _claim = ptbd::link::claim_bed(&daemon, "bench")?;
    let sink = recorder.as_ref().and_then(Recorder::sink);
    let result = ptbd::realtime::run(controller, &daemon, "bench", &options, &info, stop, sink);
    let loop_cpu = (cpu_time_s() - cpu0) / ((monotonic_ns() - t0) as f64 / 1e9);
    let bed_stats = bed.finish().map_err(|e| anyhow!("bed: {e}"))?;
    let recorder = recorder
        .map(Recorder::finish_measured)
        .transpose()
        .map_err(|e| anyhow!("recording: {e}"))?;
    let mut summary = result?;
    summary.recording = recorder.as_ref().map(|f| RecordingInfo {
        path: path.display().to_string(),
        records: f.records,
        dropped: f.dropped,
    });
    write_summary(&summary, dir)?;
    Ok(LoopPhase {
        publish,
        recording,
        summary,
        bed: bed_stats,
        recorder,
        cpu_cores: loop_cpu,
    })
}

/// The soak: one recorded phase of `soak_s` with the bed on its clock.
fn soak(args: &Args, soak_s: f64) -> Result<()> {
    let dir = args.out.join("soak");
    std::fs::create_dir_all(&dir).map_err(|e| anyhow!("cannot create {}: {e}", dir.display()))?;
    let recording = dir.join("recording.mcap");
    println!(
        "ptbd bench --soak-s {soak_s}: {} Hz, recorded to {} (a sync per chunk); stalls of up to \
         {} s tolerated",
        args.rate_hz,
        recording.display(),
        SOAK_STALL_TOLERANCE_S
    );
    let rss_start = rss_kb();
    let phase = loop_phase(args, Publish::Clock, Recording::Synced, &dir, Some(soak_s))?;
    let rss_end = rss_kb();
    let l = phase
        .summary
        .loop_stats
        .ok_or_else(|| anyhow!("no loop statistics"))?;
    let size = std::fs::metadata(&recording).map(|m| m.len()).unwrap_or(0);
    let kb = |v: Option<u64>| v.map_or("?".into(), |v| format!("{v} kB"));
    println!(
        "  memory (VmRSS): {} at the start, {} at the end",
        kb(rss_start),
        kb(rss_end)
    );
    println!(
        "  steps {}, missed deadlines {} ({:.4} %), rejected messages {}, fault {}",
        l.steps,
        l.missed_deadlines,
        100.0 * l.missed_deadlines as f64 / l.steps.max(1) as f64,
        phase.summary.rejected_messages,
        phase
            .summary
            .fault
            .as_ref()
            .map_or("none".into(), ToString::to_string)
    );
    row("jitter", l.jitter_us, None);
    row("round trip", l.rtt_us, None);
    let r = phase.summary.recording.as_ref();
    println!(
        "  recording: {:.1} MB, {} records, {} dropped; bed: {} safe stops, {} rejected",
        size as f64 / 1e6,
        r.map_or(0, |r| r.records),
        r.map_or(0, |r| r.dropped),
        phase.bed.safe_stops,
        phase.bed.rejected
    );
    Ok(())
}

/// Runs the command.
pub fn run(args: &Args) -> Result<()> {
    if let Some(soak_s) = args.soak_s {
        return soak(args, soak_s);
    }
    let policies = match args.bed_publish {
        Some(publish) => vec![publish],
        None => vec![Publish::Clock, Publish::Setpoint],
    };
    for &publish in &policies {
        bed_options(args, publish)?;
    }
    let phases: Vec<(Publish, Recording)> = policies
        .iter()
        .flat_map(|&p| args.recording.iter().map(move |&r| (p, r)))
        .collect();
    println!(
        "ptbd bench: {} s at {} Hz (bed at {} Hz, publishing on {}), SCHED_FIFO priority {} \
         requested",
        args.duration_s,
        args.rate_hz,
        args.bed_rate_hz.unwrap_or(args.rate_hz),
        policies
            .iter()
            .map(Publish::to_string)
            .collect::<Vec<_>>()
            .join(", then "),
        args.rt_priority
    );
    let phases = phases
        .iter()
        .enumerate()
        .map(|(n, &(publish, recording))| {
            let dir = args.out.join(publish.to_string());
            let dir = match recording {
                Recording::Off => dir,
                Recording::Unsynced => dir.join(format!("{n}-unsynced")),
                Recording::Synced => dir.join(format!("{n}-synced")),
            };
            loop_phase(args, publish, recording, &dir, None)
        })
        .collect::<Result<Vec<_>>>()?;

    let (cpu1, t1) = (cpu_time_s(), monotonic_ns());
    let raw = ping_pong(args.rate_hz, args.duration_s, args.rt_priority)?;
    let raw_cpu = (cpu_time_s() - cpu1) / ((monotonic_ns() - t1) as f64 / 1e9);

    let raw_p = raw.rtt.percentiles_us();
    let rtt = |phase: &LoopPhase| {
        phase
            .summary
            .loop_stats
            .map(|l| l.rtt_us)
            .ok_or_else(|| anyhow!("no loop statistics"))
    };
    println!("\nround trip (set-point -> measurement echoing it; ping -> pong), same machine, same run, {PAYLOAD_BYTES}-byte payloads, RealTime/express/Drop:");
    for phase in &phases {
        row(&phase.label(), rtt(phase)?, Some(raw_p));
    }
    row("raw Zenoh ping -> pong", raw_p, None);
    let unrecorded = |publish: Publish| {
        phases
            .iter()
            .find(|p| p.publish == publish && p.recording == Recording::Off)
    };
    if let (Some(clock), Some(setpoint)) =
        (unrecorded(Publish::Clock), unrecorded(Publish::Setpoint))
    {
        let (c, s) = (rtt(clock)?.p50, rtt(setpoint)?.p50);
        println!(
            "  bed sampling phase (p50 clock - setpoint): {:.1} µs, {:.0} % of the clock round trip",
            c - s,
            100.0 * (c - s) / c
        );
    }
    println!("  raw pings: {} sent, {} answered", raw.sent, raw.rtt.len());
    println!(
        "\nperiod jitter (wake-up - deadline), same timer; the ping loop does one put per tick:"
    );
    let raw_jitter = raw.jitter.percentiles_us();
    let share = |missed: u64, of: u64| 100.0 * missed as f64 / of.max(1) as f64;
    for phase in &phases {
        let l = phase
            .summary
            .loop_stats
            .ok_or_else(|| anyhow!("no loop statistics"))?;
        row(&phase.label(), l.jitter_us, None);
        println!(
            "  {:<42} missed deadlines {} of {} ({:.3} %)",
            "",
            l.missed_deadlines,
            l.steps,
            share(l.missed_deadlines, l.steps)
        );
    }
    row("raw Zenoh ping loop", raw_jitter, None);
    println!(
        "  {:<42} missed deadlines {} of {} ({:.3} %)",
        "",
        raw.missed,
        raw.sent,
        share(raw.missed, raw.sent)
    );
    for phase in phases.iter().filter(|p| p.recorder.is_some()) {
        let f = phase.recorder.as_ref().expect("filtered");
        let syncs = f.syncs.percentiles_us();
        println!(
            "  recording ({}): {} records, {} dropped; {} syncs (chunks and the end), \
             p50 {:.2} p99 {:.2} max {:.2} ms",
            phase.label(),
            f.records,
            f.dropped,
            f.syncs.len(),
            syncs.p50 / 1e3,
            syncs.p99 / 1e3,
            syncs.max / 1e3
        );
    }
    for LoopPhase { publish, bed, .. } in &phases {
        println!(
            "  bed ({publish}): {} steps, {} measurements, {} set-points received, {} rejected, \
             {} safe stops",
            bed.steps, bed.measurements, bed.setpoints_received, bed.rejected, bed.safe_stops
        );
    }
    let cpu: Vec<String> = phases
        .iter()
        .map(|p| format!("{} phase {:.2}", p.label(), p.cpu_cores))
        .collect();
    println!(
        "  CPU (whole process, cores): {}, ping phase {raw_cpu:.2}",
        cpu.join(", ")
    );
    Ok(())
}

/// Writes `out/summary.json` and prints the summary.
fn write_summary(summary: &ptbd_report::summary::Summary, out: &std::path::Path) -> Result<()> {
    std::fs::create_dir_all(out)
        .with_context(|| format!("cannot create output directory {}", out.display()))?;
    let path = out.join(ptbd::cycle::SUMMARY);
    ptbd_report::file::write_json(&path, summary).map_err(anyhow::Error::msg)?;
    println!("{summary}");
    println!("summary written to {}", path.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use ptb_protocol::{DynoSetpoint, Header, SetpointMode};

    #[test]
    fn the_ping_payload_is_a_setpoint_long() {
        let sp = DynoSetpoint {
            header: Header::new(1, 1),
            test_time_s: 0.0,
            speed_rad_s: 0.0,
            acceleration_rad_s2: 0.0,
            hold_s: 0.001,
            mode: SetpointMode::Speed,
            run_id: 1,
        };
        assert_eq!(ptb_protocol::encode(&sp).len(), super::PAYLOAD_BYTES);
    }
}
