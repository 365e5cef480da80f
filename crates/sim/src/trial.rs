//! Running one seeded trial of a task with a scripted controller, step by step.

use std::collections::BTreeMap;

use tactile_io::payload::{Action, Observation};

use crate::env::{Env, EnvConfig, EnvError};
use crate::expert::{Policy, Scripted};
use crate::tasks::{FailureReason, TaskKind};

/// How a trial ended.
#[derive(Clone, Debug, PartialEq)]
pub struct TrialResult {
    /// The task.
    pub task: TaskKind,
    /// The seed.
    pub seed: u64,
    /// Success, or why not.
    pub outcome: Result<(), FailureReason>,
    /// Frames stepped.
    pub frames: u32,
}

/// Runs `policy` on `task` trial `seed`; `record` sees each observation with the action taken
/// from it (`a_t` for `o_t`), in order.
pub fn run_trial(
    task: TaskKind,
    policy: Policy,
    seed: u64,
    config: EnvConfig,
    mut record: impl FnMut(&Observation, &Action),
) -> Result<TrialResult, EnvError> {
    let mut env = Env::new(task, config);
    let mut obs = env.reset(seed);
    let mut ctrl = Scripted::new(policy, &env, seed);
    loop {
        let action = ctrl.act(&env);
        record(&obs, &action);
        let step = env.step(&action)?;
        if let Some(outcome) = step.outcome {
            return Ok(TrialResult { task, seed, outcome, frames: env.frame() });
        }
        obs = step.obs;
    }
}

/// [`run_trial`] without rendering any observation (the controllers read privileged state, so
/// outcomes are identical; this is for success-rate checks).
pub fn run_trial_headless(
    task: TaskKind,
    policy: Policy,
    seed: u64,
    config: EnvConfig,
) -> Result<TrialResult, EnvError> {
    let mut env = Env::new(task, config);
    env.reset(seed);
    let mut ctrl = Scripted::new(policy, &env, seed);
    loop {
        let action = ctrl.act(&env);
        if let Some(outcome) = env.step_headless(&action)? {
            return Ok(TrialResult { task, seed, outcome, frames: env.frame() });
        }
    }
}

/// Success counts of many trials.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Tally {
    /// Trials run.
    pub trials: u32,
    /// Successes.
    pub successes: u32,
    /// Failures by reason.
    pub failures: BTreeMap<&'static str, u32>,
}

impl Tally {
    /// Adds one result.
    pub fn add(&mut self, r: &TrialResult) {
        self.trials += 1;
        match r.outcome {
            Ok(()) => self.successes += 1,
            Err(reason) => *self.failures.entry(reason.name()).or_default() += 1,
        }
    }

    /// Successes / trials.
    pub fn rate(&self) -> f64 {
        f64::from(self.successes) / f64::from(self.trials.max(1))
    }
}
