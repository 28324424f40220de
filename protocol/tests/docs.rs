//! The Python example of docs/protocol.md (section 7) runs and decodes the crate's golden
//! measurement, so the documented offsets cannot drift from the code.

use std::process::Command;

const PROTOCOL_MD: &str = include_str!("../../docs/protocol.md");

/// The first ```python block after `heading`.
fn python_block(heading: &str) -> &'static str {
    let section = &PROTOCOL_MD[PROTOCOL_MD.find(heading).expect("section")..];
    let start = section.find("```python\n").expect("python block") + "```python\n".len();
    let len = section[start..].find("```").expect("end of block");
    &section[start..start + len]
}

#[test]
fn the_documented_python_decoder_reads_the_golden_measurement() {
    let code = python_block("## 7. Example: decoding a `DynoMeasurement` in Python");
    let out = Command::new("python3")
        .arg("-c")
        .arg(code)
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn the_documented_golden_measurement_is_the_crates() {
    // The hex of the example is the encoding of the crate's golden measurement.
    let code = python_block("## 7. Example: decoding a `DynoMeasurement` in Python");
    let hex_start = code.find("bytes.fromhex(").expect("golden hex") + "bytes.fromhex(".len();
    let hex_end = hex_start + code[hex_start..].find(')').expect("end of hex");
    let hex: String = code[hex_start..hex_end]
        .split('"')
        .skip(1)
        .step_by(2)
        .collect();
    let bytes: Vec<u8> = (0..hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).expect("hex"))
        .collect();
    let m = ptb_protocol::decode::<ptb_protocol::DynoMeasurement>(&bytes).expect("valid");
    assert_eq!(m.run_id, 1_765_787_000_123);
    assert_eq!(m.setpoint_sequence, 4);
    assert_eq!(ptb_protocol::encode(&m), bytes);
}
