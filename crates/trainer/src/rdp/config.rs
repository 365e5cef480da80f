//! The RDP baseline's training config: the same demonstrations, latent cache and action
//! encoding as Stage 2, the tokenizer's and the latent policy's loops with RDP's optimizer
//! settings, and named presets.

use serde::{Deserialize, Serialize};

use crate::optim::OptimConfig;
use crate::stage2::{Stage2Config, Stage2Data};

/// RDP's model choices.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RdpModel {
    /// The action encoding (`absolute`, `relative`, `relative_arm`, `relative_gripper`,
    /// `relative_gripper_log`, `relative_log`, as Stage 2's `model.actions`), relative to the
    /// joints at "now"; RDP's own is `relative_arm` (the arm relative, the gripper width
    /// absolute), `relative_log` the same with the width's offset companded.
    pub actions: String,
    /// The knee of `relative_gripper_log` and `relative_log`, mm.
    pub gripper_knee_mm: f32,
    /// The tactile signal: `flow_pca` (RDP-tactile) or `wrench` (RDP-force).
    pub tactile: String,
    /// PCA components per pad (RDP: 15).
    pub pca_components: usize,
    /// The slow policy's UNet: `cpu` (levels 64 / 128 / 256) or `paper` (RDP's 512 / 1024 / 2048).
    pub unet: String,
    /// Rows dropped from each chunk's front at deployment (RDP's latency matching).
    pub latency_steps: usize,
    /// Control ticks between slow-policy chunks (RDP: 16).
    pub action_steps: usize,
    /// The latent policy conditioned on the task: a one-hot of the episode's prompt in its
    /// low-dimensional input (the paper gives every baseline task conditioning; RDP's own code
    /// trains one policy per task instead). Off: one policy that must tell the tasks apart from
    /// its cameras.
    #[serde(default = "task_conditioning_default")]
    pub task_conditioning: bool,
}

fn task_conditioning_default() -> bool {
    true
}

/// One of RDP's two loops.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RdpLoop {
    /// Windows per optimizer step.
    pub batch_size: usize,
    /// Passes over the training windows.
    pub epochs: u64,
    /// Cap on optimizer steps (0 = none).
    pub max_steps: u64,
    /// Held-out evaluation period (also at step 0 and at the end).
    pub eval_every: u64,
    /// Checkpoint period (also at the end).
    pub checkpoint_every: u64,
    /// Numbered checkpoints kept.
    pub keep_checkpoints: usize,
    /// Data-parallel workers (`trainer::parallel`).
    pub workers: usize,
    /// CPU threads of each worker.
    pub threads: usize,
    /// Optimizer and schedule.
    pub optim: OptimConfig,
}

/// A whole RDP run: the tokenizer (fast policy), then the latent diffusion policy (slow).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RdpConfig {
    /// The preset this config started from.
    pub preset: String,
    /// Demonstrations, the Stage 1 whose latent cache is read, the cache, the split.
    pub data: Stage2Data,
    /// Model choices.
    pub model: RdpModel,
    /// The tokenizer's loop (RDP: AdamW 1e-3, wd 1e-4, cosine, warmup 100, batch 64).
    pub tokenizer: RdpLoop,
    /// The latent policy's loop (RDP: AdamW 1e-4, betas 0.95 / 0.999, wd 1e-6, warmup 500,
    /// batch 64).
    pub ldp: RdpLoop,
    /// Cap of the latent policy's weight average (RDP: 0.9999, power 0.75).
    pub ema_decay: f64,
    /// Seed of initialization, data order and noise.
    pub seed: u64,
    /// Run folder: the tokenizer in `<dir>/tokenizer`, the policy in `<dir>/ldp`.
    pub output_dir: String,
}

fn optim(lr: f64, warmup: u64, betas: (f32, f32), wd: f32) -> OptimConfig {
    OptimConfig {
        lr,
        warmup_steps: warmup,
        beta1: betas.0,
        beta2: betas.1,
        weight_decay: wd,
        max_grad_norm: 0.0,
        ..OptimConfig::paper()
    }
}

impl RdpConfig {
    /// Preset names.
    pub const PRESETS: [&'static str; 3] = ["paper", "sim", "smoke"];

    /// RDP's own settings (601 and 401 epochs at batch 64, the paper UNet), on `runs/demos`.
    pub fn paper() -> Self {
        let s2 = Stage2Config::paper();
        let lp = |epochs, optim| RdpLoop {
            batch_size: 64,
            epochs,
            max_steps: 0,
            eval_every: 500,
            checkpoint_every: 2000,
            keep_checkpoints: 3,
            workers: 1,
            threads: 0,
            optim,
        };
        Self {
            preset: "paper".into(),
            data: s2.data,
            model: RdpModel {
                actions: "relative_arm".into(),
                gripper_knee_mm: 0.5,
                tactile: "flow_pca".into(),
                pca_components: 15,
                unet: "paper".into(),
                latency_steps: 4,
                action_steps: 16,
                task_conditioning: true,
            },
            tokenizer: lp(601, optim(1e-3, 100, (0.9, 0.999), 1e-4)),
            ldp: lp(401, optim(1e-4, 500, (0.95, 0.999), 1e-6)),
            ema_decay: 0.9999,
            seed: 42,
            output_dir: "runs/rdp".into(),
        }
    }

    /// The simulator recipe: Stage 2's `sim` data and action encoding, the CPU UNet, no latency
    /// matching (the simulator applies a command on the tick it is sent), the step counts
    /// scaled to the CPU (recorded in `docs/policies.md`).
    pub fn sim() -> Self {
        let s2 = Stage2Config::sim();
        let mut c = Self::paper();
        c.preset = "sim".into();
        c.data = s2.data;
        c.model.actions = s2.model.actions;
        c.model.gripper_knee_mm = s2.model.gripper_knee_mm;
        c.model.unet = "cpu".into();
        c.model.latency_steps = 0;
        for l in [&mut c.tokenizer, &mut c.ldp] {
            l.batch_size = 32;
            l.epochs = 0;
            l.workers = 2;
            l.threads = 1;
            l.eval_every = 500;
            l.checkpoint_every = 1000;
        }
        // 30,000 tokenizer steps (13 min here): held-out arm error 0.14 deg against 0.82 at
        // 3000 (docs/policies.md row 58).
        c.tokenizer.max_steps = 30_000;
        c.tokenizer.eval_every = 2500;
        c.tokenizer.checkpoint_every = 5000;
        // Batch 128: 6000 steps are 32 epochs, at 350 windows/s against 230 at batch 32 (the
        // step is bound by per-operation overheads); held-out arm / gripper error 1.67 deg /
        // 1.39 mm against 1.83 / 2.10 at batch 32 (docs/policies.md row 59).
        c.ldp.batch_size = 128;
        c.ldp.max_steps = 6000;
        c.ldp.eval_every = 1000;
        c.ldp.optim.lr = 3e-4;
        c.output_dir = "runs/sim/rdp".into();
        c
    }

    /// A few steps of each loop (tests, smoke runs).
    pub fn smoke() -> Self {
        let mut c = Self::sim();
        c.preset = "smoke".into();
        c.data.eval_samples = 4;
        c.model.pca_components = 3;
        for l in [&mut c.tokenizer, &mut c.ldp] {
            l.batch_size = 4;
            l.max_steps = 4;
            l.eval_every = 2;
            l.checkpoint_every = 2;
            l.workers = 1;
            l.optim.warmup_steps = 0;
        }
        c
    }

    /// The preset `name`.
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "sim" => Some(Self::sim()),
            "smoke" => Some(Self::smoke()),
            _ => None,
        }
    }

    /// The tokenizer's run folder.
    pub fn tokenizer_dir(&self) -> std::path::PathBuf {
        std::path::Path::new(&self.output_dir).join("tokenizer")
    }

    /// The latent policy's run folder (the deployable checkpoint).
    pub fn ldp_dir(&self) -> std::path::PathBuf {
        std::path::Path::new(&self.output_dir).join("ldp")
    }
}
