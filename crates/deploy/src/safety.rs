//! The safety layer between policy and robot: every command is checked against the joint
//! limits and the maximum joint speed before it leaves, and a hold command replaces it when the
//! watchdog says so. Every change is an [`Intervention`], counted per kind.
//!
//! **Decision:** the speed limit bounds the change of the *commanded* target of each arm joint
//! per control period (`|a_k - a_{k-1}| <= v_max * dt`, the first command measured against the
//! joints), the rule a position-controlled arm needs so that no single command asks for a jump.
//! The gripper is exempt from the rate rule (its limits still apply): its command is a stroke
//! the gripper's own firmware drives at its own speed (the Piper's 0x159 frame), and a
//! close-to-width step is how every demonstration grasps. Holding re-sends
//! the last command that went out (or the measured joints before any did): on a gripper that
//! holds an object, that keeps the grip force, where commanding the measured opening would
//! release it.

use std::collections::BTreeMap;

use serde::Serialize;
use tactile_io::payload::{Action, JointState, N_JOINTS};
use tactile_io::robot::JointLimits;

/// Why a command was changed or replaced.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum InterventionKind {
    /// A target component lay outside the joint limits and was clamped.
    JointLimit,
    /// A target component moved faster than the joint's maximum speed and was slowed.
    Speed,
    /// The next action was not ready in time: the position was held.
    LateChunk,
    /// A sensor stream stalled: the position was held.
    SensorStall,
    /// The policy failed: the position was held.
    PolicyError,
}

impl InterventionKind {
    /// Every kind, in report order.
    pub const ALL: [InterventionKind; 5] = [
        InterventionKind::JointLimit,
        InterventionKind::Speed,
        InterventionKind::LateChunk,
        InterventionKind::SensorStall,
        InterventionKind::PolicyError,
    ];

    /// Report name.
    pub fn name(self) -> &'static str {
        match self {
            InterventionKind::JointLimit => "joint_limit",
            InterventionKind::Speed => "speed",
            InterventionKind::LateChunk => "late_chunk",
            InterventionKind::SensorStall => "sensor_stall",
            InterventionKind::PolicyError => "policy_error",
        }
    }
}

/// One intervention.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Intervention {
    /// Control tick.
    pub tick: u64,
    /// What happened.
    pub kind: InterventionKind,
    /// The joint (index 0..7), where one is concerned.
    pub joint: Option<usize>,
    /// Details (values, the stalled stream, the error).
    pub detail: String,
}

/// Limits the layer enforces.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SafetyConfig {
    /// Joint limits (rad; gripper m).
    pub limits: JointLimits,
    /// Maximum speed per joint (rad/s; the gripper's entry, m/s, is not enforced here).
    pub max_speed: [f64; N_JOINTS],
    /// Control period, s.
    pub dt_s: f64,
}

/// Joints under the speed rule: the six arm joints (the gripper, index 6, is exempt).
pub const ARM_JOINTS: usize = 6;

/// Interventions counted by kind.
pub type Counts = BTreeMap<&'static str, u64>;

/// The layer's state: the last command sent.
#[derive(Clone, Debug)]
pub struct SafetyLayer {
    config: SafetyConfig,
    last: Option<[f64; N_JOINTS]>,
    log: Vec<Intervention>,
}

impl SafetyLayer {
    /// A layer with nothing sent yet.
    pub fn new(config: SafetyConfig) -> Self {
        Self { config, last: None, log: Vec::new() }
    }

    /// The limits.
    pub fn config(&self) -> &SafetyConfig {
        &self.config
    }

    /// The last command sent, if any.
    pub fn last_command(&self) -> Option<[f64; N_JOINTS]> {
        self.last
    }

    /// Every intervention so far.
    pub fn log(&self) -> &[Intervention] {
        &self.log
    }

    /// Interventions of each kind (every kind present, zeros included).
    pub fn counts(&self) -> Counts {
        let mut c: Counts = InterventionKind::ALL.iter().map(|k| (k.name(), 0)).collect();
        for i in &self.log {
            *c.entry(i.kind.name()).or_default() += 1;
        }
        c
    }

    fn note(&mut self, tick: u64, kind: InterventionKind, joint: Option<usize>, detail: String) {
        self.log.push(Intervention { tick, kind, joint, detail });
    }

    fn to_action(q: &[f64; N_JOINTS]) -> Action {
        let v = q.map(|x| x as f32);
        // Every component was clamped into finite limits, so this cannot fail.
        Action::new(&v).unwrap_or_else(|e| unreachable!("a limited command is finite: {e}"))
    }

    /// The command that goes out for `proposed` at `tick`, with the joints as measured now.
    pub fn filter(&mut self, tick: u64, proposed: &Action, measured: &JointState) -> Action {
        let reference = self.last.unwrap_or_else(|| measured.position().map(f64::from));
        // `Action` is finite by construction; the limits and the speed cap remain.
        let mut q = proposed.target().map(f64::from);
        let before = q;
        for i in self.config.limits.clamp(&mut q) {
            self.note(tick, InterventionKind::JointLimit, Some(i), format!("{:.4} -> {:.4}", before[i], q[i]));
        }
        for (i, v) in q.iter_mut().enumerate().take(ARM_JOINTS) {
            let cap = self.config.max_speed[i] * self.config.dt_s;
            let step = *v - reference[i];
            if step.abs() > cap {
                let limited = reference[i] + cap.copysign(step);
                self.note(tick, InterventionKind::Speed, Some(i), format!("step {step:.4} capped at {cap:.4}"));
                *v = limited;
            }
        }
        // Speed limiting moves towards a reference inside the limits, so q stays inside them.
        self.last = Some(q);
        Self::to_action(&q)
    }

    /// The hold command at `tick` for `why`: the last command sent, or the measured joints
    /// (clamped into the limits) before any was.
    pub fn hold(&mut self, tick: u64, why: InterventionKind, detail: String, measured: &JointState) -> Action {
        self.note(tick, why, None, detail);
        let q = match self.last {
            Some(q) => q,
            None => {
                let mut q = measured.position().map(f64::from);
                self.config.limits.clamp(&mut q);
                q
            }
        };
        self.last = Some(q);
        Self::to_action(&q)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layer() -> SafetyLayer {
        SafetyLayer::new(SafetyConfig {
            limits: JointLimits::default(),
            max_speed: tactile_io::robot::PIPER_MAX_SPEED,
            dt_s: 1.0 / 30.0,
        })
    }

    fn joints(q: [f32; 7]) -> JointState {
        JointState::new(&q).unwrap()
    }

    #[test]
    fn limits_speed_and_holds_are_enforced_and_counted() {
        let mut s = layer();
        let m = joints([0.0, 1.0, -1.0, 0.0, 0.5, 0.0, 0.03]);
        // Inside everything: unchanged.
        let a = Action::new(&[0.05, 1.0, -1.0, 0.0, 0.5, 0.0, 0.031]).unwrap();
        assert_eq!(s.filter(0, &a, &m), a);
        assert!(s.log().is_empty());
        // J2 below its lower limit of 0 and too fast, J5 too fast; the gripper past its limit.
        let b = Action::new(&[0.05, -0.5, -1.0, 0.0, 0.8, 0.0, 0.09]).unwrap();
        let out = s.filter(1, &b, &m).target();
        assert!((f64::from(out[1]) - (1.0 - 0.1)).abs() < 1e-6, "clamped to 0, then at most 0.1 rad from 1.0");
        assert!((f64::from(out[4]) - (0.5 + 4.0 / 30.0)).abs() < 1e-6);
        assert!((f64::from(out[6]) - 0.07).abs() < 1e-6, "the gripper is clamped, not rate-limited");
        let c = s.counts();
        assert_eq!((c["joint_limit"], c["speed"]), (2, 2));
        // Holding repeats the last command.
        let h = s.hold(2, InterventionKind::LateChunk, "chunk late".into(), &m);
        assert_eq!(h.target(), out);
        assert_eq!(s.counts()["late_chunk"], 1);
    }

    #[test]
    fn the_first_command_is_measured_against_the_joints_and_a_first_hold_uses_them() {
        let mut s = layer();
        let m = joints([0.0, 1.0, -1.0, 0.0, 0.5, 0.0, 0.03]);
        let h = s.hold(0, InterventionKind::SensorStall, "tactile_left".into(), &m);
        assert_eq!(h.target(), m.position());
        let mut s = layer();
        let far = Action::new(&[1.0, 1.0, -1.0, 0.0, 0.5, 0.0, 0.03]).unwrap();
        let out = s.filter(0, &far, &m).target();
        assert!((f64::from(out[0]) - 0.1).abs() < 1e-6);
    }
}
