//! Appearance encoders: rectified tactile image -> 48-channel grid at 16x spatial compression.

use burn::tensor::Tensor;
use burn::tensor::module::avg_pool2d;
use burn::tensor::ops::AvgPoolOptions;

/// A frozen image encoder for the appearance branch (and the video latents). Implemented by the
/// parameter-free [`PixelUnshuffleEncoder`] (the embedded default) and, later, the Wan2.2 VAE.
pub trait AppearanceEncoder {
    /// Output channels (48).
    fn channels(&self) -> usize;
    /// Spatial compression factor (16).
    fn factor(&self) -> usize;
    /// # Shapes
    /// `image`: `[B, 3, H, W]` (H, W multiples of the factor) -> `[B, channels, H / f, W / f]`.
    fn encode(&self, image: Tensor<4>) -> Tensor<4>;
}

/// SPEC 4.1 (b): a 4 x 4 average pool, then 4 x 4 space-to-depth: 3 x 16 = 48 channels at 16x.
/// Output channel `c * 16 + dy * 4 + dx` holds colour `c` of the pooled pixel at offset
/// (`dy`, `dx`) inside each 4 x 4 block of pooled pixels.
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
        let [b, c, h, w] = image.dims();
        let options = AvgPoolOptions {
            kernel_size: [4, 4],
            stride: [4, 4],
            padding: [(0, 0), (0, 0)],
            count_include_pad: true,
            ceil_mode: false,
        };
        let pooled = avg_pool2d(image, options); // [B, 3, H/4, W/4]
        let (hp, wp) = (h / 16, w / 16);
        pooled
            .reshape([b, c, hp, 4, wp, 4]) // [B, C, H/16, dy, W/16, dx]
            .permute([0, 1, 3, 5, 2, 4]) // [B, C, dy, dx, H/16, W/16]
            .reshape([b, c * 16, hp, wp])
    }
}
