//! Pieces of a training run shared by both stages: runtime options, the run folder, resume,
//! the step count, the kernel thread pool and progress bars.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use checkpoint::{Checkpoint, CheckpointSet};

use burn::tensor::Device;

use crate::TrainError;

/// Runtime choices that are not hyper-parameters.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Compute device (without autodiff; training adds it).
    pub device: Device,
    /// Continue from the run folder's latest checkpoint.
    pub resume: bool,
    /// Start over an earlier run in the output folder: once the new run's inputs are valid, the
    /// earlier run is moved aside to `<folder>.previous-<n>` (never deleted).
    pub fresh: bool,
    /// Draw a progress bar on stderr.
    pub progress: bool,
    /// Stop with a checkpoint once this many steps are done in total, as an interruption
    /// would; the schedule still spans the whole configured run, so a `resume` continues it.
    pub stop_after: Option<u64>,
}

impl RunOptions {
    /// CPU, new run, no progress bar (tests, examples).
    pub fn quiet_cpu() -> Self {
        Self { device: backend::cpu(), resume: false, fresh: false, progress: false, stop_after: None }
    }
}

/// A rayon pool of `threads` threads (0 = all cores) for the CPU kernels of a run.
pub(crate) fn rayon_pool(threads: usize) -> Result<rayon::ThreadPool, TrainError> {
    rayon::ThreadPoolBuilder::new().num_threads(threads).build().map_err(crate::caused("train.threads"))
}

/// The first half of `--fresh` / `--resume`, before any input is read: the checkpoint to
/// resume from, and a refusal to start over a run that has checkpoints unless told to. Changes
/// nothing on disk.
pub(crate) fn check_run_dir(
    run_dir: &Path,
    ckpts: &CheckpointSet,
    opts: &RunOptions,
) -> Result<Option<PathBuf>, TrainError> {
    let resume_from = if opts.resume { ckpts.latest()? } else { None };
    if !opts.resume && !opts.fresh && !ckpts.steps()?.is_empty() {
        return Err(TrainError::RunExists { dir: run_dir.to_path_buf() });
    }
    Ok(resume_from)
}

/// The second half, once the run's inputs have been read and validated: under `--fresh` an
/// earlier run in `run_dir` is moved aside to `<run_dir>.previous-<n>` (the first free `n`),
/// never deleted, so a run that then fails loses nothing; then the folder is created.
pub(crate) fn claim_run_dir(run_dir: &Path, opts: &RunOptions) -> Result<(), TrainError> {
    if opts.fresh && !opts.resume && run_dir.exists() {
        move_aside(run_dir)?;
    }
    std::fs::create_dir_all(run_dir).map_err(crate::io(run_dir, "creating"))
}

/// Moves `dir` to `<dir>.previous-<n>` (the first free `n`), the name [`is_moved_aside`]
/// recognises, and returns where it went. Nothing is deleted.
pub fn move_aside(dir: &Path) -> Result<PathBuf, TrainError> {
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "run".into());
    let aside = (1..)
        .map(|n| dir.with_file_name(format!("{name}{MOVED_ASIDE}{n}")))
        .find(|p| !p.exists())
        .expect("an unbounded range has a free name");
    std::fs::rename(dir, &aside).map_err(crate::io(dir, "moving the earlier run aside"))?;
    Ok(aside)
}

/// What `--fresh` puts between a run folder's name and its number when it moves the run aside.
const MOVED_ASIDE: &str = ".previous-";

/// Whether `path` is an earlier run that `--fresh` moved aside (`<folder>.previous-<n>`), which
/// tools that gather "every run" leave out: it may name a Stage 1 that has since been retrained.
pub fn is_moved_aside(path: &Path) -> bool {
    path.file_name()
        .and_then(|n| n.to_str())
        .and_then(|n| n.rsplit_once(MOVED_ASIDE))
        .is_some_and(|(stem, n)| !stem.is_empty() && !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
}

/// Restores `model` and `optim` from the checkpoint in `dir` and returns them with its step.
pub(crate) fn resume<M: Module>(
    dir: &Path,
    model: M,
    optim: ModuleOptimizer,
) -> Result<(M, ModuleOptimizer, u64), TrainError> {
    let ckpt = Checkpoint::open(dir)?;
    let model = crate::init::with_path_ids(ckpt.load_weights(model)?);
    let bytes = ckpt.optimizer_state()?.ok_or_else(|| TrainError::NoOptimizerState { dir: dir.to_path_buf() })?;
    let optim = optim
        .from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
        .map_err(|source| TrainError::OptimizerState { dir: dir.to_path_buf(), source })?;
    Ok((model, optim, ckpt.info.step))
}

/// Optimizer steps of a run: `epochs` passes of `steps_per_epoch`, capped by `max_steps` when
/// set (`epochs = 0` with `max_steps` set runs exactly `max_steps`).
pub(crate) fn total_steps(epochs: u64, max_steps: u64, steps_per_epoch: u64) -> u64 {
    match (epochs, max_steps) {
        (_, 0) => epochs * steps_per_epoch,
        (0, m) => m,
        (e, m) => (e * steps_per_epoch).min(m),
    }
}

#[cfg(test)]
mod moved_aside_tests {
    use super::*;

    #[test]
    fn the_names_fresh_gives_earlier_runs_are_recognised_and_nothing_else() {
        let tmp = tempfile::tempdir().unwrap();
        let run = tmp.path().join("tacwam");
        std::fs::create_dir_all(&run).unwrap();
        let opts = RunOptions { fresh: true, ..RunOptions::quiet_cpu() };
        claim_run_dir(&run, &opts).unwrap();
        let aside = tmp.path().join("tacwam.previous-1");
        assert!(aside.is_dir() && is_moved_aside(&aside));
        assert!(!is_moved_aside(&run));
        for other in ["tacwam.previous-", "tacwam.previous-x1", ".previous-3", "previous-2", "tacwam.prev-1"] {
            assert!(!is_moved_aside(Path::new(other)), "{other}");
        }
        assert!(is_moved_aside(Path::new("runs/stage2/fast_wam.previous-12")));
    }
}
