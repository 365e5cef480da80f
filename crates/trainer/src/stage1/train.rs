//! The Stage 1 loop: `E_SAF` + `R_tac` on single tactile frames with the SmoothL1 objective,
//! AdamW, warmup + cosine, global-norm clipping, held-out evaluation, atomic checkpoints and an
//! exact resume.

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::Device;
use checkpoint::{Checkpoint, CheckpointInfo};
use losses::objective::{Stage1Weights, stage1_loss};
use policy::spec::APPEARANCE_FILE;
use saf::appearance::Appearance;
use saf::network::{SafAutoencoder, SafInput};
use serde::{Deserialize, Serialize};
use tactile_io::payload::ContactThreshold;
use tactile_io::stats::DatasetStats;

use super::config::Stage1Config;
use super::data::{LoadOptions, Stage1Batch, TactileDataset, episode_files, split_by_task};
use crate::distributed::Collective;
use crate::metrics::{Row, column, read_rows, smooth};
use crate::optim::clip_global_norm;
use crate::parallel::Workers;
use crate::precision::{Precision, to_compute, to_f32};
pub use crate::run::RunOptions;
use crate::run::{rayon_pool, resume};
use crate::stage_loop::{self, RunFolder, Schedule, Stage, StepMetrics, Trained};
use crate::{TrainError, config, init};

/// Resolves a Stage 1 run folder to its latest checkpoint (or takes a checkpoint folder).
pub fn stage1_checkpoint(path: &Path) -> Result<PathBuf, TrainError> {
    checkpoint::resolve(path)?.ok_or_else(|| TrainError::Data {
        what: path.display().to_string(),
        detail: "no Stage 1 checkpoint (train one with `cargo xtask train --stage 1`)".into(),
    })
}

/// The appearance weights a Stage 1 run trains with: `model.appearance_weights`, an import folder
/// (its `vae.safetensors`) or a safetensors file; `None` for `pixel_unshuffle`.
fn configured_appearance(cfg: &Stage1Config) -> Result<Option<Vec<u8>>, TrainError> {
    if cfg.model.appearance != "wan_vae" {
        return Ok(None);
    }
    let given = Path::new(&cfg.model.appearance_weights);
    let path = if given.is_dir() { given.join(pretrained::folder::VAE_FILE) } else { given.to_path_buf() };
    std::fs::read(&path).map(Some).map_err(|source| TrainError::Io {
        path,
        op: "reading model.appearance_weights",
        source,
    })
}

/// The appearance encoder a Stage 1 checkpoint was trained with (`appearance` is its config's
/// `model.appearance`), on `device`, with the weights it carries (`files/appearance.safetensors`).
pub fn checkpoint_appearance(
    ck: &Checkpoint,
    appearance: &str,
    device: &Device,
) -> Result<(Appearance, Option<Vec<u8>>), TrainError> {
    let bytes = match ck.file(APPEARANCE_FILE) {
        Some(p) => Some(std::fs::read(&p).map_err(|source| TrainError::Io { path: p, op: "reading", source })?),
        None => None,
    };
    let source = ck.dir.join(checkpoint::FILES_DIR).join(APPEARANCE_FILE).display().to_string();
    let enc = Appearance::build(appearance, bytes.as_deref(), &source, device)
        .map_err(|e| TrainError::Data { what: ck.dir.display().to_string(), detail: e.to_string() })?;
    Ok((enc, bytes))
}

/// Mean Stage 1 loss terms over a set of frames (normalized units).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EvalLoss {
    /// Weighted total.
    pub total: f64,
    /// SmoothL1 of the force field.
    pub force: f64,
    /// SmoothL1 of the wrench.
    pub wrench: f64,
    /// SmoothL1 of the flow field.
    pub flow: f64,
}

/// What a finished run reports.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Stage1Report {
    /// The run folder.
    pub run_dir: PathBuf,
    /// The final checkpoint.
    pub checkpoint: PathBuf,
    /// Optimizer steps taken in total.
    pub steps: u64,
    /// Training frames and held-out frames.
    pub frames: [usize; 2],
    /// Which frames the evaluation losses are over: `held-out`, or `training` when the data has
    /// no held-out episodes (a single episode, or `data.held_out_fraction = 0`).
    pub evaluated_on: String,
    /// Held-out loss at initialization (step 0).
    pub initial: EvalLoss,
    /// Held-out loss at the end.
    pub last: EvalLoss,
    /// Wall time of this invocation, s.
    pub wall_s: f64,
    /// Training throughput of this invocation (frames per second of optimizer steps).
    pub samples_per_s: f64,
}

/// The names of the episodes of each split, saved with every checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Split {
    /// Training episodes (file names).
    pub train: Vec<String>,
    /// Held-out episodes (file names).
    pub held_out: Vec<String>,
}

const TRAIN_COLUMNS: [&str; 9] =
    ["step", "epoch", "lr", "loss", "force", "wrench", "flow", "grad_norm", "samples_per_s"];
const EVAL_COLUMNS: [&str; 5] = ["step", "loss", "force", "wrench", "flow"];

fn file_name(p: &Path) -> String {
    p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
}

/// Mean loss terms of `model` (a validation copy on a plain device) over `frames`.
pub fn held_out_loss(
    model: &SafAutoencoder,
    appearance: &Appearance,
    data: &TactileDataset,
    frames: &[usize],
    weights: Stage1Weights,
    device: &Device,
) -> EvalLoss {
    let mut sum = EvalLoss::default();
    for chunk in frames.chunks(64) {
        let batch = data.batch(chunk, device);
        let (_, recon) = model.forward(appearance, batch.input);
        let pred = losses::objective::TactileRecon { force: recon.force, flow: recon.flow, wrench: recon.wrench };
        let t = stage1_loss(pred, batch.target, weights);
        let n = chunk.len() as f64;
        sum.total += n * f64::from(t.total.into_scalar::<f32>());
        sum.force += n * f64::from(t.force.into_scalar::<f32>());
        sum.wrench += n * f64::from(t.wrench.into_scalar::<f32>());
        sum.flow += n * f64::from(t.flow.into_scalar::<f32>());
    }
    let n = frames.len().max(1) as f64;
    EvalLoss { total: sum.total / n, force: sum.force / n, wrench: sum.wrench / n, flow: sum.flow / n }
}

fn eval_row(step: u64, e: &EvalLoss) -> Row {
    vec![
        ("step".into(), step as f64),
        ("loss".into(), e.total),
        ("force".into(), e.force),
        ("wrench".into(), e.wrench),
        ("flow".into(), e.flow),
    ]
}

/// What one optimizer step measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOutput {
    /// Loss terms before the update: total, force, wrench, flow.
    pub terms: [f32; 4],
    /// Global gradient norm before clipping.
    pub grad_norm: f32,
    /// Learning rate used.
    pub lr: f64,
}

/// One Stage 1 optimizer step, this rank's part of it: `batch` holds this rank's rows of a
/// global batch of `global` frames ([`crate::distributed::rank_rows`]; all of it on one
/// process). Forward in `precision`, SmoothL1 objective in f32, backward over the data-parallel
/// shards of `workers` (every term is a mean over the global batch's frames, so a shard of
/// `n_s` frames weighs `n_s / global`), the gradients and terms summed over the ranks of
/// `world`, global-norm clipping to `max_grad_norm`, AdamW update with `lr` on the f32 weights
/// (the same update on every rank).
#[allow(clippy::too_many_arguments)]
pub fn train_step(
    world: &dyn Collective,
    workers: &Workers,
    appearance: &Appearance,
    precision: Precision,
    model: SafAutoencoder,
    optim: &mut ModuleOptimizer,
    batch: Stage1Batch,
    global: usize,
    weights: Stage1Weights,
    max_grad_norm: f32,
    lr: f64,
) -> Result<(SafAutoencoder, StepOutput), TrainError> {
    let n = batch.len();
    let (grads, shards) = if n == 0 {
        (GradientsParams::new(), Vec::new())
    } else {
        workers
            .gradients(&model, n, precision, |replica, rows| {
                let share = rows.len() as f64 / global.max(1) as f64;
                let shard = batch.rows(rows);
                let c = |x| to_compute(x, precision);
                let input =
                    SafInput { image: c(shard.input.image), force: c(shard.input.force), flow: c(shard.input.flow) };
                let (_, recon) = replica.forward(appearance, input);
                let pred = losses::objective::TactileRecon {
                    force: to_f32(recon.force),
                    flow: to_f32(recon.flow),
                    wrench: to_f32(recon.wrench),
                };
                let t = stage1_loss(pred, shard.target, weights);
                let terms = [
                    t.total.clone().into_scalar::<f32>(),
                    t.force.into_scalar::<f32>(),
                    t.wrench.into_scalar::<f32>(),
                    t.flow.into_scalar::<f32>(),
                ];
                Ok::<_, std::convert::Infallible>((t.total.mul_scalar(share), (terms, share)))
            })
            .unwrap_or_else(|never| match never {})
    };
    let mut terms = [0f64; 4];
    for (t, share) in shards {
        for (acc, v) in terms.iter_mut().zip(t) {
            *acc += share * f64::from(v);
        }
    }
    world.all_reduce_sum_f64("the Stage 1 loss all-reduce", &mut terms)?;
    let mut grads = crate::distributed::all_reduce_gradients(&model, grads, world)?;
    let grad_norm = clip_global_norm(&model, &mut grads, max_grad_norm);
    let model = optim.step(lr, model, grads);
    Ok((model, StepOutput { terms: terms.map(|t| t as f32), grad_norm, lr }))
}

/// Statistics for a run: the configured file, else the dataset's `stats.json`, else computed
/// over the training episodes (`true`: the caller saves it in the run folder).
fn run_stats(cfg: &Stage1Config, train_eps: &[PathBuf]) -> Result<(DatasetStats, bool), TrainError> {
    let data_dir = Path::new(&cfg.data.dir);
    let path =
        if cfg.data.stats.is_empty() { DatasetStats::path_for(data_dir) } else { PathBuf::from(&cfg.data.stats) };
    if path.exists() {
        return Ok((DatasetStats::load(&path)?, false));
    }
    if !cfg.data.stats.is_empty() {
        return Err(TrainError::Data { what: cfg.data.stats.clone(), detail: "statistics file not found".into() });
    }
    Ok((DatasetStats::compute(train_eps, Default::default(), cfg.data.clip_sigma)?, true))
}

/// Trains Stage 1 as `cfg` says and returns the report (also written to `report.json`).
pub fn train(cfg: &Stage1Config, opts: &RunOptions) -> Result<Stage1Report, TrainError> {
    cfg.validate()?;
    // Evaluation and encoding run here, on as many threads as the workers use together.
    let pool = rayon_pool(cfg.train.threads * cfg.train.workers.max(1))?;
    pool.install(|| train_inner(cfg, opts))
}

/// Stage 1's part of the shared loop ([`crate::stage_loop`]).
struct Stage1Run<'a> {
    cfg: &'a Stage1Config,
    folder: &'a RunFolder,
    workers: Workers,
    precision: Precision,
    appearance: [Appearance; 2],
    appearance_bytes: Option<Vec<u8>>,
    data: TactileDataset,
    train_frames: Vec<usize>,
    eval_frames: Vec<usize>,
    model: Trained<SafAutoencoder>,
    optim: ModuleOptimizer,
    last_eval: Option<EvalLoss>,
    split: Split,
    stats: DatasetStats,
    config_toml: String,
    sched: Schedule,
    device: Device,
}

impl Stage for Stage1Run<'_> {
    fn step(&mut self, step: u64, epoch: u64, batch: &[usize]) -> Result<StepMetrics, TrainError> {
        let idx: Vec<usize> = batch.iter().map(|&i| self.train_frames[i]).collect();
        let world = self.folder.world;
        // This rank's rows of the global batch.
        let mine = crate::distributed::rank_rows(idx.len(), world.rank(), world.size());
        let ad = self.device.clone().autodiff();
        let rows = self.data.batch(&idx[mine], &ad);
        let lr = self.cfg.optim.lr_at(step, self.sched.total());
        let out = self.model.update(|model| {
            train_step(
                world,
                &self.workers,
                &self.appearance[0],
                self.precision,
                model,
                &mut self.optim,
                rows,
                idx.len(),
                self.cfg.weights(),
                self.cfg.optim.max_grad_norm,
                lr,
            )
        })?;
        let [loss, force, wrench, flow] = out.terms.map(f64::from);
        let row: Row = vec![
            ("epoch".into(), epoch as f64),
            ("lr".into(), out.lr),
            ("loss".into(), loss),
            ("force".into(), force),
            ("wrench".into(), wrench),
            ("flow".into(), flow),
            ("grad_norm".into(), f64::from(out.grad_norm)),
        ];
        Ok(StepMetrics { row, loss, samples: idx.len(), message: format!("epoch {epoch} | loss {loss:.4}") })
    }

    fn evaluate(&mut self, step: u64) -> Result<Row, TrainError> {
        let model = self.model.get();
        let e = held_out_loss(
            &model.valid(),
            &self.appearance[1],
            &self.data,
            &self.eval_frames,
            self.cfg.weights(),
            &self.device,
        );
        self.last_eval = Some(e);
        Ok(eval_row(step, &e))
    }

    fn save(&mut self, step: u64) -> Result<PathBuf, TrainError> {
        let model = self.model.get();
        let mut info = CheckpointInfo::new("stage1", step, step / self.sched.steps_per_epoch());
        info.extra = serde_json::json!({
            "split": self.split,
            "held_out_loss": self.last_eval,
            "total_steps": self.sched.total(),
        });
        let bytes = self.optim.into_bytes().map_err(crate::caused("optimizer state"))?;
        let files: Vec<(&str, &[u8])> = self.appearance_bytes.iter().map(|b| (APPEARANCE_FILE, b.as_slice())).collect();
        let keep = self.cfg.train.keep_checkpoints;
        Ok(self.folder.ckpts.save_with_files(
            &info,
            model,
            &self.config_toml,
            &self.stats,
            Some(&bytes),
            keep,
            &files,
        )?)
    }
}

fn train_inner(cfg: &Stage1Config, opts: &RunOptions) -> Result<Stage1Report, TrainError> {
    let started = Instant::now();
    let folder = RunFolder::open(PathBuf::from(&cfg.output.dir), opts, "Stage 1")?;
    let config_toml = config::to_toml(cfg)?;

    // Data and split, read and validated before the run folder is touched.
    let episodes = episode_files(Path::new(&cfg.data.dir))?;
    let tasks = TactileDataset::tasks_of(&episodes)?;
    let (train_eps, held_eps) = split_by_task(&tasks, cfg.data.held_out_fraction, cfg.train.seed);
    let split = Split {
        train: train_eps.iter().map(|&i| file_name(&episodes[i])).collect(),
        held_out: held_eps.iter().map(|&i| file_name(&episodes[i])).collect(),
    };
    let train_paths: Vec<PathBuf> = train_eps.iter().map(|&i| episodes[i].clone()).collect();
    let (stats, computed) = run_stats(cfg, &train_paths)?;
    let bar = progress::bar(opts.progress && folder.root, episodes.len() as u64, "loading episodes");
    let options = LoadOptions {
        contact: ContactThreshold { force_n: cfg.data.contact_threshold_n },
        stride: cfg.data.frame_stride as usize,
    };
    let data = TactileDataset::load(&episodes, &stats, options, |done, _| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    let train_frames = data.frames_of(&train_eps);
    let held_frames = data.frames_of(&held_eps);
    if train_frames.is_empty() {
        return Err(TrainError::Data {
            what: cfg.data.dir.clone(),
            detail: "no training frames after the split".into(),
        });
    }
    // The frozen appearance encoder, on both devices: a resumed run takes the weights its
    // checkpoint carries.
    let appearance_bytes = match &folder.resume_from {
        Some(dir) => checkpoint_appearance(&Checkpoint::open(dir)?, &cfg.model.appearance, &opts.device)?.1,
        None => configured_appearance(cfg)?,
    };
    let build = |device: &Device| {
        Appearance::build(&cfg.model.appearance, appearance_bytes.as_deref(), &cfg.model.appearance_weights, device)
            .map_err(|e| TrainError::Data { what: "model.appearance_weights".into(), detail: e.to_string() })
    };
    let ad = opts.device.clone().autodiff();
    let appearance = [build(&ad)?, build(&opts.device)?];
    folder.claim(opts, &config_toml, |dir| match computed {
        true => Ok(stats.save(dir.join(tactile_io::stats::STATS_FILE))?),
        false => Ok(()),
    })?;

    // Model and optimizer.
    let mut model = init::seeded(cfg.saf().init_autoencoder(&ad), cfg.train.seed)?;
    let mut optim = cfg.optim.adamw();
    let mut step = 0u64;
    if let Some(dir) = &folder.resume_from {
        (model, optim, step) = resume(dir, model, optim)?;
    }
    let sched = Schedule {
        samples: train_frames.len(),
        per_step: cfg.train.batch_size,
        epochs: cfg.train.epochs,
        max_steps: cfg.train.max_steps,
        seed: cfg.train.seed,
        eval_every: cfg.train.eval_every,
        checkpoint_every: cfg.train.checkpoint_every,
    };
    let logs = folder.logs(&TRAIN_COLUMNS, &EVAL_COLUMNS, step)?;
    let (eval_frames, evaluated_on) =
        if held_frames.is_empty() { (train_frames.clone(), "training") } else { (held_frames.clone(), "held-out") };
    let mut run = Stage1Run {
        cfg,
        folder: &folder,
        workers: Workers::new(cfg.train.workers, cfg.train.threads)?,
        precision: Precision::resolve(&cfg.train.precision, &ad)?,
        appearance,
        appearance_bytes,
        data,
        train_frames,
        eval_frames,
        model: Trained::new(model),
        optim,
        last_eval: None,
        split,
        stats,
        config_toml,
        sched,
        device: opts.device.clone(),
    };
    let out = stage_loop::run(&mut run, &folder, sched, step, logs, opts, "stage 1")?;
    folder.report(|| {
        let eval_rows = read_rows(&folder.dir.join("eval.jsonl"))?;
        write_figures(&folder.dir)?;
        Ok(Stage1Report {
            run_dir: folder.dir.clone(),
            checkpoint: out.checkpoint.clone(),
            steps: out.steps,
            frames: [run.train_frames.len(), held_frames.len()],
            evaluated_on: evaluated_on.into(),
            initial: eval_rows.first().map(row_loss).unwrap_or_default(),
            last: eval_rows.last().map(row_loss).unwrap_or_default(),
            wall_s: started.elapsed().as_secs_f64(),
            samples_per_s: out.samples_per_s,
        })
    })
}

fn row_loss(r: &Row) -> EvalLoss {
    let get = |k: &str| r.iter().find(|(n, _)| n == k).map(|p| p.1).unwrap_or(f64::NAN);
    EvalLoss { total: get("loss"), force: get("force"), wrench: get("wrench"), flow: get("flow") }
}

/// Draws `loss.{png,svg}` (training and held-out totals) and `loss_terms.{png,svg}` (held-out
/// per head) from a run folder's metrics.
pub fn write_figures(run_dir: &Path) -> Result<(), TrainError> {
    let train = read_rows(&run_dir.join("train.jsonl"))?;
    let eval = read_rows(&run_dir.join("eval.jsonl"))?;
    let raw = column(&train, "loss");
    let window = (raw.len() / 50).max(1) | 1;
    let chart = plots::LineChart::new("Stage 1 (SAF) loss", "optimizer step", "SmoothL1, weighted (normalized units)")
        .log_y()
        .with(plots::Series::new(format!("train (moving mean of {window})"), smooth(&raw, window)))
        .with(plots::Series::new("held-out", column(&eval, "loss")));
    chart.save(run_dir.join("loss"))?;
    let mut terms =
        plots::LineChart::new("Stage 1 held-out loss per head", "optimizer step", "SmoothL1 (normalized units)")
            .log_y();
    for head in ["force", "wrench", "flow"] {
        terms = terms.with(plots::Series::new(head, column(&eval, head)));
    }
    terms.save(run_dir.join("loss_terms"))?;
    Ok(())
}
