//! `trainer`: where episodes become tensors for training. Stage 1 (SAF) runs here now;
//! Stage 2 (MoT + history) will reuse the same core.
//!
//! The shared core: [`config`] (TOML presets with `key=value` overrides, strict about unknown
//! keys and types), [`optim`] (AdamW with PyTorch's settings, warmup + cosine as a pure function
//! of the step, clipping by the global gradient norm), [`init`] (seeded, order-independent
//! parameter initialization with path-derived ids), [`metrics`] (JSONL + CSV per step, loss
//! figures) and the `checkpoint` crate (atomic checkpoint folders).
//!
//! Main design decision: a run is a pure function of its config and seed. Data order is a
//! seeded permutation per epoch, the learning rate a function of the step, initialization keyed
//! by parameter path, and parameter ids derived from paths, so `--resume` from any checkpoint
//! continues with exactly the losses the uninterrupted run has, with nothing but weights and
//! optimizer moments saved.
//!
//! ```no_run
//! use trainer::stage1::{RunOptions, Stage1Config, train};
//! let mut cfg = Stage1Config::cpu();
//! cfg.data.dir = "runs/demos".into();
//! let report = train(&cfg, &RunOptions::quiet_cpu()).unwrap();
//! println!("held-out loss {:.4} -> {:.4}", report.initial.total, report.last.total);
//! ```
//!
//! May depend on: `tactile-io`, `checkpoint`, `plots` and every model crate. `deploy` must never
//! need it.

use std::path::PathBuf;

pub mod config;
pub mod distributed;
pub mod ema;
pub mod init;
pub mod metrics;
pub mod optim;
pub mod parallel;
pub mod precision;
pub mod rdp;
pub mod run;
pub mod stage1;
pub mod stage2;
mod stage_loop;

/// Why training or evaluation stopped.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A file operation failed.
    #[error("{path}: {op}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What we were doing.
        op: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// Training data is unusable.
    #[error("{what}: {detail}")]
    Data {
        /// The file, frame or setting.
        what: String,
        /// What is wrong.
        detail: String,
    },
    /// A step failed on another part's error (an encoding, a file format, the model, the thread
    /// pool); the cause is kept as the source.
    #[error("{what}: {source}")]
    Caused {
        /// The step, file or setting.
        what: String,
        /// The underlying error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// An episode could not be read.
    #[error(transparent)]
    Episode(#[from] Box<tactile_io::episode::EpisodeError>),
    /// Statistics could not be computed or read.
    #[error(transparent)]
    Stats(#[from] tactile_io::stats::StatsError),
    /// The config is invalid.
    #[error(transparent)]
    Config(#[from] config::ConfigError),
    /// A checkpoint could not be written or read.
    #[error(transparent)]
    Checkpoint(#[from] checkpoint::CheckpointError),
    /// A figure could not be drawn.
    #[error(transparent)]
    Plot(#[from] plots::PlotError),
    /// A rank of a multi-process job did not reach a collective in time, or reached another one.
    #[error("rank {rank} of {size}: {detail}")]
    Rank {
        /// The rank at fault.
        rank: usize,
        /// Ranks in the job.
        size: usize,
        /// What it did not do, and where.
        detail: String,
    },
    /// The output folder already holds a run.
    #[error(
        "{dir} already holds a run with checkpoints: pass --resume to continue it, --fresh to start over (the earlier run is moved aside to {dir}.previous-N), or choose another output.dir"
    )]
    RunExists {
        /// The run folder.
        dir: PathBuf,
    },
    /// A checkpoint cannot be resumed from: it holds no optimizer state.
    #[error("cannot resume from {dir}: the checkpoint has no optimizer state")]
    NoOptimizerState {
        /// The checkpoint.
        dir: PathBuf,
    },
    /// A checkpoint's optimizer state does not load into this run's optimizer.
    #[error("cannot resume from {dir}: its optimizer state does not load")]
    OptimizerState {
        /// The checkpoint.
        dir: PathBuf,
        /// What burn's record loader said.
        #[source]
        source: burn::store::RecordError,
    },
    /// A tensor could not be read back to the host.
    #[error("reading back {what}: {source}")]
    ReadBack {
        /// The tensor.
        what: &'static str,
        /// Why burn could not hand over its values.
        #[source]
        source: burn::tensor::DataError,
    },
    /// A parameter's values could not be read back while initializing.
    #[error("initializing parameter {path}: reading back its values: {source}")]
    ReadBackParam {
        /// The parameter's path in the module.
        path: String,
        /// Why burn could not hand over its values.
        #[source]
        source: burn::tensor::DataError,
    },
    /// The loss became NaN or infinite.
    #[error("training diverged at step {step}: loss {loss}")]
    Diverged {
        /// The step.
        step: u64,
        /// The loss value.
        loss: f32,
    },
}

/// A `map_err` adapter: `what` failed because of the error it is given (kept as the source).
pub(crate) fn caused<E: std::error::Error + Send + Sync + 'static>(
    what: impl Into<String>,
) -> impl FnOnce(E) -> TrainError {
    let what = what.into();
    move |e| TrainError::Caused { what, source: Box::new(e) }
}

/// A tensor's values on the host as f32 (any float dtype); `what` names it in the error.
pub(crate) fn host_values<const D: usize>(
    t: burn::tensor::Tensor<D>,
    what: &'static str,
) -> Result<Vec<f32>, TrainError> {
    t.into_data().convert::<f32>().try_into_vec::<f32>().map_err(|source| TrainError::ReadBack { what, source })
}

/// Maps an OS error on `path` during `op` to [`TrainError::Io`] (for `map_err`).
pub(crate) fn io<'a>(path: &'a std::path::Path, op: &'static str) -> impl FnOnce(std::io::Error) -> TrainError + 'a {
    move |source| TrainError::Io { path: path.to_path_buf(), op, source }
}

impl From<tactile_io::episode::EpisodeError> for TrainError {
    fn from(e: tactile_io::episode::EpisodeError) -> Self {
        TrainError::Episode(Box::new(e))
    }
}
