//! `trainer`: where episodes become tensors for training. Stage 1 (SAF) and Stage 2 (MoT +
//! history) loops, chunk sampler, latent cache, AdamW + cosine + clipping, checkpoints (SPEC 4.5,
//! 4.6).
//!
//! **Status: not implemented yet.** This crate is a placeholder of the workspace layout; it
//! exports nothing.
//!
//! May depend on: `tactile-io` and every model crate. `deploy` must never need it.
