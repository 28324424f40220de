//! `ptbd verify`: a run directory against its manifest; `ptbd keygen`: a key pair to sign
//! manifests with (`[integrity] signing_key`).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{anyhow, Result};
use ptbd::integrity::{signing, verify};

/// Arguments of `ptbd verify`.
#[derive(clap::Args)]
pub struct Args {
    /// The run directory (manifest.json, summary.json, recording.mcap, ...).
    dir: PathBuf,
    /// The public key (PEM, `ptbd keygen`) whose signature of manifest.json must be
    /// manifest.sig.
    #[arg(long)]
    public_key: Option<PathBuf>,
}

/// Runs `ptbd verify`: exit 0 "verified", 1 the first mismatch, 2 bad input.
pub fn run(args: &Args) -> Result<ExitCode> {
    let key = args
        .public_key
        .as_deref()
        .map(signing::load_public_key)
        .transpose()
        .map_err(|e| anyhow!("--public-key: {e}"))?;
    match verify::verify(&args.dir, key.as_ref()) {
        Ok(v) => {
            println!(
                "verified: {} ({} files hashed, {} recordings recomputed against their summaries, {})",
                args.dir.display(),
                v.files,
                v.recordings,
                if v.signed {
                    "signature checked"
                } else {
                    "signature not checked: no --public-key"
                }
            );
            Ok(ExitCode::SUCCESS)
        }
        Err(verify::Failure::Mismatch(m)) => {
            println!("NOT verified: {m}");
            Ok(ExitCode::from(1))
        }
        Err(verify::Failure::BadInput(e)) => Err(anyhow!(e)),
    }
}

/// Arguments of `ptbd keygen`.
#[derive(clap::Args)]
pub struct KeygenArgs {
    /// Directory for signing-key.pem (mode 0600) and public-key.pem.
    #[arg(long)]
    out: PathBuf,
}

/// Runs `ptbd keygen`.
pub fn keygen(args: &KeygenArgs) -> Result<()> {
    let (private, public) = signing::keygen(&args.out).map_err(|e| anyhow!(e))?;
    println!(
        "private key {} (mode 0600: name it in [integrity] signing_key)\npublic key  {} (for ptbd verify --public-key)",
        private.display(),
        public.display()
    );
    Ok(())
}
