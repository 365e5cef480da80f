//! The Stage 1 config: every hyper-parameter of a SAF training run, with named presets.

use serde::{Deserialize, Serialize};

use crate::optim::OptimConfig;

/// Where the data comes from and how it is prepared.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    /// Folder of `*.mcap` episodes.
    pub dir: String,
    /// Statistics file; empty = `<dir>/stats.json` if present, else computed over the training
    /// split and saved in the run folder.
    pub stats: String,
    /// Fraction of each task's episodes held out for evaluation.
    pub held_out_fraction: f64,
    /// Keep every n-th frame (1 = all).
    pub frame_stride: u64,
    /// Contact threshold on `|F_resultant|`, N.
    pub contact_threshold_n: f32,
    /// Clip of normalized wrench and flow when statistics are computed here, in sigma.
    pub clip_sigma: f32,
}

/// Network widths (paper appendix "SAF Tactile Encoder and Decoder").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// The frozen appearance encoder: `pixel_unshuffle` (the embedded default, parameter-free)
    /// or `wan_vae` (the paper's: the Wan2.2 VAE's encoder, weights from
    /// `model.appearance_weights`).
    pub appearance: String,
    /// With `wan_vae`: an import folder of `cargo xtask import-weights` (its `vae.safetensors`)
    /// or a safetensors file of the Wan2.2 VAE. The run's checkpoints carry these weights
    /// (`files/appearance.safetensors`), so later stages and the robot need no path.
    #[serde(default)]
    pub appearance_weights: String,
    /// Force and flow branch channels.
    pub grid_channels: usize,
    /// Per-side fused channels.
    pub side_channels: usize,
    /// `z_tac` width.
    pub latent_dim: usize,
    /// Reconstructor trunk width.
    pub trunk: usize,
    /// Channels of the decoder's 7 x 5 grid.
    pub decoder_channels: usize,
}

/// Stage 1 loss weights (paper, "Tactile Representation Pretraining").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossConfig {
    /// SmoothL1 weight of the force field.
    pub force: f32,
    /// SmoothL1 weight of the wrench.
    pub wrench: f32,
    /// SmoothL1 weight of the flow field.
    pub flow: f32,
    /// SmoothL1 beta.
    pub beta: f32,
}

/// The loop.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoopConfig {
    /// Frames per optimizer step.
    pub batch_size: usize,
    /// Passes over the training frames.
    pub epochs: u64,
    /// Stop after this many steps (0 = run all epochs).
    pub max_steps: u64,
    /// Seed of initialization and data order.
    pub seed: u64,
    /// Held-out evaluation every n steps (and at step 0 and at the end; 0 = only those).
    pub eval_every: u64,
    /// Checkpoint every n steps (and at the end; 0 = only at the end).
    pub checkpoint_every: u64,
    /// Numbered checkpoints kept (0 = all).
    pub keep_checkpoints: usize,
    /// CPU threads of each worker for the tensor kernels (0 = all cores, shared out among the
    /// workers).
    pub threads: usize,
    /// Data-parallel workers: each batch is split into this many shards, run forward and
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
}

/// Where results go.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputConfig {
    /// The run folder.
    pub dir: String,
}

/// A whole Stage 1 run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stage1Config {
    /// The preset this config started from.
    pub preset: String,
    /// Data.
    pub data: DataConfig,
    /// Widths.
    pub model: ModelConfig,
    /// Loss weights.
    pub loss: LossConfig,
    /// Optimizer and schedule.
    pub optim: OptimConfig,
    /// The loop.
    pub train: LoopConfig,
    /// Outputs.
    pub output: OutputConfig,
}

impl Stage1Config {
    /// Names accepted by [`Stage1Config::preset`].
    pub const PRESETS: [&'static str; 4] = ["paper", "cpu", "sim", "smoke"];

    /// The paper's settings: batch 32, 20 epochs, AdamW lr 1e-4 cosine, wd 1e-2, clip 1.0, seed 42.
    pub fn paper() -> Self {
        Self {
            preset: "paper".into(),
            data: DataConfig {
                dir: "runs/demos".into(),
                stats: String::new(),
                held_out_fraction: 0.25,
                frame_stride: 1,
                contact_threshold_n: 0.5,
                clip_sigma: 5.0,
            },
            model: ModelConfig {
                appearance: "pixel_unshuffle".into(),
                appearance_weights: String::new(),
                grid_channels: 32,
                side_channels: 64,
                latent_dim: 128,
                trunk: 256,
                decoder_channels: 64,
            },
            loss: LossConfig { force: 1.0, wrench: 1.5, flow: 1.0, beta: 1.0 },
            optim: OptimConfig::paper(),
            train: LoopConfig {
                batch_size: 32,
                epochs: 20,
                max_steps: 0,
                seed: 42,
                eval_every: 200,
                checkpoint_every: 500,
                keep_checkpoints: 3,
                threads: 0,
                workers: 1,
                precision: "auto".into(),
            },
            output: OutputConfig { dir: "runs/stage1".into() },
        }
    }

    /// A CPU-sized run on the default demos (a few minutes on 2 cores): every third frame,
    /// 4 epochs, a 1e-3 peak learning rate with a short warmup so the short schedule
    /// converges, and two data-parallel workers of one thread each (faster on 2 cores than one
    /// two-thread pool). Everything else is the paper's.
    pub fn cpu() -> Self {
        let mut c = Self::paper();
        c.preset = "cpu".into();
        c.data.frame_stride = 3;
        c.train.epochs = 4;
        c.train.eval_every = 25;
        c.train.checkpoint_every = 100;
        c.optim.lr = 1e-3;
        c.optim.warmup_steps = 20;
        c.train.workers = 2;
        c.train.threads = 1;
        c.train.precision = "f32".into();
        c
    }

    /// The closed-loop candidate recipe's Stage 1 (`docs/policies.md`): `cpu` on the 40-per-task
    /// workspace-framed, noise-perturbed (DART) demos of `runs/demos-sim`, one episode in ten held out, capped at 200
    /// steps (about 2.5 min on 2 cores; the held-out loss has flattened by then).
    pub fn sim() -> Self {
        let mut c = Self::cpu();
        c.preset = "sim".into();
        c.data.dir = "runs/demos-sim".into();
        c.data.held_out_fraction = 0.1;
        c.train.max_steps = 200;
        c.output.dir = "runs/sim/stage1".into();
        c
    }

    /// Seconds-long runs for tests and examples: tiny batches, a handful of steps.
    pub fn smoke() -> Self {
        let mut c = Self::cpu();
        c.preset = "smoke".into();
        c.train.batch_size = 4;
        c.train.epochs = 1;
        c.train.max_steps = 4;
        c.train.eval_every = 2;
        c.train.checkpoint_every = 2;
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

    /// Range checks serde cannot express.
    pub fn validate(&self) -> Result<(), crate::config::ConfigError> {
        let checks: [(bool, &str); 9] = [
            (self.train.batch_size > 0, "train.batch_size must be at least 1"),
            (self.train.epochs > 0 || self.train.max_steps > 0, "train.epochs or train.max_steps must be positive"),
            (self.optim.lr > 0.0 && self.optim.lr.is_finite(), "optim.lr must be positive"),
            (self.optim.min_lr >= 0.0 && self.optim.min_lr <= self.optim.lr, "optim.min_lr must lie in [0, lr]"),
            ((0.0..1.0).contains(&self.data.held_out_fraction), "data.held_out_fraction must lie in [0, 1)"),
            (self.data.frame_stride > 0, "data.frame_stride must be at least 1"),
            (
                saf::appearance::Appearance::NAMES.contains(&self.model.appearance.as_str()),
                "model.appearance: expected pixel_unshuffle or wan_vae",
            ),
            (
                self.model.appearance != "wan_vae" || !self.model.appearance_weights.is_empty(),
                "model.appearance = wan_vae needs model.appearance_weights (an import folder or a VAE safetensors)",
            ),
            (self.model.decoder_channels >= 2, "model.decoder_channels must be at least 2"),
        ];
        match checks.iter().find(|(ok, _)| !ok) {
            Some((_, msg)) => Err(crate::config::ConfigError::Invalid((*msg).to_string())),
            None => Ok(()),
        }
    }

    /// The SAF widths.
    pub fn saf(&self) -> saf::network::SafConfig {
        saf::network::SafConfig::new()
            .with_grid_channels(self.model.grid_channels)
            .with_side_channels(self.model.side_channels)
            .with_latent_dim(self.model.latent_dim)
            .with_trunk(self.model.trunk)
            .with_decoder_channels(self.model.decoder_channels)
    }

    /// The loss weights.
    pub fn weights(&self) -> losses::objective::Stage1Weights {
        losses::objective::Stage1Weights {
            force: self.loss.force,
            wrench: self.loss.wrench,
            flow: self.loss.flow,
            beta: self.loss.beta,
        }
    }
}
