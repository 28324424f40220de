//! `ptbd recover` on a damaged recording: the bytes as the input file, `ptbd_record::recover` into
//! a second file. Whatever the input, a recovery that succeeds writes a complete MCAP file: it
//! reads to its end with every check on (end magic included), and recovering it again gives
//! the same messages.
#![no_main]

use libfuzzer_sys::fuzz_target;
use ptbd_record::recover;

/// The messages of a complete MCAP file (topic, log time, data), read with every check on.
fn messages(bytes: &[u8]) -> Vec<(String, u64, Vec<u8>)> {
    mcap::MessageStream::new(bytes)
        .expect("a recovered file starts as MCAP")
        .map(|m| {
            let m = m.expect("a recovered file reads to its end");
            (m.channel.topic.clone(), m.log_time, m.data.into_owned())
        })
        .collect()
}

fuzz_target!(|data: &[u8]| {
    let (input, output, again) = (
        ptbd_fuzz::scratch("damaged.mcap"),
        ptbd_fuzz::scratch("recovered.mcap"),
        ptbd_fuzz::scratch("recovered-again.mcap"),
    );
    std::fs::write(&input, data).expect("scratch file");
    if recover(&input, &output).is_err() {
        return;
    }
    let recovered = std::fs::read(&output).expect("the recovered file");
    let first = messages(&recovered);
    recover(&output, &again).expect("a recovered file recovers");
    let second = messages(&std::fs::read(&again).expect("the file recovered again"));
    assert_eq!(
        first, second,
        "recovering a recovered file changes its messages"
    );
});
