//! `mot-generator`: the tri-modal Mixture-of-Transformers (video, tactile, action experts), exact
//! to FastWAM and Wan2.2, with the joint and action-only samplers (SPEC 4.3, 4.4, 5).
//!
//! **Status: not implemented yet.** This crate is a placeholder of the workspace layout; it
//! exports nothing. Its issue adds the experts, the mixed masked attention, 3-D/1-D RoPE, the
//! `paper` and `tiny` presets, FastWAM state-dict names, and the parity check against
//! `shared/fixtures/fastwam-parity`.
//!
//! May depend on: `burn`, `agt-mask`. Must not depend on: `tactile-io`, `sim`, `trainer`, `deploy`.
