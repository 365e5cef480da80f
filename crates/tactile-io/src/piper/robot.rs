//! [`PiperRobot`]: the real rig behind the `Robot` trait, so the deployment loop, its safety
//! layer and the trial recorder drive the arm exactly as they drive the simulator. Cameras and
//! tactile sensors stream on their own threads ([`crate::recorder::SensorHub`]); the arm is a
//! [`super::PiperArm`] whose 200 Hz cycle tracks the latest command. The episode's outcome is
//! whatever the operator marks through [`PiperRobot::outcome_handle`].

use std::sync::{Arc, Mutex};

use super::arm::PiperArm;
use crate::payload::{Action, EpisodeOutcome, JointState, Observation, Timestamp};
use crate::recorder::SensorHub;
use crate::robot::{Robot, RobotError, RobotObservation, StreamStamps};

/// The Piper with its cameras and tactile sensors.
pub struct PiperRobot {
    name: String,
    arm: PiperArm,
    hub: SensorHub,
    outcome: Arc<Mutex<Option<EpisodeOutcome>>>,
    last_time: Timestamp,
}

impl PiperRobot {
    /// An enabled arm and the started sensors.
    pub fn new(name: impl Into<String>, arm: PiperArm, hub: SensorHub) -> Self {
        Self { name: name.into(), arm, hub, outcome: Arc::new(Mutex::new(None)), last_time: Timestamp(0) }
    }

    /// Where the operator's verdict goes (set it to end the trial).
    pub fn outcome_handle(&self) -> Arc<Mutex<Option<EpisodeOutcome>>> {
        self.outcome.clone()
    }

    /// A handle that disables the arm from another thread (a Ctrl-C handler).
    pub fn stopper(&self) -> super::arm::ArmStopper {
        self.arm.stopper()
    }

    /// Clears the verdict for the next trial.
    pub fn reset_outcome(&self) {
        *crate::lock(&self.outcome) = None;
    }
}

impl Robot for PiperRobot {
    fn name(&self) -> &str {
        &self.name
    }

    fn limits(&self) -> crate::robot::JointLimits {
        crate::robot::JointLimits::default()
    }

    fn max_speed(&self) -> [f64; crate::payload::N_JOINTS] {
        crate::robot::PIPER_MAX_SPEED
    }

    fn observe(&mut self) -> Result<RobotObservation, RobotError> {
        if let Some(f) = self.arm.fault() {
            return Err(RobotError::Fatal { robot: self.name.clone(), source: f.into() });
        }
        let sensor = |stream: &str, source: Box<dyn std::error::Error + Send + Sync>| RobotError::Sensor {
            robot: self.name.clone(),
            stream: stream.into(),
            source,
        };
        let (cameras, tactile, tc, tt) = self.hub.sample().map_err(|e| sensor("sensors", e.into()))?;
        let st = self.arm.state();
        let joints_at = st.joints_at.ok_or_else(|| sensor("joints", "no joint feedback yet".into()))?;
        let joints = JointState::new(&st.q.map(|v| v as f32)).map_err(|e| sensor("joints", e.into()))?;
        let mut time = self.hub.stamp(std::time::Instant::now());
        if time <= self.last_time {
            time = Timestamp(self.last_time.0 + 1);
        }
        self.last_time = time;
        let contact = tactile.contact(crate::payload::ContactThreshold::default());
        Ok(RobotObservation {
            obs: Observation { time, cameras, tactile, joints, contact },
            stamps: StreamStamps { cameras: tc, tactile: tt, joints: self.hub.stamp(joints_at) },
        })
    }

    fn command(&mut self, action: &Action) -> Result<(), RobotError> {
        self.arm.set_target(action.target().map(f64::from)).map_err(|e| match e {
            super::ArmError::Fault(fault) => RobotError::Fatal { robot: self.name.clone(), source: fault.into() },
            other => RobotError::Command { robot: self.name.clone(), source: other.into() },
        })
    }

    fn outcome(&self) -> Option<EpisodeOutcome> {
        crate::lock(&self.outcome).clone()
    }

    fn emergency_stop(&mut self) -> Result<(), RobotError> {
        self.arm.emergency_stop().map_err(|e| RobotError::Fatal { robot: self.name.clone(), source: e.into() })
    }
}
