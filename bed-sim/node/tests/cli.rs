//! The `bed-sim` binary's command line: an option outside its rule exits 2 naming the flag,
//! the field, the value and the rule.

use std::process::Command;

const HYBRID: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../configs/bed-sim/parallel-hybrid.toml"
);

#[test]
fn an_invalid_real_time_option_names_its_flag_and_exits_2() {
    for (flag, value, rule) in [
        ("--rate-hz", "0", "rate_hz = 0: must be in"),
        (
            "--setpoint-timeout-s",
            "11",
            "setpoint_timeout_s = 11: must be > 0 and at most 10 s",
        ),
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_bed-sim"))
            .args(["--config", HYBRID, "--clock", "realtime", flag, value])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{stderr}");
        assert!(
            stderr.contains(&format!("error: {flag}: {rule}")),
            "{stderr}"
        );
    }
}
