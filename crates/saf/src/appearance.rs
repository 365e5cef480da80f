//! Appearance encoders: rectified tactile image -> 48-channel grid at 16x spatial compression.

use burn::tensor::Tensor;
use burn::tensor::module::avg_pool2d;
use burn::tensor::ops::AvgPoolOptions;

/// A frozen image encoder for the appearance branch (and the video latents). Implemented by the
/// parameter-free [`PixelUnshuffleEncoder`] (the embedded default), [`PooledUnshuffle`] and the
/// Wan2.2 VAE's image path ([`crate::wan_vae::WanVaeEncoder`]).
pub trait AppearanceEncoder {
    /// Output channels (48).
    fn channels(&self) -> usize;
    /// Spatial compression factor (16).
    fn factor(&self) -> usize;
    /// # Shapes
    /// `image`: `[B, 3, H, W]` (H, W multiples of the factor) -> `[B, channels, H / f, W / f]`.
    fn encode(&self, image: Tensor<4>) -> Tensor<4>;
}

/// The embedded default (no pretrained weights can be fetched here; it keeps the latent geometry
/// of the paper's Wan2.2 VAE): a 4 x 4 average pool, then 4 x 4 space-to-depth: 3 x 16 = 48 channels at 16x.
/// Output channel `c * 16 + dy * 4 + dx` holds colour `c` of the pooled pixel at offset
/// (`dy`, `dx`) inside each 4 x 4 block of pooled pixels. [`PooledUnshuffle`] is the same with
/// a finer pool.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PixelUnshuffleEncoder;

impl AppearanceEncoder for PixelUnshuffleEncoder {
    fn channels(&self) -> usize {
        48
    }

    fn factor(&self) -> usize {
        16
    }

    fn encode(&self, image: Tensor<4>) -> Tensor<4> {
        PooledUnshuffle::DEFAULT.encode(image)
    }
}

/// The pixel-unshuffle encoder with another average pool before its space-to-depth: a `pool`
/// x `pool` average (1, 2 or 4), then `16 / pool` space-to-depth, so that the latent grid stays
/// at 16x compression and keeps `3 (16 / pool)^2` channels: 48 at `pool` 4 (the default,
/// [`PixelUnshuffleEncoder`]), 192 at 2, 768 at 1 (lossless). A finer pool keeps the detail
/// the 4 x 4 average blurs (a thin object a few pixels across) at the same token count.
///
/// ```
/// use saf::appearance::{AppearanceEncoder, PooledUnshuffle};
/// let enc = PooledUnshuffle::new(2).unwrap();
/// assert_eq!((enc.channels(), enc.factor()), (192, 16));
/// assert!(PooledUnshuffle::new(3).is_none(), "16 is not a multiple of 3");
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PooledUnshuffle {
    pool: usize,
}

impl PooledUnshuffle {
    /// The default's 4 x 4 pool.
    pub const DEFAULT: Self = Self { pool: 4 };

    /// The encoder for `pool` (1, 2 or 4); `None` for any other.
    pub fn new(pool: usize) -> Option<Self> {
        matches!(pool, 1 | 2 | 4).then_some(Self { pool })
    }

    /// The average pool's side, px.
    pub fn pool(&self) -> usize {
        self.pool
    }
}

impl AppearanceEncoder for PooledUnshuffle {
    fn channels(&self) -> usize {
        let s = 16 / self.pool;
        3 * s * s
    }

    fn factor(&self) -> usize {
        16
    }

    fn encode(&self, image: Tensor<4>) -> Tensor<4> {
        let [b, c, h, w] = image.dims();
        let pooled = if self.pool == 1 {
            image
        } else {
            let options = AvgPoolOptions {
                kernel_size: [self.pool, self.pool],
                stride: [self.pool, self.pool],
                padding: [(0, 0), (0, 0)],
                count_include_pad: true,
                ceil_mode: false,
            };
            avg_pool2d(image, options) // [B, 3, H/p, W/p]
        };
        let s = 16 / self.pool;
        let (hp, wp) = (h / 16, w / 16);
        pooled
            .reshape([b, c, hp, s, wp, s]) // [B, C, H/16, dy, W/16, dx]
            .permute([0, 1, 3, 5, 2, 4]) // [B, C, dy, dx, H/16, W/16]
            .reshape([b, c * s * s, hp, wp])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    fn image(b: usize, h: usize, w: usize) -> Tensor<4> {
        let n = b * 3 * h * w;
        let v: Vec<f32> = (0..n).map(|i| ((i * 7919) % 1000) as f32 / 1000.0).collect();
        Tensor::<4>::from_data(TensorData::new(v, [b, 3, h, w]), &burn::tensor::Device::flex())
    }

    fn values(t: Tensor<4>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    #[test]
    fn the_spec_pool_is_the_pixel_unshuffle_encoder() {
        let x = image(2, 32, 64);
        assert_eq!(values(PooledUnshuffle::DEFAULT.encode(x.clone())), values(PixelUnshuffleEncoder.encode(x)));
    }

    #[test]
    fn a_finer_pool_keeps_more_of_the_image_on_the_same_grid() {
        let x = image(1, 32, 64);
        let input = values(x.clone());
        for (pool, channels) in [(4, 48), (2, 192), (1, 768)] {
            let enc = PooledUnshuffle::new(pool).unwrap();
            let z = enc.encode(x.clone());
            assert_eq!(z.dims(), [1, channels, 2, 4], "pool {pool}");
            assert_eq!(enc.channels(), channels);
        }
        // Pool 1 is lossless: every pixel lands in exactly one cell, at the channel its offset
        // inside its 16 x 16 block names.
        let z = values(PooledUnshuffle::new(1).unwrap().encode(x));
        let (h, w) = (32, 64);
        for c in 0..3 {
            for y in 0..h {
                for xx in 0..w {
                    let ch = c * 256 + (y % 16) * 16 + xx % 16;
                    let cell = (y / 16) * (w / 16) + xx / 16;
                    assert_eq!(z[ch * 8 + cell], input[(c * h + y) * w + xx], "pixel ({c}, {y}, {xx})");
                }
            }
        }
        assert!(PooledUnshuffle::new(8).is_none() && PooledUnshuffle::new(0).is_none());
    }
}

/// The appearance encoder a config names: the parameter-free default or the Wan2.2 VAE with
/// its weights. What Stage 1, Stage 2's teacher latents and the deployed runtime build from
/// `model.appearance`, so the three use one encoder.
#[derive(Clone, Debug)]
pub enum Appearance {
    /// [`PixelUnshuffleEncoder`] (`pixel_unshuffle`).
    PixelUnshuffle,
    /// The Wan2.2 VAE's image path (`wan_vae`).
    WanVae(Box<crate::wan_vae::WanVaeEncoder>),
}

impl Appearance {
    /// Names accepted by [`Appearance::build`].
    pub const NAMES: [&'static str; 2] = ["pixel_unshuffle", "wan_vae"];

    /// The encoder called `name`; `wan_vae` reads its weights from `weights` (safetensors bytes
    /// of a Wan2.2 VAE state dict, named `source` in errors), the default needs none.
    pub fn build(
        name: &str,
        weights: Option<&[u8]>,
        source: &str,
        device: &burn::tensor::Device,
    ) -> Result<Self, crate::wan_vae::WanVaeError> {
        use crate::wan_vae::{WanVaeEncoder, WanVaeError};
        match (name, weights) {
            ("pixel_unshuffle", _) => Ok(Self::PixelUnshuffle),
            ("wan_vae", Some(bytes)) => Ok(Self::WanVae(Box::new(WanVaeEncoder::load(bytes, source, device)?))),
            ("wan_vae", None) => Err(WanVaeError::Config(format!("{source}: wan_vae needs the VAE's weights"))),
            (other, _) => Err(WanVaeError::Config(format!(
                "appearance encoder {other:?}: expected one of {}",
                Self::NAMES.join(", ")
            ))),
        }
    }

    /// The config name.
    pub fn name(&self) -> &'static str {
        match self {
            Self::PixelUnshuffle => "pixel_unshuffle",
            Self::WanVae(_) => "wan_vae",
        }
    }
}

impl AppearanceEncoder for Appearance {
    fn channels(&self) -> usize {
        match self {
            Self::PixelUnshuffle => PixelUnshuffleEncoder.channels(),
            Self::WanVae(e) => AppearanceEncoder::channels(e.as_ref()),
        }
    }

    fn factor(&self) -> usize {
        match self {
            Self::PixelUnshuffle => PixelUnshuffleEncoder.factor(),
            Self::WanVae(e) => AppearanceEncoder::factor(e.as_ref()),
        }
    }

    fn encode(&self, image: Tensor<4>) -> Tensor<4> {
        match self {
            Self::PixelUnshuffle => PixelUnshuffleEncoder.encode(image),
            Self::WanVae(e) => AppearanceEncoder::encode(e.as_ref(), image),
        }
    }
}

/// The camera pair's video encoder a Stage 2 config names (`model.video_encoder`): the
/// parameter-free pixel unshuffle with its pool, or the Wan2.2 VAE with its weights. What the
/// latent cache, the checkpoint's `PolicySpec` and the deployed runtime build, so the three use
/// one encoder.
///
/// The two differ in how a chunk's video latents come about: the pixel unshuffle
/// encodes each of the subsampled frames `t0, t0 + 4, ..., t0 + 32` on its own, the VAE encodes
/// the 33 frames `t0 ..= t0 + 32` causally into 9 latents ([`VideoEncoder::encode_clip`]). In both,
/// latent 0 is frame `t0` alone: the anchor a robot encodes from its current images
/// ([`AppearanceEncoder::encode`]).
///
/// ```
/// use saf::appearance::{AppearanceEncoder, VideoEncoder};
/// let device = burn::tensor::Device::flex();
/// let enc = VideoEncoder::build("pixel_unshuffle", 2, None, "model.video_weights", &device).unwrap();
/// assert_eq!((enc.name(), enc.channels(), enc.is_causal()), ("pixel_unshuffle", 192, false));
/// let e = VideoEncoder::build("wan_vae", 4, None, "model.video_weights", &device).unwrap_err();
/// assert!(e.to_string().contains("model.video_weights"));
/// ```
#[derive(Clone, Debug)]
pub enum VideoEncoder {
    /// [`PooledUnshuffle`] (`pixel_unshuffle`), frame by frame.
    Pooled(PooledUnshuffle),
    /// The Wan2.2 VAE (`wan_vae`), causal over a chunk's frames.
    WanVae(Box<crate::wan_vae::WanVaeEncoder>),
}

impl VideoEncoder {
    /// Names accepted by [`VideoEncoder::build`].
    pub const NAMES: [&'static str; 2] = ["pixel_unshuffle", "wan_vae"];

    /// The encoder called `name`: `pixel_unshuffle` with the average `pool` (1, 2 or 4), or
    /// `wan_vae` with `weights` (safetensors bytes of a Wan2.2 VAE state dict, named `source`
    /// in errors; `pool` does not apply).
    pub fn build(
        name: &str,
        pool: usize,
        weights: Option<&[u8]>,
        source: &str,
        device: &burn::tensor::Device,
    ) -> Result<Self, crate::wan_vae::WanVaeError> {
        use crate::wan_vae::{WanVaeEncoder, WanVaeError};
        match (name, weights) {
            ("pixel_unshuffle", _) => PooledUnshuffle::new(pool)
                .map(Self::Pooled)
                .ok_or_else(|| WanVaeError::Config(format!("{source}: video pool {pool}: expected 1, 2 or 4"))),
            ("wan_vae", Some(bytes)) => Ok(Self::WanVae(Box::new(WanVaeEncoder::load(bytes, source, device)?))),
            ("wan_vae", None) => Err(WanVaeError::Config(format!("{source}: wan_vae needs the VAE's weights"))),
            (other, _) => {
                Err(WanVaeError::Config(format!("video encoder {other:?}: expected one of {}", Self::NAMES.join(", "))))
            }
        }
    }

    /// The config name.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Pooled(_) => "pixel_unshuffle",
            Self::WanVae(_) => "wan_vae",
        }
    }

    /// True when a chunk's latents come from its whole clip of frames ([`Self::encode_clip`])
    /// rather than from each subsampled frame on its own.
    pub fn is_causal(&self) -> bool {
        matches!(self, Self::WanVae(_))
    }

    /// Frames per latent frame of the causal encoder (4 for the VAE); 1 for frame-by-frame.
    pub fn temporal_factor(&self) -> usize {
        match self {
            Self::Pooled(_) => 1,
            Self::WanVae(e) => e.config().temporal_factor(),
        }
    }

    /// Latents `[B, C, F, H / 16, W / 16]` of clips `[B, 3, T, H, W]` in `[0, 1]`: the VAE maps
    /// `T = 4 (F - 1) + 1` frames causally (frame 0 on its own); frame by frame, every frame
    /// gives its own latent (`F = T`).
    pub fn encode_clip(&self, clip: Tensor<5>) -> Result<Tensor<5>, crate::wan_vae::WanVaeError> {
        let [b, c, t, h, w] = clip.dims();
        match self {
            Self::WanVae(e) => e.encode(clip.mul_scalar(2.0).sub_scalar(1.0)),
            Self::Pooled(p) => {
                let frames = clip.swap_dims(1, 2).reshape([b * t, c, h, w]);
                let z = p.encode(frames);
                let [_, zc, zh, zw] = z.dims();
                Ok(z.reshape([b, t, zc, zh, zw]).swap_dims(1, 2))
            }
        }
    }
}

impl AppearanceEncoder for VideoEncoder {
    fn channels(&self) -> usize {
        match self {
            Self::Pooled(p) => p.channels(),
            Self::WanVae(e) => AppearanceEncoder::channels(e.as_ref()),
        }
    }

    fn factor(&self) -> usize {
        match self {
            Self::Pooled(p) => p.factor(),
            Self::WanVae(e) => AppearanceEncoder::factor(e.as_ref()),
        }
    }

    fn encode(&self, image: Tensor<4>) -> Tensor<4> {
        match self {
            Self::Pooled(p) => p.encode(image),
            Self::WanVae(e) => AppearanceEncoder::encode(e.as_ref(), image),
        }
    }
}
