//! Errors of episode files, each naming the file and, where one is involved, the channel and frame.

use std::path::PathBuf;

use crate::payload::PayloadError;

/// Where in a file a problem sits: the channel and the message (frame) on it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Location {
    /// The MCAP topic.
    pub topic: String,
    /// Index of the message on that channel (0-based), i.e. the stream's frame number.
    pub message_idx: u64,
    /// The message's log time, ns.
    pub log_time_ns: u64,
    /// The 30 Hz frame slot that time falls in, when the episode start is known.
    pub slot: Option<u64>,
}

impl std::fmt::Display for Location {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "channel {} message {} (log time {} ns", self.topic, self.message_idx, self.log_time_ns)?;
        if let Some(slot) = self.slot {
            write!(f, ", frame {slot}")?;
        }
        write!(f, ")")
    }
}

/// A coarse classification of [`EpisodeError`], stable for tests and tools.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorKind {
    /// Operating-system I/O.
    Io,
    /// The file ends before its footer.
    Truncated,
    /// Bytes do not match their checksums or cannot be parsed.
    Corrupt,
    /// A channel carries the wrong schema or encoding.
    WrongSchema,
    /// A required channel is absent.
    MissingStream,
    /// A message decoded but its payload is invalid (shape, NaN, timestamps).
    Payload,
    /// The episode metadata record is missing or malformed.
    Metadata,
    /// Writing failed.
    Write,
    /// A frame slot could not be filled (with [`crate::episode::GapPolicy::Error`]).
    Gap,
    /// A reader or writer setting is invalid.
    Config,
}

/// Why an episode could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum EpisodeError {
    /// The OS refused a file operation.
    #[error("{path}: {op}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What we were doing.
        op: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is cut short: it does not end with an MCAP footer and magic.
    #[error(
        "{path}: truncated MCAP file ({len} bytes, no footer and end magic): was the recording stopped before finish()?"
    )]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Its length.
        len: u64,
    },
    /// Bytes that fail their checksum or do not parse.
    #[error("{}: corrupt data{}: {source}", path.display(), where_.as_ref().map(|w| format!(" in {w}")).unwrap_or_default())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// Where: a chunk and the channels and frames it holds, or the last good message.
        where_: Option<String>,
        /// What failed (the MCAP or OS error, or what the check found).
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A channel whose schema or encoding is not the one the layout requires.
    #[error("{path}: channel {topic} has schema `{got}` ({got_encoding}), expected `{expected}` (protobuf)")]
    WrongSchema {
        /// The file.
        path: PathBuf,
        /// The channel.
        topic: String,
        /// Required schema name (protobuf schema and message encodings).
        expected: &'static str,
        /// Schema name found.
        got: String,
        /// Encoding found.
        got_encoding: String,
    },
    /// A required channel is not in the file.
    #[error("{path}: missing stream: no channel {topic}")]
    MissingStream {
        /// The file.
        path: PathBuf,
        /// The absent channel.
        topic: String,
    },
    /// A message that cannot be decoded or whose payload is invalid.
    #[error("{path}: {at}: {source}")]
    Payload {
        /// The file.
        path: PathBuf,
        /// Channel and frame.
        at: Box<Location>,
        /// What was wrong.
        source: PayloadError,
    },
    /// A message whose bytes do not decode under its schema.
    #[error("{}: {at}: cannot decode {schema}: {source}", path.display())]
    Decode {
        /// The file.
        path: PathBuf,
        /// Channel and frame.
        at: Box<Location>,
        /// The schema.
        schema: &'static str,
        /// The decoder's error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// The `tacwam.episode` metadata record is missing or malformed.
    #[error("{path}: episode metadata: {detail}")]
    Metadata {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        detail: String,
    },
    /// Writing failed (MCAP layer).
    #[error("{}: writing {what}: {source}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// What was being written.
        what: String,
        /// The MCAP or protobuf layer's error (or, for a refused request, what was wrong).
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A frame slot lacked some stream and the sync policy forbids gaps.
    #[error("{path}: frame {} (t = {} ns) has no sample within tolerance on {}", gap.slot, gap.time_ns, gap.missing.iter().map(|s| s.topic()).collect::<Vec<_>>().join(", "))]
    Gap {
        /// The file.
        path: PathBuf,
        /// The slot and what it lacked.
        gap: crate::episode::Gap,
    },
    /// The synchronized samples of one frame do not fit together (e.g. the two tactile images
    /// differ in size).
    #[error("{path}: frame {slot}: {source}")]
    Frame {
        /// The file.
        path: PathBuf,
        /// The frame slot.
        slot: u64,
        /// What does not fit.
        source: PayloadError,
    },
    /// A reader or writer setting is invalid.
    #[error("invalid setting: {detail}")]
    Config {
        /// What is wrong.
        detail: String,
    },
    /// A payload handed to the writer was invalid.
    #[error("{path}: refusing to write {topic}: {source}")]
    InvalidInput {
        /// The file.
        path: PathBuf,
        /// The channel.
        topic: String,
        /// What was wrong.
        source: PayloadError,
    },
}

impl EpisodeError {
    /// The coarse kind of this error.
    pub fn kind(&self) -> ErrorKind {
        match self {
            EpisodeError::Io { .. } => ErrorKind::Io,
            EpisodeError::Truncated { .. } => ErrorKind::Truncated,
            EpisodeError::Corrupt { .. } | EpisodeError::Decode { .. } => ErrorKind::Corrupt,
            EpisodeError::WrongSchema { .. } => ErrorKind::WrongSchema,
            EpisodeError::MissingStream { .. } => ErrorKind::MissingStream,
            EpisodeError::Payload { .. } | EpisodeError::Frame { .. } => ErrorKind::Payload,
            EpisodeError::Metadata { .. } => ErrorKind::Metadata,
            EpisodeError::Write { .. } | EpisodeError::InvalidInput { .. } => ErrorKind::Write,
            EpisodeError::Gap { .. } => ErrorKind::Gap,
            EpisodeError::Config { .. } => ErrorKind::Config,
        }
    }
}
