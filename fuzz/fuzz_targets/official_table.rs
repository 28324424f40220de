//! A table in the official Annex 1(b) layout (`time_s,speed_kmh,a0,a1,a2`, e.g.
//! `configs/cycles/whvc_931_1800.csv`) as `ptbd` resolves it: `OfficialTable::parse`, then the
//! schedule of the covered part and the complete WHVC (refused for a partial table) at the
//! ends of the rated-power range and in its middle.
#![no_main]

use libfuzzer_sys::fuzz_target;
use ptbd_core::schedule::official::OfficialTable;

fuzz_target!(|data: &[u8]| {
    let Some(text) = ptbd_fuzz::text(data) else {
        return;
    };
    let Ok(table) = OfficialTable::parse(text, "fuzz") else {
        return;
    };
    assert!(table.first_s() <= table.last_s());
    for rated_power_kw in [20.0, 200.0, 1000.0] {
        let part = table.schedule(rated_power_kw);
        let complete = table.complete_schedule(rated_power_kw);
        assert_eq!(complete.is_ok(), table.is_complete() && part.is_ok());
    }
});
