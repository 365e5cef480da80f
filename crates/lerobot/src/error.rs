//! The one error type of the crate: every variant names the file, and where one is involved the
//! episode, the feature and the frame.

use std::path::PathBuf;

/// What went wrong reading or writing a LeRobot dataset, or converting one.
#[derive(Debug, thiserror::Error)]
pub enum LeRobotError {
    /// A file could not be read, written or listed.
    #[error("{path}: {op}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What was being done.
        op: &'static str,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A JSON meta file did not parse.
    #[error("{path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: serde_json::Error,
    },
    /// A parquet file could not be read or written.
    #[error("{path}: {source}")]
    Parquet {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: parquet::errors::ParquetError,
    },
    /// An Arrow table could not be built or decoded.
    #[error("{path}: {source}")]
    Arrow {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: arrow_schema::ArrowError,
    },
    /// The dataset's content breaks the format or disagrees with itself.
    #[error("{path}: {what}: {detail}")]
    Invalid {
        /// The file (or the dataset root).
        path: PathBuf,
        /// Where: the feature, episode and frame involved.
        what: String,
        /// What is wrong.
        detail: String,
    },
    /// `ffmpeg` or `ffprobe` is missing or failed.
    #[error("{tool} on {path}: {detail}")]
    Video {
        /// `ffmpeg` or `ffprobe`.
        tool: &'static str,
        /// The video file.
        path: PathBuf,
        /// What happened (the tool's own message where it gave one).
        detail: String,
    },
    /// The mapping file does not parse or names what the dataset lacks.
    #[error("mapping {path}: {detail}")]
    Mapping {
        /// The mapping file (`<default>` for the built-in one).
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// A TacWAM episode could not be read or written.
    #[error(transparent)]
    Episode(#[from] tactile_io::episode::EpisodeError),
    /// The TacWAM statistics could not be computed or saved.
    #[error(transparent)]
    Stats(#[from] tactile_io::stats::StatsError),
}

impl LeRobotError {
    pub(crate) fn invalid(path: impl Into<PathBuf>, what: impl Into<String>, detail: impl Into<String>) -> Self {
        Self::Invalid { path: path.into(), what: what.into(), detail: detail.into() }
    }

    pub(crate) fn io(path: impl Into<PathBuf>, op: &'static str) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| Self::Io { path, op, source }
    }
}
