//! The episode index: what an episode holds, read from the MCAP summary and the metadata
//! record alone, without decompressing or decoding any payload.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use super::error::EpisodeError;
use super::metadata;
use crate::payload::{EpisodeMeta, EpisodeOutcome};
use crate::schema::{self, Stream};

/// Message count and schema of one channel.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct StreamIndex {
    /// The topic.
    pub topic: String,
    /// Its schema name.
    pub schema: String,
    /// Messages on it.
    pub message_count: u64,
}

/// Summary of an episode file.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EpisodeIndex {
    /// The file.
    pub path: PathBuf,
    /// Task, prompt, seed, robot, sensors, fps.
    pub meta: EpisodeMeta,
    /// Success and failure reason.
    pub outcome: EpisodeOutcome,
    /// Time of the first sample (the start of frame slot 0), ns.
    pub start_ns: u64,
    /// Time of the last message, ns.
    pub end_ns: u64,
    /// Frames the writer recorded (messages on the busiest stream).
    pub n_frames: u64,
    /// What the sample times count from (`clock` in the metadata).
    pub clock: super::Clock,
    /// Every channel present, in file order of channel id.
    pub streams: Vec<StreamIndex>,
    /// Bytes on disk.
    pub file_bytes: u64,
}

impl EpisodeIndex {
    /// Reads the index of `path`: its footer, summary and metadata record, nothing else.
    pub fn read(path: impl AsRef<Path>) -> Result<Self, EpisodeError> {
        let path = path.as_ref();
        let io = |op: &'static str| move |source| EpisodeError::Io { path: path.to_path_buf(), op, source };
        let mut file = File::open(path).map_err(io("opening"))?;
        let len = file.metadata().map_err(io("reading the file size"))?.len();
        let mut tail = [0u8; 8];
        if len >= tail.len() as u64 {
            file.seek(SeekFrom::Start(len - tail.len() as u64)).map_err(io("seeking to the file end"))?;
            file.read_exact(&mut tail).map_err(io("reading the file end"))?;
        }
        check_end_magic(path, len, &tail)?;
        let summary = read_summary(path, &mut file, len)?;
        let stored = read_episode_metadata(path, &summary, |offset, buf| {
            file.seek(SeekFrom::Start(offset))?;
            file.read_exact(buf)
        })?;
        Ok(Self::from_parts(path, len, &summary, stored))
    }

    pub(crate) fn from_parts(path: &Path, len: u64, summary: &mcap::Summary, stored: metadata::StoredMeta) -> Self {
        let mut channels: Vec<_> = summary.channels.values().collect();
        channels.sort_by_key(|c| c.id);
        let counts = summary.stats.as_ref().map(|s| &s.channel_message_counts);
        let streams = channels
            .iter()
            .map(|c| StreamIndex {
                topic: c.topic.clone(),
                schema: c.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default(),
                message_count: counts.and_then(|m| m.get(&c.id)).copied().unwrap_or(0),
            })
            .collect();
        let end_ns = summary.stats.as_ref().map_or(stored.start_ns, |s| s.message_end_time);
        Self {
            path: path.to_path_buf(),
            meta: stored.meta,
            outcome: stored.outcome,
            start_ns: stored.start_ns,
            end_ns,
            n_frames: stored.n_frames,
            clock: stored.clock,
            streams,
            file_bytes: len,
        }
    }

    /// Duration from the first to the last sample, seconds.
    pub fn duration_s(&self) -> f64 {
        self.end_ns.saturating_sub(self.start_ns) as f64 * 1e-9
    }

    /// Whether `stream`'s channel is present.
    pub fn has(&self, stream: Stream) -> bool {
        self.streams.iter().any(|s| s.topic == stream.topic())
    }
}

const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Checks the first bytes of a file for the MCAP magic.
pub(crate) fn check_start_magic(path: &Path, head: &[u8]) -> Result<(), EpisodeError> {
    if head.len() < MAGIC.len() || &head[..MAGIC.len()] != MAGIC {
        return Err(EpisodeError::Corrupt {
            path: path.to_path_buf(),
            where_: Some("file header".into()),
            source: "not an MCAP file (bad magic bytes)".into(),
        });
    }
    Ok(())
}

/// Checks that a file of `len` bytes whose last 8 bytes are `tail` ends with the MCAP end magic.
pub(crate) fn check_end_magic(path: &Path, len: u64, tail: &[u8]) -> Result<(), EpisodeError> {
    if len < 2 * MAGIC.len() as u64 || tail != MAGIC {
        return Err(EpisodeError::Truncated { path: path.to_path_buf(), len });
    }
    Ok(())
}

/// Drives mcap's sans-io summary reader over any seekable source.
pub(crate) fn read_summary<R: Read + Seek>(path: &Path, r: &mut R, len: u64) -> Result<mcap::Summary, EpisodeError> {
    use mcap::sans_io::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
    let corrupt = |source: Box<dyn std::error::Error + Send + Sync>| EpisodeError::Corrupt {
        path: path.to_path_buf(),
        where_: Some("summary section".into()),
        source,
    };
    let mut reader = SummaryReader::new_with_options(SummaryReaderOptions::default().with_file_size(len));
    while let Some(event) = reader.next_event() {
        match event.map_err(|e| corrupt(e.into()))? {
            SummaryReadEvent::ReadRequest(n) => {
                let got = r.read(reader.insert(n)).map_err(|e| corrupt(e.into()))?;
                reader.notify_read(got);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let pos = r.seek(to).map_err(|e| corrupt(e.into()))?;
                reader.notify_seeked(pos);
            }
        }
    }
    reader.finish().ok_or_else(|| corrupt("the file has no summary section".into()))
}

/// Finds and parses the `tacwam.episode` metadata record; `read_at` reads bytes at an offset.
pub(crate) fn read_episode_metadata(
    path: &Path,
    summary: &mcap::Summary,
    mut read_at: impl FnMut(u64, &mut [u8]) -> std::io::Result<()>,
) -> Result<metadata::StoredMeta, EpisodeError> {
    let err = |detail: String| EpisodeError::Metadata { path: path.to_path_buf(), detail };
    let idx =
        summary.metadata_indexes.iter().find(|m| m.name == schema::EPISODE_METADATA).ok_or_else(|| {
            err(format!("no `{}` metadata record (was the episode finished?)", schema::EPISODE_METADATA))
        })?;
    if idx.length < 9 || idx.length > 1 << 24 {
        return Err(err(format!("metadata record length {} is implausible", idx.length)));
    }
    let mut buf = vec![0u8; idx.length as usize];
    read_at(idx.offset, &mut buf)
        .map_err(|e| err(format!("reading {} bytes at offset {}: {e}", idx.length, idx.offset)))?;
    let record = mcap::parse_record(buf[0], &buf[9..]).map_err(|e| err(format!("unparsable record: {e}")))?;
    match record {
        mcap::records::Record::Metadata(m) => metadata::from_record(&m).map_err(err),
        other => Err(err(format!("index points at a record of opcode {:#04x}, not metadata", other.opcode()))),
    }
}
