//! Kinematics, IK and joint control of the simulated Piper.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use sim::piper::{ArmController, IkSolver, JointLimits, forward_kinematics, tcp_pose};

#[test]
fn zero_pose_matches_the_sdk_test_vector() {
    let t = forward_kinematics(&[0.0; 6]);
    let p = t.translation.vector;
    assert!((p - Vector3::new(56.128, 0.0, 213.266)).norm() < 0.01, "flange at {p:?}");
    // Pitch 85 degrees: the tool axis (flange z) is 85 degrees from the base z axis... measured as
    // the rotation about y of the flange in roll-pitch-yaw.
    let (_, pitch, _) = t.rotation.euler_angles();
    assert!((pitch.to_degrees() - 85.0).abs() < 0.05, "pitch {}", pitch.to_degrees());
}

#[test]
fn ik_recovers_reachable_poses() {
    let solver = IkSolver::default();
    for q in [[0.3, 1.2, -1.0, 0.2, 0.5, -0.4], [-0.8, 0.9, -1.6, -0.5, -0.3, 1.0], [0.0, 1.5, -1.2, 0.0, 0.9, 0.0]] {
        let target = tcp_pose(&q);
        let start = [q[0] + 0.2, q[1] - 0.15, q[2] + 0.2, q[3] - 0.2, q[4] + 0.15, q[5] + 0.2];
        let sol = solver.solve(&target, &start, tcp_pose).unwrap();
        let got = tcp_pose(&sol);
        assert!((got.translation.vector - target.translation.vector).norm() < 0.1);
        assert!(got.rotation.angle_to(&target.rotation) < 2e-3);
    }
}

#[test]
fn ik_reports_unreachable_targets() {
    let far = Isometry3::from_parts(Translation3::new(2000.0, 0.0, 0.0), UnitQuaternion::identity());
    let err = IkSolver { max_iters: 50, ..Default::default() }.solve(&far, &[0.0, 1.0, -1.0, 0.0, 0.0, 0.0], tcp_pose);
    assert!(err.unwrap_err().to_string().contains("did not converge"));
}

#[test]
fn control_clamps_targets_limits_speed_and_lags() {
    let mut arm = ArmController::new([0.0; 7]);
    // J2 below its 0 limit and the gripper past 70 mm are clamped and reported.
    let r = arm.step(&[0.0, -0.5, 0.0, 0.0, 0.0, 0.0, 0.2], 1.0 / 30.0);
    assert_eq!(r.clamped, vec![1, 6]);
    // A far target moves at most max_speed * dt per step.
    let mut arm = ArmController::new([0.0; 7]);
    let r = arm.step(&[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0 / 30.0);
    assert_eq!(r.speed_limited, vec![0]);
    assert!((arm.q[0] - 3.0 / 30.0).abs() < 1e-12);
    // A near target is approached by the first-order lag: 1 - exp(-dt / tau) of the way.
    let mut arm = ArmController::new([0.0; 7]);
    arm.step(&[0.0, 0.0, -0.01, 0.0, 0.0, 0.0, 0.0], 1.0 / 30.0);
    let frac = 1.0 - (-(1.0 / 30.0) / 0.05f64).exp();
    assert!((arm.q[2] - (-0.01 * frac)).abs() < 1e-12);
    // It converges.
    for _ in 0..60 {
        arm.step(&[0.0, 0.0, -0.01, 0.0, 0.0, 0.0, 0.0], 1.0 / 30.0);
    }
    assert!((arm.q[2] + 0.01).abs() < 1e-6);
}

#[test]
fn limits_reject_nan() {
    let mut q = [f64::NAN, 0.5, -0.5, 0.0, 0.0, 0.0, 0.01];
    let clamped = JointLimits::default().clamp(&mut q);
    assert_eq!(clamped, vec![0]);
    assert!(q.iter().all(|v| v.is_finite()));
}
