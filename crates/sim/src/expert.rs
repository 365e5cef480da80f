//! Scripted controllers: the privileged **expert** of each task (true forces, true thresholds;
//! speed, approach and grip targets vary by seed), and the **open-loop** baseline that follows
//! the same motion but replaces every force-dependent set-point by what vision alone can know:
//! the population mean of the hidden parameters (and, for the cherry, a size estimate with the
//! error of a 64-pixel camera). Between the two, the **observable** demonstrator moves as the
//! expert does and uses force feedback, but switches only on what a learner's sensors show
//! (touch, not the hidden thickness; a force inside every twirling band, not the hidden band's
//! centre): a privileged demonstrator's switches on hidden state are what a policy imitating it
//! can only average.

use nalgebra::{Isometry3, Point3, Translation3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tactile_io::payload::Action;
use tactile_io::synthetic::PadParams;

use crate::env::{Env, tool_down};
use crate::grip::PadContact;
use crate::piper::{IkSolver, tcp_pose};
use crate::tasks::{self, CHIP_CENTER_Z_MM, PLATE, TaskKind, TaskParams, WIPE_REGION};

/// Which controller.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Policy {
    /// Privileged expert with force feedback.
    Expert,
    /// The expert restricted to what a learner can observe, for demonstrations a policy can
    /// imitate: it closes on the chip and the cherry until the pads *touch* (the privileged
    /// expert switches to its slow closing 1 mm outside the hidden thickness or the true
    /// diameter), and it holds the pens at the middle of [`tasks::TWIRL_BAND_CORE_N`], a force
    /// inside every trial's band (the privileged expert aims at the hidden band's centre).
    /// Everything else is the expert's, seed for seed.
    Observable,
    /// The expert's motion with mean set-points and no force feedback.
    OpenLoop,
}

impl std::str::FromStr for Policy {
    type Err = crate::UnknownName;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "expert" => Ok(Policy::Expert),
            "observable" => Ok(Policy::Observable),
            "open-loop" => Ok(Policy::OpenLoop),
            other => Err(crate::UnknownName {
                what: "policy",
                got: other.into(),
                expected: "expert, observable or open-loop",
            }),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    Approach,
    Descend,
    Close,
    Lift,
    Transport,
    Lower,
    Release,
    Retreat,
}

/// A scripted controller for one trial.
pub struct Scripted {
    policy: Policy,
    task: TaskKind,
    phase: Phase,
    phase_start: u32,
    speed: f64,
    hover_mm: f64,
    force_target: f64,
    /// Commanded gripper opening, mm.
    opening_mm: f64,
    /// Commanded TCP height offset for wiping (P-controlled), mm.
    z_cmd: f64,
    /// Last commanded arm joints (IK warm start).
    q_cmd: [f64; 6],
    q6_home: f64,
    vision_size_mm: f64,
    start: Point3<f64>,
    /// Frames (at speed 1) of the approach and of the descent: 60 and 40 for a trial's own
    /// plan, shorter for the way left after a take-over ([`Scripted::take_over`]).
    approach_frames: f64,
    descend_frames: f64,
    /// Where the descent starts: the hover point above the object, or the gripper's pose where
    /// a take-over found it already over the object.
    descend_from: Option<Point3<f64>>,
    /// The observable demonstrator's closing has felt the pads touch (latched: a frame without
    /// touch, when the perturbed arm carries the pads off the object, does not resume the
    /// steady closing).
    touched: bool,
}

/// How far in x-y from the object a gripper below the hover height may be for a take-over to
/// go on down from where it is, mm (the pads close 12 mm apart on the chip, 45 on the cherry).
pub const ALIGNED_MM: f64 = 3.0;

/// The approach's pace for a take-over's way to the hover point, mm per frame at speed 1 (the
/// plan's own approach from home covers 50 to 90 mm in its 60 frames).
const APPROACH_MM_PER_FRAME: f64 = 1.0;

/// Std of the cherry size estimate from the 64 px wrist view, mm (about 3 mm per pixel at grasp
/// distance).
const CHERRY_SIZE_ERROR_MM: f64 = 2.5;

/// Grip force at which the observable demonstrator takes the pads as touching, N (well above
/// the tactile noise, well below every force target).
const TOUCH_N: f64 = 0.05;

/// How far the pads' centre may be from the object, in x-y, for the observable demonstrator to
/// go on closing before touch, mm (the chip is 25-35 mm across, the cherry 18-26).
const OFF_OBJECT_MM: f64 = 6.0;

fn lerp(a: Point3<f64>, b: Point3<f64>, s: f64) -> Point3<f64> {
    let s = s.clamp(0.0, 1.0);
    let s = 0.5 - 0.5 * (std::f64::consts::PI * s).cos();
    a + (b - a) * s
}

impl Scripted {
    /// A controller for the trial `env` was just reset to, varied by `seed`.
    pub fn new(policy: Policy, env: &Env, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x2545_F491_4F6C_DD1D) ^ 0xE7);
        let task = env.trial().task;
        let q = env.rig().arm.q;
        let force_target = match task {
            TaskKind::Chip => rng.random_range(0.5..1.0),
            TaskKind::Cherry => rng.random_range(2.0..4.5),
            TaskKind::Wiping => rng.random_range(4.0..6.0),
            TaskKind::Twirling => 0.0,
        };
        let vision_size_mm = match &env.trial().params {
            TaskParams::Cherry { diameter_mm, .. } => {
                // Box-Muller: the size-estimate error of a 64 px camera (std 2.5 mm: the wrist view
                // spans about 3 mm per pixel at grasp distance).
                let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-12), rng.random());
                diameter_mm + CHERRY_SIZE_ERROR_MM * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
            }
            _ => 0.0,
        };
        Self {
            policy,
            task,
            phase: Phase::Approach,
            phase_start: 0,
            speed: rng.random_range(0.8..1.25),
            hover_mm: rng.random_range(40.0..60.0),
            force_target,
            opening_mm: q[6] * 1000.0,
            z_cmd: 0.0,
            q_cmd: [q[0], q[1], q[2], q[3], q[4], q[5]],
            q6_home: q[5],
            vision_size_mm,
            start: Point3::from(tcp_pose(&[q[0], q[1], q[2], q[3], q[4], q[5]]).translation.vector),
            touched: false,
            approach_frames: 60.0,
            descend_frames: 40.0,
            descend_from: None,
        }
    }

    /// A controller that takes over a trial in progress (DAgger's labeller: Ross et al., 2011):
    /// from the state `env` is in now, whoever moved the arm there. Its plan starts here. In
    /// the grasping tasks the gripper opens, and a gripper already below the hover height within
    /// [`ALIGNED_MM`] of the object in x-y goes on down from where it is (the rest of the
    /// descent's 40 frames, in proportion to the height left); anywhere else the approach runs
    /// from the present pose to the hover point, at about the plan's pace (1 mm a frame at
    /// speed 1, 10 to 60 frames), so an aligned gripper is never sent back up and a misplaced
    /// one is. The wiping height loop starts from the eraser's present height (so a pass in
    /// progress goes on pressing instead of rising to the start height). `None` for twirling: its wrist
    /// oscillates on a clock about the home angle of the trial's first frame, which a state in
    /// mid-trial does not tell. Everything seeded (speed, hover height, force target) is what
    /// [`Scripted::new`] draws for `seed`.
    pub fn take_over(policy: Policy, env: &Env, seed: u64) -> Option<Self> {
        let mut s = Self::new(policy, env, seed);
        s.phase_start = env.frame();
        match s.task {
            TaskKind::Twirling => return None,
            TaskKind::Wiping => {
                let tcp = tcp_pose(&env.rig().arm.arm()).translation.vector;
                s.z_cmd = tcp.z - wipe_start_z();
            }
            TaskKind::Chip | TaskKind::Cherry => {
                let (obj, _, _, open_mm) = grasp_target(env);
                let above = obj + nalgebra::Vector3::z() * s.hover_mm;
                let tcp = Point3::from(tcp_pose(&env.rig().arm.arm()).translation.vector);
                let off_mm = ((tcp.x - obj.x).powi(2) + (tcp.y - obj.y).powi(2)).sqrt();
                s.opening_mm = open_mm;
                if tcp.z < above.z && off_mm <= ALIGNED_MM {
                    s.phase = Phase::Descend;
                    s.descend_from = Some(tcp);
                    s.descend_frames = 40.0 * ((tcp.z - obj.z) / s.hover_mm).clamp(0.05, 1.0);
                } else {
                    s.start = tcp;
                    s.approach_frames = ((tcp - above).norm() / APPROACH_MM_PER_FRAME).clamp(10.0, 60.0);
                }
            }
        }
        Some(s)
    }

    fn frames(&self, n: f64) -> u32 {
        (n / self.speed).round().max(1.0) as u32
    }

    fn ik(&mut self, p: Point3<f64>, yaw: f64) -> [f64; 6] {
        let target = Isometry3::from_parts(Translation3::from(p.coords), tool_down(yaw));
        let solver = IkSolver { max_iters: 25, tol_mm: 0.02, ..Default::default() };
        self.q_cmd = match solver.solve(&target, &self.q_cmd, tcp_pose) {
            Ok(q) => q,
            // Keep the closest pose the solver reached; the next frame continues from it.
            Err(crate::piper::IkError::NoConvergence { best, .. }) => best,
        };
        self.q_cmd
    }

    fn action(&self, q: [f64; 6]) -> Action {
        let v = [q[0], q[1], q[2], q[3], q[4], q[5], self.opening_mm / 1000.0].map(|x| x as f32);
        Action::new(&v).unwrap_or_else(|e| unreachable!("finite joint targets: {e}"))
    }

    fn next_phase(&mut self, phase: Phase, frame: u32) {
        self.phase = phase;
        self.phase_start = frame;
    }

    /// The action for the current state of `env`.
    pub fn act(&mut self, env: &Env) -> Action {
        match self.task {
            TaskKind::Chip | TaskKind::Cherry => self.pick_place(env),
            TaskKind::Wiping => self.wipe(env),
            TaskKind::Twirling => self.twirl(env),
        }
    }

    /// The squeeze (opening deficit) the mean trial needs for the mean force target.
    fn mean_squeeze(&self) -> f64 {
        let pad = PadParams::default();
        match self.task {
            TaskKind::Chip => {
                let (f, k) = (0.75, 40.0);
                2.0 * pad_depth_for_force(&tasks::CHIP_CONTACT, &pad, f) + f / k
            }
            TaskKind::Cherry => {
                let (f, k) = (3.25, 9.5);
                let c = PadContact::Sphere { r_mm: self.vision_size_mm / 2.0 };
                2.0 * pad_depth_for_force(&c, &pad, f) + f / k
            }
            _ => 0.0,
        }
    }

    /// One frame of the feedback experts' closing while the force is below its target: the
    /// expert closes fast to 1 mm outside the object, slower to 0.2 mm, then finely; the
    /// observable expert switches on what the sensors show.
    fn close_step(&mut self, env: &Env, obj: Point3<f64>, width: f64) {
        let f = env.trial().state.grip.force_n;
        // The finest closing rate, used while watching the force.
        let fine = if self.task == TaskKind::Chip { 0.004 } else { 0.06 };
        let o = self.opening_mm;
        self.opening_mm = if self.policy == Policy::Expert {
            // Fast to 1 mm outside the object, slower to 0.2 mm, then finely.
            if o > width + 1.0 {
                (o - 1.5).max(width + 1.0)
            } else if o > width + 0.2 {
                (o - 0.05).max(width + 0.2)
            } else {
                (o - fine).max(0.0)
            }
        } else {
            // Fast to 1 mm outside the largest object vision allows (the chip's thickest; the
            // cherry's size estimate plus two of its errors), then at a steady rate until the pads
            // touch, then finely: every switch is on something the sensors show.
            let (outside, steady) = if self.task == TaskKind::Chip {
                (tasks::CHIP_THICKNESS_RANGE_MM[1] + 1.0, 0.03)
            } else {
                (self.vision_size_mm + 2.0 * CHERRY_SIZE_ERROR_MM + 1.0, 0.3)
            };
            self.touched |= f > TOUCH_N;
            // Where the pads are: the wrist camera shows whether the object is between them. Off
            // it (the perturbed arm wandering), closing waits, so the pads never close below the
            // object beside it.
            let tcp = tcp_pose(&env.rig().arm.arm()).translation.vector;
            let off_mm = ((tcp.x - obj.x).powi(2) + (tcp.y - obj.y).powi(2)).sqrt();
            if self.touched {
                (o - fine).max(0.0)
            } else if off_mm > OFF_OBJECT_MM {
                o
            } else if o > outside {
                (o - 1.5).max(outside)
            } else {
                (o - steady).max(0.0)
            }
        };
    }

    fn pick_place(&mut self, env: &Env) -> Action {
        let frame = env.frame();
        let t = f64::from(frame - self.phase_start);
        let trial = env.trial();
        let (obj, yaw, width, open_mm) = grasp_target(env);
        let above = obj + nalgebra::Vector3::z() * self.hover_mm;
        let (pc, _, top) = PLATE;
        let drop_at = Point3::new(pc[0], pc[1], obj.z + top + 2.0);
        let drop_above = drop_at + nalgebra::Vector3::z() * self.hover_mm;
        let p = match self.phase {
            Phase::Approach => {
                self.opening_mm = open_mm;
                let n = self.frames(self.approach_frames);
                if frame - self.phase_start >= n {
                    self.next_phase(Phase::Descend, frame);
                }
                lerp(self.start, above, t / f64::from(n))
            }
            Phase::Descend => {
                let n = self.frames(self.descend_frames);
                if frame - self.phase_start >= n + 5 {
                    self.next_phase(Phase::Close, frame);
                }
                lerp(self.descend_from.unwrap_or(above), obj, t / f64::from(n))
            }
            Phase::Close => {
                match self.policy {
                    Policy::Expert | Policy::Observable => {
                        let f = trial.state.grip.force_n;
                        if f >= self.force_target {
                            self.next_phase(Phase::Lift, frame);
                        } else {
                            self.close_step(env, obj, width);
                        }
                    }
                    Policy::OpenLoop => {
                        let size = if self.task == TaskKind::Chip {
                            tasks::nominal::CHIP_THICKNESS_MM
                        } else {
                            self.vision_size_mm
                        };
                        let goal = size - self.mean_squeeze();
                        self.opening_mm = (self.opening_mm - 1.5).max(goal);
                        if self.opening_mm <= goal && t > 20.0 {
                            self.next_phase(Phase::Lift, frame);
                        }
                    }
                }
                obj
            }
            Phase::Lift => {
                let n = self.frames(40.0);
                if frame - self.phase_start >= n {
                    self.next_phase(Phase::Transport, frame);
                }
                lerp(obj, above, t / f64::from(n))
            }
            Phase::Transport => {
                let n = self.frames(70.0);
                if frame - self.phase_start >= n {
                    self.next_phase(Phase::Lower, frame);
                }
                lerp(above, drop_above, t / f64::from(n))
            }
            Phase::Lower => {
                let n = self.frames(40.0);
                if frame - self.phase_start >= n + 5 {
                    self.next_phase(Phase::Release, frame);
                }
                lerp(drop_above, drop_at, t / f64::from(n))
            }
            Phase::Release => {
                self.opening_mm = open_mm;
                if t > 10.0 {
                    self.next_phase(Phase::Retreat, frame);
                }
                drop_at
            }
            Phase::Retreat => lerp(drop_at, drop_above, t / 30.0),
        };
        let q = self.ik(p, yaw);
        self.action(q)
    }

    fn wipe(&mut self, env: &Env) -> Action {
        let frame = f64::from(env.frame());
        let trial = env.trial();
        let ([x0, x1], _, _) = WIPE_REGION;
        let nominal_z = tasks::BOARD_Z_MM + tasks::ERASER_REACH_MM;
        // Stroke path (x, y) over time: approach, pass 1, shift, pass 2.
        let n = |f: f64| f / self.speed;
        let (xa, xb) = (x0 - 25.0, x1 + 15.0);
        let (ya, yb) = (-18.0, 18.0);
        let t1 = n(50.0);
        let t2 = t1 + n(140.0);
        let t3 = t2 + n(25.0);
        let t4 = t3 + n(140.0);
        let s = |a: f64, b: f64| ((frame - a) / (b - a)).clamp(0.0, 1.0);
        let (x, y) = if frame < t1 {
            (xa, ya)
        } else if frame < t2 {
            (xa + (xb - xa) * s(t1, t2), ya)
        } else if frame < t3 {
            (xb, ya + (yb - ya) * s(t2, t3))
        } else {
            (xb + (xa - xb) * s(t3, t4), yb)
        };
        let z = match self.policy {
            Policy::Expert | Policy::Observable => {
                let f = trial.state.board_force_n;
                if f < 0.5 {
                    // Not touching yet: go down steadily.
                    self.z_cmd -= 0.6;
                } else {
                    self.z_cmd += (0.12 * (f - self.force_target)).clamp(-0.6, 0.6);
                }
                wipe_start_z() + self.z_cmd
            }
            Policy::OpenLoop => {
                // Mean board height, mean foam stiffness (2.25 N/mm), mean force target (5 N).
                let goal = nominal_z - 5.0 / 2.25;
                (wipe_start_z() - 0.6 * frame).max(goal)
            }
        };
        let q = self.ik(Point3::new(x, y, z), 0.0);
        self.action(q)
    }

    fn twirl(&mut self, env: &Env) -> Action {
        let frame = f64::from(env.frame());
        let trial = env.trial();
        match self.policy {
            Policy::Expert | Policy::Observable => {
                if let TaskParams::Twirling { band, .. } = &trial.params {
                    let goal = match self.policy {
                        Policy::Expert => 0.5 * (band[0] + band[1]),
                        _ => 0.5 * (tasks::TWIRL_BAND_CORE_N[0] + tasks::TWIRL_BAND_CORE_N[1]),
                    };
                    let f = trial.state.grip.force_n;
                    self.opening_mm -= (0.03 * (goal - f)).clamp(-0.05, 0.05);
                }
            }
            Policy::OpenLoop => {
                // Mean pen, mean band centre (2.5 N): a fixed opening.
                let c = PadContact::Cylinders { r_mm: 3.5, n: 2, pitch_mm: 9.0 };
                let d = pad_depth_for_force(&c, &PadParams::default(), 2.5);
                self.opening_mm = tasks::nominal::PEN_DIAMETER_MM - 2.0 * d;
            }
        }
        let mut q = self.q_cmd;
        // Wrist oscillation after a one-second settling period.
        let w = std::f64::consts::TAU * 0.75 * self.speed;
        q[5] = self.q6_home + if frame > 30.0 { 0.6 * (w * (frame - 30.0) / 30.0).sin() } else { 0.0 };
        self.action(q)
    }
}

/// The eraser's commanded height before it descends to the board, mm: 25 mm above the nominal
/// contact height.
fn wipe_start_z() -> f64 {
    tasks::BOARD_Z_MM + tasks::ERASER_REACH_MM + 25.0
}

/// The grasping tasks' object: its grasp point, yaw, width across the pads and the gripper's
/// opening for the approach, mm.
fn grasp_target(env: &Env) -> (Point3<f64>, f64, f64, f64) {
    match &env.trial().params {
        TaskParams::Chip { xy, yaw, thickness_mm, .. } => {
            (Point3::new(xy[0], xy[1], CHIP_CENTER_Z_MM), *yaw, *thickness_mm, 12.0)
        }
        TaskParams::Cherry { xy, diameter_mm, .. } => {
            (Point3::new(xy[0], xy[1], diameter_mm / 2.0), 0.0, *diameter_mm, 45.0)
        }
        _ => unreachable!("pick_place runs only chip and cherry"),
    }
}

/// Pad penetration at which `c` carries `force` (inverse of the closed-form pad force).
fn pad_depth_for_force(c: &PadContact, pad: &PadParams, force: f64) -> f64 {
    let (mut lo, mut hi) = (0.0, 10.0);
    for _ in 0..60 {
        let d = 0.5 * (lo + hi);
        if c.force(pad, d) > force {
            hi = d;
        } else {
            lo = d;
        }
    }
    0.5 * (lo + hi)
}
