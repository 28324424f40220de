//! Integrity and traceability with real runs and the real binary: every run directory gets
//! `manifest.json` (signed with `[integrity] signing_key`), the recording's metadata holds the
//! configuration's and the schedule's hashes, and `ptbd verify` catches a flipped byte in the
//! recording, an edited summary (also with its manifest rehashed: the result recomputed from
//! the recording differs), a removed file and a forged signature.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::Instant;

use common::{json, ptbd, ptbd_ok, scratch};

const CONFIGS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs");

/// A short schedule (80 s) for the parallel hybrid: a run of a few seconds.
const SHORT: &str =
    "time_s,speed_kmh,gradient_percent\n0,0,0\n3,0,0\n30,60,2\n55,60,0\n75,0,-1\n80,0,0\n";

/// A key pair made by `ptbd keygen` in `dir/keys`: (private, public).
fn keygen(dir: &Path) -> (PathBuf, PathBuf) {
    let keys = dir.join("keys");
    ptbd_ok(&["keygen", "--out", keys.to_str().unwrap()]);
    (keys.join("signing-key.pem"), keys.join("public-key.pem"))
}

/// `ptbd run --bed inproc` of the shipped lock-step configuration on `schedule` (a file, or a
/// schedule's name), signed with `key`, into `out`.
fn signed_run(out: &Path, schedule: &str, key: &Path) {
    let text = std::fs::read_to_string(format!("{CONFIGS}/daemon/lockstep.toml")).unwrap();
    let mut config: toml::Table = text.parse().unwrap();
    config["schedule"] = schedule.into();
    config.insert("certification".into(), false.into());
    config["bed"]["sim_config"] = format!("{CONFIGS}/bed-sim/parallel-hybrid.toml").into();
    let mut integrity = toml::Table::new();
    integrity.insert("signing_key".into(), key.to_str().unwrap().into());
    config.insert("integrity".into(), integrity.into());
    let path = out.with_extension("toml");
    std::fs::write(&path, toml::to_string(&config).unwrap()).unwrap();
    common::run_inproc_config(&path, out);
}

fn verify(dir: &Path, public_key: Option<&Path>) -> Output {
    let mut args = vec!["verify", dir.to_str().unwrap()];
    if let Some(k) = public_key {
        args.extend(["--public-key", k.to_str().unwrap()]);
    }
    ptbd(&args)
}

/// Asserts `ptbd verify` exits 1 naming `what`.
fn caught(dir: &Path, public_key: Option<&Path>, what: &str) {
    let o = verify(dir, public_key);
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        o.status.code(),
        Some(1),
        "{out}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        out.starts_with("NOT verified: ") && out.contains(what),
        "{out}"
    );
}

/// A copy of the run directory `from` at `to` (flat: a single cycle's files).
fn copy(from: &Path, to: &Path) -> PathBuf {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), to.join(entry.file_name())).unwrap();
    }
    to.to_owned()
}

/// Rewrites the manifest's entry of `file` with its present hash and size (what someone who
/// edits a result and the unsigned manifest would do).
fn rehash(dir: &Path, file: &str) {
    let mut manifest = json(&dir.join("manifest.json"));
    let (sha256, size) = ptbd::integrity::hash_file(&dir.join(file)).unwrap();
    for entry in manifest["files"].as_array_mut().unwrap() {
        if entry["path"] == file {
            entry["sha256"] = sha256.clone().into();
            entry["size_bytes"] = size.into();
        }
    }
    std::fs::write(
        dir.join("manifest.json"),
        serde_json::to_string_pretty(&manifest).unwrap(),
    )
    .unwrap();
}

#[test]
fn a_run_verifies_and_each_tampering_is_caught() {
    let dir = scratch("integrity");
    let (private, public) = keygen(&dir);
    let schedule = dir.join("short.csv");
    std::fs::write(&schedule, SHORT).unwrap();
    let run = dir.join("run");
    signed_run(&run, schedule.to_str().unwrap(), &private);

    // The manifest: the software, the run, the configuration inline with its hash, and every
    // file the run wrote (not the configuration or schedule files beside it).
    let manifest = json(&run.join("manifest.json"));
    let files: Vec<&str> = manifest["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["path"].as_str().unwrap())
        .collect();
    assert_eq!(files, ["recording.mcap", "summary.json", "test.json"]);
    assert_eq!(manifest["software"]["name"], "ptbd");
    assert!(
        manifest["software"]["commit"].as_str().unwrap().len() >= 40,
        "{manifest}"
    );
    assert_eq!(manifest["bed"], "bed1");
    let summary = json(&run.join("summary.json"));
    assert_eq!(manifest["run_id"], json(&run.join("test.json"))["run_id"]);
    let config = manifest["config"].as_str().unwrap();
    assert_eq!(
        manifest["config_sha256"],
        ptbd_record::sha256_hex(config.as_bytes())
    );
    assert!(
        config.contains("signing_key"),
        "the effective configuration, inline"
    );
    // The recording's metadata holds the same hashes.
    let rec =
        ptbd_record::reader::read(&std::fs::read(run.join("recording.mcap")).unwrap()).unwrap();
    assert_eq!(
        rec.meta.config_sha256.as_deref(),
        manifest["config_sha256"].as_str()
    );
    assert_eq!(
        rec.meta.schedule_sha256.as_deref(),
        manifest["schedule_sha256"].as_str()
    );
    assert_eq!(
        rec.meta.schedule_sha256.as_deref(),
        Some(rec.schedule_sha256.as_str())
    );
    assert_eq!(summary["steps"], 8000);

    // As written: verified, with and without the key.
    for key in [None, Some(public.as_path())] {
        let o = verify(&run, key);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stdout));
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(
            out.starts_with("verified: ")
                && out.contains("3 files hashed, 1 recordings recomputed"),
            "{out}"
        );
    }

    // One flipped byte in the middle of the recording.
    let flipped = copy(&run, &dir.join("flipped"));
    let mut bytes = std::fs::read(flipped.join("recording.mcap")).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0x01;
    std::fs::write(flipped.join("recording.mcap"), bytes).unwrap();
    caught(&flipped, None, "recording.mcap: SHA-256");

    // An edited summary: its hash; and with the manifest's entry rewritten (unsigned), the
    // result recomputed from the recording.
    let edited = copy(&run, &dir.join("edited"));
    let mut s = summary.clone();
    let work = s["system_work_kwh"].as_f64().unwrap();
    s["system_work_kwh"] = (work * 1.02).into();
    std::fs::write(
        edited.join("summary.json"),
        serde_json::to_string_pretty(&s).unwrap(),
    )
    .unwrap();
    caught(&edited, None, "summary.json: ");
    rehash(&edited, "summary.json");
    caught(&edited, None, "summary.json: `system_work_kwh` is");
    // ... which the signature catches first.
    caught(
        &edited,
        Some(public.as_path()),
        "manifest.sig: the signature is not the key's",
    );

    // A removed file.
    let removed = copy(&run, &dir.join("removed"));
    std::fs::remove_file(removed.join("test.json")).unwrap();
    caught(&removed, None, "test.json: No such file");

    // A forged signature: the manifest edited and signed with another key.
    let forged = copy(&run, &dir.join("forged"));
    let (other, _) = keygen(&dir.join("other"));
    let mut m = manifest.clone();
    m["host"] = "elsewhere".into();
    let text = serde_json::to_string_pretty(&m).unwrap() + "\n";
    std::fs::write(forged.join("manifest.json"), &text).unwrap();
    let key = ptbd::integrity::signing::load_signing_key(&other).unwrap();
    std::fs::write(
        forged.join("manifest.sig"),
        ptbd::integrity::signing::sign(&key, text.as_bytes()),
    )
    .unwrap();
    caught(
        &forged,
        Some(public.as_path()),
        "manifest.sig: the signature is not the key's",
    );
    // Without a signature at all.
    std::fs::remove_file(forged.join("manifest.sig")).unwrap();
    caught(
        &forged,
        Some(public.as_path()),
        "manifest.sig: No such file",
    );

    // Bad input: exit 2, naming what.
    let o = verify(&dir.join("keys"), None);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("manifest.json"));
    let o = verify(&run, Some(private.as_path()));
    assert_eq!(o.status.code(), Some(2), "a private key is no public key");
    assert!(String::from_utf8_lossy(&o.stderr).contains("--public-key"));
}

/// A full cycle (the default schedule, 1800 s at 100 Hz, in process), verified; the time
/// `ptbd verify` takes on it is printed for the notes (no timed assertion).
#[test]
fn measure_verify_on_a_full_cycle() {
    let dir = scratch("integrity-full");
    let (private, public) = keygen(&dir);
    let run = dir.join("run");
    signed_run(&run, "default", &private);
    let size = std::fs::metadata(run.join("recording.mcap")).unwrap().len();
    let t0 = Instant::now();
    let o = verify(&run, Some(public.as_path()));
    let elapsed = t0.elapsed();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stdout));
    let steps = json(&run.join("summary.json"))["steps"].as_u64().unwrap();
    assert_eq!(steps, 180_000);
    eprintln!(
        "ptbd verify of a full cycle ({steps} steps, recording {:.1} MB): {:.2} s",
        size as f64 / 1e6,
        elapsed.as_secs_f64()
    );
}
