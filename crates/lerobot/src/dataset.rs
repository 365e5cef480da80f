//! Reading a LeRobot v3.0 dataset folder: `meta/info.json`, `meta/tasks.parquet`,
//! `meta/episodes/**.parquet`, then one episode at a time its rows of `data/**.parquet` and its
//! frames of `videos/**.mp4`, every index and time checked against the others.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::error::LeRobotError;
use crate::meta::{Feature, Info, TOLERANCE_S};
use crate::table::{Column, Table};
use crate::video::{self, Decoder, Probe};

/// Where an episode's frames of one video feature are.
#[derive(Clone, Debug, PartialEq)]
pub struct VideoSpan {
    /// Chunk folder index.
    pub chunk: u64,
    /// File index.
    pub file: u64,
    /// Time in the mp4 of the episode's first frame, s.
    pub from_timestamp: f64,
    /// Time in the mp4 just after its last frame, s.
    pub to_timestamp: f64,
}

/// One row of `meta/episodes`.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeInfo {
    /// `episode_index`.
    pub index: u64,
    /// The episode's task strings.
    pub tasks: Vec<String>,
    /// Frames.
    pub length: u64,
    /// Data file `(chunk, file)`.
    pub data_file: (u64, u64),
    /// First global row index.
    pub from_index: u64,
    /// One past the last global row index.
    pub to_index: u64,
    /// Per video feature, where its frames are.
    pub videos: BTreeMap<String, VideoSpan>,
}

/// An opened dataset: its meta files, read and checked; episodes are read on demand.
pub struct Dataset {
    root: PathBuf,
    info: Info,
    tasks: Vec<String>,
    episodes: Vec<EpisodeInfo>,
}

/// One episode's table rows: every non-video feature's values, flattened per frame.
#[derive(Clone, Debug)]
pub struct EpisodeData {
    /// The episode.
    pub info: EpisodeInfo,
    /// Its task (from `task_index` of its first frame).
    pub task: String,
    /// Per frame: `timestamp`, s (as stored: float32).
    pub timestamps: Vec<f32>,
    /// Per feature: the episode's rows (a slice of the data file's column).
    pub columns: BTreeMap<String, Column>,
}

impl EpisodeData {
    /// Frames in the episode.
    pub fn len(&self) -> usize {
        self.timestamps.len()
    }

    /// Whether the episode has no frame.
    pub fn is_empty(&self) -> bool {
        self.timestamps.is_empty()
    }

    /// Frame `f`'s values of `feature` as f32.
    pub fn row(&self, feature: &str, f: usize) -> Option<Vec<f32>> {
        let c = self.columns.get(feature)?;
        let (a, b) = (*c.offsets.get(f)?, *c.offsets.get(f + 1)?);
        Some(c.values.slice(a, b).to_f32())
    }
}

impl Dataset {
    /// Opens `root` (the folder with `meta/`, `data/`, `videos/`): reads `info.json`, the
    /// tasks and the episode table, and checks that episodes are numbered 0.. in order with
    /// contiguous row ranges that add up to `total_frames`, and that every video feature has a
    /// span per episode.
    pub fn open(root: impl AsRef<Path>) -> Result<Self, LeRobotError> {
        let root = root.as_ref().to_path_buf();
        let info = Info::load(&root)?;
        let tasks = read_tasks(&root)?;
        let episodes = read_episodes(&root, &info)?;
        let path = root.join("meta/episodes");
        let mut next = 0u64;
        for (i, e) in episodes.iter().enumerate() {
            let what = format!("episode {}", e.index);
            if e.index != i as u64 {
                return Err(LeRobotError::invalid(
                    &path,
                    what,
                    format!("found at position {i}: episodes must be 0, 1, 2, ..."),
                ));
            }
            if e.from_index != next || e.to_index < e.from_index || e.to_index - e.from_index != e.length {
                return Err(LeRobotError::invalid(
                    &path,
                    what,
                    format!(
                        "rows {}..{} with length {} after row {next}: ranges must be contiguous and match the length",
                        e.from_index, e.to_index, e.length
                    ),
                ));
            }
            next = e.to_index;
            for key in info.features.video_keys() {
                if !e.videos.contains_key(&key) {
                    return Err(LeRobotError::invalid(&path, format!("{what}, feature {key}"), "no video span"));
                }
            }
        }
        if episodes.len() as u64 != info.total_episodes || next != info.total_frames {
            return Err(LeRobotError::invalid(
                root.join("meta/info.json"),
                "total_episodes / total_frames",
                format!(
                    "{} / {} but meta/episodes lists {} episodes with {next} frames",
                    info.total_episodes,
                    info.total_frames,
                    episodes.len()
                ),
            ));
        }
        Ok(Self { root, info, tasks, episodes })
    }

    /// `meta/info.json`.
    pub fn info(&self) -> &Info {
        &self.info
    }

    /// The folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Task strings by `task_index`.
    pub fn tasks(&self) -> &[String] {
        &self.tasks
    }

    /// The episodes' rows of `meta/episodes`.
    pub fn episodes(&self) -> &[EpisodeInfo] {
        &self.episodes
    }

    /// Reads the data file of `episode` (or reuses `cache` when it holds that file) and cuts out
    /// its rows, checking `episode_index`, `frame_index` (0, 1, ...), `index` (its global row
    /// range) and `timestamp` (`frame_index / fps` within LeRobot's 1e-4 s).
    pub fn read_episode(
        &self,
        episode: usize,
        cache: &mut Option<((u64, u64), Table)>,
    ) -> Result<EpisodeData, LeRobotError> {
        let e = self
            .episodes
            .get(episode)
            .ok_or_else(|| LeRobotError::invalid(&self.root, format!("episode {episode}"), "no such episode"))?
            .clone();
        let path = self.info.data_file(&self.root, e.data_file.0, e.data_file.1);
        let table = match cache {
            Some((k, t)) if *k == e.data_file => t,
            _ => &cache.insert((e.data_file, Table::read(&path)?)).1,
        };
        // Rows are in `index` order within a file (LeRobot slices episodes by their index range):
        // the episode's rows start where its first index sits; each row's indices are checked below.
        let ep = table.ints(&path, "episode_index")?;
        let index = table.ints(&path, "index")?;
        let base = index.first().map_or(0, |&i| i);
        let first = usize::try_from(e.from_index as i64 - base).ok().filter(|f| f + e.length as usize <= table.rows);
        let Some(first) = first else {
            return Err(LeRobotError::invalid(
                &path,
                format!("episode {}", e.index),
                format!(
                    "rows {}..{} are not in this file (its indices start at {base}, {} rows)",
                    e.from_index, e.to_index, table.rows
                ),
            ));
        };
        let rows: Vec<usize> = (first..first + e.length as usize).collect();
        let last = first + rows.len().saturating_sub(1);
        let what = |f: usize, col: &str| format!("episode {}, frame {f}, column {col}", e.index);
        let frame_index = table.ints(&path, "frame_index")?;
        let ts_col = table.column(&path, "timestamp")?;
        let ts = ts_col.values.to_f64();
        let fps = f64::from(self.info.fps);
        let mut timestamps = Vec::with_capacity(rows.len());
        for (f, &r) in rows.iter().enumerate() {
            if ep[r] != e.index as i64 {
                return Err(LeRobotError::invalid(
                    &path,
                    what(f, "episode_index"),
                    format!("{} (expected {})", ep[r], e.index),
                ));
            }
            if frame_index[r] != f as i64 {
                return Err(LeRobotError::invalid(
                    &path,
                    what(f, "frame_index"),
                    format!("{} (expected {f})", frame_index[r]),
                ));
            }
            if index[r] != (e.from_index + f as u64) as i64 {
                return Err(LeRobotError::invalid(
                    &path,
                    what(f, "index"),
                    format!("{} (expected {})", index[r], e.from_index + f as u64),
                ));
            }
            let t = ts[ts_col.offsets[r]];
            if (t - f as f64 / fps).abs() > TOLERANCE_S {
                return Err(LeRobotError::invalid(
                    &path,
                    what(f, "timestamp"),
                    format!("{t} s, but frame {f} at {fps} fps is at {} s (tolerance {TOLERANCE_S} s)", f as f64 / fps),
                ));
            }
            timestamps.push(t as f32);
        }
        let task_index = table.ints(&path, "task_index")?;
        let t = task_index[first];
        let task = usize::try_from(t).ok().and_then(|t| self.tasks.get(t).cloned()).ok_or_else(|| {
            LeRobotError::invalid(
                &path,
                what(0, "task_index"),
                format!("{t}, but meta/tasks.parquet has {}", self.tasks.len()),
            )
        })?;
        let mut columns = BTreeMap::new();
        for (key, feature) in self.info.features.iter() {
            if feature.is_video() || feature.dtype == "image" || feature.dtype == "string" {
                continue;
            }
            let col = table.column(&path, key)?;
            let width = feature.len();
            let start = col.offsets[first];
            let mut offsets = Vec::with_capacity(rows.len() + 1);
            for &r in &rows {
                let n = col.offsets[r + 1] - col.offsets[r];
                if n != width {
                    return Err(LeRobotError::invalid(
                        &path,
                        what(r - first, key),
                        format!("{n} values, the feature's shape {:?} has {width}", feature.shape),
                    ));
                }
                offsets.push(col.offsets[r] - start);
            }
            offsets.push(col.offsets[last + 1] - start);
            let values = col.values.slice(start, col.offsets[last + 1]);
            columns.insert(key.to_string(), Column { values, offsets });
        }
        Ok(EpisodeData { info: e, task, timestamps, columns })
    }

    /// The feature `key`, or an error naming it.
    pub fn feature(&self, key: &str) -> Result<&Feature, LeRobotError> {
        self.info
            .features
            .get(key)
            .ok_or_else(|| LeRobotError::invalid(self.root.join("meta/info.json"), format!("feature {key}"), "missing"))
    }

    /// Opens the frames of video feature `key` for `data`'s episode: each frame is the one
    /// presented at `from_timestamp + timestamp` within LeRobot's 1e-4 s (the rule LeRobot's
    /// own decoders apply), and the episode's frames must be consecutive in the file.
    pub fn video(
        &self,
        key: &str,
        data: &EpisodeData,
        probes: &mut BTreeMap<PathBuf, Probe>,
    ) -> Result<Decoder, LeRobotError> {
        let feature = self.feature(key)?;
        let span = data.info.videos.get(key).ok_or_else(|| {
            LeRobotError::invalid(&self.root, format!("episode {}, feature {key}", data.info.index), "no video span")
        })?;
        let path = self.info.video_file(&self.root, key, span.chunk, span.file);
        if !probes.contains_key(&path) {
            probes.insert(path.clone(), video::probe(&path)?);
        }
        let probe = &probes[&path];
        let [h, w, _] = feature.shape[..] else {
            return Err(LeRobotError::invalid(&path, format!("feature {key}"), format!("shape {:?}", feature.shape)));
        };
        if (probe.height as usize, probe.width as usize) != (h, w) {
            return Err(LeRobotError::invalid(
                &path,
                format!("feature {key}"),
                format!("{} x {} pixels, info.json says {h} x {w} (height x width)", probe.height, probe.width),
            ));
        }
        let mut first = None;
        for (f, &t) in data.timestamps.iter().enumerate() {
            let want = span.from_timestamp + f64::from(t);
            let i = probe.pts_s.partition_point(|&p| p < want);
            let nearest = [i.checked_sub(1), Some(i)]
                .into_iter()
                .flatten()
                .filter(|&j| j < probe.pts_s.len())
                .min_by(|&a, &b| (probe.pts_s[a] - want).abs().total_cmp(&(probe.pts_s[b] - want).abs()));
            let what = || format!("episode {}, feature {key}, frame {f}", data.info.index);
            let Some(j) = nearest.filter(|&j| (probe.pts_s[j] - want).abs() <= TOLERANCE_S) else {
                let got =
                    nearest.map_or("no frame".to_string(), |j| format!("the nearest frame is at {} s", probe.pts_s[j]));
                return Err(LeRobotError::invalid(&path, what(), format!("wanted at {want} s, {got}")));
            };
            match first {
                None => first = Some(j),
                Some(s) if j != s + f => {
                    return Err(LeRobotError::invalid(
                        &path,
                        what(),
                        format!(
                            "is the file's frame {j}, but frame 0 is its frame {s}: frames are missing or repeated"
                        ),
                    ));
                }
                Some(_) => {}
            }
        }
        Decoder::open(&path, probe, first.unwrap_or(0), data.len())
    }
}

/// `meta/tasks.parquet`: the task strings (pandas' index column, or a `task` column) by
/// `task_index`.
fn read_tasks(root: &Path) -> Result<Vec<String>, LeRobotError> {
    let path = root.join("meta/tasks.parquet");
    let table = Table::read(&path)?;
    let idx = table.ints(&path, "task_index")?;
    let names = ["task", "__index_level_0__"]
        .into_iter()
        .find_map(|n| table.strings.get(n))
        .ok_or_else(|| LeRobotError::invalid(&path, "column task", "missing (neither `task` nor the index column)"))?;
    let mut tasks = vec![None; idx.len()];
    for (row, &t) in idx.iter().enumerate() {
        let slot = usize::try_from(t).ok().and_then(|t| tasks.get_mut(t)).ok_or_else(|| {
            LeRobotError::invalid(&path, format!("row {row}"), format!("task_index {t} outside 0..{}", idx.len()))
        })?;
        *slot = names[row].first().cloned();
    }
    tasks
        .into_iter()
        .enumerate()
        .map(|(i, t)| t.ok_or_else(|| LeRobotError::invalid(&path, format!("task_index {i}"), "missing")))
        .collect()
}

/// Every `meta/episodes/chunk-*/file-*.parquet`, in path order, as episode rows.
fn read_episodes(root: &Path, info: &Info) -> Result<Vec<EpisodeInfo>, LeRobotError> {
    let dir = root.join("meta/episodes");
    let mut files = Vec::new();
    for chunk in std::fs::read_dir(&dir).map_err(LeRobotError::io(&dir, "listing"))?.flatten() {
        if let Ok(inner) = std::fs::read_dir(chunk.path()) {
            files.extend(inner.flatten().map(|f| f.path()).filter(|p| p.extension().is_some_and(|x| x == "parquet")));
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(LeRobotError::invalid(&dir, "episodes", "no chunk-*/file-*.parquet"));
    }
    let mut out = Vec::new();
    for path in files {
        let t = Table::read(&path)?;
        let int = |name: &str| t.ints(&path, name);
        let (index, length) = (int("episode_index")?, int("length")?);
        let (dc, df) = (int("data/chunk_index")?, int("data/file_index")?);
        let (from, to) = (int("dataset_from_index")?, int("dataset_to_index")?);
        let tasks = t.strings.get("tasks").cloned().unwrap_or_else(|| vec![Vec::new(); t.rows]);
        struct Spans<'a> {
            key: String,
            chunk: &'a [i64],
            file: &'a [i64],
            from: Vec<f64>,
            to: Vec<f64>,
        }
        let mut videos = Vec::new();
        for key in info.features.video_keys() {
            let p = |s: &str| format!("videos/{key}/{s}");
            let ts = |s: &str| t.column(&path, &p(s)).map(|c| c.values.to_f64());
            videos.push(Spans {
                chunk: int(&p("chunk_index"))?,
                file: int(&p("file_index"))?,
                from: ts("from_timestamp")?,
                to: ts("to_timestamp")?,
                key,
            });
        }
        let u = |x: i64, what: &str, row: usize| {
            u64::try_from(x)
                .map_err(|_| LeRobotError::invalid(&path, format!("row {row}, column {what}"), format!("{x} < 0")))
        };
        for r in 0..t.rows {
            let mut spans = BTreeMap::new();
            for v in &videos {
                spans.insert(
                    v.key.clone(),
                    VideoSpan {
                        chunk: u(v.chunk[r], "chunk_index", r)?,
                        file: u(v.file[r], "file_index", r)?,
                        from_timestamp: v.from[r],
                        to_timestamp: v.to[r],
                    },
                );
            }
            out.push(EpisodeInfo {
                index: u(index[r], "episode_index", r)?,
                tasks: tasks.get(r).cloned().unwrap_or_default(),
                length: u(length[r], "length", r)?,
                data_file: (u(dc[r], "data/chunk_index", r)?, u(df[r], "data/file_index", r)?),
                from_index: u(from[r], "dataset_from_index", r)?,
                to_index: u(to[r], "dataset_to_index", r)?,
                videos: spans,
            });
        }
    }
    out.sort_by_key(|e| e.index);
    Ok(out)
}
