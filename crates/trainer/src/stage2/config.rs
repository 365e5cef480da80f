//! The Stage 2 config: every hyper-parameter of a generator training run, with named presets.

use serde::{Deserialize, Serialize};

use crate::optim::OptimConfig;

/// Data and the frozen Stage 1 modules.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stage2Data {
    /// Folder of `*.mcap` episodes.
    pub dir: String,
    /// Stage 1 run folder (its latest checkpoint) or checkpoint folder.
    pub stage1: String,
    /// Latent cache folder.
    pub cache_dir: String,
    /// Fraction of each task's episodes held out.
    pub held_out_fraction: f64,
    /// A chunk starts every n frames.
    pub chunk_stride: u64,
    /// Besides, a chunk starts at every one of each episode's first n frames (its opening,
    /// where only the cameras tell conditions apart; `Stage2Dataset::with_dense_start`); 0: none.
    #[serde(default)]
    pub dense_start_frames: u64,
    /// Held-out samples evaluated (spread evenly over the held-out chunks).
    pub eval_samples: u64,
    /// Contact threshold, N.
    pub contact_threshold_n: f32,
}

/// The generator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stage2Model {
    /// Generator preset (`tiny`, `paper`).
    pub preset: String,
    /// Prompt length in tokens.
    pub text_len: usize,
    /// Action targets: `absolute` (normalized with the dataset statistics, the paper) or
    /// `relative` (to the joints at the chunk's start, scaled per component by the training
    /// chunks' RMS offset; see `policy::actions`), `relative_arm` (the arm relative, the
    /// gripper absolute: RDP's), `relative_gripper` (the arm absolute,
    /// the gripper relative), `relative_gripper_log` (as `relative_gripper`, the gripper's
    /// offset companded with a knee of `gripper_knee_mm`) or `relative_log` (the arm relative,
    /// the gripper's offset companded).
    #[serde(default = "absolute")]
    pub actions: String,
    /// The knee of `relative_gripper_log` and `relative_log`, mm: offsets well below it are
    /// encoded linearly.
    #[serde(default = "default_gripper_knee_mm")]
    pub gripper_knee_mm: f32,
    /// Frames back of the joint displacements the proprio token reads besides the joints
    /// (`policy::ProprioEncoding`); empty: the joints only (the paper).
    #[serde(default)]
    pub proprio_lags: Vec<usize>,
    /// The action expert's `[hidden, ffn]` widths, replacing the preset's (empty: the
    /// preset's). Recorded in the checkpoint's `PolicySpec`.
    #[serde(default)]
    pub action_width: Vec<usize>,
    /// The video latents' normalization: `none` (as the encoder gives them) or `channel`
    /// (per-channel z-score over the training frames, `policy::VideoNorm`).
    #[serde(default = "no_video_norm")]
    pub video_norm: String,
    /// The average pool of the camera pair's appearance encoder before its space-to-depth
    /// (`saf::appearance::PooledUnshuffle`): 4 (the default, 48 channels), 2 (192) or 1 (768,
    /// lossless); the latent grid, and so the token count, is the same for all three. Recorded
    /// in the checkpoint's `PolicySpec`.
    #[serde(default = "spec_video_pool")]
    pub video_pool: usize,
    /// The camera pair's video encoder (`saf::appearance::VideoEncoder`): `pixel_unshuffle`
    /// (the default, parameter-free: each of a chunk's 9 subsampled frames on its own, with
    /// `model.video_pool`) or `wan_vae` (the Wan2.2 VAE: the chunk's 33 frames causally to 9
    /// latents, as the paper's video branch does; weights from `model.video_weights`). Recorded
    /// in the checkpoint's `PolicySpec`; the VAE's weights ride in every policy checkpoint.
    #[serde(default = "default_video_encoder")]
    pub video_encoder: String,
    /// The VAE's weights for `video_encoder = "wan_vae"`: an import folder
    /// (`cargo xtask import-weights --vae`, its `vae.safetensors`) or a Wan2.2 VAE safetensors.
    #[serde(default)]
    pub video_weights: String,
}

fn spec_video_pool() -> usize {
    4
}

fn default_video_encoder() -> String {
    "pixel_unshuffle".into()
}

fn default_gripper_knee_mm() -> f32 {
    0.5
}

fn no_video_norm() -> String {
    "none".into()
}

fn absolute() -> String {
    "absolute".into()
}

/// Stage 2 loss weights (paper, "TacWAM Training with Frozen Tactile Representation").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stage2Loss {
    /// Video flow matching.
    pub video: f32,
    /// Action flow matching.
    pub action: f32,
    /// Tactile-latent flow matching.
    pub tac_latent: f32,
    /// Decoded tactile consistency.
    pub tac_decoded: f32,
    /// Contact BCE.
    pub contact: f32,
    /// How many of the 32 future tactile latents the decoded term runs through `R_tac`, evenly
    /// spaced and ending at the last (32 = all, the paper; fewer is a CPU economy: decoding is
    /// the most expensive part of a step).
    pub decoded_steps: usize,
}

/// The loop.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stage2Loop {
    /// Samples per micro-batch.
    pub batch_size: usize,
    /// Micro-batches per optimizer step.
    pub grad_accumulation: usize,
    /// Passes over the training chunks.
    pub epochs: u64,
    /// Cap on optimizer steps (0 = none).
    pub max_steps: u64,
    /// Seed of initialization, data order and noise.
    pub seed: u64,
    /// Held-out evaluation period (also at step 0 and at the end).
    pub eval_every: u64,
    /// Checkpoint period (also at the end).
    pub checkpoint_every: u64,
    /// Numbered checkpoints kept.
    pub keep_checkpoints: usize,
    /// CPU threads of each worker (0 = all cores, shared out among the workers).
    pub threads: usize,
    /// Data-parallel workers: each micro-batch is split into this many shards, run forward and
    /// backward at once on their own threads and model replicas, and their gradients summed in
    /// shard order (see `trainer::parallel`). Part of the run's definition: the same value gives
    /// the same losses; 1 runs the batch whole.
    #[serde(default = "crate::config::one_worker")]
    pub workers: usize,
    /// Compute precision: `f32`, `bf16` (bf16 forward and backward on a cast replica, with f32
    /// master weights, optimizer state, held-out evaluation and checkpoints; refused where the
    /// device has no bf16 arithmetic), or `auto` (bf16 where the backend supports it, f32 on the
    /// CPU; the paper preset). See `trainer::precision`.
    #[serde(default = "crate::config::f32_precision")]
    pub precision: String,
    /// Gaussian noise (standard deviation, in normalized units) added to the proprio token's
    /// joints in training (`ProprioAugment`); 0: none.
    #[serde(default)]
    pub proprio_noise: f32,
    /// Probability that a training sample's proprio displacement terms are zeroed
    /// (`ProprioAugment`); 0: never.
    #[serde(default)]
    pub motion_dropout: f32,
    /// The cap of the weights' moving average (`trainer::ema`, Diffusion Policy's warmup
    /// `min(cap, 1 - (1 + k)^-0.75)`); 0: off. With it on, a checkpoint's weights are the
    /// average (what every tool deploys and the held-out evaluation scores) and the trained
    /// weights travel beside them for `--resume` (`files/raw_weights.safetensors`).
    #[serde(default)]
    pub ema_decay: f64,
    /// Action-only optimizer steps after each joint step (`objective::action_only_loss`: the
    /// action term through the anchors' prefill, as the fast path samples, on a batch of its
    /// own), at the joint step's learning rate; 0: none (the paper's objective alone).
    #[serde(default)]
    pub action_steps: u32,
    /// A Stage 2 checkpoint (or run folder) whose weights start this run instead of the seeded
    /// initialization: fine-tuning, such as DAgger's retraining on the aggregated episodes
    /// (`cargo xtask dagger`). It must be the same variant and architecture on the same Stage 1;
    /// its action, proprio and video normalizations are kept rather than refitted (its weights
    /// were trained in them); the optimizer and the schedule start afresh. Empty: none. A
    /// `--resume` reads the run's own checkpoint and ignores it.
    /// An import folder of `cargo xtask import-weights` (Wan2.2-TI2V-5B / ActionDiT weights)
    /// works here too: its generator tensors replace the seeded ones, its fresh parts keep
    /// the seeded initialization, and the normalizations are fitted as usual.
    #[serde(default)]
    pub init_from: String,
}

/// A whole Stage 2 run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stage2Config {
    /// The preset this config started from.
    pub preset: String,
    /// The training variant (`tacwam`, `wo_history`, ..., see `Stage2Variant`).
    pub variant: String,
    /// Data.
    pub data: Stage2Data,
    /// The generator.
    pub model: Stage2Model,
    /// Loss weights.
    pub loss: Stage2Loss,
    /// Optimizer and schedule.
    pub optim: OptimConfig,
    /// The loop.
    pub train: Stage2Loop,
    /// Run folder; `{variant}` is replaced by the variant's name.
    pub output_dir: String,
}

impl Stage2Config {
    /// Preset names.
    pub const PRESETS: [&'static str; 4] = ["paper", "cpu", "sim", "smoke"];

    /// The paper's settings: batch 8 with accumulation 2, 20 epochs, AdamW lr 1e-4 cosine, wd
    /// 1e-2, clip 1.0, seed 42; the `paper` generator.
    pub fn paper() -> Self {
        Self {
            preset: "paper".into(),
            variant: "tacwam".into(),
            data: Stage2Data {
                dir: "runs/demos".into(),
                stage1: "runs/stage1".into(),
                cache_dir: "runs/cache".into(),
                held_out_fraction: 0.25,
                chunk_stride: 1,
                dense_start_frames: 0,
                eval_samples: 64,
                contact_threshold_n: 0.5,
            },
            model: Stage2Model {
                preset: "paper".into(),
                text_len: 128,
                actions: absolute(),
                gripper_knee_mm: default_gripper_knee_mm(),
                proprio_lags: Vec::new(),
                action_width: Vec::new(),
                video_norm: no_video_norm(),
                video_pool: spec_video_pool(),
                video_encoder: default_video_encoder(),
                video_weights: String::new(),
            },
            loss: Stage2Loss {
                video: 1.0,
                action: 1.0,
                tac_latent: 1.0,
                tac_decoded: 0.5,
                contact: 0.1,
                decoded_steps: 32,
            },
            optim: OptimConfig::paper(),
            train: Stage2Loop {
                batch_size: 8,
                grad_accumulation: 2,
                epochs: 20,
                max_steps: 0,
                seed: 42,
                eval_every: 200,
                checkpoint_every: 500,
                keep_checkpoints: 3,
                threads: 0,
                workers: 1,
                precision: "auto".into(),
                proprio_noise: 0.0,
                motion_dropout: 0.0,
                ema_decay: 0.0,
                action_steps: 0,
                init_from: String::new(),
            },
            output_dir: "runs/stage2/{variant}".into(),
        }
    }

    /// The CPU default: the `tiny` generator, chunks every 4 frames, no accumulation, 4 of the 32
    /// tactile futures decoded for the consistency term, a short cosine with warmup and a 1e-3
    /// peak (the paper's 1e-4 over 20 epochs does not fit a CPU).
    pub fn cpu() -> Self {
        let mut c = Self::paper();
        c.preset = "cpu".into();
        c.model = Stage2Model {
            preset: "tiny".into(),
            text_len: 16,
            actions: absolute(),
            gripper_knee_mm: default_gripper_knee_mm(),
            proprio_lags: Vec::new(),
            action_width: Vec::new(),
            video_norm: no_video_norm(),
            video_pool: spec_video_pool(),
            video_encoder: default_video_encoder(),
            video_weights: String::new(),
        };
        c.data.chunk_stride = 4;
        c.loss.decoded_steps = 4;
        c.train.grad_accumulation = 1;
        c.train.epochs = 6;
        c.train.eval_every = 50;
        c.train.checkpoint_every = 200;
        c.train.threads = 1;
        c.train.workers = 2;
        c.train.precision = "f32".into();
        c.optim.lr = 1e-3;
        c.optim.warmup_steps = 30;
        c
    }

    /// The closed-loop recipe that fits the one-hour main job (`cargo xtask train`'s default;
    /// `docs/policies.md`, rows 28, 36, 37 and 43): `cpu` on the 100-per-task workspace-framed,
    /// noise-perturbed (DART) demos of `runs/demos-sim` with approach detours on the grasping
    /// tasks, one episode in ten held out; absolute arm targets with the companded relative
    /// gripper (`relative_gripper_log`), a proprio token that also reads the joints'
    /// displacement over the last 3 frames, the action expert widened to 128 / 256, the video
    /// latents normalized per channel, a chunk start at every frame of each episode's first 48
    /// frames, and 3800 joint steps, each followed by 3 action-only steps (`train.action_steps`).
    pub fn sim() -> Self {
        let mut c = Self::cpu();
        c.preset = "sim".into();
        c.data.dir = "runs/demos-sim".into();
        c.data.stage1 = "runs/sim/stage1".into();
        c.data.cache_dir = "runs/sim/cache".into();
        c.data.held_out_fraction = 0.1;
        c.data.dense_start_frames = 48;
        c.model.actions = "relative_gripper_log".into();
        c.model.proprio_lags = vec![3];
        c.model.action_width = vec![128, 256];
        c.model.video_norm = "channel".into();
        c.train.epochs = 100;
        // Row 43 of docs/policies.md: 3800 joint steps, each followed by 3 action-only ones.
        c.train.max_steps = 3_800;
        c.train.action_steps = 3;
        c.train.eval_every = 500;
        c.train.checkpoint_every = 1000;
        c.output_dir = "runs/sim/{variant}".into();
        c
    }

    /// Seconds-long runs for tests.
    pub fn smoke() -> Self {
        let mut c = Self::cpu();
        c.preset = "smoke".into();
        c.train.batch_size = 2;
        c.train.epochs = 1;
        c.train.max_steps = 4;
        c.train.eval_every = 2;
        c.train.checkpoint_every = 2;
        c.data.eval_samples = 4;
        c.optim.warmup_steps = 0;
        c
    }

    /// A preset by name.
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "cpu" => Some(Self::cpu()),
            "sim" => Some(Self::sim()),
            "smoke" => Some(Self::smoke()),
            _ => None,
        }
    }

    /// The generator this config builds, before any data is read: `model.preset`'s widths,
    /// `model.action_width`, the proprio token's width from `model.proprio_lags`, the video
    /// expert's input channels from `model.video_encoder` and `model.video_pool`, and no tactile
    /// expert for variants without touch. What `cargo xtask import-weights --preset` imports into.
    pub fn generator_config(&self) -> Result<mot_generator::config::MotConfig, crate::config::ConfigError> {
        use crate::config::ConfigError;
        let m = &self.model;
        let mut cfg = mot_generator::config::MotConfig::preset(&m.preset).ok_or_else(|| {
            ConfigError::Invalid(format!("model.preset {:?}: expected tiny, small or paper", m.preset))
        })?;
        match m.action_width[..] {
            [] => {}
            [hidden, ffn] if hidden > 0 && ffn > 0 => {
                cfg.action.hidden = hidden;
                cfg.action.ffn = ffn;
            }
            ref other => {
                return Err(ConfigError::Invalid(format!(
                    "model.action_width {other:?}: expected [] (the preset's) or [hidden, ffn], both at least 1"
                )));
            }
        }
        cfg.video.io_dim = self.video_channels()?;
        cfg.proprio_dim = tactile_io::payload::N_JOINTS * (1 + m.proprio_lags.len());
        let variant: policy::Stage2Variant = self.variant.parse().map_err(ConfigError::Variant)?;
        Ok(if variant.has_tactile() { cfg } else { cfg.without_tactile() })
    }

    /// Channels of the camera pair's video latent (`model.video_encoder`, `model.video_pool`),
    /// the encoder's config checked: the pool's for `pixel_unshuffle`, the VAE's 48 for
    /// `wan_vae`, which needs `model.video_weights`.
    pub fn video_channels(&self) -> Result<usize, crate::config::ConfigError> {
        use crate::config::ConfigError;
        use saf::appearance::AppearanceEncoder;
        let m = &self.model;
        match m.video_encoder.as_str() {
            "pixel_unshuffle" => saf::appearance::PooledUnshuffle::new(m.video_pool)
                .map(|p| p.channels())
                .ok_or_else(|| ConfigError::Invalid(format!("model.video_pool {}: expected 1, 2 or 4", m.video_pool))),
            "wan_vae" if m.video_weights.is_empty() => Err(ConfigError::Invalid(
                "model.video_encoder = wan_vae needs model.video_weights (an import folder or a VAE safetensors)"
                    .into(),
            )),
            "wan_vae" => Ok(saf::wan_vae::LATENT_MEAN.len()),
            other => Err(ConfigError::Invalid(format!(
                "model.video_encoder {other:?}: expected one of {}",
                saf::appearance::VideoEncoder::NAMES.join(", ")
            ))),
        }
    }

    /// The run folder of this config's variant.
    pub fn run_dir(&self) -> String {
        self.output_dir.replace("{variant}", &self.variant)
    }

    /// The loss weights.
    pub fn weights(&self) -> losses::objective::Stage2Weights {
        let l = &self.loss;
        losses::objective::Stage2Weights {
            video: l.video,
            action: l.action,
            tac_latent: l.tac_latent,
            tac_decoded: l.tac_decoded,
            contact: l.contact,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_carry_their_names_and_the_sim_recipe_chains_its_stages() {
        for name in Stage2Config::PRESETS {
            assert_eq!(Stage2Config::preset(name).map(|c| c.preset), Some(name.to_string()));
            assert_eq!(crate::stage1::Stage1Config::preset(name).map(|c| c.preset), Some(name.to_string()));
        }
        let (s1, s2) = (crate::stage1::Stage1Config::sim(), Stage2Config::sim());
        assert_eq!(s2.data.stage1, s1.output.dir, "Stage 2 reads the recipe's own Stage 1");
        assert_eq!(s2.data.dir, s1.data.dir);
        assert_eq!(s2.model.actions, "relative_gripper_log", "row 36 of docs/policies.md: 27/80 against 21/80");
        assert_eq!(s2.model.proprio_lags, [3]);
        assert_eq!(s2.model.video_norm, "channel", "rows 28-33 of docs/policies.md train with it");
        assert_eq!(s2.data.dense_start_frames, 48, "row 26 of docs/policies.md");
        assert_eq!(s2.model.action_width, [128, 256]);
        assert!(Stage2Config::cpu().model.action_width.is_empty(), "the cpu preset keeps tiny's widths");
        assert_eq!(Stage2Config::cpu().model.actions, "absolute", "the cpu preset keeps the paper's targets");
    }
}
