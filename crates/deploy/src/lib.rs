//! `deploy`: a trained TacWAM policy on a robot. The policy runtime ([`runtime`]: checkpoint
//! loading, rolling tactile history, action chunks via the action-only fast path), the
//! receding-horizon control loop over any [`tactile_io::robot::Robot`] ([`control`]), the
//! safety layer between them ([`safety`]: joint limits, maximum joint speed, the watchdog's
//! holds), trial records to MCAP ([`record`]), fault injection ([`faults`]) and a scripted
//! chunk policy ([`scripted`]).
//!
//! Main design decision: the loop is one piece of code for the simulator and the arm. Timing is
//! the only difference ([`control::Pacing`]): in real time ticks follow the wall clock and a late
//! chunk means holding; in virtual time the world waits for the policy, so simulated trials
//! are reproducible on any machine, and a deadline can still charge slow inference to the world.
//!
//! May depend on: `tactile-io`, `checkpoint`, `policy` and the model crates; never on `trainer`
//! or `sim`, so a robot computer builds the runtime alone.
//!
//! ```
//! use deploy::control::{LoopConfig, NoSink, run_loop};
//! use deploy::scripted::ScriptedChunks;
//! use sim::env::EnvConfig;
//! use sim::robot::SimRobot;
//! use sim::tasks::TaskKind;
//! use tactile_io::robot::Robot;
//!
//! // Hold the home pose of the wiping task for 10 ticks through the loop and its safety layer.
//! let mut robot = SimRobot::new(TaskKind::Wiping, 3, EnvConfig::tiny());
//! let home = tactile_io::payload::Action::new(&robot.observe().unwrap().obs.joints.position()).unwrap();
//! let policy = ScriptedChunks::new(vec![home], 32, 30.0);
//! let config = LoopConfig { max_ticks: 10, ..LoopConfig::default() };
//! let (report, _) = run_loop(&mut robot, policy, "wipe", &config, &mut NoSink).unwrap();
//! assert_eq!(report.ticks, 10);
//! assert_eq!(report.chunks.len(), 1, "one chunk covers 32 ticks");
//! assert!(report.interventions.is_empty());
//! ```

use std::path::PathBuf;

pub mod control;
pub mod faults;
pub mod record;
pub mod runtime;
pub mod safety;
pub mod scripted;
pub mod testing;

pub use control::{ChunkPolicy, LoopConfig, LoopReport, Pacing, run_loop};
pub use runtime::{AnchorInputs, Chunk, PolicyRuntime, RuntimeOptions, Sampler, TactilePrediction};
pub use safety::{Intervention, InterventionKind, SafetyLayer};

/// Why deployment stopped.
#[derive(Debug, thiserror::Error)]
pub enum DeployError {
    /// A checkpoint cannot be used as a policy.
    #[error("{path}: {detail}")]
    Checkpoint {
        /// The checkpoint (or the file in it).
        path: PathBuf,
        /// Why.
        detail: String,
    },
    /// Reading a checkpoint failed.
    #[error(transparent)]
    Store(#[from] checkpoint::CheckpointError),
    /// An observation or prompt cannot become network input.
    #[error("{what}: {detail}")]
    Input {
        /// The input.
        what: String,
        /// Why.
        detail: String,
    },
    /// The network failed or produced an invalid chunk.
    #[error("policy: {0}")]
    Model(String),
    /// The robot failed.
    #[error(transparent)]
    Robot(#[from] tactile_io::robot::RobotError),
    /// Writing the trial record failed.
    #[error(transparent)]
    Record(#[from] Box<tactile_io::episode::EpisodeError>),
    /// The inference thread ended unexpectedly.
    #[error("the inference thread ended unexpectedly")]
    WorkerGone,
}
