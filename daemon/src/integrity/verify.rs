//! `ptbd verify RUN_DIR`: a run directory checked against its manifest — the signature (with a
//! public key), the configuration's hash, every file's size and SHA-256, each recording's
//! configuration and schedule hashes against the manifest's, and each recording's result
//! recomputed (as `ptbd report` does) against the `summary.json` beside it. The first mismatch
//! is named.

use std::path::{Path, PathBuf};

use ed25519_dalek::VerifyingKey;
use serde_json::Value;

use super::{hash_file, is_inside, signing, Manifest, MANIFEST, SIGNATURE};
use crate::cycle::{RECORDING, SUMMARY};
use ptbd_record::sha256_hex;
use ptbd_report::report;

/// Why a directory did not verify.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Failure {
    /// Not something to verify: no run directory, no manifest, an unreadable key (exit 2).
    BadInput(String),
    /// The directory differs from what its manifest or its recordings say: the first
    /// mismatch (exit 1).
    Mismatch(String),
}

/// What a verified directory held.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Verified {
    /// Files whose hash was checked.
    pub files: usize,
    /// Recordings whose result was recomputed against their summary.
    pub recordings: usize,
    /// Whether the signature was checked.
    pub signed: bool,
}

/// The summary's keys that are its result, compared with the recording's (what depends on the
/// machine — wall time, the loop's timing — or on what only the live run saw — rejected
/// messages, the recording's record counts — is not).
const RESULT_KEYS: [&str; 22] = [
    "schedule",
    "rated_power_kw",
    "duration_s",
    "schedule_duration_s",
    "system_work_kwh",
    "wheel_hub_positive_work_kwh",
    "wheel_hub_negative_work_kwh",
    "reference_work_kwh",
    "work_ratio",
    "speed_r2",
    "speed_slope",
    "speed_intercept_kmh",
    "max_speed_deviation_kmh",
    "tolerance_violations",
    "violations",
    "excused_s",
    "steps",
    "rate_hz",
    "bed",
    "storage_soc_start",
    "storage_soc_end",
    "storage_energy_change_kwh",
];

/// Relative difference two results' numbers may have (the recomputation is the run's own code
/// over the recorded values: in practice they are equal).
const RELATIVE_TOLERANCE: f64 = 1e-9;

fn mismatch<T>(text: String) -> Result<T, Failure> {
    Err(Failure::Mismatch(text))
}

/// Verifies `dir` against its manifest; with `public_key`, its signature first.
pub fn verify(dir: &Path, public_key: Option<&VerifyingKey>) -> Result<Verified, Failure> {
    if !dir.is_dir() {
        return Err(Failure::BadInput(format!(
            "{} is not a directory",
            dir.display()
        )));
    }
    let manifest_path = dir.join(MANIFEST);
    let bytes = std::fs::read(&manifest_path).map_err(|e| {
        Failure::BadInput(format!(
            "{}: {e} (every run directory ptbd writes has one)",
            manifest_path.display()
        ))
    })?;
    if let Some(key) = public_key {
        let text = std::fs::read_to_string(dir.join(SIGNATURE))
            .or_else(|e| mismatch(format!("{SIGNATURE}: {e}: the manifest is not signed")))?;
        signing::check(key, &bytes, &text).or_else(|e| mismatch(format!("{SIGNATURE}: {e}")))?;
    }
    let manifest: Manifest = serde_json::from_slice(&bytes)
        .or_else(|e| mismatch(format!("{MANIFEST}: not a manifest: {e}")))?;
    if sha256_hex(manifest.config.as_bytes()) != manifest.config_sha256 {
        return mismatch(format!(
            "{MANIFEST}: config_sha256 is not the SHA-256 of its config"
        ));
    }
    for file in &manifest.files {
        check_file(dir, &file.path, file.size_bytes, &file.sha256)?;
    }
    let recordings: Vec<&str> = manifest
        .files
        .iter()
        .map(|f| f.path.as_str())
        .filter(|p| p.rsplit('/').next() == Some(RECORDING))
        .collect();
    for path in &recordings {
        check_recording(dir, path, &manifest)?;
    }
    Ok(Verified {
        files: manifest.files.len(),
        recordings: recordings.len(),
        signed: public_key.is_some(),
    })
}

fn check_file(dir: &Path, path: &str, size_bytes: u64, sha256: &str) -> Result<(), Failure> {
    if !is_inside(Path::new(path)) {
        return mismatch(format!("{MANIFEST}: {path:?} is outside the run directory"));
    }
    let (hash, size) = hash_file(&dir.join(path)).or_else(|e| mismatch(format!("{path}: {e}")))?;
    if size != size_bytes {
        return mismatch(format!(
            "{path}: {size} bytes, the manifest says {size_bytes}"
        ));
    }
    if hash != sha256 {
        return mismatch(format!(
            "{path}: SHA-256 {hash}, the manifest says {sha256}"
        ));
    }
    Ok(())
}

/// The recording at `path`: its hashes against the manifest's, its result recomputed against
/// the summary beside it.
fn check_recording(dir: &Path, path: &str, manifest: &Manifest) -> Result<(), Failure> {
    let file = dir.join(path);
    let bytes = std::fs::read(&file).or_else(|e| mismatch(format!("{path}: {e}")))?;
    let rec = ptbd_record::reader::read(&bytes)
        .or_else(|e| mismatch(format!("{path}: not a recording: {e}")))?;
    if rec.meta.config_sha256.as_deref() != Some(manifest.config_sha256.as_str()) {
        return mismatch(format!(
            "{path}: its configuration's SHA-256 {} is not the manifest's {}",
            rec.meta.config_sha256.as_deref().unwrap_or("(none)"),
            manifest.config_sha256
        ));
    }
    if sha256_hex(rec.meta.config.as_bytes()) != manifest.config_sha256 {
        return mismatch(format!("{path}: its configuration is not the manifest's"));
    }
    if rec.meta.schedule_sha256.as_deref() != Some(rec.schedule_sha256.as_str()) {
        return mismatch(format!(
            "{path}: its schedule.csv's SHA-256 {} is not its metadata's {}",
            rec.schedule_sha256,
            rec.meta.schedule_sha256.as_deref().unwrap_or("(none)")
        ));
    }
    // The rated-power procedure's recording holds the service's transitions only.
    if let Some(schedule) = &manifest.schedule_sha256 {
        if &rec.schedule_sha256 != schedule {
            return mismatch(format!(
                "{path}: its schedule's SHA-256 {} is not the manifest's {schedule}",
                rec.schedule_sha256
            ));
        }
    }
    let summary_path = sibling(path, SUMMARY);
    let Some(entry) = manifest
        .files
        .iter()
        .find(|f| Path::new(&f.path) == summary_path)
    else {
        return Ok(());
    };
    let written: Value = std::fs::read(dir.join(&entry.path))
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .map_or_else(|| mismatch(format!("{}: not JSON", entry.path)), Ok)?;
    // The rated-power procedure's summary is its own (`ProcedureSummary`): its numbers are in
    // rated_power.json, covered by the hashes.
    if written.get("procedure").is_some() {
        return Ok(());
    }
    let recomputed = serde_json::to_value(report::summarize(&rec))
        .or_else(|e| mismatch(format!("{path}: {e}")))?;
    compare(&entry.path, &written, &recomputed)
}

/// `name` in the directory of `path`.
fn sibling(path: &str, name: &str) -> PathBuf {
    Path::new(path).parent().unwrap_or(Path::new("")).join(name)
}

/// The first result key where `written` (summary.json) and `recomputed` (from the recording)
/// differ; a summary that says VALID of a run its recording does not find valid.
fn compare(path: &str, written: &Value, recomputed: &Value) -> Result<(), Failure> {
    for key in RESULT_KEYS {
        let (a, b) = (&written[key], &recomputed[key]);
        if !same(a, b) {
            return mismatch(format!("{path}: `{key}` is {a}, the recording gives {b}"));
        }
    }
    if written["valid"] == true && recomputed["valid"] != true {
        return mismatch(format!(
            "{path}: says VALID, the recording gives INVALID: {}",
            recomputed["invalid_reasons"]
        ));
    }
    Ok(())
}

/// Equal JSON values, numbers within [`RELATIVE_TOLERANCE`].
fn same(a: &Value, b: &Value) -> bool {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => match (x.as_f64(), y.as_f64()) {
            (Some(x), Some(y)) => {
                x == y || (x - y).abs() <= RELATIVE_TOLERANCE * x.abs().max(y.abs())
            }
            _ => x == y,
        },
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(x, y)| same(x, y))
        }
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| same(v, w)))
        }
        _ => a == b,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn results_compare_key_by_key_and_valid_only_with_a_valid_recording() {
        let written = json!({"system_work_kwh": 10.0, "steps": 100, "valid": true,
                             "violations": [{"start_s": 1.0}]});
        let same_run = json!({"system_work_kwh": 10.0 + 1e-12, "steps": 100, "valid": true,
                              "violations": [{"start_s": 1.0}]});
        assert_eq!(compare("s", &written, &same_run), Ok(()));
        let edited = json!({"system_work_kwh": 10.5, "steps": 100, "valid": true,
                            "violations": [{"start_s": 1.0}]});
        let Err(Failure::Mismatch(m)) = compare("s", &edited, &same_run) else {
            panic!("an edited work passed");
        };
        assert!(m.contains("`system_work_kwh` is 10.5"), "{m}");
        let invalid = json!({"system_work_kwh": 10.0, "steps": 100, "valid": false,
                             "invalid_reasons": ["x"], "violations": [{"start_s": 1.0}]});
        assert!(compare("s", &written, &invalid).is_err());
        // A summary may be stricter than its recording (it knows of dropped records).
        assert_eq!(compare("s", &invalid, &same_run), Ok(()));
    }
}
