//! Synchronization to 30 Hz frame slots: jittered timestamps, a dropped frame, out-of-tolerance samples.

use std::io::Cursor;

use tactile_io::demo::DemoConfig;
use tactile_io::episode::{EpisodeReader, EpisodeWriter, ErrorKind, GapPolicy, SyncConfig, WriterConfig};
use tactile_io::payload::{Camera, EpisodeOutcome, Side, Timestamp};
use tactile_io::schema::Stream;

/// Deterministic jitter in [-max, max] ns for (stream, frame).
fn jitter(stream: usize, k: u32, max: i64) -> i64 {
    let h = u64::from(k).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (stream as u64 + 1).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    let h = h ^ (h >> 29);
    (h % (2 * max as u64 + 1)) as i64 - max
}

struct Plan {
    jitter_ns: i64,
    /// (stream, frame) samples that are never written.
    dropped: Vec<(Stream, u32)>,
    /// (stream, frame, offset) samples written at slot time + offset.
    shifted: Vec<(Stream, u32, i64)>,
}

fn record(demo: &DemoConfig, plan: &Plan) -> Vec<u8> {
    let mut w =
        EpisodeWriter::new(Cursor::new(Vec::new()), "sync.mcap", demo.meta(), &WriterConfig::default()).unwrap();
    for f in demo.frames() {
        let k = f.index;
        let at = |s: Stream| {
            let extra = plan.shifted.iter().find(|(ss, kk, _)| *ss == s && *kk == k).map_or(0, |x| x.2);
            // Frame 0 stays on time, so the episode start (slot 0) is exact.
            let j = if k == 0 { 0 } else { jitter(s.index(), k, plan.jitter_ns) };
            Timestamp((f.time.0 as i64 + j + extra) as u64)
        };
        let keep = |s: Stream| !plan.dropped.contains(&(s, k));
        for c in Camera::BOTH {
            let s = Stream::CameraImage(c);
            if keep(s) {
                w.write_camera(c, at(s), f.cameras.image(c)).unwrap();
            }
        }
        for side in Side::BOTH {
            // The sensor's image and fields come from the same SDK frame: one time.
            let s = Stream::TactileField(side);
            if keep(s) {
                w.write_tactile(side, at(s), f.tactile.sensor(side)).unwrap();
            }
        }
        if keep(Stream::JointState) {
            w.write_joints(at(Stream::JointState), &f.joints).unwrap();
        }
        if keep(Stream::Action) {
            w.write_action(at(Stream::Action), &f.action).unwrap();
        }
    }
    w.finish(&EpisodeOutcome::default()).unwrap().into_inner()
}

#[test]
fn jittered_streams_land_in_their_slots() {
    let demo = DemoConfig { n_frames: 90, ..DemoConfig::tiny() };
    let bytes = record(&demo, &Plan { jitter_ns: 8_000_000, dropped: vec![], shifted: vec![] });
    let reader = EpisodeReader::from_bytes("sync.mcap", bytes).unwrap();
    let mut frames = reader.frames(SyncConfig::default()).unwrap();
    let got: Vec<_> = frames.by_ref().collect::<Result<_, _>>().unwrap();
    assert_eq!(got.len(), 90);
    for f in &got {
        let want = demo.frame(f.index);
        assert_eq!(f.time, want.time);
        // Payloads are those of the right frame, although every timestamp moved by up to 8 ms.
        assert_eq!(f.joints, want.joints);
        assert_eq!(f.tactile, want.tactile);
        assert_eq!(f.cameras, want.cameras);
    }
    assert!(frames.report().gaps.is_empty());
}

#[test]
fn a_dropped_frame_is_a_reported_gap_and_the_rest_stay_aligned() {
    let demo = DemoConfig { n_frames: 60, ..DemoConfig::tiny() };
    let plan = Plan {
        jitter_ns: 5_000_000,
        dropped: vec![
            (Stream::TactileField(Side::Right), 20),
            (Stream::CameraImage(Camera::Wrist), 20),
            (Stream::Action, 41),
        ],
        // Frame 33's joints arrive 14 ms late: past the 10 ms tolerance, so that slot has none.
        shifted: vec![(Stream::JointState, 33, 14_000_000)],
    };
    let bytes = record(&demo, &plan);
    let reader = EpisodeReader::from_bytes("sync.mcap", bytes.clone()).unwrap();
    let mut frames = reader.frames(SyncConfig::default()).unwrap();
    let got: Vec<_> = frames.by_ref().collect::<Result<_, _>>().unwrap();
    let indices: Vec<u32> = got.iter().map(|f| f.index).collect();
    assert_eq!(got.len(), 57);
    assert!(!indices.contains(&20) && !indices.contains(&33) && !indices.contains(&41));
    for f in &got {
        assert_eq!(f.joints, demo.frame(f.index).joints, "frame {} misaligned", f.index);
        assert_eq!(f.tactile, demo.frame(f.index).tactile, "frame {} misaligned", f.index);
    }
    let report = frames.report();
    let gaps: Vec<(u64, Vec<Stream>)> = report.gaps.iter().map(|g| (g.slot, g.missing.clone())).collect();
    assert_eq!(
        gaps,
        vec![
            (
                20,
                vec![
                    Stream::CameraImage(Camera::Wrist),
                    Stream::TactileImage(Side::Right),
                    Stream::TactileField(Side::Right)
                ]
            ),
            (33, vec![Stream::JointState]),
            (41, vec![Stream::Action]),
        ]
    );
    // The late joint sample matched no slot and is counted, not silently used.
    assert_eq!(report.unmatched[Stream::JointState.index()], 1);

    // With the strict policy the first gap is an error naming the frame and the streams.
    let reader = EpisodeReader::from_bytes("sync.mcap", bytes).unwrap();
    let strict = SyncConfig { on_gap: GapPolicy::Error, ..SyncConfig::default() };
    let err = reader.frames(strict).unwrap().find_map(Result::err).unwrap();
    assert_eq!(err.kind(), ErrorKind::Gap);
    let msg = err.to_string();
    assert!(msg.contains("frame 20") && msg.contains("/tactile/right/field") && msg.contains("sync.mcap"), "{msg}");
}

#[test]
fn tolerance_must_stay_below_half_a_period() {
    let demo = DemoConfig { n_frames: 3, ..DemoConfig::tiny() };
    let reader =
        EpisodeReader::from_bytes("s.mcap", record(&demo, &Plan { jitter_ns: 0, dropped: vec![], shifted: vec![] }))
            .unwrap();
    let bad = SyncConfig { tolerance_ns: 17_000_000, ..SyncConfig::default() };
    assert_eq!(reader.frames(bad).err().map(|e| e.kind()), Some(ErrorKind::Config));
}

#[test]
fn a_stream_that_stops_early_becomes_gaps() {
    let demo = DemoConfig { n_frames: 90, ..DemoConfig::tiny() };
    let dropped = (30..90).map(|k| (Stream::CameraImage(Camera::Wrist), k)).collect();
    let bytes = record(&demo, &Plan { jitter_ns: 3_000_000, dropped, shifted: vec![] });
    let reader = EpisodeReader::from_bytes("dead_wrist.mcap", bytes).unwrap();
    let mut frames = reader.frames(SyncConfig::default()).unwrap();
    let got: Vec<_> = frames.by_ref().collect::<Result<_, _>>().unwrap();
    assert_eq!(got.iter().map(|f| f.index).collect::<Vec<_>>(), (0..30).collect::<Vec<_>>());
    let report = frames.report();
    assert_eq!(report.gaps.len(), 60);
    assert!(report.gaps.iter().all(|g| g.missing == vec![Stream::CameraImage(Camera::Wrist)]));
    assert_eq!(report.n_slots, 90);
}

#[test]
fn tactile_images_of_different_sizes_in_one_frame_are_an_error_not_a_gap() {
    let demo = DemoConfig { n_frames: 4, ..DemoConfig::tiny() };
    let mut w =
        EpisodeWriter::new(Cursor::new(Vec::new()), "sizes.mcap", demo.meta(), &WriterConfig::default()).unwrap();
    for f in demo.frames() {
        for c in Camera::BOTH {
            w.write_camera(c, f.time, f.cameras.image(c)).unwrap();
        }
        w.write_tactile(Side::Left, f.time, f.tactile.sensor(Side::Left)).unwrap();
        let mut right = f.tactile.sensor(Side::Right).clone();
        if f.index == 2 {
            right.image = tactile_io::payload::RgbImage::filled(8, 8, [0, 0, 0]).unwrap();
        }
        w.write_tactile(Side::Right, f.time, &right).unwrap();
        w.write_joints(f.time, &f.joints).unwrap();
        w.write_action(f.time, &f.action).unwrap();
    }
    let bytes = w.finish(&EpisodeOutcome::default()).unwrap().into_inner();
    let reader = EpisodeReader::from_bytes("sizes.mcap", bytes).unwrap();
    let results: Vec<_> = reader.frames(SyncConfig::default()).unwrap().collect();
    assert_eq!(results.len(), 3);
    assert!(results[0].is_ok() && results[1].is_ok());
    let err = results[2].as_ref().unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Payload);
    assert!(err.to_string().contains("frame 2") && err.to_string().contains("right tactile image"), "{err}");
}
