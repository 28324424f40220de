//! A test configuration (`configs/daemon/*.toml`) as `ptbd run` and `check-config` read it:
//! `RunConfig::parse` (TOML and every rule), then for a valid one the TOML a recording keeps of
//! it (`to_toml`), which must parse back to the same configuration, and `build` (the schedule
//! resolved, the controller built) when the schedule is a named one rather than a file.
#![no_main]

use libfuzzer_sys::fuzz_target;
use ptbd_config::run::RunConfig;

/// Schedule names `catalog::resolve` knows; anything else names a file, which this target does
/// not read (the schedule targets fuzz the files' contents).
const NAMED_SCHEDULES: [&str; 4] = ["default", "cwtvc", "whvc", "whvc-931-1800"];

fuzz_target!(|data: &[u8]| {
    let Some(text) = ptbd_fuzz::text(data) else {
        return;
    };
    let Ok(config) = RunConfig::parse(text, "fuzz.toml") else {
        return;
    };
    let kept = config.to_toml();
    let back = RunConfig::parse(&kept, "kept.toml")
        .unwrap_or_else(|e| panic!("the TOML kept of a valid configuration fails: {e}\n{kept}"));
    assert_eq!(
        back, config,
        "the kept TOML reads back differently:\n{kept}"
    );
    if NAMED_SCHEDULES.contains(&config.schedule.as_str()) {
        let _ = config.build();
    }
});
