//! [`SimRobot`]: the simulated Piper behind the same `Robot` trait a hardware driver implements,
//! so the control loop, the safety layer and the trial recorder run unchanged on either.

use tactile_io::payload::{Action, EpisodeOutcome, Observation};
use tactile_io::robot::{JointLimits, Robot, RobotError, RobotObservation, StreamStamps};

use crate::env::{Env, EnvConfig};
use crate::piper::ControlReport;
use crate::tasks::{FailureReason, TaskKind};

/// One seeded trial of a task as a robot.
pub struct SimRobot {
    name: String,
    env: Env,
    obs: Observation,
    outcome: Option<Result<(), FailureReason>>,
    /// Set by [`Robot::emergency_stop`]: the arm holds where it is and takes no more commands.
    stopped: bool,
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
            stopped: false,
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

    fn limits(&self) -> JointLimits {
        self.env.rig().arm.limits
    }

    fn max_speed(&self) -> [f64; 7] {
        self.env.rig().arm.max_speed
    }

    fn command(&mut self, action: &Action) -> Result<(), RobotError> {
        if self.stopped {
            return Err(RobotError::Fatal { robot: self.name.clone(), source: "emergency-stopped".into() });
        }
        if self.outcome.is_some() {
            return Err(RobotError::Ended { robot: self.name.clone() });
        }
        let step =
            self.env.step(action).map_err(|e| RobotError::Command { robot: self.name.clone(), source: e.into() })?;
        self.count(&step.control);
        self.obs = step.obs;
        self.outcome = step.outcome;
        Ok(())
    }

    fn outcome(&self) -> Option<EpisodeOutcome> {
        self.outcome
            .map(|o| EpisodeOutcome { success: Some(o.is_ok()), failure_reason: o.err().map(|r| r.name().to_string()) })
    }

    /// The simulated arm stops where it is: no further command moves it.
    fn emergency_stop(&mut self) -> Result<(), RobotError> {
        self.stopped = true;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_emergency_stop_refuses_every_later_command_and_the_limits_are_the_controllers() {
        let mut robot = SimRobot::new(TaskKind::Chip, 0, EnvConfig::tiny());
        let hold = Action::new(&robot.observe().unwrap().obs.joints.position()).unwrap();
        robot.command(&hold).unwrap();
        robot.emergency_stop().unwrap();
        // The trait's old default e-stop did nothing, so this command went through.
        let e = robot.command(&hold).unwrap_err();
        assert!(matches!(e, RobotError::Fatal { .. }) && e.to_string().contains("emergency-stopped"), "{e}");
        assert_eq!(robot.limits(), robot.env().rig().arm.limits);
        assert_eq!(robot.max_speed(), robot.env().rig().arm.max_speed);
    }
}
