//! Diffusion Policy's `ConditionalUnet1D` (Chi et al. 2023), the denoiser of RDP's slow policy:
//! a 1-D UNet over the sequence, every residual block FiLM-conditioned on the diffusion step's
//! embedding concatenated with the global observation condition.
//!
//! - Step embedding: sinusoidal (`dsed` wide), `Linear(dsed -> 4 dsed)`, Mish,
//!   `Linear(4 dsed -> dsed)`.
//! - `Conv1dBlock`: `Conv1d(k, padding k / 2)`, `GroupNorm(8)`, Mish.
//! - `ConditionalResidualBlock1D`: block 1, then `scale * out + bias` with `(scale, bias)` from
//!   `Mish -> Linear(cond -> 2 out)` (`cond_predict_scale`), block 2, plus the residual
//!   (`Conv1d(k1)` when the widths differ).
//! - Down path: per level two residual blocks and a stride-2 `Conv1d(3, 2, 1)` (not on the
//!   last level); the middle: two blocks; up path: per level two blocks on the skip-concatenated
//!   input and a `ConvTranspose1d(4, 2, 1)` (one up level per halving, skips taken deepest
//!   first); then `Conv1dBlock` and a `Conv1d(k1)` back to the input width.

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv1d, Conv1dConfig, ConvTranspose1d, ConvTranspose1dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, Linear, LinearConfig, PaddingConfig1d};
use burn::tensor::activation::mish;
use burn::tensor::{Device, Tensor};

use crate::RdpError;

/// Sizes of the UNet.
#[derive(Config, Debug, PartialEq)]
pub struct UnetConfig {
    /// Channels of the diffused sequence (RDP: the tokenizer's 16 posterior channels).
    pub input_dim: usize,
    /// Width of the global condition (the observation features).
    pub global_cond_dim: usize,
    /// Widths of the levels (RDP: 512, 1024, 2048; shrunk here, see the crate docs).
    pub down_dims: Vec<usize>,
    /// Width of the step embedding (RDP: 128).
    #[config(default = 128)]
    pub step_embed_dim: usize,
    /// Convolution kernel (RDP forces 3 for its 8-step latent sequence).
    #[config(default = 3)]
    pub kernel_size: usize,
    /// GroupNorm groups (8).
    #[config(default = 8)]
    pub n_groups: usize,
}

impl UnetConfig {
    /// Checks the sizes against a sequence of `horizon` steps.
    pub fn validate(&self, horizon: usize) -> Result<(), RdpError> {
        let bad = |what: String| Err(RdpError::Config(format!("unet: {what}")));
        if self.down_dims.is_empty() {
            return bad("no levels".into());
        }
        if let Some(d) = self.down_dims.iter().find(|d| !d.is_multiple_of(self.n_groups) || **d == 0) {
            return bad(format!("level width {d} is not a positive multiple of {} groups", self.n_groups));
        }
        let halvings = self.down_dims.len() - 1;
        if horizon == 0 || !horizon.is_multiple_of(1 << halvings) {
            return bad(format!("a {horizon}-step sequence cannot be halved {halvings} times"));
        }
        if !self.step_embed_dim.is_multiple_of(2) || self.step_embed_dim == 0 {
            return bad(format!("step embedding width {} must be even", self.step_embed_dim));
        }
        if !self.kernel_size.is_multiple_of(2) {
            Ok(())
        } else {
            bad(format!("kernel {} must be odd", self.kernel_size))
        }
    }

    /// Builds the UNet with fresh weights.
    pub fn init(&self, device: &Device) -> ConditionalUnet1d {
        let dsed = self.step_embed_dim;
        let cond_dim = dsed + self.global_cond_dim;
        let mut dims = vec![self.input_dim];
        dims.extend(&self.down_dims);
        let pairs: Vec<(usize, usize)> = dims.windows(2).map(|w| (w[0], w[1])).collect();
        let block = |i, o| ResidualBlock::new(i, o, cond_dim, self.kernel_size, self.n_groups, device);
        let down = pairs
            .iter()
            .enumerate()
            .map(|(l, &(i, o))| DownLevel {
                res1: block(i, o),
                res2: block(o, o),
                down: (l + 1 < pairs.len())
                    .then(|| Conv1dConfig::new(o, o, 3).with_stride(2).with_padding(pad(1)).init(device)),
            })
            .collect();
        let mid_dim = *self.down_dims.last().unwrap_or(&self.input_dim);
        let mid = vec![block(mid_dim, mid_dim), block(mid_dim, mid_dim)];
        // Every up level upsamples: there is one per halving of the down path.
        let up = pairs[1..]
            .iter()
            .rev()
            .map(|&(i, o)| UpLevel {
                res1: block(o * 2, i),
                res2: block(i, i),
                up: ConvTranspose1dConfig::new([i, i], 4).with_stride(2).with_padding(1).init(device),
            })
            .collect();
        let start = self.down_dims[0];
        ConditionalUnet1d {
            step_in: LinearConfig::new(dsed, 4 * dsed).init(device),
            step_out: LinearConfig::new(4 * dsed, dsed).init(device),
            down,
            mid,
            up,
            final_block: ConvBlock::new(start, start, self.kernel_size, self.n_groups, device),
            final_conv: Conv1dConfig::new(start, self.input_dim, 1).init(device),
            step_embed_dim: dsed,
        }
    }
}

fn pad(p: usize) -> PaddingConfig1d {
    PaddingConfig1d::Explicit(p, p)
}

/// `Conv1d -> GroupNorm -> Mish`.
#[derive(Module, Debug)]
pub struct ConvBlock {
    conv: Conv1d,
    norm: GroupNorm,
}

impl ConvBlock {
    fn new(i: usize, o: usize, k: usize, groups: usize, device: &Device) -> Self {
        Self {
            conv: Conv1dConfig::new(i, o, k).with_padding(pad(k / 2)).init(device),
            norm: GroupNormConfig::new(groups, o).init(device),
        }
    }

    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        mish(self.norm.forward(self.conv.forward(x)))
    }
}

/// Diffusion Policy's `ConditionalResidualBlock1D` with FiLM scale and bias.
#[derive(Module, Debug)]
pub struct ResidualBlock {
    block1: ConvBlock,
    block2: ConvBlock,
    cond: Linear,
    residual: Option<Conv1d>,
}

impl ResidualBlock {
    fn new(i: usize, o: usize, cond_dim: usize, k: usize, groups: usize, device: &Device) -> Self {
        Self {
            block1: ConvBlock::new(i, o, k, groups, device),
            block2: ConvBlock::new(o, o, k, groups, device),
            cond: LinearConfig::new(cond_dim, 2 * o).init(device),
            residual: (i != o).then(|| Conv1dConfig::new(i, o, 1).init(device)),
        }
    }

    fn forward(&self, x: Tensor<3>, cond: Tensor<2>) -> Tensor<3> {
        let h = self.block1.forward(x.clone());
        let [b, o, _] = h.dims();
        let film = self.cond.forward(mish(cond)).reshape([b, 2, o, 1]);
        let scale: Tensor<3> = film.clone().narrow(1, 0, 1).reshape([b, o, 1]);
        let bias: Tensor<3> = film.narrow(1, 1, 1).reshape([b, o, 1]);
        let h = self.block2.forward(h * scale + bias);
        let skip = match &self.residual {
            Some(conv) => conv.forward(x),
            None => x,
        };
        h + skip
    }
}

/// One level of the down path.
#[derive(Module, Debug)]
pub struct DownLevel {
    res1: ResidualBlock,
    res2: ResidualBlock,
    down: Option<Conv1d>,
}

/// One level of the up path.
#[derive(Module, Debug)]
pub struct UpLevel {
    res1: ResidualBlock,
    res2: ResidualBlock,
    up: ConvTranspose1d,
}

/// The denoiser.
#[derive(Module, Debug)]
pub struct ConditionalUnet1d {
    step_in: Linear,
    step_out: Linear,
    down: Vec<DownLevel>,
    mid: Vec<ResidualBlock>,
    up: Vec<UpLevel>,
    final_block: ConvBlock,
    final_conv: Conv1d,
    step_embed_dim: usize,
}

/// Diffusion Policy's `SinusoidalPosEmb`: `[sin(t w_i), cos(t w_i)]` with
/// `w_i = exp(-ln(10000) i / (half - 1))`, `[B, dim]`.
pub fn sinusoidal_embedding(steps: &[f32], dim: usize, device: &Device) -> Tensor<2> {
    let half = dim / 2;
    let scale = (10000f64).ln() / (half.max(2) - 1) as f64;
    let mut v = Vec::with_capacity(steps.len() * dim);
    for &t in steps {
        let args: Vec<f64> = (0..half).map(|i| f64::from(t) * (-scale * i as f64).exp()).collect();
        v.extend(args.iter().map(|a| a.sin() as f32));
        v.extend(args.iter().map(|a| a.cos() as f32));
    }
    Tensor::<1>::from_floats(v.as_slice(), device).reshape([steps.len(), dim])
}

impl ConditionalUnet1d {
    /// The noise prediction for `x` `[B, T, C]` at diffusion steps `steps` (one per sample)
    /// under the global condition `cond` `[B, global_cond_dim]`; `[B, T, C]`.
    pub fn forward(&self, x: Tensor<3>, steps: &[f32], cond: Tensor<2>) -> Tensor<3> {
        let device = x.device();
        let t = sinusoidal_embedding(steps, self.step_embed_dim, &device);
        let t = self.step_out.forward(mish(self.step_in.forward(t)));
        let cond = Tensor::cat(vec![t, cond], 1);
        let mut h = x.swap_dims(1, 2);
        let mut skips = Vec::with_capacity(self.down.len());
        for level in &self.down {
            h = level.res1.forward(h, cond.clone());
            h = level.res2.forward(h, cond.clone());
            skips.push(h.clone());
            if let Some(down) = &level.down {
                h = down.forward(h);
            }
        }
        for block in &self.mid {
            h = block.forward(h, cond.clone());
        }
        for level in &self.up {
            // Skips are taken deepest first; the first level's is never used (as in Diffusion
            // Policy: one fewer up level than down levels).
            let skip = skips.pop().unwrap_or_else(|| unreachable!("one skip per down level"));
            h = level.res1.forward(Tensor::cat(vec![h, skip], 1), cond.clone());
            h = level.up.forward(level.res2.forward(h, cond.clone()));
        }
        self.final_conv.forward(self.final_block.forward(h)).swap_dims(1, 2)
    }
}
