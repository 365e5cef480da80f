//! Writing episodes: one MCAP file per episode, zstd-compressed chunks, explicit `finish()`.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

use super::error::EpisodeError;
use super::metadata;
use crate::kinematics::CameraMounts;
use crate::payload::{
    Action, Camera, EpisodeMeta, EpisodeOutcome, Frame, JointState, MonotonicClock, RgbImage, SensorReading, Side,
    Timestamp,
};
use crate::schema::{self, JointVectorMsg, Stream};

/// What the sample times count from, recorded as `clock` in the episode metadata so that
/// Foxglove users know where the timeline sits.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Clock {
    /// Episode-relative: 0 at the first frame (the simulator, imported datasets).
    #[default]
    Episode,
    /// Wall-clock: ns since the Unix epoch (recordings on the real rig).
    Unix,
}

impl Clock {
    /// `episode` or `unix`.
    pub fn name(self) -> &'static str {
        match self {
            Clock::Episode => "episode",
            Clock::Unix => "unix",
        }
    }
}

/// Knobs of the MCAP writer.
#[derive(Clone, Debug, PartialEq)]
pub struct WriterConfig {
    /// zstd level (1 = fastest; 3 = zstd's default).
    pub zstd_level: u32,
    /// Target uncompressed chunk size in bytes.
    pub chunk_size_bytes: u64,
    /// What the sample times count from.
    pub clock: Clock,
    /// The cameras' mounts, for the `/tf` frames `camera_overhead` and `camera_wrist`.
    pub mounts: CameraMounts,
}

impl Default for WriterConfig {
    fn default() -> Self {
        Self { zstd_level: 1, chunk_size_bytes: 4 << 20, clock: Clock::Episode, mounts: CameraMounts::default() }
    }
}

/// Writes one episode. Every sample goes through the same validation as the reader's; call
/// [`EpisodeWriter::finish`] at the end, which writes the outcome and the summary. A file-backed
/// writer writes to `<name>.partial` and renames it into place only in `finish`, so an
/// interrupted recording never looks like a complete episode.
pub struct EpisodeWriter<W: Write + Seek> {
    name: PathBuf,
    rename_to: Option<(PathBuf, PathBuf)>,
    mcap: mcap::Writer<W>,
    meta: EpisodeMeta,
    channel_ids: [u16; Stream::ALL.len()],
    clocks: Vec<MonotonicClock>,
    counts: [u64; Stream::ALL.len()],
    first_ns: Option<u64>,
    scratch: Vec<u8>,
    extras: Vec<Extra>,
    /// `/joint_states` (foxglove.JointStates) and `/tf` (foxglove.FrameTransforms): what
    /// Foxglove's 3D and plot panels read; written with each joint state, skipped by readers.
    foxglove_ids: [u16; 2],
    foxglove_seq: u32,
    clock: Clock,
    mounts: CameraMounts,
}

/// A channel outside the episode layout (e.g. a trial's interventions or predictions), with
/// JSON messages described by a JSON schema, so Foxglove shows and plots them. Readers of the
/// episode skip it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ExtraChannel(usize);

struct Extra {
    id: u16,
    topic: String,
    count: u64,
    last_ns: u64,
}

impl EpisodeWriter<BufWriter<File>> {
    /// Creates `path` (written as `path.partial` until [`EpisodeWriter::finish`]).
    pub fn create(path: impl AsRef<Path>, meta: EpisodeMeta, config: &WriterConfig) -> Result<Self, EpisodeError> {
        let path = path.as_ref().to_path_buf();
        let mut partial = path.clone().into_os_string();
        partial.push(".partial");
        let partial = PathBuf::from(partial);
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| EpisodeError::Io {
                path: dir.to_path_buf(),
                op: "creating the episode folder",
                source,
            })?;
        }
        let file = File::create(&partial).map_err(|source| EpisodeError::Io {
            path: partial.clone(),
            op: "creating the episode file",
            source,
        })?;
        let mut w = Self::new(BufWriter::with_capacity(1 << 20, file), &path, meta, config)?;
        w.rename_to = Some((partial, path));
        Ok(w)
    }
}

impl<W: Write + Seek> EpisodeWriter<W> {
    /// Writes an episode into any seekable sink (e.g. `Cursor<Vec<u8>>`); `name` is used in errors.
    pub fn new(
        sink: W,
        name: impl AsRef<Path>,
        meta: EpisodeMeta,
        config: &WriterConfig,
    ) -> Result<Self, EpisodeError> {
        let name = name.as_ref().to_path_buf();
        meta.validate().map_err(|source| EpisodeError::InvalidInput {
            path: name.clone(),
            topic: schema::EPISODE_METADATA.into(),
            source,
        })?;
        let werr = |what: &str, e: mcap::McapError| EpisodeError::Write {
            path: name.clone(),
            what: what.into(),
            source: Box::new(e),
        };
        let mut mcap = mcap::WriteOptions::new()
            .profile(schema::PROFILE)
            .library(concat!("tacwam tactile-io ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(config.zstd_level)
            .chunk_size(Some(config.chunk_size_bytes))
            .create(sink)
            .map_err(|e| werr("the MCAP header", e))?;
        let mut channel_ids = [0u16; Stream::ALL.len()];
        let mut schema_ids: BTreeMap<&'static str, u16> = BTreeMap::new();
        for (i, stream) in Stream::ALL.into_iter().enumerate() {
            let schema_id = match schema_ids.get(stream.schema_name()) {
                Some(id) => *id,
                None => {
                    let id = mcap
                        .add_schema(stream.schema_name(), schema::SCHEMA_ENCODING, &stream.schema_data())
                        .map_err(|e| werr(stream.schema_name(), e))?;
                    schema_ids.insert(stream.schema_name(), id);
                    id
                }
            };
            let mut chan_meta = BTreeMap::new();
            if matches!(stream, Stream::JointState | Stream::Action) {
                chan_meta.insert("joint_names".to_string(), schema::JOINT_NAMES.join(","));
                chan_meta.insert("units".to_string(), "rad x6, m (gripper opening)".to_string());
            }
            if let Stream::TactileField(side) = stream {
                chan_meta.insert("sensor".to_string(), meta.sensors[side.index()].clone());
                chan_meta.insert("units".to_string(), "force N, flow mm, wrench N and N*m".to_string());
            }
            channel_ids[i] = mcap
                .add_channel(schema_id, stream.topic(), schema::MESSAGE_ENCODING, &chan_meta)
                .map_err(|e| werr(stream.topic(), e))?;
        }
        let mut foxglove_ids = [0u16; 2];
        for (slot, (topic, schema_name, data)) in foxglove_ids.iter_mut().zip([
            (
                schema::JOINT_STATES_TOPIC,
                schema::JOINT_STATES_SCHEMA,
                schema::foxglove_descriptor::<foxglove::messages::JointStates>(),
            ),
            (
                schema::TF_TOPIC,
                schema::FRAME_TRANSFORMS_SCHEMA,
                schema::foxglove_descriptor::<foxglove::messages::FrameTransforms>(),
            ),
        ]) {
            let schema_id =
                mcap.add_schema(schema_name, schema::SCHEMA_ENCODING, &data).map_err(|e| werr(schema_name, e))?;
            *slot = mcap
                .add_channel(schema_id, topic, schema::MESSAGE_ENCODING, &BTreeMap::new())
                .map_err(|e| werr(topic, e))?;
        }
        Ok(Self {
            foxglove_ids,
            foxglove_seq: 0,
            clock: config.clock,
            mounts: config.mounts,
            name,
            rename_to: None,
            mcap,
            meta,
            channel_ids,
            clocks: Stream::ALL.iter().map(|s| MonotonicClock::new(s.topic())).collect(),
            counts: [0; Stream::ALL.len()],
            first_ns: None,
            scratch: Vec::with_capacity(64 << 10),
            extras: Vec::new(),
        })
    }

    /// The episode's metadata.
    pub fn meta(&self) -> &EpisodeMeta {
        &self.meta
    }

    /// Adds a JSON channel on `topic` (which must not be one of the episode's own) whose
    /// messages follow `json_schema` (a JSON Schema document named `schema_name`).
    pub fn add_json_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        json_schema: &str,
    ) -> Result<ExtraChannel, EpisodeError> {
        if Stream::from_topic(topic).is_some() || self.extras.iter().any(|e| e.topic == topic) {
            return Err(EpisodeError::Write {
                path: self.name.clone(),
                what: topic.into(),
                source: "the topic is already taken".into(),
            });
        }
        let werr = |e: mcap::McapError| EpisodeError::Write {
            path: self.name.clone(),
            what: topic.into(),
            source: Box::new(e),
        };
        let schema_id = self.mcap.add_schema(schema_name, "jsonschema", json_schema.as_bytes()).map_err(werr)?;
        let id = self
            .mcap
            .add_channel(schema_id, topic, "json", &BTreeMap::new())
            .map_err(|e| EpisodeError::Write { path: self.name.clone(), what: topic.into(), source: Box::new(e) })?;
        self.extras.push(Extra { id, topic: topic.into(), count: 0, last_ns: 0 });
        Ok(ExtraChannel(self.extras.len() - 1))
    }

    /// One JSON message (`json`, UTF-8) on an extra channel at `t` (times never decrease).
    pub fn write_json(&mut self, channel: ExtraChannel, t: Timestamp, json: &[u8]) -> Result<(), EpisodeError> {
        let Some(extra) = self.extras.get_mut(channel.0) else {
            return Err(EpisodeError::Write {
                path: self.name.clone(),
                what: format!("extra channel {}", channel.0),
                source: "not a channel of this writer".into(),
            });
        };
        // Annotations may share a time (several events in one tick), but never go back.
        if t.0 < extra.last_ns {
            return Err(EpisodeError::InvalidInput {
                path: self.name.clone(),
                topic: extra.topic.clone(),
                source: crate::payload::PayloadError::NonMonotonic {
                    stream: extra.topic.clone(),
                    previous_ns: extra.last_ns,
                    got_ns: t.0,
                },
            });
        }
        extra.last_ns = t.0;
        write_message(&mut self.mcap, &self.name, (extra.id, extra.count as u32), t, json, || {
            format!("{} message {}", extra.topic, extra.count)
        })?;
        extra.count += 1;
        Ok(())
    }

    /// Messages written so far on `stream`.
    pub fn count(&self, stream: Stream) -> u64 {
        self.counts[stream.index()]
    }

    fn put(&mut self, stream: Stream, t: Timestamp, msg: &impl prost::Message) -> Result<(), EpisodeError> {
        let i = stream.index();
        self.clocks[i].accept(t).map_err(|source| EpisodeError::InvalidInput {
            path: self.name.clone(),
            topic: stream.topic().into(),
            source,
        })?;
        self.scratch.clear();
        msg.encode(&mut self.scratch).map_err(|e| EpisodeError::Write {
            path: self.name.clone(),
            what: stream.topic().into(),
            source: Box::new(e),
        })?;
        let n = self.counts[i];
        write_message(&mut self.mcap, &self.name, (self.channel_ids[i], n as u32), t, &self.scratch, || {
            format!("{} message {n}", stream.topic())
        })?;
        self.counts[i] += 1;
        self.first_ns = Some(self.first_ns.map_or(t.0, |f| f.min(t.0)));
        Ok(())
    }

    /// One camera image.
    pub fn write_camera(&mut self, camera: Camera, t: Timestamp, image: &RgbImage) -> Result<(), EpisodeError> {
        let stream = Stream::CameraImage(camera);
        self.put(stream, t, &schema::raw_image_msg(t.0, stream.frame_id(), image))
    }

    /// One tactile sensor's reading (its image and its fields, both at `t`).
    pub fn write_tactile(&mut self, side: Side, t: Timestamp, reading: &SensorReading) -> Result<(), EpisodeError> {
        let image_stream = Stream::TactileImage(side);
        self.put(image_stream, t, &schema::raw_image_msg(t.0, image_stream.frame_id(), &reading.image))?;
        self.put(Stream::TactileField(side), t, &schema::tactile_field_msg(t.0, side, reading))
    }

    /// Measured joints; also as `foxglove.JointStates` on `/joint_states`, and the arm's
    /// frames from the forward kinematics as `foxglove.FrameTransforms` on `/tf`.
    pub fn write_joints(&mut self, t: Timestamp, joints: &JointState) -> Result<(), EpisodeError> {
        let msg = JointVectorMsg { timestamp_ns: t.0, position: joints.position().to_vec() };
        self.put(Stream::JointState, t, &msg)?;
        let q = joints.position();
        let seq = self.foxglove_seq;
        let js = prost::Message::encode_to_vec(&schema::joint_states_msg(t.0, &q));
        let tf = prost::Message::encode_to_vec(&schema::frame_transforms_msg(t.0, &q, &self.mounts));
        for (id, bytes, topic) in
            [(self.foxglove_ids[0], js, schema::JOINT_STATES_TOPIC), (self.foxglove_ids[1], tf, schema::TF_TOPIC)]
        {
            write_message(&mut self.mcap, &self.name, (id, seq), t, &bytes, || format!("{topic} message {seq}"))?;
        }
        self.foxglove_seq += 1;
        Ok(())
    }

    /// Commanded joint targets.
    pub fn write_action(&mut self, t: Timestamp, action: &Action) -> Result<(), EpisodeError> {
        let msg = JointVectorMsg { timestamp_ns: t.0, position: action.target().to_vec() };
        self.put(Stream::Action, t, &msg)
    }

    /// Every stream of a synchronized frame, all stamped with `frame.time`.
    pub fn write_frame(&mut self, frame: &Frame) -> Result<(), EpisodeError> {
        for camera in Camera::BOTH {
            self.write_camera(camera, frame.time, frame.cameras.image(camera))?;
        }
        for side in Side::BOTH {
            self.write_tactile(side, frame.time, frame.tactile.sensor(side))?;
        }
        self.write_joints(frame.time, &frame.joints)?;
        self.write_action(frame.time, &frame.action)
    }

    /// Writes the episode metadata (with `outcome`) and the summary, and closes the file.
    /// Returns the sink (for in-memory writers); a file-backed writer has renamed its file into place.
    pub fn finish(mut self, outcome: &EpisodeOutcome) -> Result<W, EpisodeError> {
        let n_frames = self.counts.iter().copied().max().unwrap_or(0);
        let record = metadata::to_record(&self.meta, outcome, self.first_ns.unwrap_or(0), n_frames, self.clock);
        self.mcap.write_metadata(&record).map_err(|e| EpisodeError::Write {
            path: self.name.clone(),
            what: "episode metadata".into(),
            source: Box::new(e),
        })?;
        self.mcap.finish().map_err(|e| EpisodeError::Write {
            path: self.name.clone(),
            what: "the MCAP summary".into(),
            source: Box::new(e),
        })?;
        let mut sink = self.mcap.into_inner();
        sink.flush().map_err(|source| EpisodeError::Io { path: self.name.clone(), op: "flushing", source })?;
        if let Some((from, to)) = self.rename_to.take() {
            std::fs::rename(&from, &to).map_err(|source| EpisodeError::Io {
                path: to.clone(),
                op: "moving the finished episode into place",
                source,
            })?;
        }
        Ok(sink)
    }
}

/// One message on a known channel (`(channel id, sequence)`) at `t`; `what` names it in errors.
fn write_message<W: Write + Seek>(
    mcap: &mut mcap::Writer<W>,
    name: &Path,
    (channel_id, sequence): (u16, u32),
    t: Timestamp,
    bytes: &[u8],
    what: impl FnOnce() -> String,
) -> Result<(), EpisodeError> {
    let header = mcap::records::MessageHeader { channel_id, sequence, log_time: t.0, publish_time: t.0 };
    mcap.write_to_known_channel(&header, bytes).map_err(|e| EpisodeError::Write {
        path: name.to_path_buf(),
        what: what(),
        source: Box::new(e),
    })
}
