//! `eval`: closed-loop evaluation on the simulator, the paper's Evaluation Protocol. Every
//! method meets the same seeded sequence of test conditions ([`conditions`]), runs in the
//! deployment loop with its safety layer and MCAP trial records ([`run`]), and the run folder
//! gets `results.json` / `results.csv`, `tables.md` shaped like the paper's success tables with
//! Wilson 95% intervals ([`report`], [`wilson`]) and force-rollout figures ([`rollout`]);
//! [`sweep`] runs the methods under each chunk strategy at each injected inference delay.
//! [`replay`] is the open-loop check on recorded episodes, with reference predictors;
//! [`operated`] runs the trials on a real robot with an operator judging each.
//!
//! Main design decision: trials run in virtual time (the world waits for the policy), each
//! worker with its own copy of every policy and a single-threaded compute pool, so a run's
//! results are a function of its checkpoints and seed, never of the machine or thread count.
//!
//! ```
//! use eval::conditions::conditions;
//! use eval::wilson::wilson95;
//! use sim::tasks::TaskKind;
//!
//! let c = conditions(&TaskKind::ALL, 20, 0);
//! assert_eq!(c.len(), 80);
//! let (lo, hi) = wilson95(15, 20);
//! assert!(lo < 0.75 && 0.75 < hi);
//! ```

use std::path::PathBuf;

pub mod conditions;
pub mod operated;
pub mod replay;
pub mod report;
pub mod rollout;
pub mod run;
pub mod sweep;
pub mod wilson;

/// Why an evaluation stopped.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// Deployment failed (checkpoint, policy, robot, record).
    #[error(transparent)]
    Deploy(#[from] deploy::DeployError),
    /// The simulator failed.
    #[error("simulator: {0}")]
    Sim(#[from] sim::env::EnvError),
    /// A worker thread's compute pool could not be built.
    #[error("building a trial worker's compute pool: {0}")]
    Pool(#[from] rayon::ThreadPoolBuildError),
    /// The results could not be serialized.
    #[error("{path}: writing JSON: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: serde_json::Error,
    },
    /// The results table could not be written.
    #[error("{path}: writing CSV: {source}")]
    Csv {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: csv::Error,
    },
    /// A recorded episode could not be read.
    #[error(transparent)]
    Episode(#[from] tactile_io::episode::EpisodeError),
    /// A figure could not be drawn.
    #[error(transparent)]
    Plot(#[from] plots::PlotError),
    /// A file operation failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The operator's side of a session on a real robot (its terminal, its keys) failed.
    #[error("operator: {0}")]
    Operator(#[source] Box<dyn std::error::Error + Send + Sync>),
}
