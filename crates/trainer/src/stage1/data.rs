//! Stage 1 data: single tactile frames from MCAP episodes, normalized with the dataset
//! statistics, held in memory in the layouts the SAF networks take, and the train / held-out
//! split by episode.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::tensor::{Device, Tensor, TensorData};
use losses::objective::TactileRecon;
use policy::features::TactileFeatures;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use saf::network::SafInput;
use tactile_io::episode::{EpisodeIndex, EpisodeReader, SyncConfig};
use tactile_io::payload::{
    BILATERAL_WRENCH_LEN, ContactThreshold, GRID_COLS, GRID_LEN, GRID_ROWS, N_SENSORS, TactileFrame,
};
use tactile_io::stats::DatasetStats;

use crate::TrainError;

/// Where a sample came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SampleRef {
    /// Index into [`TactileDataset::episodes`].
    pub episode: usize,
    /// Frame slot in the episode.
    pub frame: u32,
    /// `|F_resultant|` above the contact threshold on either sensor.
    pub contact: bool,
}

/// Tactile frames of a set of episodes, ready for batching.
#[derive(Clone, Debug)]
pub struct TactileDataset {
    /// Tactile image height and width (both sensors, every frame).
    pub image_size: [usize; 2],
    /// The episode files, in load order.
    pub episodes: Vec<PathBuf>,
    /// Task of each episode.
    pub tasks: Vec<String>,
    /// One entry per frame.
    pub samples: Vec<SampleRef>,
    images: Vec<u8>,
    force: Vec<f32>,
    flow: Vec<f32>,
    wrench: Vec<f32>,
}

/// One batch on a device.
#[derive(Clone, Debug)]
pub struct Stage1Batch {
    /// The encoder's input.
    pub input: SafInput,
    /// The reconstruction targets (normalized force, flow and wrench).
    pub target: TactileRecon,
}

impl Stage1Batch {
    /// Frames `rows` of the batch (a data-parallel shard).
    pub fn rows(&self, rows: std::ops::Range<usize>) -> Self {
        let (start, n) = (rows.start, rows.len());
        let cut5 = |t: &Tensor<5>| t.clone().narrow(0, start, n);
        Self {
            input: SafInput {
                image: cut5(&self.input.image),
                force: cut5(&self.input.force),
                flow: cut5(&self.input.flow),
            },
            target: TactileRecon {
                force: cut5(&self.target.force),
                flow: cut5(&self.target.flow),
                wrench: self.target.wrench.clone().narrow(0, start, n),
            },
        }
    }

    /// Frames in the batch.
    pub fn len(&self) -> usize {
        self.target.wrench.dims()[0]
    }

    /// True when the batch holds no frame.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// `35 x 20 x 3` (channels innermost) -> `3 x 35 x 20` appended to `out`.
/// Every `*.mcap` file in `dir`, sorted by name; or `dir` itself when it is one episode file.
pub fn episode_files(dir: &Path) -> Result<Vec<PathBuf>, TrainError> {
    if dir.is_file() {
        if dir.extension().is_some_and(|x| x == "mcap") {
            return Ok(vec![dir.to_path_buf()]);
        }
        return Err(TrainError::Data {
            what: dir.display().to_string(),
            detail: "not an .mcap episode or a folder of them".into(),
        });
    }
    let entries =
        std::fs::read_dir(dir).map_err(|source| TrainError::Io { path: dir.to_path_buf(), op: "listing", source })?;
    let mut out = Vec::new();
    for e in entries {
        let e = e.map_err(|source| TrainError::Io { path: dir.to_path_buf(), op: "listing", source })?;
        if e.path().extension().is_some_and(|x| x == "mcap") {
            out.push(e.path());
        }
    }
    out.sort();
    if out.is_empty() {
        return Err(TrainError::Data {
            what: dir.display().to_string(),
            detail: "no *.mcap episodes (record some with `cargo xtask gen-demos`)".into(),
        });
    }
    Ok(out)
}

/// Splits episodes into (train, held-out) by task: in each task, `round(fraction * n)`
/// episodes (at least one when the task has two or more, never all) are held out, chosen by a
/// seeded shuffle. Returns sorted index lists.
pub fn split_by_task(tasks: &[String], fraction: f64, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut by_task: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for (i, t) in tasks.iter().enumerate() {
        by_task.entry(t).or_default().push(i);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut train, mut held) = (Vec::new(), Vec::new());
    for (_, mut idx) in by_task {
        idx.shuffle(&mut rng);
        let n = idx.len();
        let k = if fraction <= 0.0 || n < 2 { 0 } else { ((fraction * n as f64).round() as usize).clamp(1, n - 1) };
        held.extend_from_slice(&idx[..k]);
        train.extend_from_slice(&idx[k..]);
    }
    train.sort_unstable();
    held.sort_unstable();
    (train, held)
}

/// Options of [`TactileDataset::load`].
#[derive(Clone, Copy, Debug)]
pub struct LoadOptions {
    /// The contact rule for [`SampleRef::contact`].
    pub contact: ContactThreshold,
    /// Keep every `stride`-th frame (1 = all).
    pub stride: usize,
}

impl TactileDataset {
    /// Reads every synchronized frame of `episodes`, normalizing force, flow and wrench with
    /// `stats`. `progress` is called after each episode with (done, total). Episodes are decoded
    /// on all cores and joined in their given order, so the dataset does not depend on the
    /// thread count; the error of the first failing episode in that order is returned.
    pub fn load(
        episodes: &[PathBuf],
        stats: &DatasetStats,
        options: LoadOptions,
        mut progress: impl FnMut(usize, usize),
    ) -> Result<Self, TrainError> {
        let mut ds = Self::empty(episodes);
        let threads = std::thread::available_parallelism().map_or(1, usize::from).min(episodes.len());
        if threads <= 1 {
            for (ei, path) in episodes.iter().enumerate() {
                ds.append(Self::load_one(ei, path, stats, options)?)?;
                progress(ei + 1, episodes.len());
            }
        } else {
            let next = std::sync::atomic::AtomicUsize::new(0);
            let mut parts: Vec<Option<Result<Self, TrainError>>> = (0..episodes.len()).map(|_| None).collect();
            std::thread::scope(|scope| {
                let (tx, rx) = std::sync::mpsc::channel();
                for _ in 0..threads {
                    let (tx, next) = (tx.clone(), &next);
                    scope.spawn(move || {
                        loop {
                            let ei = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                            let Some(path) = episodes.get(ei) else { break };
                            let part = Self::load_one(ei, path, stats, options);
                            let failed = part.is_err();
                            if tx.send((ei, part)).is_err() || failed {
                                // A failure ends the load; episodes after it are not needed.
                                next.store(episodes.len(), std::sync::atomic::Ordering::Relaxed);
                            }
                        }
                    });
                }
                drop(tx);
                for (done, (ei, part)) in rx.iter().enumerate() {
                    parts[ei] = Some(part);
                    progress(done + 1, episodes.len());
                }
            });
            for part in parts {
                // `None` only follows a failed episode, whose error comes first in order.
                let Some(part) = part else { break };
                ds.append(part?)?;
            }
        }
        if ds.samples.is_empty() {
            return Err(TrainError::Data { what: "dataset".into(), detail: "the episodes hold no frames".into() });
        }
        Ok(ds)
    }

    fn empty(episodes: &[PathBuf]) -> Self {
        Self {
            image_size: [0, 0],
            episodes: episodes.to_vec(),
            tasks: Vec::new(),
            samples: Vec::new(),
            images: Vec::new(),
            force: Vec::new(),
            flow: Vec::new(),
            wrench: Vec::new(),
        }
    }

    /// The frames of episode `ei` alone (its samples already carry `ei`).
    fn load_one(ei: usize, path: &Path, stats: &DatasetStats, options: LoadOptions) -> Result<Self, TrainError> {
        let mut ds = Self::empty(&[]);
        let reader = EpisodeReader::open(path)?;
        ds.tasks.push(reader.index().meta.task.clone());
        for (k, frame) in reader.frames(SyncConfig::default())?.enumerate() {
            let frame = frame?;
            if k % options.stride.max(1) != 0 {
                continue;
            }
            let what = || format!("{} frame {}", path.display(), frame.index);
            ds.push(ei, frame.index, &frame.tactile, stats, options.contact, what)?;
        }
        Ok(ds)
    }

    /// Appends the frames of the next episode, checking that its tactile images have the
    /// dataset's size.
    fn append(&mut self, part: Self) -> Result<(), TrainError> {
        if let (Some(first), false) = (part.samples.first(), self.samples.is_empty())
            && part.image_size != self.image_size
        {
            return Err(TrainError::Data {
                what: format!("{} frame {}", self.episodes[first.episode].display(), first.frame),
                detail: format!(
                    "tactile image {} x {} differs from the dataset's {} x {}",
                    part.image_size[0], part.image_size[1], self.image_size[0], self.image_size[1]
                ),
            });
        }
        if self.samples.is_empty() {
            self.image_size = part.image_size;
        }
        self.tasks.extend(part.tasks);
        self.samples.extend(part.samples);
        self.images.extend(part.images);
        self.force.extend(part.force);
        self.flow.extend(part.flow);
        self.wrench.extend(part.wrench);
        Ok(())
    }

    /// The tasks of `episodes` from their indexes alone (no frame decoding).
    pub fn tasks_of(episodes: &[PathBuf]) -> Result<Vec<String>, TrainError> {
        episodes.iter().map(|p| Ok(EpisodeIndex::read(p)?.meta.task)).collect()
    }

    fn push(
        &mut self,
        episode: usize,
        frame: u32,
        tactile: &TactileFrame,
        stats: &DatasetStats,
        contact: ContactThreshold,
        what: impl Fn() -> String,
    ) -> Result<(), TrainError> {
        let first = tactile.sensors()[0].image.clone();
        let size = [first.height() as usize, first.width() as usize];
        if self.samples.is_empty() {
            if !size[0].is_multiple_of(16) || !size[1].is_multiple_of(16) {
                return Err(TrainError::Data {
                    what: what(),
                    detail: format!(
                        "tactile image {} x {} (height x width): both must be multiples of 16 for the appearance grid",
                        size[0], size[1]
                    ),
                });
            }
            self.image_size = size;
        } else if size != self.image_size {
            return Err(TrainError::Data {
                what: what(),
                detail: format!(
                    "tactile image {} x {} differs from the dataset's {} x {}",
                    size[0], size[1], self.image_size[0], self.image_size[1]
                ),
            });
        }
        let f = TactileFeatures::from_frame(tactile, stats).map_err(crate::caused(what()))?;
        self.images.extend_from_slice(&f.image);
        self.force.extend_from_slice(&f.force);
        self.flow.extend_from_slice(&f.flow);
        self.wrench.extend_from_slice(&f.wrench);
        self.samples.push(SampleRef { episode, frame, contact: tactile.contact(contact) });
        Ok(())
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Whether there are no frames.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Indices of the frames of the given episodes.
    pub fn frames_of(&self, episodes: &[usize]) -> Vec<usize> {
        (0..self.samples.len()).filter(|&i| episodes.contains(&self.samples[i].episode)).collect()
    }

    /// Normalized force of sample `i`, `2 x 3 x 35 x 20`.
    pub fn force(&self, i: usize) -> &[f32] {
        &self.force[i * N_SENSORS * GRID_LEN..(i + 1) * N_SENSORS * GRID_LEN]
    }

    /// Normalized flow of sample `i`, `2 x 3 x 35 x 20`.
    pub fn flow(&self, i: usize) -> &[f32] {
        &self.flow[i * N_SENSORS * GRID_LEN..(i + 1) * N_SENSORS * GRID_LEN]
    }

    /// Normalized bilateral wrench of sample `i`.
    pub fn wrench(&self, i: usize) -> &[f32] {
        &self.wrench[i * BILATERAL_WRENCH_LEN..(i + 1) * BILATERAL_WRENCH_LEN]
    }

    /// The frames `indices` as tensors on `device`.
    pub fn batch(&self, indices: &[usize], device: &Device) -> Stage1Batch {
        let b = indices.len();
        let [h, w] = self.image_size;
        let img_len = N_SENSORS * 3 * h * w;
        let mut image = Vec::with_capacity(b * img_len);
        let (mut force, mut flow, mut wrench) = (Vec::new(), Vec::new(), Vec::new());
        for &i in indices {
            image.extend(self.images[i * img_len..(i + 1) * img_len].iter().map(|&p| f32::from(p) / 255.0));
            force.extend_from_slice(self.force(i));
            flow.extend_from_slice(self.flow(i));
            wrench.extend_from_slice(self.wrench(i));
        }
        let field =
            |v: Vec<f32>| Tensor::<5>::from_data(TensorData::new(v, [b, N_SENSORS, 3, GRID_ROWS, GRID_COLS]), device);
        let force = field(force);
        let flow = field(flow);
        let wrench = Tensor::<2>::from_data(TensorData::new(wrench, [b, BILATERAL_WRENCH_LEN]), device);
        Stage1Batch {
            input: SafInput {
                image: Tensor::from_data(TensorData::new(image, [b, N_SENSORS, 3, h, w]), device),
                force: force.clone(),
                flow: flow.clone(),
            },
            target: TactileRecon { force, flow, wrench },
        }
    }
}

/// A seeded permutation of `0..n` for `epoch`: the same for a resumed run as for an
/// uninterrupted one, with no generator state to save.
pub fn epoch_order(n: usize, seed: u64, epoch: u64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ epoch);
    order.shuffle(&mut rng);
    order
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_holds_out_per_task_and_never_everything() {
        let tasks: Vec<String> = ["a", "a", "a", "a", "b", "b", "b", "b", "c"].iter().map(|s| s.to_string()).collect();
        let (train, held) = split_by_task(&tasks, 0.25, 42);
        assert_eq!(held.len(), 2, "one of a, one of b, none of the single c");
        assert!(held.iter().any(|&i| i < 4) && held.iter().any(|&i| (4..8).contains(&i)));
        assert_eq!(train.len() + held.len(), 9);
        assert_eq!(split_by_task(&tasks, 0.25, 42), (train, held), "seeded");
        let (_, all) = split_by_task(&tasks, 1.0, 1);
        assert_eq!(all.len(), 6, "at most n-1 per task");
    }

    #[test]
    fn epoch_orders_are_permutations_that_differ_by_epoch() {
        let a = epoch_order(100, 42, 0);
        let mut s = a.clone();
        s.sort_unstable();
        assert_eq!(s, (0..100).collect::<Vec<_>>());
        assert_eq!(a, epoch_order(100, 42, 0));
        assert_ne!(a, epoch_order(100, 42, 1));
    }
}
