//! Stage 2 samples: chunks of cached episodes (see [`super::chunk`]) assembled into batches.

use burn::tensor::{Bool, Device, Tensor, TensorData};
use losses::contact::{N_CONTACT_LABELS, contact_targets};

use policy::{ActionEncoding, ProprioEncoding, VideoNorm};
use tactile_io::payload::N_JOINTS;
use tactile_io::stats::{DatasetStats, Quantity};

use super::cache::Shard;
use super::chunk::ChunkGeometry;
use crate::TrainError;

/// One cached episode, per-frame arrays in frame order.
#[derive(Clone, Debug)]
pub struct EpisodeLatents {
    /// Task name.
    pub task: String,
    /// Prompt.
    pub prompt: String,
    /// Frames.
    pub n: usize,
    /// Video latent per frame, `[C, h, w]`.
    pub video_dims: [usize; 3],
    video: VideoLatents,
    z_tac: Vec<f32>,
    latent: usize,
    force: Vec<f32>,
    flow: Vec<f32>,
    wrench: Vec<f32>,
    joints: Vec<f32>,
    actions: Vec<f32>,
    contact: Vec<bool>,
}

const FIELD: usize = 2 * 3 * 35 * 20;

/// An episode's video latents as the cache holds them.
#[derive(Clone, Debug)]
enum VideoLatents {
    /// One latent per frame `[n, C, h, w]` (an encoder that maps each frame on its own): a
    /// chunk gathers its subsampled frames.
    Frames(Vec<f32>),
    /// One clip of latents `[C, F, h, w]` per chunk start (a causal encoder), starts ascending.
    Clips {
        /// The chunk starts.
        starts: Vec<usize>,
        /// `[s, C, F, h, w]`.
        values: Vec<f32>,
        /// `F`.
        frames: usize,
    },
}

impl EpisodeLatents {
    /// Takes the arrays out of a shard written by [`super::encode::encode_episode`], checking
    /// that every per-frame array has `n` rows. The shard is consumed (its arrays are moved, not
    /// copied: a cache of a thousand episodes is gigabytes).
    pub fn from_shard(mut shard: Shard, name: &str) -> Result<Self, TrainError> {
        let bad = |detail: String| TrainError::Data { what: format!("latent cache shard of {name}"), detail };
        let n = shard.get("joints")?.0.first().copied().unwrap_or(0);
        let (video, video_dims) = if shard.tensors.contains_key("video_clips") {
            let (shape, values) = shard.take("video_clips")?;
            let (_, starts) = shard.take("video_starts")?;
            let starts: Vec<usize> = starts.iter().map(|&t| t as usize).collect();
            let sorted = starts.windows(2).all(|w| w[0] < w[1]);
            if shape.len() != 5 || shape[0] != starts.len() || !sorted || starts.last().is_some_and(|&t| t >= n) {
                return Err(bad(format!(
                    "video_clips shape {shape:?} with {} starts (ascending below {n})",
                    starts.len()
                )));
            }
            (VideoLatents::Clips { starts, values, frames: shape[2] }, [shape[1], shape[3], shape[4]])
        } else {
            let (vshape, video) = shard.take("video")?;
            if vshape.len() != 4 || vshape[0] != n {
                return Err(bad(format!("video shape {vshape:?} for {n} frames")));
            }
            (VideoLatents::Frames(video), [vshape[1], vshape[2], vshape[3]])
        };
        if n == 0 {
            return Err(bad("no frames".into()));
        }
        let latent = shard.get("z_tac")?.0.get(1).copied().unwrap_or(0);
        let task = shard.meta.remove("task").unwrap_or_default();
        let prompt = shard.meta.remove("prompt").unwrap_or_default();
        let mut take = |key: &str, per: usize| -> Result<Vec<f32>, TrainError> {
            let (shape, v) = shard.take(key)?;
            if shape.first() != Some(&n) || v.len() != n * per {
                return Err(bad(format!("{key} shape {shape:?} does not hold {n} frames of {per}")));
            }
            Ok(v)
        };
        Ok(Self {
            n,
            video_dims,
            video,
            z_tac: take("z_tac", latent)?,
            latent,
            force: take("force", FIELD)?,
            flow: take("flow", FIELD)?,
            wrench: take("wrench", 12)?,
            joints: take("joints", 7)?,
            actions: take("actions", 7)?,
            contact: take("contact", 1)?.into_iter().map(|c| c > 0.5).collect(),
            task,
            prompt,
        })
    }

    /// Frame `t`'s camera-pair latent `[C, h, w]`; `None` for a causal encoder's clips.
    pub(crate) fn frame_video(&self, t: usize) -> Option<&[f32]> {
        let len = self.video_dims.iter().product::<usize>();
        match &self.video {
            VideoLatents::Frames(v) => v.get(t * len..(t + 1) * len),
            VideoLatents::Clips { .. } => None,
        }
    }

    /// Frame `t`'s normalized flow field `[2, 3, 35, 20]`.
    pub(crate) fn flow_at(&self, t: usize) -> &[f32] {
        &self.flow[t * FIELD..(t + 1) * FIELD]
    }

    /// Frame `t`'s normalized bilateral wrench `[12]`.
    pub(crate) fn wrench_at(&self, t: usize) -> &[f32] {
        &self.wrench[t * 12..(t + 1) * 12]
    }

    /// Frame `t`'s normalized joints `[7]`.
    pub(crate) fn joints_at(&self, t: usize) -> &[f32] {
        &self.joints[t * 7..(t + 1) * 7]
    }

    /// Frame `t`'s normalized action `[7]`.
    pub(crate) fn action_at(&self, t: usize) -> &[f32] {
        &self.actions[t * 7..(t + 1) * 7]
    }
}

/// One Stage 2 batch (clean values; noising happens in the objective).
#[derive(Clone, Debug)]
pub struct Stage2Batch {
    /// Clean video latents `[B, C, F, h, w]`.
    pub video: Tensor<5>,
    /// Clean tactile latents `[B, 1 + H, 128]` (the anchor first).
    pub tactile: Tensor<3>,
    /// History latents `[B, W, 128]`, the current frame last.
    pub history: Tensor<3>,
    /// Contact-event targets of the history window `[B, 6]`.
    pub contact: Tensor<2>,
    /// Normalized actions `[B, H, 7]`.
    pub action: Tensor<3>,
    /// `true` = padding past the episode end, `[B, H]`.
    pub action_is_pad: Tensor<2, Bool>,
    /// The proprio input at `t0`, `[B, P]`: the normalized joints, then the displacement
    /// terms of the dataset's [`ProprioEncoding`] (`P = 7` for the paper's token).
    pub proprio: Tensor<2>,
    /// Indices (into `T0:H`) of the futures the targets belong to.
    pub decoded: Vec<usize>,
    /// Decoder targets of those tactile futures: force, flow `[B * K, 2, 3, 35, 20]`.
    pub target_force: Tensor<5>,
    /// See `target_force`.
    pub target_flow: Tensor<5>,
    /// Wrench targets `[B * K, 12]`.
    pub target_wrench: Tensor<2>,
    /// Prompt of each sample.
    pub prompts: Vec<String>,
}

/// Training-time corruption of the proprio token, so that the joints' history cannot stand in
/// for what only the cameras show (the copycat shortcut of behaviour cloning from observation
/// histories: Wen et al., 2020). Off by default; never applied to held-out evaluation.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ProprioAugment {
    /// Standard deviation of Gaussian noise added to the normalized joints (the first
    /// `N_JOINTS` values).
    pub joint_noise: f32,
    /// Probability that a sample's displacement terms are zeroed (the arm reads as at rest).
    pub motion_dropout: f32,
}

impl ProprioAugment {
    /// True when it changes nothing.
    pub fn is_off(&self) -> bool {
        self.joint_noise == 0.0 && self.motion_dropout == 0.0
    }

    /// `proprio` (`[B, P]`) corrupted with draws from `rng`: per sample, first the dropout
    /// draw, then `N_JOINTS` noise draws.
    pub fn apply(&self, proprio: Tensor<2>, rng: &mut impl rand::Rng) -> Tensor<2> {
        if self.is_off() {
            return proprio;
        }
        let [b, p] = proprio.dims();
        let device = proprio.device();
        let mut values =
            proprio.into_data().convert::<f32>().try_into_vec::<f32>().expect("converted to f32 just before");
        for row in values.chunks_mut(p) {
            let drop = rng.random::<f32>() < self.motion_dropout;
            let noise = losses::flow::standard_normals(rng, N_JOINTS.min(p));
            for (v, n) in row.iter_mut().zip(noise) {
                *v += self.joint_noise * n;
            }
            if drop {
                row[N_JOINTS.min(p)..].iter_mut().for_each(|v| *v = 0.0);
            }
        }
        Tensor::from_data(TensorData::new(values, [b, p]), &device)
    }
}

impl Stage2Batch {
    /// Samples `rows` of the batch (a data-parallel shard).
    pub fn rows(&self, rows: std::ops::Range<usize>) -> Self {
        let (start, n) = (rows.start, rows.len());
        let k = self.decoded.len();
        Self {
            video: self.video.clone().narrow(0, start, n),
            tactile: self.tactile.clone().narrow(0, start, n),
            history: self.history.clone().narrow(0, start, n),
            contact: self.contact.clone().narrow(0, start, n),
            action: self.action.clone().narrow(0, start, n),
            action_is_pad: self.action_is_pad.clone().narrow(0, start, n),
            proprio: self.proprio.clone().narrow(0, start, n),
            decoded: self.decoded.clone(),
            target_force: self.target_force.clone().narrow(0, start * k, n * k),
            target_flow: self.target_flow.clone().narrow(0, start * k, n * k),
            target_wrench: self.target_wrench.clone().narrow(0, start * k, n * k),
            prompts: self.prompts[rows].to_vec(),
        }
    }

    /// Samples in the batch.
    pub fn len(&self) -> usize {
        self.prompts.len()
    }

    /// True when the batch holds no sample.
    pub fn is_empty(&self) -> bool {
        self.prompts.is_empty()
    }
}

/// Physical joints and actions of each episode, for action encodings other than absolute.
#[derive(Clone, Debug)]
struct Physical {
    joints: Vec<Vec<f32>>,
    actions: Vec<Vec<f32>>,
    stats: DatasetStats,
}

/// Chunks over cached episodes.
#[derive(Clone, Debug)]
pub struct Stage2Dataset {
    /// The episodes.
    pub episodes: Vec<EpisodeLatents>,
    /// The chunk geometry.
    pub geometry: ChunkGeometry,
    /// `(episode, t0)` of every sample.
    pub samples: Vec<(usize, usize)>,
    /// Future tactile indices (1-based into `T0:H`) whose decoder targets a batch carries.
    pub decoded: Vec<usize>,
    /// How the action targets are encoded.
    pub actions: ActionEncoding,
    proprio: ProprioEncoding,
    video_norm: VideoNorm,
    physical: Option<Physical>,
}

/// `n` indices in `1..=h`, evenly spaced and ending at `h` (`n >= h`: all of them).
pub fn decoded_indices(h: usize, n: usize) -> Vec<usize> {
    let n = n.clamp(1, h.max(1));
    (0..n).map(|j| ((j + 1) * h) / n).collect()
}

impl Stage2Dataset {
    /// Every chunk start taken every `stride` frames of each episode; decoder targets for every
    /// future tactile step (see [`Stage2Dataset::with_decoded`]).
    pub fn new(episodes: Vec<EpisodeLatents>, geometry: ChunkGeometry, stride: usize) -> Self {
        let samples = episodes
            .iter()
            .enumerate()
            .flat_map(|(e, ep)| geometry.starts(ep.n, stride).into_iter().map(move |t| (e, t)))
            .collect();
        let decoded = decoded_indices(geometry.tactile_horizon, geometry.tactile_horizon);
        Self {
            episodes,
            geometry,
            samples,
            decoded,
            actions: ActionEncoding::Absolute,
            proprio: ProprioEncoding::position(),
            video_norm: VideoNorm::identity(),
            physical: None,
        }
    }

    /// Encodes the action targets with `actions` (the cache holds them normalized with `stats`,
    /// the absolute encoding).
    pub fn with_actions(mut self, actions: ActionEncoding, stats: &DatasetStats) -> Result<Self, TrainError> {
        let mut probe = stats.actions.mean.clone();
        actions.encode(stats, &mut probe, &stats.joints.mean).map_err(crate::caused("action encoding"))?;
        if actions.reads_joints() && self.physical.is_none() {
            self.physical = Some(self.physical(stats)?);
        }
        self.actions = actions;
        Ok(self)
    }

    /// Builds the proprio inputs with `proprio` (its displacement terms need the physical joints).
    pub fn with_proprio(mut self, proprio: ProprioEncoding, stats: &DatasetStats) -> Result<Self, TrainError> {
        proprio.validate(self.geometry.history).map_err(crate::caused("proprio encoding"))?;
        if !proprio.lags.is_empty() && self.physical.is_none() {
            self.physical = Some(self.physical(stats)?);
        }
        self.proprio = proprio;
        Ok(self)
    }

    /// Normalizes the video latents of every batch with `norm` (whose channels must be the
    /// episodes').
    pub fn with_video_norm(mut self, norm: VideoNorm) -> Result<Self, TrainError> {
        let channels = self.episodes.first().map_or(0, |e| e.video_dims[0]);
        if !norm.is_identity() && (norm.mean.len() != channels || norm.std.len() != channels) {
            return Err(TrainError::Data {
                what: "video normalization".into(),
                detail: format!("{} means and {} stds for {channels} latent channels", norm.mean.len(), norm.std.len()),
            });
        }
        self.video_norm = norm;
        Ok(self)
    }

    /// The per-channel normalization fitted on every frame of the episodes `episodes`.
    pub fn fit_video_norm(&self, episodes: &[usize]) -> Result<VideoNorm, TrainError> {
        let [c, h, w] = self.episodes.first().map_or([0; 3], |e| e.video_dims);
        // A clip `[C, F, h, w]` is one "frame" whose channel planes are `F h w` long.
        let plane = match self.episodes.first().map(|e| &e.video) {
            Some(VideoLatents::Clips { frames, .. }) => frames * h * w,
            _ => h * w,
        };
        let values = episodes.iter().map(|&e| match &self.episodes[e].video {
            VideoLatents::Frames(v) | VideoLatents::Clips { values: v, .. } => v.as_slice(),
        });
        VideoNorm::fit(values, c, plane).map_err(crate::caused("video normalization"))
    }

    /// The physical joints of the episodes `episodes`, `N_JOINTS` per frame: what
    /// [`ProprioEncoding::fit`] measures.
    pub fn physical_joints(&self, episodes: &[usize], stats: &DatasetStats) -> Result<Vec<Vec<f32>>, TrainError> {
        let p = self.physical_view(stats)?;
        Ok(episodes.iter().map(|&e| p.joints[e].clone()).collect())
    }

    /// The physical arrays: the ones already built, else built now.
    fn physical_view(&self, stats: &DatasetStats) -> Result<std::borrow::Cow<'_, Physical>, TrainError> {
        Ok(match &self.physical {
            Some(p) => std::borrow::Cow::Borrowed(p),
            None => std::borrow::Cow::Owned(self.physical(stats)?),
        })
    }

    /// Every episode's joints and actions in physical units (the cache holds them normalized).
    fn physical(&self, stats: &DatasetStats) -> Result<Physical, TrainError> {
        let denorm = |q: Quantity, v: &[f32]| {
            let mut v = v.to_vec();
            stats.denormalize(q, &mut v).map(|()| v).map_err(crate::caused("dataset statistics"))
        };
        Ok(Physical {
            joints: self.episodes.iter().map(|e| denorm(Quantity::Joints, &e.joints)).collect::<Result<_, _>>()?,
            actions: self.episodes.iter().map(|e| denorm(Quantity::Actions, &e.actions)).collect::<Result<_, _>>()?,
            stats: stats.clone(),
        })
    }

    /// The offsets `a_{t0+k} - q_{t0}` (physical) of every unpadded action of the samples
    /// `indices`, `N_JOINTS` values each: what [`ActionEncoding::fit_relative`] measures.
    pub fn action_offsets(&self, indices: &[usize], stats: &DatasetStats) -> Result<Vec<[f32; 7]>, TrainError> {
        let p = self.physical_view(stats)?;
        let mut out = Vec::new();
        for &i in indices {
            let (e, t0) = self.samples[i];
            let Some(ix) = self.geometry.indices(t0, self.episodes[e].n) else { continue };
            let q0 = &p.joints[e][t0 * 7..(t0 + 1) * 7];
            for (&t, _) in ix.action.iter().zip(&ix.action_is_pad).filter(|(_, pad)| !**pad) {
                let a = &p.actions[e][t * 7..(t + 1) * 7];
                out.push(std::array::from_fn(|j| a[j] - q0[j]));
            }
        }
        Ok(out)
    }

    /// Adds a chunk start at every frame of the first `frames` frames of each episode, besides
    /// the every-`stride` starts: the episode's opening, where the arm still rests at its home
    /// pose and only the cameras tell one condition from another, then weighs `stride` times
    /// more in every epoch. The samples stay in episode and frame order.
    pub fn with_dense_start(mut self, frames: usize) -> Self {
        let mut samples: std::collections::BTreeSet<(usize, usize)> = self.samples.iter().copied().collect();
        for (e, ep) in self.episodes.iter().enumerate() {
            samples.extend((0..frames.min(ep.n)).map(|t| (e, t)));
        }
        self.samples = samples.into_iter().collect();
        self
    }

    /// Carries decoder targets for `n` evenly spaced future steps only.
    pub fn with_decoded(mut self, n: usize) -> Self {
        self.decoded = decoded_indices(self.geometry.tactile_horizon, n);
        self
    }

    /// Checks that every sample's video latents are in the cache: with clips (a causal
    /// encoder), one clip of the chunk's video frames per sample start, which holds when the
    /// cache was built for this dataset's chunk starts.
    pub fn check_video(&self) -> Result<(), TrainError> {
        for &(e, t0) in &self.samples {
            let ep = &self.episodes[e];
            if let VideoLatents::Clips { starts, frames, .. } = &ep.video {
                if *frames != self.geometry.video_frames {
                    return Err(TrainError::Data {
                        what: format!("episode {e} ({})", ep.task),
                        detail: format!(
                            "video clips of {frames} latents for a chunk of {} video frames",
                            self.geometry.video_frames
                        ),
                    });
                }
                if starts.binary_search(&t0).is_err() {
                    return Err(TrainError::Data {
                        what: format!("episode {e} ({})", ep.task),
                        detail: format!("the latent cache has no video clip for the chunk at frame {t0}"),
                    });
                }
            }
        }
        Ok(())
    }

    /// Samples of the given episodes.
    pub fn samples_of(&self, episodes: &[usize]) -> Vec<usize> {
        (0..self.samples.len()).filter(|&i| episodes.contains(&self.samples[i].0)).collect()
    }

    /// The samples `indices` as tensors on `device`.
    pub fn batch(&self, indices: &[usize], device: &Device) -> Stage2Batch {
        let g = self.geometry;
        let b = indices.len();
        let first = &self.episodes[self.samples[indices[0]].0];
        let [c, h, w] = first.video_dims;
        let plane = h * w;
        let frame_len = c * plane;
        let d = first.latent;
        let (mut video, mut tactile, mut history, mut contact) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut action, mut pad, mut proprio, mut prompts) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut force, mut flow, mut wrench) = (Vec::new(), Vec::new(), Vec::new());
        for &i in indices {
            let (e, t0) = self.samples[i];
            let ep = &self.episodes[e];
            let Some(ix) = g.indices(t0, ep.n) else { continue };
            for ch in 0..c {
                let (m, s) = match self.video_norm.is_identity() {
                    true => (0.0, 1.0),
                    false => (self.video_norm.mean[ch], self.video_norm.std[ch]),
                };
                match &ep.video {
                    VideoLatents::Frames(v) => {
                        for &f in &ix.video {
                            let base = f * frame_len + ch * plane;
                            video.extend(v[base..base + plane].iter().map(|v| (v - m) / s));
                        }
                    }
                    VideoLatents::Clips { starts, values, frames } => {
                        // `check_video` holds every sample's start to a clip of `video_frames`.
                        let k = starts.binary_search(&t0).expect("a clip per chunk start (check_video)");
                        let len = frames * plane;
                        let base = (k * c + ch) * len;
                        video.extend(values[base..base + len].iter().map(|v| (v - m) / s));
                    }
                }
            }
            for &t in &ix.tactile {
                tactile.extend_from_slice(&ep.z_tac[t * d..(t + 1) * d]);
            }
            for t in self.decoded.iter().map(|&k| ix.tactile[k]) {
                force.extend_from_slice(&ep.force[t * FIELD..(t + 1) * FIELD]);
                flow.extend_from_slice(&ep.flow[t * FIELD..(t + 1) * FIELD]);
                wrench.extend_from_slice(&ep.wrench[t * 12..(t + 1) * 12]);
            }
            for &t in &ix.history {
                history.extend_from_slice(&ep.z_tac[t * d..(t + 1) * d]);
            }
            let window: Vec<bool> = ix.history.iter().map(|&t| ep.contact[t]).collect();
            contact.extend(contact_targets(&window));
            match &self.physical {
                Some(p) if self.actions.reads_joints() => {
                    let q0 = &p.joints[e][t0 * 7..(t0 + 1) * 7];
                    let mut chunk: Vec<f32> =
                        ix.action.iter().flat_map(|&t| p.actions[e][t * 7..(t + 1) * 7].to_vec()).collect();
                    // `with_actions` checked the encoding against these statistics and the
                    // chunk holds whole actions: an error here is a bug, not bad data.
                    self.actions.encode(&p.stats, &mut chunk, q0).expect("action encoding validated by with_actions");
                    action.extend(chunk);
                }
                _ => {
                    for &t in &ix.action {
                        action.extend_from_slice(&ep.actions[t * 7..(t + 1) * 7]);
                    }
                }
            }
            pad.extend(ix.action_is_pad.iter().copied());
            proprio.extend_from_slice(&ep.joints[t0 * 7..(t0 + 1) * 7]);
            if let Some(p) = self.physical.as_ref().filter(|_| !self.proprio.lags.is_empty()) {
                let at = |t: usize| -> [f32; 7] { std::array::from_fn(|j| p.joints[e][t * 7 + j]) };
                // `with_proprio` validated the encoding: an error here is a bug, not bad data.
                let motion = self.proprio.motion(&at(t0), |lag| at(t0.saturating_sub(lag)));
                proprio.extend(motion.expect("proprio encoding validated by with_proprio"));
            }
            prompts.push(ep.prompt.clone());
        }
        let (f, ht, ha, hw) = (g.video_frames, g.tactile_horizon, g.action_horizon, g.history);
        let kd = self.decoded.len();
        Stage2Batch {
            video: Tensor::from_data(TensorData::new(video, [b, c, f, h, w]), device),
            tactile: Tensor::from_data(TensorData::new(tactile, [b, 1 + ht, d]), device),
            history: Tensor::from_data(TensorData::new(history, [b, hw, d]), device),
            contact: Tensor::from_data(TensorData::new(contact, [b, N_CONTACT_LABELS]), device),
            action: Tensor::from_data(TensorData::new(action, [b, ha, 7]), device),
            action_is_pad: Tensor::from_data(TensorData::new(pad, [b, ha]), device),
            proprio: Tensor::from_data(TensorData::new(proprio, [b, self.proprio.dim()]), device),
            decoded: self.decoded.clone(),
            target_force: Tensor::from_data(TensorData::new(force, [b * kd, 2, 3, 35, 20]), device),
            target_flow: Tensor::from_data(TensorData::new(flow, [b * kd, 2, 3, 35, 20]), device),
            target_wrench: Tensor::from_data(TensorData::new(wrench, [b * kd, 12]), device),
            prompts,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A shard whose every value encodes (frame, position) so gathers can be checked.
    fn shard(n: usize) -> Shard {
        let mut s = Shard::default();
        let per =
            |k: usize| -> Vec<f32> { (0..n).flat_map(|f| (0..k).map(move |j| f as f32 * 1000.0 + j as f32)).collect() };
        s.tensors.insert("video".into(), (vec![n, 2, 1, 2], per(4)));
        s.tensors.insert("z_tac".into(), (vec![n, 3], per(3)));
        s.tensors.insert("force".into(), (vec![n, 2, 3, 35, 20], per(FIELD)));
        s.tensors.insert("flow".into(), (vec![n, 2, 3, 35, 20], per(FIELD)));
        s.tensors.insert("wrench".into(), (vec![n, 12], per(12)));
        s.tensors.insert("joints".into(), (vec![n, 7], per(7)));
        s.tensors.insert("actions".into(), (vec![n, 7], per(7)));
        s.tensors.insert("contact".into(), (vec![n], (0..n).map(|f| if f >= 5 { 1.0 } else { 0.0 }).collect()));
        s.meta.insert("prompt".into(), "do it".into());
        s
    }

    fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().convert::<f32>().try_into_vec::<f32>().unwrap()
    }

    #[test]
    fn batches_gather_the_chunk_frames() {
        let ep = EpisodeLatents::from_shard(shard(40), "e").unwrap();
        let g = ChunkGeometry { video_frames: 3, video_stride: 4, tactile_horizon: 4, action_horizon: 4, history: 6 };
        let ds = Stage2Dataset::new(vec![ep], g, 1);
        assert_eq!(ds.samples.len(), 40);
        let device = backend::cpu();
        let b = ds.batch(&[2, 38], &device);
        assert_eq!(b.video.dims(), [2, 2, 3, 1, 2]);
        let v = values(b.video.clone());
        // Sample 0 (t0 = 2), channel 0, frames 2, 6, 10: element 0 of each frame's channel-0 plane.
        assert_eq!([v[0], v[2], v[4]], [2000.0, 6000.0, 10000.0]);
        // Channel 1 starts at position 2 of the frame.
        assert_eq!(v[6], 2002.0);
        // Sample 1 (t0 = 38): frames 38, 39 (clamped), 39.
        assert_eq!([v[12], v[14], v[16]], [38000.0, 39000.0, 39000.0]);
        let t = values(b.tactile);
        assert_eq!((t[0], t[3], t[12]), (2000.0, 3000.0, 6000.0));
        let pad = b.action_is_pad.into_data().try_to_vec::<bool>().unwrap();
        assert_eq!(pad, [false, false, false, false, false, false, true, true]);
        let c = values(b.contact);
        // t0 = 2: history frames 0,0,0,0,1,2, no contact; t0 = 38: all in contact. A 6-step
        // window is never "stable" (that needs 8 steps).
        assert_eq!(&c[..6], &[0.0; 6]);
        assert_eq!(&c[6..], &[1.0, 1.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(b.target_wrench.dims(), [8, 12]);
        assert_eq!(values(b.target_wrench)[0], 3000.0, "targets start at T1");
        assert_eq!(values(b.proprio)[7], 38000.0);
        // Only some futures decoded: targets of T2 and T4.
        let ds = ds.with_decoded(2);
        assert_eq!(ds.decoded, [2, 4]);
        let b = ds.batch(&[2], &device);
        assert_eq!(b.target_wrench.dims(), [2, 12]);
        assert_eq!(values(b.target_wrench)[12], 6000.0, "T4 of t0 = 2 is frame 6");
        assert_eq!(decoded_indices(32, 4), [8, 16, 24, 32]);
        assert_eq!(decoded_indices(32, 32), (1..=32).collect::<Vec<_>>());
    }

    #[test]
    fn short_arrays_are_rejected() {
        let mut s = shard(10);
        s.tensors.insert("actions".into(), (vec![9, 7], vec![0.0; 63]));
        let e = EpisodeLatents::from_shard(s, "ep").unwrap_err().to_string();
        assert!(e.contains("actions") && e.contains("ep"), "{e}");
    }

    #[test]
    fn batches_carry_the_normalized_video_and_a_wrong_width_is_refused() {
        let ep = EpisodeLatents::from_shard(shard(40), "e").unwrap();
        let g = ChunkGeometry { video_frames: 3, video_stride: 4, tactile_horizon: 4, action_horizon: 4, history: 6 };
        let norm = VideoNorm { mean: vec![1000.0, 2.0], std: vec![2.0, 4.0] };
        let ds = Stage2Dataset::new(vec![ep.clone()], g, 1).with_video_norm(norm).unwrap();
        let v = values(ds.batch(&[2], &backend::cpu()).video);
        // Channel 0 of frame 2 held 2000 (-> (2000 - 1000) / 2), channel 1 held 2002.
        assert_eq!((v[0], v[6]), (500.0, 500.0));
        let fitted = ds.fit_video_norm(&[0]).unwrap();
        assert_eq!(fitted.mean.len(), 2);
        let wrong = VideoNorm { mean: vec![0.0; 3], std: vec![1.0; 3] };
        let e = Stage2Dataset::new(vec![ep], g, 1).with_video_norm(wrong).unwrap_err().to_string();
        assert!(e.contains("3 means") && e.contains("2 latent channels"), "{e}");
    }

    #[test]
    fn proprio_augmentation_drops_motion_terms_and_adds_seeded_joint_noise() {
        use rand::SeedableRng;
        let device = backend::cpu();
        let proprio = Tensor::<1>::from_floats([1.0f32; 14].as_slice(), &device).reshape([1, 14]);
        let drop_all = ProprioAugment { joint_noise: 0.0, motion_dropout: 1.0 };
        let out = values(drop_all.apply(proprio.clone(), &mut rand_chacha::ChaCha8Rng::seed_from_u64(1)));
        assert_eq!(&out[..7], &[1.0; 7], "the joints are kept");
        assert_eq!(&out[7..], &[0.0; 7], "the displacement terms read as at rest");
        let noisy = ProprioAugment { joint_noise: 0.5, motion_dropout: 0.0 };
        let a = values(noisy.apply(proprio.clone(), &mut rand_chacha::ChaCha8Rng::seed_from_u64(2)));
        let b = values(noisy.apply(proprio.clone(), &mut rand_chacha::ChaCha8Rng::seed_from_u64(2)));
        assert_eq!(a, b, "the same generator gives the same corruption");
        assert!(a[..7].iter().all(|&x| x != 1.0) && a[7..] == [1.0; 7], "noise on the joints only: {a:?}");
        assert!(ProprioAugment::default().is_off());
        assert_eq!(
            values(ProprioAugment::default().apply(proprio, &mut rand_chacha::ChaCha8Rng::seed_from_u64(3))),
            [1.0; 14]
        );
    }

    #[test]
    fn a_dense_start_adds_every_opening_frame_once_and_keeps_the_order() {
        let eps = vec![
            EpisodeLatents::from_shard(shard(20), "a").unwrap(),
            EpisodeLatents::from_shard(shard(6), "b").unwrap(),
        ];
        let g = ChunkGeometry { video_frames: 3, video_stride: 4, tactile_horizon: 4, action_horizon: 4, history: 6 };
        let ds = Stage2Dataset::new(eps, g, 4).with_dense_start(9);
        let a: Vec<usize> = ds.samples.iter().filter(|s| s.0 == 0).map(|s| s.1).collect();
        assert_eq!(a, [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16]);
        let b: Vec<usize> = ds.samples.iter().filter(|s| s.0 == 1).map(|s| s.1).collect();
        assert_eq!(b, [0, 1, 2, 3, 4, 5], "a short episode: its frames only");
        assert!(ds.samples.windows(2).all(|w| w[0] < w[1]), "episode then frame order");
    }
}
