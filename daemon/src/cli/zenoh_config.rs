//! `ptbd zenoh-config`: the lab's Zenoh router, client files, passwords and (with `--tls`)
//! certificates, generated per lab ([`ptbd::access`]).

use std::path::PathBuf;

use anyhow::{anyhow, Result};
use ptbd::access::{self, LabSpec};

/// Arguments of `ptbd zenoh-config`.
#[derive(clap::Args)]
pub struct Args {
    /// The lab's beds, comma-separated (`bed1,bed2`): users `<bed>-daemon`, `<bed>-bed` and
    /// `<bed>-safety` for each, plus `operator` and `monitor`.
    #[arg(long, value_delimiter = ',', required = true)]
    beds: Vec<String>,
    /// Directory for the files (none of them may exist there yet).
    #[arg(long)]
    out: PathBuf,
    /// The router listens on TLS; clients connect with mTLS (a CA and a certificate per user
    /// and for the router are made).
    #[arg(long)]
    tls: bool,
    /// Grant `sim/fault`, bed-sim's run-time fault injection (simulation labs only).
    #[arg(long)]
    with_sim_faults: bool,
    /// Where clients reach the router, host:port.
    #[arg(long, default_value = "ptb-router.lab:7447")]
    router: String,
    /// Where the router listens, address:port.
    #[arg(long, default_value = "0.0.0.0:7447")]
    listen: String,
    /// Where the files will be on the hosts (the paths the files name); default: --out.
    #[arg(long)]
    install_dir: Option<PathBuf>,
    /// The placeholder password in every client file, no dictionary, no certificates (the
    /// repository's configs/zenoh/; ptbd and bed-sim refuse to start with it).
    #[arg(long)]
    placeholders: bool,
}

/// Runs the command.
pub fn run(args: &Args) -> Result<()> {
    let install_dir = match &args.install_dir {
        Some(dir) => dir.clone(),
        None => {
            std::fs::create_dir_all(&args.out)
                .map_err(|e| anyhow!("cannot create {}: {e}", args.out.display()))?;
            args.out
                .canonicalize()
                .map_err(|e| anyhow!("{}: {e}", args.out.display()))?
        }
    };
    let spec = LabSpec {
        beds: args.beds.clone(),
        router: args.router.clone(),
        listen: args.listen.clone(),
        install_dir,
        tls: args.tls,
        sim_faults: args.with_sim_faults,
        placeholders: args.placeholders,
    };
    let written = access::generate(&spec, &args.out).map_err(|e| anyhow!(e))?;
    for path in &written {
        println!("{}", path.display());
    }
    println!(
        "{} files for {} beds; copy router.json5 and passwords.txt{} to the router host, each \
         user's file to its host (docs/deployment.md)",
        written.len(),
        spec.beds.len(),
        if spec.tls {
            " and the certificates"
        } else {
            ""
        }
    );
    Ok(())
}
