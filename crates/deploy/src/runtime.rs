//! [`PolicyRuntime`]: a trained policy on the robot computer. It loads a Stage 2 checkpoint and
//! the frozen Stage 1 checkpoint it names (weights, config, statistics), keeps the rolling
//! tactile history, and turns the current observation into an action chunk: with the
//! action-only fast path where the variant allows it (FastWAM's action-only inference), with the joint sampler where it
//! does not, and with the joint sampler plus `R_tac` when predicted tactile futures are asked for.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::tensor::{Device, Tensor, TensorData};
use checkpoint::Checkpoint;
use losses::flow::{FlowMatching, Schedule, standard_normal_tensor};
use mot_generator::model::{JointInput, Mixing};
use mot_generator::sampler::{ActionQuery, sample_actions_steered, sample_joint_steered};
use mot_generator::text::TextEncoder;
use policy::features::{TactileFeatures, camera_pair, saf_input};
use policy::spec::STAGE1_WEIGHTS_FILE;
use policy::{ChunkGeometry, PolicySpec, Stage2Model, Stage2Variant};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use saf::appearance::{Appearance, AppearanceEncoder, VideoEncoder};
use saf::network::{SafDecoder, SafEncoder};
use tactile_io::payload::{Action, N_JOINTS, Observation, Timestamp};
use tactile_io::stats::{DatasetStats, Quantity};

use crate::DeployError;
use crate::rtc::ChunkGuide;

/// Which sampler produced a chunk.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Sampler {
    /// The action-only fast path.
    Fast,
    /// All streams denoised together.
    Joint,
    /// RDP's latent diffusion policy (its actions come from the fast level each tick).
    Rdp,
}

/// Knobs of the runtime.
#[derive(Clone, Debug, PartialEq)]
pub struct RuntimeOptions {
    /// Flow-matching steps per chunk (20, FastWAM's default).
    pub n_steps: usize,
    /// Also predict the tactile future (joint sampling + `R_tac`) with every chunk.
    pub predict_tactile: bool,
    /// Chunks sampled from independent noise and averaged into the one returned (1: a single
    /// sample, the paper): `infer(obs, seed)` returns the mean of the single-sample chunks of
    /// seeds `seed..seed + samples`, run as one batch. More approaches the conditional mean
    /// chunk. The fast sampler only; joint sampling always draws one.
    pub samples: usize,
    /// Load the trained weights a checkpoint carries beside their moving average
    /// (`policy::spec::RAW_WEIGHTS_FILE`, written when training with `train.ema_decay`) instead
    /// of its main weights, the average: to compare the two. An error for a checkpoint without
    /// them.
    pub trained_weights: bool,
}

impl Default for RuntimeOptions {
    fn default() -> Self {
        Self { n_steps: 20, predict_tactile: false, samples: 1, trained_weights: false }
    }
}

/// The checkpoint `path` names (a checkpoint folder, or a run folder's latest), refused unless
/// it is of `kind` (`expected` says what a policy is, in the error).
pub(crate) fn open_policy(path: &Path, kind: &str, expected: &str) -> Result<(PathBuf, Checkpoint), DeployError> {
    let bad = |what: &Path, detail: String| DeployError::Checkpoint { path: what.to_path_buf(), detail };
    let dir = checkpoint::resolve(path)?
        .ok_or_else(|| bad(path, "neither a checkpoint folder nor a run folder with checkpoints".into()))?;
    let ck = Checkpoint::open(&dir)?;
    if ck.info.kind != kind {
        return Err(bad(&dir, format!("a {:?} checkpoint; {expected}", ck.info.kind)));
    }
    Ok((dir, ck))
}

/// The decoded tactile future of one chunk.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct TactilePrediction {
    /// Predicted `|F_resultant|` per future step `T1..TH`, left and right pad, N.
    pub force_n: Vec<[f32; 2]>,
    /// Contact probability of the history head's first event (stable contact now), when the
    /// variant has the head.
    pub contact_prob: Option<f32>,
}

/// One inference call's result.
#[derive(Clone, Debug)]
pub struct Chunk {
    /// Joint targets for the ticks from the observation on, `a_t0 .. a_t0+H-1`.
    pub actions: Vec<Action>,
    /// The tactile future, when asked for.
    pub prediction: Option<TactilePrediction>,
    /// The sampler used for the actions.
    pub sampler: Sampler,
    /// Wall time of the call, s.
    pub compute_s: f64,
    /// A slow-fast policy's fast level (RDP), which computes each tick's action from the newest
    /// observation in place of `actions`; `None` for the chunk policies that plan every action.
    pub fast: Option<Box<dyn crate::control::FastLevel>>,
}

/// The network inputs of one observation, as host values (see [`PolicyRuntime::anchor_inputs`]).
#[derive(Clone, Debug, PartialEq)]
pub struct AnchorInputs {
    /// The video anchor `[C, h, w]`, row-major, as the generator reads it (normalized with the
    /// spec's `VideoNorm`).
    pub video: Vec<f32>,
    /// Its shape.
    pub video_dims: [usize; 3],
    /// `z_tac` of the current frame.
    pub tactile: Vec<f32>,
    /// The proprio input (the normalized joints, then the policy's displacement terms).
    pub proprio: Vec<f32>,
    /// The history window's latents, oldest first, `[W * z_dim]`.
    pub history: Vec<f32>,
}

struct HistoryEntry {
    time: Timestamp,
    joints: [f32; N_JOINTS],
    features: TactileFeatures,
    z: Option<Vec<f32>>,
}

/// A loaded policy.
pub struct PolicyRuntime {
    spec: PolicySpec,
    variant: Stage2Variant,
    checkpoint: PathBuf,
    device: Device,
    model: Stage2Model,
    encoder: SafEncoder,
    decoder: SafDecoder,
    appearance: Appearance,
    /// The camera pair's encoder (`PolicySpec::video_encoder`, `PolicySpec::video_pool`).
    video_encoder: VideoEncoder,
    stats: DatasetStats,
    geometry: ChunkGeometry,
    schedule: Schedule,
    options: RuntimeOptions,
    history: VecDeque<HistoryEntry>,
    context: Option<Tensor<3>>,
}

/// The values of `t` on the host, or an error naming `what` (never an empty stand-in).
fn host<const D: usize>(t: Tensor<D>, what: &'static str) -> Result<Vec<f32>, DeployError> {
    t.into_data().convert::<f32>().try_into_vec::<f32>().map_err(|source| DeployError::ReadBack { what, source })
}

/// A failure turning a network output into robot units, with its cause.
fn output(what: impl Into<String>) -> impl FnOnce(Box<dyn std::error::Error + Send + Sync>) -> DeployError {
    let what = what.into();
    move |source| DeployError::Output { what, source }
}

/// The frozen Stage 1 weights of the policy at `dir`: the copy the checkpoint carries, or (in
/// checkpoints written before they carried it) the Stage 1 checkpoint it names. Either must hash
/// to what the policy was trained against.
fn stage1_weights(dir: &Path, ck: &Checkpoint, spec: &PolicySpec) -> Result<PathBuf, DeployError> {
    let s1_weights = match ck.file(STAGE1_WEIGHTS_FILE) {
        Some(file) => file,
        None => {
            let s1_path = PathBuf::from(&spec.stage1_checkpoint);
            Checkpoint::open(&s1_path).map_err(|source| DeployError::LegacyStage1 {
                path: dir.to_path_buf(),
                stage1: s1_path.clone(),
                source: Box::new(source),
            })?;
            s1_path.join(checkpoint::WEIGHTS_FILE)
        }
    };
    // One check for either source: the weights file's own hash.
    let bytes = std::fs::read(&s1_weights).map_err(|source| DeployError::Read { path: s1_weights.clone(), source })?;
    let hash = format!("{:016x}", checkpoint::fnv64(&bytes));
    if hash != spec.stage1_weights_fnv64 {
        let detail = format!(
            "weights hash {hash} differs from {} that the policy was trained against",
            spec.stage1_weights_fnv64
        );
        return Err(DeployError::Checkpoint { path: s1_weights, detail });
    }
    Ok(s1_weights)
}

impl PolicyRuntime {
    /// Loads the Stage 2 checkpoint at `path` (a checkpoint folder, or a run folder: its latest)
    /// with the frozen Stage 1 weights it carries (or, for checkpoints written before they
    /// carried them, the Stage 1 checkpoint it names), which must have the recorded hash.
    pub fn load(path: &Path, device: &Device, options: RuntimeOptions) -> Result<Self, DeployError> {
        let bad = |what: &Path, detail: String| DeployError::Checkpoint { path: what.to_path_buf(), detail };
        let (dir, ck) = open_policy(path, "stage2", "a policy is a stage2 checkpoint")?;
        let info = dir.join(checkpoint::INFO_FILE);
        let spec_err = |source| DeployError::Spec { path: info.clone(), source };
        let spec = PolicySpec::from_extra(&ck.info.extra).map_err(spec_err)?;
        let variant: Stage2Variant =
            spec.variant.parse().map_err(|source| DeployError::Variant { path: info.clone(), source })?;
        let mot = spec.mot_config().map_err(spec_err)?;
        // The frozen encoders' weights travel in the checkpoint where they have any (the Wan2.2
        // VAE: `files/video_encoder.safetensors` for the cameras, `files/appearance.safetensors`
        // for the tactile appearance branch Stage 1 was trained with).
        let attached = |name: &str| -> Result<(Option<Vec<u8>>, PathBuf), DeployError> {
            let bytes = match ck.file(name) {
                Some(p) => Some(std::fs::read(&p).map_err(|source| DeployError::Read { path: p.clone(), source })?),
                None => None,
            };
            Ok((bytes, dir.join(checkpoint::FILES_DIR).join(name)))
        };
        let (video_bytes, video_name) = attached(policy::spec::VIDEO_ENCODER_FILE)?;
        let video_encoder = spec
            .build_video_encoder(video_bytes.as_deref(), &video_name.display().to_string(), device)
            .map_err(spec_err)?;
        let (appearance_bytes, appearance_name) = attached(policy::spec::APPEARANCE_FILE)?;
        let appearance = Appearance::build(
            &spec.appearance,
            appearance_bytes.as_deref(),
            &appearance_name.display().to_string(),
            device,
        )
        .map_err(|e| bad(&appearance_name, e.to_string()))?;
        let s1_weights = stage1_weights(&dir, &ck, &spec)?;
        let geometry = spec.geometry;
        spec.validate().map_err(spec_err)?;
        let norm = &spec.video_norm;
        let channels = spec.video_latent.map(|[c, _, _]| c);
        if !norm.is_identity() && (norm.std.len() != norm.mean.len() || channels.is_some_and(|c| c != norm.mean.len()))
        {
            return Err(bad(
                &dir.join(checkpoint::INFO_FILE),
                format!(
                    "video_norm has {} means and {} stds for a {:?}-channel video latent",
                    norm.mean.len(),
                    norm.std.len(),
                    channels
                ),
            ));
        }
        // Widths the spec records against the weights' shapes: a mismatch names both.
        let saf = checkpoint::load_weights_file(&s1_weights, spec.saf.config().init_autoencoder(device)).map_err(
            |e| match e {
                checkpoint::CheckpointError::Mismatch { path, detail } => bad(
                    &path,
                    format!(
                        "the frozen Stage 1 weights do not have the widths the policy records ({:?}): {detail}",
                        spec.saf
                    ),
                ),
                other => other.into(),
            },
        )?;
        let fresh = Stage2Model::new(mot, variant, spec.text_len, device);
        let model = match options.trained_weights {
            false => ck.load_weights(fresh)?,
            true => {
                let raw = ck.file(policy::spec::RAW_WEIGHTS_FILE).ok_or_else(|| {
                    bad(
                        &dir,
                        format!(
                            "no trained weights beside the main ones (files/{}): it was not trained with \
                             train.ema_decay, so its main weights are the trained ones",
                            policy::spec::RAW_WEIGHTS_FILE
                        ),
                    )
                })?;
                checkpoint::load_weights_file(&raw, fresh)?
            }
        };
        Ok(Self {
            variant,
            checkpoint: dir,
            device: device.clone(),
            model,
            encoder: saf.encoder,
            decoder: saf.decoder,
            appearance,
            video_encoder,
            stats: ck.stats,
            geometry,
            schedule: FlowMatching::default().inference_schedule(options.n_steps.max(1)),
            options,
            history: VecDeque::new(),
            context: None,
            spec,
        })
    }

    /// The variant.
    pub fn variant(&self) -> Stage2Variant {
        self.variant
    }

    /// The spec the checkpoint carries.
    pub fn spec(&self) -> &PolicySpec {
        &self.spec
    }

    /// The checkpoint folder loaded.
    pub fn checkpoint(&self) -> &Path {
        &self.checkpoint
    }

    /// The statistics the policy normalizes with.
    pub fn stats(&self) -> &DatasetStats {
        &self.stats
    }

    /// The sampler that produces actions: the fast path where actions read only the anchors.
    pub fn sampler(&self) -> Sampler {
        if self.variant.fast_path() && !self.options.predict_tactile { Sampler::Fast } else { Sampler::Joint }
    }

    /// Starts an episode with `prompt`: clears the history, embeds the prompt once.
    pub fn reset(&mut self, prompt: &str) -> Result<(), DeployError> {
        self.history.clear();
        let ctx = self
            .model
            .text
            .encode(&[prompt], &self.device)
            .map_err(|e| DeployError::Input { what: "prompt".into(), source: e.into() })?;
        self.context = Some(ctx);
        Ok(())
    }

    /// Adds `obs`'s tactile frame to the rolling history (call once per control tick).
    pub fn observe(&mut self, obs: &Observation) -> Result<(), DeployError> {
        if self.history.back().is_some_and(|h| h.time >= obs.time) {
            return Err(DeployError::Input {
                what: format!("observation at {} s", obs.time.secs()),
                source: "not later than the last one observed".into(),
            });
        }
        let features = TactileFeatures::from_frame(&obs.tactile, &self.stats)
            .map_err(|e| DeployError::Input { what: "tactile frame".into(), source: e.into() })?;
        self.history.push_back(HistoryEntry { time: obs.time, joints: obs.joints.position(), features, z: None });
        while self.history.len() > self.geometry.history {
            self.history.pop_front();
        }
        Ok(())
    }

    /// Encodes the history entries `from..` that have no latent yet, in one batch.
    fn encode_history(&mut self, from: usize) -> Result<(), DeployError> {
        let missing: Vec<usize> = (from..self.history.len()).filter(|&i| self.history[i].z.is_none()).collect();
        if missing.is_empty() {
            return Ok(());
        }
        let feats: Vec<&TactileFeatures> = missing.iter().map(|&i| &self.history[i].features).collect();
        let z = host(self.encoder.forward(&self.appearance, saf_input(&feats, &self.device)), "the tactile latents")?;
        let d = self.spec.saf.latent_dim;
        if z.len() != missing.len() * d {
            return Err(DeployError::Model(format!(
                "E_SAF gave {} values for {} frames of {d}-wide latents",
                z.len(),
                missing.len()
            )));
        }
        for (k, &i) in missing.iter().enumerate() {
            self.history[i].z = Some(z[k * d..(k + 1) * d].to_vec());
        }
        Ok(())
    }

    /// The encoded latent of history entry `i`; an entry not encoded yet is an error (it would
    /// otherwise become an empty input).
    fn latent(&self, i: usize) -> Result<&[f32], DeployError> {
        let entry = self.history.get(i).ok_or_else(|| {
            DeployError::Model(format!("no tactile frame at history entry {i} of {}", self.history.len()))
        })?;
        entry.z.as_deref().ok_or_else(|| {
            DeployError::Model(format!("the tactile frame at {:?} (history entry {i}) has no latent", entry.time))
        })
    }

    /// The action chunk for `obs` (observed first if it is not the history's newest frame);
    /// `seed` fixes the sampler's initial noise.
    pub fn infer(&mut self, obs: &Observation, seed: u64) -> Result<Chunk, DeployError> {
        self.infer_guided(obs, seed, None)
    }

    /// [`PolicyRuntime::infer`] with real-time chunking's guidance (`guide`, [`crate::rtc`]):
    /// every Euler step of the actions, in either sampler, steps with the guided velocity
    /// toward the running chunk's unexecuted actions (normalized as the sampler's actions,
    /// relative to `obs`'s joints where the encoding is), and the returned chunk's first
    /// `guide.frozen` actions are the running chunk's own: they execute before this chunk can,
    /// whatever the sampler made of them. A guide with `max_guidance` 0 samples exactly what
    /// the unguided call does, then freezes the prefix.
    pub fn infer_guided(
        &mut self,
        obs: &Observation,
        seed: u64,
        guide: Option<&ChunkGuide>,
    ) -> Result<Chunk, DeployError> {
        let started = Instant::now();
        if self.history.back().is_none_or(|h| h.time != obs.time) {
            self.observe(obs)?;
        }
        let context = match &self.context {
            Some(c) => c.clone(),
            None => {
                return Err(DeployError::Input { what: "policy".into(), source: "call reset(prompt) first".into() });
            }
        };
        let g = self.geometry;
        let device = self.device.clone();
        let d = &device;
        // Anchors: the video latent of the camera pair, z_tac of the current frame, the joints.
        let v0 = self.video_anchor(obs)?;
        let [_, c, lh, lw] = v0.dims();
        let video0: Tensor<5> = v0.reshape([1, c, 1, lh, lw]);
        let sampler = self.sampler();
        let needs_history = sampler == Sampler::Joint && self.variant.uses_history();
        let last = self.history.len() - 1;
        self.encode_history(if needs_history { 0 } else { last })?;
        let z_dim = self.spec.saf.latent_dim;
        let z0 = self.latent(last)?.to_vec();
        let tactile0 = Tensor::<1>::from_floats(z0.as_slice(), d).reshape([1, 1, z_dim]);
        let q = self.proprio(obs)?;
        let proprio = Tensor::<1>::from_floats(q.as_slice(), d).reshape([1, q.len()]);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let ha = g.action_horizon;
        let noise = standard_normal_tensor(&mut rng, [1, ha, N_JOINTS], d);
        let extra = self.options.samples.max(1) - 1;
        let mixing = Mixing::new(self.variant.mask());
        let has_tactile = self.variant.has_tactile();
        // RTC: the target Y (normalized, zero-padded to the horizon), the mask W and beta.
        let guidance = match guide {
            Some(g) if g.config.max_guidance > 0.0 => Some(self.guidance_target(g, obs, ha)?),
            _ => None,
        };
        let sigmas = self.schedule.sigmas.clone();
        let mut steer_failed: Option<DeployError> = None;
        let mut steer = |k: usize, x: &Tensor<3>, v: Tensor<3>| -> Tensor<3> {
            let Some((target, weights, beta)) = &guidance else { return v };
            let dims = v.dims();
            match (host(x.clone(), "a sampler state"), host(v.clone(), "a sampler velocity")) {
                (Ok(xh), Ok(vh)) => {
                    let g = crate::rtc::guided_velocity(&xh, &vh, target, weights, sigmas[k], *beta);
                    Tensor::<1>::from_floats(g.as_slice(), d).reshape(dims)
                }
                (Err(e), _) | (_, Err(e)) => {
                    steer_failed.get_or_insert(e);
                    v
                }
            }
        };

        let (action, prediction) = match sampler {
            Sampler::Fast => {
                // Sample j draws its noise as a single-sample chunk of seed `seed + j` would, so
                // the average is the mean of those chunks.
                let k = 1 + extra;
                let mut noises = vec![noise];
                for j in 1..k as u64 {
                    noises.push(standard_normal_tensor(
                        &mut ChaCha8Rng::seed_from_u64(seed.wrapping_add(j)),
                        [1, ha, N_JOINTS],
                        d,
                    ));
                }
                let query = ActionQuery {
                    video0: repeat_batch(video0, k),
                    tactile0: has_tactile.then(|| repeat_batch(tactile0, k)),
                    noise: Tensor::cat(noises, 0),
                    context: repeat_batch(context, k),
                    proprio: repeat_batch(proprio, k),
                };
                let a = sample_actions_steered(&self.model.mot, query, &self.schedule, mixing, &mut steer)?;
                (a.mean_dim(0), None)
            }
            // `PolicyRuntime::sampler` picks the fast path or this; `Rdp` is another policy's.
            Sampler::Joint | Sampler::Rdp => {
                let vf = g.video_frames - 1;
                let video_noise = standard_normal_tensor(&mut rng, [1, c, vf, lh, lw], d);
                let tactile = has_tactile.then(|| {
                    let n = standard_normal_tensor(&mut rng, [1, g.tactile_horizon, z_dim], d);
                    Tensor::cat(vec![tactile0.clone(), n], 1)
                });
                let (c_tac, contact_prob) = if needs_history { self.history_condition()? } else { (None, None) };
                let start = JointInput {
                    video: Tensor::cat(vec![video0, video_noise], 2),
                    video_t: vec![0.0],
                    tactile,
                    tactile_t: vec![0.0],
                    action: noise,
                    action_t: vec![0.0],
                    context,
                    proprio,
                    history: c_tac,
                };
                let out = sample_joint_steered(&self.model.mot, start, &self.schedule, mixing, &mut steer)?;
                let prediction = match (&out.tactile, self.options.predict_tactile) {
                    (Some(t), true) => Some(self.decode_future(t.clone(), contact_prob)?),
                    _ => None,
                };
                (out.action, prediction)
            }
        };
        if let Some(e) = steer_failed {
            return Err(e);
        }
        let actions = self.physical_actions(action, obs, guide)?;
        Ok(Chunk { actions, prediction, sampler, compute_s: started.elapsed().as_secs_f64(), fast: None })
    }

    /// The history encoder's conditioning `c_tac` over the newest window and its contact
    /// probability (none for a variant without the encoder).
    fn history_condition(&self) -> Result<(Option<Tensor<2>>, Option<f32>), DeployError> {
        let Some(enc) = &self.model.history else { return Ok((None, None)) };
        let window = self.history_window()?;
        let z_dim = self.spec.saf.latent_dim;
        let x = Tensor::<1>::from_floats(window.as_slice(), &self.device).reshape([1, self.geometry.history, z_dim]);
        let out = enc.forward(x);
        let p = host(burn::tensor::activation::sigmoid(out.contact_logits), "the contact probability")?;
        Ok((Some(out.c_tac), p.first().copied()))
    }

    /// The sampled chunk `[1, H, 7]` as physical actions (decoded relative to `obs`'s joints
    /// where the encoding is), its first `guide.frozen` replaced by the running chunk's own.
    fn physical_actions(
        &self,
        action: Tensor<3>,
        obs: &Observation,
        guide: Option<&ChunkGuide>,
    ) -> Result<Vec<Action>, DeployError> {
        let mut values = host(action, "the action chunk")?;
        self.spec
            .actions
            .decode(&self.stats, &mut values, &obs.joints.position())
            .map_err(|e| output("decoding the action chunk")(e.into()))?;
        let mut actions = values
            .chunks(N_JOINTS)
            .enumerate()
            .map(|(i, a)| Action::new(a).map_err(|e| output(format!("action {i} of the chunk"))(e.into())))
            .collect::<Result<Vec<_>, _>>()?;
        if let Some(g) = guide {
            let n = g.frozen.min(g.prefix.len()).min(actions.len());
            actions[..n].copy_from_slice(&g.prefix[..n]);
        }
        Ok(actions)
    }

    /// RTC's target for a chunk of `horizon` actions: the guide's prefix encoded as the
    /// sampler's actions are (relative to `obs`'s joints where the encoding is), zero-padded;
    /// the mask; the weight clip.
    fn guidance_target(
        &self,
        guide: &ChunkGuide,
        obs: &Observation,
        horizon: usize,
    ) -> Result<(Vec<f32>, Vec<f32>, f32), DeployError> {
        let n = guide.prefix.len().min(horizon);
        let mut target: Vec<f32> = guide.prefix[..n].iter().flat_map(|a| a.target()).collect();
        self.spec
            .actions
            .encode(&self.stats, &mut target, &obs.joints.position())
            .map_err(|e| DeployError::Input { what: "the RTC prefix".into(), source: e.into() })?;
        target.resize(horizon * N_JOINTS, 0.0);
        Ok((target, guide.weights(horizon), guide.config.max_guidance))
    }

    /// The video anchor: the appearance encoder's latent of the camera pair, `[1, C, h, w]`,
    /// checked against the latent size the policy was trained on, then normalized with the
    /// spec's `VideoNorm` as the trainer normalized its batches.
    fn video_anchor(&self, obs: &Observation) -> Result<Tensor<4>, DeployError> {
        let mut pixels = Vec::new();
        let [h, w] = camera_pair(&obs.cameras.overhead, &obs.cameras.wrist, &mut pixels)
            .map_err(|e| DeployError::Input { what: "cameras".into(), source: e.into() })?;
        // The encoder compresses by its factor in both directions; any other size would fail
        // inside its reshape.
        let f = self.video_encoder.factor();
        if !h.is_multiple_of(f) || !w.is_multiple_of(f) {
            return Err(DeployError::Input {
                what: "cameras".into(),
                source: format!(
                    "the {h} x {w} px camera pair (two {h} x {} px views side by side) is not a multiple of the appearance encoder's {f} px factor",
                    w / 2
                )
                .into(),
            });
        }
        let v0 = self.video_encoder.encode(Tensor::<4>::from_data(TensorData::new(pixels, [1, 3, h, w]), &self.device));
        let [_, c, lh, lw] = v0.dims();
        if let Some(want) = self.spec.video_latent
            && want != [c, lh, lw]
        {
            return Err(DeployError::Input {
                what: "cameras".into(),
                source: format!(
                    "the {h} x {w} px camera pair gives a {c} x {lh} x {lw} video latent, but the policy was trained on {} x {} x {}: run the cameras (or the simulator's sensor preset) at the training size",
                    want[0], want[1], want[2]
                )
                .into(),
            });
        }
        if self.spec.video_norm.is_identity() {
            return Ok(v0);
        }
        let mut values = host(v0, "the video latent")?;
        self.spec
            .video_norm
            .apply(&mut values, lh * lw)
            .map_err(|e| output("normalizing the video latent")(e.into()))?;
        Ok(Tensor::<4>::from_data(TensorData::new(values, [1, c, lh, lw]), &self.device))
    }

    /// The proprio input: the observed joints, normalized, then the displacements over the
    /// policy's lags from the joints observed that many ticks before (the episode's first
    /// observation while it is younger; lags lie inside the history window).
    fn proprio(&self, obs: &Observation) -> Result<Vec<f32>, DeployError> {
        let n = self.history.len();
        let past = |lag: usize| {
            let i = n.saturating_sub(1 + lag);
            self.history.get(i).map_or(obs.joints.position(), |h| h.joints)
        };
        self.spec
            .proprio
            .encode(&self.stats, &obs.joints.position(), past)
            .map_err(|e| DeployError::Input { what: "joints".into(), source: e.into() })
    }

    /// The history window of encoded latents, oldest first, by the trainer's own rule
    /// (`history::window_indices`: at the episode start the first frame repeats). The deque
    /// holds the newest frames only, from the episode's first while it is younger than the
    /// window, so the rule's indices are the deque's. Entries must be encoded.
    fn history_window(&self) -> Result<Vec<f32>, DeployError> {
        let g = self.geometry;
        let mut window: Vec<f32> = Vec::with_capacity(g.history * self.spec.saf.latent_dim);
        for i in history::window_indices(self.history.len().saturating_sub(1), g.history) {
            window.extend_from_slice(self.latent(i)?);
        }
        Ok(window)
    }

    /// The inputs the runtime builds for `obs` (observed first if it is not the history's
    /// newest frame), as host values: what the train/deploy parity check compares with the
    /// latent cache.
    pub fn anchor_inputs(&mut self, obs: &Observation) -> Result<AnchorInputs, DeployError> {
        if self.history.back().is_none_or(|h| h.time != obs.time) {
            self.observe(obs)?;
        }
        let v0 = self.video_anchor(obs)?;
        let [_, c, h, w] = v0.dims();
        let video = host(v0, "the video latent")?;
        self.encode_history(0)?;
        let last = self.history.len() - 1;
        Ok(AnchorInputs {
            video,
            video_dims: [c, h, w],
            tactile: self.latent(last)?.to_vec(),
            proprio: self.proprio(obs)?,
            history: self.history_window()?,
        })
    }

    /// `R_tac` on the predicted futures `T1..TH`: per step and pad `|F_resultant|` in N.
    fn decode_future(&self, tactile: Tensor<3>, contact_prob: Option<f32>) -> Result<TactilePrediction, DeployError> {
        let [_, n, dim] = tactile.dims();
        let futures = tactile.narrow(1, 1, n - 1).reshape([n - 1, dim]);
        let mut wrench = host(self.decoder.forward(futures).wrench, "the decoded wrenches")?;
        self.stats
            .denormalize(Quantity::Wrench, &mut wrench)
            .map_err(|e| output("denormalizing wrenches")(e.into()))?;
        let norm = |w: &[f32]| (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
        let force_n = wrench.chunks(12).map(|w| [norm(&w[0..6]), norm(&w[6..12])]).collect();
        Ok(TactilePrediction { force_n, contact_prob })
    }
}

/// `t` repeated `k` times along the batch dimension (a batch of one stays as it is).
fn repeat_batch<const D: usize>(t: Tensor<D>, k: usize) -> Tensor<D> {
    if k == 1 { t } else { Tensor::cat(vec![t; k], 0) }
}
