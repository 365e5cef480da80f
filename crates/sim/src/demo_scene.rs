//! A fixed scene for snapshots and benchmarks: a 25 mm cherry on the table, grasped from above
//! with 0.6 mm of pad penetration on each side. (The four tasks build their own scenes.)

use nalgebra::{Isometry3, Point3, Translation3, Vector3};
use tactile_io::payload::Side;
use tactile_io::synthetic::Indenter;

use crate::piper::{IkError, IkSolver, tcp_pose};
use crate::render::{Object, Scene, Shape};
use crate::rig::Rig;

/// The cherry's radius, mm.
pub const CHERRY_RADIUS_MM: f64 = 12.5;
/// Where it lies (centre), mm.
pub const CHERRY_CENTER_MM: [f64; 3] = [250.0, 0.0, 12.5];
/// Penetration of each pad, mm.
pub const SQUEEZE_MM: f64 = 0.6;

/// The grasp: the rig posed by IK, the scene, and each pad's indenter.
#[derive(Clone, Debug)]
pub struct CherryGrasp {
    /// The posed rig.
    pub rig: Rig,
    /// Table, cherry, arm and gripper.
    pub scene: Scene,
    /// The cherry in each pad's frame (left, right).
    pub indenters: [Indenter; 2],
}

/// Builds the grasp scene (solving IK for a top-down grasp).
pub fn cherry_grasp() -> Result<CherryGrasp, IkError> {
    let center = Point3::from(CHERRY_CENTER_MM);
    // Tool axis straight down, fingers opening along world y.
    let target =
        Isometry3::from_parts(Translation3::from(center.coords), crate::env::tool_down(std::f64::consts::FRAC_PI_2));
    let q6 = IkSolver::default().solve(&target, &[0.0, 1.2, -1.0, 0.0, 0.9, 0.0], tcp_pose)?;
    let opening_m = (2.0 * (CHERRY_RADIUS_MM - SQUEEZE_MM)) / 1000.0;
    let rig = Rig::new([q6[0], q6[1], q6[2], q6[3], q6[4], q6[5], opening_m]);
    let mut scene = Scene::default();
    scene.objects.push(Object {
        shape: Shape::Plane { point: Point3::origin(), normal: Vector3::z_axis() },
        colour: [0.62, 0.55, 0.45],
    });
    scene
        .objects
        .push(Object { shape: Shape::Sphere { center, radius: CHERRY_RADIUS_MM }, colour: [0.65, 0.04, 0.08] });
    scene.objects.push(Object {
        shape: Shape::Cuboid { pose: Isometry3::translation(380.0, 120.0, 1.0), half: Vector3::new(60.0, 60.0, 1.0) },
        colour: [0.92, 0.92, 0.95],
    });
    scene.objects.extend(rig.objects());
    let indenters = Side::BOTH.map(|s| rig.sphere_on_pad(s, &center, CHERRY_RADIUS_MM));
    Ok(CherryGrasp { rig, scene, indenters })
}
