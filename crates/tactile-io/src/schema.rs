//! The channel layout of a TacWAM episode and the wire formats of its messages.
//!
//! Images use Foxglove's well-known `foxglove.RawImage` (protobuf), so cameras and tactile
//! images open as images in Foxglove. Tactile fields, joint states and actions use three small
//! protobuf schemas of our own (package `tacwam`, `proto/tacwam/*.proto`, compiled at build time),
//! whose descriptors are embedded in the file, each schema with its own `.proto` file only, so
//! Foxglove decodes them too and can plot every number (`position[0]`, `wrench[2]`, ...).
//! Floats are `repeated float` (packed, little-endian f32 on the wire), which keeps the tactile
//! arrays compact and round-trips bit for bit. `docs/data-format.md` documents all of this.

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
            Stream::CameraImage(_) | Stream::TactileImage(_) => foxglove_descriptor::<foxglove::messages::RawImage>(),
            Stream::TactileField(_) => TACTILE_FIELD_FDS.to_vec(),
            Stream::JointState => JOINT_STATE_FDS.to_vec(),
            Stream::Action => JOINT_COMMAND_FDS.to_vec(),
        }
    }
}

/// Foxglove's joint states: the measured joints under the Piper URDF's joint names.
pub const JOINT_STATES_TOPIC: &str = "/joint_states";
/// Schema of [`JOINT_STATES_TOPIC`].
pub const JOINT_STATES_SCHEMA: &str = "foxglove.JointStates";
/// The arm's link frames, the pads and the cameras (Foxglove's 3D panel).
pub const TF_TOPIC: &str = "/tf";
/// Schema of [`TF_TOPIC`].
pub const FRAME_TRANSFORMS_SCHEMA: &str = "foxglove.FrameTransforms";

/// Joint names written to the joint channels' metadata (`joint_names`, comma separated).
pub const JOINT_NAMES: [&str; 7] = ["joint1", "joint2", "joint3", "joint4", "joint5", "joint6", "gripper"];

/// The `tacwam` messages, generated by prost-build from `proto/tacwam/*.proto`.
#[allow(missing_docs, unreachable_pub, clippy::all)]
pub mod proto {
    include!(concat!(env!("OUT_DIR"), "/tacwam.rs"));
}

/// One tactile sensor's dense outputs at one instant (`tacwam.TactileField`).
pub type TactileFieldMsg = proto::TactileField;

/// A 7-vector in joint space with its time: `tacwam.JointState`, which `tacwam.JointCommand`
/// equals field for field (so one type encodes both).
pub type JointVectorMsg = proto::JointState;

/// The descriptors of the `tacwam` messages: each a serialized `FileDescriptorSet` holding just
/// the message's own `.proto` file (compiled by protox at build time), so tools that merge the
/// descriptor pools of several schemas never see a file twice.
const TACTILE_FIELD_FDS: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/TactileField.fds"));
const JOINT_STATE_FDS: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/JointState.fds"));
const JOINT_COMMAND_FDS: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/JointCommand.fds"));

/// The descriptor of one of Foxglove's well-known messages, as the `foxglove` crate carries it.
pub(crate) fn foxglove_descriptor<T: foxglove::Encode>() -> Vec<u8> {
    T::get_schema().map(|s| s.data.into_owned()).unwrap_or_default()
}

fn stamp(t_ns: u64) -> foxglove::messages::Timestamp {
    foxglove::messages::Timestamp::new((t_ns / 1_000_000_000) as u32, (t_ns % 1_000_000_000) as u32)
}

/// `foxglove.JointStates` of a joint state: `joint1`..`joint6` (rad), the URDF's finger joints
/// `joint7` = opening / 2 and `joint8` = -opening / 2 (m, prismatic), and `gripper`, the
/// opening itself (m).
pub fn joint_states_msg(t_ns: u64, q: &[f32; crate::payload::N_JOINTS]) -> foxglove::messages::JointStates {
    use foxglove::messages::JointState;
    let joint = |name: &str, v: f64| JointState { name: name.into(), position: Some(v), ..Default::default() };
    let mut joints: Vec<JointState> = JOINT_NAMES[..6].iter().zip(q).map(|(n, &v)| joint(n, f64::from(v))).collect();
    let opening = f64::from(q[6]);
    joints.push(joint("joint7", opening / 2.0));
    joints.push(joint("joint8", -opening / 2.0));
    joints.push(joint("gripper", opening));
    foxglove::messages::JointStates { timestamp: Some(stamp(t_ns)), joints }
}

/// `foxglove.FrameTransforms` of a joint state: `base_link` to `link1`..`link6` from the forward
/// kinematics, `link6` to the pads `tactile_left` / `tactile_right` and to `camera_wrist`, and
/// `base_link` to `camera_overhead`; metres, the frame ids the image and field channels name.
pub fn frame_transforms_msg(
    t_ns: u64,
    q: &[f32; crate::payload::N_JOINTS],
    mounts: &crate::kinematics::CameraMounts,
) -> foxglove::messages::FrameTransforms {
    use crate::kinematics::{FINGER_ORIGIN_MM, link_poses, pad_in_tcp};
    use foxglove::messages::{FrameTransform, Quaternion, Vector3};
    let tf = |parent: &str, child: &str, p: &nalgebra::Isometry3<f64>| {
        let (v, r) = (p.translation.vector * 1e-3, p.rotation);
        FrameTransform {
            timestamp: Some(stamp(t_ns)),
            parent_frame_id: parent.into(),
            child_frame_id: child.into(),
            translation: Some(Vector3 { x: v.x, y: v.y, z: v.z }),
            rotation: Some(Quaternion { x: r.i, y: r.j, z: r.k, w: r.w }),
        }
    };
    let arm = [0, 1, 2, 3, 4, 5].map(|i| f64::from(q[i]));
    let links = link_poses(&arm);
    let base = Stream::JointState.frame_id();
    let mut transforms: Vec<FrameTransform> =
        links.iter().enumerate().map(|(i, p)| tf(base, &format!("link{}", i + 1), p)).collect();
    let tcp = nalgebra::Isometry3::translation(0.0, 0.0, FINGER_ORIGIN_MM);
    for side in Side::BOTH {
        let pad = tcp * pad_in_tcp(side, f64::from(q[6]) * 1e3);
        transforms.push(tf("link6", Stream::TactileImage(side).frame_id(), &pad));
    }
    transforms.push(tf("link6", Stream::CameraImage(Camera::Wrist).frame_id(), &mounts.wrist_in_flange));
    transforms.push(tf(base, Stream::CameraImage(Camera::Overhead).frame_id(), &mounts.overhead_in_base));
    foxglove::messages::FrameTransforms { transforms }
}

/// Builds a `foxglove.RawImage` message for an RGB image.
pub fn raw_image_msg(t_ns: u64, frame_id: &str, image: &crate::payload::RgbImage) -> foxglove::messages::RawImage {
    foxglove::messages::RawImage {
        timestamp: Some(stamp(t_ns)),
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

    use prost::Message as _;
    use prost_types::FileDescriptorSet;
    use prost_types::field_descriptor_proto::{Label, Type};

    #[test]
    fn descriptors_decode_and_name_their_messages() {
        for s in Stream::ALL {
            let set = FileDescriptorSet::decode(s.schema_data().as_slice()).unwrap();
            let (package, msg) = s.schema_name().split_once('.').unwrap();
            let found =
                set.file.iter().any(|f| f.package() == package && f.message_type.iter().any(|m| m.name() == msg));
            assert!(found, "{} not defined by its descriptor", s.schema_name());
            if package == "tacwam" {
                // Each schema carries its own file, under its own name, and nothing else.
                assert_eq!(set.file.len(), 1, "{}", s.schema_name());
                assert_eq!(set.file[0].name(), format!("tacwam/{msg}.proto"));
                assert_eq!(set.file[0].message_type.len(), 1);
            }
        }
    }

    /// The descriptor we publish must describe the bytes prost writes: same tags, same types.
    #[test]
    fn tactile_descriptor_matches_the_prost_message() {
        let set = FileDescriptorSet::decode(TACTILE_FIELD_FDS).unwrap();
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
