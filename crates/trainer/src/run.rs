//! Pieces of a training run shared by both stages: the kernel thread pool and progress bars.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use checkpoint::{Checkpoint, CheckpointSet};
use indicatif::{ProgressBar, ProgressStyle};

use crate::TrainError;
use crate::stage1::RunOptions;

/// A rayon pool of `threads` threads (0 = all cores) for the CPU kernels of a run.
pub(crate) fn rayon_pool(threads: usize) -> Result<rayon::ThreadPool, TrainError> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| TrainError::Data { what: "train.threads".into(), detail: e.to_string() })
}

/// A progress bar on stderr (hidden when `show` is false).
pub(crate) fn progress_bar(show: bool, len: u64, what: &'static str) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len);
    let style = ProgressStyle::with_template("{prefix:>16} [{bar:30}] {pos}/{len} {elapsed_precise} (eta {eta}) {msg}")
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
    bar.set_style(style);
    bar.set_prefix(what);
    bar
}

/// Applies `--fresh` / `--resume` to a run folder: returns the checkpoint to resume from, and
/// refuses to start over a run that has checkpoints unless told to. Creates the folder.
pub(crate) fn prepare_run_dir(
    run_dir: &Path,
    ckpts: &CheckpointSet,
    opts: &RunOptions,
) -> Result<Option<PathBuf>, TrainError> {
    if opts.fresh && run_dir.exists() {
        std::fs::remove_dir_all(run_dir).map_err(crate::io(run_dir, "removing the earlier run"))?;
    }
    let resume_from = if opts.resume { ckpts.latest()? } else { None };
    if !opts.resume && !ckpts.steps()?.is_empty() {
        return Err(TrainError::RunExists { dir: run_dir.to_path_buf() });
    }
    std::fs::create_dir_all(run_dir).map_err(crate::io(run_dir, "creating"))?;
    Ok(resume_from)
}

/// Restores `model` and `optim` from the checkpoint in `dir` and returns them with its step.
pub(crate) fn resume<M: Module>(
    dir: &Path,
    model: M,
    optim: ModuleOptimizer,
) -> Result<(M, ModuleOptimizer, u64), TrainError> {
    let ckpt = Checkpoint::open(dir)?;
    let model = crate::init::with_path_ids(ckpt.load_weights(model)?);
    let bytes = ckpt.optimizer_state()?.ok_or_else(|| TrainError::Resume {
        dir: dir.to_path_buf(),
        detail: "the checkpoint has no optimizer state".into(),
    })?;
    let optim = optim
        .from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
        .map_err(|e| TrainError::Resume { dir: dir.to_path_buf(), detail: format!("optimizer state: {e}") })?;
    Ok((model, optim, ckpt.info.step))
}
