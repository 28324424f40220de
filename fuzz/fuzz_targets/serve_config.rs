//! A service configuration (`configs/daemon/serve*.toml`) as `ptbd serve` reads it:
//! `ServeConfig::parse` (TOML and every rule, all errors at once).
#![no_main]

use libfuzzer_sys::fuzz_target;
use ptbd_config::serve::ServeConfig;

fuzz_target!(|data: &[u8]| {
    if let Some(text) = ptbd_fuzz::text(data) {
        let _ = ServeConfig::parse(text, "fuzz.toml");
    }
});
