//! Edge: what ties a result to what produced it. Every run directory gets `manifest.json`
//! ([`Manifest`]): the software (version, commit, build profile), the host, the bed and run
//! ids, the effective configuration inline with its SHA-256, the schedule's SHA-256 (of the
//! `schedule.csv` the recording attaches), and the SHA-256 and size of every file the run
//! wrote. With `[integrity] signing_key` the manifest is signed ([`signing`]: ed25519,
//! `manifest.sig`). [`verify`] checks a directory against its manifest, and recomputes each
//! recording's result against its `summary.json` (`ptbd verify`).

pub mod signing;
pub mod verify;

use std::io::Read;
use std::path::{Component, Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::procedure::TestResult;
use ptbd_config::run::RunConfig;
use ptbd_report::file::FileError;

/// The manifest's file in a run directory.
pub const MANIFEST: &str = "manifest.json";
/// The manifest's signature beside it (hex of the 64-byte ed25519 signature of the manifest's
/// bytes).
pub const SIGNATURE: &str = "manifest.sig";

/// Every file a run writes into a cycle's or a test's directory, by name: what the manifest
/// lists when present.
pub const RUN_FILES: [&str; 7] = [
    crate::cycle::RECORDING,
    crate::cycle::SUMMARY,
    ptbd_report::report::REPORT_JSON,
    ptbd_report::report::REPORT_HTML,
    crate::procedure::RESULT_FILE,
    ptbd_report::rated_power::RESULT_JSON,
    ptbd_report::rated_power::RESULT_HTML,
];

/// The software that produced a result.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Software {
    /// `ptbd`.
    pub name: String,
    /// The crate's version.
    pub version: String,
    /// The git commit it was built from (`-dirty`: with changes to tracked files; `unknown`:
    /// not built from a checkout).
    pub commit: String,
    /// Cargo's build profile (`release`, `debug`).
    pub profile: String,
}

impl Software {
    /// This build.
    pub fn this() -> Self {
        Self {
            name: "ptbd".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            commit: env!("PTBD_COMMIT").into(),
            profile: env!("PTBD_BUILD_PROFILE").into(),
        }
    }
}

/// A file of the run.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileEntry {
    /// Its path relative to the run directory, `/`-separated.
    pub path: String,
    /// Its size, bytes.
    pub size_bytes: u64,
    /// SHA-256 of its bytes, lowercase hex.
    pub sha256: String,
}

/// What `manifest.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// The software that ran the test.
    pub software: Software,
    /// The host it ran on.
    pub host: String,
    /// The bed.
    pub bed: String,
    /// The run's id.
    pub run_id: String,
    /// The effective configuration (TOML, as the recordings keep it).
    pub config: String,
    /// SHA-256 of `config`.
    pub config_sha256: String,
    /// SHA-256 of the schedule as recorded (`schedule.csv`, [`ptbd_record::schedule_sha256`]);
    /// none for the rated-power procedure, whose tests have no schedule.
    pub schedule_sha256: Option<String>,
    /// Every file the run wrote, in order of path.
    pub files: Vec<FileEntry>,
}

/// What a run is, for its manifest.
#[derive(Debug, Clone, Copy)]
pub struct Run<'a> {
    /// The effective configuration.
    pub config: &'a RunConfig,
    /// The bed.
    pub bed: &'a str,
    /// The run's id.
    pub run_id: u64,
    /// The schedule driven (none: the rated-power procedure).
    pub schedule: Option<&'a ptbd_core::schedule::Schedule>,
}

/// SHA-256 (lowercase hex) and size of the file at `path`, read in blocks.
pub fn hash_file(path: &Path) -> std::io::Result<(String, u64)> {
    let mut file = std::fs::File::open(path)?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut size = 0u64;
    loop {
        let n = file.read(&mut buf)?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
        size += n as u64;
    }
    Ok((hex::encode(hasher.finalize()), size))
}

/// The host's name (empty if the OS gives none).
fn host_name() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: the buffer and its length; gethostname writes at most that many bytes.
    let rc = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    if rc != 0 {
        return String::new();
    }
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    String::from_utf8_lossy(&buf[..end]).into_owned()
}

/// Whether `path` (relative, from a manifest or `test.json`) stays inside its directory.
pub fn is_inside(path: &Path) -> bool {
    path.components().all(|c| matches!(c, Component::Normal(_)))
}

/// The files the run wrote into `dir`: the [`RUN_FILES`] present in it and, for a test of
/// several cycles, in each cycle's directory that its `test.json` names. Relative paths,
/// `/`-separated, sorted.
pub fn run_files(dir: &Path) -> Vec<String> {
    let mut dirs = vec![PathBuf::new()];
    if let Some(test) = std::fs::read_to_string(dir.join(crate::procedure::RESULT_FILE))
        .ok()
        .and_then(|t| serde_json::from_str::<TestResult>(&t).ok())
    {
        dirs.extend(
            test.cycles
                .iter()
                .map(|c| PathBuf::from(&c.directory))
                .filter(|d| !d.as_os_str().is_empty() && is_inside(d)),
        );
    }
    let mut files: Vec<String> = dirs
        .iter()
        .flat_map(|d| RUN_FILES.iter().map(move |name| d.join(name)))
        .filter(|p| dir.join(p).is_file())
        .map(|p| {
            p.components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect::<Vec<_>>()
                .join("/")
        })
        .collect();
    files.sort();
    files.dedup();
    files
}

/// Why a run could not be sealed ([`seal`]): its signing key does not load, a file of the run
/// cannot be hashed, or the manifest or its signature cannot be written.
#[derive(Debug, thiserror::Error)]
pub enum SealError {
    /// The configured signing key does not load.
    #[error("integrity.signing_key: {0}")]
    SigningKey(#[source] signing::SigningError),
    /// A file of the run could not be read to hash it, or the manifest or its signature not
    /// serialised or written.
    #[error(transparent)]
    File(#[from] FileError),
}

impl Manifest {
    /// The manifest of `run` in `dir`, every file of [`run_files`] hashed.
    pub fn of(dir: &Path, run: &Run) -> Result<Self, SealError> {
        let config = run.config.to_toml();
        let files = run_files(dir)
            .into_iter()
            .map(|path| {
                let file = dir.join(&path);
                let (sha256, size_bytes) = hash_file(&file).map_err(FileError::read(&file))?;
                Ok(FileEntry {
                    path,
                    size_bytes,
                    sha256,
                })
            })
            .collect::<Result<_, SealError>>()?;
        Ok(Self {
            software: Software::this(),
            host: host_name(),
            bed: run.bed.to_owned(),
            run_id: run.run_id.to_string(),
            config_sha256: ptbd_record::sha256_hex(config.as_bytes()),
            config,
            schedule_sha256: run.schedule.map(ptbd_record::schedule_sha256),
            files,
        })
    }
}

/// Writes `dir/manifest.json` for `run` (atomically) and, with `signing_key`, its signature
/// `dir/manifest.sig`; the last thing a run writes. Returns the manifest's path.
pub fn seal(dir: &Path, run: &Run, signing_key: Option<&Path>) -> Result<PathBuf, SealError> {
    let key = signing_key
        .map(|k| signing::load_signing_key(k).map_err(SealError::SigningKey))
        .transpose()?;
    let manifest = Manifest::of(dir, run)?;
    let path = dir.join(MANIFEST);
    let text = ptbd_report::file::json_text(&path, &manifest)?;
    let signature = dir.join(SIGNATURE);
    // An old signature never stands beside a new manifest.
    let _ = std::fs::remove_file(&signature);
    ptbd_report::file::write(&path, &text)?;
    if let Some(key) = key {
        ptbd_report::file::write(&signature, &(signing::sign(&key, text.as_bytes()) + "\n"))?;
    }
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Run 1 of bed `bed1` with `config`, no schedule.
    fn run_of(config: &RunConfig) -> Run<'_> {
        Run {
            config,
            bed: "bed1",
            run_id: 1,
            schedule: None,
        }
    }

    #[test]
    fn a_signing_key_that_does_not_load_stops_the_seal_before_anything_is_written() {
        let dir = std::env::temp_dir().join(format!("ptbd-seal-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let config = RunConfig::new(200.0);
        let run = run_of(&config);
        let e = seal(&dir, &run, Some(&dir.join("missing.pem"))).unwrap_err();
        assert!(
            matches!(
                &e,
                SealError::SigningKey(signing::SigningError::Read { .. })
            ),
            "{e:?}"
        );
        assert!(!dir.join(MANIFEST).exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_run_directory_that_is_gone_fails_the_seal_naming_the_manifest() {
        let dir = std::env::temp_dir().join(format!("ptbd-seal-gone-{}", std::process::id()));
        let config = RunConfig::new(200.0);
        let run = run_of(&config);
        let e = seal(&dir, &run, None).unwrap_err();
        assert!(
            matches!(&e, SealError::File(FileError::Write(w)) if w.path == dir.join(MANIFEST)),
            "{e:?}"
        );
        assert!(
            e.to_string()
                .starts_with(&format!("cannot write {}: ", dir.join(MANIFEST).display())),
            "{e}"
        );
    }
}
