//! `fixtures/lerobot-v3/`: a dataset written by LeRobot 0.4.4's own code, with what LeRobot
//! returns per frame (`expected.json`). Parquet values must match bit for bit, decoded video
//! means within 1/255; import, export and import again must round-trip.

use std::path::{Path, PathBuf};

use lerobot::{Dataset, LeRobotError, Mapping};
use serde_json::Value;
use tactile_io::episode::{EpisodeReader, SyncConfig};
use tactile_io::payload::Side;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/lerobot-v3")
}

fn expected() -> Value {
    serde_json::from_str(&std::fs::read_to_string(fixture().join("expected.json")).unwrap()).unwrap()
}

/// Whether `ffmpeg` and `ffprobe` run here; without them the video tests are skipped, unless
/// `TACWAM_REQUIRE_FFMPEG` is set (CI sets it), where their absence fails the test.
fn have_ffmpeg() -> bool {
    let ok = lerobot::video::available();
    if !ok {
        assert!(
            std::env::var_os("TACWAM_REQUIRE_FFMPEG").is_none(),
            "TACWAM_REQUIRE_FFMPEG is set but ffmpeg is missing"
        );
        eprintln!("SKIPPED: no ffmpeg / ffprobe here (apt-get install ffmpeg)");
    }
    ok
}

fn f32s(v: &Value) -> Vec<f32> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect()
}

#[test]
fn parquet_values_are_what_lerobot_returns_bit_for_bit() {
    let ds = Dataset::open(fixture().join("dataset")).unwrap();
    assert_eq!(ds.info().fps, 30);
    assert_eq!(ds.tasks(), ["pick up the chip", "wipe the board"]);
    let lens: Vec<u64> = ds.episodes().iter().map(|e| e.length).collect();
    assert_eq!(lens, [40, 25]);
    assert!((ds.episodes()[1].videos["observation.images.wrist"].from_timestamp - 4.0 / 3.0).abs() < 1e-12);
    let exp = expected();
    let mut cache = None;
    let eps = [ds.read_episode(0, &mut cache).unwrap(), ds.read_episode(1, &mut cache).unwrap()];
    assert_eq!(eps[1].task, "wipe the board");
    for rec in exp["frames"].as_array().unwrap() {
        let e = &eps[rec["episode_index"].as_u64().unwrap() as usize];
        let f = rec["frame_index"].as_u64().unwrap() as usize;
        assert_eq!(e.timestamps[f], rec["timestamp"].as_f64().unwrap() as f32);
        for key in ["observation.state", "action"] {
            let got = e.row(key, f).unwrap();
            let want = f32s(&rec[key]);
            assert_eq!(
                got.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                want.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
            );
        }
        let force = e.row("observation.tactile.left_force", f).unwrap();
        assert_eq!(force.len(), 2100);
        for (idx, v) in rec["observation.tactile.left_force"]["probes"].as_object().unwrap() {
            let ijk: Vec<usize> = idx.split(',').map(|s| s.parse().unwrap()).collect();
            assert_eq!(force[(ijk[0] * 20 + ijk[1]) * 3 + ijk[2]], v.as_f64().unwrap() as f32, "{idx}");
        }
    }
}

fn mean_rgb(rgb: &[u8]) -> [f64; 3] {
    let n = (rgb.len() / 3) as f64;
    [0, 1, 2].map(|c| rgb.iter().skip(c).step_by(3).map(|&b| f64::from(b)).sum::<f64>() / n / 255.0)
}

#[test]
fn decoded_frames_match_lerobots_decoder() {
    if !have_ffmpeg() {
        return;
    }
    let ds = Dataset::open(fixture().join("dataset")).unwrap();
    let exp = expected();
    let frames = exp["frames"].as_array().unwrap();
    let mut cache = None;
    let mut probes = Default::default();
    let mut worst = 0.0f64;
    for e in 0..2 {
        let data = ds.read_episode(e, &mut cache).unwrap();
        for key in ds.info().features.video_keys() {
            let mut dec = ds.video(&key, &data, &mut probes).unwrap();
            for f in 0..data.len() {
                let got = mean_rgb(&dec.next_frame().unwrap());
                let rec = frames.iter().find(|r| r["episode_index"] == e && r["frame_index"] == f).unwrap();
                let want = f32s(&rec["video"][&key]["decoded_mean_rgb"]);
                for c in 0..3 {
                    worst = worst.max((got[c] - f64::from(want[c])).abs());
                }
            }
        }
    }
    assert!(worst < 1.0 / 255.0, "worst mean difference {worst}");
}

#[test]
fn import_export_import_round_trips() {
    if !have_ffmpeg() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let demos = tmp.path().join("demos");
    let report = lerobot::import_dataset(&fixture().join("dataset"), &demos, &Mapping::default()).unwrap();
    assert_eq!((report.episodes, report.frames), (2, 65));
    // The fixture has one force field; the rest is synthesized and said so.
    assert!(report.synthesized.iter().any(|s| s.starts_with("left wrench: resultant")), "{:?}", report.synthesized);
    assert!(report.synthesized.iter().any(|s| s.starts_with("right force: zeros")), "{:?}", report.synthesized);
    assert!(demos.join("stats.json").is_file() && demos.join("import.json").is_file());
    let exp = expected();
    let reader = EpisodeReader::open(&report.files[1]).unwrap();
    assert_eq!(reader.index().meta.prompt, "wipe the board");
    assert_eq!(reader.index().meta.task, "wipe_the_board");
    let frames: Vec<_> = reader.frames(SyncConfig::default()).unwrap().map(Result::unwrap).collect();
    assert_eq!(frames.len(), 25);
    let rec =
        exp["frames"].as_array().unwrap().iter().find(|r| r["episode_index"] == 1 && r["frame_index"] == 7).unwrap();
    assert_eq!(frames[7].joints.position().to_vec(), f32s(&rec["observation.state"]));
    assert_eq!(frames[7].action.target().to_vec(), f32s(&rec["action"]));
    let fz: f32 = frames[7].tactile.sensor(Side::Left).force.as_slice().iter().skip(2).step_by(3).sum();
    assert!((frames[7].tactile.sensor(Side::Left).wrench.values()[2] - fz).abs() < 1e-3);

    // Export, then import the export: the parquet values survive exactly, video within AV1's loss.
    let exported = tmp.path().join("exported");
    let files: Vec<PathBuf> = report.files.clone();
    let out =
        lerobot::export_dataset(&files, &exported, "tacwam-test", Some(&tmp.path().join("expected.json"))).unwrap();
    assert_eq!((out.episodes, out.frames), (2, 65));
    let ds = Dataset::open(&exported).unwrap();
    assert_eq!(ds.tasks(), ["pick up the chip", "wipe the board"]);
    let again = tmp.path().join("again");
    let back = lerobot::import_dataset(&exported, &again, &Mapping::default()).unwrap();
    assert!(back.synthesized.is_empty(), "{:?}", back.synthesized);
    let frames2: Vec<_> = EpisodeReader::open(&back.files[1])
        .unwrap()
        .frames(SyncConfig::default())
        .unwrap()
        .map(Result::unwrap)
        .collect();
    for (a, b) in frames.iter().zip(&frames2) {
        assert_eq!(a.joints, b.joints);
        assert_eq!(a.action, b.action);
        assert_eq!(a.tactile.sensor(Side::Left).force, b.tactile.sensor(Side::Left).force);
        assert_eq!(a.tactile.sensor(Side::Left).wrench, b.tactile.sensor(Side::Left).wrench);
        let (x, y) = (mean_rgb(a.cameras.overhead.data()), mean_rgb(b.cameras.overhead.data()));
        assert!((0..3).all(|c| (x[c] - y[c]).abs() < 4.0 / 255.0), "{x:?} {y:?}");
    }
    // Nothing is overwritten.
    let err = lerobot::import_dataset(&exported, &again, &Mapping::default()).unwrap_err();
    assert!(err.to_string().contains("not empty"), "{err}");
    let err = lerobot::export_dataset(&files, &exported, "x", None).unwrap_err();
    assert!(err.to_string().contains("exists already"), "{err}");
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            copy_dir(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

#[test]
fn streams_that_disagree_are_named() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("ds");
    copy_dir(&fixture().join("dataset"), &root);
    // fps 25 in info.json: frame 1's timestamp 1/30 s is not frame 1 at 25 fps.
    let info = root.join("meta/info.json");
    let text = std::fs::read_to_string(&info).unwrap();
    std::fs::write(&info, text.replace("\"fps\": 30,", "\"fps\": 25,")).unwrap();
    let ds = Dataset::open(&root).unwrap();
    let err = ds.read_episode(0, &mut None).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, LeRobotError::Invalid { .. }), "{msg}");
    assert!(msg.contains("episode 0, frame 1, column timestamp"), "{msg}");

    // A mapping that names a feature the dataset lacks.
    std::fs::write(&info, text).unwrap();
    let m = Mapping { wrist: "observation.images.side".into(), ..Default::default() };
    let err = lerobot::import_dataset(&root, &tmp.path().join("out"), &m).unwrap_err();
    assert!(err.to_string().contains("observation.images.side"), "{err}");
    // Joints in degrees and the gripper in millimetres are converted to rad and m.
    let m = Mapping {
        joint_unit: lerobot::convert::AngleUnit::Deg,
        gripper_unit: lerobot::convert::LengthUnit::Mm,
        ..Default::default()
    };
    if have_ffmpeg() {
        let report = lerobot::import_dataset(&root, &tmp.path().join("deg"), &m).unwrap();
        let q = EpisodeReader::open(&report.files[0])
            .unwrap()
            .frames(SyncConfig::default())
            .unwrap()
            .next()
            .unwrap()
            .unwrap();
        assert!((q.joints.position()[1] - 1f32.sin().to_radians()).abs() < 1e-6, "{:?}", q.joints);
    }
    // A missing mp4 names the video file.
    std::fs::remove_file(root.join("videos/observation.images.wrist/chunk-000/file-000.mp4")).unwrap();
    if have_ffmpeg() {
        let err = lerobot::import_dataset(&root, &tmp.path().join("novideo"), &Mapping::default()).unwrap_err();
        assert!(err.to_string().contains("observation.images.wrist"), "{err}");
        assert!(!tmp.path().join("novideo").exists(), "a failed import leaves no dataset");
    }
}
