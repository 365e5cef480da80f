//! The SAF networks: `E_SAF` (per-side appearance/force/flow fusion with shared weights,
//! bilateral fusion, pooling, readout to `z_tac`) and `R_tac` (MLP trunk, force/flow heads
//! through a 7 x 5 -> 35 x 20 bilinear upsampling, wrench head); widths from the paper's
//! appendix "SAF Tactile Encoder and Decoder".

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Linear, LinearConfig, PaddingConfig2d};
use burn::tensor::activation::silu;
use burn::tensor::{Device, Tensor};

use crate::appearance::AppearanceEncoder;
use crate::resize::BilinearResize;

/// Rows and columns of the tactile node grid.
pub const GRID: [usize; 2] = [35, 20];
/// The decoder's low-resolution grid before upsampling.
pub const DECODER_GRID: [usize; 2] = [7, 5];

/// Widths of the SAF encoder and reconstructor.
#[derive(Config, Debug)]
pub struct SafConfig {
    /// Appearance channels (from the appearance encoder).
    #[config(default = 48)]
    pub appearance_channels: usize,
    /// Force-branch and flow-branch channels.
    #[config(default = 32)]
    pub grid_channels: usize,
    /// Per-side fused channels.
    #[config(default = 64)]
    pub side_channels: usize,
    /// Latent width `z_tac`.
    #[config(default = 128)]
    pub latent_dim: usize,
    /// Reconstructor trunk width.
    #[config(default = 256)]
    pub trunk: usize,
    /// Channels of the decoder's 7 x 5 grid.
    #[config(default = 64)]
    pub decoder_channels: usize,
}

fn conv(c_in: usize, c_out: usize, device: &Device) -> Conv2d {
    Conv2dConfig::new([c_in, c_out], [3, 3]).with_padding(PaddingConfig2d::Same).init(device)
}

/// A two-layer 3 x 3 conv encoder of one 35 x 20 x 3 field.
#[derive(Module, Debug)]
pub struct GridEncoder {
    conv1: Conv2d,
    conv2: Conv2d,
}

impl GridEncoder {
    /// `[N, 3, 35, 20] -> [N, C, 35, 20]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        silu(self.conv2.forward(silu(self.conv1.forward(x))))
    }
}

/// `E_SAF`.
#[derive(Module, Debug)]
pub struct SafEncoder {
    force: GridEncoder,
    flow: GridEncoder,
    side_fusion: Conv2d,
    bilateral_fusion: Conv2d,
    readout1: Linear,
    readout2: Linear,
}

/// One batch of SAF inputs, channels first, side index 0 = left.
#[derive(Clone, Debug)]
pub struct SafInput {
    /// Rectified images, `[B, 2, 3, H, W]` in [0, 1].
    pub image: Tensor<5>,
    /// Normalized force fields, `[B, 2, 3, 35, 20]`.
    pub force: Tensor<5>,
    /// Normalized flow fields, `[B, 2, 3, 35, 20]`.
    pub flow: Tensor<5>,
}

impl SafConfig {
    /// The paper's widths (also `tiny`: only the tactile image shrinks).
    pub fn paper() -> Self {
        Self::new()
    }

    /// Builds `E_SAF`.
    pub fn init_encoder(&self, device: &Device) -> SafEncoder {
        let g = self.grid_channels;
        let grid = || GridEncoder { conv1: conv(3, g, device), conv2: conv(g, g, device) };
        SafEncoder {
            force: grid(),
            flow: grid(),
            side_fusion: conv(self.appearance_channels + 2 * g, self.side_channels, device),
            bilateral_fusion: conv(2 * self.side_channels, 2 * self.side_channels, device),
            readout1: LinearConfig::new(2 * self.side_channels, 2 * self.latent_dim).init(device),
            readout2: LinearConfig::new(2 * self.latent_dim, self.latent_dim).init(device),
        }
    }

    /// Builds `R_tac`.
    pub fn init_decoder(&self, device: &Device) -> SafDecoder {
        let (t, d) = (self.trunk, self.decoder_channels);
        let cells = DECODER_GRID[0] * DECODER_GRID[1];
        let head = || FieldHead {
            project: LinearConfig::new(t, d * cells).init(device),
            conv1: conv(d, d / 2, device),
            conv2: conv(d / 2, 6, device),
        };
        SafDecoder {
            trunk1: LinearConfig::new(self.latent_dim, t).init(device),
            trunk2: LinearConfig::new(t, t).init(device),
            force: head(),
            flow: head(),
            wrench: LinearConfig::new(t, 12).init(device),
        }
    }
}

impl SafEncoder {
    /// The per-side fused features before the bilateral fusion, computed with one set of
    /// weights for both sides (so swapping the sides of the input swaps these exactly).
    ///
    /// # Shapes
    /// `input.image`: `[B, 2, 3, H, W]`; fields `[B, 2, 3, 35, 20]` -> `[B, 2, 64, H/16, W/16]`.
    pub fn side_features(&self, appearance: &dyn AppearanceEncoder, input: SafInput) -> Tensor<5> {
        let [b, s, c, h, w] = input.image.dims();
        // Both sides share every weight: fold the side into the batch.
        let app = appearance.encode(input.image.reshape([b * s, c, h, w])); // [2B, 48, h', w']
        let [_, _, ha, wa] = app.dims();
        let to_grid = BilinearResize::new(GRID, [ha, wa], &app.device());
        let fold = |t: Tensor<5>| t.reshape([b * s, 3, GRID[0], GRID[1]]);
        let f = to_grid.forward(self.force.forward(fold(input.force)));
        let m = to_grid.forward(self.flow.forward(fold(input.flow)));
        let side = silu(self.side_fusion.forward(Tensor::cat(vec![app, f, m], 1))); // [2B, 64, h', w']
        let sc = side.dims()[1];
        side.reshape([b, s, sc, ha, wa])
    }

    /// # Shapes
    /// `input.image`: `[B, 2, 3, H, W]` (H, W multiples of the appearance factor); fields
    /// `[B, 2, 3, 35, 20]` -> `z_tac` `[B, 128]`.
    pub fn forward(&self, appearance: &dyn AppearanceEncoder, input: SafInput) -> Tensor<2> {
        let side = self.side_features(appearance, input);
        let [b, s, sc, ha, wa] = side.dims();
        let both = side.reshape([b, s * sc, ha, wa]); // left channels, then right
        let fused = silu(self.bilateral_fusion.forward(both));
        let pooled = fused.mean_dims(&[2, 3]).reshape([b, s * sc]);
        self.readout2.forward(silu(self.readout1.forward(pooled)))
    }
}

/// A field head: project to 64 x 7 x 5, upsample to 35 x 20, two convs to 2 sides x 3 channels.
#[derive(Module, Debug)]
pub struct FieldHead {
    project: Linear,
    conv1: Conv2d,
    conv2: Conv2d,
}

impl FieldHead {
    /// `[B, trunk] -> [B, 2, 3, 35, 20]`.
    pub fn forward(&self, h: Tensor<2>) -> Tensor<5> {
        let b = h.dims()[0];
        let out = self.conv2.forward(silu(self.linear_prefix(h))); // [B, 6, 35, 20]
        out.reshape([b, 2, 3, GRID[0], GRID[1]])
    }

    /// Everything before the first activation: projection, 7 x 5 -> 35 x 20 upsampling and the
    /// first 3 x 3 convolution, an affine map `[B, trunk] -> [B, C, 35, 20]`.
    fn linear_prefix(&self, h: Tensor<2>) -> Tensor<4> {
        let b = h.dims()[0];
        let d = self.project.forward(h);
        let c = d.dims()[1] / (DECODER_GRID[0] * DECODER_GRID[1]);
        let grid = d.reshape([b, c, DECODER_GRID[0], DECODER_GRID[1]]);
        let up = BilinearResize::new(DECODER_GRID, GRID, &grid.device()).forward(grid);
        self.conv1.forward(up)
    }

    /// The affine prefix as one matrix and bias, read off by applying it to the origin and to
    /// each unit vector of the trunk's space.
    fn fold(&self) -> FoldedHead {
        let [trunk, _] = self.project.weight.val().dims();
        let device = self.project.weight.val().device();
        let mut basis = vec![0.0f32; (trunk + 1) * trunk];
        for i in 0..trunk {
            basis[(i + 1) * trunk + i] = 1.0;
        }
        let basis = Tensor::<2>::from_data(burn::tensor::TensorData::new(basis, [trunk + 1, trunk]), &device);
        let y = self.linear_prefix(basis).detach();
        let [_, channels, h, w] = y.dims();
        let y = y.reshape([trunk + 1, channels * h * w]);
        let bias = y.clone().narrow(0, 0, 1);
        let weight = y.narrow(0, 1, trunk) - bias.clone();
        FoldedHead { weight, bias, channels, conv2: self.conv2.clone() }
    }
}

/// A field head whose affine prefix is one `[trunk, C x 35 x 20]` matrix (see [`FoldedDecoder`]).
#[derive(Clone, Debug)]
struct FoldedHead {
    weight: Tensor<2>,
    bias: Tensor<2>,
    channels: usize,
    conv2: Conv2d,
}

impl FoldedHead {
    fn forward(&self, h: Tensor<2>) -> Tensor<5> {
        let b = h.dims()[0];
        let pre = h.matmul(self.weight.clone()) + self.bias.clone();
        let pre = pre.reshape([b, self.channels, GRID[0], GRID[1]]);
        self.conv2.forward(silu(pre)).reshape([b, 2, 3, GRID[0], GRID[1]])
    }
}

/// What `R_tac` reconstructs (normalized units).
#[derive(Clone, Debug)]
pub struct SafReconstruction {
    /// `[B, 2, 3, 35, 20]`.
    pub force: Tensor<5>,
    /// `[B, 2, 3, 35, 20]`.
    pub flow: Tensor<5>,
    /// `[B, 12]`.
    pub wrench: Tensor<2>,
}

/// `R_tac`.
#[derive(Module, Debug)]
pub struct SafDecoder {
    trunk1: Linear,
    trunk2: Linear,
    force: FieldHead,
    flow: FieldHead,
    wrench: Linear,
}

impl SafDecoder {
    /// # Shapes
    /// `z`: `[B, 128]`.
    pub fn forward(&self, z: Tensor<2>) -> SafReconstruction {
        decode(&self.trunk1, &self.trunk2, &self.wrench, z, |h| self.force.forward(h), |h| self.flow.forward(h))
    }
}

/// `R_tac`'s shape, whatever form its field heads take: the two-layer SiLU trunk, then the
/// force and flow heads and the wrench readout on the trunk's features.
fn decode(
    trunk1: &Linear,
    trunk2: &Linear,
    wrench: &Linear,
    z: Tensor<2>,
    force: impl FnOnce(Tensor<2>) -> Tensor<5>,
    flow: impl FnOnce(Tensor<2>) -> Tensor<5>,
) -> SafReconstruction {
    let h = silu(trunk2.forward(silu(trunk1.forward(z))));
    SafReconstruction { force: force(h.clone()), flow: flow(h.clone()), wrench: wrench.forward(h) }
}

/// Anything that maps `z_tac` latents `[B, 128]` to SAF reconstructions: `R_tac` itself, or its
/// [`FoldedDecoder`] form for a frozen decoder.
pub trait Reconstruct: Send + Sync {
    /// `z`: `[B, 128]`.
    fn reconstruct(&self, z: Tensor<2>) -> SafReconstruction;
}

impl Reconstruct for SafDecoder {
    fn reconstruct(&self, z: Tensor<2>) -> SafReconstruction {
        self.forward(z)
    }
}

impl SafDecoder {
    /// This decoder with each field head's affine prefix (projection to 64 x 7 x 5, bilinear
    /// upsampling to 35 x 20, the first 3 x 3 convolution: all linear, before the first
    /// activation) folded into one matrix, as batch norm is folded into a convolution. The same
    /// function to float rounding, and about three times cheaper forward and backward: one
    /// `[trunk, 32 x 35 x 20]` matrix product per head in place of a 64 -> 32 channel convolution
    /// at 35 x 20. For a frozen decoder (Stage 2's consistency term): the fold is a snapshot, so
    /// later changes to the weights do not reach it, and it carries no gradient to them.
    ///
    /// ```
    /// use saf::network::{Reconstruct, SafConfig};
    /// let device = burn::tensor::Device::flex();
    /// let decoder = SafConfig::paper().init_decoder(&device);
    /// let z = burn::tensor::Tensor::<2>::ones([2, 128], &device);
    /// let a = decoder.forward(z.clone()).force;
    /// let b = decoder.fold().reconstruct(z).force;
    /// let diff: f32 = (a - b).abs().max().into_scalar();
    /// assert!(diff < 1e-4, "{diff}");
    /// ```
    pub fn fold(&self) -> FoldedDecoder {
        FoldedDecoder {
            trunk1: self.trunk1.clone(),
            trunk2: self.trunk2.clone(),
            force: self.force.fold(),
            flow: self.flow.fold(),
            wrench: self.wrench.clone(),
        }
    }
}

/// `R_tac` with its field heads' affine prefixes folded into matrices ([`SafDecoder::fold`]).
#[derive(Clone, Debug)]
pub struct FoldedDecoder {
    trunk1: Linear,
    trunk2: Linear,
    force: FoldedHead,
    flow: FoldedHead,
    wrench: Linear,
}

impl Reconstruct for FoldedDecoder {
    fn reconstruct(&self, z: Tensor<2>) -> SafReconstruction {
        decode(&self.trunk1, &self.trunk2, &self.wrench, z, |h| self.force.forward(h), |h| self.flow.forward(h))
    }
}

/// `E_SAF` and `R_tac` as one module, the unit Stage 1 trains and checkpoints (state-dict
/// names `encoder.*` and `decoder.*`).
#[derive(Module, Debug)]
pub struct SafAutoencoder {
    /// `E_SAF`.
    pub encoder: SafEncoder,
    /// `R_tac`.
    pub decoder: SafDecoder,
}

impl SafConfig {
    /// Builds `E_SAF` and `R_tac` together.
    pub fn init_autoencoder(&self, device: &Device) -> SafAutoencoder {
        SafAutoencoder { encoder: self.init_encoder(device), decoder: self.init_decoder(device) }
    }
}

impl SafAutoencoder {
    /// Encodes and reconstructs: `(z_tac [B, 128], reconstruction)`.
    pub fn forward(&self, appearance: &dyn AppearanceEncoder, input: SafInput) -> (Tensor<2>, SafReconstruction) {
        let z = self.encoder.forward(appearance, input);
        let recon = self.decoder.forward(z.clone());
        (z, recon)
    }
}
