//! `meta/info.json` (format, frame rate, path templates, features in their order) and the
//! layout rules of LeRobot v3.0 (chunk and file indices, the paths they give).

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::de::{MapAccess, Visitor};
use serde::ser::SerializeMap;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::error::LeRobotError;

/// The format version this crate reads and writes (`CODEBASE_VERSION` of LeRobot 0.4).
pub const CODEBASE_VERSION: &str = "v3.0";
/// The columns LeRobot adds to every dataset, in its order.
pub const DEFAULT_COLUMNS: [&str; 5] = ["timestamp", "frame_index", "episode_index", "index", "task_index"];
/// LeRobot's default `data_path` template.
pub const DATA_PATH: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
/// LeRobot's default `video_path` template.
pub const VIDEO_PATH: &str = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";
/// LeRobot's tolerance on timestamps (`tolerance_s`, 1e-4 s): frame times against `fps`, and a
/// video frame's presentation time against the time it is looked up at.
pub const TOLERANCE_S: f64 = 1e-4;

/// One feature of `info.json`: `dtype` (`video`, `image`, `float32`, `int64`, `string`, ...),
/// its shape, and the optional `names` and video `info` blocks, kept as written.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Feature {
    /// Element type, or `video` / `image`.
    pub dtype: String,
    /// Shape of one frame's value (`[H, W, 3]` for images and videos).
    pub shape: Vec<usize>,
    /// Axis or element names (a list, a map of lists, or null).
    #[serde(default)]
    pub names: serde_json::Value,
    /// The video stream's description (codec, pixel format, fps), for video features.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub info: Option<serde_json::Value>,
}

impl Feature {
    /// Whether frames of this feature live in mp4 files.
    pub fn is_video(&self) -> bool {
        self.dtype == "video"
    }

    /// Values per frame (the product of the shape).
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// Whether the shape holds no value.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The features of a dataset in `info.json`'s order (the order matters to readers that build
/// tables from it, so it is kept).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Features(pub Vec<(String, Feature)>);

impl Features {
    /// The feature named `key`.
    pub fn get(&self, key: &str) -> Option<&Feature> {
        self.0.iter().find(|(k, _)| k == key).map(|(_, f)| f)
    }

    /// Every `(name, feature)` in order.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &Feature)> {
        self.0.iter().map(|(k, f)| (k.as_str(), f))
    }

    /// The video features' names, in order.
    pub fn video_keys(&self) -> Vec<String> {
        self.iter().filter(|(_, f)| f.is_video()).map(|(k, _)| k.to_string()).collect()
    }
}

impl Serialize for Features {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut map = s.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            map.serialize_entry(k, v)?;
        }
        map.end()
    }
}

impl<'de> Deserialize<'de> for Features {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Ordered;
        impl<'de> Visitor<'de> for Ordered {
            type Value = Features;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a map of feature names to features")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut m: A) -> Result<Features, A::Error> {
                let mut out = Vec::new();
                while let Some((k, v)) = m.next_entry::<String, Feature>()? {
                    out.push((k, v));
                }
                Ok(Features(out))
            }
        }
        d.deserialize_map(Ordered)
    }
}

/// `meta/info.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Info {
    /// Format version; this crate reads `v3.0`.
    pub codebase_version: String,
    /// Robot description.
    #[serde(default)]
    pub robot_type: Option<String>,
    /// Episodes in the dataset.
    pub total_episodes: u64,
    /// Frames in the dataset.
    pub total_frames: u64,
    /// Distinct tasks.
    pub total_tasks: u64,
    /// Files per chunk folder.
    pub chunks_size: u64,
    /// Size at which a data file is closed and the next one begun.
    pub data_files_size_in_mb: u64,
    /// Size at which a video file is closed and the next one begun.
    pub video_files_size_in_mb: u64,
    /// Frame rate of every stream (an integer in LeRobot).
    pub fps: u32,
    /// Named episode ranges, e.g. `train: "0:50"`.
    #[serde(default)]
    pub splits: BTreeMap<String, String>,
    /// Template of the data file paths.
    pub data_path: String,
    /// Template of the video file paths (absent without video features).
    #[serde(default)]
    pub video_path: Option<String>,
    /// The features, in order.
    pub features: Features,
}

impl Info {
    /// Reads and checks `root/meta/info.json`: version `v3.0`, a positive frame rate, every
    /// video feature `[H, W, 3]`.
    pub fn load(root: &Path) -> Result<Self, LeRobotError> {
        let path = root.join("meta/info.json");
        let text = std::fs::read_to_string(&path).map_err(LeRobotError::io(&path, "reading"))?;
        let info: Info =
            serde_json::from_str(&text).map_err(|source| LeRobotError::Json { path: path.clone(), source })?;
        if info.codebase_version != CODEBASE_VERSION {
            return Err(LeRobotError::invalid(
                &path,
                "codebase_version",
                format!(
                    "{} (this reader reads {CODEBASE_VERSION}; convert older datasets with LeRobot's own converter first)",
                    info.codebase_version
                ),
            ));
        }
        if info.fps == 0 {
            return Err(LeRobotError::invalid(&path, "fps", "0"));
        }
        if info.chunks_size == 0 {
            return Err(LeRobotError::invalid(&path, "chunks_size", "0"));
        }
        for (key, f) in info.features.iter() {
            if matches!(f.dtype.as_str(), "video" | "image") && (f.shape.len() != 3 || f.shape[2] != 3) {
                return Err(LeRobotError::invalid(
                    &path,
                    format!("feature {key}"),
                    format!("{} of shape {:?}: expected [height, width, 3]", f.dtype, f.shape),
                ));
            }
            if f.shape.is_empty() || f.shape.contains(&0) {
                return Err(LeRobotError::invalid(&path, format!("feature {key}"), format!("shape {:?}", f.shape)));
            }
        }
        if !info.features.video_keys().is_empty() && info.video_path.is_none() {
            return Err(LeRobotError::invalid(&path, "video_path", "missing, but the dataset has video features"));
        }
        Ok(info)
    }

    /// Writes `root/meta/info.json` (LeRobot's indentation of 4).
    pub fn save(&self, root: &Path) -> Result<(), LeRobotError> {
        let path = root.join("meta/info.json");
        let mut buf = Vec::new();
        let fmt = serde_json::ser::PrettyFormatter::with_indent(b"    ");
        let mut ser = serde_json::Serializer::with_formatter(&mut buf, fmt);
        self.serialize(&mut ser).map_err(|source| LeRobotError::Json { path: path.clone(), source })?;
        crate::write_file(&path, &buf)
    }

    /// The data file of `(chunk, file)`.
    pub fn data_file(&self, root: &Path, chunk: u64, file: u64) -> PathBuf {
        root.join(fill(&self.data_path, None, chunk, file))
    }

    /// The video file of `key` at `(chunk, file)`.
    pub fn video_file(&self, root: &Path, key: &str, chunk: u64, file: u64) -> PathBuf {
        root.join(fill(self.video_path.as_deref().unwrap_or(VIDEO_PATH), Some(key), chunk, file))
    }
}

/// Fills a LeRobot path template (`{video_key}`, `{chunk_index:03d}`, `{file_index:03d}`).
fn fill(template: &str, key: Option<&str>, chunk: u64, file: u64) -> String {
    let mut s = template.to_string();
    if let Some(k) = key {
        s = s.replace("{video_key}", k);
    }
    s.replace("{chunk_index:03d}", &format!("{chunk:03}"))
        .replace("{file_index:03d}", &format!("{file:03}"))
        .replace("{chunk_index}", &chunk.to_string())
        .replace("{file_index}", &file.to_string())
}

/// The `(chunk, file)` after `(chunk, file)`: `chunks_size` files per chunk folder.
pub fn next_file(chunk: u64, file: u64, chunks_size: u64) -> (u64, u64) {
    if file + 1 >= chunks_size { (chunk + 1, 0) } else { (chunk, file + 1) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn templates_and_rollover_follow_lerobot() {
        assert_eq!(fill(DATA_PATH, None, 0, 12), "data/chunk-000/file-012.parquet");
        assert_eq!(fill(VIDEO_PATH, Some("a.b"), 3, 0), "videos/a.b/chunk-003/file-000.mp4");
        assert_eq!(next_file(0, 998, 1000), (0, 999));
        assert_eq!(next_file(0, 999, 1000), (1, 0));
    }

    #[test]
    fn features_keep_their_order() {
        let json = r#"{"b": {"dtype": "int64", "shape": [1], "names": null}, "a": {"dtype": "float32", "shape": [2]}}"#;
        let f: Features = serde_json::from_str(json).unwrap();
        assert_eq!(f.0.iter().map(|(k, _)| k.as_str()).collect::<Vec<_>>(), ["b", "a"]);
        let back = serde_json::to_string(&f).unwrap();
        assert!(back.find("\"b\"").unwrap() < back.find("\"a\"").unwrap(), "{back}");
    }
}
