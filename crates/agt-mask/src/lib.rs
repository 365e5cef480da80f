//! `agt-mask`: the attention topology of the tri-modal sequence `[V0 | V1:F | T0 | T1:H | A]`
//! (paper Table "AGT matrix"; SPEC 3).
//!
//! **Status: not implemented yet.** This crate is a placeholder of the workspace layout; it
//! exports nothing. Its issue adds the token-layout type, the variants `agt`, `attn_at`,
//! `attn_vt`, `fast_wam`, `vt_wam`, `vla` and the video-internal modes, dense and block outputs,
//! and the one conversion to burn's `true = blocked` mask convention.
//!
//! May depend on: nothing heavier than `burn`. Must not depend on any I/O crate.
