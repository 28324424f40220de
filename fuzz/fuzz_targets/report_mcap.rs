//! `ptbd report` on a recording's bytes: `reader::read`, then the report (against itself as
//! the reference too, as `--reference` does) and its HTML page.
#![no_main]

use libfuzzer_sys::fuzz_target;
use ptbd_record::reader;
use ptbd_report::{html, report};

/// The default of `ptbd report --shift-margin-s`.
const SHIFT_MARGIN_S: f64 = ptbd_core::comparison::DEFAULT_SHIFT_MARGIN_S;

fuzz_target!(|data: &[u8]| {
    let Ok(recording) = reader::read(data) else {
        return;
    };
    let alone = report::report(&recording, None, SHIFT_MARGIN_S);
    let _ = html::report_html(&recording, &alone);
    let _ = report::report(&recording, Some(("self", &recording)), SHIFT_MARGIN_S);
});
