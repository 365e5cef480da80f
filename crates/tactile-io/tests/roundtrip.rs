//! Round trip: a 300-frame episode with every stream, written and read back bit for bit.

use tactile_io::demo::DemoConfig;
use tactile_io::episode::{EpisodeIndex, EpisodeReader, EpisodeWriter, SyncConfig, WriterConfig};
use tactile_io::payload::{EpisodeOutcome, Frame};
use tactile_io::schema::Stream;

/// Every float compared by its bits, every byte by value.
fn bits(f: &Frame) -> Vec<u32> {
    let mut out = vec![f.index, (f.time.0 >> 32) as u32, f.time.0 as u32];
    for img in [&f.cameras.overhead, &f.cameras.wrist] {
        out.extend([img.width(), img.height()]);
        out.extend(img.data().iter().map(|&b| u32::from(b)));
    }
    for s in f.tactile.sensors() {
        out.extend([s.image.width(), s.image.height()]);
        out.extend(s.image.data().iter().map(|&b| u32::from(b)));
        out.extend(s.force.as_slice().iter().map(|v| v.to_bits()));
        out.extend(s.flow.as_slice().iter().map(|v| v.to_bits()));
        out.extend(s.wrench.values().iter().map(|v| v.to_bits()));
    }
    out.extend(f.joints.position().iter().map(|v| v.to_bits()));
    out.extend(f.action.target().iter().map(|v| v.to_bits()));
    out
}

#[test]
fn three_hundred_frames_round_trip_bit_for_bit() {
    let demo = DemoConfig { seed: 11, ..DemoConfig::tiny() };
    assert_eq!(demo.n_frames, 300);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ep.mcap");
    let mut w = EpisodeWriter::create(&path, demo.meta(), &WriterConfig::default()).unwrap();
    let written: Vec<Frame> = demo.frames().collect();
    for f in &written {
        w.write_frame(f).unwrap();
    }
    // Nothing is visible under the final name until finish().
    assert!(!path.exists());
    let outcome = EpisodeOutcome { success: Some(false), failure_reason: Some("timeout".into()) };
    w.finish(&outcome).unwrap();
    assert!(path.exists());

    let reader = EpisodeReader::open(&path).unwrap();
    let mut frames = reader.frames(SyncConfig::default()).unwrap();
    let read: Vec<Frame> = frames.by_ref().collect::<Result<_, _>>().unwrap();
    assert_eq!(read.len(), written.len());
    for (a, b) in written.iter().zip(&read) {
        assert_eq!(bits(a), bits(b), "frame {} differs", a.index);
    }
    let report = frames.report();
    assert_eq!((report.n_slots, report.n_frames), (300, 300));
    assert!(report.gaps.is_empty() && report.unmatched.iter().all(|&n| n == 0));

    // The index, from the summary alone, agrees with the full reader.
    let index = EpisodeIndex::read(&path).unwrap();
    assert_eq!(&index, reader.index());
    assert_eq!(index.meta, demo.meta());
    assert_eq!(index.outcome, outcome);
    assert_eq!(index.n_frames, 300);
    assert_eq!(index.start_ns, demo.time_of(0).0);
    assert!((index.duration_s() - 299.0 / 30.0).abs() < 1e-6);
    for stream in Stream::ALL {
        let s = index.streams.iter().find(|s| s.topic == stream.topic()).unwrap();
        assert_eq!((s.message_count, s.schema.as_str()), (300, stream.schema_name()));
    }
}

#[test]
fn writer_refuses_what_the_reader_would_refuse() {
    let demo = DemoConfig { n_frames: 3, ..DemoConfig::tiny() };
    let mut w = EpisodeWriter::new(std::io::Cursor::new(Vec::new()), "mem.mcap", demo.meta(), &WriterConfig::default())
        .unwrap();
    let f = demo.frame(1);
    w.write_frame(&f).unwrap();
    let err = w.write_joints(demo.time_of(0), &f.joints).unwrap_err();
    assert!(err.to_string().contains("/joint_state") && err.to_string().contains("does not follow"), "{err}");

    let mut meta = demo.meta();
    meta.fps = 0.0;
    assert!(EpisodeWriter::new(std::io::Cursor::new(Vec::new()), "mem.mcap", meta, &WriterConfig::default()).is_err());
}

#[test]
fn unfinished_recording_is_left_as_partial() {
    let demo = DemoConfig { n_frames: 2, ..DemoConfig::tiny() };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ep.mcap");
    let mut w = EpisodeWriter::create(&path, demo.meta(), &WriterConfig::default()).unwrap();
    w.write_frame(&demo.frame(0)).unwrap();
    drop(w);
    assert!(!path.exists());
    assert!(dir.path().join("ep.mcap.partial").exists());
}

#[test]
fn dataset_statistics_are_computed_saved_and_loaded_next_to_the_episodes() {
    use tactile_io::stats::{DatasetStats, Quantity};
    let dir = tempfile::tempdir().unwrap();
    let mut all = Vec::new();
    for seed in 0..2 {
        let demo = DemoConfig { n_frames: 20, seed, ..DemoConfig::tiny() };
        let mut w =
            EpisodeWriter::create(dir.path().join(format!("ep{seed}.mcap")), demo.meta(), &WriterConfig::default())
                .unwrap();
        for f in demo.frames() {
            w.write_frame(&f).unwrap();
            all.push(f);
        }
        w.finish(&EpisodeOutcome::default()).unwrap();
    }
    let stats = DatasetStats::compute_dataset(dir.path(), SyncConfig::default(), 5.0).unwrap();
    assert_eq!((stats.n_episodes, stats.n_frames), (2, 40));
    assert_eq!(DatasetStats::load(DatasetStats::path_for(dir.path())).unwrap(), stats);
    // Joint 0's mean and std agree with a direct two-pass computation over the same frames.
    let q0: Vec<f64> = all.iter().map(|f| f64::from(f.joints.position()[0])).collect();
    let mean = q0.iter().sum::<f64>() / q0.len() as f64;
    let std = (q0.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / q0.len() as f64).sqrt();
    let got = stats.get(Quantity::Joints);
    assert!((f64::from(got.mean[0]) - mean).abs() < 1e-6 && (f64::from(got.std[0]) - std).abs() < 1e-6);
    // Force statistics count every node of both sensors: 40 frames x 2 sensors x 700 nodes.
    assert_eq!(stats.force.count, 40 * 2 * 700);
}

#[test]
fn extra_json_channels_are_written_and_skipped_by_the_reader() {
    let demo = DemoConfig { n_frames: 5, ..DemoConfig::tiny() };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("trial.mcap");
    let mut w = EpisodeWriter::create(&path, demo.meta(), &WriterConfig::default()).unwrap();
    let schema = r#"{"type":"object","properties":{"kind":{"type":"string"}}}"#;
    let events = w.add_json_channel("/deploy/events", "tacwam.Event", schema).unwrap();
    assert!(w.add_json_channel("/deploy/events", "tacwam.Event", schema).is_err(), "topics are unique");
    assert!(w.add_json_channel("/action", "x", schema).is_err(), "the layout's topics are reserved");
    let frames: Vec<Frame> = demo.frames().collect();
    for f in &frames {
        w.write_frame(f).unwrap();
        w.write_json(events, f.time, br#"{"kind":"hold"}"#).unwrap();
        w.write_json(events, f.time, br#"{"kind":"clamp"}"#).unwrap();
    }
    let e = w.write_json(events, frames[0].time, b"{}").unwrap_err().to_string();
    assert!(e.contains("/deploy/events"), "{e}");
    w.finish(&EpisodeOutcome::default()).unwrap();

    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let ch = summary.channels.values().find(|c| c.topic == "/deploy/events").unwrap();
    assert_eq!(ch.message_encoding, "json");
    assert_eq!(ch.schema.as_ref().unwrap().encoding, "jsonschema");
    let n = mcap::MessageStream::new(&bytes)
        .unwrap()
        .filter(|m| m.as_ref().unwrap().channel.topic == "/deploy/events")
        .count();
    assert_eq!(n, 10);
    let back: Vec<Frame> =
        EpisodeReader::open(&path).unwrap().frames(SyncConfig::default()).unwrap().map(|f| f.unwrap()).collect();
    assert_eq!(back, frames);
}

/// Foxglove's own conventions: `/joint_states` as `foxglove.JointStates` and `/tf` as
/// `foxglove.FrameTransforms` beside every joint state, decoded here with Foxglove's message
/// types from nothing but the file; the `clock` the metadata names.
#[test]
fn foxglove_channels_decode_with_foxglove_types() {
    use prost::Message as _;
    let demo = DemoConfig { seed: 3, n_frames: 5, ..DemoConfig::tiny() };
    let config = WriterConfig { clock: tactile_io::episode::Clock::Unix, ..WriterConfig::default() };
    let mut w = EpisodeWriter::new(std::io::Cursor::new(Vec::new()), "fox.mcap", demo.meta(), &config).unwrap();
    let written: Vec<Frame> = demo.frames().collect();
    for f in &written {
        w.write_frame(f).unwrap();
    }
    let bytes = w.finish(&EpisodeOutcome::default()).unwrap().into_inner();
    let reader = EpisodeReader::from_bytes("fox.mcap", bytes.clone()).unwrap();
    assert_eq!(reader.index().clock, tactile_io::episode::Clock::Unix);
    assert_eq!(
        reader.frames(SyncConfig::default()).unwrap().count(),
        5,
        "the extra channels do not disturb the reader"
    );

    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let schema_of = |topic: &str| {
        let c = summary.channels.values().find(|c| c.topic == topic).unwrap();
        c.schema.as_ref().unwrap().name.clone()
    };
    assert_eq!(schema_of("/joint_states"), "foxglove.JointStates");
    assert_eq!(schema_of("/tf"), "foxglove.FrameTransforms");
    let (mut js, mut tf) = (Vec::new(), Vec::new());
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        match m.channel.topic.as_str() {
            "/joint_states" => js.push(foxglove::messages::JointStates::decode(&m.data[..]).unwrap()),
            "/tf" => tf.push(foxglove::messages::FrameTransforms::decode(&m.data[..]).unwrap()),
            _ => {}
        }
    }
    assert_eq!((js.len(), tf.len()), (5, 5));
    let q = written[2].joints.position();
    let names: Vec<&str> = js[2].joints.iter().map(|j| j.name.as_str()).collect();
    assert_eq!(names, ["joint1", "joint2", "joint3", "joint4", "joint5", "joint6", "joint7", "joint8", "gripper"]);
    assert_eq!(js[2].joints[1].position, Some(f64::from(q[1])));
    assert_eq!(js[2].joints[8].position, Some(f64::from(q[6])));
    // link6 is where the forward kinematics puts the flange, in metres.
    let arm = [0, 1, 2, 3, 4, 5].map(|i| f64::from(q[i]));
    let flange = tactile_io::kinematics::forward_kinematics(&arm).translation.vector * 1e-3;
    let link6 = tf[2].transforms.iter().find(|t| t.child_frame_id == "link6").unwrap();
    assert_eq!(link6.parent_frame_id, "base_link");
    let v = link6.translation.as_ref().unwrap();
    assert!((v.x - flange.x).abs() < 1e-12 && (v.y - flange.y).abs() < 1e-12 && (v.z - flange.z).abs() < 1e-12);
    // Every frame an image or field channel names has a transform.
    for s in Stream::ALL {
        assert!(
            tf[0].transforms.iter().any(|t| t.child_frame_id == s.frame_id() || t.parent_frame_id == s.frame_id()),
            "{}",
            s.frame_id()
        );
    }
}
