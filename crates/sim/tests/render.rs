//! Ray casting and the rig's cameras.

use nalgebra::{Point3, Vector3};
use sim::render::{Camera, Object, Scene, Shape};
use sim::rig::Rig;
use tactile_io::payload::Side;

fn red_ball_scene() -> Scene {
    Scene {
        objects: vec![
            Object {
                shape: Shape::Plane { point: Point3::origin(), normal: Vector3::z_axis() },
                colour: [0.6, 0.5, 0.4],
            },
            Object {
                shape: Shape::Sphere { center: Point3::new(0.0, 0.0, 20.0), radius: 20.0 },
                colour: [0.9, 0.1, 0.1],
            },
        ],
        ..Default::default()
    }
}

#[test]
fn a_ball_below_the_camera_fills_the_centre_pixel() {
    let cam = Camera::look_at(Point3::new(0.0, 0.0, 500.0), Point3::origin(), Vector3::y(), 40.0, 33, 33);
    let img = cam.render(&red_ball_scene());
    assert_eq!((img.width(), img.height()), (33, 33));
    let px = |u: usize, v: usize| &img.data()[(v * 33 + u) * 3..(v * 33 + u) * 3 + 3];
    let centre = px(16, 16);
    assert!(centre[0] > 150 && centre[1] < 60, "centre {centre:?}");
    // The corner sees the table, not the ball.
    let corner = px(0, 0);
    assert!(corner[1] > 60, "corner {corner:?}");
}

#[test]
fn shapes_hit_where_expected() {
    let o = Point3::new(0.0, 0.0, 100.0);
    let down = -Vector3::z();
    let cube =
        Shape::Cuboid { pose: nalgebra::Isometry3::translation(0.0, 0.0, 10.0), half: Vector3::new(5.0, 5.0, 10.0) };
    let h = cube.intersect(&o, &down).unwrap();
    assert!((h.t - 80.0).abs() < 1e-9 && (h.normal - Vector3::z()).norm() < 1e-9);
    let cap = Shape::Capsule { a: Point3::new(-50.0, 0.0, 0.0), b: Point3::new(50.0, 0.0, 0.0), radius: 5.0 };
    assert!((cap.intersect(&o, &down).unwrap().t - 95.0).abs() < 1e-9);
    // Past the end of the axis, the rounded cap is hit.
    let o2 = Point3::new(53.0, 0.0, 100.0);
    let t = cap.intersect(&o2, &down).unwrap().t;
    assert!((t - (100.0 - 4.0)).abs() < 1e-9, "{t}");
    assert!(cap.intersect(&Point3::new(0.0, 20.0, 100.0), &down).is_none());
}

#[test]
fn pads_face_each_other_across_the_opening() {
    let rig = Rig::new([0.0, 1.2, -1.0, 0.0, 0.5, 0.0, 0.04]);
    let l = rig.pad_pose(Side::Left);
    let r = rig.pad_pose(Side::Right);
    let gap = (l.translation.vector - r.translation.vector).norm();
    assert!((gap - 40.0).abs() < 1e-9);
    // Each normal points at the other pad.
    let n_l = l.transform_vector(&Vector3::z());
    assert!((n_l - (r.translation.vector - l.translation.vector) / gap).norm() < 1e-9);
    // A sphere centred between the pads, 0.5 mm wider than the gap, presses both by 0.25 mm.
    let mid = Point3::from((l.translation.vector + r.translation.vector) / 2.0);
    for side in Side::BOTH {
        let ind = rig.sphere_on_pad(side, &mid, 20.25);
        assert!((ind.penetration(0.0, 0.0) - 0.25).abs() < 1e-9);
    }
}

#[test]
fn rig_cameras_see_the_rig() {
    let rig = Rig::new([0.0, 1.2, -1.0, 0.0, 0.5, 0.0, 0.04]);
    let mut scene = red_ball_scene();
    scene.objects.extend(rig.objects());
    let overhead = Rig::overhead_camera(64, 64).render(&scene);
    let wrist = rig.wrist_camera(64, 64).render(&scene);
    assert_ne!(overhead, wrist);
    // The gripper's dark fingers are in the wrist view.
    let dark = wrist.data().chunks(3).filter(|p| p.iter().all(|&c| c < 60)).count();
    assert!(dark > 20, "{dark} dark pixels");
}

#[test]
fn culling_by_screen_boxes_changes_no_pixel() {
    let grasp = sim::demo_scene::cherry_grasp().unwrap();
    for cam in [Rig::overhead_camera(48, 40), grasp.rig.wrist_camera(40, 48)] {
        let fast = cam.render(&grasp.scene);
        let (w, h, f) = (cam.width as usize, cam.height as usize, cam.focal_px());
        let origin = Point3::from(cam.pose.translation.vector);
        let mut slow = Vec::new();
        for v in 0..h {
            for u in 0..w {
                let d = Vector3::new((u as f64 + 0.5 - w as f64 / 2.0) / f, (v as f64 + 0.5 - h as f64 / 2.0) / f, 1.0);
                let dir = (cam.pose.rotation * d).normalize();
                slow.extend(grasp.scene.shade(&origin, &dir).map(|c| (c * 255.0).round() as u8));
            }
        }
        assert_eq!(fast.data(), slow.as_slice());
    }
}
