//! Fuzzes the episode reader: any bytes must give frames or a typed error, never a panic,
//! an abort or an unbounded allocation.
//!
//! Seeds: `cargo xtask gen-broken-corpus --out crates/tactile-io/fuzz/corpus/episode_reader`
//! then `cargo fuzz run episode_reader` (needs cargo-fuzz and a nightly toolchain).
#![no_main]

use libfuzzer_sys::fuzz_target;
use tactile_io::episode::{EpisodeReader, SyncConfig};

fuzz_target!(|data: &[u8]| {
    let Ok(reader) = EpisodeReader::from_bytes("fuzz.mcap", data.to_vec()) else { return };
    for sample in reader.samples() {
        if sample.is_err() {
            break;
        }
    }
    if let Ok(frames) = reader.frames(SyncConfig::default()) {
        for frame in frames {
            if frame.is_err() {
                break;
            }
        }
    }
});
