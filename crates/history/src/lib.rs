//! `history`: the tactile history encoder `E_hist` and its 6-logit contact head (paper: "Tactile
//! History Encoder", "Contact-Event Auxiliary Loss"; SPEC 4.2).
//!
//! **Status: not implemented yet.** This crate is a placeholder of the workspace layout; it
//! exports nothing. Its issue adds the projection, the three residual depthwise temporal blocks,
//! last/mean/max/std pooling, the readout to `c_tac` in R^256, the contact labels and the
//! episode-start padding rule.
//!
//! May depend on: `burn`. Must not depend on: `tactile-io`, `sim`, `trainer`, `deploy`.
