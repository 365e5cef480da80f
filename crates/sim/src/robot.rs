//! [`SimRobot`]: the simulated Piper behind the same `Robot` trait a hardware driver implements,
//! so the control loop, the safety layer and the trial recorder run unchanged on either.

use tactile_io::payload::{Action, EpisodeOutcome, Observation};
use tactile_io::robot::{Robot, RobotError, RobotObservation, StreamStamps};

use crate::env::{Env, EnvConfig};
use crate::piper::ControlReport;
use crate::tasks::{FailureReason, TaskKind};

/// One seeded trial of a task as a robot.
pub struct SimRobot {
    name: String,
    env: Env,
    obs: Observation,
    outcome: Option<Result<(), FailureReason>>,
    /// What the simulated controller had to clamp or cut, summed over the trial.
    pub control: ControlTotals,
}

/// Counts of what the simulated joint controller changed in the commands it received.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ControlTotals {
    /// Joint targets outside the limits (clamped by the controller).
    pub clamped: u64,
    /// Joint motions cut by the speed limit.
    pub speed_limited: u64,
}

impl SimRobot {
    /// Trial `seed` of `task`, reset and observed.
    pub fn new(task: TaskKind, seed: u64, config: EnvConfig) -> Self {
        let mut env = Env::new(task, config);
        let obs = env.reset(seed);
        Self {
            name: format!("sim-piper/{}#{seed}", task.name()),
            env,
            obs,
            outcome: None,
            control: ControlTotals::default(),
        }
    }

    /// The environment (privileged state: for success checks and analysis, never for a policy).
    pub fn env(&self) -> &Env {
        &self.env
    }

    /// The outcome in the simulator's own terms, once decided.
    pub fn task_outcome(&self) -> Option<Result<(), FailureReason>> {
        self.outcome
    }

    fn count(&mut self, r: &ControlReport) {
        self.control.clamped += r.clamped.len() as u64;
        self.control.speed_limited += r.speed_limited.len() as u64;
    }
}

impl Robot for SimRobot {
    fn name(&self) -> &str {
        &self.name
    }

    fn observe(&mut self) -> Result<RobotObservation, RobotError> {
        Ok(RobotObservation { obs: self.obs.clone(), stamps: StreamStamps::all(self.obs.time) })
    }

    fn command(&mut self, action: &Action) -> Result<(), RobotError> {
        if self.outcome.is_some() {
            return Err(RobotError::Ended { robot: self.name.clone() });
        }
        let step = self
            .env
            .step(action)
            .map_err(|e| RobotError::Command { robot: self.name.clone(), detail: e.to_string() })?;
        self.count(&step.control);
        self.obs = step.obs;
        self.outcome = step.outcome;
        Ok(())
    }

    fn outcome(&self) -> Option<EpisodeOutcome> {
        self.outcome
            .map(|o| EpisodeOutcome { success: Some(o.is_ok()), failure_reason: o.err().map(|r| r.name().to_string()) })
    }
}
