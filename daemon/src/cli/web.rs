//! `ptbd web`: the live page of every daemon the session reaches (`ptbd::web`), on a tokio
//! runtime of its own; SIGINT or SIGTERM end it.

use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::time::Duration;

use anyhow::{anyhow, Result};
use ptbd::monitor::watch;

use super::client::Connect;

/// Arguments of `ptbd web`.
#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    link: Connect,
    /// Address and port of the page. The default serves this computer only; to serve the lab's
    /// network give its address (e.g. 0.0.0.0:8080) and connect with the monitor role's
    /// credentials (--zenoh-config configs/zenoh/monitor.json5).
    #[arg(long, default_value = "127.0.0.1:8080")]
    listen: SocketAddr,
    /// How often each service's status is asked, s.
    #[arg(long, default_value_t = 0.5)]
    status_interval_s: f64,
}

/// Serves the page until a signal.
pub fn run(args: &Args) -> Result<()> {
    let interval = super::monitor::check(args.status_interval_s, None)?;
    let stop = ptbd::runner::stop_on_signals()
        .map_err(|e| anyhow!("cannot handle SIGINT/SIGTERM: {e}"))?;
    let session = args.link.open()?;
    let (_watch, rx) = watch::start(&session, interval).map_err(|e| anyhow!(e))?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("ptbd-web")
        .enable_all()
        .build()
        .map_err(|e| anyhow!("cannot start the web server's runtime: {e}"))?;
    let server = runtime.spawn(ptbd::web::serve(args.listen, rx, |at| {
        println!("ptbd web: http://{at}/ (read-only; Ctrl-C ends it)");
    }));
    while !stop.load(Ordering::Relaxed) && !server.is_finished() {
        std::thread::sleep(Duration::from_millis(100));
    }
    if server.is_finished() {
        runtime
            .block_on(server)
            .map_err(|e| anyhow!("web server: {e}"))?
            .map_err(|e| anyhow!(e))?;
    }
    runtime.shutdown_timeout(Duration::from_secs(1));
    Ok(())
}
