//! The channel layout of a TacWAM episode and the wire formats of its messages.
//!
//! Images use Foxglove's well-known `foxglove.RawImage` (protobuf), so cameras and tactile
//! images open as images in Foxglove. Tactile fields, joint states and actions use three small
//! protobuf schemas of our own (package `tacwam`), whose descriptors are embedded in the file, so
//! Foxglove decodes them too and can plot every number (`position[0]`, `wrench[2]`, ...).
//! Floats are `repeated float` (packed, little-endian f32 on the wire), which keeps the tactile
//! arrays compact and round-trips bit for bit. `docs/data-format.md` documents all of this.

use prost::Message as _;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};

use crate::payload::{Camera, Side};

/// MCAP profile string (the file's header).
pub const PROFILE: &str = "tacwam";
/// Message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "protobuf";
/// Schema encoding of every schema.
pub const SCHEMA_ENCODING: &str = "protobuf";
/// Name of the MCAP metadata record holding [`crate::payload::EpisodeMeta`] and the outcome.
pub const EPISODE_METADATA: &str = "tacwam.episode";
/// Version of this channel layout, written to the episode metadata (`format_version`).
pub const FORMAT_VERSION: u32 = 1;

/// Foxglove's raw image schema name.
pub const RAW_IMAGE_SCHEMA: &str = "foxglove.RawImage";
/// Our tactile field schema name.
pub const TACTILE_FIELD_SCHEMA: &str = "tacwam.TactileField";
/// Our joint state schema name.
pub const JOINT_STATE_SCHEMA: &str = "tacwam.JointState";
/// Our joint command (action) schema name.
pub const JOINT_COMMAND_SCHEMA: &str = "tacwam.JointCommand";

/// Every stream of an episode; each is one MCAP channel.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Stream {
    /// A camera's RGB image.
    CameraImage(Camera),
    /// A tactile sensor's rectified image.
    TactileImage(Side),
    /// A tactile sensor's force field, flow and wrench.
    TactileField(Side),
    /// Measured joints.
    JointState,
    /// Commanded joint targets.
    Action,
}

impl Stream {
    /// All streams, in the order a [`crate::payload::Frame`] is written.
    pub const ALL: [Stream; 8] = [
        Stream::CameraImage(Camera::Overhead),
        Stream::CameraImage(Camera::Wrist),
        Stream::TactileImage(Side::Left),
        Stream::TactileField(Side::Left),
        Stream::TactileImage(Side::Right),
        Stream::TactileField(Side::Right),
        Stream::JointState,
        Stream::Action,
    ];

    /// The MCAP topic.
    pub fn topic(self) -> &'static str {
        match self {
            Stream::CameraImage(Camera::Overhead) => "/camera/overhead/image",
            Stream::CameraImage(Camera::Wrist) => "/camera/wrist/image",
            Stream::TactileImage(Side::Left) => "/tactile/left/image",
            Stream::TactileImage(Side::Right) => "/tactile/right/image",
            Stream::TactileField(Side::Left) => "/tactile/left/field",
            Stream::TactileField(Side::Right) => "/tactile/right/field",
            Stream::JointState => "/joint_state",
            Stream::Action => "/action",
        }
    }

    /// The stream whose topic is `topic`, if any.
    pub fn from_topic(topic: &str) -> Option<Stream> {
        Stream::ALL.into_iter().find(|s| s.topic() == topic)
    }

    /// Position in [`Stream::ALL`].
    pub fn index(self) -> usize {
        match self {
            Stream::CameraImage(Camera::Overhead) => 0,
            Stream::CameraImage(Camera::Wrist) => 1,
            Stream::TactileImage(Side::Left) => 2,
            Stream::TactileField(Side::Left) => 3,
            Stream::TactileImage(Side::Right) => 4,
            Stream::TactileField(Side::Right) => 5,
            Stream::JointState => 6,
            Stream::Action => 7,
        }
    }

    /// The `frame_id` written into messages (sensor frame names).
    pub fn frame_id(self) -> &'static str {
        match self {
            Stream::CameraImage(Camera::Overhead) => "camera_overhead",
            Stream::CameraImage(Camera::Wrist) => "camera_wrist",
            Stream::TactileImage(Side::Left) | Stream::TactileField(Side::Left) => "tactile_left",
            Stream::TactileImage(Side::Right) | Stream::TactileField(Side::Right) => "tactile_right",
            Stream::JointState | Stream::Action => "base_link",
        }
    }

    /// Schema name this stream's channel must carry.
    pub fn schema_name(self) -> &'static str {
        match self {
            Stream::CameraImage(_) | Stream::TactileImage(_) => RAW_IMAGE_SCHEMA,
            Stream::TactileField(_) => TACTILE_FIELD_SCHEMA,
            Stream::JointState => JOINT_STATE_SCHEMA,
            Stream::Action => JOINT_COMMAND_SCHEMA,
        }
    }

    /// The schema's descriptor bytes (a serialized `FileDescriptorSet`).
    pub fn schema_data(self) -> Vec<u8> {
        match self {
            Stream::CameraImage(_) | Stream::TactileImage(_) => raw_image_descriptor(),
            Stream::TactileField(_) => tacwam_descriptor("TactileField"),
            Stream::JointState => tacwam_descriptor("JointState"),
            Stream::Action => tacwam_descriptor("JointCommand"),
        }
    }
}

/// Joint names written to the joint channels' metadata (`joint_names`, comma separated).
pub const JOINT_NAMES: [&str; 7] = ["joint1", "joint2", "joint3", "joint4", "joint5", "joint6", "gripper"];

/// One tactile sensor's dense outputs at one instant (`tacwam.TactileField`).
#[derive(Clone, PartialEq, prost::Message)]
pub struct TactileFieldMsg {
    /// Sample time, ns (equals the MCAP log time).
    #[prost(uint64, tag = "1")]
    pub timestamp_ns: u64,
    /// Sensor frame (`tactile_left` / `tactile_right`).
    #[prost(string, tag = "2")]
    pub frame_id: String,
    /// Grid rows (35).
    #[prost(uint32, tag = "3")]
    pub rows: u32,
    /// Grid columns (20).
    #[prost(uint32, tag = "4")]
    pub cols: u32,
    /// Force per node, N, `rows x cols x 3` row-major.
    #[prost(float, repeated, tag = "5")]
    pub force: Vec<f32>,
    /// Mesh flow per node, mm, `rows x cols x 3` row-major.
    #[prost(float, repeated, tag = "6")]
    pub flow: Vec<f32>,
    /// Resultant wrench `[Fx, Fy, Fz, Tx, Ty, Tz]`, N and N*m about the sensor origin.
    #[prost(float, repeated, tag = "7")]
    pub wrench: Vec<f32>,
}

/// A 7-vector in joint space with its time (`tacwam.JointState` and `tacwam.JointCommand`).
#[derive(Clone, PartialEq, prost::Message)]
pub struct JointVectorMsg {
    /// Sample time, ns (equals the MCAP log time).
    #[prost(uint64, tag = "1")]
    pub timestamp_ns: u64,
    /// 6 joints in rad, then the gripper opening in m.
    #[prost(float, repeated, tag = "2")]
    pub position: Vec<f32>,
}

fn field(name: &str, number: i32, ty: Type, repeated: bool) -> FieldDescriptorProto {
    FieldDescriptorProto {
        name: Some(name.into()),
        number: Some(number),
        label: Some(if repeated { Label::Repeated } else { Label::Optional } as i32),
        r#type: Some(ty as i32),
        json_name: Some(name.into()),
        ..Default::default()
    }
}

fn joint_fields() -> Vec<FieldDescriptorProto> {
    vec![field("timestamp_ns", 1, Type::Uint64, false), field("position", 2, Type::Float, true)]
}

/// Descriptor of the `tacwam` package, rooted at message `root` (what MCAP's protobuf
/// profile wants: a `FileDescriptorSet` whose files define the schema's full name).
fn tacwam_descriptor(root: &str) -> Vec<u8> {
    let messages = vec![
        DescriptorProto {
            name: Some("TactileField".into()),
            field: vec![
                field("timestamp_ns", 1, Type::Uint64, false),
                field("frame_id", 2, Type::String, false),
                field("rows", 3, Type::Uint32, false),
                field("cols", 4, Type::Uint32, false),
                field("force", 5, Type::Float, true),
                field("flow", 6, Type::Float, true),
                field("wrench", 7, Type::Float, true),
            ],
            ..Default::default()
        },
        DescriptorProto { name: Some("JointState".into()), field: joint_fields(), ..Default::default() },
        DescriptorProto { name: Some("JointCommand".into()), field: joint_fields(), ..Default::default() },
    ];
    let file = FileDescriptorProto {
        name: Some(format!("tacwam/{root}.proto")),
        package: Some("tacwam".into()),
        message_type: messages,
        syntax: Some("proto3".into()),
        ..Default::default()
    };
    FileDescriptorSet { file: vec![file] }.encode_to_vec()
}

fn raw_image_descriptor() -> Vec<u8> {
    use foxglove::Encode;
    foxglove::messages::RawImage::get_schema().map(|s| s.data.into_owned()).unwrap_or_default()
}

/// Builds a `foxglove.RawImage` message for an RGB image.
pub fn raw_image_msg(t_ns: u64, frame_id: &str, image: &crate::payload::RgbImage) -> foxglove::messages::RawImage {
    let sec = (t_ns / 1_000_000_000) as u32;
    let nsec = (t_ns % 1_000_000_000) as u32;
    foxglove::messages::RawImage {
        timestamp: Some(foxglove::messages::Timestamp::new(sec, nsec)),
        frame_id: frame_id.into(),
        width: image.width(),
        height: image.height(),
        encoding: "rgb8".into(),
        step: image.width() * 3,
        data: image.data().to_vec().into(),
    }
}

/// Builds a `tacwam.TactileField` message for one sensor's reading.
pub fn tactile_field_msg(t_ns: u64, side: Side, reading: &crate::payload::SensorReading) -> TactileFieldMsg {
    TactileFieldMsg {
        timestamp_ns: t_ns,
        frame_id: Stream::TactileField(side).frame_id().into(),
        rows: crate::payload::GRID_ROWS as u32,
        cols: crate::payload::GRID_COLS as u32,
        force: reading.force.as_slice().to_vec(),
        flow: reading.flow.as_slice().to_vec(),
        wrench: reading.wrench.values().to_vec(),
    }
}

/// Nanoseconds of a Foxglove timestamp.
pub fn foxglove_ns(t: &foxglove::messages::Timestamp) -> u64 {
    t.sec() as u64 * 1_000_000_000 + t.nsec() as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_are_unique_and_invertible() {
        for s in Stream::ALL {
            assert_eq!(Stream::from_topic(s.topic()), Some(s));
            assert_eq!(Stream::ALL[s.index()], s);
        }
        assert_eq!(Stream::from_topic("/nope"), None);
    }

    #[test]
    fn descriptors_decode_and_name_their_messages() {
        for s in Stream::ALL {
            let set = FileDescriptorSet::decode(s.schema_data().as_slice()).unwrap();
            let (package, msg) = s.schema_name().split_once('.').unwrap();
            let found =
                set.file.iter().any(|f| f.package() == package && f.message_type.iter().any(|m| m.name() == msg));
            assert!(found, "{} not defined by its descriptor", s.schema_name());
        }
    }

    /// The descriptor we publish must describe the bytes prost writes: same tags, same types.
    #[test]
    fn tactile_descriptor_matches_the_prost_message() {
        let set = FileDescriptorSet::decode(tacwam_descriptor("TactileField").as_slice()).unwrap();
        let msg = set.file[0].message_type.iter().find(|m| m.name() == "TactileField").unwrap();
        let by_name = |n: &str| msg.field.iter().find(|f| f.name() == n).unwrap();
        assert_eq!(by_name("force").number(), 5);
        assert_eq!(by_name("force").r#type(), Type::Float);
        assert_eq!(by_name("wrench").label(), Label::Repeated);
        // A message with only `force = [1.0]` encodes as tag 5, wire type 2 (packed), length 4.
        let bytes = TactileFieldMsg { force: vec![1.0], ..Default::default() }.encode_to_vec();
        assert_eq!(bytes, vec![(5 << 3) | 2, 4, 0, 0, 0x80, 0x3f]);
    }
}
