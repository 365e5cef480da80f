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
//! ```no_run
//! let ds = lerobot::Dataset::open("fixtures/lerobot-v3/dataset")?;
//! let mut cache = None;
//! let ep = ds.read_episode(0, &mut cache)?;
//! println!("{} frames of {:?}, state of frame 0: {:?}", ep.len(), ep.task, ep.row("observation.state", 0));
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
    let mut partial = path.as_os_str().to_owned();
    partial.push(".partial");
    let partial = PathBuf::from(partial);
    let mut file = File::create(&partial).map_err(LeRobotError::io(&partial, "creating"))?;
    file.write_all(bytes).and_then(|_| file.sync_all()).map_err(LeRobotError::io(&partial, "writing"))?;
    std::fs::rename(&partial, path).map_err(LeRobotError::io(path, "moving into place"))
}
