//! One DiT block of one expert (Wan2.2 / FastWAM layout), split at the mixed attention: the
//! block computes its own q/k/v, the model attends over the joint sequence, and the block
//! finishes with its output projection, cross-attention and FFN.

use burn::module::{Module, Param};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::module::attention;
use burn::tensor::ops::AttentionModuleOptions;
use burn::tensor::{Device, Tensor};

use crate::nn::{Mlp2, RmsNorm, RopeTables, dense, layer_norm, modulate, normal_param};

/// LayerNorm with affine gain and bias (`norm3`; keys `weight`, `bias`).
#[derive(Module, Debug)]
pub struct AffineLayerNorm {
    /// Gain.
    pub weight: Param<Tensor<1>>,
    /// Bias.
    pub bias: Param<Tensor<1>>,
}

impl AffineLayerNorm {
    fn new(dim: usize, device: &Device) -> Self {
        Self {
            weight: Param::from_tensor(Tensor::ones([dim], device)),
            bias: Param::from_tensor(Tensor::zeros([dim], device)),
        }
    }

    fn forward(&self, x: Tensor<3>, eps: f64) -> Tensor<3> {
        layer_norm(x, eps) * self.weight.val().unsqueeze::<3>() + self.bias.val().unsqueeze::<3>()
    }
}

/// q/k/v/o projections with full-width q/k RMSNorm (keys `q`, `k`, `v`, `o`, `norm_q`, `norm_k`).
#[derive(Module, Debug)]
pub struct Attn {
    /// Query projection `D -> A`.
    pub q: Linear,
    /// Key projection (`D -> A`, or context width for cross-attention).
    pub k: Linear,
    /// Value projection.
    pub v: Linear,
    /// Output projection `A -> D`.
    pub o: Linear,
    /// RMSNorm of q over the whole attention width.
    pub norm_q: RmsNorm,
    /// RMSNorm of k over the whole attention width.
    pub norm_k: RmsNorm,
}

impl Attn {
    fn new(d_query: usize, d_kv: usize, width: usize, device: &Device) -> Self {
        Self {
            q: LinearConfig::new(d_query, width).init(device),
            k: LinearConfig::new(d_kv, width).init(device),
            v: LinearConfig::new(d_kv, width).init(device),
            o: LinearConfig::new(width, d_query).init(device),
            norm_q: RmsNorm::new(width, device),
            norm_k: RmsNorm::new(width, device),
        }
    }
}

/// The six modulation chunks of a block, each `[B, S or 1, D]`.
#[derive(Clone, Debug)]
pub struct Mods {
    /// Attention shift, scale, gate.
    pub msa: [Tensor<3>; 3],
    /// FFN shift, scale, gate.
    pub mlp: [Tensor<3>; 3],
}

impl Mods {
    /// Applies `f` to every chunk.
    pub fn map(self, f: impl Fn(Tensor<3>) -> Tensor<3>) -> Self {
        let [a, b, c] = self.msa;
        let [d, e, g] = self.mlp;
        Self { msa: [f(a), f(b), f(c)], mlp: [f(d), f(e), f(g)] }
    }
}

/// Per-head q, k, v of one stream, `[B, H, S, head_dim]`.
#[derive(Clone, Debug)]
pub struct Qkv {
    /// Queries (normed, rotated).
    pub q: Tensor<4>,
    /// Keys (normed, rotated).
    pub k: Tensor<4>,
    /// Values.
    pub v: Tensor<4>,
}

/// Cross-attention keys and values of the context, `[B, H, L, head_dim]` (cacheable: they do
/// not depend on the noisy tokens).
#[derive(Clone, Debug)]
pub struct CrossKv {
    /// Keys.
    pub k: Tensor<4>,
    /// Values.
    pub v: Tensor<4>,
}

/// `[B, S, H * hd] -> [B, H, S, hd]`.
pub fn split_heads(x: Tensor<3>, heads: usize) -> Tensor<4> {
    let [b, s, a] = x.dims();
    x.reshape([b, s, heads, a / heads]).swap_dims(1, 2)
}

/// `[B, H, S, hd] -> [B, S, H * hd]`.
pub fn merge_heads(x: Tensor<4>) -> Tensor<3> {
    let [b, h, s, d] = x.dims();
    x.swap_dims(1, 2).reshape([b, s, h * d])
}

/// One block.
#[derive(Module, Debug)]
pub struct Block {
    /// The learned modulation table `[1, 6, D]`, added to the timestep projection.
    pub modulation: Param<Tensor<3>>,
    /// Self-attention projections (the attention itself is the model's mixed attention).
    pub self_attn: Attn,
    /// Cross-attention to the context.
    pub cross_attn: Attn,
    /// LayerNorm before the cross-attention.
    pub norm3: AffineLayerNorm,
    /// FFN `D -> ffn -> D` with tanh-GELU.
    pub ffn: Mlp2,
}

impl Block {
    /// A block of hidden `d`, FFN `ffn`, attention width `width`.
    pub fn new(d: usize, ffn: usize, width: usize, device: &Device) -> Self {
        Self {
            modulation: normal_param([1, 6, d], 1.0 / (d as f64).sqrt(), device),
            self_attn: Attn::new(d, d, width, device),
            cross_attn: Attn::new(d, d, width, device),
            norm3: AffineLayerNorm::new(d, device),
            ffn: Mlp2::new(d, ffn, d, device),
        }
    }

    /// Splits `modulation + t_mod` (`t_mod` `[B, S', 6, D]`) into the six chunks.
    pub fn mods(&self, t_mod: Tensor<4>) -> Mods {
        let m = self.modulation.val().unsqueeze::<4>() + t_mod; // [B, S', 6, D]
        let chunk = |i: usize| m.clone().narrow(2, i, 1).squeeze_dim::<3>(2);
        Mods { msa: [chunk(0), chunk(1), chunk(2)], mlp: [chunk(3), chunk(4), chunk(5)] }
    }

    /// q, k, v of this stream's tokens `x` `[B, S, D]`.
    pub fn qkv(&self, x: Tensor<3>, mods: &Mods, rope: &RopeTables, heads: usize, eps: f64) -> Qkv {
        let h = modulate(layer_norm(x, eps), mods.msa[0].clone(), mods.msa[1].clone());
        let a = &self.self_attn;
        let q = a.norm_q.forward(dense(&a.q, h.clone()), eps);
        let k = a.norm_k.forward(dense(&a.k, h.clone()), eps);
        let v = dense(&a.v, h);
        Qkv { q: rope.apply(split_heads(q, heads)), k: rope.apply(split_heads(k, heads)), v: split_heads(v, heads) }
    }

    /// Cross-attention keys and values of an embedded context `[B, L, D]`.
    pub fn cross_kv(&self, ctx: Tensor<3>, heads: usize, eps: f64) -> CrossKv {
        let a = &self.cross_attn;
        let k = a.norm_k.forward(dense(&a.k, ctx.clone()), eps);
        CrossKv { k: split_heads(k, heads), v: split_heads(dense(&a.v, ctx), heads) }
    }

    /// The rest of the block after the mixed attention produced `attn` `[B, S, A]`.
    pub fn finish(
        &self,
        x: Tensor<3>,
        attn: Tensor<3>,
        mods: &Mods,
        ctx: &CrossKv,
        heads: usize,
        eps: f64,
    ) -> Tensor<3> {
        let x = x + mods.msa[2].clone() * dense(&self.self_attn.o, attn);
        let c = &self.cross_attn;
        let q = split_heads(c.norm_q.forward(dense(&c.q, self.norm3.forward(x.clone(), eps)), eps), heads);
        let cross = attention(q, ctx.k.clone(), ctx.v.clone(), None, None, AttentionModuleOptions::default());
        let x = x + dense(&c.o, merge_heads(cross));
        let h = modulate(layer_norm(x.clone(), eps), mods.mlp[0].clone(), mods.mlp[1].clone());
        x + mods.mlp[2].clone() * self.ffn.forward_gelu(h)
    }
}
