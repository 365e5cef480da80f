//! The simulated rig: the Piper with its two-finger gripper, the two tactile pads on the inner
//! finger faces, and the overhead and wrist cameras.

use nalgebra::{Isometry3, Point3, Translation3, Vector3};
use tactile_io::payload::Side;
use tactile_io::synthetic::Indenter;

use crate::piper::{ArmController, FINGER_ORIGIN_MM, link_poses, tcp_pose};
use crate::render::{Camera, Object, Shape};

/// Finger half extents (x, y = thickness, z = length) in link-6 axes, mm (est.).
pub const FINGER_HALF_MM: [f64; 3] = [10.0, 4.0, 22.0];
/// Wrist camera position in the flange frame, mm (est.: above the gripper, looking along the tool axis).
pub use tactile_io::kinematics::WRIST_CAMERA_MM;
use tactile_io::kinematics::{OVERHEAD_WIDE_EYE_MM, OVERHEAD_WIDE_TARGET_MM};

/// Where the fixed overhead camera stands and how much it sees.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Framing {
    /// The whole scene, arm included, from the front right (60 degree field of view; about
    /// 10.6 mm per pixel at the objects with 64 px cameras).
    #[default]
    Wide,
    /// The workspace only (the objects' region, the plate and the wiping board), from in front of
    /// the arm and above it (36 degree field of view; about 4.6 mm per pixel at the objects with
    /// 64 px cameras).
    Workspace,
}

impl Framing {
    /// The names, in the order of the variants.
    pub const NAMES: [&'static str; 2] = ["wide", "workspace"];

    /// The framing's name.
    pub fn name(self) -> &'static str {
        match self {
            Framing::Wide => "wide",
            Framing::Workspace => "workspace",
        }
    }
}

impl std::fmt::Display for Framing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Framing {
    type Err = crate::UnknownName;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "wide" => Ok(Framing::Wide),
            "workspace" => Ok(Framing::Workspace),
            other => {
                Err(crate::UnknownName { what: "camera framing", got: other.into(), expected: "wide or workspace" })
            }
        }
    }
}

/// The arm, gripper and cameras in one place.
#[derive(Clone, Debug)]
pub struct Rig {
    /// Joint control and state.
    pub arm: ArmController,
}

impl Rig {
    /// A rig at joint state `q` (6 joints in rad + gripper opening in m).
    pub fn new(q: [f64; 7]) -> Self {
        Self { arm: ArmController::new(q) }
    }

    /// Gripper opening, mm.
    pub fn opening_mm(&self) -> f64 {
        self.arm.q[6] * 1000.0
    }

    /// World-from-pad pose of one tactile pad: origin at the centre of its undeformed surface,
    /// `z` its normal (towards the other finger), `y` along the finger (the pad's long side).
    pub fn pad_pose(&self, side: Side) -> Isometry3<f64> {
        tcp_pose(&self.arm.arm()) * tactile_io::kinematics::pad_in_tcp(side, self.opening_mm())
    }

    /// A world-frame sphere as an indenter in one pad's frame.
    pub fn sphere_on_pad(&self, side: Side, center: &Point3<f64>, radius: f64) -> Indenter {
        let c = self.pad_pose(side).inverse_transform_point(center);
        Indenter::Sphere { center: [c.x, c.y, c.z], radius }
    }

    /// Arm links (capsules between joint origins) and fingers (boxes), for the cameras.
    pub fn objects(&self) -> Vec<Object> {
        let links = link_poses(&self.arm.arm());
        let mut pts = vec![Point3::origin()];
        pts.extend(links.iter().map(|t| Point3::from(t.translation.vector)));
        let grey = [0.78, 0.78, 0.8];
        let mut out: Vec<Object> = pts
            .windows(2)
            .filter(|w| (w[1] - w[0]).norm() > 1.0)
            .map(|w| Object { shape: Shape::Capsule { a: w[0], b: w[1], radius: 28.0 }, colour: grey })
            .collect();
        let flange = links[5];
        out.push(Object {
            shape: Shape::Capsule {
                a: Point3::from(flange.translation.vector),
                // The rounded end stops where the fingers begin.
                b: flange * Point3::new(0.0, 0.0, FINGER_ORIGIN_MM - FINGER_HALF_MM[2] - 30.0),
                radius: 30.0,
            },
            colour: [0.25, 0.25, 0.28],
        });
        for side in Side::BOTH {
            // The finger body sits behind its pad.
            let pad = self.pad_pose(side);
            let pose = pad * Translation3::new(0.0, 0.0, -FINGER_HALF_MM[1]);
            out.push(Object {
                shape: Shape::Cuboid {
                    pose,
                    half: Vector3::new(FINGER_HALF_MM[0], FINGER_HALF_MM[2], FINGER_HALF_MM[1]),
                },
                colour: [0.15, 0.15, 0.17],
            });
        }
        out
    }

    /// The fixed overhead camera in the [`Framing::Wide`] placement (est.: 0.42 m above the
    /// table, in front of and beside the arm, looking at the whole scene).
    pub fn overhead_camera(width: u32, height: u32) -> Camera {
        Self::overhead_camera_framed(Framing::Wide, width, height)
    }

    /// The mounts of the cameras under `framing`, for the `/tf` frames of the recordings.
    pub fn camera_mounts(framing: Framing) -> tactile_io::kinematics::CameraMounts {
        tactile_io::kinematics::CameraMounts {
            overhead_in_base: Self::overhead_camera_framed(framing, 1, 1).pose,
            wrist_in_flange: tactile_io::kinematics::CameraMounts::wrist_mount(),
        }
    }

    /// The fixed overhead camera in the placement `framing`.
    pub fn overhead_camera_framed(framing: Framing, width: u32, height: u32) -> Camera {
        let (eye, target, fov) = match framing {
            Framing::Wide => (Point3::from(OVERHEAD_WIDE_EYE_MM), Point3::from(OVERHEAD_WIDE_TARGET_MM), 60.0),
            Framing::Workspace => (Point3::new(520.0, 20.0, 400.0), Point3::new(255.0, 20.0, 20.0), 36.0),
        };
        Camera::look_at(eye, target, Vector3::z(), fov, width, height)
    }

    /// The wrist camera on link 6, looking along the tool axis between the fingers.
    pub fn wrist_camera(&self, width: u32, height: u32) -> Camera {
        let flange = link_poses(&self.arm.arm())[5];
        let eye = flange * Point3::new(WRIST_CAMERA_MM[0], WRIST_CAMERA_MM[1], WRIST_CAMERA_MM[2]);
        let target = flange * Point3::new(0.0, 0.0, FINGER_ORIGIN_MM + 25.0);
        let up = flange.transform_vector(&-Vector3::x());
        Camera::look_at(eye, target, up, 75.0, width, height)
    }
}
