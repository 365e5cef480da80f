//! Fuzzes the Xense bridge frame decoder: any header and payload bytes must give a reading or
//! a typed error, never a panic or an unbounded allocation.
//!
//! `cargo fuzz run xense_frames` (needs cargo-fuzz and a nightly toolchain).
#![no_main]

use libfuzzer_sys::fuzz_target;
use tactile_io::xense::{FrameHeader, HEADER_LEN};

fuzz_target!(|data: &[u8]| {
    let Some((header, payload)) = data.split_first_chunk::<HEADER_LEN>() else { return };
    let Ok(head) = FrameHeader::parse(header) else { return };
    let _ = head.reading(payload, head.image_hw);
    let _ = head.reading(&payload[..payload.len().min(head.payload_len)], (28, 16));
});
