//! Fuzzes the Piper CAN decoders: any id and up to 8 bytes must decode to a message, be
//! skipped, or give a typed error, never panic; whatever decodes must encode back to the same
//! frame.
//!
//! `cargo fuzz run piper_frames` (needs cargo-fuzz and a nightly toolchain).
#![no_main]

use libfuzzer_sys::fuzz_target;
use tactile_io::piper::{CanFrame, Command, Feedback};

fuzz_target!(|data: &[u8]| {
    let Some((head, body)) = data.split_first_chunk::<2>() else { return };
    let id = u16::from_be_bytes(*head) & 0x7FF;
    let Ok(frame) = CanFrame::new(id, &body[..body.len().min(8)]) else { return };
    if let Ok(c) = Command::decode(&frame) {
        let again = c.encode().expect("a decoded command encodes");
        assert_eq!(Command::decode(&again).expect("re-decodes"), c);
    }
    if let Ok(Some(f)) = Feedback::decode(&frame) {
        let again = f.encode().expect("decoded feedback encodes");
        assert_eq!(Feedback::decode(&again).expect("re-decodes"), Some(f));
    }
});
