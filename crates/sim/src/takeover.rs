//! On-policy states labelled by the expert (DAgger, Ross, Gordon and Bagnell, 2011): a
//! [`TakeoverRobot`] is a simulated trial that a learned policy drives up to a chosen frame,
//! after which the privileged expert takes over from whatever state the policy left, and every
//! frame from there on is kept with the expert's action. Such an episode shows the states a
//! policy itself reaches (a gripper beside the chip, an eraser pressing too hard) and what the
//! expert does from them, which no demonstration contains.
//!
//! The robot knows no policy: it stands behind the same `Robot` trait as [`SimRobot`], so the
//! deployment's own control loop drives it, with its chunking, ensembling and safety layer.
//!
//! ```
//! use sim::env::EnvConfig;
//! use sim::expert::Policy;
//! use sim::takeover::{TakeoverEnd, TakeoverRobot};
//! use sim::tasks::TaskKind;
//! use tactile_io::payload::Action;
//! use tactile_io::robot::Robot;
//!
//! // A "policy" that holds the home pose for 5 frames, then the expert does the task.
//! let mut robot = TakeoverRobot::new(TaskKind::Chip, 3, EnvConfig::tiny(), 5, Policy::Expert);
//! while robot.outcome().is_none() {
//!     let hold = Action::new(&robot.observe().unwrap().obs.joints.position()).unwrap();
//!     robot.command(&hold).unwrap();
//! }
//! let (end, frames) = robot.into_parts();
//! assert_eq!(end, Some(TakeoverEnd::Taken { from_frame: 5, outcome: Ok(()) }));
//! assert!(frames.len() > 100);
//! ```

use tactile_io::payload::{Action, EpisodeOutcome, Observation};
use tactile_io::robot::{JointLimits, Robot, RobotError, RobotObservation};

use crate::env::EnvConfig;
use crate::expert::{Policy, Scripted};
use crate::robot::SimRobot;
use crate::tasks::{FailureReason, TaskKind};

/// Grip force above which a grasping task counts as holding at the take-over frame, N: the
/// expert's plan starts with an open gripper, so taking over a grasp would drop the object.
const HOLDING_N: f64 = 0.05;

/// How a take-over trial ended.
#[derive(Clone, Debug, PartialEq)]
pub enum TakeoverEnd {
    /// The expert took over at `from_frame` and the trial ended with `outcome`.
    Taken {
        /// The first frame the expert commanded.
        from_frame: u32,
        /// The trial's outcome under the expert.
        outcome: Result<(), FailureReason>,
    },
    /// The trial ended under the policy, before the take-over frame.
    EndedFirst(Result<(), FailureReason>),
    /// At the take-over frame the policy held the object (a grasping task with the pads
    /// loaded), or the task has no take-over (twirling: see [`Scripted::take_over`]).
    Refused(String),
}

/// A simulated trial whose commands come from the caller until frame `at_frame`, and from the
/// expert after it (see the module docs).
pub struct TakeoverRobot {
    robot: SimRobot,
    at_frame: u32,
    expert: Policy,
    seed: u64,
    frames: Vec<(Observation, Action)>,
    end: Option<TakeoverEnd>,
}

impl TakeoverRobot {
    /// Trial `seed` of `task`, taken over by `expert` at frame `at_frame`.
    pub fn new(task: TaskKind, seed: u64, config: EnvConfig, at_frame: u32, expert: Policy) -> Self {
        Self { robot: SimRobot::new(task, seed, config), at_frame, expert, seed, frames: Vec::new(), end: None }
    }

    /// The environment (privileged state: for labels and analysis, never for a policy).
    pub fn env(&self) -> &crate::env::Env {
        self.robot.env()
    }

    /// How the trial ended (`None` while it runs) and the expert's frames: each observation
    /// with the expert's action from it, from the take-over frame to the end.
    pub fn into_parts(self) -> (Option<TakeoverEnd>, Vec<(Observation, Action)>) {
        (self.end, self.frames)
    }

    /// The expert's run from the present state to the end of the trial.
    fn take_over(&mut self) -> Result<TakeoverEnd, RobotError> {
        let env = self.robot.env();
        let task = env.trial().task;
        let grasping = matches!(task, TaskKind::Chip | TaskKind::Cherry);
        if grasping && env.trial().state.grip.force_n > HOLDING_N {
            return Ok(TakeoverEnd::Refused(format!(
                "the pads hold {:.2} N at frame {}: taking over would drop the object",
                env.trial().state.grip.force_n,
                env.frame()
            )));
        }
        let from_frame = env.frame();
        let Some(mut ctrl) = Scripted::take_over(self.expert, env, self.seed) else {
            return Ok(TakeoverEnd::Refused(format!("{} has no take-over", task.name())));
        };
        loop {
            let obs = self.robot.observe()?.obs;
            let action = ctrl.act(self.robot.env());
            self.frames.push((obs, action));
            self.robot.command(&action)?;
            if let Some(outcome) = self.robot.task_outcome() {
                return Ok(TakeoverEnd::Taken { from_frame, outcome });
            }
        }
    }
}

impl Robot for TakeoverRobot {
    fn name(&self) -> &str {
        self.robot.name()
    }

    fn observe(&mut self) -> Result<RobotObservation, RobotError> {
        self.robot.observe()
    }

    fn limits(&self) -> JointLimits {
        self.robot.limits()
    }

    fn max_speed(&self) -> [f64; 7] {
        self.robot.max_speed()
    }

    /// Before the take-over frame, `action` moves the arm. At it, the expert runs the trial to
    /// its end within this call (the control loop then sees the outcome and stops).
    fn command(&mut self, action: &Action) -> Result<(), RobotError> {
        if self.end.is_some() {
            return Err(RobotError::Ended { robot: self.robot.name().to_string() });
        }
        if self.robot.env().frame() < self.at_frame {
            self.robot.command(action)?;
            if let Some(outcome) = self.robot.task_outcome() {
                self.end = Some(TakeoverEnd::EndedFirst(outcome));
            }
            return Ok(());
        }
        self.end = Some(self.take_over()?);
        Ok(())
    }

    fn outcome(&self) -> Option<EpisodeOutcome> {
        self.end.as_ref().map(|end| match end {
            TakeoverEnd::Taken { outcome, .. } | TakeoverEnd::EndedFirst(outcome) => EpisodeOutcome {
                success: Some(outcome.is_ok()),
                failure_reason: outcome.err().map(|r| r.name().to_string()),
            },
            TakeoverEnd::Refused(why) => EpisodeOutcome { success: None, failure_reason: Some(why.clone()) },
        })
    }

    fn emergency_stop(&mut self) -> Result<(), RobotError> {
        self.robot.emergency_stop()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hold(robot: &mut TakeoverRobot) -> Action {
        Action::new(&robot.observe().unwrap().obs.joints.position()).unwrap()
    }

    /// The expert's frames start at the take-over frame, each with the expert's action, and
    /// the frames before it are not kept; the expert succeeds from a state it did not plan.
    #[test]
    fn the_expert_takes_over_at_the_frame_and_only_its_frames_are_kept() {
        let mut robot = TakeoverRobot::new(TaskKind::Chip, 11, EnvConfig::tiny(), 40, Policy::Expert);
        // The "policy" drags the arm 0.1 rad off on J1 over 40 frames.
        let mut n = 0;
        while robot.outcome().is_none() {
            let mut q = hold(&mut robot).target();
            q[0] += 0.1 * (n as f32 / 40.0).min(1.0);
            robot.command(&Action::new(&q).unwrap()).unwrap();
            n += 1;
        }
        assert_eq!(n, 41, "40 policy commands, then the one that hands over");
        let (end, frames) = robot.into_parts();
        assert_eq!(end, Some(TakeoverEnd::Taken { from_frame: 40, outcome: Ok(()) }));
        let (first, _) = &frames[0];
        assert!(
            (first.time.secs() - 40.0 / 30.0).abs() < 1e-6,
            "the first kept frame is frame 40: t = {:?}",
            first.time
        );
        // The recorded actions are the expert's: the first one heads back from the dragged J1.
        let dragged = first.joints.position()[0];
        assert!((frames[1].1.target()[0] - dragged).abs() < 0.1, "a smooth start, not a jump");
    }

    /// A gripper the expert itself brought down over the chip is not sent back up: the
    /// take-over's first targets go on down from where it is, and the grasp succeeds.
    #[test]
    fn an_aligned_gripper_goes_on_down_from_where_it_is() {
        let mut robot = TakeoverRobot::new(TaskKind::Chip, 4, EnvConfig::tiny(), u32::MAX, Policy::Expert);
        let mut own = Scripted::new(Policy::Expert, robot.env(), 4);
        let height = |q: &[f32; 7]| {
            let q: [f64; 6] = std::array::from_fn(|i| f64::from(q[i]));
            crate::piper::tcp_pose(&q).translation.vector.z
        };
        // Drive with the expert's own plan until the gripper is halfway down.
        let mut last = f64::INFINITY;
        let mut frame = 0;
        loop {
            let a = own.act(robot.env());
            let z = height(&a.target());
            if z < last - 0.2 && z < 40.0 {
                break;
            }
            last = last.min(z);
            robot.command(&a).unwrap();
            frame += 1;
        }
        robot.at_frame = frame;
        while robot.outcome().is_none() {
            let a = hold(&mut robot);
            robot.command(&a).unwrap();
        }
        let (end, frames) = robot.into_parts();
        assert_eq!(end, Some(TakeoverEnd::Taken { from_frame: frame, outcome: Ok(()) }));
        let first: Vec<f64> = frames[..10].iter().map(|(_, a)| height(&a.target())).collect();
        assert!(first.windows(2).all(|w| w[1] <= w[0] + 1e-6), "heading down, never back up: {first:?}");
    }

    #[test]
    fn a_grasp_in_hand_and_twirling_are_refused_and_an_earlier_end_is_the_policys() {
        let mut twirl = TakeoverRobot::new(TaskKind::Twirling, 0, EnvConfig::tiny(), 0, Policy::Expert);
        let a = hold(&mut twirl);
        twirl.command(&a).unwrap();
        assert!(matches!(twirl.into_parts().0, Some(TakeoverEnd::Refused(why)) if why.contains("twirling")));

        // The expert itself drives until frame 200, by when it holds the chip in the air.
        let mut holding = TakeoverRobot::new(TaskKind::Chip, 0, EnvConfig::tiny(), 200, Policy::Expert);
        let mut own = Scripted::new(Policy::Expert, holding.env(), 0);
        while holding.outcome().is_none() {
            let a = own.act(holding.env());
            holding.command(&a).unwrap();
        }
        assert!(
            matches!(holding.into_parts(), (Some(TakeoverEnd::Refused(why)), f) if why.contains("drop") && f.is_empty())
        );

        // A take-over frame past the trial's end: the "policy" holds the home pose until the
        // trial times out, and no frame is the expert's.
        let mut late = TakeoverRobot::new(TaskKind::Chip, 0, EnvConfig::tiny(), u32::MAX, Policy::Expert);
        while late.outcome().is_none() {
            let a = hold(&mut late);
            late.command(&a).unwrap();
        }
        let outcome = late.outcome().unwrap();
        assert_eq!(outcome.success, Some(false));
        assert!(matches!(late.into_parts(), (Some(TakeoverEnd::EndedFirst(Err(_))), f) if f.is_empty()));
    }
}
