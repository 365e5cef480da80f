//! RDP's two training stages on the shared loop ([`crate::stage_loop`]): the asymmetric
//! tokenizer (L1 + 1e-6 KL, its own run folder), then the latent diffusion policy over the frozen
//! tokenizer's range-normalized posterior samples (epsilon MSE under DDIM's schedule, a weight
//! average deployed). Every random draw (posterior samples, noise, timesteps) is a function of the
//! seed and step, so a resumed run repeats the uninterrupted one.

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};
use checkpoint::{Checkpoint, CheckpointInfo};
use losses::flow::standard_normal_tensor;
use policy::rdp::{EXTRA_KEY, RdpSpec, TOKENIZER_FILE};
use rand::Rng;
use rdp::{LatentDiffusionPolicy, PcaEmbedding, RangeNormalizer, TactileInput, Tokenizer};
use serde::{Deserialize, Serialize};

use super::config::{RdpConfig, RdpLoop};
use super::data::{RdpBatch, RdpDataset, Window};
use crate::ema::{Ema, RAW_WEIGHTS_FILE};
use crate::metrics::{Row, column, read_rows};
use crate::optim::clip_global_norm;
use crate::parallel::Workers;
use crate::precision::Precision;
use crate::run::{RunOptions, rayon_pool, resume};
use crate::stage_loop::{self, RunFolder, Schedule, Stage, StepMetrics, Trained};
use crate::stage1::data::{episode_files, split_by_task};
use crate::stage2::encode::VideoSource;
use crate::stage2::{FrozenStage1, episode_latents, fit_actions_named};
use crate::{TrainError, config, init};

/// What one of RDP's stages reports.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct RdpStageReport {
    /// Its final checkpoint.
    pub checkpoint: PathBuf,
    /// Optimizer steps in total.
    pub steps: u64,
    /// Held-out values at step 0.
    pub initial: Vec<(String, f64)>,
    /// Held-out values at the end.
    pub last: Vec<(String, f64)>,
    /// Training windows per second of optimizer steps (this invocation).
    pub samples_per_s: f64,
}

/// What a finished RDP run reports (`<output_dir>/report.json`).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RdpReport {
    /// The run folder.
    pub run_dir: PathBuf,
    /// The tokenizer.
    pub tokenizer: RdpStageReport,
    /// The latent policy (its checkpoint is the deployable policy).
    pub ldp: RdpStageReport,
    /// Training and held-out windows.
    pub windows: [usize; 2],
    /// What the tactile PCA was fitted on: `held-out` episodes (RDP fits it apart from the
    /// demonstrations), `training` when none are held out, `none` for the wrench.
    pub pca_fitted_on: String,
    /// Which windows the evaluations are over.
    pub evaluated_on: String,
    /// Wall time, s.
    pub wall_s: f64,
}

/// A seeded generator for draw `what` of step `counter`.
fn rng(seed: u64, counter: u64, what: &[u8]) -> rand_chacha::ChaCha8Rng {
    seeding::rng(&[&seed.to_le_bytes(), &counter.to_le_bytes(), what])
}

/// The sizes and fitted parts of both levels, from the data (`latent_range` left empty: the
/// latent policy fits it over the trained tokenizer).
fn fit_spec(
    cfg: &RdpConfig,
    data: &RdpDataset,
    train_eps: &[usize],
    held_eps: &[usize],
    train: &[usize],
) -> Result<(RdpSpec, String), TrainError> {
    let invalid = |m: String| -> TrainError { config::ConfigError::Invalid(m).into() };
    let tactile_input = match cfg.model.tactile.as_str() {
        "flow_pca" => TactileInput::FlowPca,
        "wrench" => TactileInput::Wrench,
        other => return Err(invalid(format!("model.tactile {other:?}: expected flow_pca or wrench"))),
    };
    let actions = fit_actions_named(&cfg.model.actions, cfg.model.gripper_knee_mm, || Ok(data.action_offsets(train)))?;
    let (pca, fitted_on) = match tactile_input {
        TactileInput::Wrench => (Vec::new(), "none"),
        TactileInput::FlowPca => {
            let (eps, on) = if held_eps.is_empty() { (train_eps, "training") } else { (held_eps, "held-out") };
            let rows = data.flow_rows(eps, 2)?;
            let k = cfg.model.pca_components;
            let fit = |r: &[Vec<f32>]| {
                PcaEmbedding::fit(r, k, 30)
                    .map_err(|e| TrainError::Data { what: "rdp tactile PCA".into(), detail: e.to_string() })
            };
            (vec![fit(&rows[0])?, fit(&rows[1])?], on)
        }
    };
    let tactile_dim = match tactile_input {
        TactileInput::Wrench => 12,
        TactileInput::FlowPca => 2 * cfg.model.pca_components,
    };
    let video_dims = data.episodes().first().map(|e| e.video_dims).ok_or_else(|| TrainError::Data {
        what: cfg.data.dir.clone(),
        detail: "no episodes to size the camera input from".into(),
    })?;
    let tokenizer = rdp::TokenizerConfig::new(7, tactile_dim);
    let (prompts, ldp) = ldp_inputs(cfg, data, &tokenizer)?;
    let mut spec = RdpSpec {
        ldp,
        tokenizer,
        tactile_input,
        pca,
        tactile_range: RangeNormalizer { min: vec![0.0; tactile_dim], max: vec![0.0; tactile_dim] },
        latent_range: RangeNormalizer { min: Vec::new(), max: Vec::new() },
        actions,
        video_dims,
        video_pool: 4,
        lead: 3,
        obs_lags: vec![2, 0],
        latency_steps: cfg.model.latency_steps,
        action_steps: cfg.model.action_steps,
        prompts,
    };
    let raw = data.raw_tactile_rows(&spec, train_eps)?;
    spec.tactile_range = RangeNormalizer::fit(&raw)
        .map_err(|e| TrainError::Data { what: "rdp tactile range".into(), detail: e.to_string() })?;
    Ok((spec, fitted_on.into()))
}

/// The latent policy's sizes for `cfg`'s UNet over `tokenizer`'s latent, with `tasks` prompts.
fn ldp_config(
    cfg: &RdpConfig,
    tokenizer: &rdp::TokenizerConfig,
    tactile_dim: usize,
    tasks: usize,
) -> Result<rdp::LdpConfig, TrainError> {
    let (action, low_dim) = (tokenizer.action_dim, 7 + tactile_dim + tasks);
    let sizes = match cfg.model.unet.as_str() {
        "cpu" => rdp::RdpConfig::cpu(action, tactile_dim, 2, low_dim),
        "paper" => rdp::RdpConfig::paper(action, tactile_dim, 2, low_dim),
        other => {
            let m = format!("model.unet {other:?}: expected cpu or paper");
            return Err(config::ConfigError::Invalid(m).into());
        }
    };
    Ok(sizes.ldp)
}

/// The latent policy's inputs as `cfg` says, over the spec's tokenizer: its task conditioning
/// (the sorted prompts of every episode, or none) and its sizes. A latent policy trained fresh
/// over a finished tokenizer takes them from the config, not from the tokenizer's checkpoint.
fn ldp_inputs(
    cfg: &RdpConfig,
    data: &RdpDataset,
    tokenizer: &rdp::TokenizerConfig,
) -> Result<(Vec<String>, rdp::LdpConfig), TrainError> {
    let prompts: Vec<String> = match cfg.model.task_conditioning {
        true => data
            .episodes()
            .iter()
            .map(|e| e.prompt.clone())
            .collect::<std::collections::BTreeSet<_>>()
            .into_iter()
            .collect(),
        false => Vec::new(),
    };
    let ldp = ldp_config(cfg, tokenizer, tokenizer.tactile_dim, prompts.len())?;
    Ok((prompts, ldp))
}

fn model_error(what: &'static str) -> impl FnOnce(rdp::RdpError) -> TrainError {
    move |e| TrainError::Data { what: what.into(), detail: e.to_string() }
}

/// A stage's schedule.
fn schedule(l: &RdpLoop, samples: usize, seed: u64) -> Schedule {
    Schedule {
        samples,
        per_step: l.batch_size,
        epochs: l.epochs,
        max_steps: l.max_steps,
        seed,
        eval_every: l.eval_every,
        checkpoint_every: l.checkpoint_every,
    }
}

/// What both stages share: the data, the split, the evaluation windows.
struct Common<'a> {
    cfg: &'a RdpConfig,
    data: RdpDataset,
    train: Vec<usize>,
    eval: Vec<usize>,
    stats: tactile_io::stats::DatasetStats,
    config_toml: String,
    split: crate::stage1::Split,
    device: Device,
}

/// One optimizer step of `model` on `loss` over the shards of `workers`, summed over the ranks
/// of the job, at `(learning rate, gradient-norm clip)`; returns the updated model, the
/// `TERMS` loss terms `loss` gives and the gradient norm.
fn optimizer_step<const TERMS: usize, M, F>(
    folder: &RunFolder,
    workers: &Workers,
    model: &mut Trained<M>,
    optim: &mut ModuleOptimizer,
    n: usize,
    (lr, max_grad_norm): (f64, f32),
    loss: F,
) -> Result<([f64; TERMS], f32), TrainError>
where
    M: Module + Clone + Send + Sync,
    F: Fn(&M, std::ops::Range<usize>) -> Result<(Tensor<1>, [f64; TERMS]), TrainError> + Sync,
{
    let world = folder.world;
    let mine = crate::distributed::rank_rows(n, world.rank(), world.size());
    let (grads, shards) = match mine.is_empty() {
        true => (GradientsParams::new(), Vec::new()),
        false => workers.gradients(model.get(), mine.len(), Precision::F32, |replica, rows| {
            let rows = mine.start + rows.start..mine.start + rows.end;
            let share = rows.len() as f64 / n as f64;
            let (l, terms) = loss(replica, rows)?;
            Ok::<_, TrainError>((l.mul_scalar(share), terms.map(|t| t * share)))
        })?,
    };
    let mut terms = shards.into_iter().fold([0f64; TERMS], |mut acc, t| {
        acc.iter_mut().zip(t).for_each(|(a, v)| *a += v);
        acc
    });
    world.all_reduce_sum_f64("the rdp loss all-reduce", &mut terms)?;
    let mut grads = crate::distributed::all_reduce_gradients(model.get(), grads, world)?;
    let grad_norm = clip_global_norm(model.get(), &mut grads, max_grad_norm);
    model.optimize(optim, lr, grads);
    Ok((terms, grad_norm))
}

/// Held-out errors in physical units, summed over evaluation batches: the mean absolute error
/// of the arm over J1..J6 in degrees and of the gripper in millimetres, per action.
#[derive(Default)]
struct PhysicalErrors {
    arm_deg: f64,
    gripper_mm: f64,
    actions: usize,
}

impl PhysicalErrors {
    /// Adds `predicted` against `truth` (both `[B, T, 7]` in the action encoding). Every
    /// encoding adds the joints at "now" after scaling, so decoding both relative to zero gives
    /// their difference exactly.
    fn add(&mut self, c: &Common, spec: &RdpSpec, predicted: Tensor<3>, truth: Tensor<3>) -> Result<(), TrainError> {
        let decode = |t: Tensor<3>| -> Result<Vec<f32>, TrainError> {
            let mut v = crate::host_values(t, "rdp actions")?;
            let zero = [0f32; 7];
            for row in v.chunks_mut(7) {
                spec.actions.decode(&c.stats, row, &zero).map_err(crate::caused("rdp actions"))?;
            }
            Ok(v)
        };
        let (p, t) = (decode(predicted)?, decode(truth)?);
        for (a, b) in p.chunks(7).zip(t.chunks(7)) {
            self.arm_deg += (0..6).map(|j| f64::from((a[j] - b[j]).abs()).to_degrees()).sum::<f64>() / 6.0;
            self.gripper_mm += f64::from((a[6] - b[6]).abs()) * 1000.0;
            self.actions += 1;
        }
        Ok(())
    }

    /// The two means as metric columns `<prefix>arm_deg` and `<prefix>gripper_mm`.
    fn columns(&self, prefix: &str) -> [(String, f64); 2] {
        let n = self.actions.max(1) as f64;
        [(format!("{prefix}arm_deg"), self.arm_deg / n), (format!("{prefix}gripper_mm"), self.gripper_mm / n)]
    }
}

/// The tokenizer's part of the shared loop.
struct TokenizerRun<'a> {
    c: &'a Common<'a>,
    folder: &'a RunFolder,
    spec: &'a RdpSpec,
    workers: Workers,
    model: Trained<Tokenizer>,
    optim: ModuleOptimizer,
    sched: Schedule,
}

impl Stage for TokenizerRun<'_> {
    fn step(&mut self, step: u64, _epoch: u64, batch: &[usize]) -> Result<StepMetrics, TrainError> {
        let idx: Vec<usize> = batch.iter().map(|&i| self.c.train[i]).collect();
        let ad = self.c.device.clone().autodiff();
        let b = self.c.data.batch(&idx, false, &ad)?;
        let t = &self.spec.tokenizer;
        let eps = standard_normal_tensor(
            &mut rng(self.c.cfg.seed, step, b"rdp-at"),
            [idx.len(), t.embed_channels, t.latent_steps()],
            &ad,
        );
        let l = &self.c.cfg.tokenizer;
        let lr = l.optim.lr_at(step, self.sched.total());
        let (terms, grad_norm) = optimizer_step(
            self.folder,
            &self.workers,
            &mut self.model,
            &mut self.optim,
            idx.len(),
            (lr, l.optim.max_grad_norm),
            |m, rows| {
                let r = b.rows(rows.clone());
                let out = m.loss_with(r.actions, r.tactile, eps.clone().narrow(0, rows.start, rows.len()));
                let v = |x: &Tensor<1>| f64::from(x.clone().into_scalar::<f32>());
                let terms = [v(&out.total), v(&out.l1), v(&out.kl)];
                Ok((out.total, terms))
            },
        )?;
        let row = vec![
            ("loss".into(), terms[0]),
            ("l1".into(), terms[1]),
            ("kl".into(), terms[2]),
            ("lr".into(), lr),
            ("grad_norm".into(), f64::from(grad_norm)),
        ];
        Ok(StepMetrics { row, loss: terms[0], samples: idx.len(), message: format!("l1 {:.4}", terms[1]) })
    }

    fn evaluate(&mut self, step: u64) -> Result<Row, TrainError> {
        let model = self.model.get().valid();
        let (mut l1, mut mse, mut phys) = (0.0, 0.0, PhysicalErrors::default());
        for chunk in self.c.eval.chunks(64) {
            let b = self.c.data.batch(chunk, false, &self.c.device)?;
            let recon = model.reconstruct(b.actions.clone(), b.tactile);
            phys.add(self.c, self.spec, recon.clone(), b.actions.clone())?;
            let d = recon - b.actions;
            let n = chunk.len() as f64;
            l1 += n * f64::from(d.clone().abs().mean().into_scalar::<f32>());
            mse += n * f64::from(d.powi_scalar(2).mean().into_scalar::<f32>());
        }
        let n = self.c.eval.len().max(1) as f64;
        let mut row = vec![("step".into(), step as f64), ("l1".into(), l1 / n), ("mse".into(), mse / n)];
        row.extend(phys.columns(""));
        Ok(row)
    }

    fn save(&mut self, step: u64) -> Result<PathBuf, TrainError> {
        let model = self.model.get();
        let mut info = CheckpointInfo::new("rdp_tokenizer", step, step / self.sched.steps_per_epoch());
        info.extra =
            serde_json::json!({ EXTRA_KEY: self.spec, "split": self.c.split, "total_steps": self.sched.total() });
        let bytes = self.optim.into_bytes().map_err(crate::caused("optimizer state"))?;
        let keep = self.c.cfg.tokenizer.keep_checkpoints;
        Ok(self.folder.ckpts.save_with_files(
            &info,
            model,
            &self.c.config_toml,
            &self.c.stats,
            Some(&bytes),
            keep,
            &[],
        )?)
    }
}

/// The frozen tokenizer and what the latent policy's loss reads.
struct Frozen<'a> {
    c: &'a Common<'a>,
    spec: &'a RdpSpec,
    tokenizer: Tokenizer,
}

impl Frozen<'_> {
    /// The range-normalized posterior samples `[B, T', C]` of a batch's chunks (the frozen
    /// tokenizer on the plain device, the batch's chunks taken off the autodiff graph), drawn
    /// with `eps` (on the plain device).
    fn latents(&self, b: &RdpBatch, eps: Tensor<3>) -> Tensor<3> {
        let post = self.tokenizer.encode(b.actions.clone().without_autodiff());
        self.spec.latent_range.apply_tensor(post.sample_with(eps).swap_dims(1, 2))
    }

    /// The noise MSE of `model` on the batch `b` with the draws of `counter`.
    fn loss(&self, model: &LatentDiffusionPolicy, b: &RdpBatch, counter: u64) -> Result<Tensor<1>, TrainError> {
        let (n, device) = (b.len(), b.actions.device());
        let t = &self.spec.tokenizer;
        let mut r = rng(self.c.cfg.seed, counter, b"rdp-ldp");
        let eps = standard_normal_tensor(&mut r, [n, t.embed_channels, t.latent_steps()], &self.c.device);
        let latents = self.latents(b, eps);
        let noise = standard_normal_tensor(&mut r, latents.dims(), &device);
        let steps: Vec<usize> = (0..n).map(|_| r.random_range(0..self.spec.ldp.train_steps)).collect();
        let cond = model.condition(&b.images, b.low_dim.clone()).map_err(model_error("rdp condition"))?;
        Ok(model.loss(latents, noise, &steps, cond))
    }

    /// The chunks `model` generates for the batch (DDIM from seeded noise), decoded with each
    /// window's tactile signal: `[B, T, 7]` in the action encoding.
    fn generate(&self, model: &LatentDiffusionPolicy, b: &RdpBatch, counter: u64) -> Result<Tensor<3>, TrainError> {
        let device = b.actions.device();
        let (ls, lc) = (self.spec.ldp.latent_steps, self.spec.ldp.latent_channels);
        let noise = standard_normal_tensor(&mut rng(self.c.cfg.seed, counter, b"rdp-gen"), [b.len(), ls, lc], &device);
        let cond = model.condition(&b.images, b.low_dim.clone()).map_err(model_error("rdp condition"))?;
        let z = self.spec.latent_range.invert_tensor(model.sample(noise, cond)).swap_dims(1, 2);
        Ok(self.tokenizer.decode(self.tokenizer.code(z), b.tactile.clone()))
    }
}

/// The latent policy's part of the shared loop.
struct LdpRun<'a> {
    frozen: Frozen<'a>,
    folder: &'a RunFolder,
    tokenizer_bytes: Vec<u8>,
    workers: Workers,
    model: Trained<LatentDiffusionPolicy>,
    ema: Ema<LatentDiffusionPolicy>,
    optim: ModuleOptimizer,
    sched: Schedule,
}

impl Stage for LdpRun<'_> {
    fn step(&mut self, step: u64, _epoch: u64, batch: &[usize]) -> Result<StepMetrics, TrainError> {
        let c = self.frozen.c;
        let idx: Vec<usize> = batch.iter().map(|&i| c.train[i]).collect();
        let ad = c.device.clone().autodiff();
        let b = c.data.batch(&idx, true, &ad)?;
        let l = &c.cfg.ldp;
        let lr = l.optim.lr_at(step, self.sched.total());
        let frozen = &self.frozen;
        let (terms, grad_norm) = optimizer_step(
            self.folder,
            &self.workers,
            &mut self.model,
            &mut self.optim,
            idx.len(),
            (lr, l.optim.max_grad_norm),
            |m, rows| {
                // The draws are the whole batch's, so a shard sees its rows' own.
                let sub = b.rows(rows.clone());
                let loss = frozen.loss(m, &sub, step.wrapping_mul(1 << 20) + rows.start as u64)?;
                let v = f64::from(loss.clone().into_scalar::<f32>());
                Ok((loss, [v]))
            },
        )?;
        self.ema.update(&self.model.get().valid(), step);
        let row = vec![("loss".into(), terms[0]), ("lr".into(), lr), ("grad_norm".into(), f64::from(grad_norm))];
        Ok(StepMetrics { row, loss: terms[0], samples: idx.len(), message: format!("loss {:.4}", terms[0]) })
    }

    fn evaluate(&mut self, step: u64) -> Result<Row, TrainError> {
        let c = self.frozen.c;
        let model = self.ema.model();
        let lead = self.frozen.spec.lead;
        let (mut mse, mut l1, mut phys) = (0.0, 0.0, PhysicalErrors::default());
        for (k, chunk) in c.eval.chunks(32).enumerate() {
            let b = c.data.batch(chunk, true, &c.device)?;
            let n = chunk.len() as f64;
            let counter = u64::MAX - k as u64;
            mse += n * f64::from(self.frozen.loss(model, &b, counter)?.into_scalar::<f32>());
            let h = b.actions.dims()[1];
            let generated = self.frozen.generate(model, &b, counter)?.narrow(1, lead, h - lead);
            let truth = b.actions.narrow(1, lead, h - lead);
            phys.add(c, self.frozen.spec, generated.clone(), truth.clone())?;
            l1 += n * f64::from((generated - truth).abs().mean().into_scalar::<f32>());
        }
        let n = c.eval.len().max(1) as f64;
        let mut row = vec![("step".into(), step as f64), ("loss".into(), mse / n), ("action_l1".into(), l1 / n)];
        row.extend(phys.columns("action_"));
        Ok(row)
    }

    fn save(&mut self, step: u64) -> Result<PathBuf, TrainError> {
        let c = self.frozen.c;
        let model = self.model.get();
        let mut info = CheckpointInfo::new("rdp", step, step / self.sched.steps_per_epoch());
        info.extra = serde_json::json!({
            EXTRA_KEY: self.frozen.spec,
            "split": c.split,
            "total_steps": self.sched.total(),
            "weights": "moving average",
            "ema_decay": c.cfg.ema_decay,
        });
        let bytes = self.optim.into_bytes().map_err(crate::caused("optimizer state"))?;
        let raw = checkpoint::weights_bytes(model, Path::new(RAW_WEIGHTS_FILE))?;
        let files: Vec<(&str, &[u8])> = vec![(TOKENIZER_FILE, &self.tokenizer_bytes), (RAW_WEIGHTS_FILE, &raw)];
        let keep = c.cfg.ldp.keep_checkpoints;
        Ok(self.folder.ckpts.save_with_files(
            &info,
            self.ema.model(),
            &c.config_toml,
            &c.stats,
            Some(&bytes),
            keep,
            &files,
        )?)
    }
}

/// Trains RDP as `cfg` says: the tokenizer, then the latent policy; returns the report (also
/// written to `<output_dir>/report.json`).
pub fn train(cfg: &RdpConfig, opts: &RunOptions) -> Result<RdpReport, TrainError> {
    let threads = cfg.tokenizer.threads.max(cfg.ldp.threads) * cfg.tokenizer.workers.max(cfg.ldp.workers).max(1);
    rayon_pool(threads)?.install(|| train_inner(cfg, opts))
}

fn check(cfg: &RdpConfig) -> Result<(), TrainError> {
    for (name, l) in [("tokenizer", &cfg.tokenizer), ("ldp", &cfg.ldp)] {
        if l.batch_size == 0 {
            return Err(config::ConfigError::Invalid(format!("{name}.batch_size must be at least 1")).into());
        }
    }
    if cfg.model.action_steps == 0 || cfg.model.pca_components == 0 {
        return Err(config::ConfigError::Invalid(
            "model.action_steps and model.pca_components must be at least 1".into(),
        )
        .into());
    }
    crate::ema::check_decay(cfg.ema_decay)
}

fn train_inner(cfg: &RdpConfig, opts: &RunOptions) -> Result<RdpReport, TrainError> {
    let started = Instant::now();
    check(cfg)?;
    let config_toml = config::to_toml(cfg)?;
    let tok_folder = RunFolder::open(cfg.tokenizer_dir(), opts, "the RDP tokenizer")?;
    let ldp_folder = RunFolder::open(cfg.ldp_dir(), opts, "the RDP latent policy")?;
    let plain = opts.device.clone();
    let s1 = FrozenStage1::open(Path::new(&cfg.data.stage1), &plain)?;
    let episodes = episode_files(Path::new(&cfg.data.dir))?;
    let encoder = saf::appearance::VideoEncoder::Pooled(saf::appearance::PooledUnshuffle::DEFAULT);
    let video = VideoSource { encoder: &encoder, clips: None };
    let (latents, _) = episode_latents(&cfg.data, &episodes, &s1, video, None, &tok_folder, opts)?;
    let tasks: Vec<String> = latents.iter().map(|e| e.task.clone()).collect();
    let (train_eps, held_eps) = split_by_task(&tasks, cfg.data.held_out_fraction, cfg.seed);
    let names = |ix: &[usize]| crate::stage2::file_names(&episodes, ix);
    let split = crate::stage1::Split { train: names(&train_eps), held_out: names(&held_eps) };
    let window = Window { lead: 3, horizon: 32, obs_lags: vec![2, 0] };
    let data = RdpDataset::new(latents, &s1.ck.stats, window, cfg.data.chunk_stride as usize, 4)?;
    let train = data.samples_of(&train_eps);
    if train.is_empty() {
        return Err(TrainError::Data { what: cfg.data.dir.clone(), detail: "no training windows".into() });
    }
    // A resumed run keeps the spec its tokenizer was trained in.
    let carried = match &tok_folder.resume_from {
        Some(dir) => Some(spec_of(&Checkpoint::open(dir)?)?),
        None => None,
    };
    let (spec, pca_on) = match carried {
        Some(spec) => (spec, if held_eps.is_empty() { "training" } else { "held-out" }.to_string()),
        None => fit_spec(cfg, &data, &train_eps, &held_eps, &train)?,
    };
    let data = data.with_actions(spec.actions.clone()).with_inputs(&spec)?;
    let held = data.samples_of(&held_eps);
    let (pool, evaluated_on) = if held.is_empty() { (train.clone(), "training") } else { (held.clone(), "held-out") };
    let k = (cfg.data.eval_samples as usize).clamp(1, pool.len().max(1));
    let eval: Vec<usize> = (0..k).map(|i| pool[i * pool.len() / k]).collect();
    let mut common =
        Common { cfg, data, train, eval, stats: s1.ck.stats.clone(), config_toml, split, device: plain.clone() };

    let tokenizer = train_tokenizer(&common, &tok_folder, &spec, opts)?;
    let windows = [common.train.len(), held.len()];
    let report = |tokenizer, ldp| RdpReport {
        run_dir: PathBuf::from(&cfg.output_dir),
        tokenizer,
        ldp,
        windows,
        pca_fitted_on: pca_on.clone(),
        evaluated_on: evaluated_on.into(),
        wall_s: started.elapsed().as_secs_f64(),
    };
    let out = RunFolder::for_report(PathBuf::from(&cfg.output_dir), "RDP");
    // The latent policy learns the finished tokenizer's latents: an interrupted tokenizer run
    // (`stop_after`) stops here, and `--resume` goes on from it.
    if tokenizer.steps < schedule(&cfg.tokenizer, common.train.len(), cfg.seed).total() {
        return out.report(|| Ok(report(tokenizer, RdpStageReport::default())));
    }
    let at_ckpt = Checkpoint::open(&tokenizer.checkpoint)?;
    let trained =
        init::with_path_ids(at_ckpt.load_weights(spec.tokenizer.init(&plain).map_err(model_error("rdp tokenizer"))?)?);
    let tokenizer_bytes = checkpoint::weights_bytes(&trained, Path::new(TOKENIZER_FILE))?;
    let mut spec = spec;
    spec.latent_range = fit_latent_range(&common, &trained, &spec)?;
    match &ldp_folder.resume_from {
        // A resumed latent policy keeps the inputs it was trained with.
        Some(dir) => {
            let at = spec_of(&Checkpoint::open(dir)?)?;
            (spec.latent_range, spec.prompts, spec.ldp) = (at.latent_range, at.prompts, at.ldp);
        }
        None => (spec.prompts, spec.ldp) = ldp_inputs(cfg, &common.data, &spec.tokenizer)?,
    }
    common.data.set_tasks(&spec)?;
    let ldp = train_ldp(&common, &ldp_folder, &spec, trained, tokenizer_bytes, opts)?;
    out.report(|| Ok(report(tokenizer, ldp)))
}

/// The RDP spec an RDP checkpoint (either stage's) carries.
pub fn spec_of(ck: &Checkpoint) -> Result<RdpSpec, TrainError> {
    let v = ck.info.extra.get(EXTRA_KEY).cloned().ok_or_else(|| TrainError::Data {
        what: ck.dir.display().to_string(),
        detail: "not an RDP checkpoint (no \"rdp\" spec in info.json)".into(),
    })?;
    serde_json::from_value(v).map_err(crate::caused(ck.dir.join(checkpoint::INFO_FILE).display().to_string()))
}

/// One seeded posterior sample per training window, their per-channel range (RDP's latent
/// normalizer).
fn fit_latent_range(c: &Common, tokenizer: &Tokenizer, spec: &RdpSpec) -> Result<RangeNormalizer, TrainError> {
    let ch = spec.tokenizer.embed_channels;
    let mut rows = Vec::new();
    for (k, chunk) in c.train.chunks(256).enumerate() {
        let b = c.data.batch(chunk, false, &c.device)?;
        let post = tokenizer.encode(b.actions);
        let eps = standard_normal_tensor(&mut rng(c.cfg.seed, k as u64, b"rdp-range"), post.mean.dims(), &c.device);
        let z = post.sample_with(eps).swap_dims(1, 2); // [B, T', C]
        let v = crate::host_values(z, "rdp latents")?;
        rows.extend(v.chunks(ch).map(<[f32]>::to_vec));
    }
    RangeNormalizer::fit(&rows).map_err(model_error("rdp latent range"))
}

fn train_tokenizer(
    c: &Common,
    folder: &RunFolder,
    spec: &RdpSpec,
    opts: &RunOptions,
) -> Result<RdpStageReport, TrainError> {
    let l = &c.cfg.tokenizer;
    folder.claim(opts, &c.config_toml, |_| Ok(()))?;
    let ad = c.device.clone().autodiff();
    let model = init::seeded(spec.tokenizer.init(&ad).map_err(model_error("rdp tokenizer"))?, c.cfg.seed)?;
    let (mut model, mut optim, mut step) = (model, l.optim.adamw(), 0);
    if let Some(dir) = &folder.resume_from {
        (model, optim, step) = resume(dir, model, optim)?;
    }
    let sched = schedule(l, c.train.len(), c.cfg.seed);
    let logs = folder.logs(
        &["step", "loss", "l1", "kl", "lr", "grad_norm", "samples_per_s"],
        &["step", "l1", "mse", "arm_deg", "gripper_mm"],
        step,
    )?;
    let workers = Workers::new(l.workers, l.threads)?;
    let mut run = TokenizerRun { c, folder, spec, workers, model: Trained::new(model), optim, sched };
    let out = stage_loop::run(&mut run, folder, sched, step, logs, opts, "rdp tokenizer")?;
    let report = stage_report(folder, &out)?;
    if folder.root {
        figure(&folder.dir, "RDP tokenizer", &["l1"], "held-out L1 (encoded actions)")?;
    }
    Ok(report)
}

fn train_ldp(
    c: &Common,
    folder: &RunFolder,
    spec: &RdpSpec,
    tokenizer: Tokenizer,
    tokenizer_bytes: Vec<u8>,
    opts: &RunOptions,
) -> Result<RdpStageReport, TrainError> {
    let l = &c.cfg.ldp;
    folder.claim(opts, &c.config_toml, |_| Ok(()))?;
    let ad = c.device.clone().autodiff();
    let model = init::seeded(spec.ldp.init(&ad).map_err(model_error("rdp latent policy"))?, c.cfg.seed)?;
    let (mut model, mut optim, mut step) = (model, l.optim.adamw(), 0);
    let mut averaged = None;
    if let Some(dir) = &folder.resume_from {
        (model, optim, step) = resume(dir, model, optim)?;
        averaged = Some(model.valid());
        if let Some(raw) = Checkpoint::open(dir)?.file(RAW_WEIGHTS_FILE) {
            model = init::with_path_ids(checkpoint::load_weights_file(&raw, model)?);
        }
    }
    let ema = Ema::new(averaged.unwrap_or_else(|| model.valid()), c.cfg.ema_decay)?;
    let sched = schedule(l, c.train.len(), c.cfg.seed ^ 0x1d9);
    let logs = folder.logs(
        &["step", "loss", "lr", "grad_norm", "samples_per_s"],
        &["step", "loss", "action_l1", "action_arm_deg", "action_gripper_mm"],
        step,
    )?;
    let workers = Workers::new(l.workers, l.threads)?;
    let frozen = Frozen { c, spec, tokenizer };
    let mut run = LdpRun { frozen, folder, tokenizer_bytes, workers, model: Trained::new(model), ema, optim, sched };
    let out = stage_loop::run(&mut run, folder, sched, step, logs, opts, "rdp policy")?;
    let report = stage_report(folder, &out)?;
    if folder.root {
        figure(&folder.dir, "RDP latent diffusion policy", &["loss", "action_l1"], "held-out")?;
    }
    Ok(report)
}

fn stage_report(folder: &RunFolder, out: &stage_loop::Outcome) -> Result<RdpStageReport, TrainError> {
    let rows = match folder.root {
        true => read_rows(&folder.dir.join("eval.jsonl"))?,
        false => Vec::new(),
    };
    let strip = |r: &Row| r.iter().filter(|(k, _)| k != "step").cloned().collect();
    Ok(RdpStageReport {
        checkpoint: out.checkpoint.clone(),
        steps: out.steps,
        initial: rows.first().map(strip).unwrap_or_default(),
        last: rows.last().map(strip).unwrap_or_default(),
        samples_per_s: out.samples_per_s,
    })
}

/// `loss.{png,svg}`: the training loss and the held-out `terms` of a stage's run folder.
fn figure(dir: &Path, title: &str, terms: &[&str], y: &str) -> Result<(), TrainError> {
    let train = read_rows(&dir.join("train.jsonl"))?;
    let eval = read_rows(&dir.join("eval.jsonl"))?;
    let raw = column(&train, "loss");
    let window = (raw.len() / 50).max(1) | 1;
    let mut chart = plots::LineChart::new(title, "optimizer step", y).log_y().with(plots::Series::new(
        format!("train loss (moving mean of {window})"),
        crate::metrics::smooth(&raw, window),
    ));
    for t in terms {
        chart = chart.with(plots::Series::new(format!("held-out {t}"), column(&eval, t)));
    }
    chart.save(dir.join("loss"))?;
    Ok(())
}
