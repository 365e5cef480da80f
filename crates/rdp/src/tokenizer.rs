//! RDP's fast policy, the asymmetric tokenizer (AT): a small VAE over action chunks whose
//! encoder sees only the actions and whose decoder, a causal GRU, also reads the tactile signal
//! of every step (RDP's `model/vae/model.py::VAE` with `use_conv_encoder`, one conv layer, VQ off).
//!
//! - Encoder (`EncoderCNN`): `Conv1d(Da -> 32, k5, s2, p2)`, ReLU, `Conv1d(32 -> n_latent, k5,
//!   s2, p2)`: a chunk of `T` steps becomes `T / 4` latent steps.
//! - Posterior (`quant`): `Conv1d(n_latent -> 2 * n_embed, k1)` gives the mean and the log
//!   variance (clamped to `[-30, 20]`) of a diagonal Gaussian over `n_embed` (16) channels x
//!   `T / 4` steps; training samples `z` from it.
//! - `post_quant`: `Conv1d(n_embed -> n_latent, k1)`, flattened time-major (`N A T -> N (T A)`)
//!   into the global code.
//! - Decoder (`DecoderRNN`): the code repeated at every step and concatenated with that step's
//!   tactile signal, through `GRU(hidden 32, 1 layer, zero initial state)` and `Linear(32 -> Da)`:
//!   one action per tactile frame, causal (action `k` reads tactile frames `0..=k` only).
//! - Loss: `L1(recon, a) + 1e-6 KL`, the KL summed over channels and steps and averaged over
//!   the batch.
//! - Initialization: linear layers orthogonal with zero bias (RDP's `init_weights`), the
//!   convolutions PyTorch's default (burn's Kaiming-uniform default is the same bound), the GRU
//!   PyTorch's `U(-1/sqrt(hidden), 1/sqrt(hidden))` on every weight and bias (burn's GRU default,
//!   Xavier-normal, is not).

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::conv::{Conv1d, Conv1dConfig};
use burn::nn::{Gru, GruConfig};
use burn::nn::{Initializer, Linear, LinearConfig, PaddingConfig1d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Distribution, Tensor, TensorData};

use crate::RdpError;

/// Sizes of the tokenizer.
#[derive(Config, Debug, PartialEq)]
pub struct TokenizerConfig {
    /// Action width `Da` (7 here: six joints and the gripper).
    pub action_dim: usize,
    /// Tactile signal width per step (the GRU's conditioning).
    pub tactile_dim: usize,
    /// Chunk length `T` (32; divisible by 16 so the latent diffusion UNet can halve it twice).
    #[config(default = 32)]
    pub horizon: usize,
    /// Channels of the first encoder convolution (32).
    #[config(default = 32)]
    pub hidden_channels: usize,
    /// `n_latent_dims`: the encoder's output channels and the code's per-step width (RDP: 4 for a
    /// 4-wide action, 8 for its 8- and 10-wide ones).
    #[config(default = 8)]
    pub latent_channels: usize,
    /// `n_embed`: channels of the Gaussian posterior (16).
    #[config(default = 16)]
    pub embed_channels: usize,
    /// GRU hidden width (32).
    #[config(default = 32)]
    pub gru_hidden: usize,
    /// Weight of the KL term (1e-6).
    #[config(default = 1e-6)]
    pub kl_weight: f64,
}

impl TokenizerConfig {
    /// Latent steps per chunk: `horizon / 4`.
    pub fn latent_steps(&self) -> usize {
        self.horizon / 4
    }

    /// Width of the global code: `latent_steps * latent_channels`.
    pub fn code_dim(&self) -> usize {
        self.latent_steps() * self.latent_channels
    }

    /// Checks the sizes.
    pub fn validate(&self) -> Result<(), RdpError> {
        let bad = |what: &str| Err(RdpError::Config(format!("tokenizer: {what}")));
        if self.action_dim == 0 || self.latent_channels == 0 || self.embed_channels == 0 || self.gru_hidden == 0 {
            return bad("every width must be at least 1");
        }
        if self.horizon == 0 || !self.horizon.is_multiple_of(16) {
            return bad(&format!("horizon {} must be a positive multiple of 16", self.horizon));
        }
        Ok(())
    }

    /// Builds the tokenizer with fresh weights.
    pub fn init(&self, device: &Device) -> Result<Tokenizer, RdpError> {
        self.validate()?;
        let conv = |i, o, k, s, p| {
            Conv1dConfig::new(i, o, k).with_stride(s).with_padding(PaddingConfig1d::Explicit(p, p)).init(device)
        };
        let bound = 1.0 / (self.gru_hidden as f64).sqrt();
        let gru = GruConfig::new(self.latent_channels * self.latent_steps() + self.tactile_dim, self.gru_hidden, true)
            .with_initializer(Initializer::Uniform { min: -bound, max: bound })
            .init(device);
        Ok(Tokenizer {
            encoder: Encoder {
                conv_in: conv(self.action_dim, self.hidden_channels, 5, 2, 2),
                conv_out: conv(self.hidden_channels, self.latent_channels, 5, 2, 2),
            },
            quant: Conv1dConfig::new(self.latent_channels, 2 * self.embed_channels, 1).init(device),
            post_quant: Conv1dConfig::new(self.embed_channels, self.latent_channels, 1).init(device),
            decoder: Decoder { gru, out: orthogonal_linear(self.gru_hidden, self.action_dim, device) },
            embed_channels: self.embed_channels,
            kl_weight: self.kl_weight,
        })
    }
}

/// A linear layer with an orthogonal weight (from a Gaussian draw of burn's generator,
/// orthonormalized) and a zero bias, as PyTorch's `orthogonal_` and RDP's `init_weights`.
pub fn orthogonal_linear(d_in: usize, d_out: usize, device: &Device) -> Linear {
    let mut linear = LinearConfig::new(d_in, d_out).with_initializer(Initializer::Zeros).init(device);
    let draw: Vec<f32> = Tensor::<2>::random([d_in, d_out], Distribution::Normal(0.0, 1.0), device)
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .unwrap_or_else(|e| unreachable!("a freshly drawn f32 tensor reads back: {e:?}"));
    let q = orthonormalize(&draw, d_in, d_out);
    linear.weight = Param::from_tensor(Tensor::<2>::from_data(TensorData::new(q, [d_in, d_out]), device));
    linear
}

/// Gram-Schmidt on the shorter side of a row-major `rows x cols` matrix: orthonormal columns
/// when `rows >= cols`, orthonormal rows otherwise.
fn orthonormalize(m: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let tall = rows >= cols;
    let (n, len) = if tall { (cols, rows) } else { (rows, cols) };
    let get = |v: usize, i: usize| if tall { m[i * cols + v] } else { m[v * cols + i] };
    let mut basis: Vec<Vec<f64>> = Vec::with_capacity(n);
    for v in 0..n {
        let mut x: Vec<f64> = (0..len).map(|i| f64::from(get(v, i))).collect();
        for _ in 0..2 {
            for b in &basis {
                let dot: f64 = x.iter().zip(b).map(|(p, q)| p * q).sum();
                x.iter_mut().zip(b).for_each(|(p, q)| *p -= dot * q);
            }
        }
        let norm = x.iter().map(|p| p * p).sum::<f64>().sqrt().max(1e-12);
        x.iter_mut().for_each(|p| *p /= norm);
        basis.push(x);
    }
    let mut out = vec![0.0f32; rows * cols];
    for (v, b) in basis.iter().enumerate() {
        for (i, &x) in b.iter().enumerate() {
            let at = if tall { i * cols + v } else { v * cols + i };
            out[at] = x as f32;
        }
    }
    out
}

/// The action encoder (RDP's `EncoderCNN`).
#[derive(Module, Debug)]
pub struct Encoder {
    pub(crate) conv_in: Conv1d,
    pub(crate) conv_out: Conv1d,
}

/// The causal decoder (RDP's `DecoderRNN`).
#[derive(Module, Debug)]
pub struct Decoder {
    pub(crate) gru: Gru,
    pub(crate) out: Linear,
}

/// The asymmetric tokenizer.
#[derive(Module, Debug)]
pub struct Tokenizer {
    pub(crate) encoder: Encoder,
    pub(crate) quant: Conv1d,
    pub(crate) post_quant: Conv1d,
    pub(crate) decoder: Decoder,
    embed_channels: usize,
    kl_weight: f64,
}

/// The posterior of a chunk.
#[derive(Clone, Debug)]
pub struct Posterior {
    /// Mean `[B, n_embed, T / 4]`.
    pub mean: Tensor<3>,
    /// Log variance, clamped to `[-30, 20]`, same shape.
    pub logvar: Tensor<3>,
}

impl Posterior {
    /// A sample `mean + exp(logvar / 2) * eps` with `eps` from burn's generator.
    pub fn sample(&self) -> Tensor<3> {
        let eps = Tensor::<3>::random(self.mean.dims(), Distribution::Normal(0.0, 1.0), &self.mean.device());
        self.sample_with(eps)
    }

    /// The sample `mean + exp(logvar / 2) * eps` for given standard normals `eps` (a seeded
    /// training run draws its own).
    pub fn sample_with(&self, eps: Tensor<3>) -> Tensor<3> {
        self.mean.clone() + self.logvar.clone().mul_scalar(0.5).exp() * eps
    }

    /// `KL(q || N(0, I))` summed over channels and steps, averaged over the batch.
    pub fn kl(&self) -> Tensor<1> {
        let [b, _, _] = self.mean.dims();
        let per = self.mean.clone().powi_scalar(2) + self.logvar.clone().exp() - self.logvar.clone() - 1.0;
        per.sum().mul_scalar(0.5 / b as f64)
    }
}

/// The tokenizer's training terms.
#[derive(Clone, Debug)]
pub struct TokenizerLoss {
    /// `L1 + kl_weight * KL`.
    pub total: Tensor<1>,
    /// Mean absolute reconstruction error.
    pub l1: Tensor<1>,
    /// The KL term (unweighted).
    pub kl: Tensor<1>,
}

impl Tokenizer {
    /// The posterior of normalized action chunks `[B, T, Da]`.
    pub fn encode(&self, actions: Tensor<3>) -> Posterior {
        let x = actions.swap_dims(1, 2);
        let h = self.encoder.conv_out.forward(relu(self.encoder.conv_in.forward(x)));
        let moments = self.quant.forward(h);
        let [b, _, t] = moments.dims();
        let c = self.embed_channels;
        let mean = moments.clone().narrow(1, 0, c);
        let logvar = moments.narrow(1, c, c).clamp(-30.0, 20.0);
        debug_assert_eq!(mean.dims(), [b, c, t]);
        Posterior { mean, logvar }
    }

    /// The global code of latents `z` `[B, n_embed, T / 4]`: `post_quant`, then time-major
    /// flattening, `[B, (T / 4) * n_latent]`.
    pub fn code(&self, z: Tensor<3>) -> Tensor<2> {
        let h = self.post_quant.forward(z);
        let [b, a, t] = h.dims();
        h.swap_dims(1, 2).reshape([b, t * a])
    }

    /// Actions `[B, k, Da]` decoded from the code `[B, C]` and the tactile signal `[B, k, D]` of
    /// the `k` steps from the chunk's start: step `i` reads tactile steps `0..=i`.
    pub fn decode(&self, code: Tensor<2>, tactile: Tensor<3>) -> Tensor<3> {
        let [b, k, _] = tactile.dims();
        let [_, c] = code.dims();
        let repeated = code.unsqueeze_dim::<3>(1).expand([b, k, c]);
        let h = self.decoder.gru.forward(Tensor::cat(vec![repeated, tactile], 2), None);
        self.decoder.out.forward(h)
    }

    /// Reconstructs chunks with the posterior mean (deterministic).
    pub fn reconstruct(&self, actions: Tensor<3>, tactile: Tensor<3>) -> Tensor<3> {
        let post = self.encode(actions);
        self.decode(self.code(post.mean), tactile)
    }

    /// The training loss of a batch of normalized chunks `[B, T, Da]` and their per-step
    /// tactile signal `[B, T, D]`, with `z` sampled from the posterior.
    pub fn loss(&self, actions: Tensor<3>, tactile: Tensor<3>) -> TokenizerLoss {
        let post = self.encode(actions.clone());
        let eps = Tensor::<3>::random(post.mean.dims(), Distribution::Normal(0.0, 1.0), &actions.device());
        self.loss_of(post, actions, tactile, eps)
    }

    /// [`Tokenizer::loss`] with the posterior's standard normals `eps` `[B, n_embed, T / 4]`
    /// given (a seeded training run draws its own).
    pub fn loss_with(&self, actions: Tensor<3>, tactile: Tensor<3>, eps: Tensor<3>) -> TokenizerLoss {
        let post = self.encode(actions.clone());
        self.loss_of(post, actions, tactile, eps)
    }

    fn loss_of(&self, post: Posterior, actions: Tensor<3>, tactile: Tensor<3>, eps: Tensor<3>) -> TokenizerLoss {
        let recon = self.decode(self.code(post.sample_with(eps)), tactile);
        let l1 = (recon - actions).abs().mean();
        let kl = post.kl();
        TokenizerLoss { total: l1.clone() + kl.clone().mul_scalar(self.kl_weight), l1, kl }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn orthonormalized_matrices_are_orthonormal_on_their_short_side() {
        let m: Vec<f32> = (0..12).map(|i| ((i * 7 % 5) as f32 - 2.0) + 0.1 * i as f32).collect();
        for (rows, cols) in [(4, 3), (3, 4)] {
            let q = orthonormalize(&m, rows, cols);
            let n = rows.min(cols);
            for a in 0..n {
                for b in 0..n {
                    let dot: f32 = if rows >= cols {
                        (0..rows).map(|i| q[i * cols + a] * q[i * cols + b]).sum()
                    } else {
                        (0..cols).map(|i| q[a * cols + i] * q[b * cols + i]).sum()
                    };
                    let want = if a == b { 1.0 } else { 0.0 };
                    assert!((dot - want).abs() < 1e-5, "{rows}x{cols}: <{a},{b}> = {dot}");
                }
            }
        }
    }
}
