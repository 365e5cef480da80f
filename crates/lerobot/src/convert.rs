//! LeRobot datasets to TacWAM episodes and back.
//!
//! A [`Mapping`] (TOML, or the built-in default) names the LeRobot feature behind each TacWAM
//! stream. Cameras, the state, the action and both tactile images are required. A tactile
//! force field, flow field or wrench the dataset lacks is synthesized and reported: a missing
//! field is zeros, a missing wrench is the resultant of the force field about the pad's origin
//! (the Xense pad geometry of `tactile_io::synthetic`). Units are converted to TacWAM's (rad,
//! m, N, mm) and checked for plausibility, so a gripper in millimetres read as metres is an
//! error, not a silently wrong dataset.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_json::json;
use tactile_io::episode::{EpisodeReader, EpisodeWriter, SyncConfig, WriterConfig};
use tactile_io::payload::{
    Action, CameraFrame, EpisodeMeta, EpisodeOutcome, Frame, GRID_COLS, GRID_LEN, GRID_ROWS, JointState, NodeField,
    RgbImage, SensorReading, Side, TactileFrame, Timestamp, WRENCH_LEN, Wrench,
};
use tactile_io::schema::JOINT_NAMES;
use tactile_io::stats::{DatasetStats, StatsAccumulator};
use tactile_io::synthetic::{PadParams, mechanics};

use crate::dataset::Dataset;
use crate::error::LeRobotError;
use crate::meta::Feature;
use crate::video::{Codec, Decoder, Probe};
use crate::writer::{DatasetConfig, DatasetWriter};

/// Joint angle unit of a dataset's state and action.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AngleUnit {
    /// Radians (TacWAM's unit).
    #[default]
    Rad,
    /// Degrees.
    Deg,
}

/// Gripper opening unit of a dataset's state and action.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LengthUnit {
    /// Metres (TacWAM's unit).
    #[default]
    M,
    /// Millimetres.
    Mm,
}

/// The features of one tactile sensor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TactileMapping {
    /// The rectified tactile image (a video feature).
    pub image: String,
    /// The force field, `[35, 20, 3]` N (synthesized as zeros when the dataset lacks it).
    pub force: String,
    /// The mesh flow, `[35, 20, 3]` mm (zeros when absent).
    pub flow: String,
    /// The resultant wrench, `[6]` N and N*m (from the force field when absent).
    pub wrench: String,
}

/// Which LeRobot feature is which TacWAM stream.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mapping {
    /// Overhead camera (video).
    pub overhead: String,
    /// Wrist camera (video).
    pub wrist: String,
    /// Measured joints, 6 arm joints and the gripper opening.
    pub state: String,
    /// Commanded joint targets, same layout.
    pub action: String,
    /// Unit of the 6 arm joints in `state` and `action`.
    #[serde(default)]
    pub joint_unit: AngleUnit,
    /// Unit of the gripper opening.
    #[serde(default)]
    pub gripper_unit: LengthUnit,
    /// The left sensor.
    pub left: TactileMapping,
    /// The right sensor.
    pub right: TactileMapping,
}

impl Default for Mapping {
    /// The names `export-lerobot` writes, which `fixtures/lerobot-v3/` also uses.
    fn default() -> Self {
        let side = |s: &str| TactileMapping {
            image: format!("observation.tactile.{s}"),
            force: format!("observation.tactile.{s}_force"),
            flow: format!("observation.tactile.{s}_flow"),
            wrench: format!("observation.tactile.{s}_wrench"),
        };
        Self {
            overhead: "observation.images.overhead".into(),
            wrist: "observation.images.wrist".into(),
            state: "observation.state".into(),
            action: "action".into(),
            joint_unit: AngleUnit::Rad,
            gripper_unit: LengthUnit::M,
            left: side("left"),
            right: side("right"),
        }
    }
}

impl Mapping {
    /// Reads a mapping file (TOML with the fields of [`Mapping`]).
    pub fn load(path: &Path) -> Result<Self, LeRobotError> {
        let text = std::fs::read_to_string(path).map_err(LeRobotError::io(path, "reading"))?;
        toml::from_str(&text).map_err(|e| LeRobotError::Mapping { path: path.to_path_buf(), detail: e.to_string() })
    }

    fn side(&self, side: Side) -> &TactileMapping {
        match side {
            Side::Left => &self.left,
            Side::Right => &self.right,
        }
    }
}

/// What an import did.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ImportReport {
    /// Episodes written.
    pub episodes: u64,
    /// Frames written.
    pub frames: u64,
    /// The episode files, in order.
    pub files: Vec<PathBuf>,
    /// Streams the dataset lacks, synthesized, with how.
    pub synthesized: Vec<String>,
}

/// What an export did.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ExportReport {
    /// Episodes written.
    pub episodes: u64,
    /// Frames written.
    pub frames: u64,
    /// The video codec used.
    pub codec: String,
}

/// A feature's check against what the mapping needs of it.
fn expect(ds: &Dataset, key: &str, what: &str, video: bool, shape: Option<&[usize]>) -> Result<Feature, LeRobotError> {
    let f = ds.feature(key).map_err(|_| LeRobotError::Mapping {
        path: PathBuf::from("<mapping>"),
        detail: format!("{what} is feature `{key}`, which {} does not have", ds.root().display()),
    })?;
    let bad = |detail: String| {
        LeRobotError::invalid(ds.root().join("meta/info.json"), format!("feature {key} ({what})"), detail)
    };
    if f.is_video() != video {
        return Err(bad(format!("dtype {}: expected {}", f.dtype, if video { "video" } else { "a float feature" })));
    }
    if let Some(s) = shape
        && f.shape != s
    {
        return Err(bad(format!("shape {:?}: expected {s:?}", f.shape)));
    }
    Ok(f.clone())
}

/// `pick up the chip` -> `pick_up_the_chip`.
fn slug(task: &str) -> String {
    let s: String =
        task.chars().map(|c| if c.is_ascii_alphanumeric() { c.to_ascii_lowercase() } else { '_' }).collect();
    let s = s.split('_').filter(|p| !p.is_empty()).collect::<Vec<_>>().join("_");
    if s.is_empty() { "task".into() } else { s }
}

/// Which field stream a tactile mapping entry reads, or how it is synthesized.
#[derive(Clone, Debug)]
enum FieldSource {
    Feature(String),
    Zeros,
    FromForce,
}

/// Per pad and kind (`force`, `flow`, `wrench`), where the values come from.
type FieldSources = BTreeMap<(Side, &'static str), FieldSource>;

/// Where each pad's force field, flow field and wrench come from: the dataset's feature (its
/// shape checked), else the force field's resultant (a wrench), else zeros; and a line for each
/// one synthesized.
fn field_sources(ds: &Dataset, mapping: &Mapping) -> Result<(FieldSources, Vec<String>), LeRobotError> {
    let grid = [GRID_ROWS, GRID_COLS, 3];
    let mut synthesized = Vec::new();
    let mut sources = FieldSources::new();
    for side in Side::BOTH {
        let m = mapping.side(side);
        for (kind, key, shape) in
            [("force", &m.force, &grid[..]), ("flow", &m.flow, &grid[..]), ("wrench", &m.wrench, &[WRENCH_LEN][..])]
        {
            let src = if ds.info().features.get(key).is_some() {
                expect(ds, key, &format!("{} {kind}", side.name()), false, Some(shape))?;
                FieldSource::Feature(key.clone())
            } else if kind == "wrench" && matches!(sources.get(&(side, "force")), Some(FieldSource::Feature(_))) {
                synthesized.push(format!("{} wrench: resultant of {} (no feature `{key}`)", side.name(), m.force));
                FieldSource::FromForce
            } else {
                synthesized.push(format!("{} {kind}: zeros (no feature `{key}`)", side.name()));
                FieldSource::Zeros
            };
            sources.insert((side, kind), src);
        }
    }
    Ok((sources, synthesized))
}

/// `import.json` in `dir`: where the episodes came from, the mapping and the report.
fn write_manifest(
    dir: &Path,
    root: &Path,
    ds: &Dataset,
    mapping: &Mapping,
    report: &ImportReport,
) -> Result<(), LeRobotError> {
    let manifest = json!({
        "source": root.display().to_string(),
        "codebase_version": ds.info().codebase_version,
        "robot_type": ds.info().robot_type,
        "fps": ds.info().fps,
        "mapping": mapping,
        "report": report,
        "outcome": "unknown (LeRobot datasets carry no success flag)",
        "time": "episode-relative (LeRobot timestamps)",
    });
    let text = serde_json::to_string_pretty(&manifest)
        .map_err(|source| LeRobotError::Json { path: dir.join("import.json"), source })?;
    crate::write_file(&dir.join("import.json"), text.as_bytes())
}

/// Imports the LeRobot dataset at `root` into TacWAM episodes plus `stats.json` in `out`, which
/// must be new or empty (the episodes are written under `<out>.partial` and moved into place at
/// the end, so a failed import leaves nothing that looks like a dataset).
pub fn import_dataset(root: &Path, out: &Path, mapping: &Mapping) -> Result<ImportReport, LeRobotError> {
    let ds = Dataset::open(root)?;
    let cam = expect(&ds, &mapping.overhead, "overhead camera", true, None)?;
    expect(&ds, &mapping.wrist, "wrist camera", true, Some(&cam.shape))?;
    expect(&ds, &mapping.state, "state", false, Some(&[7]))?;
    expect(&ds, &mapping.action, "action", false, Some(&[7]))?;
    let tac = expect(&ds, &mapping.left.image, "left tactile image", true, None)?;
    expect(&ds, &mapping.right.image, "right tactile image", true, Some(&tac.shape))?;
    let (sources, synthesized) = field_sources(&ds, mapping)?;
    if out.exists() && std::fs::read_dir(out).map_err(LeRobotError::io(out, "listing"))?.next().is_some() {
        return Err(LeRobotError::invalid(
            out,
            "output folder",
            "is not empty (choose a new folder; nothing is overwritten)",
        ));
    }
    let partial = crate::fresh_partial_dir(out, "removing an earlier unfinished import")?;

    let fps = ds.info().fps;
    let pad = PadParams::default();
    let mut cache = None;
    let mut probes: BTreeMap<PathBuf, Probe> = BTreeMap::new();
    let mut stats = StatsAccumulator::default();
    let mut files = Vec::new();
    let mut frames_total = 0u64;
    for e in 0..ds.episodes().len() {
        let data = ds.read_episode(e, &mut cache)?;
        let mut open = |key: &str| ds.video(key, &data, &mut probes);
        let mut videos: [Decoder; 4] =
            [open(&mapping.overhead)?, open(&mapping.wrist)?, open(&mapping.left.image)?, open(&mapping.right.image)?];
        let meta = EpisodeMeta {
            task: slug(&data.task),
            prompt: data.task.clone(),
            seed: data.info.index,
            robot: ds.info().robot_type.clone().unwrap_or_else(|| "lerobot".into()),
            sensors: [mapping.left.image.clone(), mapping.right.image.clone()],
            fps: f64::from(fps),
        };
        let path = partial.join(format!("{}_{:05}.mcap", meta.task, data.info.index));
        let mut writer = EpisodeWriter::create(&path, meta, &WriterConfig::default())?;
        let where_ = |f: usize, key: &str| format!("episode {}, frame {f}, feature {key}", data.info.index);
        let bad = |f: usize, key: &str, detail: String| LeRobotError::invalid(root, where_(f, key), detail);
        for f in 0..data.len() {
            let image = |v: &mut Decoder, shape: &[usize], key: &str| -> Result<RgbImage, LeRobotError> {
                RgbImage::new(shape[1] as u32, shape[0] as u32, v.next_frame()?).map_err(|e| bad(f, key, e.to_string()))
            };
            let [ov, wr, tl, tr] = &mut videos;
            let cameras = CameraFrame {
                overhead: image(ov, &cam.shape, &mapping.overhead)?,
                wrist: image(wr, &cam.shape, &mapping.wrist)?,
            };
            let tac_images =
                [image(tl, &tac.shape, &mapping.left.image)?, image(tr, &tac.shape, &mapping.right.image)?];
            let mut readings = Vec::with_capacity(2);
            for (side, img) in Side::BOTH.into_iter().zip(tac_images) {
                let field = |kind: &str| -> Result<Vec<f32>, LeRobotError> {
                    match &sources[&(side, kind)] {
                        FieldSource::Feature(key) => data.row(key, f).ok_or_else(|| bad(f, key, "no values".into())),
                        _ => Ok(vec![0.0; if kind == "wrench" { WRENCH_LEN } else { GRID_LEN }]),
                    }
                };
                let force = field("force")?;
                let wrench = match &sources[&(side, "wrench")] {
                    FieldSource::FromForce => mechanics::resultant(&pad, |n| {
                        [f64::from(force[3 * n]), f64::from(force[3 * n + 1]), f64::from(force[3 * n + 2])]
                    })
                    .map(|x| x as f32)
                    .to_vec(),
                    _ => field("wrench")?,
                };
                let m = mapping.side(side);
                readings.push(SensorReading {
                    image: img,
                    force: NodeField::new("force field", force).map_err(|e| bad(f, &m.force, e.to_string()))?,
                    flow: NodeField::new("flow field", field("flow")?).map_err(|e| bad(f, &m.flow, e.to_string()))?,
                    wrench: Wrench::from_slice(&wrench).map_err(|e| bad(f, &m.wrench, e.to_string()))?,
                });
            }
            let right = readings.pop().ok_or_else(|| bad(f, "tactile", "no reading".into()))?;
            let left = readings.pop().ok_or_else(|| bad(f, "tactile", "no reading".into()))?;
            let tactile = TactileFrame::new(left, right).map_err(|e| bad(f, &mapping.right.image, e.to_string()))?;
            let joints = |key: &str| -> Result<Vec<f32>, LeRobotError> {
                let v = data.row(key, f).ok_or_else(|| bad(f, key, "no values".into()))?;
                to_tacwam_units(&v, mapping).map_err(|d| bad(f, key, d))
            };
            let t = Timestamp((f64::from(data.timestamps[f]) * 1e9).round() as u64);
            let frame = Frame {
                index: f as u32,
                time: t,
                cameras,
                tactile,
                joints: JointState::new(&joints(&mapping.state)?).map_err(|e| bad(f, &mapping.state, e.to_string()))?,
                action: Action::new(&joints(&mapping.action)?).map_err(|e| bad(f, &mapping.action, e.to_string()))?,
            };
            writer.write_frame(&frame)?;
            stats.add_frame(&frame);
        }
        writer.finish(&EpisodeOutcome::default())?;
        stats.end_episode();
        frames_total += data.len() as u64;
        files.push(out.join(path.file_name().unwrap_or_default()));
    }
    let st = stats.finish(DatasetStats::DEFAULT_CLIP_SIGMA)?;
    st.save(DatasetStats::path_for(&partial))?;
    let report = ImportReport { episodes: files.len() as u64, frames: frames_total, files, synthesized };
    write_manifest(&partial, root, &ds, mapping, &report)?;
    if out.exists() {
        std::fs::remove_dir(out).map_err(LeRobotError::io(out, "replacing the empty output folder"))?;
    }
    std::fs::rename(&partial, out).map_err(LeRobotError::io(out, "moving the episodes into place"))?;
    Ok(report)
}

/// Converts one 7-value joint vector to rad and m, and checks that it is plausible there: arm
/// joints within 2 pi, the gripper opening within [-5 mm, 200 mm].
fn to_tacwam_units(v: &[f32], m: &Mapping) -> Result<Vec<f32>, String> {
    let mut out = v.to_vec();
    if m.joint_unit == AngleUnit::Deg {
        out[..6].iter_mut().for_each(|x| *x = x.to_radians());
    }
    if m.gripper_unit == LengthUnit::Mm {
        out[6] *= 1e-3;
    }
    if let Some(j) = out[..6].iter().position(|x| x.abs() > std::f32::consts::TAU) {
        return Err(format!(
            "joint {} is {} rad: beyond 2 pi (are the joints in degrees? set joint_unit = \"deg\" in the mapping)",
            j + 1,
            out[j]
        ));
    }
    if !(-0.005..=0.2).contains(&out[6]) {
        return Err(format!(
            "gripper opening {} m: outside [-0.005, 0.2] m (is it in millimetres? set gripper_unit = \"mm\")",
            out[6]
        ));
    }
    Ok(out)
}

/// The features `export-lerobot` writes for camera images of `cam_hw` and tactile images of
/// `tac_hw` (height, width).
fn export_features(cam_hw: [usize; 2], tac_hw: [usize; 2]) -> Vec<(String, Feature)> {
    let m = Mapping::default();
    let video = |hw: [usize; 2]| Feature {
        dtype: "video".into(),
        shape: vec![hw[0], hw[1], 3],
        names: json!(null),
        info: None,
    };
    let float =
        |shape: Vec<usize>, names: serde_json::Value| Feature { dtype: "float32".into(), shape, names, info: None };
    let joints = json!(JOINT_NAMES);
    let grid = json!(["rows", "cols", "xyz"]);
    let wrench = json!(["fx", "fy", "fz", "tx", "ty", "tz"]);
    let mut f = vec![
        (m.overhead.clone(), video(cam_hw)),
        (m.wrist.clone(), video(cam_hw)),
        (m.left.image.clone(), video(tac_hw)),
        (m.right.image.clone(), video(tac_hw)),
        (m.state.clone(), float(vec![7], joints.clone())),
        (m.action.clone(), float(vec![7], joints)),
    ];
    for s in [&m.left, &m.right] {
        f.push((s.force.clone(), float(vec![GRID_ROWS, GRID_COLS, 3], grid.clone())));
        f.push((s.flow.clone(), float(vec![GRID_ROWS, GRID_COLS, 3], grid.clone())));
        f.push((s.wrench.clone(), float(vec![WRENCH_LEN], wrench.clone())));
    }
    f
}

/// Exports the TacWAM episodes `episodes` (in order) as a LeRobot v3.0 dataset at `out` (a new
/// folder). `expected`, when given, receives what LeRobot must return for every frame, in the
/// format `fixtures/lerobot-v3/check_export.py` reads.
pub fn export_dataset(
    episodes: &[PathBuf],
    out: &Path,
    robot_type: &str,
    expected: Option<&Path>,
) -> Result<ExportReport, LeRobotError> {
    let first = episodes.first().ok_or_else(|| LeRobotError::invalid(out, "episodes", "none given"))?;
    let probe_reader = EpisodeReader::open(first)?;
    let Some(frame0) = probe_reader.frames(SyncConfig::default())?.next().transpose()? else {
        return Err(LeRobotError::invalid(first, "episode", "has no frame"));
    };
    let hw = |i: &RgbImage| [i.height() as usize, i.width() as usize];
    let (cam_hw, tac_hw) = (hw(&frame0.cameras.overhead), hw(&frame0.tactile.sensor(Side::Left).image));
    let fps = probe_reader.index().meta.fps.round() as u32;
    let codec = Codec::available()?;
    let mut w = DatasetWriter::create(
        out,
        DatasetConfig {
            fps,
            robot_type: robot_type.into(),
            features: export_features(cam_hw, tac_hw),
            chunks_size: 1000,
            data_files_size_in_mb: 100,
            video_files_size_in_mb: 200,
            codec,
        },
    )?;
    let m = Mapping::default();
    let mut rows = Vec::new();
    let (mut n_eps, mut index) = (0u64, 0u64);
    let mut tasks: Vec<String> = Vec::new();
    for path in episodes {
        let reader = EpisodeReader::open(path)?;
        let meta = reader.index().meta.clone();
        if (meta.fps - f64::from(fps)).abs() > 1e-9 {
            return Err(LeRobotError::invalid(path, "fps", format!("{} but the first episode's is {fps}", meta.fps)));
        }
        let task = if meta.prompt.trim().is_empty() { meta.task.clone() } else { meta.prompt.clone() };
        if !tasks.contains(&task) {
            tasks.push(task.clone());
        }
        let task_index = tasks.iter().position(|t| *t == task).unwrap_or(0);
        for (f, frame) in reader.frames(SyncConfig::default())?.enumerate() {
            let frame = frame?;
            let l = frame.tactile.sensor(Side::Left);
            let r = frame.tactile.sensor(Side::Right);
            for (img, want, key) in [
                (&frame.cameras.overhead, cam_hw, &m.overhead),
                (&frame.cameras.wrist, cam_hw, &m.wrist),
                (&l.image, tac_hw, &m.left.image),
                (&r.image, tac_hw, &m.right.image),
            ] {
                if hw(img) != want {
                    return Err(LeRobotError::invalid(
                        path,
                        format!("frame {f}, {key}"),
                        format!("{:?} (height, width), but the first episode's is {want:?}", hw(img)),
                    ));
                }
            }
            let (q, a) = (frame.joints.position(), frame.action.target());
            let (lw, rw) = (l.wrench.values(), r.wrench.values());
            let floats: [(&str, &[f32]); 8] = [
                (&m.state, &q),
                (&m.action, &a),
                (&m.left.force, l.force.as_slice()),
                (&m.left.flow, l.flow.as_slice()),
                (&m.left.wrench, &lw),
                (&m.right.force, r.force.as_slice()),
                (&m.right.flow, r.flow.as_slice()),
                (&m.right.wrench, &rw),
            ];
            let images: [(&str, &[u8]); 4] = [
                (&m.overhead, frame.cameras.overhead.data()),
                (&m.wrist, frame.cameras.wrist.data()),
                (&m.left.image, l.image.data()),
                (&m.right.image, r.image.data()),
            ];
            w.push_frame(&task, &floats, &images)?;
            if expected.is_some() {
                rows.push(expected_frame(index, n_eps, f, fps, task_index, &task, &floats, &images));
            }
            index += 1;
        }
        w.end_episode().map_err(|e| match e {
            LeRobotError::Invalid { detail, .. } => LeRobotError::invalid(path, "episode", detail),
            other => other,
        })?;
        n_eps += 1;
    }
    let (episodes_written, frames) = w.finish()?;
    if let Some(p) = expected {
        let doc = json!({
            "format": "tacwam export expectations (check_export.py)",
            "fps": fps,
            "total_episodes": episodes_written,
            "total_frames": frames,
            "episodes": [],
            "frames": rows,
        });
        let text =
            serde_json::to_string(&doc).map_err(|source| LeRobotError::Json { path: p.to_path_buf(), source })?;
        crate::write_file(p, text.as_bytes())?;
    }
    Ok(ExportReport { episodes: episodes_written, frames, codec: codec.name().into() })
}

/// One frame's entry of `expected.json`: indices, state, action, each grid's sum and a few
/// probes, and each video's source mean RGB in [0, 1].
#[allow(clippy::too_many_arguments)]
fn expected_frame(
    index: u64,
    episode: u64,
    f: usize,
    fps: u32,
    task_index: usize,
    task: &str,
    floats: &[(&str, &[f32])],
    images: &[(&str, &[u8])],
) -> serde_json::Value {
    let mut rec = serde_json::Map::new();
    rec.insert("index".into(), json!(index));
    rec.insert("episode_index".into(), json!(episode));
    rec.insert("frame_index".into(), json!(f));
    rec.insert("timestamp".into(), json!(f64::from((f as f64 / f64::from(fps)) as f32)));
    rec.insert("task_index".into(), json!(task_index));
    rec.insert("task".into(), json!(task));
    for (key, v) in floats {
        if v.len() == 7 {
            rec.insert((*key).into(), json!(v.iter().map(|&x| f64::from(x)).collect::<Vec<_>>()));
        } else if v.len() == GRID_LEN {
            let mut probes = serde_json::Map::new();
            for (r, c, k) in [(0, 0, 0), (17, 10, 2), (34, 19, 1), (5, 3, 2), (20, 15, 0)] {
                probes.insert(format!("{r},{c},{k}"), json!(f64::from(v[(r * GRID_COLS + c) * 3 + k])));
            }
            let sum: f64 = v.iter().map(|&x| f64::from(x)).sum();
            rec.insert((*key).into(), json!({"sum": sum, "probes": probes}));
        }
    }
    let mut video = serde_json::Map::new();
    for (key, rgb) in images {
        let n = (rgb.len() / 3).max(1) as f64;
        let mean: Vec<f64> =
            (0..3).map(|c| rgb.iter().skip(c).step_by(3).map(|&b| f64::from(b)).sum::<f64>() / n / 255.0).collect();
        video.insert((*key).into(), json!({"source_mean_rgb": mean}));
    }
    rec.insert("video".into(), serde_json::Value::Object(video));
    serde_json::Value::Object(rec)
}
