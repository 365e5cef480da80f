//! `deploy`: a trained TacWAM policy on a robot. The policy runtime ([`runtime`]: checkpoint
//! loading, rolling tactile history, action chunks via the action-only fast path), the
//! receding-horizon control loop over any [`tactile_io::robot::Robot`] ([`control`]), the
//! safety layer between them ([`safety`]: joint limits, maximum joint speed, the watchdog's
//! holds) and trial records to MCAP ([`record`]). Behind the `test-support` feature, for tests
//! and benchmarks of code that runs a policy: fault injection (`faults`), a scripted chunk
//! policy (`scripted`) and untrained policy checkpoints (`testing`); a robot build has none of them.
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
#[cfg(feature = "test-support")]
pub mod faults;
pub mod loaded;
pub mod rdp;
pub mod record;
pub mod rtc;
pub mod runtime;
pub mod safety;
#[cfg(feature = "test-support")]
pub mod scripted;
#[cfg(feature = "test-support")]
pub mod testing;

pub use control::{
    Acceleration, ChunkPolicy, ChunkRequest, FastLevel, InferenceDelay, LoopConfig, LoopReport, Pacing, Strategy,
    TouchReplan, run_loop,
};
pub use loaded::LoadedPolicy;
pub use rtc::{ChunkGuide, PrefixSchedule, RtcConfig};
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
    /// A checkpoint names a Stage 2 variant this build does not know.
    #[error("{}: {source}", path.display())]
    Variant {
        /// The checkpoint's info file.
        path: PathBuf,
        /// The unknown name.
        #[source]
        source: policy::UnknownVariant,
    },
    /// A checkpoint written before policies carried their Stage 1 weights names a Stage 1
    /// checkpoint that cannot be opened.
    #[error(
        "{}: it carries no Stage 1 weights (written before policies carried them), and its frozen Stage 1 checkpoint {}: {source}",
        path.display(),
        stage1.display()
    )]
    LegacyStage1 {
        /// The policy checkpoint.
        path: PathBuf,
        /// The Stage 1 checkpoint it names.
        stage1: PathBuf,
        /// Why it does not open.
        #[source]
        source: Box<checkpoint::CheckpointError>,
    },
    /// A checkpoint's policy spec does not describe a network this build can rebuild.
    #[error("{}: {source}", path.display())]
    Spec {
        /// The checkpoint's info file.
        path: PathBuf,
        /// What is wrong with the spec.
        #[source]
        source: policy::SpecError,
    },
    /// A file of a checkpoint could not be read.
    #[error("{}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// Reading a checkpoint failed.
    #[error(transparent)]
    Store(#[from] checkpoint::CheckpointError),
    /// An observation or prompt cannot become network input.
    #[error("{what}: {source}")]
    Input {
        /// The input.
        what: String,
        /// Why (the validating type's error, or what is wrong).
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// The network refused its inputs.
    #[error("policy: {0}")]
    Network(#[from] mot_generator::model::MotError),
    /// A network output could not be read back from the device.
    #[error("policy: reading back {what}: {source}")]
    ReadBack {
        /// The output.
        what: &'static str,
        /// Why burn could not hand over its values.
        #[source]
        source: burn::tensor::DataError,
    },
    /// A network output could not be turned into robot units.
    #[error("policy: {what}: {source}")]
    Output {
        /// The step that failed.
        what: String,
        /// Why.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// The runtime's own state is inconsistent (a tactile history entry without its latent, an
    /// encoder output of the wrong length).
    #[error("policy: {0}")]
    Model(String),
    /// The robot failed.
    #[error(transparent)]
    Robot(#[from] tactile_io::robot::RobotError),
    /// Writing the trial record failed.
    #[error(transparent)]
    Record(#[from] Box<tactile_io::episode::EpisodeError>),
    /// The loop's settings cannot run (a guided strategy for a policy that ignores guidance,
    /// an unusable number).
    #[error("control loop: {0}")]
    Config(String),
    /// The inference thread ended unexpectedly.
    #[error("the inference thread ended unexpectedly")]
    WorkerGone,
}
