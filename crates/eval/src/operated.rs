//! Trials on a real robot with an operator in the loop (`cargo xtask eval-trials --robot
//! piper`): every method, task and trial in turn. Before each trial the operator resets the scene
//! (or ends the session); while it runs, the operator's verdict (success or failure) ends it; an
//! interrupt ends the session once the running trial has ended. The terminal side (prompts,
//! keys in raw mode) belongs to the command, behind [`Operator`]; this module is the session's
//! order and bookkeeping, the same for any operator and any robot.
//!
//! The loop runs with the configuration it is given (the command paces it in real time), each
//! trial capped at its task's episode length, and every trial's row and record are those of
//! [`crate::run::robot_trial`], so the results tables read the same as the simulator's.

use std::sync::{Arc, Mutex};

use deploy::ChunkPolicy;
use tactile_io::payload::EpisodeOutcome;
use tactile_io::robot::Robot;
use tactile_io::tasks::TaskKind;

use crate::EvalError;
use crate::run::{EvalConfig, TrialRow, robot_trial};

/// Where the operator's verdict goes: the robot reads it as the episode's outcome (the Piper's
/// `PiperRobot::outcome_handle`). Cleared before every trial.
pub type Verdict = Arc<Mutex<Option<EpisodeOutcome>>>;

/// What the operator does around each trial.
pub trait Operator {
    /// Before trial `trial` of `method` on `task`: waits for the scene to be reset; `false`
    /// ends the session (no trial runs).
    fn ready(&mut self, method: &str, task: TaskKind, trial: u32) -> Result<bool, EvalError>;

    /// A trial starts: watch for the operator's verdict and write it into `verdict` (which ends
    /// the trial) until the returned watch is stopped.
    fn watch(&mut self, verdict: Verdict) -> Result<Box<dyn Watch>, EvalError>;

    /// The trial ended with `row`.
    fn ended(&mut self, row: &TrialRow);
}

/// A running watch for one trial's verdict.
pub trait Watch {
    /// The trial has ended: stop watching. `true` when the operator asked to end the session.
    fn stop(self: Box<Self>) -> Result<bool, EvalError>;
}

/// The robot side of a session.
pub struct OperatedRobot<'a> {
    /// The robot.
    pub robot: &'a mut dyn Robot,
    /// The verdict the robot reads.
    pub verdict: Verdict,
    /// Its name in the trial records (`agilex-piper@can0`).
    pub name: String,
    /// The tactile sensors in the trial records, left then right (the Xense serials or
    /// sidecar paths).
    pub sensors: [String; 2],
}

/// Runs `trials` trials of every method on every task, in that order, loading method `m`'s
/// policy with `load(m)` before its first trial; returns the rows of the trials that ran. The
/// session ends early, with the rows so far, when the operator declines a trial or interrupts one.
pub fn operated_trials<P: ChunkPolicy + 'static>(
    rig: &mut OperatedRobot<'_>,
    methods: &[String],
    mut load: impl FnMut(usize) -> Result<P, EvalError>,
    tasks: &[TaskKind],
    trials: u32,
    cfg: &EvalConfig,
    operator: &mut dyn Operator,
) -> Result<Vec<TrialRow>, EvalError> {
    let mut rows = Vec::new();
    for (m, method) in methods.iter().enumerate() {
        let mut policy = load(m)?;
        for &task in tasks {
            for trial in 0..trials {
                if !operator.ready(method, task, trial)? {
                    return Ok(rows);
                }
                *rig.verdict.lock().unwrap_or_else(|p| p.into_inner()) = None;
                let meta = task.episode_meta(&rig.name, rig.sensors.clone(), 0);
                let mut trial_cfg = cfg.clone();
                let cap = u64::from(task.episode_frames());
                trial_cfg.loop_config.max_ticks = trial_cfg.loop_config.max_ticks.min(cap);
                let watch = operator.watch(rig.verdict.clone())?;
                let result = robot_trial(method, policy, rig.robot, meta, trial, &trial_cfg);
                // The watch ends whatever the trial's result, so the terminal is given back.
                let interrupted = watch.stop()?;
                let (row, back) = result?;
                policy = back;
                operator.ended(&row);
                rows.push(row);
                if interrupted {
                    return Ok(rows);
                }
            }
        }
    }
    Ok(rows)
}
