//! RDP's slow policy, the latent diffusion policy (LDP): a `ConditionalUnet1D` that denoises the
//! tokenizer's normalized posterior sample (`T / 4` steps x `n_embed` channels) with DDIM,
//! conditioned on the features of the last `n_obs_steps` (2) observations at stride 2.
//!
//! Observation features per step (RDP's `MultiImageObsEncoder`): one CNN per camera (RDP: a
//! ResNet-18 from scratch with every BatchNorm replaced by GroupNorm of `C / 16` groups, its
//! 512-d pooled feature; here a narrow residual GroupNorm CNN, see the crate docs) and the
//! low-dimensional keys (proprioception, tactile embedding) concatenated after normalization,
//! no MLP; the steps' features concatenated into the global condition.

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use crate::RdpError;
use crate::ddim::Ddim;
use crate::unet::{ConditionalUnet1d, UnetConfig};

/// Sizes of the camera encoder.
#[derive(Config, Debug, PartialEq)]
pub struct CameraEncoderConfig {
    /// Stage widths (each stage halves the image; the last is the feature width).
    pub widths: Vec<usize>,
}

impl CameraEncoderConfig {
    /// The feature width.
    pub fn feature_dim(&self) -> usize {
        self.widths.last().copied().unwrap_or(0)
    }

    fn init(&self, device: &Device) -> CameraEncoder {
        let first = self.widths.first().copied().unwrap_or(16);
        let mut stages = Vec::new();
        let mut c_in = first;
        for &c in &self.widths {
            stages.push(BasicBlock::new(c_in, c, device));
            c_in = c;
        }
        CameraEncoder { stem: conv3(3, first, 1, device), stem_norm: group_norm(first, device), stages }
    }
}

/// GroupNorm with `C / 16` groups (at least 1), RDP's replacement of BatchNorm.
fn group_norm(c: usize, device: &Device) -> GroupNorm {
    GroupNormConfig::new((c / 16).max(1), c).init(device)
}

fn conv3(i: usize, o: usize, stride: usize, device: &Device) -> Conv2d {
    Conv2dConfig::new([i, o], [3, 3])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
        .with_bias(false)
        .init(device)
}

/// A ResNet basic block with stride 2 and GroupNorm.
#[derive(Module, Debug)]
pub struct BasicBlock {
    conv1: Conv2d,
    norm1: GroupNorm,
    conv2: Conv2d,
    norm2: GroupNorm,
    down: Conv2d,
    down_norm: GroupNorm,
}

impl BasicBlock {
    fn new(i: usize, o: usize, device: &Device) -> Self {
        Self {
            conv1: conv3(i, o, 2, device),
            norm1: group_norm(o, device),
            conv2: conv3(o, o, 1, device),
            norm2: group_norm(o, device),
            down: Conv2dConfig::new([i, o], [1, 1]).with_stride([2, 2]).with_bias(false).init(device),
            down_norm: group_norm(o, device),
        }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let h = relu(self.norm1.forward(self.conv1.forward(x.clone())));
        let h = self.norm2.forward(self.conv2.forward(h));
        relu(h + self.down_norm.forward(self.down.forward(x)))
    }
}

/// One camera's encoder: stem, residual stages, global average pool.
#[derive(Module, Debug)]
pub struct CameraEncoder {
    stem: Conv2d,
    stem_norm: GroupNorm,
    stages: Vec<BasicBlock>,
}

impl CameraEncoder {
    /// Features `[N, C]` of images `[N, 3, H, W]` (normalized).
    pub fn forward(&self, images: Tensor<4>) -> Tensor<2> {
        let mut h = relu(self.stem_norm.forward(self.stem.forward(images)));
        for s in &self.stages {
            h = s.forward(h);
        }
        let [n, c, _, _] = h.dims();
        h.mean_dim(3).mean_dim(2).reshape([n, c])
    }
}

/// Sizes of the latent diffusion policy.
#[derive(Config, Debug, PartialEq)]
pub struct LdpConfig {
    /// Cameras (one encoder each).
    pub cameras: usize,
    /// The camera encoder.
    pub camera: CameraEncoderConfig,
    /// Width of the low-dimensional keys per observation step (proprioception + tactile).
    pub low_dim: usize,
    /// Observation steps (2).
    #[config(default = 2)]
    pub n_obs_steps: usize,
    /// The diffused sequence: latent steps (`T / 4`) ...
    pub latent_steps: usize,
    /// ... and channels (`n_embed`).
    pub latent_channels: usize,
    /// UNet level widths.
    pub down_dims: Vec<usize>,
    /// UNet step-embedding width.
    #[config(default = 64)]
    pub step_embed_dim: usize,
    /// Diffusion training steps (100).
    #[config(default = 100)]
    pub train_steps: usize,
    /// DDIM steps at inference (RDP deploys 8).
    #[config(default = 8)]
    pub inference_steps: usize,
}

impl LdpConfig {
    /// Width of the global condition.
    pub fn global_cond_dim(&self) -> usize {
        self.n_obs_steps * (self.cameras * self.camera.feature_dim() + self.low_dim)
    }

    fn unet(&self) -> UnetConfig {
        UnetConfig::new(self.latent_channels, self.global_cond_dim(), self.down_dims.clone())
            .with_step_embed_dim(self.step_embed_dim)
    }

    /// Checks the sizes.
    pub fn validate(&self) -> Result<(), RdpError> {
        if self.cameras == 0 || self.camera.widths.is_empty() || self.n_obs_steps == 0 {
            return Err(RdpError::Config(
                "ldp: at least one camera, one encoder stage and one observation step".into(),
            ));
        }
        if self.inference_steps == 0 || self.inference_steps > self.train_steps {
            return Err(RdpError::Config(format!(
                "ldp: {} inference steps for {} training steps",
                self.inference_steps, self.train_steps
            )));
        }
        self.unet().validate(self.latent_steps)
    }

    /// Builds the policy with fresh weights.
    pub fn init(&self, device: &Device) -> Result<LatentDiffusionPolicy, RdpError> {
        self.validate()?;
        Ok(LatentDiffusionPolicy {
            cameras: (0..self.cameras).map(|_| self.camera.init(device)).collect(),
            unet: self.unet().init(device),
            n_obs_steps: self.n_obs_steps,
            train_steps: self.train_steps,
            inference_steps: self.inference_steps,
        })
    }
}

/// The latent diffusion policy.
#[derive(Module, Debug)]
pub struct LatentDiffusionPolicy {
    cameras: Vec<CameraEncoder>,
    unet: ConditionalUnet1d,
    n_obs_steps: usize,
    train_steps: usize,
    inference_steps: usize,
}

impl LatentDiffusionPolicy {
    /// The schedule.
    pub fn schedule(&self) -> Ddim {
        Ddim::squaredcos_cap_v2(self.train_steps)
    }

    /// The global condition `[B, G]` of `images` (one tensor per camera, `[B, To, 3, H, W]`,
    /// normalized) and the low-dimensional keys `[B, To, L]`.
    pub fn condition(&self, images: &[Tensor<5>], low_dim: Tensor<3>) -> Result<Tensor<2>, RdpError> {
        let [b, to, _] = low_dim.dims();
        if images.len() != self.cameras.len() || to != self.n_obs_steps {
            return Err(RdpError::Shape(format!(
                "{} camera streams of {to} steps for a policy of {} cameras and {} observation steps",
                images.len(),
                self.cameras.len(),
                self.n_obs_steps
            )));
        }
        let mut per_step: Vec<Tensor<3>> = Vec::with_capacity(images.len() + 1);
        for (enc, img) in self.cameras.iter().zip(images) {
            let [ib, it, c, h, w] = img.dims();
            if (ib, it, c) != (b, to, 3) {
                return Err(RdpError::Shape(format!("camera images {:?} for {b} samples of {to} steps", img.dims())));
            }
            let f = enc.forward(img.clone().reshape([b * to, 3, h, w]));
            let [_, d] = f.dims();
            per_step.push(f.reshape([b, to, d]));
        }
        per_step.push(low_dim);
        let feats = Tensor::cat(per_step, 2);
        let [_, _, d] = feats.dims();
        Ok(feats.reshape([b, to * d]))
    }

    /// The epsilon-prediction loss: MSE between `noise` and the UNet's prediction for `latents`
    /// `[B, T', C]` noised to the timesteps `t` under the condition.
    pub fn loss(&self, latents: Tensor<3>, noise: Tensor<3>, t: &[usize], cond: Tensor<2>) -> Tensor<1> {
        let noisy = self.schedule().add_noise(latents, noise.clone(), t);
        let steps: Vec<f32> = t.iter().map(|&t| t as f32).collect();
        let pred = self.unet.forward(noisy, &steps, cond);
        (pred - noise).powi_scalar(2).mean()
    }

    /// DDIM sampling from `noise` `[B, T', C]` under the condition: the normalized latents.
    pub fn sample(&self, noise: Tensor<3>, cond: Tensor<2>) -> Tensor<3> {
        let schedule = self.schedule();
        let b = noise.dims()[0];
        let ratio = schedule.train_steps() / self.inference_steps;
        let mut x = noise;
        for t in schedule.timesteps(self.inference_steps) {
            let eps = self.unet.forward(x.clone(), &vec![t as f32; b], cond.clone());
            x = schedule.step(x, eps, t, ratio);
        }
        x
    }
}
