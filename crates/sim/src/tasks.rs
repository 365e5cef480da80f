//! The four contact-rich tasks: hidden per-trial parameters drawn from a seed, the stylized
//! object physics that reacts to the gripper, and the success check with its failure reasons.
//! Numbers and their sources: `docs/sim.md`.

use std::fmt;

use nalgebra::{Isometry3, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tactile_io::synthetic::PadParams;

use crate::grip::{Grip, PadContact, solve};
use crate::render::{Object, Shape};

/// Standard gravity, m/s^2.
pub const G: f64 = 9.81;

pub use tactile_io::tasks::{TaskKind, UnknownTask};

/// Why a trial failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum FailureReason {
    /// The chip broke (grip force past its break force).
    Broken,
    /// The cherry was crushed.
    Crushed,
    /// The object (or eraser, or pens) fell out of the grasp.
    Dropped,
    /// Released away from the target plate.
    Misplaced,
    /// The eraser lost contact with the board while wiping (it leaves marks).
    LostContact,
    /// Pressed the board harder than the force band allows.
    ExcessForce,
    /// The episode ended before the task was done.
    Timeout,
}

impl FailureReason {
    /// Name used in reports.
    pub fn name(self) -> &'static str {
        match self {
            FailureReason::Broken => "broken",
            FailureReason::Crushed => "crushed",
            FailureReason::Dropped => "dropped",
            FailureReason::Misplaced => "misplaced",
            FailureReason::LostContact => "lost contact",
            FailureReason::ExcessForce => "excess force",
            FailureReason::Timeout => "timeout",
        }
    }
}

impl fmt::Display for FailureReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Table-top plate the objects go on (centre, radius, top height), mm.
pub const PLATE: ([f64; 2], f64, f64) = ([255.0, 70.0], 45.0, 4.0);
/// Wiping target region on the board: x range, y range (mm), cell size (mm).
pub const WIPE_REGION: ([f64; 2], [f64; 2], f64) = ([210.0, 320.0], [-40.0, 40.0], 10.0);
/// Eraser footprint half extents (x, y), mm.
pub const ERASER_HALF: [f64; 2] = [12.0, 28.0];
/// Distance from the TCP down to the eraser's wiping face when held, mm (est.).
pub const ERASER_REACH_MM: f64 = 45.0;
/// Nominal board surface height, mm.
pub const BOARD_Z_MM: f64 = 20.0;
/// Normal-force band of a valid wipe, N (est. 2-8 N).
pub const WIPE_BAND: [f64; 2] = [2.0, 8.0];
/// Pen relative rotation required for success, rad.
pub const TWIRL_TARGET_RAD: f64 = std::f64::consts::PI;
/// Pen rotation gained per radian of wrist (J6) motion while the grip is in the band.
pub const TWIRL_GAIN: f64 = 0.5;

/// Hidden and visible parameters of one trial.
#[derive(Clone, Debug, PartialEq)]
pub enum TaskParams {
    /// Chip: standing in a holder, pinched across its thickness.
    Chip {
        /// Centre position on the table (x, y), mm; visible.
        xy: [f64; 2],
        /// Yaw of its face normal, rad; visible.
        yaw: f64,
        /// Thickness, mm (1.2-1.8); hidden.
        thickness_mm: f64,
        /// Compressive stiffness, N/mm; hidden.
        stiffness: f64,
        /// Break force, N (U(1.5, 3.0)); hidden.
        break_n: f64,
        /// Mass, kg.
        mass_kg: f64,
    },
    /// Cherry.
    Cherry {
        /// Position (x, y), mm; visible.
        xy: [f64; 2],
        /// Diameter, mm (U(20, 30)); visible.
        diameter_mm: f64,
        /// Flesh stiffness, N/mm; hidden.
        stiffness: f64,
        /// Crush force, N (U(8, 15)); hidden.
        crush_n: f64,
        /// Mass, kg.
        mass_kg: f64,
    },
    /// Whiteboard wiping.
    Wiping {
        /// Board height offset from nominal, mm; hidden.
        board_offset_mm: f64,
        /// Board friction; hidden.
        friction: f64,
        /// Eraser foam stiffness, N/mm; hidden.
        foam_stiffness: f64,
    },
    /// Two pens.
    Twirling {
        /// Pen diameter, mm (7 nominal); hidden variation.
        diameter_mm: f64,
        /// Grip force band in which the pens turn, N; hidden.
        band: [f64; 2],
    },
}

/// Mean hidden parameters: what a controller without force feedback must assume.
pub mod nominal {
    /// Chip thickness, mm.
    pub const CHIP_THICKNESS_MM: f64 = 1.5;
    /// Pen diameter, mm.
    pub const PEN_DIAMETER_MM: f64 = 7.0;
}

/// The range the chip's hidden thickness is drawn from, mm.
pub const CHIP_THICKNESS_RANGE_MM: [f64; 2] = [1.2, 1.8];
/// The range the twirling band's lower edge is drawn from, N.
pub const TWIRL_BAND_LOW_N: [f64; 2] = [1.0, 2.0];
/// The range the twirling band's width is drawn from, N.
pub const TWIRL_BAND_WIDTH_N: [f64; 2] = [1.5, 2.5];
/// Grip forces inside every twirling band that can be drawn: from the highest lower edge to the
/// lowest upper edge, N.
pub const TWIRL_BAND_CORE_N: [f64; 2] = [TWIRL_BAND_LOW_N[1], TWIRL_BAND_LOW_N[0] + TWIRL_BAND_WIDTH_N[0]];

/// How the chip (standing) meets the pads: its top 16 mm across the pad width.
pub const CHIP_CONTACT: PadContact = PadContact::Flat { half: [9.5, 8.0] };
/// How the eraser handle meets the pads.
pub const ERASER_CONTACT: PadContact = PadContact::Flat { half: [9.0, 12.0] };
/// Eraser handle width between the pads, mm.
pub const ERASER_WIDTH_MM: f64 = 30.0;
/// Height of the chip's centre above the table (it stands in a holder), mm.
pub const CHIP_CENTER_Z_MM: f64 = 30.0;

impl TaskParams {
    /// Draws the parameters of a trial.
    pub fn draw(task: TaskKind, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5EED_7A5C_0000_0000 ^ (task as u64) << 56);
        let mut u = |lo: f64, hi: f64| lo + (hi - lo) * rng.random::<f64>();
        match task {
            TaskKind::Chip => TaskParams::Chip {
                xy: [u(220.0, 280.0), u(-70.0, -30.0)],
                yaw: u(-0.4, 0.4),
                thickness_mm: u(CHIP_THICKNESS_RANGE_MM[0], CHIP_THICKNESS_RANGE_MM[1]),
                stiffness: u(20.0, 60.0),
                break_n: u(1.5, 3.0),
                mass_kg: u(0.002, 0.004),
            },
            TaskKind::Cherry => TaskParams::Cherry {
                xy: [u(220.0, 280.0), u(-70.0, -30.0)],
                diameter_mm: u(20.0, 30.0),
                stiffness: u(4.0, 15.0),
                crush_n: u(8.0, 15.0),
                mass_kg: u(0.006, 0.010),
            },
            TaskKind::Wiping => {
                TaskParams::Wiping { board_offset_mm: u(-6.0, 6.0), friction: u(0.3, 0.6), foam_stiffness: u(1.5, 3.0) }
            }
            TaskKind::Twirling => {
                let lo = u(TWIRL_BAND_LOW_N[0], TWIRL_BAND_LOW_N[1]);
                TaskParams::Twirling {
                    diameter_mm: u(6.8, 7.2),
                    band: [lo, lo + u(TWIRL_BAND_WIDTH_N[0], TWIRL_BAND_WIDTH_N[1])],
                }
            }
        }
    }
}

/// Where the held or free object is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ObjectState {
    /// Resting where it started.
    Resting,
    /// Held and moving with the gripper.
    Held,
    /// Released on the plate.
    Placed,
    /// Fell or was released elsewhere.
    Lost,
}

/// The changing state of a trial.
#[derive(Clone, Debug, PartialEq)]
pub struct TaskState {
    /// Object (chip, cherry) or held tool (eraser, pens) state.
    pub object: ObjectState,
    /// Current object centre (chip, cherry), mm.
    pub object_pos: Point3<f64>,
    /// The latest grip.
    pub grip: Grip,
    /// Wiping: normal force on the board, N.
    pub board_force_n: f64,
    /// Wiping: cells of the target region wiped so far.
    pub wiped: Vec<bool>,
    /// Wiping: consecutive frames without contact while over the region.
    pub contact_gap: u32,
    /// Wiping: whether the eraser has touched the region at all.
    pub wipe_started: bool,
    /// Twirling: pen rotation relative to the fingers, rad.
    pub twirl_rad: f64,
    /// The outcome once decided.
    pub outcome: Option<Result<(), FailureReason>>,
}

/// One trial: parameters and state.
#[derive(Clone, Debug, PartialEq)]
pub struct Trial {
    /// Which task.
    pub task: TaskKind,
    /// Its parameters.
    pub params: TaskParams,
    /// Its state.
    pub state: TaskState,
}

/// What the physics needs from the rig each frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigSample {
    /// Base-from-TCP pose.
    pub tcp: Isometry3<f64>,
    /// Gripper opening, mm.
    pub opening_mm: f64,
    /// TCP acceleration magnitude, m/s^2.
    pub accel: f64,
    /// Wrist joint (J6) change since the last frame, rad.
    pub dq6: f64,
    /// Frame index.
    pub frame: u32,
}

impl Trial {
    /// A new trial.
    pub fn new(task: TaskKind, seed: u64) -> Self {
        let params = TaskParams::draw(task, seed);
        let object_pos = match &params {
            TaskParams::Chip { xy, .. } => Point3::new(xy[0], xy[1], CHIP_CENTER_Z_MM),
            TaskParams::Cherry { xy, diameter_mm, .. } => Point3::new(xy[0], xy[1], diameter_mm / 2.0),
            _ => Point3::origin(),
        };
        let (cols, rows) = wipe_grid();
        let held = matches!(task, TaskKind::Wiping | TaskKind::Twirling);
        Self {
            task,
            params,
            state: TaskState {
                object: if held { ObjectState::Held } else { ObjectState::Resting },
                object_pos,
                grip: Grip { force_n: 0.0, pad_depth_mm: 0.0 },
                board_force_n: 0.0,
                wiped: vec![false; cols * rows],
                contact_gap: 0,
                wipe_started: false,
                twirl_rad: 0.0,
                outcome: None,
            },
        }
    }

    /// Object width between the pads and its contact, for the current task.
    pub fn grasp_geometry(&self) -> (f64, PadContact, f64) {
        match &self.params {
            TaskParams::Chip { thickness_mm, stiffness, .. } => (*thickness_mm, CHIP_CONTACT, *stiffness),
            TaskParams::Cherry { diameter_mm, stiffness, .. } => {
                (*diameter_mm, PadContact::Sphere { r_mm: diameter_mm / 2.0 }, *stiffness)
            }
            TaskParams::Wiping { .. } => (ERASER_WIDTH_MM, ERASER_CONTACT, 1e9),
            TaskParams::Twirling { diameter_mm, .. } => {
                (*diameter_mm, PadContact::Cylinders { r_mm: diameter_mm / 2.0, n: 2, pitch_mm: 9.0 }, 1e9)
            }
        }
    }

    /// Advances the object physics by one frame and updates the outcome.
    pub fn step(&mut self, pad: &PadParams, rig: &RigSample) {
        if self.state.outcome.is_some() {
            return;
        }
        let tcp = Point3::from(rig.tcp.translation.vector);
        let (width, contact, k_obj) = self.grasp_geometry();
        // The object is between the pads when the TCP is at it (or it is already held).
        let between = match self.state.object {
            ObjectState::Held => true,
            ObjectState::Resting => (tcp - self.state.object_pos).norm() < 6.0,
            _ => false,
        };
        self.state.grip = if between {
            solve(&contact, pad, k_obj, width - rig.opening_mm)
        } else {
            Grip { force_n: 0.0, pad_depth_mm: 0.0 }
        };
        let f = self.state.grip.force_n;
        let fail = |s: &mut TaskState, r| s.outcome = Some(Err(r));
        match self.params.clone() {
            TaskParams::Chip { break_n, mass_kg, .. } | TaskParams::Cherry { crush_n: break_n, mass_kg, .. } => {
                let broken = if self.task == TaskKind::Chip { FailureReason::Broken } else { FailureReason::Crushed };
                if f > break_n {
                    return fail(&mut self.state, broken);
                }
                // Friction of both pads must carry weight and inertia.
                let mu = if self.task == TaskKind::Chip { 0.3 } else { 0.25 };
                let hold_n = mass_kg * (G + rig.accel) / (2.0 * mu);
                let rest_z = match self.params {
                    TaskParams::Chip { .. } => CHIP_CENTER_Z_MM,
                    TaskParams::Cherry { diameter_mm, .. } => diameter_mm / 2.0,
                    _ => 0.0,
                };
                match self.state.object {
                    ObjectState::Resting if between && f >= hold_n && tcp.z > rest_z + 1.0 => {
                        self.state.object = ObjectState::Held;
                    }
                    ObjectState::Held => {
                        if f < hold_n {
                            // Released or slipped: where does it land?
                            let (c, r, top) = PLATE;
                            let on_plate = ((tcp.x - c[0]).powi(2) + (tcp.y - c[1]).powi(2)).sqrt() < r - 5.0;
                            let low = tcp.z < rest_z + top + 15.0;
                            self.state.object_pos =
                                Point3::new(tcp.x, tcp.y, rest_z + if on_plate { top } else { 0.0 });
                            if on_plate && low {
                                self.state.object = ObjectState::Placed;
                                self.state.outcome = Some(Ok(()));
                            } else {
                                self.state.object = ObjectState::Lost;
                                let reason = if low { FailureReason::Misplaced } else { FailureReason::Dropped };
                                fail(&mut self.state, reason);
                            }
                        } else {
                            self.state.object_pos = tcp;
                        }
                    }
                    _ => {}
                }
            }
            TaskParams::Wiping { board_offset_mm, friction, foam_stiffness } => {
                let board_z = BOARD_Z_MM + board_offset_mm;
                let face_z = tcp.z - ERASER_REACH_MM;
                let fn_board = foam_stiffness * (board_z - face_z).max(0.0);
                self.state.board_force_n = fn_board;
                // The board pushes the eraser up the fingers; drag acts along the stroke.
                let shear = fn_board * (1.0 + friction * friction).sqrt();
                if shear > 2.0 * pad.friction * f {
                    return fail(&mut self.state, FailureReason::Dropped);
                }
                if fn_board > WIPE_BAND[1] {
                    return fail(&mut self.state, FailureReason::ExcessForce);
                }
                let ([x0, x1], [y0, y1], cell) = WIPE_REGION;
                let over = tcp.x + ERASER_HALF[0] > x0
                    && tcp.x - ERASER_HALF[0] < x1
                    && tcp.y + ERASER_HALF[1] > y0
                    && tcp.y - ERASER_HALF[1] < y1;
                let in_band = fn_board >= WIPE_BAND[0];
                if over && in_band {
                    self.state.wipe_started = true;
                    self.state.contact_gap = 0;
                    let (cols, rows) = wipe_grid();
                    for r in 0..rows {
                        for c in 0..cols {
                            let (cx, cy) = (x0 + (c as f64 + 0.5) * cell, y0 + (r as f64 + 0.5) * cell);
                            if (cx - tcp.x).abs() <= ERASER_HALF[0] && (cy - tcp.y).abs() <= ERASER_HALF[1] {
                                self.state.wiped[r * cols + c] = true;
                            }
                        }
                    }
                } else if over && self.state.wipe_started {
                    self.state.contact_gap += 1;
                    if self.state.contact_gap > 4 {
                        return fail(&mut self.state, FailureReason::LostContact);
                    }
                }
                if self.wipe_coverage() >= 0.95 {
                    self.state.outcome = Some(Ok(()));
                }
            }
            TaskParams::Twirling { band, .. } => {
                // A grace period of one second to settle the grip.
                if rig.frame > 30 && f < band[0] {
                    return fail(&mut self.state, FailureReason::Dropped);
                }
                if f >= band[0] && f <= band[1] {
                    self.state.twirl_rad += TWIRL_GAIN * rig.dq6.abs();
                }
                if self.state.twirl_rad >= TWIRL_TARGET_RAD {
                    self.state.outcome = Some(Ok(()));
                }
            }
        }
    }

    /// Fraction of the wiping region's cells wiped.
    pub fn wipe_coverage(&self) -> f64 {
        let n = self.state.wiped.len().max(1);
        self.state.wiped.iter().filter(|&&w| w).count() as f64 / n as f64
    }

    /// Ends the trial at the frame limit (a timeout unless already decided).
    pub fn finish(&mut self) -> Result<(), FailureReason> {
        *self.state.outcome.get_or_insert(Err(FailureReason::Timeout))
    }

    /// Objects for the cameras (table, task objects); the rig adds itself.
    pub fn scene_objects(&self) -> Vec<Object> {
        let mut out = vec![Object {
            shape: Shape::Plane { point: Point3::origin(), normal: Vector3::z_axis() },
            colour: [0.62, 0.55, 0.45],
        }];
        let plate = |out: &mut Vec<Object>| {
            let (c, r, top) = PLATE;
            out.push(Object {
                shape: Shape::Cuboid {
                    pose: Isometry3::translation(c[0], c[1], top / 2.0),
                    half: Vector3::new(r, r, top / 2.0),
                },
                colour: [0.93, 0.93, 0.96],
            });
        };
        match &self.params {
            TaskParams::Chip { yaw, .. } => {
                plate(&mut out);
                let p = self.state.object_pos;
                let pose = Isometry3::new(p.coords, Vector3::z() * *yaw);
                out.push(Object {
                    shape: Shape::Cuboid { pose, half: Vector3::new(1.0, 22.0, 17.0) },
                    colour: [0.93, 0.78, 0.3],
                });
            }
            TaskParams::Cherry { diameter_mm, .. } => {
                plate(&mut out);
                out.push(Object {
                    shape: Shape::Sphere { center: self.state.object_pos, radius: diameter_mm / 2.0 },
                    colour: [0.65, 0.04, 0.08],
                });
            }
            TaskParams::Wiping { board_offset_mm, .. } => {
                let z = BOARD_Z_MM + board_offset_mm;
                out.push(Object {
                    shape: Shape::Cuboid {
                        pose: Isometry3::translation(265.0, 0.0, z / 2.0),
                        half: Vector3::new(120.0, 110.0, z / 2.0),
                    },
                    colour: [0.95, 0.95, 0.97],
                });
            }
            TaskParams::Twirling { .. } => {}
        }
        out
    }
}

/// Columns and rows of the wiping grid.
pub fn wipe_grid() -> (usize, usize) {
    let ([x0, x1], [y0, y1], cell) = WIPE_REGION;
    (((x1 - x0) / cell).round() as usize, ((y1 - y0) / cell).round() as usize)
}
