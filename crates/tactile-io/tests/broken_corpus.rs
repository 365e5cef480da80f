//! Replays the corpus of broken episodes under `fixtures/broken-episodes/`: each must fail with
//! its expected error kind, and the message must name the file and the channel/frame involved.

use std::path::{Path, PathBuf};

use tactile_io::corpus;
use tactile_io::episode::{EpisodeError, EpisodeReader, ErrorKind, SyncConfig};

fn corpus_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/broken-episodes")
}

/// Opens and reads every frame; returns the first error.
fn read_fully(path: &Path) -> Result<usize, EpisodeError> {
    let reader = EpisodeReader::open(path)?;
    let mut n = 0;
    for frame in reader.frames(SyncConfig::default())? {
        frame?;
        n += 1;
    }
    Ok(n)
}

#[derive(serde::Deserialize)]
struct Entry {
    file: String,
    expect: ErrorKind,
    mentions: Vec<String>,
}

#[test]
fn every_committed_broken_file_fails_clearly() {
    let manifest = std::fs::read_to_string(corpus_dir().join("manifest.json")).expect("corpus manifest");
    let entries: Vec<Entry> = serde_json::from_str(&manifest).unwrap();
    assert!(entries.len() >= 10, "corpus has {} cases", entries.len());
    for e in entries {
        let path = corpus_dir().join(&e.file);
        let err = match read_fully(&path) {
            Ok(n) => panic!("{} read as {n} valid frames", e.file),
            Err(err) => err,
        };
        assert_eq!(err.kind(), e.expect, "{}: {err}", e.file);
        let msg = err.to_string();
        assert!(msg.contains(&e.file), "{}: message does not name the file: {msg}", e.file);
        for m in &e.mentions {
            assert!(msg.contains(m.as_str()), "{}: message lacks `{m}`: {msg}", e.file);
        }
    }
}

#[test]
fn the_committed_corpus_is_what_the_generator_makes() {
    for case in corpus::broken_episodes() {
        let committed = std::fs::read(corpus_dir().join(case.name))
            .unwrap_or_else(|e| panic!("{}: {e}; run `cargo xtask gen-broken-corpus`", case.name));
        assert_eq!(committed, case.bytes, "{} is stale; run `cargo xtask gen-broken-corpus`", case.name);
    }
}

#[test]
fn the_valid_seed_reads_cleanly() {
    let reader = EpisodeReader::from_bytes("valid.mcap", corpus::valid_episode()).unwrap();
    assert_eq!(reader.frames(SyncConfig::default()).unwrap().count(), 12);
}

/// Every single-byte flip of the valid file either fails or reads the same frames: never
/// silently different data. (Covers framing, headers, chunk bodies, summary and footer.)
#[test]
fn no_single_byte_flip_yields_different_frames() {
    let valid = corpus::valid_episode();
    let reference: Vec<_> = EpisodeReader::from_bytes("v.mcap", valid.clone())
        .unwrap()
        .frames(SyncConfig::default())
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    let step = (valid.len() / 1500).max(1);
    for at in (0..valid.len()).step_by(step) {
        let mut bytes = valid.clone();
        bytes[at] ^= 0x10;
        let Ok(reader) = EpisodeReader::from_bytes("f.mcap", bytes) else { continue };
        let Ok(frames) = reader.frames(SyncConfig::default()) else { continue };
        let frames: Result<Vec<_>, _> = frames.collect();
        if let Ok(frames) = frames {
            // Bytes the reader does not interpret (e.g. the library string) may change freely,
            // but what it returns must be exactly the original.
            assert_eq!(frames, reference, "flip at byte {at} changed the data silently");
        }
    }
}
