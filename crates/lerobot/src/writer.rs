//! Writing a LeRobot v3.0 dataset: rows into `data/chunk-*/file-*.parquet`, each video feature
//! into one growing mp4 per file (episodes back to back, as LeRobot concatenates them), and at
//! the end `meta/episodes`, `meta/tasks.parquet`, `meta/stats.json` and `meta/info.json`.
//! The whole dataset is written under `<root>.partial` and moved into place by
//! [`DatasetWriter::finish`], so a failed export never leaves a dataset that looks complete.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::{ArrayRef, LargeStringArray, ListArray, StringArray};
use arrow_buffer::OffsetBuffer;
use arrow_schema::{DataType, Field};
use serde_json::{Value, json};

use crate::error::LeRobotError;
use crate::meta::{self, CODEBASE_VERSION, Feature, Features, Info};
use crate::stats::{self, FeatureStats};
use crate::table;
use crate::video::{Codec, Encoder};

/// Settings of a new dataset.
#[derive(Clone, Debug)]
pub struct DatasetConfig {
    /// Frame rate of every stream.
    pub fps: u32,
    /// Robot description (`robot_type`).
    pub robot_type: String,
    /// The dataset's own features, in order (LeRobot's five index columns are added).
    pub features: Vec<(String, Feature)>,
    /// Files per chunk folder (LeRobot: 1000).
    pub chunks_size: u64,
    /// Data file size in MB at which the next file is begun, between episodes (LeRobot: 100).
    pub data_files_size_in_mb: u64,
    /// Video file size at which the next file is begun (LeRobot: 200).
    pub video_files_size_in_mb: u64,
    /// The video encoder.
    pub codec: Codec,
}

struct VideoState {
    pos: (u64, u64),
    encoder: Option<Encoder>,
    frames_in_file: u64,
    width: u32,
    height: u32,
}

struct EpisodeRow {
    info: crate::dataset::EpisodeInfo,
    stats: Vec<(String, FeatureStats)>,
}

/// Writes a dataset episode by episode: [`DatasetWriter::push_frame`] for each frame,
/// [`DatasetWriter::end_episode`] after each episode, [`DatasetWriter::finish`] once.
pub struct DatasetWriter {
    root: PathBuf,
    partial: PathBuf,
    info: Info,
    codec: Codec,
    tasks: Vec<String>,
    episodes: Vec<EpisodeRow>,
    data_pos: (u64, u64),
    data: Option<table::ParquetStream>,
    videos: BTreeMap<String, VideoState>,
    // The episode being written.
    ep_task: Option<usize>,
    ep_floats: BTreeMap<String, Vec<f32>>,
    ep_images: BTreeMap<String, Vec<Vec<u8>>>,
    ep_frames: u64,
    total_frames: u64,
}

const INDEX_FEATURES: [(&str, &str); 5] = [
    ("timestamp", "float32"),
    ("frame_index", "int64"),
    ("episode_index", "int64"),
    ("index", "int64"),
    ("task_index", "int64"),
];

impl DatasetWriter {
    /// Starts a dataset at `root`, which must not exist yet (nothing is ever overwritten).
    pub fn create(root: impl AsRef<Path>, config: DatasetConfig) -> Result<Self, LeRobotError> {
        let root = root.as_ref().to_path_buf();
        if root.exists() {
            return Err(LeRobotError::invalid(
                &root,
                "output folder",
                "exists already (choose a new folder; nothing is overwritten)",
            ));
        }
        let partial = crate::fresh_partial_dir(&root, "removing an earlier unfinished export")?;
        let mut features = config.features.clone();
        for (name, dtype) in INDEX_FEATURES {
            if features.iter().any(|(k, _)| k == name) {
                return Err(LeRobotError::invalid(&root, format!("feature {name}"), "is one LeRobot adds itself"));
            }
            features
                .push((name.into(), Feature { dtype: dtype.into(), shape: vec![1], names: Value::Null, info: None }));
        }
        let mut videos = BTreeMap::new();
        for (key, f) in &mut features {
            if f.is_video() {
                let [h, w, 3] = f.shape[..] else {
                    return Err(LeRobotError::invalid(
                        &root,
                        format!("feature {key}"),
                        format!("shape {:?}: expected [H, W, 3]", f.shape),
                    ));
                };
                f.names = json!(["height", "width", "channels"]);
                f.info = Some(json!({
                    "video.height": h, "video.width": w, "video.codec": config.codec.name(),
                    "video.pix_fmt": "yuv420p", "video.is_depth_map": false, "video.fps": config.fps,
                    "video.channels": 3, "has_audio": false
                }));
                videos.insert(
                    key.clone(),
                    VideoState { pos: (0, 0), encoder: None, frames_in_file: 0, width: w as u32, height: h as u32 },
                );
            }
        }
        let has_video = !videos.is_empty();
        let info = Info {
            codebase_version: CODEBASE_VERSION.into(),
            robot_type: Some(config.robot_type),
            total_episodes: 0,
            total_frames: 0,
            total_tasks: 0,
            chunks_size: config.chunks_size.max(1),
            data_files_size_in_mb: config.data_files_size_in_mb,
            video_files_size_in_mb: config.video_files_size_in_mb,
            fps: config.fps,
            splits: BTreeMap::new(),
            data_path: meta::DATA_PATH.into(),
            video_path: has_video.then(|| meta::VIDEO_PATH.into()),
            features: Features(features),
        };
        Ok(Self {
            root,
            partial,
            info,
            codec: config.codec,
            tasks: Vec::new(),
            episodes: Vec::new(),
            data_pos: (0, 0),
            data: None,
            videos,
            ep_task: None,
            ep_floats: BTreeMap::new(),
            ep_images: BTreeMap::new(),
            ep_frames: 0,
            total_frames: 0,
        })
    }

    /// Appends a frame of the current episode (begun by the first frame after
    /// [`DatasetWriter::end_episode`]) with `task`: every float feature's values and every
    /// video feature's `H x W x 3` RGB bytes, by feature name.
    pub fn push_frame(
        &mut self,
        task: &str,
        floats: &[(&str, &[f32])],
        images: &[(&str, &[u8])],
    ) -> Result<(), LeRobotError> {
        let task_index = match self.tasks.iter().position(|t| t == task) {
            Some(i) => i,
            None => {
                self.tasks.push(task.to_string());
                self.tasks.len() - 1
            }
        };
        if *self.ep_task.get_or_insert(task_index) != task_index {
            return Err(LeRobotError::invalid(
                &self.root,
                format!("episode {}", self.episodes.len()),
                "changes task mid-episode",
            ));
        }
        let what = |k: &str| format!("episode {}, frame {}, feature {k}", self.episodes.len(), self.ep_frames);
        for (key, f) in self.info.features.iter() {
            if INDEX_FEATURES.iter().any(|(n, _)| *n == key) {
                continue;
            }
            if f.is_video() {
                let Some((_, rgb)) = images.iter().find(|(k, _)| *k == key) else {
                    return Err(LeRobotError::invalid(&self.root, what(key), "no image given"));
                };
                let v = self
                    .videos
                    .get_mut(key)
                    .ok_or_else(|| LeRobotError::invalid(&self.root, what(key), "not a video"))?;
                if v.encoder.is_none() {
                    let path = self.info.video_file(&self.partial, key, v.pos.0, v.pos.1);
                    v.encoder = Some(Encoder::create(&path, v.width, v.height, self.info.fps, self.codec)?);
                    v.frames_in_file = 0;
                }
                if let Some(enc) = v.encoder.as_mut() {
                    enc.push(rgb)?;
                }
                let small = stats::downsample(rgb, v.height as usize, v.width as usize);
                self.ep_images.entry(key.to_string()).or_default().push(small);
            } else {
                let Some((_, vals)) = floats.iter().find(|(k, _)| *k == key) else {
                    return Err(LeRobotError::invalid(&self.root, what(key), "no values given"));
                };
                if vals.len() != f.len() {
                    return Err(LeRobotError::invalid(
                        &self.root,
                        what(key),
                        format!("{} values for shape {:?}", vals.len(), f.shape),
                    ));
                }
                if let Some(i) = vals.iter().position(|x| !x.is_finite()) {
                    return Err(LeRobotError::invalid(&self.root, what(key), format!("value {i} is {}", vals[i])));
                }
                self.ep_floats.entry(key.to_string()).or_default().extend_from_slice(vals);
            }
        }
        self.ep_frames += 1;
        Ok(())
    }

    /// Ends the current episode: its rows join the data file, its statistics are computed,
    /// and data and video files roll over at their size limits.
    pub fn end_episode(&mut self) -> Result<(), LeRobotError> {
        let n = self.ep_frames;
        let Some(task_index) = self.ep_task.take() else {
            return Err(LeRobotError::invalid(&self.root, format!("episode {}", self.episodes.len()), "has no frame"));
        };
        let e = self.episodes.len() as u64;
        let fps = f64::from(self.info.fps);
        let timestamps: Vec<f32> = (0..n).map(|f| (f as f64 / fps) as f32).collect();
        let ints: [(&'static str, Vec<i64>); 4] = [
            ("frame_index", (0..n as i64).collect()),
            ("episode_index", vec![e as i64; n as usize]),
            ("index", (self.total_frames as i64..(self.total_frames + n) as i64).collect()),
            ("task_index", vec![task_index as i64; n as usize]),
        ];
        // Statistics, in the features' order.
        let mut ep_stats = Vec::new();
        for (key, f) in self.info.features.iter() {
            let s = if f.is_video() {
                let frames = self.ep_images.remove(key).unwrap_or_default();
                let picked: Vec<Vec<u8>> =
                    stats::sample_indices(frames.len()).into_iter().filter_map(|i| frames.get(i).cloned()).collect();
                stats::of_images(&picked)
            } else if key == "timestamp" {
                let v: Vec<f64> = timestamps.iter().map(|&t| f64::from(t)).collect();
                stats::of_values(&v, 1, n, vec![1], false)
            } else if let Some((_, v)) = ints.iter().find(|(k, _)| *k == key) {
                let v: Vec<f64> = v.iter().map(|&x| x as f64).collect();
                stats::of_values(&v, 1, n, vec![1], true)
            } else {
                let v: Vec<f64> =
                    self.ep_floats.get(key).map(|v| v.iter().map(|&x| f64::from(x)).collect()).unwrap_or_default();
                let dim = *f.shape.last().unwrap_or(&1);
                stats::of_values(&v, dim, n, vec![dim], false)
            };
            ep_stats.push((key.to_string(), s));
        }
        // The episode's rows: one row group of the current data file.
        let mut floats = std::mem::take(&mut self.ep_floats);
        floats.insert("timestamp".into(), timestamps);
        let mut ints: BTreeMap<&str, Vec<i64>> = ints.into_iter().collect();
        let data_file = self.data_pos;
        self.write_rows(&mut floats, &mut ints)?;
        let mut spans = BTreeMap::new();
        for (key, v) in &mut self.videos {
            let from = v.frames_in_file as f64 / fps;
            v.frames_in_file += n;
            spans.insert(
                key.clone(),
                crate::dataset::VideoSpan {
                    chunk: v.pos.0,
                    file: v.pos.1,
                    from_timestamp: from,
                    to_timestamp: v.frames_in_file as f64 / fps,
                },
            );
        }
        self.episodes.push(EpisodeRow {
            info: crate::dataset::EpisodeInfo {
                index: e,
                tasks: vec![self.tasks[task_index].clone()],
                length: n,
                data_file,
                from_index: self.total_frames,
                to_index: self.total_frames + n,
                videos: spans,
            },
            stats: ep_stats,
        });
        self.total_frames += n;
        self.ep_frames = 0;
        if self.data.as_ref().is_some_and(|d| d.bytes() >= self.info.data_files_size_in_mb << 20)
            && let Some(d) = self.data.take()
        {
            d.finish()?;
            self.data_pos = meta::next_file(self.data_pos.0, self.data_pos.1, self.info.chunks_size);
        }
        let limit = self.info.video_files_size_in_mb << 20;
        for v in self.videos.values_mut() {
            if v.encoder.as_ref().is_some_and(|enc| enc.bytes() >= limit)
                && let Some(enc) = v.encoder.take()
            {
                enc.finish()?;
                v.pos = meta::next_file(v.pos.0, v.pos.1, self.info.chunks_size);
            }
        }
        Ok(())
    }

    fn hf_feature(f: &Feature) -> Value {
        match f.shape.len() {
            1 if f.shape[0] == 1 => json!({"dtype": f.dtype, "_type": "Value"}),
            1 => json!({"feature": {"dtype": f.dtype, "_type": "Value"}, "length": f.shape[0], "_type": "List"}),
            n => json!({"shape": f.shape, "dtype": f.dtype, "_type": format!("Array{n}D")}),
        }
    }

    fn write_rows(
        &mut self,
        floats: &mut BTreeMap<String, Vec<f32>>,
        ints: &mut BTreeMap<&str, Vec<i64>>,
    ) -> Result<(), LeRobotError> {
        let mut cols = Vec::new();
        let mut hf = serde_json::Map::new();
        for (key, f) in self.info.features.iter() {
            if f.is_video() {
                continue;
            }
            hf.insert(key.into(), Self::hf_feature(f));
            if let Some(v) = ints.remove(key) {
                cols.push(table::i64_column(key, v, &[1]));
            } else {
                cols.push(table::f32_column(key, floats.remove(key).unwrap_or_default(), &f.shape));
            }
        }
        match self.data.as_mut() {
            Some(d) => d.write(cols),
            None => {
                let meta: HashMap<String, String> =
                    [("huggingface".to_string(), json!({"info": {"features": hf}}).to_string())].into();
                let path = self.info.data_file(&self.partial, self.data_pos.0, self.data_pos.1);
                self.data = Some(table::ParquetStream::create(&path, cols, meta)?);
                Ok(())
            }
        }
    }

    /// Closes the last files, writes the meta files and moves the dataset into place.
    /// Returns `(episodes, frames)`.
    pub fn finish(mut self) -> Result<(u64, u64), LeRobotError> {
        if self.ep_task.is_some() {
            self.end_episode()?;
        }
        if self.episodes.is_empty() {
            return Err(LeRobotError::invalid(&self.root, "dataset", "no episode was written"));
        }
        if let Some(d) = self.data.take() {
            d.finish()?;
        }
        for v in self.videos.values_mut() {
            if let Some(enc) = v.encoder.take() {
                enc.finish()?;
            }
        }
        self.write_episodes()?;
        self.write_tasks()?;
        let mut stats = serde_json::Map::new();
        for (i, (key, _)) in self.info.features.iter().enumerate() {
            let list: Vec<FeatureStats> = self.episodes.iter().map(|e| e.stats[i].1.clone()).collect();
            if let Some(s) = stats::aggregate(&list) {
                stats.insert(key.into(), s.to_json());
            }
        }
        let mut buf = Vec::new();
        let fmt = serde_json::ser::PrettyFormatter::with_indent(b"    ");
        let mut ser = serde_json::Serializer::with_formatter(&mut buf, fmt);
        serde::Serialize::serialize(&Value::Object(stats), &mut ser)
            .map_err(|source| LeRobotError::Json { path: self.partial.join("meta/stats.json"), source })?;
        crate::write_file(&self.partial.join("meta/stats.json"), &buf)?;
        let n_eps = self.episodes.len() as u64;
        self.info.total_episodes = n_eps;
        self.info.total_frames = self.total_frames;
        self.info.total_tasks = self.tasks.len() as u64;
        self.info.splits = [("train".to_string(), format!("0:{n_eps}"))].into();
        self.info.save(&self.partial)?;
        std::fs::rename(&self.partial, &self.root)
            .map_err(LeRobotError::io(&self.root, "moving the dataset into place"))?;
        Ok((n_eps, self.total_frames))
    }

    fn write_episodes(&self) -> Result<(), LeRobotError> {
        let eps = &self.episodes;
        let ints = |name: &str, f: &dyn Fn(&EpisodeRow) -> u64| {
            table::i64_column(name, eps.iter().map(|e| f(e) as i64).collect(), &[1])
        };
        let mut cols = vec![ints("episode_index", &|e| e.info.index)];
        let names: Vec<&str> = eps.iter().flat_map(|e| e.info.tasks.iter().map(String::as_str)).collect();
        let tasks: ArrayRef = Arc::new(ListArray::new(
            Arc::new(Field::new("element", DataType::Utf8, true)),
            OffsetBuffer::from_lengths(eps.iter().map(|e| e.info.tasks.len())),
            Arc::new(StringArray::from(names)),
            None,
        ));
        cols.push((Field::new("tasks", tasks.data_type().clone(), true), tasks));
        cols.push(ints("length", &|e| e.info.length));
        cols.push(ints("data/chunk_index", &|e| e.info.data_file.0));
        cols.push(ints("data/file_index", &|e| e.info.data_file.1));
        cols.push(ints("dataset_from_index", &|e| e.info.from_index));
        cols.push(ints("dataset_to_index", &|e| e.info.to_index));
        for key in self.videos.keys() {
            let span = |e: &EpisodeRow| e.info.videos[key].clone();
            cols.push(ints(&format!("videos/{key}/chunk_index"), &|e| span(e).chunk));
            cols.push(ints(&format!("videos/{key}/file_index"), &|e| span(e).file));
            for (what, get) in [("from_timestamp", true), ("to_timestamp", false)] {
                let v = eps.iter().map(|e| if get { span(e).from_timestamp } else { span(e).to_timestamp }).collect();
                cols.push(table::f64_column(&format!("videos/{key}/{what}"), v, &[]));
            }
        }
        for (i, (key, _)) in self.info.features.iter().enumerate() {
            let first = &eps[0].stats[i].1;
            for stat in ["min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"] {
                let name = format!("stats/{key}/{stat}");
                if stat == "count" {
                    cols.push(table::i64_list_column(
                        &name,
                        eps.iter().map(|e| e.stats[i].1.count as i64).collect(),
                        &[1],
                    ));
                } else if first.integer && matches!(stat, "min" | "max") {
                    let v = eps
                        .iter()
                        .flat_map(|e| e.stats[i].1.get(stat).unwrap_or(&[]).iter().map(|&x| x as i64))
                        .collect();
                    cols.push(table::i64_list_column(&name, v, &first.shape));
                } else {
                    let v = eps.iter().flat_map(|e| e.stats[i].1.get(stat).unwrap_or(&[]).to_vec()).collect();
                    cols.push(table::f64_column(&name, v, &first.shape));
                }
            }
        }
        cols.push(table::i64_column("meta/episodes/chunk_index", vec![0; eps.len()], &[1]));
        cols.push(table::i64_column("meta/episodes/file_index", vec![0; eps.len()], &[1]));
        table::write_parquet(&self.partial.join("meta/episodes/chunk-000/file-000.parquet"), cols, HashMap::new())?;
        Ok(())
    }

    fn write_tasks(&self) -> Result<(), LeRobotError> {
        let idx = table::i64_column("task_index", (0..self.tasks.len() as i64).collect(), &[1]);
        let names: ArrayRef =
            Arc::new(LargeStringArray::from(self.tasks.iter().map(String::as_str).collect::<Vec<_>>()));
        let pandas = json!({
            "index_columns": ["__index_level_0__"],
            "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
            "columns": [
                {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
                {"name": null, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object", "metadata": null}
            ],
            "attributes": {},
            "creator": {"library": "tacwam-lerobot", "version": env!("CARGO_PKG_VERSION")},
            "pandas_version": "2.2.3"
        });
        table::write_parquet(
            &self.partial.join("meta/tasks.parquet"),
            vec![idx, (Field::new("__index_level_0__", DataType::LargeUtf8, true), names)],
            [("pandas".to_string(), pandas.to_string())].into(),
        )?;
        Ok(())
    }
}
