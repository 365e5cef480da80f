//! `deploy`: the policy runtime: checkpoint loading, rolling tactile history, action chunks via
//! the action-only fast path, the 30 Hz receding-horizon loop over any `Robot`, and the safety
//! layer (SPEC 5).
//!
//! **Status: not implemented yet.** This crate is a placeholder of the workspace layout; it
//! exports nothing.
//!
//! May depend on: `tactile-io` and the model crates; never on `trainer`. With `tactile-io`, the
//! only crate that touches hardware.
