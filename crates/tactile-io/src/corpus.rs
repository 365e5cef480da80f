//! Deliberately broken episodes: the regression corpus under `fixtures/broken-episodes/` and
//! the seeds of the `episode_reader` fuzz target are made here, with the error each must cause.
//!
//! Every case starts from a small valid episode crafted directly with the `mcap` writer (so the
//! payload checks of [`crate::episode::EpisodeWriter`] cannot stop the damage) and breaks one thing.

use std::collections::BTreeMap;
use std::io::Cursor;

use prost::Message as _;

use crate::demo::DemoConfig;
use crate::episode::ErrorKind;
use crate::payload::{Camera, EpisodeOutcome, Side};
use crate::schema::{self, JointVectorMsg, Stream, TactileFieldMsg};

/// One broken file and what reading it must report.
#[derive(Clone, Debug)]
pub struct BrokenEpisode {
    /// File name in the corpus.
    pub name: &'static str,
    /// Its bytes.
    pub bytes: Vec<u8>,
    /// The error kind a reader must return.
    pub expect: ErrorKind,
    /// Text the error message must contain (channel, frame, ...), besides the file name.
    pub mentions: Vec<&'static str>,
}

/// Frame index and the change made to its left tactile field message.
type FieldTweak = (u32, fn(&mut TactileFieldMsg));

#[derive(Default)]
struct Tweaks {
    skip: Option<Stream>,
    /// Register this stream's channel with another stream's schema.
    schema_of: Option<(Stream, Stream)>,
    /// Change the left tactile field message of this frame.
    left_field: Option<FieldTweak>,
    /// Stamp the joint state of this frame with the time of frame 0.
    joint_time_reset_at: Option<u32>,
    no_metadata: bool,
}

const N_FRAMES: u32 = 12;

fn demo() -> DemoConfig {
    DemoConfig { n_frames: N_FRAMES, camera_wh: (8, 8), tactile_wh: (4, 8), seed: 3, start_ns: 1_000_000_000 }
}

fn craft(tw: &Tweaks) -> Vec<u8> {
    let demo = demo();
    let mut w = mcap::WriteOptions::new()
        .profile(schema::PROFILE)
        .compression(Some(mcap::Compression::Zstd))
        // Small chunks, so that a file has several and damage can be localized.
        .chunk_size(Some(16 << 10))
        .create(Cursor::new(Vec::new()))
        .unwrap_or_else(|e| unreachable!("in-memory MCAP writer: {e}"));
    let mut ids = BTreeMap::new();
    for stream in Stream::ALL {
        if tw.skip == Some(stream) {
            continue;
        }
        let schema_stream = match tw.schema_of {
            Some((s, other)) if s == stream => other,
            _ => stream,
        };
        let sid = w
            .add_schema(schema_stream.schema_name(), schema::SCHEMA_ENCODING, &schema_stream.schema_data())
            .unwrap_or_else(|e| unreachable!("{e}"));
        let cid = w
            .add_channel(sid, stream.topic(), schema::MESSAGE_ENCODING, &BTreeMap::new())
            .unwrap_or_else(|e| unreachable!("{e}"));
        ids.insert(stream, cid);
    }
    let mut seq = 0u32;
    for frame in demo.frames() {
        let k = frame.index;
        let t = frame.time.0;
        for stream in Stream::ALL {
            let Some(&channel_id) = ids.get(&stream) else { continue };
            let mut log_time = t;
            let bytes = match stream {
                Stream::CameraImage(c) => {
                    schema::raw_image_msg(t, stream.frame_id(), frame.cameras.image(c)).encode_to_vec()
                }
                Stream::TactileImage(s) => {
                    schema::raw_image_msg(t, stream.frame_id(), &frame.tactile.sensor(s).image).encode_to_vec()
                }
                Stream::TactileField(s) => {
                    let mut msg = schema::tactile_field_msg(t, s, frame.tactile.sensor(s));
                    if let (Side::Left, Some((at, f))) = (s, tw.left_field)
                        && at == k
                    {
                        f(&mut msg);
                    }
                    msg.encode_to_vec()
                }
                Stream::JointState => {
                    if tw.joint_time_reset_at == Some(k) {
                        log_time = demo.time_of(0).0;
                    }
                    JointVectorMsg { timestamp_ns: log_time, position: frame.joints.position().to_vec() }
                        .encode_to_vec()
                }
                Stream::Action => {
                    JointVectorMsg { timestamp_ns: t, position: frame.action.target().to_vec() }.encode_to_vec()
                }
            };
            let header = mcap::records::MessageHeader { channel_id, sequence: seq, log_time, publish_time: log_time };
            seq += 1;
            w.write_to_known_channel(&header, &bytes).unwrap_or_else(|e| unreachable!("{e}"));
        }
    }
    if !tw.no_metadata {
        let outcome = EpisodeOutcome { success: Some(true), failure_reason: None };
        let rec = crate::episode::metadata_record(
            &demo.meta(),
            &outcome,
            demo.start_ns,
            u64::from(N_FRAMES),
            crate::episode::Clock::Episode,
        );
        w.write_metadata(&rec).unwrap_or_else(|e| unreachable!("{e}"));
    }
    w.finish().unwrap_or_else(|e| unreachable!("{e}"));
    w.into_inner().into_inner()
}

/// A valid episode of the corpus geometry (the starting point of every broken case).
pub fn valid_episode() -> Vec<u8> {
    craft(&Tweaks::default())
}

/// Every broken case.
pub fn broken_episodes() -> Vec<BrokenEpisode> {
    let valid = valid_episode();
    let mut flipped = valid.clone();
    // Flip a byte in the middle of the first chunk's compressed records. The first chunk starts
    // after the magic (8) and the header record; its compressed data comes after its header.
    let first_chunk = find_first_chunk(&valid).unwrap_or(64);
    let at = (first_chunk + 200).min(flipped.len() - 100);
    flipped[at] ^= 0x40;
    vec![
        BrokenEpisode {
            name: "empty.mcap",
            bytes: Vec::new(),
            expect: ErrorKind::Corrupt,
            mentions: vec!["not an MCAP file"],
        },
        BrokenEpisode {
            name: "not_mcap.mcap",
            bytes: b"frame,force\n0,1.0\n".to_vec(),
            expect: ErrorKind::Corrupt,
            mentions: vec!["not an MCAP file"],
        },
        BrokenEpisode {
            name: "truncated.mcap",
            bytes: valid[..valid.len() * 3 / 5].to_vec(),
            expect: ErrorKind::Truncated,
            mentions: vec!["truncated"],
        },
        BrokenEpisode {
            name: "flipped_chunk_byte.mcap",
            bytes: flipped,
            expect: ErrorKind::Corrupt,
            mentions: vec!["chunk 0", "frames 0..="],
        },
        BrokenEpisode {
            name: "wrong_schema.mcap",
            bytes: craft(&Tweaks {
                schema_of: Some((Stream::TactileField(Side::Left), Stream::JointState)),
                ..Default::default()
            }),
            expect: ErrorKind::WrongSchema,
            mentions: vec!["/tactile/left/field", "tacwam.JointState"],
        },
        BrokenEpisode {
            name: "short_force_array.mcap",
            bytes: craft(&Tweaks {
                left_field: Some((5, |m| {
                    m.force.pop();
                })),
                ..Default::default()
            }),
            expect: ErrorKind::Payload,
            mentions: vec!["/tactile/left/field", "frame 5", "force field", "2099"],
        },
        BrokenEpisode {
            name: "nan_force.mcap",
            bytes: craft(&Tweaks { left_field: Some((7, |m| m.force[100] = f32::NAN)), ..Default::default() }),
            expect: ErrorKind::Payload,
            mentions: vec!["/tactile/left/field", "frame 7", "element 100 is NaN"],
        },
        BrokenEpisode {
            name: "missing_wrist_camera.mcap",
            bytes: craft(&Tweaks { skip: Some(Stream::CameraImage(Camera::Wrist)), ..Default::default() }),
            expect: ErrorKind::MissingStream,
            mentions: vec!["/camera/wrist/image"],
        },
        BrokenEpisode {
            name: "non_monotonic_joints.mcap",
            bytes: craft(&Tweaks { joint_time_reset_at: Some(4), ..Default::default() }),
            expect: ErrorKind::Payload,
            mentions: vec!["/joint_state", "message 4", "does not follow"],
        },
        BrokenEpisode {
            name: "no_episode_metadata.mcap",
            bytes: craft(&Tweaks { no_metadata: true, ..Default::default() }),
            expect: ErrorKind::Metadata,
            mentions: vec!["tacwam.episode"],
        },
    ]
}

/// Offset of the first chunk record (opcode 0x06), found by walking records after the magic.
fn find_first_chunk(bytes: &[u8]) -> Option<usize> {
    let mut pos = 8;
    while pos + 9 <= bytes.len() {
        let op = bytes[pos];
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().ok()?) as usize;
        if op == 0x06 {
            return Some(pos);
        }
        pos = pos.checked_add(9 + len)?;
    }
    None
}
