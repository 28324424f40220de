//! `ptbd demo`: the whole method with one command. The simulated bed (embedded parallel
//! hybrid) runs in this process on its own Zenoh session; the daemon drives it over Zenoh on
//! 127.0.0.1 in lock-step through the embedded default schedule.

use std::net::TcpListener;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{anyhow, Result};
use ptbd::config::RunConfig;
use ptbd::link::lockstep::ZenohLockstep;
use ptbd::runner::RunInfo;

/// The embedded simulated bed.
const BED_CONFIG: &str = include_str!("../../../configs/bed-sim/parallel-hybrid.toml");

/// Arguments of `ptbd demo`.
#[derive(clap::Args)]
pub struct Args {
    /// Output directory for summary.json.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
    /// Control rate, Hz (100-10000).
    #[arg(long, default_value_t = 100.0)]
    rate_hz: f64,
    /// Schedule name or file (default: the official WHVC when installed, else the C-WTVC with
    /// Minicycle gradients).
    #[arg(long, default_value = "default")]
    schedule: String,
}

/// The embedded bed and its rated power, kW (to 0.1 kW: the declared rated power).
pub fn embedded_bed() -> Result<(bed_sim::BedConfig, f64)> {
    let config =
        bed_sim::BedConfig::from_toml_str(BED_CONFIG).map_err(|e| anyhow!("embedded bed: {e}"))?;
    let rated_w = bed_sim::Bed::new(&config)
        .map_err(|e| anyhow!("{e}"))?
        .rated_power_w();
    Ok((config, (rated_w / 100.0).round() / 10.0))
}

/// A free TCP port on 127.0.0.1.
pub fn free_port() -> Result<u16> {
    Ok(TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

/// Raw Zenoh round trip between the daemon's session and an echo session on the same
/// endpoint, with the set-point's payload size and QoS: the transport's own cost, for comparison
/// with the lock-step rate. Returns (median, p99) in µs.
fn raw_round_trip_us(
    daemon: &zenoh::Session,
    endpoint: &str,
    payload_len: usize,
) -> Result<(f64, f64)> {
    use zenoh::qos::{CongestionControl, Priority};
    use zenoh::Wait;
    let echo = bed_sim::net::open(&[], &[endpoint.to_owned()]).map_err(|e| anyhow!(e))?;
    let pong = echo
        .declare_publisher("ptb/v1/demo/ping/pong")
        .priority(Priority::RealTime)
        .congestion_control(CongestionControl::Drop)
        .express(true)
        .wait()
        .map_err(|e| anyhow!("{e}"))?;
    let _echo_sub = echo
        .declare_subscriber("ptb/v1/demo/ping/ping")
        .callback(move |s| {
            let _ = pong.put(s.payload().clone()).wait();
        })
        .wait()
        .map_err(|e| anyhow!("{e}"))?;
    let ping = daemon
        .declare_publisher("ptb/v1/demo/ping/ping")
        .priority(Priority::RealTime)
        .congestion_control(CongestionControl::Drop)
        .express(true)
        .wait()
        .map_err(|e| anyhow!("{e}"))?;
    let replies = daemon
        .declare_subscriber("ptb/v1/demo/ping/pong")
        .wait()
        .map_err(|e| anyhow!("{e}"))?;
    let payload = vec![0u8; payload_len];
    let mut samples_us = Vec::with_capacity(2000);
    let give_up = std::time::Instant::now() + Duration::from_secs(10);
    while samples_us.len() < 2000 && std::time::Instant::now() < give_up {
        let t0 = std::time::Instant::now();
        ping.put(payload.as_slice())
            .wait()
            .map_err(|e| anyhow!("{e}"))?;
        if replies
            .recv_timeout(Duration::from_millis(200))
            .map_err(|e| anyhow!("{e}"))?
            .is_some()
        {
            samples_us.push(t0.elapsed().as_secs_f64() * 1e6);
        }
    }
    samples_us.sort_by(f64::total_cmp);
    let at = |q: f64| {
        samples_us
            .get(((samples_us.len() as f64 - 1.0) * q) as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    Ok((at(0.5), at(0.99)))
}

/// Runs the command.
pub fn run(args: &Args) -> Result<()> {
    let (bed_config, rated_power_kw) = embedded_bed()?;
    let endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
    let text = format!(
        "rated_power_kw = {rated_power_kw}\nschedule = {:?}\n[loop]\nrate_hz = {}\n[bed]\nid = \"demo\"\n[zenoh]\nlisten = [{endpoint:?}]\n",
        args.schedule, args.rate_hz
    );
    let config = RunConfig::parse(&text, "demo")?;
    let mut controller = super::run::controller_for(&config)?;
    println!("ptbd demo: {} on a simulated parallel hybrid ({rated_power_kw:.0} kW), lock-step over Zenoh at {endpoint}", controller.schedule().name());

    let daemon = bed_sim::net::open(&config.zenoh.listen, &[]).map_err(|e| anyhow!(e))?;
    let stop = Arc::new(AtomicBool::new(false));
    let bed_thread = {
        let stop = stop.clone();
        let endpoint = endpoint.clone();
        std::thread::spawn(move || -> Result<bed_sim::node::NodeStats, String> {
            let session = bed_sim::net::open(&[], &[endpoint])?;
            let bed = bed_sim::Bed::new(&bed_config).map_err(|e| e.to_string())?;
            bed_sim::node::serve_lockstep(&session, "demo", bed, &stop)
        })
    };
    let result = ZenohLockstep::connect(&daemon, "demo", Duration::from_secs(10))
        .map_err(anyhow::Error::from)
        .and_then(|mut link| {
            let info = RunInfo {
                mode: "lockstep".into(),
                bed: "demo".into(),
                rate_hz: config.control_loop.rate_hz,
            };
            let meta = super::session::run_meta(&controller, &info, config.tolerance, &text);
            super::session::execute(&mut controller, &mut link, &info, &args.out, meta)
        });
    stop.store(true, Ordering::Relaxed);
    let stats = bed_thread
        .join()
        .map_err(|_| anyhow!("bed thread panicked"))?
        .map_err(|e| anyhow!("bed: {e}"));
    // A bed error explains a daemon timeout, so it is reported first.
    let stats = stats?;
    let summary = result?;
    let (rtt_p50, rtt_p99) = raw_round_trip_us(&daemon, &endpoint, 61)?;
    let step_us = summary.wall_time_s / summary.steps as f64 * 1e6;
    println!(
        "lock-step: {step_us:.0} µs per step (two messages out, two back, plus the bed's physics); \
         raw Zenoh round trip on the same sessions: p50 {rtt_p50:.0} µs, p99 {rtt_p99:.0} µs"
    );
    println!(
        "bed-sim answered {} steps ({} repeats), rejected {} messages; daemon rejected {}",
        stats.steps, stats.repeated, stats.rejected, summary.rejected_messages
    );
    Ok(())
}
