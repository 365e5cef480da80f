//! `losses`: flow matching (shift map, per-stream timestep sampling, noising, velocity target,
//! bell-curve scheduler weight, inference schedule) and the paper's loss terms (SPEC 4.4, 4.5).
//!
//! **Status: not implemented yet.** This crate is a placeholder of the workspace layout; it
//! exports nothing. Its issue adds the formulas, pinned by golden values from
//! `shared/fixtures/fastwam-parity`.
//!
//! May depend on: `burn`. Must not depend on any I/O crate.
