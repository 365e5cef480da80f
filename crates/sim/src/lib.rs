//! `sim`: the embedded default world. The Agilex Piper with joint-position control
//! ([`piper`]), its gripper carrying two synthetic visuotactile pads and its cameras ([`rig`]),
//! and a ray-cast renderer for the overhead and wrist views ([`render`]). The four contact-rich
//! tasks with scripted experts and success checks build on these.
//!
//! Main design decision: the world is deterministic and closed-form where it can be (DH
//! kinematics, first-order joint tracking, analytic ray-primitive hits, the thin-layer tactile
//! model of `tactile-io`), so a seed fixes an episode and every model can be checked against a
//! formula. It imports `tactile-io` (payload types, synthetic pad) and no model crate: the world
//! knows no policy.
//!
//! ```
//! use sim::piper::forward_kinematics;
//! let flange = forward_kinematics(&[0.0; 6]);
//! let p = flange.translation.vector;
//! assert!((p.x - 56.128).abs() < 0.01 && p.y.abs() < 0.01 && (p.z - 213.266).abs() < 0.01);
//! ```

pub mod demo_scene;
pub mod demos;
pub mod env;
pub mod expert;
pub mod grip;
pub mod piper;
pub mod render;
pub mod rig;
pub mod robot;
pub mod snapshot;
pub mod takeover;
pub mod tasks;
pub mod teleop;
pub mod trial;

/// A name that is none of the choices of a setting (a policy, a camera framing, a condition set).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} `{got}`: expected {expected}")]
pub struct UnknownName {
    /// The setting.
    pub what: &'static str,
    /// The name given.
    pub got: String,
    /// The choices, in words.
    pub expected: &'static str,
}
