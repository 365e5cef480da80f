//! The Reactive Diffusion Policy baseline's training (Xue et al., RSS 2025): the asymmetric
//! tokenizer, then the latent diffusion policy over its frozen latents, on the same
//! demonstrations, latent cache, split and action encoding as Stage 2, through the shared loop.
//! The deployable checkpoint is the latent policy's (`<output_dir>/ldp`): it carries the
//! tokenizer's weights and the [`policy::rdp::RdpSpec`].

mod config;
pub mod data;
mod train;

pub use config::{RdpConfig, RdpLoop, RdpModel};
pub use train::{RdpReport, RdpStageReport, spec_of, train};
