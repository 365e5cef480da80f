//! `saf`: the SAF tactile encoder `E_SAF` and reconstructor `R_tac` (paper: "SAF Tactile Encoder
//! and Decoder"; SPEC 4.1).
//!
//! **Status: not implemented yet.** This crate is a placeholder of the workspace layout; it
//! exports nothing. Its issue adds the appearance-encoder trait with the parameter-free
//! `PixelUnshuffleEncoder`, the force/flow grid encoders, per-side and bilateral fusion, the
//! 128-D readout and the force/flow/wrench heads, with bilinear resizing written as fixed
//! interpolation matrices so it trains on every backend.
//!
//! May depend on: `burn`. Must not depend on: `tactile-io`, `sim`, `trainer`, `deploy` (model
//! crates do no I/O).
