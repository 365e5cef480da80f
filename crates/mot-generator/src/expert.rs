//! The experts: the video expert (Wan2.2 DiT: patch embedding, per-token timesteps, modulated
//! head, unpatchify) and the sequence expert (FastWAM's ActionDiT: linear in, linear head),
//! used for actions and, on 128-D latents, for touch.

use burn::module::{Module, Param};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::silu;
use burn::tensor::{Device, Tensor};

use crate::block::Block;
use crate::config::{ExpertConfig, MotConfig};
use crate::nn::{Mlp2, dense, layer_norm, modulate, normal_param};

/// Conv3d with kernel = stride = patch, as a matmul over flattened patches (weight
/// `[D, C, pt, ph, pw]`, the PyTorch layout).
#[derive(Module, Debug)]
pub struct PatchEmbed {
    /// `[D, C, pt, ph, pw]`.
    pub weight: Param<Tensor<5>>,
    /// `[D]`.
    pub bias: Param<Tensor<1>>,
}

impl PatchEmbed {
    /// `[B, C, F, H, W] -> [B, F * H/ph * W/pw, D]`, tokens in (f, h, w) order.
    pub fn forward(&self, x: Tensor<5>) -> Tensor<3> {
        let [d, c, _, ph, pw] = self.weight.dims();
        let [b, _, f, h, w] = x.dims();
        let (gh, gw) = (h / ph, w / pw);
        let patches = x
            .reshape([b, c, f, gh, ph, gw, pw])
            .permute([0, 2, 3, 5, 1, 4, 6]) // [B, F, gh, gw, C, ph, pw]
            .reshape([b, f * gh * gw, c * ph * pw]);
        let weight = self.weight.val().reshape([d, c * ph * pw]).transpose();
        patches.matmul(weight.unsqueeze::<3>()) + self.bias.val().unsqueeze::<3>()
    }
}

/// The video head: `(shift, scale) = modulation + t_emb`, then a linear map to the patch
/// pixels (keys `head.modulation`, `head.head`).
#[derive(Module, Debug)]
pub struct VideoHead {
    /// `[1, 2, D]`.
    pub modulation: Param<Tensor<3>>,
    /// `D -> prod(patch) * C`.
    pub head: Linear,
}

/// Pieces every expert has, in FastWAM's names.
pub trait Expert {
    /// Context embedding `text_dim -> D -> D` (tanh-GELU).
    fn text_embedding(&self) -> &Mlp2;
    /// Timestep embedding `freq_dim -> D -> D` (SiLU).
    fn time_embedding(&self) -> &Mlp2;
    /// `SiLU` then `D -> 6D`.
    fn time_projection(&self) -> &Linear;
    /// The blocks.
    fn blocks(&self) -> &[Block];

    /// `(t_emb [B, S, D], t_mod [B, S, 6, D])` from sinusoid features `[B, S, freq_dim]`.
    fn time(&self, sinusoids: Tensor<3>) -> (Tensor<3>, Tensor<4>) {
        let t_emb = self.time_embedding().forward_silu(sinusoids);
        let [b, s, d] = t_emb.dims();
        let t_mod = dense(self.time_projection(), silu(t_emb.clone())).reshape([b, s, 6, d]);
        (t_emb, t_mod)
    }
}

macro_rules! impl_expert {
    ($t:ty) => {
        impl Expert for $t {
            fn text_embedding(&self) -> &Mlp2 {
                &self.text_embedding
            }
            fn time_embedding(&self) -> &Mlp2 {
                &self.time_embedding
            }
            fn time_projection(&self) -> &Linear {
                &self.time_projection
            }
            fn blocks(&self) -> &[Block] {
                &self.blocks
            }
        }
    };
}

/// The video expert.
#[derive(Module, Debug)]
pub struct VideoExpert {
    /// Patch embedding.
    pub patch_embedding: PatchEmbed,
    /// Context embedding.
    pub text_embedding: Mlp2,
    /// Timestep embedding.
    pub time_embedding: Mlp2,
    /// Timestep projection to the six modulation chunks.
    pub time_projection: Linear,
    /// Blocks.
    pub blocks: Vec<Block>,
    /// Modulated output head.
    pub head: VideoHead,
}

/// A sequence expert (actions, tactile latents).
#[derive(Module, Debug)]
pub struct SeqExpert {
    /// Input projection `io_dim -> D` (`action_encoder`).
    pub encoder: Linear,
    /// Context embedding.
    pub text_embedding: Mlp2,
    /// Timestep embedding.
    pub time_embedding: Mlp2,
    /// Timestep projection.
    pub time_projection: Linear,
    /// Blocks.
    pub blocks: Vec<Block>,
    /// Output projection `D -> io_dim`.
    pub head: Linear,
}

impl_expert!(VideoExpert);
impl_expert!(SeqExpert);

fn common(e: ExpertConfig, cfg: &MotConfig, device: &Device) -> (Mlp2, Mlp2, Linear, Vec<Block>) {
    let d = e.hidden;
    (
        Mlp2::new(cfg.text_dim, d, d, device),
        Mlp2::new(cfg.freq_dim, d, d, device),
        LinearConfig::new(d, 6 * d).init(device),
        (0..cfg.layers).map(|_| Block::new(d, e.ffn, cfg.attention_width(), device)).collect(),
    )
}

impl VideoExpert {
    /// Random weights with `cfg`'s widths.
    pub fn new(cfg: &MotConfig, device: &Device) -> Self {
        let e = cfg.video;
        let (text_embedding, time_embedding, time_projection, blocks) = common(e, cfg, device);
        let [pt, ph, pw] = cfg.patch;
        let fan_in = (e.io_dim * pt * ph * pw) as f64;
        Self {
            patch_embedding: PatchEmbed {
                weight: normal_param([e.hidden, e.io_dim, pt, ph, pw], 1.0 / fan_in.sqrt(), device),
                bias: Param::from_tensor(Tensor::zeros([e.hidden], device)),
            },
            text_embedding,
            time_embedding,
            time_projection,
            blocks,
            head: VideoHead {
                modulation: normal_param([1, 2, e.hidden], 1.0 / (e.hidden as f64).sqrt(), device),
                head: LinearConfig::new(e.hidden, pt * ph * pw * e.io_dim).init(device),
            },
        }
    }

    /// Output head and unpatchify: tokens `[B, F*gh*gw, D]`, `t_emb` `[B, S, D]` ->
    /// `[B, C, F, gh*ph, gw*pw]`.
    pub fn unpatchify_head(&self, x: Tensor<3>, t_emb: Tensor<3>, grid: [usize; 3], eps: f64) -> Tensor<5> {
        let m = self.head.modulation.val().unsqueeze::<4>() + t_emb.unsqueeze_dim::<4>(2); // [B, S, 2, D]
        let shift = m.clone().narrow(2, 0, 1).squeeze_dim::<3>(2);
        let scale = m.narrow(2, 1, 1).squeeze_dim::<3>(2);
        let y = dense(&self.head.head, modulate(layer_norm(x, eps), shift, scale)); // [B, S, ph*pw*C]
        let [b, _, _] = y.dims();
        let [_, c, _, ph, pw] = self.patch_embedding.weight.dims();
        let [f, gh, gw] = grid;
        y.reshape([b, f, gh, gw, ph, pw, c])
            .permute([0, 6, 1, 2, 4, 3, 5]) // [B, C, F, gh, ph, gw, pw]
            .reshape([b, c, f, gh * ph, gw * pw])
    }
}

impl SeqExpert {
    /// Random weights for an expert of widths `e`.
    pub fn new(e: ExpertConfig, cfg: &MotConfig, device: &Device) -> Self {
        let (text_embedding, time_embedding, time_projection, blocks) = common(e, cfg, device);
        Self {
            encoder: LinearConfig::new(e.io_dim, e.hidden).init(device),
            text_embedding,
            time_embedding,
            time_projection,
            blocks,
            head: LinearConfig::new(e.hidden, e.io_dim).init(device),
        }
    }
}
