//! The `Robot` trait: what the closed control loop drives, the simulator now and the Piper
//! through its CAN driver, and the Piper's joint limits that every command is checked against.
//!
//! A robot is stepped at the control rate: [`Robot::observe`] returns the latest sample of every
//! stream with the time each was taken, [`Robot::command`] hands over one joint target for the
//! next control period. Stream times are what lets a watchdog tell a live sensor from one that
//! keeps repeating its last frame.

use crate::payload::{Action, EpisodeOutcome, N_JOINTS, Observation, Timestamp};

/// Joint limits: 6 arm joints (rad) and the gripper opening (m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointLimits {
    /// Lower bounds.
    pub lower: [f64; N_JOINTS],
    /// Upper bounds.
    pub upper: [f64; N_JOINTS],
}

/// Largest Piper gripper opening, m (each finger travels 0..35 mm of its 38 mm joint).
pub const PIPER_GRIPPER_MAX_M: f64 = 0.070;

/// Maximum joint speeds of the Piper: 3 rad/s for J1-3, 4 rad/s for J4-6, 0.1 m/s for the
/// gripper (est. from the SDK demos; the simulator uses the same).
pub const PIPER_MAX_SPEED: [f64; N_JOINTS] = [3.0, 3.0, 3.0, 4.0, 4.0, 4.0, 0.1];

impl Default for JointLimits {
    /// The Piper SDK's limits: J1 +-150, J2 0..180, J3 -170..0, J4 +-100, J5 +-70, J6 +-120 deg;
    /// gripper 0..70 mm.
    fn default() -> Self {
        let deg = f64::to_radians;
        Self {
            lower: [deg(-150.0), 0.0, deg(-170.0), deg(-100.0), deg(-70.0), deg(-120.0), 0.0],
            upper: [deg(150.0), deg(180.0), 0.0, deg(100.0), deg(70.0), deg(120.0), PIPER_GRIPPER_MAX_M],
        }
    }
}

impl JointLimits {
    /// Clamps `q` into the limits; returns the indices that were outside (or not finite).
    pub fn clamp(&self, q: &mut [f64; N_JOINTS]) -> Vec<usize> {
        let mut clamped = Vec::new();
        for (i, (v, (lo, hi))) in q.iter_mut().zip(self.lower.iter().zip(&self.upper)).enumerate() {
            let c = v.clamp(*lo, *hi);
            if c != *v || !v.is_finite() {
                clamped.push(i);
            }
            // NaN stays NaN through clamp: put it at the value nearest zero inside the limits.
            *v = if c.is_finite() { c } else { lo.max(0.0).min(*hi) };
        }
        clamped
    }

    /// Whether every component of `q` lies inside the limits (with `tol` slack).
    pub fn contains(&self, q: &[f64; N_JOINTS], tol: f64) -> bool {
        q.iter().zip(self.lower.iter().zip(&self.upper)).all(|(v, (lo, hi))| *v >= lo - tol && *v <= hi + tol)
    }
}

/// When each stream of an observation was sampled (robot clock).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StreamStamps {
    /// Both cameras.
    pub cameras: Timestamp,
    /// Left and right tactile sensors.
    pub tactile: [Timestamp; 2],
    /// Joint feedback.
    pub joints: Timestamp,
}

impl StreamStamps {
    /// Every stream sampled at `t`.
    pub fn all(t: Timestamp) -> Self {
        Self { cameras: t, tactile: [t; 2], joints: t }
    }

    /// `(stream name, stamp)` of every stream.
    pub fn named(&self) -> [(&'static str, Timestamp); 4] {
        [
            ("cameras", self.cameras),
            ("tactile_left", self.tactile[0]),
            ("tactile_right", self.tactile[1]),
            ("joints", self.joints),
        ]
    }
}

/// One observation with its per-stream sample times.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotObservation {
    /// The streams; `obs.time` is the control tick's time.
    pub obs: Observation,
    /// When each stream's sample was taken.
    pub stamps: StreamStamps,
}

/// Why a robot could not observe or act.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    /// A command was refused (invalid, or the arm is not enabled).
    #[error("{robot}: command refused: {source}")]
    Command {
        /// The robot.
        robot: String,
        /// Why (the driver's or simulator's error).
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A stream could not be read.
    #[error("{robot}: {stream}: {source}")]
    Sensor {
        /// The robot.
        robot: String,
        /// The stream.
        stream: String,
        /// Why (the stream's error, or what is missing).
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// The robot reported a fatal fault (e-stop, collision, driver error); it has stopped.
    #[error("{robot}: fatal: {source}")]
    Fatal {
        /// The robot.
        robot: String,
        /// What happened (the arm's fault, or the driver's error).
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// The episode is over; no more commands are taken.
    #[error("{robot}: the episode has ended")]
    Ended {
        /// The robot.
        robot: String,
    },
}

/// A robot the control loop can drive at a fixed rate.
pub trait Robot {
    /// A human-readable identifier (`sim-piper/chip`, `piper@can0`, ...).
    fn name(&self) -> &str;

    /// The joint limits commands must respect. Required: a robot that is not a Piper must
    /// not inherit the Piper's ([`JointLimits::default`]) by omission.
    fn limits(&self) -> JointLimits;

    /// Maximum speed per joint (rad/s; gripper m/s). Required for the same reason
    /// ([`PIPER_MAX_SPEED`] is the Piper's).
    fn max_speed(&self) -> [f64; N_JOINTS];

    /// The latest sample of every stream.
    fn observe(&mut self) -> Result<RobotObservation, RobotError>;

    /// Hands over the joint target for the next control period; a simulated robot steps its
    /// physics by one period here.
    fn command(&mut self, action: &Action) -> Result<(), RobotError>;

    /// Set once the robot (or the simulator's success check) has ended the episode.
    fn outcome(&self) -> Option<EpisodeOutcome>;

    /// Stops the arm at once (hardware: the e-stop frame); later commands must fail. Required:
    /// an e-stop that silently does nothing is the one default a robot trait must not have.
    fn emergency_stop(&mut self) -> Result<(), RobotError>;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clamping_names_the_joints_outside_and_repairs_nan() {
        let l = JointLimits::default();
        let mut q = [0.0, -0.1, 0.1, 0.0, f64::NAN, 0.0, 0.08];
        assert_eq!(l.clamp(&mut q), vec![1, 2, 4, 6]);
        assert!(l.contains(&q, 0.0));
        assert_eq!(q[6], PIPER_GRIPPER_MAX_M);
        assert_eq!(q[4], 0.0);
        assert!(!l.contains(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.071], 1e-6));
    }
}
