//! Recording demonstrations: one seeded expert trial written as an MCAP episode.

use std::path::Path;

use tactile_io::episode::{EpisodeError, EpisodeWriter, WriterConfig};
use tactile_io::payload::{Action, EpisodeMeta, EpisodeOutcome, Frame, Observation};

use crate::env::{EnvConfig, EnvError};
use crate::expert::Policy;
use crate::rig::Framing;
use crate::tasks::{FailureReason, TaskKind};
use crate::trial::{ActionNoise, TrialResult, run_trial_perturbed};

/// Why a demonstration could not be recorded.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// The environment refused a step.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// Writing the episode failed.
    #[error(transparent)]
    Episode(#[from] EpisodeError),
}

/// Metadata of a simulated episode.
pub fn episode_meta(task: TaskKind, seed: u64) -> EpisodeMeta {
    task.episode_meta("sim-piper", ["synthetic-left".into(), "synthetic-right".into()], seed)
}

/// The robot description simulated demonstrations record: `sim-piper` with the cameras'
/// size and the overhead framing (`sim-piper; cameras 64 px; overhead workspace`), so that a
/// policy trained on them can refuse a simulator set up otherwise.
pub fn robot_description(config: &EnvConfig) -> String {
    format!("sim-piper; cameras {} px; overhead {}", config.camera_px, config.framing)
}

/// The camera size and overhead framing a [`robot_description`] names, or `None` for any other
/// text (a real rig's description, or one written before the framing was recorded), so that
/// an evaluation can set the simulator up the way a policy's demonstrations were recorded.
///
/// ```
/// use sim::demos::{parse_robot_description, robot_description};
/// use sim::env::EnvConfig;
/// use sim::rig::Framing;
///
/// let config = EnvConfig { framing: Framing::Workspace, ..EnvConfig::tiny() };
/// assert_eq!(parse_robot_description(&robot_description(&config)), Some((64, Framing::Workspace)));
/// assert_eq!(parse_robot_description("agilex-piper@can0"), None);
/// ```
pub fn parse_robot_description(description: &str) -> Option<(u32, Framing)> {
    let rest = description.strip_prefix("sim-piper; cameras ")?;
    let (px, rest) = rest.split_once(" px; overhead ")?;
    Some((px.parse().ok()?, rest.parse().ok()?))
}

/// Runs `policy` on `task` trial `seed` and writes every frame (observation `o_t` with the action
/// `a_t` taken from it) to `path`. Same seed, same config: byte-identical file.
pub fn record_demo(
    task: TaskKind,
    policy: Policy,
    seed: u64,
    config: EnvConfig,
    path: &Path,
) -> Result<TrialResult, DemoError> {
    record_demo_perturbed(task, policy, seed, config, ActionNoise::NONE, path)
}

/// The writer settings of a simulated episode: episode-relative time, and the `/tf` camera
/// frames where `config`'s rig puts its cameras.
fn writer_config(config: &EnvConfig) -> WriterConfig {
    WriterConfig { mounts: crate::rig::Rig::camera_mounts(config.framing), ..WriterConfig::default() }
}

/// [`record_demo`] with the executed actions perturbed by `noise` (see [`ActionNoise`]); the
/// file records the controller's own actions.
pub fn record_demo_perturbed(
    task: TaskKind,
    policy: Policy,
    seed: u64,
    config: EnvConfig,
    noise: ActionNoise,
    path: &Path,
) -> Result<TrialResult, DemoError> {
    let meta = EpisodeMeta { robot: robot_description(&config), ..episode_meta(task, seed) };
    let mut writer = EpisodeWriter::create(path, meta, &writer_config(&config))?;
    let mut write_err: Option<EpisodeError> = None;
    let mut index = 0u32;
    let result = run_trial_perturbed(task, policy, seed, config, noise, |obs, action| {
        if write_err.is_some() {
            return;
        }
        let frame = frame(index, obs, action);
        index += 1;
        if let Err(e) = writer.write_frame(&frame) {
            write_err = Some(e);
        }
    })?;
    if let Some(e) = write_err {
        return Err(e.into());
    }
    writer.finish(&episode_outcome(result.outcome))?;
    Ok(result)
}

/// Writes `frames` (each observation with the action taken from it), numbered from 0, as an
/// episode of `config`'s rig: how [`crate::takeover`]'s expert frames are saved.
pub fn write_episode(
    path: &Path,
    meta: EpisodeMeta,
    config: &EnvConfig,
    frames: &[(Observation, Action)],
    outcome: Result<(), FailureReason>,
) -> Result<(), DemoError> {
    let meta = EpisodeMeta { robot: robot_description(config), ..meta };
    let mut writer = EpisodeWriter::create(path, meta, &writer_config(config))?;
    for (index, (obs, action)) in (0u32..).zip(frames) {
        writer.write_frame(&frame(index, obs, action))?;
    }
    writer.finish(&episode_outcome(outcome))?;
    Ok(())
}

fn frame(index: u32, obs: &Observation, action: &Action) -> Frame {
    Frame {
        index,
        time: obs.time,
        cameras: obs.cameras.clone(),
        tactile: obs.tactile.clone(),
        joints: obs.joints,
        action: *action,
    }
}

fn episode_outcome(outcome: Result<(), FailureReason>) -> EpisodeOutcome {
    EpisodeOutcome { success: Some(outcome.is_ok()), failure_reason: outcome.err().map(|r| r.name().to_string()) }
}
