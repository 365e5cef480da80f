//! LeRobot v3.0 datasets in and out, without Python.
//!
//! - [`Dataset`] opens a dataset folder (`meta/info.json`, `meta/tasks.parquet`,
//!   `meta/episodes/**.parquet`, `data/**.parquet`, `videos/**.mp4`) and reads it one episode
//!   at a time, checking indices and times against `fps` and each video frame's presentation
//!   time against the frame it stands for.
//! - [`DatasetWriter`] writes one that LeRobot's `LeRobotDataset(root=...)` loads: parquet
//!   with the column types and `datasets` metadata LeRobot's writer leaves, the episodes of each
//!   camera back to back in one mp4 per file, and LeRobot's statistics ([`stats`]).
//! - [`convert`] maps such a dataset onto TacWAM's MCAP episodes and back (a [`Mapping`] says
//!   which feature is which stream).
//!
//! Parquet goes through Apache Arrow's Rust crates; video through the `ffmpeg` and `ffprobe`
//! programs (Debian's `ffmpeg` package), whose default RGB conversion is the one LeRobot's
//! decoders (torchcodec and PyAV) use: decoded frames agree with LeRobot's to 1e-5 of a level.
//!
//! ```
//! // A dataset written by LeRobot 0.4.4 itself (the repository's fixture).
//! let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/lerobot-v3/dataset");
//! let ds = lerobot::Dataset::open(root)?;
//! assert_eq!(ds.tasks(), ["pick up the chip", "wipe the board"]);
//! let mut cache = None;
//! let ep = ds.read_episode(1, &mut cache)?;
//! assert_eq!((ep.len(), ep.task.as_str()), (25, "wipe the board"));
//! let state = ep.row("observation.state", 0).unwrap();
//! assert_eq!(state[0], 0.5f64.sin() as f32); // sin(f / 10 + j + 0.5 e) for joint 0, frame 0, episode 1
//! # Ok::<(), lerobot::LeRobotError>(())
//! ```

pub mod convert;
pub mod dataset;
pub mod error;
pub mod meta;
pub mod stats;
pub mod table;
pub mod video;
pub mod writer;

pub use convert::{ExportReport, ImportReport, Mapping, export_dataset, import_dataset};
pub use dataset::{Dataset, EpisodeData, EpisodeInfo, VideoSpan};
pub use error::LeRobotError;
pub use meta::{Feature, Features, Info};
pub use writer::{DatasetConfig, DatasetWriter};

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Writes `bytes` to `path` through `<path>.partial` and a rename.
pub(crate) fn write_file(path: &Path, bytes: &[u8]) -> Result<(), LeRobotError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(LeRobotError::io(dir, "creating"))?;
    }
    let partial = partial_path(path);
    let mut file = File::create(&partial).map_err(LeRobotError::io(&partial, "creating"))?;
    file.write_all(bytes).and_then(|_| file.sync_all()).map_err(LeRobotError::io(&partial, "writing"))?;
    std::fs::rename(&partial, path).map_err(LeRobotError::io(path, "moving into place"))
}

/// `<path>.partial`: where a file or folder is written before it is moved into place.
pub(crate) fn partial_path(path: &Path) -> PathBuf {
    let mut p = path.as_os_str().to_owned();
    p.push(".partial");
    PathBuf::from(p)
}

/// Creates `<out>.partial` afresh (`op` says what removing an earlier unfinished one is) and
/// returns it.
pub(crate) fn fresh_partial_dir(out: &Path, op: &'static str) -> Result<PathBuf, LeRobotError> {
    let partial = partial_path(out);
    if partial.exists() {
        std::fs::remove_dir_all(&partial).map_err(LeRobotError::io(&partial, op))?;
    }
    std::fs::create_dir_all(&partial).map_err(LeRobotError::io(&partial, "creating"))?;
    Ok(partial)
}
