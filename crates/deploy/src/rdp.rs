//! The RDP baseline at deployment, slow-fast as RDP runs it:
//! - the **slow level** ([`RdpPolicy`], a [`ChunkPolicy`]): on each chunk request, the latent
//!   diffusion policy generates the tokenizer's latent from the cameras, joints and tactile signal
//!   of the observation steps `now - 2` and `now` (8 DDIM steps); the loop asks for one every
//!   `action_steps` (RDP: 16) ticks, and on the inference thread in real time;
//! - the **fast level** ([`RdpFast`], the chunk's [`FastLevel`]): on every control tick, on the
//!   control thread, the tokenizer's causal GRU decoder re-runs over the tactile frames from the
//!   window's start (3 frames before the chunk's observation, plus `latency_steps`) to the newest
//!   one, and its last output, decoded relative to the joints at the observation, is the command.
//!
//! The newest chunk replaces the running one (RDP's `'new'` ensemble), so RDP runs under the
//! loop's `sync` or `async` strategy; averaging or guiding chunks is refused.
//!
//! Inputs come from `policy::rdp`, the definitions training used.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use ::rdp::{LatentDiffusionPolicy, Tokenizer};
use burn::tensor::{Device, Tensor, TensorData};
use checkpoint::Checkpoint;
use policy::features::{TactileFeatures, camera_pair, normalized};
use policy::rdp::{EXTRA_KEY, RdpSpec, TOKENIZER_FILE, camera_images};
use rand::SeedableRng;
use saf::appearance::{AppearanceEncoder, PooledUnshuffle};
use tactile_io::payload::{Action, Observation};
use tactile_io::stats::{DatasetStats, Quantity};

use crate::DeployError;
use crate::control::{ChunkPolicy, ChunkRequest, FastLevel};
use crate::runtime::{Chunk, Sampler};

/// What the policy keeps of one observed frame.
#[derive(Clone, Debug)]
struct Frame {
    /// The range-normalized tactile signal.
    tactile: Vec<f32>,
    /// The normalized joints.
    joints: Vec<f32>,
    /// Both views `[3, H, W]` in `[-1, 1]`.
    images: [Vec<f32>; 2],
    /// Their height and width.
    image_hw: [usize; 2],
}

/// One observation's range-normalized tactile signal.
fn tactile(spec: &RdpSpec, stats: &DatasetStats, obs: &Observation) -> Result<Vec<f32>, DeployError> {
    let features = TactileFeatures::from_frame(&obs.tactile, stats)
        .map_err(|e| DeployError::Input { what: "tactile".into(), source: e.into() })?;
    spec.tactile(&features.flow, &features.wrench).map_err(input("tactile"))
}

/// An RDP policy checkpoint, loaded.
pub struct RdpPolicy {
    spec: Arc<RdpSpec>,
    stats: Arc<DatasetStats>,
    ldp: LatentDiffusionPolicy,
    tokenizer: Tokenizer,
    video: PooledUnshuffle,
    /// The newest observations, as many as a chunk reads; their inputs are computed when a
    /// chunk needs them (each tick's tactile signal is the fast level's to compute).
    frames: VecDeque<Observation>,
    /// The task one-hot of the episode's prompt (set by `reset`).
    task: Vec<f32>,
    device: Device,
    dir: PathBuf,
}

fn model_error(e: ::rdp::RdpError) -> DeployError {
    DeployError::Model(e.to_string())
}

fn input(what: &str) -> impl FnOnce(policy::rdp::RdpFeatureError) -> DeployError + '_ {
    move |e| DeployError::Input { what: what.into(), source: e.into() }
}

fn host(t: Tensor<3>, what: &'static str) -> Result<Vec<f32>, DeployError> {
    t.into_data().convert::<f32>().try_into_vec::<f32>().map_err(|source| DeployError::ReadBack { what, source })
}

/// Whether the checkpoint in `dir` (a run or checkpoint folder) is an RDP policy.
pub fn is_rdp(path: &Path) -> bool {
    let Ok(Some(dir)) = checkpoint::resolve(path) else { return false };
    Checkpoint::open(&dir).is_ok_and(|ck| ck.info.kind == "rdp")
}

impl RdpPolicy {
    /// Loads the RDP policy checkpoint `path` (a checkpoint, or a run folder's latest).
    pub fn load(path: &Path, device: &Device) -> Result<Self, DeployError> {
        let bad = |what: &Path, detail: String| DeployError::Checkpoint { path: what.to_path_buf(), detail };
        let (dir, ck) = crate::runtime::open_policy(path, "rdp", "an RDP policy is an rdp checkpoint")?;
        let info = dir.join(checkpoint::INFO_FILE);
        let v = ck.info.extra.get(EXTRA_KEY).cloned().ok_or_else(|| bad(&info, "no \"rdp\" spec".into()))?;
        let spec: RdpSpec = serde_json::from_value(v).map_err(|e| bad(&info, format!("the \"rdp\" spec: {e}")))?;
        let ldp = ck.load_weights(spec.ldp.init(device).map_err(model_error)?)?;
        let file = ck.file(TOKENIZER_FILE).ok_or_else(|| bad(&dir, format!("no files/{TOKENIZER_FILE}")))?;
        let tokenizer = checkpoint::load_weights_file(&file, spec.tokenizer.init(device).map_err(model_error)?)?;
        let video = PooledUnshuffle::new(spec.video_pool)
            .ok_or_else(|| bad(&info, format!("video pool {} (expected 1, 2 or 4)", spec.video_pool)))?;
        Ok(Self {
            stats: Arc::new(ck.stats.clone()),
            spec: Arc::new(spec),
            ldp,
            tokenizer,
            video,
            frames: VecDeque::new(),
            task: Vec::new(),
            device: device.clone(),
            dir,
        })
    }

    /// The spec it was trained with.
    pub fn spec(&self) -> &RdpSpec {
        &self.spec
    }

    /// The statistics its inputs and outputs are normalized with.
    pub fn stats(&self) -> &DatasetStats {
        &self.stats
    }

    /// The checkpoint folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// One observation's inputs.
    fn frame(&self, obs: &Observation) -> Result<Frame, DeployError> {
        let tactile = tactile(&self.spec, &self.stats, obs)?;
        let q = obs.joints.position();
        let joints = normalized(&self.stats, Quantity::Joints, &q)
            .map_err(|e| DeployError::Input { what: "joints".into(), source: e.into() })?;
        let mut pixels = Vec::new();
        let [h, w] = camera_pair(&obs.cameras.overhead, &obs.cameras.wrist, &mut pixels)
            .map_err(|e| DeployError::Input { what: "cameras".into(), source: e.into() })?;
        let [c, lh, lw] = self.spec.video_dims;
        if [h, w] != [lh * 16, lw * 16] {
            return Err(DeployError::Input {
                what: "cameras".into(),
                source: format!("a {h} x {w} px camera pair; the policy was trained on {} x {}", lh * 16, lw * 16)
                    .into(),
            });
        }
        let latent = self.video.encode(Tensor::<4>::from_data(TensorData::new(pixels, [1, 3, h, w]), &self.device));
        let latent = latent
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .map_err(|source| DeployError::ReadBack { what: "camera latent", source })?;
        let images = camera_images(&latent, [c, lh, lw], self.spec.video_pool).map_err(input("cameras"))?;
        let s = 16 / self.spec.video_pool;
        Ok(Frame { tactile, joints, images, image_hw: [lh * s, lw / 2 * s] })
    }

    /// The observation `lag` ticks before the newest, the oldest one standing in before the
    /// episode's start (the edge replication of training's windows).
    fn back(&self, lag: usize) -> &Observation {
        let n = self.frames.len();
        &self.frames[n - 1 - lag.min(n - 1)]
    }

    /// The slow level: the latent for the newest observation, as the tokenizer's code `[1, C]`.
    fn code(&self, seed: u64) -> Result<Tensor<2>, DeployError> {
        if self.task.len() != self.spec.prompts.len() {
            let source = "no task prompt: the policy is task-conditioned, reset it with the episode's prompt".into();
            return Err(DeployError::Input { what: "prompt".into(), source });
        }
        let lags = &self.spec.obs_lags;
        let to = lags.len();
        let frames: Vec<Frame> = lags.iter().map(|&lag| self.frame(self.back(lag))).collect::<Result<_, _>>()?;
        let [h, w] = frames.last().map_or([0, 0], |f| f.image_hw);
        let mut views: [Vec<f32>; 2] = [Vec::new(), Vec::new()];
        let mut low = Vec::new();
        for f in &frames {
            for (v, img) in views.iter_mut().zip(&f.images) {
                v.extend_from_slice(img);
            }
            low.extend(RdpSpec::low_dim(&f.joints, &f.tactile, &self.task));
        }
        let l = low.len() / to;
        let images: Vec<Tensor<5>> =
            views.into_iter().map(|v| Tensor::from_data(TensorData::new(v, [1, to, 3, h, w]), &self.device)).collect();
        let low = Tensor::<3>::from_data(TensorData::new(low, [1, to, l]), &self.device);
        let cond = self.ldp.condition(&images, low).map_err(model_error)?;
        let (ls, lc) = (self.spec.ldp.latent_steps, self.spec.ldp.latent_channels);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let noise = losses::flow::standard_normal_tensor(&mut rng, [1, ls, lc], &self.device);
        let z = self.spec.latent_range.invert_tensor(self.ldp.sample(noise, cond)).swap_dims(1, 2);
        Ok(self.tokenizer.code(z))
    }
}

impl ChunkPolicy for RdpPolicy {
    fn reset(&mut self, prompt: &str) -> Result<(), DeployError> {
        self.frames.clear();
        self.task = self.spec.task(prompt).map_err(input("prompt"))?;
        Ok(())
    }

    fn observe(&mut self, obs: &Observation) -> Result<(), DeployError> {
        self.frames.push_back(obs.clone());
        let keep = self.spec.lead + self.spec.latency_steps + 1 + self.spec.obs_lags.iter().copied().max().unwrap_or(0);
        while self.frames.len() > keep {
            self.frames.pop_front();
        }
        Ok(())
    }

    fn infer(&mut self, obs: &Observation, request: &ChunkRequest) -> Result<Chunk, DeployError> {
        let t = std::time::Instant::now();
        if self.frames.is_empty() {
            self.observe(obs)?;
        }
        let code = self.code(request.seed)?;
        // The window's tactile frames up to now: `lead + latency_steps` before it, replicated
        // before the episode's start.
        let before = self.spec.lead + self.spec.latency_steps;
        let tactile: Vec<Vec<f32>> =
            (0..=before).rev().map(|lag| tactile(&self.spec, &self.stats, self.back(lag))).collect::<Result<_, _>>()?;
        let fast = RdpFast {
            spec: Arc::clone(&self.spec),
            stats: Arc::clone(&self.stats),
            tokenizer: self.tokenizer.clone(),
            code: code.clone(),
            tactile,
            q0: self.back(0).joints.position(),
            device: self.device.clone(),
        };
        // The chunk as planned now: every row decoded with the newest tactile frame held (what
        // the loop falls back on; each tick's command comes from the fast level).
        let actions = fast.planned()?;
        Ok(Chunk {
            actions,
            prediction: None,
            sampler: Sampler::Rdp,
            compute_s: t.elapsed().as_secs_f64(),
            fast: Some(Box::new(fast)),
        })
    }

    fn fast_level(&self) -> bool {
        true
    }

    fn action_steps(&self) -> Option<usize> {
        Some(self.spec.action_steps)
    }
}

/// RDP's fast level for one chunk: the code, the window's tactile frames so far, the joints the
/// actions are relative to.
#[derive(Clone)]
pub struct RdpFast {
    spec: Arc<RdpSpec>,
    stats: Arc<DatasetStats>,
    tokenizer: Tokenizer,
    code: Tensor<2>,
    /// The window's tactile frames up to the newest, oldest first.
    tactile: Vec<Vec<f32>>,
    q0: [f32; 7],
    device: Device,
}

impl std::fmt::Debug for RdpFast {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RdpFast").field("frames", &self.tactile.len()).finish_non_exhaustive()
    }
}

impl RdpFast {
    /// The decoder's outputs over the frames held, as physical actions of rows `from..`.
    fn decode(&self, frames: &[Vec<f32>], from: usize) -> Result<Vec<Action>, DeployError> {
        let (k, d) = (frames.len(), self.spec.tokenizer.tactile_dim);
        let flat: Vec<f32> = frames.iter().flatten().copied().collect();
        let tactile = Tensor::<3>::from_data(TensorData::new(flat, [1, k, d]), &self.device);
        let mut out = host(self.tokenizer.decode(self.code.clone(), tactile), "rdp actions")?;
        let rows = &mut out[from * 7..];
        self.spec
            .actions
            .decode(&self.stats, rows, &self.q0)
            .map_err(|e| DeployError::Output { what: "rdp actions".into(), source: e.into() })?;
        rows.chunks(7)
            .map(|a| Action::new(a).map_err(|e| DeployError::Output { what: "rdp action".into(), source: e.into() }))
            .collect()
    }

    /// Every executable row decoded with the newest tactile frame held to the window's end.
    fn planned(&self) -> Result<Vec<Action>, DeployError> {
        let mut frames = self.tactile.clone();
        let last = frames.last().cloned().unwrap_or_default();
        frames.resize(self.spec.tokenizer.horizon, last);
        self.decode(&frames, self.spec.lead + self.spec.latency_steps)
    }
}

impl FastLevel for RdpFast {
    fn act(&mut self, index: usize, obs: &Observation) -> Result<Option<Action>, DeployError> {
        let Some(row) = self.spec.row(index) else { return Ok(None) };
        // The newest frame joins the window (a tick the loop skipped repeats the newest).
        if index > 0 && self.tactile.len() < row + 1 {
            let now = tactile(&self.spec, &self.stats, obs)?;
            while self.tactile.len() < row + 1 {
                self.tactile.push(now.clone());
            }
        }
        let frames = &self.tactile[..row + 1];
        Ok(self.decode(frames, row)?.pop())
    }

    fn box_clone(&self) -> Box<dyn FastLevel> {
        Box::new(self.clone())
    }
}
