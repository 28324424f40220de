//! `ptb_protocol::decode::<DaemonView>` on any bytes: never panics, and what decodes round trips.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| ptbd_fuzz::round_trip::<ptb_protocol::DaemonView>(data));
