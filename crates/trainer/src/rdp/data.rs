//! RDP's windows over the latent cache's episodes (RDP's `real_image_tactile_dataset`): a
//! 32-frame window from `lead` = 3 frames before "now", edge-replicated at both ends; the
//! tokenizer's action chunk (encoded relative to the joints at "now") and tactile signal over the
//! whole window; the slow policy's observation steps at `now - 2` and `now` (both views, the
//! normalized joints and the tactile signal). Inputs come from `policy::rdp`, the definitions the
//! runtime uses.

use burn::tensor::{Device, Tensor, TensorData};
use policy::ActionEncoding;
use policy::rdp::{RdpSpec, camera_images};
use tactile_io::stats::{DatasetStats, Quantity};

use crate::TrainError;
use crate::stage2::data::EpisodeLatents;

/// The window's alignment.
#[derive(Clone, Debug, PartialEq)]
pub struct Window {
    /// Frames before "now".
    pub lead: usize,
    /// Frames in the window.
    pub horizon: usize,
    /// Frames back of each observation step, oldest first.
    pub obs_lags: Vec<usize>,
}

/// One batch of windows.
#[derive(Clone, Debug)]
pub struct RdpBatch {
    /// Encoded action chunks `[B, T, 7]`.
    pub actions: Tensor<3>,
    /// Tactile signal `[B, T, D]`.
    pub tactile: Tensor<3>,
    /// Per camera `[B, To, 3, H, W]` in `[-1, 1]` (empty when not asked for).
    pub images: Vec<Tensor<5>>,
    /// Low-dimensional keys `[B, To, L]` (a zero-width tensor when not asked for).
    pub low_dim: Tensor<3>,
}

impl RdpBatch {
    /// Windows `rows` (a data-parallel shard).
    pub fn rows(&self, rows: std::ops::Range<usize>) -> Self {
        let (s, n) = (rows.start, rows.len());
        Self {
            actions: self.actions.clone().narrow(0, s, n),
            tactile: self.tactile.clone().narrow(0, s, n),
            images: self.images.iter().map(|i| i.clone().narrow(0, s, n)).collect(),
            low_dim: self.low_dim.clone().narrow(0, s, n),
        }
    }

    /// Windows in the batch.
    pub fn len(&self) -> usize {
        self.actions.dims()[0]
    }

    /// Whether the batch is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The windows of a set of cached episodes.
pub struct RdpDataset {
    episodes: Vec<EpisodeLatents>,
    /// `(episode, now)` of every window.
    pub samples: Vec<(usize, usize)>,
    /// Per episode, the range-normalized tactile signal `[n * D]` (set by [`RdpDataset::with_inputs`]).
    tactile: Vec<Vec<f32>>,
    tactile_dim: usize,
    /// Per episode, the task one-hot of its prompt (set with the tactile signal).
    task: Vec<Vec<f32>>,
    /// The slow policy's low-dimensional width (`RdpSpec::low_dim_width`, set with the tasks).
    low_dim_width: usize,
    /// Per episode, the physical joints and actions `[n * 7]` (the relative encodings read them).
    physical: Vec<(Vec<f32>, Vec<f32>)>,
    stats: DatasetStats,
    actions: ActionEncoding,
    window: Window,
    video_pool: usize,
}

impl RdpDataset {
    /// Windows whose "now" is every `stride`-th frame of each episode.
    pub fn new(
        episodes: Vec<EpisodeLatents>,
        stats: &DatasetStats,
        window: Window,
        stride: usize,
        video_pool: usize,
    ) -> Result<Self, TrainError> {
        let samples = episodes
            .iter()
            .enumerate()
            .flat_map(|(e, ep)| (0..ep.n).step_by(stride.max(1)).map(move |t| (e, t)))
            .collect();
        let mut physical = Vec::with_capacity(episodes.len());
        for ep in &episodes {
            if ep.frame_video(0).is_none() {
                return Err(TrainError::Data {
                    what: "rdp data".into(),
                    detail: "the latent cache holds a causal video encoder's clips; RDP reads per-frame images (model.video_encoder = pixel_unshuffle)".into(),
                });
            }
            let mut j: Vec<f32> = (0..ep.n).flat_map(|t| ep.joints_at(t).to_vec()).collect();
            let mut a: Vec<f32> = (0..ep.n).flat_map(|t| ep.action_at(t).to_vec()).collect();
            stats.denormalize(Quantity::Joints, &mut j).map_err(crate::caused("rdp data: joints"))?;
            stats.denormalize(Quantity::Actions, &mut a).map_err(crate::caused("rdp data: actions"))?;
            physical.push((j, a));
        }
        Ok(Self {
            episodes,
            samples,
            tactile: Vec::new(),
            tactile_dim: 0,
            task: Vec::new(),
            low_dim_width: 0,
            physical,
            stats: stats.clone(),
            actions: ActionEncoding::Absolute,
            window,
            video_pool,
        })
    }

    /// The episodes.
    pub fn episodes(&self) -> &[EpisodeLatents] {
        &self.episodes
    }

    /// The windows of `episodes`.
    pub fn samples_of(&self, episodes: &[usize]) -> Vec<usize> {
        (0..self.samples.len()).filter(|&i| episodes.contains(&self.samples[i].0)).collect()
    }

    /// Physical action offsets from the joints at "now" of the windows `indices`, for fitting a
    /// relative encoding.
    pub fn action_offsets(&self, indices: &[usize]) -> Vec<[f32; 7]> {
        let mut out = Vec::new();
        for &i in indices {
            let (e, now) = self.samples[i];
            let (j, a) = &self.physical[e];
            for f in self.frames(e, now) {
                out.push(std::array::from_fn(|k| a[f * 7 + k] - j[now * 7 + k]));
            }
        }
        out
    }

    /// Uses `actions` for the chunks.
    pub fn with_actions(mut self, actions: ActionEncoding) -> Self {
        self.actions = actions;
        self
    }

    /// Uses the task conditioning `spec` defines (its prompts).
    pub fn set_tasks(&mut self, spec: &RdpSpec) -> Result<(), TrainError> {
        let bad = |e: policy::rdp::RdpFeatureError| TrainError::Data { what: "rdp task".into(), detail: e.to_string() };
        self.task = self.episodes.iter().map(|ep| spec.task(&ep.prompt).map_err(bad)).collect::<Result<_, _>>()?;
        self.low_dim_width = spec.low_dim_width();
        Ok(())
    }

    /// Uses the tactile signal `spec` defines (its PCA and range normalizer fitted) and its task
    /// conditioning.
    pub fn with_inputs(mut self, spec: &RdpSpec) -> Result<Self, TrainError> {
        let bad =
            |e: policy::rdp::RdpFeatureError| TrainError::Data { what: "rdp tactile".into(), detail: e.to_string() };
        self.set_tasks(spec)?;
        self.tactile = self
            .episodes
            .iter()
            .map(|ep| -> Result<Vec<f32>, TrainError> {
                let mut out = Vec::new();
                for t in 0..ep.n {
                    out.extend(spec.tactile(ep.flow_at(t), ep.wrench_at(t)).map_err(bad)?);
                }
                Ok(out)
            })
            .collect::<Result<_, _>>()?;
        self.tactile_dim = spec.tokenizer.tactile_dim;
        Ok(self)
    }

    /// The window's frames of episode `e` around `now`, edge-replicated.
    fn frames(&self, e: usize, now: usize) -> impl Iterator<Item = usize> + '_ {
        let n = self.episodes[e].n as isize;
        let start = now as isize - self.window.lead as isize;
        (0..self.window.horizon as isize).map(move |k| (start + k).clamp(0, n - 1) as usize)
    }

    /// The windows `indices` as tensors; `observations`: with the slow policy's inputs. Errors
    /// name the episode whose cached rows do not fit the window (a cache changed under the run).
    pub fn batch(&self, indices: &[usize], observations: bool, device: &Device) -> Result<RdpBatch, TrainError> {
        let (b, h, d) = (indices.len(), self.window.horizon, self.tactile_dim);
        let (mut actions, mut tactile) = (Vec::with_capacity(b * h * 7), Vec::with_capacity(b * h * d));
        let to = self.window.obs_lags.len();
        let mut views: [Vec<f32>; 2] = [Vec::new(), Vec::new()];
        let mut low_dim = Vec::new();
        let mut image_hw = [0usize; 2];
        for &i in indices {
            let (e, now) = self.samples[i];
            let ep = &self.episodes[e];
            let (j, a) = &self.physical[e];
            let mut chunk: Vec<f32> = self.frames(e, now).flat_map(|f| a[f * 7..(f + 1) * 7].to_vec()).collect();
            let bad = |detail: String| TrainError::Data { what: format!("rdp window {i} (episode {e})"), detail };
            self.actions
                .encode(&self.stats, &mut chunk, &j[now * 7..(now + 1) * 7])
                .map_err(|err| bad(format!("its action chunk: {err}")))?;
            actions.extend(chunk);
            for f in self.frames(e, now) {
                tactile.extend_from_slice(&self.tactile[e][f * d..(f + 1) * d]);
            }
            if !observations {
                continue;
            }
            for &lag in &self.window.obs_lags {
                let f = now.saturating_sub(lag);
                let video = ep.frame_video(f).ok_or_else(|| bad(format!("no video latent for frame {f}")))?;
                let [c, hh, w2] = ep.video_dims;
                let imgs = camera_images(video, [c, hh, w2], self.video_pool)
                    .map_err(|err| bad(format!("frame {f}'s camera latent: {err}")))?;
                let s = 16 / self.video_pool;
                image_hw = [hh * s, w2 / 2 * s];
                for (v, img) in views.iter_mut().zip(imgs) {
                    v.extend(img);
                }
                low_dim.extend(RdpSpec::low_dim(ep.joints_at(f), &self.tactile[e][f * d..(f + 1) * d], &self.task[e]));
            }
        }
        let [ih, iw] = image_hw;
        let images = match observations {
            true => {
                views.into_iter().map(|v| Tensor::from_data(TensorData::new(v, [b, to, 3, ih, iw]), device)).collect()
            }
            false => Vec::new(),
        };
        let l = if observations { self.low_dim_width } else { 0 };
        if low_dim.len() != b * l * if observations { to } else { 0 } {
            return Err(TrainError::Data {
                what: "rdp data".into(),
                detail: "observations asked for before the inputs were set (RdpDataset::with_inputs)".into(),
            });
        }
        Ok(RdpBatch {
            actions: Tensor::from_data(TensorData::new(actions, [b, h, 7]), device),
            tactile: Tensor::from_data(TensorData::new(tactile, [b, h, d]), device),
            images,
            low_dim: Tensor::from_data(TensorData::new(low_dim, [b, if observations { to } else { 0 }, l]), device),
        })
    }

    /// Per pad, the tangential flow of every `every`-th frame of `episodes` (the PCA's rows).
    pub fn flow_rows(&self, episodes: &[usize], every: usize) -> Result<[Vec<Vec<f32>>; 2], TrainError> {
        let mut rows: [Vec<Vec<f32>>; 2] = [Vec::new(), Vec::new()];
        for &e in episodes {
            let ep = &self.episodes[e];
            for t in (0..ep.n).step_by(every.max(1)) {
                let pads = policy::rdp::tangential_flow(ep.flow_at(t)).map_err(|err| TrainError::Data {
                    what: format!("rdp episode {e}, frame {t}"),
                    detail: format!("its flow field: {err}"),
                })?;
                for (r, p) in rows.iter_mut().zip(pads) {
                    r.push(p);
                }
            }
        }
        Ok(rows)
    }

    /// The raw (not range-normalized) tactile signal of every frame of `episodes`.
    pub fn raw_tactile_rows(&self, spec: &RdpSpec, episodes: &[usize]) -> Result<Vec<Vec<f32>>, TrainError> {
        let mut rows = Vec::new();
        for &e in episodes {
            let ep = &self.episodes[e];
            for t in 0..ep.n {
                rows.push(
                    policy::rdp::raw_tactile(spec.tactile_input, &spec.pca, ep.flow_at(t), ep.wrench_at(t))
                        .map_err(|e| TrainError::Data { what: "rdp tactile".into(), detail: e.to_string() })?,
                );
            }
        }
        Ok(rows)
    }
}
