//! The one training loop every stage runs (Stage 1, Stage 2, RDP's tokenizer and latent
//! policy): the run folder's claim, the seeded epoch order, the optimizer steps the stage takes,
//! the metrics logs, the evaluation and checkpoint cadence, the progress bar, and the report
//! rank 0 writes and every rank returns. What differs between stages (the batches, the step,
//! the evaluation, the checkpoint's contents, the report) sits behind [`Stage`].

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::optim::GradientsParams;
use checkpoint::CheckpointSet;
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::TrainError;
use crate::distributed::{Collective, Patience};
use crate::metrics::{MetricsLog, Row};
use crate::run::{RunOptions, check_run_dir, claim_run_dir, total_steps};

/// A run folder from the start of a run to its report: where it is, the checkpoint a resume
/// starts from, and the job's ranks (rank 0 alone writes).
pub(crate) struct RunFolder {
    /// The folder.
    pub dir: PathBuf,
    /// Its numbered checkpoints.
    pub ckpts: CheckpointSet,
    /// The checkpoint `--resume` continues from.
    pub resume_from: Option<PathBuf>,
    /// The job's ranks (one without `mpirun`).
    pub world: &'static dyn Collective,
    /// Whether this process is rank 0.
    pub root: bool,
    /// What the barriers and errors call this stage ("Stage 1", ...).
    pub stage: &'static str,
}

impl RunFolder {
    /// Reads `dir`'s state before any input is read: the checkpoint to resume from, or a refusal
    /// to start over a run without `--fresh`. Every rank reads it before rank 0 may claim it.
    pub(crate) fn open(dir: PathBuf, opts: &RunOptions, stage: &'static str) -> Result<Self, TrainError> {
        let ckpts = CheckpointSet::new(dir.join("checkpoints"));
        let resume_from = check_run_dir(&dir, &ckpts, opts)?;
        let world = crate::distributed::world();
        world.barrier(&format!("the start of {stage}"), Patience::Step)?;
        Ok(Self { dir, ckpts, resume_from, world, root: world.is_root(), stage })
    }

    /// A folder that only receives a report (a run of several stages): no checkpoints of its own.
    pub(crate) fn for_report(dir: PathBuf, stage: &'static str) -> Self {
        let world = crate::distributed::world();
        let ckpts = CheckpointSet::new(dir.join("checkpoints"));
        Self { dir, ckpts, resume_from: None, world, root: world.is_root(), stage }
    }

    /// Once the run's inputs are read and valid: rank 0 moves an earlier run aside under
    /// `--fresh`, creates the folder, writes `config.toml` and whatever `extra` writes; then
    /// every rank waits for it.
    pub(crate) fn claim(
        &self,
        opts: &RunOptions,
        config_toml: &str,
        extra: impl FnOnce(&Path) -> Result<(), TrainError>,
    ) -> Result<(), TrainError> {
        if self.root {
            claim_run_dir(&self.dir, opts)?;
            let path = self.dir.join("config.toml");
            std::fs::write(&path, config_toml).map_err(crate::io(&path, "writing"))?;
            extra(&self.dir)?;
        }
        self.world.barrier("rank 0's run folder", Patience::Step)
    }

    /// Rank 0's `train` and `eval` logs (`None` on the other ranks), keeping the rows up to the
    /// resumed checkpoint's `step`.
    pub(crate) fn logs(
        &self,
        train: &[&str],
        eval: &[&str],
        step: u64,
    ) -> Result<(Option<MetricsLog>, Option<MetricsLog>), TrainError> {
        let after = self.resume_from.as_ref().map(|_| step);
        let open = |name, cols| self.root.then(|| MetricsLog::open(&self.dir, name, cols, after)).transpose();
        Ok((open("train", train)?, open("eval", eval)?))
    }

    /// Rank 0 builds the report (figures included), writes it to `report.json` and releases
    /// the other ranks, which read and return it.
    pub(crate) fn report<R: Serialize + DeserializeOwned>(
        &self,
        build: impl FnOnce() -> Result<R, TrainError>,
    ) -> Result<R, TrainError> {
        let barrier = format!("rank 0's {} report", self.stage);
        let path = self.dir.join("report.json");
        if !self.root {
            self.world.barrier(&barrier, Patience::Phase)?;
            let text = std::fs::read_to_string(&path).map_err(crate::io(&path, "reading"))?;
            return serde_json::from_str(&text).map_err(crate::caused(path.display().to_string()));
        }
        let report = build()?;
        let json = serde_json::to_string_pretty(&report).map_err(crate::caused("report"))?;
        std::fs::write(&path, json).map_err(crate::io(&path, "writing"))?;
        self.world.barrier(&barrier, Patience::Phase)?;
        Ok(report)
    }
}

/// What one optimizer step of a stage measured.
pub(crate) struct StepMetrics {
    /// The training log's values (the loop adds `step` and `samples_per_s`).
    pub row: Row,
    /// The step's loss: a value that is not finite stops the run.
    pub loss: f64,
    /// Samples trained on.
    pub samples: usize,
    /// The progress bar's message (the loop appends the mean throughput so far).
    pub message: String,
}

/// The model a stage trains. An optimizer step moves it out and back in
/// ([`Trained::update`], [`Trained::optimize`]); a step that fails ends the run, so between
/// steps it is always there.
pub(crate) struct Trained<M>(Option<M>);

impl<M: burn::module::Module> Trained<M> {
    const BACK: &'static str = "a failed step ends the run, so the model is back after every step";

    pub(crate) fn new(model: M) -> Self {
        Self(Some(model))
    }

    /// The model.
    pub(crate) fn get(&self) -> &M {
        self.0.as_ref().expect(Self::BACK)
    }

    /// Replaces the model by what `f` makes of it, and returns `f`'s other output.
    pub(crate) fn update<R, E>(&mut self, f: impl FnOnce(M) -> Result<(M, R), E>) -> Result<R, E> {
        let (model, out) = f(self.0.take().expect(Self::BACK))?;
        self.0 = Some(model);
        Ok(out)
    }

    /// One step of `optim` at `lr` with `grads`.
    pub(crate) fn optimize(&mut self, optim: &mut burn::optim::ModuleOptimizer, lr: f64, grads: GradientsParams) {
        let model = self.0.take().expect(Self::BACK);
        self.0 = Some(optim.step(lr, model, grads));
    }
}

/// What differs between stages.
pub(crate) trait Stage {
    /// One optimizer step at `step` (of epoch `epoch`) on the training samples `batch`
    /// (indices into the training set, in this epoch's order).
    fn step(&mut self, step: u64, epoch: u64, batch: &[usize]) -> Result<StepMetrics, TrainError>;
    /// The evaluation log's row after `step` steps.
    fn evaluate(&mut self, step: u64) -> Result<Row, TrainError>;
    /// Saves a checkpoint after `step` steps (rank 0 only) and returns its folder.
    fn save(&mut self, step: u64) -> Result<PathBuf, TrainError>;
}

/// How a run's steps are laid out: `per_step` training samples per optimizer step, taken in
/// the seeded order of each epoch ([`crate::stage1::data::epoch_order`]).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Schedule {
    /// Training samples.
    pub samples: usize,
    /// Samples per optimizer step.
    pub per_step: usize,
    /// `train.epochs`.
    pub epochs: u64,
    /// `train.max_steps`.
    pub max_steps: u64,
    /// `train.seed`.
    pub seed: u64,
    /// `train.eval_every` (0: at the end only).
    pub eval_every: u64,
    /// `train.checkpoint_every` (0: at the end only).
    pub checkpoint_every: u64,
}

impl Schedule {
    /// Optimizer steps per epoch.
    pub(crate) fn steps_per_epoch(&self) -> u64 {
        self.samples.div_ceil(self.per_step.max(1)).max(1) as u64
    }

    /// Optimizer steps of the whole run.
    pub(crate) fn total(&self) -> u64 {
        total_steps(self.epochs, self.max_steps, self.steps_per_epoch())
    }
}

/// What the loop did.
pub(crate) struct Outcome {
    /// Steps done in total.
    pub steps: u64,
    /// The last checkpoint (a resumed run's own where no step was taken); on the other ranks,
    /// the folder rank 0 saves it to.
    pub checkpoint: PathBuf,
    /// Mean training throughput of this invocation, samples/s (0 without steps).
    pub samples_per_s: f64,
}

/// Runs `stage` from `step` to the schedule's end (or `opts.stop_after`): rank 0 writes an
/// evaluation row at step 0, then one training row per step, an evaluation row at the
/// cadence and at the end, and a checkpoint at the cadence and at the end. A step whose loss
/// is not finite stops the run.
pub(crate) fn run(
    stage: &mut dyn Stage,
    folder: &RunFolder,
    sched: Schedule,
    mut step: u64,
    logs: (Option<MetricsLog>, Option<MetricsLog>),
    opts: &RunOptions,
    label: &'static str,
) -> Result<Outcome, TrainError> {
    let (mut train_log, mut eval_log) = logs;
    let start = step;
    let (steps_per_epoch, total) = (sched.steps_per_epoch(), sched.total());
    if let (0, Some(log)) = (step, eval_log.as_mut()) {
        log.write(&stage.evaluate(0)?)?;
    }
    let bar = progress::bar(opts.progress && folder.root, total, label);
    bar.set_position(step);
    let (mut order_epoch, mut order) = (u64::MAX, Vec::new());
    let (mut trained, mut train_time) = (0usize, 0f64);
    let mut last_ckpt = folder.resume_from.clone();
    let stop = opts.stop_after.map_or(total, |s| s.min(total));
    let every = |n: u64, step: u64| n > 0 && step.is_multiple_of(n);
    while step < stop {
        let epoch = step / steps_per_epoch;
        if epoch != order_epoch {
            order = crate::stage1::data::epoch_order(sched.samples, sched.seed, epoch);
            order_epoch = epoch;
        }
        let pos = (step % steps_per_epoch) as usize * sched.per_step;
        let batch = &order[pos..(pos + sched.per_step).min(order.len())];
        let t0 = Instant::now();
        let out = stage.step(step, epoch, batch)?;
        let dt = t0.elapsed().as_secs_f64();
        if !out.loss.is_finite() {
            return Err(TrainError::Diverged { step, loss: out.loss as f32 });
        }
        step += 1;
        trained += out.samples;
        train_time += dt;
        if let Some(log) = train_log.as_mut() {
            let mut row: Row = vec![("step".into(), step as f64)];
            row.extend(out.row);
            row.push(("samples_per_s".into(), out.samples as f64 / dt.max(1e-9)));
            log.write(&row)?;
        }
        bar.set_position(step);
        bar.set_message(format!("{} | {:.1} samples/s", out.message, trained as f64 / train_time.max(1e-9)));
        let at_end = step == stop;
        if let Some(log) = eval_log.as_mut()
            && (at_end || every(sched.eval_every, step))
        {
            log.write(&stage.evaluate(step)?)?;
        }
        if folder.root && (at_end || every(sched.checkpoint_every, step)) {
            for log in [&mut train_log, &mut eval_log].into_iter().flatten() {
                log.flush()?;
            }
            last_ckpt = Some(stage.save(step)?);
        }
    }
    bar.finish_and_clear();
    for log in [&mut train_log, &mut eval_log].into_iter().flatten() {
        log.flush()?;
    }
    if folder.root && last_ckpt.is_none() {
        last_ckpt = Some(stage.save(step)?);
    }
    let samples_per_s = if train_time > 0.0 { trained as f64 / train_time } else { 0.0 };
    let checkpoint = match last_ckpt {
        Some(dir) if folder.root || step == start => dir,
        _ => folder.ckpts.dir_for(step),
    };
    Ok(Outcome { steps: step, checkpoint, samples_per_s })
}
