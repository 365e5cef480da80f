//! `sim`: the embedded default world: Piper kinematics with joint-position control, synthetic
//! visuotactile pads, ray-cast cameras, and the four contact-rich tasks with scripted experts and
//! success checks (SPEC 6).
//!
//! **Status: not implemented yet.** This crate is a placeholder of the workspace layout; it
//! exports nothing.
//!
//! May depend on: `tactile-io` (payload types, synthetic pad). Must not depend on any model
//! crate: the world knows no policy.
