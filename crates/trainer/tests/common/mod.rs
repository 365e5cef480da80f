//! What several integration tests of the trainer share: small procedural episodes.

use std::path::{Path, PathBuf};

use tactile_io::demo::DemoConfig;
use tactile_io::episode::{EpisodeWriter, WriterConfig};
use tactile_io::payload::EpisodeOutcome;

/// Four 40-frame episodes of two tasks (`a`, `b`) in `<dir>/data`; returns that folder.
pub(crate) fn episodes(dir: &Path) -> PathBuf {
    let data = dir.join("data");
    std::fs::create_dir_all(&data).unwrap();
    for (i, task) in ["a", "a", "b", "b"].iter().enumerate() {
        let demo = DemoConfig { n_frames: 40, seed: i as u64, ..DemoConfig::tiny() };
        let mut meta = demo.meta();
        meta.task = task.to_string();
        let mut w =
            EpisodeWriter::create(data.join(format!("{task}_{i}.mcap")), meta, &WriterConfig::default()).unwrap();
        for f in demo.frames() {
            w.write_frame(&f).unwrap();
        }
        w.finish(&EpisodeOutcome { success: Some(true), failure_reason: None }).unwrap();
    }
    data
}
