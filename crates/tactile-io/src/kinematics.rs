//! The Agilex Piper's geometry, for everything that places the arm in space (the simulator's
//! arm and cameras, and the `/tf` frames every recording carries): the modified-DH forward
//! kinematics (agilexrobotics/piper_sdk, firmware >= S-V1.6-3 offsets), the finger pads on the
//! flange, and the camera mounts. Lengths in mm, angles in rad.

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::payload::Side;

/// One row of the modified (Craig) DH table: `T_i = RotX(alpha) TransX(a) RotZ(theta + offset) TransZ(d)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DhRow {
    /// `alpha_{i-1}`, rad.
    pub alpha: f64,
    /// `a_{i-1}`, mm.
    pub a: f64,
    /// `d_i`, mm.
    pub d: f64,
    /// Joint offset, rad.
    pub offset: f64,
}

const FRAC_PI_2: f64 = std::f64::consts::FRAC_PI_2;

/// The Piper's DH table (from agilexrobotics/piper_sdk).
pub const PIPER_DH: [DhRow; 6] = [
    DhRow { alpha: 0.0, a: 0.0, d: 123.0, offset: 0.0 },
    DhRow { alpha: -FRAC_PI_2, a: 0.0, d: 0.0, offset: -172.22 * std::f64::consts::PI / 180.0 },
    DhRow { alpha: 0.0, a: 285.03, d: 0.0, offset: -102.78 * std::f64::consts::PI / 180.0 },
    DhRow { alpha: FRAC_PI_2, a: -21.98, d: 250.75, offset: 0.0 },
    DhRow { alpha: -FRAC_PI_2, a: 0.0, d: 0.0, offset: 0.0 },
    DhRow { alpha: FRAC_PI_2, a: 0.0, d: 91.0, offset: 0.0 },
];

/// Distance from the flange (link 6) to the finger origin and the pad centres along link 6's z, mm.
pub const FINGER_ORIGIN_MM: f64 = 135.03;

/// Base-from-link transforms of links 1..6 (index 0 = link 1), mm.
pub fn link_poses(q: &[f64; 6]) -> [Isometry3<f64>; 6] {
    let mut t = Isometry3::identity();
    let mut out = [Isometry3::identity(); 6];
    for (i, row) in PIPER_DH.iter().enumerate() {
        t *= UnitQuaternion::from_axis_angle(&Vector3::x_axis(), row.alpha)
            * Translation3::new(row.a, 0.0, 0.0)
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q[i] + row.offset)
            * Translation3::new(0.0, 0.0, row.d);
        out[i] = t;
    }
    out
}

/// Base-from-flange (link 6) transform, mm.
pub fn forward_kinematics(q: &[f64; 6]) -> Isometry3<f64> {
    link_poses(q)[5]
}

/// Base-from-TCP: the point between the finger pads, on link 6's z axis.
pub fn tcp_pose(q: &[f64; 6]) -> Isometry3<f64> {
    forward_kinematics(q) * Translation3::new(0.0, 0.0, FINGER_ORIGIN_MM)
}

/// TCP-from-pad pose of one tactile pad at gripper opening `opening_mm`: origin at the centre of
/// its undeformed surface, `z` its normal (towards the other finger), `y` along the finger (the
/// pad's long side). The fingers open along link 6's y; the left one sits at +y.
pub fn pad_in_tcp(side: Side, opening_mm: f64) -> Isometry3<f64> {
    let half = opening_mm / 2.0;
    let (offset, rot) = match side {
        Side::Left => (half, UnitQuaternion::from_basis_unchecked(&[Vector3::x(), Vector3::z(), -Vector3::y()])),
        Side::Right => (-half, UnitQuaternion::from_basis_unchecked(&[-Vector3::x(), Vector3::z(), Vector3::y()])),
    };
    Isometry3::from_parts(Translation3::new(0.0, offset, 0.0), rot)
}

/// A camera pose looking from `eye` at `target` with `up` roughly up in the image, in the optical
/// convention (`z` forward, `x` right, `y` down), which is also Foxglove's for image frames.
pub fn look_at(eye: Point3<f64>, target: Point3<f64>, up: Vector3<f64>) -> Isometry3<f64> {
    let z = (target - eye).normalize();
    let x = z.cross(&up).normalize();
    let x = if x.iter().all(|v| v.is_finite()) { x } else { Vector3::x() };
    let y = z.cross(&x);
    let rot = Rotation3::from_basis_unchecked(&[x, y, z]);
    Isometry3::from_parts(eye.coords.into(), UnitQuaternion::from_rotation_matrix(&rot))
}

/// The wrist camera's position on link 6, mm (behind and above the fingers).
pub const WRIST_CAMERA_MM: [f64; 3] = [-70.0, 0.0, 70.0];

/// The overhead camera of the simulator's wide framing: its eye and the point it looks at, mm
/// (0.42 m above the table, in front of and beside the arm, the whole scene in view).
pub const OVERHEAD_WIDE_EYE_MM: [f64; 3] = [560.0, -300.0, 420.0];
/// See [`OVERHEAD_WIDE_EYE_MM`].
pub const OVERHEAD_WIDE_TARGET_MM: [f64; 3] = [230.0, 0.0, 40.0];

/// Where the two cameras sit, for the `/tf` frames `camera_overhead` and `camera_wrist`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraMounts {
    /// Base-from-overhead-camera, mm, optical convention.
    pub overhead_in_base: Isometry3<f64>,
    /// Flange-from-wrist-camera, mm, optical convention.
    pub wrist_in_flange: Isometry3<f64>,
}

impl CameraMounts {
    /// The wrist camera of the simulated rig (and the nominal mount on the real arm): at
    /// [`WRIST_CAMERA_MM`], looking 25 mm past the finger origin.
    pub fn wrist_mount() -> Isometry3<f64> {
        let [x, y, z] = WRIST_CAMERA_MM;
        look_at(Point3::new(x, y, z), Point3::new(0.0, 0.0, FINGER_ORIGIN_MM + 25.0), -Vector3::x())
    }

    /// The overhead camera of the simulator's wide framing: 0.42 m above the table, in front of
    /// and beside the arm, looking at the whole scene.
    pub fn overhead_wide() -> Isometry3<f64> {
        look_at(Point3::from(OVERHEAD_WIDE_EYE_MM), Point3::from(OVERHEAD_WIDE_TARGET_MM), Vector3::z())
    }
}

impl Default for CameraMounts {
    /// The simulator's wide framing and wrist mount; a real rig sets its own calibration.
    fn default() -> Self {
        Self { overhead_in_base: Self::overhead_wide(), wrist_in_flange: Self::wrist_mount() }
    }
}
