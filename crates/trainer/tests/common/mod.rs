//! What several integration tests (and the `ranks` bench) of the trainer share: small
//! procedural episodes, and a Stage 2 run on them.

use std::path::{Path, PathBuf};

use tactile_io::demo::DemoConfig;
use tactile_io::episode::{EpisodeWriter, WriterConfig};
use tactile_io::payload::EpisodeOutcome;
use trainer::stage2::Stage2Config;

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

/// A two-step Stage 1 run on `data` into `out` (what the Stage 2 and RDP tests freeze).
#[allow(dead_code, reason = "not every test crate that includes this module trains a Stage 1")]
pub(crate) fn stage1(data: &Path, out: &Path) {
    let mut c = trainer::stage1::Stage1Config::smoke();
    c.data.dir = data.display().to_string();
    c.data.held_out_fraction = 0.5;
    c.train.max_steps = 2;
    c.train.threads = 1;
    c.output.dir = out.display().to_string();
    trainer::stage1::train(&c, &trainer::stage1::RunOptions::quiet_cpu()).unwrap();
}

/// `base` run on `root`'s episodes (`<root>/data`, see [`episodes`]), its Stage 1 run
/// (`<root>/stage1`) and cache (`<root>/cache`), into `<root>/<out>`, on `workers` thread
/// workers of one thread each.
#[allow(dead_code, reason = "not every test crate that includes this module runs Stage 2 on it")]
pub(crate) fn stage2_on(root: &Path, mut base: Stage2Config, out: &str, workers: usize) -> Stage2Config {
    base.data.dir = root.join("data").display().to_string();
    base.data.stage1 = root.join("stage1").display().to_string();
    base.data.cache_dir = root.join("cache").display().to_string();
    base.train.workers = workers;
    base.train.threads = 1;
    base.output_dir = root.join(out).display().to_string();
    base
}
