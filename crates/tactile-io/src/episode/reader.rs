//! Reading episodes: read the whole file into memory and validate it up front, then decode the
//! validated samples in file order and synchronize them to 30 Hz frame slots.

use std::collections::{HashMap, VecDeque};
use std::io::Cursor;
use std::path::{Path, PathBuf};

use prost::Message as _;

use super::error::{EpisodeError, Location};
use super::index::{self, EpisodeIndex};
use crate::payload::{
    Action, CameraFrame, Frame, GRID_COLS, GRID_ROWS, JointState, MonotonicClock, NodeField, PayloadError, RgbImage,
    SensorReading, TactileFrame, Timestamp, Wrench,
};
use crate::payload::{Camera, Side};
use crate::schema::{self, JointVectorMsg, Stream, TactileFieldMsg};

/// One decoded, validated message.
#[derive(Clone, Debug, PartialEq)]
pub enum Sample {
    /// A camera or tactile image.
    Image(RgbImage),
    /// A tactile sensor's fields.
    Field {
        /// Force, N per node.
        force: NodeField,
        /// Flow, mm per node.
        flow: NodeField,
        /// Resultant wrench.
        wrench: Wrench,
    },
    /// Measured joints.
    Joints(JointState),
    /// Commanded joints.
    Action(Action),
}

/// What to do with a frame slot in which some stream has no sample within the tolerance.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum GapPolicy {
    /// Skip the slot and record it in the [`SyncReport`].
    #[default]
    Skip,
    /// Stop with an error.
    Error,
}

/// How samples are matched to frame slots.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SyncConfig {
    /// A sample belongs to slot `k` when it is the nearest to the slot time and within this
    /// many ns of it. Must be below half the frame period so no sample serves two slots.
    pub tolerance_ns: u64,
    /// What a gap does.
    pub on_gap: GapPolicy,
    /// How far out of time order messages of different streams may be in the file. A slot is
    /// decided once every stream has a sample past its window, or once any message is this much
    /// later than the window: a stream that stops early becomes gaps instead of making the reader
    /// buffer the rest of the file. A sample arriving later than this is counted as unmatched.
    pub reorder_window_ns: u64,
}

impl Default for SyncConfig {
    fn default() -> Self {
        Self { tolerance_ns: 10_000_000, on_gap: GapPolicy::Skip, reorder_window_ns: 1_000_000_000 }
    }
}

/// A frame slot that could not be filled.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Gap {
    /// Slot index.
    pub slot: u64,
    /// Slot time, ns.
    pub time_ns: u64,
    /// Streams with no sample within the tolerance.
    pub missing: Vec<Stream>,
}

/// What synchronization did, available once the frame iterator is exhausted.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct SyncReport {
    /// Slots from the first to the last sample.
    pub n_slots: u64,
    /// Frames produced.
    pub n_frames: u64,
    /// Slots skipped, with the streams that were missing.
    pub gaps: Vec<Gap>,
    /// Samples (per stream, in [`Stream::ALL`] order) that matched no slot.
    pub unmatched: [u64; Stream::ALL.len()],
}

/// A validated episode in memory. Opening checks the magic, footer, summary, the data-section
/// CRC (localizing a damaged chunk to its frames and channels), the schemas of the channels
/// present and the metadata; payloads are validated as they are streamed. [`EpisodeReader::samples`]
/// reads whatever streams are present; [`EpisodeReader::frames`] needs all of them.
pub struct EpisodeReader {
    path: PathBuf,
    bytes: Vec<u8>,
    index: EpisodeIndex,
    channels: HashMap<u16, Stream>,
}

impl EpisodeReader {
    /// Reads and validates `path`.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, EpisodeError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| EpisodeError::Io {
            path: path.to_path_buf(),
            op: "reading the episode",
            source,
        })?;
        Self::from_bytes(path, bytes)
    }

    /// Validates an episode held in memory; `name` is used in errors.
    pub fn from_bytes(name: impl AsRef<Path>, bytes: Vec<u8>) -> Result<Self, EpisodeError> {
        let path = name.as_ref().to_path_buf();
        index::check_start_magic(&path, &bytes)?;
        let len = bytes.len() as u64;
        index::check_end_magic(&path, len, &bytes[bytes.len().saturating_sub(8)..])?;
        let summary = index::read_summary(&path, &mut Cursor::new(&bytes), len)?;
        let stored = index::read_episode_metadata(&path, &summary, |offset, buf| {
            let start = usize::try_from(offset).unwrap_or(usize::MAX);
            let src = start
                .checked_add(buf.len())
                .and_then(|end| bytes.get(start..end))
                .ok_or_else(|| std::io::Error::new(std::io::ErrorKind::UnexpectedEof, "past the end of the file"))?;
            buf.copy_from_slice(src);
            Ok(())
        })?;
        let index = EpisodeIndex::from_parts(&path, len, &summary, stored);
        let mut channels = HashMap::new();
        for stream in Stream::ALL {
            let Some(channel) = summary.channels.values().find(|c| c.topic == stream.topic()) else {
                continue; // absent streams are reported by `frames`, which needs them all
            };
            let (schema_name, schema_encoding) =
                channel.schema.as_ref().map_or(("", ""), |s| (s.name.as_str(), s.encoding.as_str()));
            if schema_name != stream.schema_name()
                || schema_encoding != schema::SCHEMA_ENCODING
                || channel.message_encoding != schema::MESSAGE_ENCODING
            {
                return Err(EpisodeError::WrongSchema {
                    path: path.clone(),
                    topic: stream.topic().into(),
                    expected: stream.schema_name(),
                    got: schema_name.into(),
                    got_encoding: format!("schema {schema_encoding}, messages {}", channel.message_encoding),
                });
            }
            channels.insert(channel.id, stream);
        }
        check_data_crc(&path, &bytes, &summary, &index)?;
        Ok(Self { path, bytes, index, channels })
    }

    /// The episode's index (metadata, counts, duration).
    pub fn index(&self) -> &EpisodeIndex {
        &self.index
    }

    /// Every message of the known channels, decoded and validated, in file order.
    pub fn samples(&self) -> Samples<'_> {
        let opts = enumset::EnumSet::only(mcap::read::Options::ValidateChunkCrcs);
        let (stream, pending) = match mcap::read::RawMessageStream::new_with_options(&self.bytes, opts) {
            Ok(s) => (Some(s), None),
            Err(e) => (None, Some(self.corrupt(None, e))),
        };
        Samples {
            reader: self,
            stream,
            pending,
            clocks: Stream::ALL.iter().map(|s| MonotonicClock::new(s.topic())).collect(),
            counts: [0; Stream::ALL.len()],
            last: None,
        }
    }

    /// Frames synchronized to the episode's frame slots (see [`SyncConfig`]).
    /// Every stream must be present; a missing one is an [`EpisodeError::MissingStream`].
    pub fn frames(&self, config: SyncConfig) -> Result<Frames<'_>, EpisodeError> {
        if let Some(stream) = Stream::ALL.into_iter().find(|s| !self.channels.values().any(|c| c == s)) {
            return Err(EpisodeError::MissingStream { path: self.path.clone(), topic: stream.topic().into() });
        }
        let period_ns = self.index.meta.period_ns();
        if config.tolerance_ns as f64 >= period_ns / 2.0 {
            return Err(EpisodeError::Config {
                detail: format!(
                    "sync tolerance {} ns must be below half the frame period ({:.0} ns)",
                    config.tolerance_ns,
                    period_ns / 2.0
                ),
            });
        }
        let span = self.index.end_ns.saturating_sub(self.index.start_ns) as f64;
        let n_slots = (span / period_ns).round() as u64 + 1;
        Ok(Frames {
            samples: self.samples(),
            config,
            period_ns,
            start_ns: self.index.start_ns,
            next_slot: 0,
            queues: Default::default(),
            exhausted: false,
            latest_ns: 0,
            report: SyncReport { n_slots, ..Default::default() },
            failed: false,
        })
    }

    fn corrupt(&self, after: Option<&Location>, e: mcap::McapError) -> EpisodeError {
        EpisodeError::Corrupt {
            path: self.path.clone(),
            where_: after.map(|l| format!("the data after {l}")),
            source: Box::new(e),
        }
    }

    fn slot_of(&self, t_ns: u64) -> Option<u64> {
        let dt = t_ns.checked_sub(self.index.start_ns)?;
        Some((dt as f64 / self.index.meta.period_ns()).round() as u64)
    }
}

/// Verifies the data-section CRC; on a mismatch, finds the damaged chunk and names its channels and frames.
fn check_data_crc(
    path: &Path,
    bytes: &[u8],
    summary: &mcap::Summary,
    index: &EpisodeIndex,
) -> Result<(), EpisodeError> {
    let footer = mcap::read::footer(bytes).map_err(|e| EpisodeError::Corrupt {
        path: path.to_path_buf(),
        where_: Some("footer".into()),
        source: Box::new(e),
    })?;
    // The summary's own CRC (covering the summary section and the footer up to the CRC field),
    // so a damaged channel or chunk index cannot silently hide a stream.
    let footer_crc_at = bytes.len().saturating_sub(8 + 4);
    let summary_crc = bytes.get(footer_crc_at..footer_crc_at + 4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]));
    if let (Some(saved), Ok(start)) = (summary_crc, usize::try_from(footer.summary_start))
        && saved != 0
        && start > 0
        && start < footer_crc_at
        && crc32fast::hash(&bytes[start..footer_crc_at]) != saved
    {
        return Err(EpisodeError::Corrupt {
            path: path.to_path_buf(),
            where_: Some("summary section".into()),
            source: "its CRC does not match (channel, schema or chunk index records are damaged)".into(),
        });
    }
    // DataEnd = opcode (1) + length (8) + crc (4), right before the summary section.
    let data_end = usize::try_from(footer.summary_start).ok().and_then(|s| s.checked_sub(13));
    let Some(data_end) = data_end.filter(|&d| d < bytes.len() && bytes[d] == 0x0F) else {
        return Err(EpisodeError::Corrupt {
            path: path.to_path_buf(),
            where_: Some("footer".into()),
            source: "the footer does not point just past a DataEnd record".into(),
        });
    };
    let saved =
        u32::from_le_bytes([bytes[data_end + 9], bytes[data_end + 10], bytes[data_end + 11], bytes[data_end + 12]]);
    // A file without a data CRC (saved = 0, allowed by MCAP) gets every chunk checked instead.
    if saved != 0 && crc32fast::hash(&bytes[..data_end]) == saved {
        return Ok(());
    }
    let topic_of = |id: &u16| summary.channels.get(id).map_or_else(|| format!("channel {id}"), |c| c.topic.clone());
    for (i, ci) in summary.chunk_indexes.iter().enumerate() {
        let start = usize::try_from(ci.chunk_start_offset).unwrap_or(usize::MAX);
        let end = start.saturating_add(usize::try_from(ci.chunk_length).unwrap_or(usize::MAX));
        let ok = bytes.get(start..end).is_some_and(chunk_is_intact);
        if !ok {
            let slot = |t: u64| t.saturating_sub(index.start_ns) as f64 / index.meta.period_ns();
            let topics: Vec<String> = ci.message_index_offsets.keys().map(topic_of).collect();
            return Err(EpisodeError::Corrupt {
                path: path.to_path_buf(),
                where_: Some(format!(
                    "chunk {i} (bytes {start}..{end}), frames {}..={} of channels {}",
                    slot(ci.message_start_time).round(),
                    slot(ci.message_end_time).round(),
                    topics.join(", ")
                )),
                source: "the chunk fails its checksum or does not decompress".into(),
            });
        }
    }
    if saved == 0 {
        return Ok(());
    }
    Err(EpisodeError::Corrupt {
        path: path.to_path_buf(),
        where_: Some("data section (outside any chunk: record framing or message indexes)".into()),
        source: format!("data-section CRC mismatch (stored {saved:08x})").into(),
    })
}

/// Largest uncompressed chunk we decompress; a bigger size field is damage, not data.
const MAX_CHUNK_BYTES: u64 = 1 << 30;

/// Decompresses a chunk record on its own (bounded by its declared size) and checks its CRC.
/// mcap's chunk reader is not used here: it trusts inner record lengths before the CRC is known.
fn chunk_is_intact(record: &[u8]) -> bool {
    if record.len() < 9 {
        return false;
    }
    let Ok(mcap::records::Record::Chunk { header, data }) = mcap::parse_record(record[0], &record[9..]) else {
        return false;
    };
    if header.uncompressed_size > MAX_CHUNK_BYTES {
        return false;
    }
    let size = header.uncompressed_size as usize;
    let plain = match header.compression.as_str() {
        "" => data.to_vec(),
        "zstd" => match zstd::bulk::decompress(&data, size) {
            Ok(p) => p,
            Err(_) => return false,
        },
        _ => return false,
    };
    plain.len() == size && (header.uncompressed_crc == 0 || crc32fast::hash(&plain) == header.uncompressed_crc)
}

/// Iterator over decoded samples: `(stream, time, sample)` in file order.
pub struct Samples<'a> {
    reader: &'a EpisodeReader,
    stream: Option<mcap::read::RawMessageStream<'a>>,
    pending: Option<EpisodeError>,
    clocks: Vec<MonotonicClock>,
    counts: [u64; Stream::ALL.len()],
    /// The last good message: (stream, index on its channel, log time).
    last: Option<(Stream, u64, u64)>,
}

impl Samples<'_> {
    fn decode(&mut self, stream: Stream, log_time: u64, data: &[u8]) -> Result<Sample, EpisodeError> {
        let i = stream.index();
        let message_idx = self.counts[i];
        self.counts[i] += 1;
        // Built only on the error path: the hot path allocates nothing for locations.
        let at = || {
            Box::new(Location {
                topic: stream.topic().into(),
                message_idx,
                log_time_ns: log_time,
                slot: self.reader.slot_of(log_time),
            })
        };
        let path = &self.reader.path;
        let decode_err = |schema: &'static str, source: Box<dyn std::error::Error + Send + Sync>| {
            EpisodeError::Decode { path: path.clone(), at: at(), schema, source }
        };
        let payload_err = |source: PayloadError| EpisodeError::Payload { path: path.clone(), at: at(), source };
        self.clocks[i].accept(Timestamp(log_time)).map_err(payload_err)?;
        let header_time_mismatch = |header_ns: u64| PayloadError::Shape {
            what: "message timestamp",
            expected: format!("the log time {log_time} ns"),
            got: format!("{header_ns} ns"),
        };
        let sample = match stream {
            Stream::CameraImage(_) | Stream::TactileImage(_) => {
                let msg = foxglove::messages::RawImage::decode(data)
                    .map_err(|e| decode_err(schema::RAW_IMAGE_SCHEMA, e.into()))?;
                let header_ns = msg.timestamp.as_ref().map_or(0, schema::foxglove_ns);
                if header_ns != log_time {
                    return Err(payload_err(header_time_mismatch(header_ns)));
                }
                if msg.encoding != "rgb8" || msg.step != msg.width.saturating_mul(3) {
                    return Err(payload_err(PayloadError::Shape {
                        what: "image encoding",
                        expected: "rgb8 with step = 3 x width".into(),
                        got: format!("{} with step {} for width {}", msg.encoding, msg.step, msg.width),
                    }));
                }
                Sample::Image(RgbImage::new(msg.width, msg.height, msg.data.into()).map_err(payload_err)?)
            }
            Stream::TactileField(_) => {
                let msg =
                    TactileFieldMsg::decode(data).map_err(|e| decode_err(schema::TACTILE_FIELD_SCHEMA, e.into()))?;
                if msg.timestamp_ns != log_time {
                    return Err(payload_err(header_time_mismatch(msg.timestamp_ns)));
                }
                if (msg.rows as usize, msg.cols as usize) != (GRID_ROWS, GRID_COLS) || msg.frame_id != stream.frame_id()
                {
                    return Err(payload_err(PayloadError::Shape {
                        what: "tactile grid",
                        expected: format!("{GRID_ROWS} x {GRID_COLS} nodes in frame {}", stream.frame_id()),
                        got: format!("{} x {} nodes in frame {}", msg.rows, msg.cols, msg.frame_id),
                    }));
                }
                Sample::Field {
                    force: NodeField::new("force field", msg.force).map_err(payload_err)?,
                    flow: NodeField::new("flow field", msg.flow).map_err(payload_err)?,
                    wrench: Wrench::from_slice(&msg.wrench).map_err(payload_err)?,
                }
            }
            Stream::JointState | Stream::Action => {
                let name =
                    if stream == Stream::Action { schema::JOINT_COMMAND_SCHEMA } else { schema::JOINT_STATE_SCHEMA };
                let msg = JointVectorMsg::decode(data).map_err(|e| decode_err(name, e.into()))?;
                if msg.timestamp_ns != log_time {
                    return Err(payload_err(header_time_mismatch(msg.timestamp_ns)));
                }
                if stream == Stream::Action {
                    Sample::Action(Action::new(&msg.position).map_err(payload_err)?)
                } else {
                    Sample::Joints(JointState::new(&msg.position).map_err(payload_err)?)
                }
            }
        };
        self.last = Some((stream, message_idx, log_time));
        Ok(sample)
    }
}

impl Iterator for Samples<'_> {
    type Item = Result<(Stream, Timestamp, Sample), EpisodeError>;

    fn next(&mut self) -> Option<Self::Item> {
        if let Some(e) = self.pending.take() {
            return Some(Err(e));
        }
        let raw = self.stream.as_mut()?;
        loop {
            let msg = match raw.next() {
                None => {
                    self.stream = None;
                    return None;
                }
                Some(Ok(m)) => m,
                Some(Err(e)) => {
                    // Nothing after a framing or checksum error can be trusted: stop here.
                    self.stream = None;
                    let after = self.last.map(|(stream, message_idx, log_time_ns)| Location {
                        topic: stream.topic().into(),
                        message_idx,
                        log_time_ns,
                        slot: self.reader.slot_of(log_time_ns),
                    });
                    return Some(Err(self.reader.corrupt(after.as_ref(), e)));
                }
            };
            let Some(&stream) = self.reader.channels.get(&msg.header.channel_id) else {
                continue; // a channel outside the layout (e.g. a user's annotations): not ours to read
            };
            let t = msg.header.log_time;
            return Some(self.decode(stream, t, &msg.data).map(|s| (stream, Timestamp(t), s)));
        }
    }
}

/// Iterator over synchronized frames; see [`EpisodeReader::frames`].
pub struct Frames<'a> {
    samples: Samples<'a>,
    config: SyncConfig,
    period_ns: f64,
    start_ns: u64,
    next_slot: u64,
    queues: [VecDeque<(u64, Sample)>; Stream::ALL.len()],
    exhausted: bool,
    latest_ns: u64,
    report: SyncReport,
    failed: bool,
}

impl Frames<'_> {
    /// What synchronization did so far (complete once the iterator returned `None`).
    pub fn report(&self) -> &SyncReport {
        &self.report
    }

    fn slot_time(&self, slot: u64) -> u64 {
        self.start_ns + (slot as f64 * self.period_ns).round() as u64
    }

    /// True once every stream has a sample past the slot's window, a message is past the
    /// reorder window, or the file is exhausted.
    fn decidable(&self, slot_ns: u64) -> bool {
        let window_end = slot_ns + self.config.tolerance_ns;
        self.exhausted
            || self.latest_ns > window_end.saturating_add(self.config.reorder_window_ns)
            || self.queues.iter().all(|q| q.back().is_some_and(|(t, _)| *t > window_end))
    }

    fn take_slot(&mut self, slot_ns: u64) -> [Option<Sample>; Stream::ALL.len()] {
        let tol = self.config.tolerance_ns;
        let mut out: [Option<Sample>; Stream::ALL.len()] = Default::default();
        for (i, q) in self.queues.iter_mut().enumerate() {
            while q.front().is_some_and(|(t, _)| *t + tol < slot_ns) {
                q.pop_front();
                self.report.unmatched[i] += 1;
            }
            let mut best: Option<(u64, Sample)> = None;
            while q.front().is_some_and(|(t, _)| *t <= slot_ns + tol) {
                let Some((t, s)) = q.pop_front() else { break };
                let d = t.abs_diff(slot_ns);
                match &best {
                    Some((bd, _)) if *bd <= d => self.report.unmatched[i] += 1,
                    Some(_) => {
                        self.report.unmatched[i] += 1;
                        best = Some((d, s));
                    }
                    None => best = Some((d, s)),
                }
            }
            out[i] = best.map(|(_, s)| s);
        }
        out
    }
}

/// Builds the frame of a slot in which every stream has a sample. Each stream decodes to one
/// sample kind ([`Samples`]), so only the pairing of the two tactile readings can fail.
fn assemble(index: u32, time: Timestamp, mut s: [Option<Sample>; Stream::ALL.len()]) -> Result<Frame, PayloadError> {
    let mut take = |stream: Stream| s[stream.index()].take();
    let image = |x: Option<Sample>| match x {
        Some(Sample::Image(i)) => i,
        other => unreachable!("image stream decoded to {other:?}"),
    };
    let reading = |img: Option<Sample>, field: Option<Sample>| match field {
        Some(Sample::Field { force, flow, wrench }) => SensorReading { image: image(img), force, flow, wrench },
        other => unreachable!("field stream decoded to {other:?}"),
    };
    let overhead = image(take(Stream::CameraImage(Camera::Overhead)));
    let wrist = image(take(Stream::CameraImage(Camera::Wrist)));
    let left = reading(take(Stream::TactileImage(Side::Left)), take(Stream::TactileField(Side::Left)));
    let right = reading(take(Stream::TactileImage(Side::Right)), take(Stream::TactileField(Side::Right)));
    let Some(Sample::Joints(joints)) = take(Stream::JointState) else { unreachable!("joint stream decodes to joints") };
    let Some(Sample::Action(action)) = take(Stream::Action) else { unreachable!("action stream decodes to actions") };
    Ok(Frame {
        index,
        time,
        cameras: CameraFrame { overhead, wrist },
        tactile: TactileFrame::new(left, right)?,
        joints,
        action,
    })
}

impl Iterator for Frames<'_> {
    type Item = Result<Frame, EpisodeError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        while self.next_slot < self.report.n_slots {
            let slot = self.next_slot;
            let slot_ns = self.slot_time(slot);
            while !self.decidable(slot_ns) {
                match self.samples.next() {
                    None => self.exhausted = true,
                    Some(Ok((stream, t, sample))) => {
                        self.latest_ns = self.latest_ns.max(t.0);
                        self.queues[stream.index()].push_back((t.0, sample));
                    }
                    Some(Err(e)) => {
                        self.failed = true;
                        return Some(Err(e));
                    }
                }
            }
            let taken = self.take_slot(slot_ns);
            self.next_slot += 1;
            let missing: Vec<Stream> = Stream::ALL.into_iter().filter(|s| taken[s.index()].is_none()).collect();
            if missing.is_empty() {
                let index = u32::try_from(slot).unwrap_or(u32::MAX);
                return Some(match assemble(index, Timestamp(slot_ns), taken) {
                    Ok(frame) => {
                        self.report.n_frames += 1;
                        Ok(frame)
                    }
                    Err(source) => {
                        self.failed = true;
                        Err(EpisodeError::Frame { path: self.samples.reader.path.clone(), slot, source })
                    }
                });
            }
            let gap = Gap { slot, time_ns: slot_ns, missing };
            if self.config.on_gap == GapPolicy::Error {
                self.failed = true;
                return Some(Err(EpisodeError::Gap { path: self.samples.reader.path.clone(), gap }));
            }
            self.report.gaps.push(gap);
        }
        None
    }
}
