//! The Agilex Piper arm: modified-DH forward kinematics (agilexrobotics/piper_sdk, firmware >= S-V1.6-3
//! offsets), joint limits, damped-least-squares inverse kinematics, and joint-position control
//! with speed limits and a first-order tracking lag. Lengths in mm, angles in rad; the gripper
//! opening (joint 7 of the action) in m, like the recorded joint state.

use nalgebra::{Isometry3, Matrix6, Vector6};

pub use tactile_io::kinematics::{DhRow, FINGER_ORIGIN_MM, PIPER_DH, forward_kinematics, link_poses, tcp_pose};

/// Largest gripper opening, m (each finger travels 0..35 mm of its 38 mm joint).
pub const GRIPPER_MAX_M: f64 = tactile_io::robot::PIPER_GRIPPER_MAX_M;

/// The Piper's joint limits (they live with the `Robot` trait in `tactile-io`).
pub use tactile_io::robot::JointLimits;

/// Why inverse kinematics failed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum IkError {
    /// The solver stopped before reaching the tolerance (target out of reach or at a limit).
    #[error(
        "IK did not converge after {iters} iterations: position error {pos_err_mm:.3} mm, rotation error {rot_err_rad:.4} rad"
    )]
    NoConvergence {
        /// Iterations run.
        iters: usize,
        /// Remaining position error, mm.
        pos_err_mm: f64,
        /// Remaining rotation error, rad.
        rot_err_rad: f64,
        /// The joints of the closest pose reached.
        best: [f64; 6],
    },
}

/// Damped-least-squares IK on the flange pose, within the joint limits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IkSolver {
    /// Iteration cap.
    pub max_iters: usize,
    /// Damping (lambda) of `J^T (J J^T + lambda^2 I)^-1`.
    pub damping: f64,
    /// Position tolerance, mm.
    pub tol_mm: f64,
    /// Rotation tolerance, rad.
    pub tol_rad: f64,
    /// How many mm one radian of rotation error counts as.
    pub rot_weight_mm: f64,
}

impl Default for IkSolver {
    fn default() -> Self {
        Self { max_iters: 300, damping: 5.0, tol_mm: 0.05, tol_rad: 1e-3, rot_weight_mm: 200.0 }
    }
}

impl IkSolver {
    /// Joint angles whose `frame(q)` equals `target`, starting from `q0`. `frame` is
    /// [`forward_kinematics`] or [`tcp_pose`].
    pub fn solve(
        &self,
        target: &Isometry3<f64>,
        q0: &[f64; 6],
        frame: fn(&[f64; 6]) -> Isometry3<f64>,
    ) -> Result<[f64; 6], IkError> {
        let limits = JointLimits::default();
        let mut q = *q0;
        let error = |q: &[f64; 6]| -> Vector6<f64> {
            let cur = frame(q);
            let dp = target.translation.vector - cur.translation.vector;
            let dr = (target.rotation * cur.rotation.inverse()).scaled_axis() * self.rot_weight_mm;
            Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
        };
        let mut iters = 0;
        loop {
            let e = error(&q);
            let (pos, rot) = (e.fixed_rows::<3>(0).norm(), e.fixed_rows::<3>(3).norm() / self.rot_weight_mm);
            if pos <= self.tol_mm && rot <= self.tol_rad {
                return Ok(q);
            }
            if iters >= self.max_iters {
                return Err(IkError::NoConvergence { iters, pos_err_mm: pos, rot_err_rad: rot, best: q });
            }
            // Numerical Jacobian of the weighted pose error.
            let mut j = Matrix6::zeros();
            let h = 1e-6;
            for k in 0..6 {
                let mut qp = q;
                qp[k] += h;
                let col = (e - error(&qp)) / h;
                j.set_column(k, &col);
            }
            let jjt = j * j.transpose() + Matrix6::identity() * self.damping * self.damping;
            let Some(inv) = jjt.try_inverse() else {
                return Err(IkError::NoConvergence { iters, pos_err_mm: pos, rot_err_rad: rot, best: q });
            };
            let dq = j.transpose() * inv * e;
            for k in 0..6 {
                q[k] = (q[k] + dq[k]).clamp(limits.lower[k], limits.upper[k]);
            }
            iters += 1;
        }
    }
}

/// What one control step did besides tracking.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ControlReport {
    /// Target components outside the joint limits (clamped), by index.
    pub clamped: Vec<usize>,
    /// Joints whose motion this step was cut by the speed limit.
    pub speed_limited: Vec<usize>,
}

/// Joint-position control: the commanded targets (the action) are clamped to the limits, then
/// tracked by a first-order lag with time constant `tau_s`, each joint's step capped by its
/// maximum speed.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmController {
    /// Current joints and gripper opening.
    pub q: [f64; 7],
    /// Limits.
    pub limits: JointLimits,
    /// Maximum speed per joint (rad/s; gripper m/s).
    pub max_speed: [f64; 7],
    /// Tracking time constant, s.
    pub tau_s: f64,
}

impl ArmController {
    /// A controller at `q` with default limits, speeds (3 rad/s for J1-3, 4 rad/s for J4-6,
    /// 0.1 m/s for the gripper; est. from the SDK demos) and lag (tau = 50 ms, est.).
    pub fn new(q: [f64; 7]) -> Self {
        Self { q, limits: JointLimits::default(), max_speed: tactile_io::robot::PIPER_MAX_SPEED, tau_s: 0.05 }
    }

    /// Advances by `dt_s` toward `target`.
    pub fn step(&mut self, target: &[f64; 7], dt_s: f64) -> ControlReport {
        let mut t = *target;
        let clamped = self.limits.clamp(&mut t);
        let alpha = 1.0 - (-dt_s / self.tau_s.max(1e-9)).exp();
        let mut speed_limited = Vec::new();
        for (i, ((q, target), max_speed)) in self.q.iter_mut().zip(&t).zip(&self.max_speed).enumerate() {
            let want = alpha * (target - *q);
            let cap = max_speed * dt_s;
            let step = want.clamp(-cap, cap);
            if step != want {
                speed_limited.push(i);
            }
            *q += step;
        }
        ControlReport { clamped, speed_limited }
    }

    /// The six arm joints.
    pub fn arm(&self) -> [f64; 6] {
        [self.q[0], self.q[1], self.q[2], self.q[3], self.q[4], self.q[5]]
    }
}
