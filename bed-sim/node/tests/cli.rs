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

#[test]
fn an_invalid_configuration_names_its_file_field_and_rule_and_exits_2() {
    let dir = std::env::temp_dir().join(format!("bed-sim-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let invalid = dir.join("invalid.toml");
    let hybrid = std::fs::read_to_string(HYBRID).unwrap();
    std::fs::write(
        &invalid,
        hybrid.replace("physics_rate_hz = 10000", "physics_rate_hz = 0"),
    )
    .unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_bed-sim"))
        .arg("--config")
        .arg(&invalid)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(&format!(
            "error: {}: physics_rate_hz must be within [1, ",
            invalid.display()
        )) && stderr.contains("got 0"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
