//! The simulated environment: `reset(seed)` and `step(action)` at 30 Hz, yielding exactly the
//! observation streams the policy reads (both cameras, both tactile sensors, joint state, contact flag)
//! in the payload types a hardware driver produces.

use nalgebra::{Isometry3, Point3, Translation3, Vector3};
use tactile_io::payload::{
    Action, CameraFrame, ContactThreshold, JointState, Observation, PayloadError, Side, TactileFrame, Timestamp,
};
use tactile_io::source::TactileSourceError;
use tactile_io::synthetic::{OpticsParams, PadParams, Slide, SyntheticSensor};

use crate::piper::{ControlReport, IkSolver, tcp_pose};
use crate::render::{Object, Scene, Shape};
use crate::rig::{Framing, Rig};
use crate::tasks::{ERASER_CONTACT, ERASER_REACH_MM, ERASER_WIDTH_MM, TaskKind, Trial};

/// Frame period, s.
pub const DT: f64 = 1.0 / 30.0;

/// Sensor geometry of the environment (a preset's image sizes).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnvConfig {
    /// Camera width and height per view, pixels.
    pub camera_px: u32,
    /// Tactile image width and height, pixels.
    pub tactile_wh: (u32, u32),
    /// Tactile pad mechanics.
    pub pad: PadParams,
    /// Tactile optics (noise included).
    pub optics: OpticsParams,
    /// Where the overhead camera stands.
    pub framing: Framing,
}

impl EnvConfig {
    /// `tiny`: 64 x 64 cameras, 64 x 112 tactile images.
    pub fn tiny() -> Self {
        Self {
            camera_px: 64,
            tactile_wh: (64, 112),
            pad: PadParams::default(),
            optics: OpticsParams::default(),
            framing: Framing::default(),
        }
    }

    /// `paper`: 224 x 224 cameras, 128 x 224 tactile images.
    pub fn paper() -> Self {
        Self { camera_px: 224, tactile_wh: (128, 224), ..Self::tiny() }
    }

    /// The sensor presets by name.
    pub const PRESETS: [&'static str; 2] = ["tiny", "paper"];

    /// A sensor preset by name (`tiny`, `paper`).
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "tiny" => Some(Self::tiny()),
            "paper" => Some(Self::paper()),
            _ => None,
        }
    }
}

/// Why a step could not run.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The action is not a valid 7-D joint target.
    #[error("invalid action: {0}")]
    Action(#[from] PayloadError),
    /// The episode already ended.
    #[error("the episode has ended; call reset")]
    Ended,
    /// A simulated sensor refused its reading (non-finite mechanics from a non-finite state).
    #[error(transparent)]
    Sensor(#[from] TactileSourceError),
}

/// The result of one step.
#[derive(Clone, Debug)]
pub struct StepResult {
    /// What the robot observes after the step.
    pub obs: Observation,
    /// Whether the episode ended (success, failure or the frame limit).
    pub done: bool,
    /// The outcome once it is decided.
    pub outcome: Option<Result<(), crate::tasks::FailureReason>>,
    /// Targets clamped to the joint limits or cut by speed limits this step.
    pub control: ControlReport,
}

/// A task environment.
pub struct Env {
    config: EnvConfig,
    trial: Trial,
    rig: Rig,
    pads: [SyntheticSensor; 2],
    frame: u32,
    tcp_hist: [Point3<f64>; 2],
    shear_mm: f64,
    done: bool,
}

/// A top-down tool orientation whose fingers open along `(cos yaw, sin yaw, 0)`.
pub fn tool_down(yaw: f64) -> nalgebra::UnitQuaternion<f64> {
    let y = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
    let z = -Vector3::z();
    let x = y.cross(&z);
    nalgebra::UnitQuaternion::from_basis_unchecked(&[x, y, z])
}

/// The home joint state of a task (IK for a top-down pose above the workspace) with `opening_m`.
///
/// # Errors
/// The IK's error if the home pose cannot be reached (never for the built-in tasks: tested);
/// there is no fallback pose, so an unreachable home is never silently replaced.
pub fn home(task: TaskKind) -> Result<[f64; 7], crate::piper::IkError> {
    let (p, opening_m) = match task {
        TaskKind::Chip | TaskKind::Cherry => (Point3::new(250.0, 0.0, 100.0), 0.06),
        TaskKind::Wiping => {
            (Point3::new(185.0, -18.0, 20.0 + ERASER_REACH_MM + 25.0), (ERASER_WIDTH_MM - 0.32) / 1000.0)
        }
        TaskKind::Twirling => (Point3::new(250.0, 0.0, 100.0), (crate::tasks::nominal::PEN_DIAMETER_MM - 0.8) / 1000.0),
    };
    let target = Isometry3::from_parts(Translation3::from(p.coords), tool_down(0.0));
    let q = IkSolver::default().solve(&target, &[0.0, 1.2, -1.0, 0.0, 0.9, 0.0], tcp_pose)?;
    Ok([q[0], q[1], q[2], q[3], q[4], q[5], opening_m])
}

impl Env {
    /// An environment for `task` (call [`Env::reset`] before stepping).
    pub fn new(task: TaskKind, config: EnvConfig) -> Self {
        Self::fresh(task, config, 0)
    }

    /// Trial `seed` of `task` at its start, before any physics or rendering.
    fn fresh(task: TaskKind, config: EnvConfig, seed: u64) -> Self {
        let pads = Side::BOTH.map(|s| SyntheticSensor::new(s, config.pad, config.optics, config.tactile_wh, seed));
        // The four home poses are fixed targets inside the workspace; the test
        // `every_task_home_pose_is_reached_by_the_ik` checks that each one solves.
        let rig = Rig::new(home(task).unwrap_or_else(|e| panic!("the {} home pose: {e}", task.name())));
        let p = Point3::from(tcp_pose(&rig.arm.arm()).translation.vector);
        Self {
            config,
            trial: Trial::new(task, seed),
            rig,
            pads,
            frame: 0,
            tcp_hist: [p; 2],
            shear_mm: 0.0,
            done: false,
        }
    }

    /// Starts trial `seed`: draws its parameters, puts the arm home, returns the first observation.
    pub fn reset(&mut self, seed: u64) -> Observation {
        *self = Self::fresh(self.trial.task, self.config, seed);
        self.update_physics(0.0);
        // At home the fingers are open and touch nothing: the pads read finite zeros.
        self.observe().unwrap_or_else(|e| unreachable!("the home pose's observation: {e}"))
    }

    /// The trial (privileged state: hidden parameters, true forces), for experts and checks.
    pub fn trial(&self) -> &Trial {
        &self.trial
    }

    /// The rig (true joint state).
    pub fn rig(&self) -> &Rig {
        &self.rig
    }

    /// Frames stepped so far.
    pub fn frame(&self) -> u32 {
        self.frame
    }

    fn tcp_point(&self) -> Point3<f64> {
        Point3::from(tcp_pose(&self.rig.arm.arm()).translation.vector)
    }

    /// Applies `action` (7 joint targets: `a_t = q_{t+1}^target`) for one frame.
    pub fn step(&mut self, action: &Action) -> Result<StepResult, EnvError> {
        let (outcome, control) = self.advance(action)?;
        Ok(StepResult { obs: self.observe()?, done: self.done, outcome, control })
    }

    /// [`Env::step`] without rendering the observation (for success-rate runs and tests, where
    /// the controller reads privileged state). Returns the outcome once decided.
    pub fn step_headless(
        &mut self,
        action: &Action,
    ) -> Result<Option<Result<(), crate::tasks::FailureReason>>, EnvError> {
        Ok(self.advance(action)?.0)
    }

    /// Control, physics and the episode clock for one frame.
    fn advance(
        &mut self,
        action: &Action,
    ) -> Result<(Option<Result<(), crate::tasks::FailureReason>>, ControlReport), EnvError> {
        if self.done {
            return Err(EnvError::Ended);
        }
        let target = action.target().map(f64::from);
        let q6_before = self.rig.arm.q[5];
        let control = self.rig.arm.step(&target, DT);
        self.frame += 1;
        self.update_physics(self.rig.arm.q[5] - q6_before);
        let mut outcome = self.trial.state.outcome;
        if outcome.is_none() && self.frame >= self.trial.task.episode_frames() {
            outcome = Some(self.trial.finish());
        }
        self.done = outcome.is_some();
        Ok((outcome, control))
    }

    fn update_physics(&mut self, dq6: f64) {
        let p = self.tcp_point();
        let a = (p - 2.0 * self.tcp_hist[1].coords + self.tcp_hist[0].coords).coords.norm() * 1e-3 / (DT * DT);
        self.tcp_hist = [self.tcp_hist[1], p];
        let sample = crate::tasks::RigSample {
            tcp: tcp_pose(&self.rig.arm.arm()),
            opening_mm: self.rig.opening_mm(),
            accel: if self.frame < 2 { 0.0 } else { a },
            dq6,
            frame: self.frame,
        };
        self.trial.step(&self.config.pad, &sample);
    }

    /// Renders the observation of the current state.
    ///
    /// # Errors
    /// [`EnvError::Sensor`] when a simulated pad's reading is not finite.
    pub fn observe(&mut self) -> Result<Observation, EnvError> {
        let time = Timestamp((f64::from(self.frame) * 1e9 / 30.0).round() as u64);
        let (_, contact, _) = self.trial.grasp_geometry();
        let depth = self.trial.state.grip.pad_depth_mm;
        let mut indenters = contact.indenters(depth);
        // Shear on the pads: the board pushes the eraser up the fingers (pad -y).
        let mut slide = Slide::default();
        if self.trial.task == TaskKind::Wiping && depth > 0.0 {
            let [hx, hy] = match ERASER_CONTACT {
                crate::grip::PadContact::Flat { half } => half,
                _ => [1.0, 1.0],
            };
            let kt_area = self.config.pad.shear_stiffness() * 4.0 * hx * hy;
            let want = -(self.trial.state.board_force_n / 2.0) / kt_area;
            slide.dy_mm = want - self.shear_mm;
            self.shear_mm = want;
        }
        if depth <= 0.0 {
            indenters.clear();
        }
        // The grasp is symmetric: both pads see the same contact in their own frames.
        let (l, r) = self.pads.split_at_mut(1);
        let [left, right] = l[0].step_symmetric(&mut r[0], &indenters, slide)?.map(|f| f.reading);
        let tactile = TactileFrame::new(left, right).unwrap_or_else(|e| unreachable!("pads share one geometry: {e}"));
        let scene = self.scene();
        let px = self.config.camera_px;
        let cameras = CameraFrame {
            overhead: Rig::overhead_camera_framed(self.config.framing, px, px).render(&scene),
            wrist: self.rig.wrist_camera(px, px).render(&scene),
        };
        let q = self.rig.arm.q.map(|v| v as f32);
        let joints = JointState::new(&q).unwrap_or_else(|e| unreachable!("joint state is clamped and finite: {e}"));
        let contact = tactile.contact(ContactThreshold::default());
        Ok(Observation { time, cameras, tactile, joints, contact })
    }

    /// The scene the cameras see.
    pub fn scene(&self) -> Scene {
        let mut scene = Scene { objects: self.trial.scene_objects(), ..Default::default() };
        scene.objects.extend(self.rig.objects());
        let tcp = tcp_pose(&self.rig.arm.arm());
        match self.trial.task {
            TaskKind::Wiping => scene.objects.push(Object {
                shape: Shape::Cuboid {
                    pose: tcp * Translation3::new(0.0, 0.0, ERASER_REACH_MM / 2.0),
                    half: Vector3::new(
                        crate::tasks::ERASER_HALF[0],
                        crate::tasks::ERASER_HALF[1],
                        ERASER_REACH_MM / 2.0,
                    ),
                },
                colour: [0.15, 0.3, 0.75],
            }),
            TaskKind::Twirling if self.trial.state.outcome != Some(Err(crate::tasks::FailureReason::Dropped)) => {
                // Two pens 9 mm apart, turning together about the axis between the pads.
                let (s, c) = self.trial.state.twirl_rad.sin_cos();
                let axis = Vector3::new(c, 0.0, -s);
                for dz in [-4.5, 4.5] {
                    let centre = Point3::new(s * dz, 0.0, c * dz);
                    let (a, b) = (tcp * (centre - axis * 70.0), tcp * (centre + axis * 70.0));
                    scene.objects.push(Object { shape: Shape::Capsule { a, b, radius: 3.5 }, colour: [0.1, 0.2, 0.8] });
                }
            }
            _ => {}
        }
        scene
    }
}
