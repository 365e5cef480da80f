//! Dataset statistics: streaming per-channel / per-dimension mean and std of every quantity
//! the models normalize (paper, "SAF Tactile Encoder and Decoder"), the clipping rule, and their file next to the dataset.
//!
//! Force and flow fields are summarized per channel (x, y, z) over every node of both sensors;
//! wrench (12), joints (7) and actions (7) per dimension. Normalization is the z-score
//! `(x - mean) / max(std, STD_FLOOR)`, clipped to `+-clip_sigma` for the clipped quantities
//! (wrench and flow). Means and variances accumulate in f64 with Welford's update, so
//! one pass over any number of episodes is exact to rounding.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::episode::{EpisodeError, EpisodeReader, SyncConfig};
use crate::payload::{BILATERAL_WRENCH_LEN, Frame, GRID_CHANNELS, N_JOINTS};

/// File name of the statistics, next to the episodes of a dataset.
pub const STATS_FILE: &str = "stats.json";
/// Smallest std used when normalizing, so constant dimensions do not divide by zero.
pub const STD_FLOOR: f32 = 1e-6;
/// Version of the statistics file layout.
pub const STATS_VERSION: u32 = 1;

/// A normalized quantity.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Quantity {
    /// Force field, per channel (3).
    Force,
    /// Mesh flow field, per channel (3).
    Flow,
    /// Bilateral wrench, per dimension (12).
    Wrench,
    /// Joint state, per dimension (7).
    Joints,
    /// Action, per dimension (7).
    Actions,
}

impl Quantity {
    /// All quantities.
    pub const ALL: [Quantity; 5] =
        [Quantity::Force, Quantity::Flow, Quantity::Wrench, Quantity::Joints, Quantity::Actions];

    /// Number of statistics channels.
    pub fn dim(self) -> usize {
        match self {
            Quantity::Force | Quantity::Flow => GRID_CHANNELS,
            Quantity::Wrench => BILATERAL_WRENCH_LEN,
            Quantity::Joints | Quantity::Actions => N_JOINTS,
        }
    }

    /// Name in the statistics file.
    pub fn name(self) -> &'static str {
        match self {
            Quantity::Force => "force",
            Quantity::Flow => "flow",
            Quantity::Wrench => "wrench",
            Quantity::Joints => "joints",
            Quantity::Actions => "actions",
        }
    }

    /// Whether normalized values are clipped to `+-clip_sigma` (wrench and flow by default).
    pub fn is_clipped(self) -> bool {
        matches!(self, Quantity::Wrench | Quantity::Flow)
    }
}

/// Why statistics could not be computed, saved or loaded.
#[derive(Debug, thiserror::Error)]
pub enum StatsError {
    /// Reading an episode failed.
    #[error(transparent)]
    Episode(Box<EpisodeError>),
    /// A file operation failed.
    #[error("{path}: {op}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What we were doing.
        op: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// The statistics file is not the JSON this version reads (or they cannot be written as JSON).
    #[error("{}: statistics JSON: {source}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// The serde error (with line and column when reading).
        #[source]
        source: serde_json::Error,
    },
    /// The statistics file parses but does not hold valid statistics.
    #[error("{path}: invalid statistics: {detail}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// No samples were seen.
    #[error("no frames to compute statistics from")]
    Empty,
    /// A slice handed to normalization has the wrong length.
    #[error("normalizing {quantity}: {len} values is not a multiple of {dim}")]
    Shape {
        /// The quantity.
        quantity: &'static str,
        /// Values given.
        len: usize,
        /// Channels.
        dim: usize,
    },
}

impl From<EpisodeError> for StatsError {
    fn from(e: EpisodeError) -> Self {
        StatsError::Episode(Box::new(e))
    }
}

/// Welford accumulator over vectors of a fixed dimension (channels innermost).
#[derive(Clone, Debug, PartialEq)]
pub struct RunningStats {
    count: u64,
    mean: Vec<f64>,
    m2: Vec<f64>,
}

impl RunningStats {
    /// An empty accumulator for `dim` channels.
    pub fn new(dim: usize) -> Self {
        Self { count: 0, mean: vec![0.0; dim], m2: vec![0.0; dim] }
    }

    /// Adds every `dim`-vector of `values` (`values.len()` must be a multiple of `dim`).
    pub fn push(&mut self, values: &[f32]) {
        let dim = self.mean.len();
        debug_assert!(values.len().is_multiple_of(dim));
        for v in values.chunks_exact(dim) {
            self.count += 1;
            let n = self.count as f64;
            for ((x, mean), m2) in v.iter().zip(&mut self.mean).zip(&mut self.m2) {
                let x = f64::from(*x);
                let delta = x - *mean;
                *mean += delta / n;
                *m2 += delta * (x - *mean);
            }
        }
    }

    /// Merges another accumulator of the same dimension (Chan et al.).
    pub fn merge(&mut self, other: &RunningStats) {
        if other.count == 0 {
            return;
        }
        let (na, nb) = (self.count as f64, other.count as f64);
        let n = na + nb;
        for i in 0..self.mean.len() {
            let delta = other.mean[i] - self.mean[i];
            self.mean[i] += delta * nb / n;
            self.m2[i] += other.m2[i] + delta * delta * na * nb / n;
        }
        self.count += other.count;
    }

    /// Vectors seen.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Mean and population std per channel.
    pub fn finish(&self) -> ChannelStats {
        let n = self.count.max(1) as f64;
        ChannelStats {
            count: self.count,
            mean: self.mean.iter().map(|&m| m as f32).collect(),
            std: self.m2.iter().map(|&m2| (m2 / n).max(0.0).sqrt() as f32).collect(),
        }
    }
}

/// Mean and std of one quantity.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChannelStats {
    /// Vectors the statistics were computed from.
    pub count: u64,
    /// Mean per channel.
    pub mean: Vec<f32>,
    /// Population std per channel.
    pub std: Vec<f32>,
}

/// Statistics of a dataset, saved as `stats.json` next to its episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetStats {
    /// File layout version.
    pub version: u32,
    /// Episodes included.
    pub n_episodes: u64,
    /// Frames included.
    pub n_frames: u64,
    /// Clipping bound in std units for the clipped quantities.
    pub clip_sigma: f32,
    /// Force field per channel.
    pub force: ChannelStats,
    /// Flow field per channel.
    pub flow: ChannelStats,
    /// Bilateral wrench per dimension.
    pub wrench: ChannelStats,
    /// Joint state per dimension.
    pub joints: ChannelStats,
    /// Action per dimension.
    pub actions: ChannelStats,
}

/// Streams frames into per-quantity accumulators.
#[derive(Clone, Debug)]
pub struct StatsAccumulator {
    acc: [RunningStats; 5],
    n_frames: u64,
    n_episodes: u64,
}

impl Default for StatsAccumulator {
    fn default() -> Self {
        Self { acc: Quantity::ALL.map(|q| RunningStats::new(q.dim())), n_frames: 0, n_episodes: 0 }
    }
}

fn slot(q: Quantity) -> usize {
    Quantity::ALL.iter().position(|x| *x == q).unwrap_or(0)
}

impl StatsAccumulator {
    /// Adds one frame.
    pub fn add_frame(&mut self, frame: &Frame) {
        for s in frame.tactile.sensors() {
            self.acc[slot(Quantity::Force)].push(s.force.as_slice());
            self.acc[slot(Quantity::Flow)].push(s.flow.as_slice());
        }
        self.acc[slot(Quantity::Wrench)].push(&frame.tactile.bilateral_wrench());
        self.acc[slot(Quantity::Joints)].push(&frame.joints.position());
        self.acc[slot(Quantity::Actions)].push(&frame.action.target());
        self.n_frames += 1;
    }

    /// Counts one episode whose frames were added with [`StatsAccumulator::add_frame`].
    pub fn end_episode(&mut self) {
        self.n_episodes += 1;
    }

    /// Adds every synchronized frame of one episode.
    pub fn add_episode(&mut self, reader: &EpisodeReader, sync: SyncConfig) -> Result<(), StatsError> {
        for frame in reader.frames(sync)? {
            self.add_frame(&frame?);
        }
        self.n_episodes += 1;
        Ok(())
    }

    /// Merges another accumulator (e.g. from another thread).
    pub fn merge(&mut self, other: &StatsAccumulator) {
        for (a, b) in self.acc.iter_mut().zip(&other.acc) {
            a.merge(b);
        }
        self.n_frames += other.n_frames;
        self.n_episodes += other.n_episodes;
    }

    /// The statistics, with clipping bound `clip_sigma`.
    pub fn finish(&self, clip_sigma: f32) -> Result<DatasetStats, StatsError> {
        if self.n_frames == 0 {
            return Err(StatsError::Empty);
        }
        let get = |q: Quantity| self.acc[slot(q)].finish();
        Ok(DatasetStats {
            version: STATS_VERSION,
            n_episodes: self.n_episodes,
            n_frames: self.n_frames,
            clip_sigma,
            force: get(Quantity::Force),
            flow: get(Quantity::Flow),
            wrench: get(Quantity::Wrench),
            joints: get(Quantity::Joints),
            actions: get(Quantity::Actions),
        })
    }
}

impl DatasetStats {
    /// Default clipping bound: +-5 sigma.
    pub const DEFAULT_CLIP_SIGMA: f32 = 5.0;

    /// Computes statistics over episode files in one streaming pass.
    pub fn compute<P: AsRef<Path>>(episodes: &[P], sync: SyncConfig, clip_sigma: f32) -> Result<Self, StatsError> {
        let mut acc = StatsAccumulator::default();
        for path in episodes {
            acc.add_episode(&EpisodeReader::open(path)?, sync)?;
        }
        acc.finish(clip_sigma)
    }

    /// Computes the statistics of every `*.mcap` episode in `dataset_dir` (sorted by name) and
    /// saves them to [`DatasetStats::path_for`] that folder.
    pub fn compute_dataset(
        dataset_dir: impl AsRef<Path>,
        sync: SyncConfig,
        clip_sigma: f32,
    ) -> Result<Self, StatsError> {
        let dir = dataset_dir.as_ref();
        let entries = std::fs::read_dir(dir).map_err(|source| StatsError::Io {
            path: dir.to_path_buf(),
            op: "listing",
            source,
        })?;
        let mut episodes = Vec::new();
        for entry in entries {
            let entry = entry.map_err(|source| StatsError::Io { path: dir.to_path_buf(), op: "listing", source })?;
            let path = entry.path();
            if path.extension().is_some_and(|e| e == "mcap") {
                episodes.push(path);
            }
        }
        episodes.sort();
        let stats = Self::compute(&episodes, sync, clip_sigma)?;
        stats.save(Self::path_for(dir))?;
        Ok(stats)
    }

    /// Where a dataset folder keeps its statistics.
    pub fn path_for(dataset_dir: impl AsRef<Path>) -> PathBuf {
        dataset_dir.as_ref().join(STATS_FILE)
    }

    /// The statistics of one quantity.
    pub fn get(&self, q: Quantity) -> &ChannelStats {
        match q {
            Quantity::Force => &self.force,
            Quantity::Flow => &self.flow,
            Quantity::Wrench => &self.wrench,
            Quantity::Joints => &self.joints,
            Quantity::Actions => &self.actions,
        }
    }

    /// The statistics of `q`, if `values` holds whole vectors of its dimension.
    fn checked(&self, q: Quantity, values: &[f32]) -> Result<&ChannelStats, StatsError> {
        let s = self.get(q);
        let dim = s.mean.len();
        if values.len().is_multiple_of(dim) {
            Ok(s)
        } else {
            Err(StatsError::Shape { quantity: q.name(), len: values.len(), dim })
        }
    }

    /// Normalizes `values` of quantity `q` in place (channels innermost), clipping if `q` is clipped.
    pub fn normalize(&self, q: Quantity, values: &mut [f32]) -> Result<(), StatsError> {
        let s = self.checked(q, values)?;
        let clip = if q.is_clipped() { self.clip_sigma } else { f32::INFINITY };
        for v in values.chunks_exact_mut(s.mean.len()) {
            for ((x, m), sd) in v.iter_mut().zip(&s.mean).zip(&s.std) {
                *x = ((*x - m) / sd.max(STD_FLOOR)).clamp(-clip, clip);
            }
        }
        Ok(())
    }

    /// Inverts [`DatasetStats::normalize`] (clipped values stay at the clip bound).
    pub fn denormalize(&self, q: Quantity, values: &mut [f32]) -> Result<(), StatsError> {
        let s = self.checked(q, values)?;
        for v in values.chunks_exact_mut(s.mean.len()) {
            for ((x, m), sd) in v.iter_mut().zip(&s.mean).zip(&s.std) {
                *x = *x * sd.max(STD_FLOOR) + m;
            }
        }
        Ok(())
    }

    fn validate(&self) -> Result<(), String> {
        if self.version != STATS_VERSION {
            return Err(format!("version {} is not supported (expected {STATS_VERSION})", self.version));
        }
        if !(self.clip_sigma.is_finite() && self.clip_sigma > 0.0) {
            return Err(format!("clip_sigma {} must be positive", self.clip_sigma));
        }
        for q in Quantity::ALL {
            let s = self.get(q);
            if s.mean.len() != q.dim() || s.std.len() != q.dim() {
                return Err(format!(
                    "{}: expected {} channels, got mean {} / std {}",
                    q.name(),
                    q.dim(),
                    s.mean.len(),
                    s.std.len()
                ));
            }
            if s.mean.iter().chain(&s.std).any(|v| !v.is_finite()) || s.std.iter().any(|v| *v < 0.0) {
                return Err(format!("{}: means and stds must be finite, stds non-negative", q.name()));
            }
        }
        Ok(())
    }

    /// Writes the statistics as JSON.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), StatsError> {
        let path = path.as_ref();
        let text = serde_json::to_string_pretty(self)
            .map_err(|source| StatsError::Json { path: path.to_path_buf(), source })?;
        std::fs::write(path, text).map_err(|source| StatsError::Io { path: path.to_path_buf(), op: "writing", source })
    }

    /// Reads and validates statistics written by [`DatasetStats::save`].
    pub fn load(path: impl AsRef<Path>) -> Result<Self, StatsError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| StatsError::Io {
            path: path.to_path_buf(),
            op: "reading",
            source,
        })?;
        let stats: DatasetStats =
            serde_json::from_str(&text).map_err(|source| StatsError::Json { path: path.to_path_buf(), source })?;
        stats.validate().map_err(|detail| StatsError::Invalid { path: path.to_path_buf(), detail })?;
        Ok(stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn welford_matches_two_pass_and_merges() {
        let xs: Vec<f32> = (0..1000).map(|i| ((i * 37 % 101) as f32).sin() * 3.0 + 1.5).collect();
        let mut a = RunningStats::new(2);
        a.push(&xs[..600]);
        let mut b = RunningStats::new(2);
        b.push(&xs[600..]);
        a.merge(&b);
        let s = a.finish();
        for c in 0..2 {
            let v: Vec<f64> = xs.iter().skip(c).step_by(2).map(|&x| f64::from(x)).collect();
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64;
            assert!((f64::from(s.mean[c]) - mean).abs() < 1e-5);
            assert!((f64::from(s.std[c]) - var.sqrt()).abs() < 1e-5);
        }
        assert_eq!(s.count, 500);
    }

    fn stats() -> DatasetStats {
        let cs = |d: usize| ChannelStats { count: 10, mean: vec![1.0; d], std: vec![2.0; d] };
        DatasetStats {
            version: STATS_VERSION,
            n_episodes: 1,
            n_frames: 10,
            clip_sigma: 5.0,
            force: cs(3),
            flow: cs(3),
            wrench: cs(12),
            joints: ChannelStats { count: 10, mean: vec![0.0; 7], std: vec![0.0; 7] },
            actions: cs(7),
        }
    }

    #[test]
    fn normalization_clips_only_clipped_quantities() {
        let s = stats();
        let mut w = vec![101.0; 12];
        s.normalize(Quantity::Wrench, &mut w).unwrap();
        assert!(w.iter().all(|&x| x == 5.0));
        let mut f = vec![101.0, 1.0, -1.0];
        s.normalize(Quantity::Force, &mut f).unwrap();
        assert_eq!(f, vec![50.0, 0.0, -1.0]);
        s.denormalize(Quantity::Force, &mut f).unwrap();
        assert_eq!(f, vec![101.0, 1.0, -1.0]);
        // Zero std falls back to the floor instead of dividing by zero.
        let mut j = vec![0.0; 7];
        s.normalize(Quantity::Joints, &mut j).unwrap();
        assert!(j.iter().all(|x| x.is_finite()));
        assert!(matches!(s.normalize(Quantity::Force, &mut [0.0; 4]), Err(StatsError::Shape { .. })));
    }

    #[test]
    fn save_load_round_trip_and_validation() {
        let dir = tempfile::tempdir().unwrap();
        let path = DatasetStats::path_for(dir.path());
        let s = stats();
        s.save(&path).unwrap();
        assert_eq!(DatasetStats::load(&path).unwrap(), s);
        let mut bad = s.clone();
        bad.wrench.std.pop();
        bad.save(&path).unwrap();
        let err = DatasetStats::load(&path).unwrap_err().to_string();
        assert!(err.contains("wrench") && err.contains("stats.json"), "{err}");
        std::fs::write(&path, "{").unwrap();
        let err = DatasetStats::load(&path).unwrap_err();
        assert!(
            matches!(err, StatsError::Json { .. }),
            "a truncated file is a JSON error, with serde's as its cause: {err:?}"
        );
        assert!(std::error::Error::source(&err).is_some() && err.to_string().contains("stats.json"), "{err}");
    }
}
