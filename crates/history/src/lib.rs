//! `history`: the tactile history encoder `E_hist` and its contact-event head (paper appendix
//! "Tactile History Encoder" and "Contact-Event Auxiliary Loss").
//!
//! `E_hist` summarizes the 32 most recent teacher tactile latents `z_{t0-31..t0}` (from the
//! frozen SAF encoder; the last one is the current anchor) into one chunk-level vector
//! `c_tac` in R^256: input projection 128 -> 256 -> 256 with SiLU, three residual temporal blocks
//! (LayerNorm, depthwise Conv1d k = 3, SiLU, pointwise Linear, residual add), last / mean / max /
//! std pooling over time concatenated to 1024, and an MLP readout 1024 -> 512 -> 256. A linear
//! contact head maps `c_tac` to the 6 contact-event logits (labels: `losses::contact`).
//!
//! Main design decision: the encoder is a plain tensor-in, tensor-out module with its window
//! assembled outside it ([`window_indices`] implements the episode-start rule: pad by repeating
//! the first frame), so training and deployment build the same window from their own buffers,
//! and the model does no I/O.
//!
//! ```
//! use burn::tensor::{Device, Distribution, Tensor};
//! use history::HistoryConfig;
//! let device = Device::flex();
//! let enc = HistoryConfig::paper().init(&device);
//! let z = Tensor::<3>::random([2, 32, 128], Distribution::Normal(0.0, 1.0), &device);
//! let out = enc.forward(z);
//! assert_eq!((out.c_tac.dims(), out.contact_logits.dims()), ([2, 256], [2, 6]));
//! assert_eq!(history::window_indices(3, 32)[28..], [0, 1, 2, 3]);
//! ```

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv1d, Conv1dConfig};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig, PaddingConfig1d};
use burn::tensor::activation::silu;
use burn::tensor::{Device, Tensor};

/// Number of contact-event logits.
pub const N_CONTACT_LOGITS: usize = 6;

/// Sizes of the history encoder (paper Table "arch_dims").
#[derive(Config, Debug)]
pub struct HistoryConfig {
    /// Tactile latent width (SAF output).
    #[config(default = 128)]
    pub latent_dim: usize,
    /// Hidden width of the temporal network.
    #[config(default = 256)]
    pub hidden: usize,
    /// Residual temporal blocks.
    #[config(default = 3)]
    pub n_blocks: usize,
    /// Depthwise kernel size.
    #[config(default = 3)]
    pub kernel: usize,
    /// Hidden width of the readout MLP.
    #[config(default = 512)]
    pub readout_hidden: usize,
    /// Width of `c_tac`.
    #[config(default = 256)]
    pub out_dim: usize,
    /// History window length.
    #[config(default = 32)]
    pub window: usize,
}

impl HistoryConfig {
    /// The paper's sizes (also the `tiny` preset's: the history encoder does not shrink).
    pub fn paper() -> Self {
        Self::new()
    }

    /// Builds the encoder with freshly initialized weights on `device`.
    pub fn init(&self, device: &Device) -> HistoryEncoder {
        let h = self.hidden;
        HistoryEncoder {
            proj_in: LinearConfig::new(self.latent_dim, h).init(device),
            proj_out: LinearConfig::new(h, h).init(device),
            blocks: (0..self.n_blocks)
                .map(|_| TemporalBlock {
                    norm: LayerNormConfig::new(h).init(device),
                    depthwise: Conv1dConfig::new(h, h, self.kernel)
                        .with_groups(h)
                        .with_padding(PaddingConfig1d::Same)
                        .init(device),
                    pointwise: LinearConfig::new(h, h).init(device),
                })
                .collect(),
            readout_in: LinearConfig::new(4 * h, self.readout_hidden).init(device),
            readout_out: LinearConfig::new(self.readout_hidden, self.out_dim).init(device),
            contact_head: LinearConfig::new(self.out_dim, N_CONTACT_LOGITS).init(device),
        }
    }
}

/// One residual temporal block: `x + Linear(SiLU(DepthwiseConv1d(LayerNorm(x))))`.
#[derive(Module, Debug)]
pub struct TemporalBlock {
    norm: LayerNorm,
    depthwise: Conv1d,
    pointwise: Linear,
}

impl TemporalBlock {
    /// # Shapes
    /// `x`: `[B, T, C]` -> `[B, T, C]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let h = self.norm.forward(x.clone());
        let h = self.depthwise.forward(h.swap_dims(1, 2)).swap_dims(1, 2); // conv over time: [B, C, T]
        x + self.pointwise.forward(silu(h))
    }
}

/// What the encoder returns.
#[derive(Debug, Clone)]
pub struct HistoryOutput {
    /// `c_tac`, `[B, 256]`.
    pub c_tac: Tensor<2>,
    /// Contact-event logits, `[B, 6]`.
    pub contact_logits: Tensor<2>,
}

/// The tactile history encoder `E_hist` with its contact head.
#[derive(Module, Debug)]
pub struct HistoryEncoder {
    proj_in: Linear,
    proj_out: Linear,
    blocks: Vec<TemporalBlock>,
    readout_in: Linear,
    readout_out: Linear,
    contact_head: Linear,
}

/// Added under the square root of the pooled variance, so its gradient stays finite.
pub const STD_EPS: f64 = 1e-6;

impl HistoryEncoder {
    /// # Shapes
    /// `z`: `[B, T, 128]` teacher latents, oldest first, the current one last.
    pub fn forward(&self, z: Tensor<3>) -> HistoryOutput {
        let x = self.proj_out.forward(silu(self.proj_in.forward(z))); // [B, T, H]
        let x = self.blocks.iter().fold(x, |x, block| block.forward(x));
        let pooled = temporal_pool(x);
        let c_tac = self.readout_out.forward(silu(self.readout_in.forward(pooled)));
        let contact_logits = self.contact_head.forward(c_tac.clone());
        HistoryOutput { c_tac, contact_logits }
    }
}

/// Pools features over time: `[last, mean, max, std]` concatenated per channel, with the
/// population std `sqrt(mean((x - mean)^2) + STD_EPS)`.
///
/// # Shapes
/// `x`: `[B, T, H]` -> `[B, 4H]`.
pub fn temporal_pool(x: Tensor<3>) -> Tensor<2> {
    let [b, t, h] = x.dims();
    let last = x.clone().narrow(1, t - 1, 1); // [B, 1, H]
    let mean = x.clone().mean_dim(1);
    let max = x.clone().max_dim(1);
    let var = (x - mean.clone()).square().mean_dim(1);
    let std = var.add_scalar(STD_EPS).sqrt();
    Tensor::cat(vec![last, mean, max, std], 2).reshape([b, 4 * h])
}

/// Frame indices of the history window ending at frame `t0` (inclusive), oldest first. Near the
/// episode start the window is padded by repeating the first frame (this project's
/// choice; the paper does not say how a window shorter than the history is filled).
pub fn window_indices(t0: usize, window: usize) -> Vec<usize> {
    (0..window).map(|k| (t0 + k + 1).saturating_sub(window)).collect()
}
