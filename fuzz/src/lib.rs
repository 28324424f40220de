//! What the fuzz targets share: the round-trip property of the protocol's decoders, the text of
//! an input, and a scratch file for the commands that read and write files.

use std::fmt::Debug;
use std::path::PathBuf;

use ptb_protocol::{decode, encode, Message};

/// Decodes `data` as `M`; a message that decodes must re-encode to bytes that decode to the same
/// message, and those bytes must be what the message encodes to again (the encoding is
/// canonical: little endian, no padding).
pub fn round_trip<M: Message + PartialEq + Debug>(data: &[u8]) {
    let Ok(msg) = decode::<M>(data) else { return };
    let bytes = encode(&msg);
    let again = decode::<M>(&bytes)
        .unwrap_or_else(|e| panic!("{msg:?} re-encoded to {bytes:02x?}, which fails: {e}"));
    assert_eq!(again, msg, "the re-encoded message decodes differently");
    assert_eq!(encode(&again), bytes, "the encoding is not canonical");
}

/// The input as text (the parsers under test take `&str`); `None` when it is not UTF-8.
pub fn text(data: &[u8]) -> Option<&str> {
    std::str::from_utf8(data).ok()
}

/// A file of this process under the temporary directory (`TMPDIR`), for targets that go through
/// files as the CLI does; each call with the same `name` gives the same path.
pub fn scratch(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("ptbd-fuzz-{}-{name}", std::process::id()))
}
