//! The task vocabulary shared by the real rig and the simulator: the paper's four contact-rich
//! tasks, their command-line and metadata names, language prompts and episode lengths, and the
//! episode metadata of a task's recording or trial. The simulator's physics of each task lives in
//! `sim::tasks`; what a recording on the Piper needs to name its task is here, at the bottom
//! layer, so the hardware path does not depend on the simulator.
//!
//! ```
//! use tactile_io::tasks::TaskKind;
//! let task: TaskKind = "twirling".parse().unwrap();
//! assert_eq!(task.name(), "twirling");
//! assert!("stacking".parse::<TaskKind>().unwrap_err().to_string().contains("chip, cherry"));
//! let meta = task.episode_meta("agilex-piper", ["xense-L".into(), "xense-R".into()], 0);
//! assert_eq!(meta.prompt, task.prompt());
//! ```

use std::fmt;
use std::str::FromStr;

use crate::payload::{EpisodeMeta, N_SENSORS};

/// The four tasks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TaskKind {
    /// Potato-chip grasp and place.
    Chip,
    /// Cherry grasp and place.
    Cherry,
    /// Whiteboard wiping with a held eraser.
    Wiping,
    /// Two-pen twirling.
    Twirling,
}

impl TaskKind {
    /// All tasks, in the paper's table order.
    pub const ALL: [TaskKind; 4] = [TaskKind::Chip, TaskKind::Cherry, TaskKind::Wiping, TaskKind::Twirling];

    /// Command-line / metadata name.
    pub fn name(self) -> &'static str {
        match self {
            TaskKind::Chip => "chip",
            TaskKind::Cherry => "cherry",
            TaskKind::Wiping => "wiping",
            TaskKind::Twirling => "twirling",
        }
    }

    /// The language prompt.
    pub fn prompt(self) -> &'static str {
        match self {
            TaskKind::Chip => "pick up the potato chip and place it on the plate without breaking it",
            TaskKind::Cherry => "pick up the cherry and place it on the plate without crushing it",
            TaskKind::Wiping => "wipe the marked region of the whiteboard with the eraser",
            TaskKind::Twirling => "twirl the two pens half a turn without dropping them",
        }
    }

    /// Default episode length in 30 Hz frames.
    pub fn episode_frames(self) -> u32 {
        match self {
            TaskKind::Chip | TaskKind::Cherry => 450,
            TaskKind::Wiping => 420,
            TaskKind::Twirling => 300,
        }
    }

    /// The metadata of an episode of this task on `robot` with the tactile sensors `sensors`
    /// (left, right), at 30 Hz; `seed` is the trial's (0 on hardware).
    pub fn episode_meta(self, robot: &str, sensors: [String; N_SENSORS], seed: u64) -> EpisodeMeta {
        EpisodeMeta {
            task: self.name().into(),
            prompt: self.prompt().into(),
            seed,
            robot: robot.into(),
            sensors,
            fps: 30.0,
        }
    }
}

impl fmt::Display for TaskKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An unknown task name.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown task `{0}`: expected chip, cherry, wiping or twirling")]
pub struct UnknownTask(pub String);

impl FromStr for TaskKind {
    type Err = UnknownTask;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        TaskKind::ALL.into_iter().find(|t| t.name() == s.trim()).ok_or_else(|| UnknownTask(s.into()))
    }
}
