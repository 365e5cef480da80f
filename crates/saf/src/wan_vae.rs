//! The encoder half of the Wan2.2 video VAE (the 48-channel VAE of Wan2.2-TI2V-5B): 2 x 2
//! patchify, causal 3D convolutions, four down stages (16x spatial, 4x causal temporal: a video
//! of `4n + 1` frames gives `n + 1` latent frames, frame 0 encoded on its own), one attention
//! block at the lowest resolution, a pointwise quant conv, and Wan2.2's per-channel latent
//! normalization `(mu - mean) / std`.
//!
//! The structure, the state-dict names and the formulas are those of the public Wan2.2 code
//! (`wan/modules/vae2_2.py`: `WanVAE_.encode`, `Encoder3d`, `Down_ResidualBlock`,
//! `ResidualBlock`, `Resample`, `AvgDown3D`, `AttentionBlock`, `RMS_norm`, `CausalConv3d`), checked
//! against `fixtures/wan-vae-encoder` (a width-8 build of those classes) to float32 rounding.
//!
//! Two ways to run it, which agree to rounding:
//! - [`WanVaeEncoder::encode`]: the whole sequence in one pass. Every cached causal conv of the
//!   reference equals a causal conv over the whole sequence with two leading zero frames, and
//!   the temporal downsampling is "frame 0 passes, then a stride-2 time conv".
//! - [`StreamingEncoder`]: the reference's own chunked form, frame 0 and then four frames at a
//!   time, each conv keeping the last two frames of its input (the reference's feature cache),
//!   one latent frame per call: what a controller needs to encode a camera stream as it comes.
//!
//! The weights are frozen (no training happens through this encoder), so the layers are plain
//! tensors looked up by their reference names rather than `burn` modules.
//!
//! ```
//! use burn::tensor::{Device, Tensor};
//! use saf::wan_vae::{WanVaeConfig, WanVaeEncoder};
//! let device = Device::flex();
//! let enc = WanVaeEncoder::seeded(&WanVaeConfig::with_width(8), 7, &device).unwrap();
//! // 5 frames of 32 x 48 in [-1, 1] -> 2 latent frames of 2 x 3, 48 channels.
//! let video = Tensor::<5>::zeros([1, 3, 5, 32, 48], &device);
//! assert_eq!(enc.encode(video).unwrap().dims(), [1, 48, 2, 2, 3]);
//! ```

use std::collections::BTreeMap;

use burn::tensor::activation::{silu, softmax};
use burn::tensor::module::{conv2d, conv3d};
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Device, Tensor, TensorData};
use safetensors::SafeTensors;

use crate::appearance::AppearanceEncoder;

/// Wan2.2's per-channel latent means (`Wan2_2_VAE`, 48 channels).
pub const LATENT_MEAN: [f32; 48] = [
    -0.2289, -0.0052, -0.1323, -0.2339, -0.2799, 0.0174, 0.1838, 0.1557, -0.1382, 0.0542, 0.2813, 0.0891, 0.1570,
    -0.0098, 0.0375, -0.1825, -0.2246, -0.1207, -0.0698, 0.5109, 0.2665, -0.2108, -0.2158, 0.2502, -0.2055, -0.0322,
    0.1109, 0.1567, -0.0729, 0.0899, -0.2799, -0.1230, -0.0313, -0.1649, 0.0117, 0.0723, -0.2839, -0.2083, -0.0520,
    0.3748, 0.0152, 0.1957, 0.1433, -0.2944, 0.3573, -0.0548, -0.1681, -0.0667,
];

/// Wan2.2's per-channel latent standard deviations (`Wan2_2_VAE`, 48 channels).
pub const LATENT_STD: [f32; 48] = [
    0.4765, 1.0364, 0.4514, 1.1677, 0.5313, 0.4990, 0.4818, 0.5013, 0.8158, 1.0344, 0.5894, 1.0901, 0.6885, 0.6165,
    0.8454, 0.4978, 0.5759, 0.3523, 0.7135, 0.6804, 0.5833, 1.4146, 0.8986, 0.5659, 0.7069, 0.5338, 0.4889, 0.4917,
    0.4069, 0.4999, 0.6866, 0.4093, 0.5709, 0.6065, 0.6415, 0.4944, 0.5726, 1.2042, 0.5458, 1.6887, 0.3971, 1.0600,
    0.3943, 0.5537, 0.5444, 0.4089, 0.7468, 0.7744,
];

/// The encoder's architecture (`WanVAE_`'s constructor arguments that reach the encoder).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WanVaeConfig {
    /// Base width (`dim`; Wan2.2-TI2V-5B: 160).
    pub dim: usize,
    /// Latent channels (48); the encoder's head and quant conv are `2 z_dim` wide (mean and
    /// log-variance).
    pub z_dim: usize,
    /// Width multipliers of the four stages (`[1, 2, 4, 4]`).
    pub dim_mult: Vec<usize>,
    /// Residual blocks per stage (2).
    pub num_res_blocks: usize,
    /// Which of the first stages also halve time (`[false, true, true]`).
    pub temporal_downsample: Vec<bool>,
}

impl WanVaeConfig {
    /// Wan2.2-TI2V-5B's VAE (width 160).
    pub fn wan22() -> Self {
        Self::with_width(160)
    }

    /// The same architecture at another base width (the fixture's is 8).
    pub fn with_width(dim: usize) -> Self {
        Self {
            dim,
            z_dim: 48,
            dim_mult: vec![1, 2, 4, 4],
            num_res_blocks: 2,
            temporal_downsample: vec![false, true, true],
        }
    }

    /// The channel width at each stage boundary: `dim [1, m0, m1, ...]`.
    fn dims(&self) -> Vec<usize> {
        std::iter::once(1).chain(self.dim_mult.iter().copied()).map(|m| m * self.dim).collect()
    }

    fn check(&self) -> Result<(), WanVaeError> {
        let bad = |what: &str| Err(WanVaeError::Config(what.to_string()));
        if self.dim == 0 || self.num_res_blocks == 0 {
            return bad("dim and num_res_blocks must be positive");
        }
        if self.z_dim != LATENT_MEAN.len() {
            return bad("z_dim must be 48 (Wan2.2's latent statistics are per channel of 48)");
        }
        if self.dim_mult.is_empty() || self.dim_mult.contains(&0) {
            return bad("dim_mult must be non-empty and positive");
        }
        if self.temporal_downsample.len() + 1 > self.dim_mult.len() {
            return bad("temporal_downsample names more stages than downsample");
        }
        Ok(())
    }

    /// Spatial compression of the latent grid: 2 (patchify) x 2 per downsampling stage.
    pub fn spatial_factor(&self) -> usize {
        2 << (self.dim_mult.len() - 1)
    }

    /// Temporal compression after frame 0.
    pub fn temporal_factor(&self) -> usize {
        1 << self.temporal_downsample.iter().filter(|&&t| t).count()
    }

    /// Every weight the encoder reads, with its shape, in the reference's order (`encoder.*`,
    /// then the quant conv `conv1.*`).
    pub fn weight_shapes(&self) -> Vec<(String, Vec<usize>)> {
        let mut out = Vec::new();
        let conv3 = |out: &mut Vec<(String, Vec<usize>)>, key: &str, cin: usize, cout: usize, k: [usize; 3]| {
            out.push((format!("{key}.weight"), vec![cout, cin, k[0], k[1], k[2]]));
            out.push((format!("{key}.bias"), vec![cout]));
        };
        let gamma = |out: &mut Vec<(String, Vec<usize>)>, key: &str, c: usize| {
            out.push((format!("{key}.gamma"), vec![c, 1, 1, 1]));
        };
        let res = |out: &mut Vec<(String, Vec<usize>)>, key: &str, cin: usize, cout: usize| {
            gamma(out, &format!("{key}.residual.0"), cin);
            conv3(out, &format!("{key}.residual.2"), cin, cout, [3, 3, 3]);
            gamma(out, &format!("{key}.residual.3"), cout);
            conv3(out, &format!("{key}.residual.6"), cout, cout, [3, 3, 3]);
            if cin != cout {
                conv3(out, &format!("{key}.shortcut"), cin, cout, [1, 1, 1]);
            }
        };
        let dims = self.dims();
        conv3(&mut out, "encoder.conv1", 12, dims[0], [3, 3, 3]);
        for (i, stage) in self.stages().iter().enumerate() {
            let mut cin = stage.cin;
            for j in 0..self.num_res_blocks {
                res(&mut out, &format!("encoder.downsamples.{i}.downsamples.{j}"), cin, stage.cout);
                cin = stage.cout;
            }
            let r = format!("encoder.downsamples.{i}.downsamples.{}", self.num_res_blocks);
            if stage.down_space {
                out.push((format!("{r}.resample.1.weight"), vec![stage.cout, stage.cout, 3, 3]));
                out.push((format!("{r}.resample.1.bias"), vec![stage.cout]));
            }
            if stage.down_time {
                conv3(&mut out, &format!("{r}.time_conv"), stage.cout, stage.cout, [3, 1, 1]);
            }
        }
        let top = *dims.last().expect("dims");
        res(&mut out, "encoder.middle.0", top, top);
        out.push(("encoder.middle.1.norm.gamma".into(), vec![top, 1, 1]));
        out.push(("encoder.middle.1.to_qkv.weight".into(), vec![3 * top, top, 1, 1]));
        out.push(("encoder.middle.1.to_qkv.bias".into(), vec![3 * top]));
        out.push(("encoder.middle.1.proj.weight".into(), vec![top, top, 1, 1]));
        out.push(("encoder.middle.1.proj.bias".into(), vec![top]));
        res(&mut out, "encoder.middle.2", top, top);
        gamma(&mut out, "encoder.head.0", top);
        conv3(&mut out, "encoder.head.2", top, 2 * self.z_dim, [3, 3, 3]);
        conv3(&mut out, "conv1", 2 * self.z_dim, 2 * self.z_dim, [1, 1, 1]);
        out
    }

    fn stages(&self) -> Vec<StageShape> {
        let dims = self.dims();
        let last = self.dim_mult.len() - 1;
        (0..self.dim_mult.len())
            .map(|i| {
                let down_space = i != last;
                let down_time = down_space && self.temporal_downsample.get(i).copied().unwrap_or(false);
                StageShape { cin: dims[i], cout: dims[i + 1], down_space, down_time }
            })
            .collect()
    }
}

#[derive(Clone, Copy, Debug)]
struct StageShape {
    cin: usize,
    cout: usize,
    down_space: bool,
    down_time: bool,
}

/// Why the encoder could not be built or run.
#[derive(Debug, thiserror::Error)]
pub enum WanVaeError {
    /// The weights file is not valid safetensors.
    #[error("{source_name}: not a safetensors file: {source}")]
    Format {
        /// The file.
        source_name: String,
        /// The parser's error.
        #[source]
        source: safetensors::SafeTensorError,
    },
    /// Keys or shapes do not match the architecture.
    #[error("{source_name}: weights do not match the Wan2.2 VAE encoder (width {dim}):\n  {}", problems.join("\n  "))]
    Mismatch {
        /// The file.
        source_name: String,
        /// The architecture's base width.
        dim: usize,
        /// Every missing, unexpected or mis-shaped key.
        problems: Vec<String>,
    },
    /// The configuration is not a Wan2.2 VAE encoder.
    #[error("Wan2.2 VAE config: {0}")]
    Config(String),
    /// A parity case lacks a tensor or holds one of the wrong kind.
    #[error("parity case: {0}")]
    Case(String),
    /// The input video has the wrong shape.
    #[error("Wan2.2 VAE input {dims:?}: {why}")]
    Input {
        /// The input's shape.
        dims: Vec<usize>,
        /// What is wrong with it.
        why: String,
    },
}

/// A causal 3D conv: `weight [out, in, kt, kh, kw]`, padding `(kh - 1) / 2` in space and `kt - 1`
/// frames in front (none behind), temporal stride `stride_t`.
#[derive(Clone, Debug)]
struct CausalConv {
    weight: Tensor<5>,
    bias: Tensor<1>,
    stride_t: usize,
}

impl CausalConv {
    fn kt(&self) -> usize {
        self.weight.dims()[2]
    }

    /// The conv on `x`, with `front` frames (the previous frames, or fewer) already prepended
    /// and zero frames making up the rest of the `kt - 1` causal context.
    fn apply(&self, x: Tensor<5>, context: Option<Tensor<5>>, zero_context: bool) -> Tensor<5> {
        let [_, _, _, kh, _] = self.weight.dims();
        let ctx = self.kt() - 1;
        let mut parts = Vec::new();
        let have = context.as_ref().map_or(0, |c| c.dims()[2]);
        if zero_context && ctx > have {
            let [b, c, _, h, w] = x.dims();
            parts.push(Tensor::<5>::zeros([b, c, ctx - have, h, w], &x.device()));
        }
        parts.extend(context);
        parts.push(x);
        let x = if parts.len() == 1 { parts.pop().expect("one part") } else { Tensor::cat(parts, 2) };
        let p = (kh - 1) / 2;
        conv3d(
            x,
            self.weight.clone(),
            Some(self.bias.clone()),
            ConvOptions::new([self.stride_t, 1, 1], [0, p, p], [1, 1, 1], 1),
        )
    }
}

#[derive(Clone, Debug)]
struct ResBlock {
    norm0: Tensor<1>,
    conv2: CausalConv,
    norm3: Tensor<1>,
    conv6: CausalConv,
    shortcut: Option<CausalConv>,
}

#[derive(Clone, Debug)]
struct Stage {
    blocks: Vec<ResBlock>,
    /// `resample.1`: the stride-2 3 x 3 conv of each frame, `[out, in, 3, 3]`.
    space: Option<(Tensor<4>, Tensor<1>)>,
    /// `time_conv`: the stride-2 time conv of `downsample3d`.
    time: Option<CausalConv>,
    cin: usize,
    cout: usize,
    /// AvgDown3D's factors: time, space.
    avg: (usize, usize),
}

#[derive(Clone, Debug)]
struct Attention {
    gamma: Tensor<1>,
    qkv_w: Tensor<2>,
    qkv_b: Tensor<1>,
    proj_w: Tensor<2>,
    proj_b: Tensor<1>,
}

/// The Wan2.2 VAE encoder with its weights. Input videos are `[B, 3, T, H, W]` in `[-1, 1]`
/// with `T = 4n + 1` and `H`, `W` multiples of 16.
#[derive(Clone, Debug)]
pub struct WanVaeEncoder {
    config: WanVaeConfig,
    conv1: CausalConv,
    stages: Vec<Stage>,
    middle0: ResBlock,
    attention: Attention,
    middle2: ResBlock,
    head_norm: Tensor<1>,
    head_conv: CausalConv,
    quant: CausalConv,
    mean: Tensor<1>,
    inv_std: Tensor<1>,
}

/// Every intermediate of one [`WanVaeEncoder::encode_traced`] call, named as the reference's
/// debug points (`fixtures/wan-vae-encoder/README.md`, section 5).
#[derive(Clone, Debug)]
pub struct Trace {
    /// `(name, tensor)` in order: `patchify`, `conv1`, `down0` .. `down3`, `mid_res0`,
    /// `mid_attn`, `mid_res2`, `head`, `mu`, `logvar`, `latent`.
    pub points: Vec<(&'static str, Tensor<5>)>,
}

/// Named tensors, values and shapes, as read from a checkpoint or drawn.
type Weights = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// How a layer sees the frames before the present chunk: none (the whole sequence is present,
/// zero frames in front) or the streaming cache.
enum Mode<'a> {
    Whole,
    Stream(&'a mut StreamCache),
}

/// One slot per cached layer, in call order (the reference's `feat_cache` list).
#[derive(Debug, Default)]
struct StreamCache {
    slots: Vec<Option<Tensor<5>>>,
    next: usize,
}

impl StreamCache {
    fn take(&mut self) -> (usize, Option<Tensor<5>>) {
        let i = self.next;
        self.next += 1;
        if self.slots.len() <= i {
            self.slots.resize(i + 1, None);
        }
        (i, self.slots[i].take())
    }
}

fn last_frames(x: &Tensor<5>, n: usize) -> Tensor<5> {
    let t = x.dims()[2];
    x.clone().narrow(2, t - n.min(t), n.min(t))
}

impl WanVaeEncoder {
    /// The encoder from reference-named weights (safetensors bytes of a `WanVAE_` state dict:
    /// the encoder half, or the whole VAE, whose `decoder.*` and `conv2.*` keys are skipped).
    /// Strict: every missing, unexpected or mis-shaped encoder key is named. Weights of any float
    /// dtype (f32, f16, bf16, f64) are read as f32.
    pub fn from_safetensors(
        config: &WanVaeConfig,
        bytes: &[u8],
        source_name: &str,
        device: &Device,
    ) -> Result<Self, WanVaeError> {
        config.check()?;
        let st = SafeTensors::deserialize(bytes)
            .map_err(|source| WanVaeError::Format { source_name: source_name.into(), source })?;
        let mut problems = Vec::new();
        let mut refused = std::collections::BTreeSet::new();
        let mut weights = Weights::new();
        let expected: BTreeMap<String, Vec<usize>> = config.weight_shapes().into_iter().collect();
        for (name, view) in st.tensors() {
            let decoder_side = name.starts_with("decoder.") || name.starts_with("conv2.");
            let Some(shape) = expected.get(&name) else {
                if !decoder_side {
                    problems.push(format!("unexpected {name} {:?}", view.shape()));
                }
                continue;
            };
            if view.shape() != shape.as_slice() {
                problems.push(format!("{name}: shape {:?}, expected {shape:?}", view.shape()));
                refused.insert(name);
                continue;
            }
            match tensor_values::float_values(view.dtype(), view.data()) {
                Some(v) => {
                    weights.insert(name, (shape.clone(), v));
                }
                None => {
                    problems.push(format!("{name}: dtype {:?} is not a float type", view.dtype()));
                    refused.insert(name);
                }
            }
        }
        for (k, shape) in &expected {
            if !weights.contains_key(k) && !refused.contains(k) {
                problems.push(format!("missing {k} {shape:?}"));
            }
        }
        if !problems.is_empty() {
            return Err(WanVaeError::Mismatch { source_name: source_name.into(), dim: config.dim, problems });
        }
        Ok(Self::build(config, &weights, device))
    }

    /// [`Self::from_safetensors`] at the width the file has (`encoder.conv1.weight`'s output
    /// channels: 160 for Wan2.2's VAE, 8 for the fixture), the rest of the architecture
    /// Wan2.2's.
    pub fn load(bytes: &[u8], source_name: &str, device: &Device) -> Result<Self, WanVaeError> {
        let st = SafeTensors::deserialize(bytes)
            .map_err(|source| WanVaeError::Format { source_name: source_name.into(), source })?;
        let dim = st.tensor("encoder.conv1.weight").map(|t| t.shape()[0]).map_err(|_| WanVaeError::Mismatch {
            source_name: source_name.into(),
            dim: 0,
            problems: vec!["missing encoder.conv1.weight (the width is read from it)".into()],
        })?;
        Self::from_safetensors(&WanVaeConfig::with_width(dim), bytes, source_name, device)
    }

    /// An encoder with seeded random weights (N(0, 0.05^2), norm gains 1 + N(0, 0.05^2)): for
    /// tests and benchmarks where no checkpoint can be downloaded. Not a useful encoder.
    pub fn seeded(config: &WanVaeConfig, seed: u64, device: &Device) -> Result<Self, WanVaeError> {
        config.check()?;
        let mut state = seed ^ 0x9e37_79b9_7f4a_7c15;
        let mut normal = move || {
            // Box-Muller on a splitmix64 stream.
            let mut next = || {
                state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
                let mut z = state;
                z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
                z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
                ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
            };
            let (u, v) = (next().max(1e-300), next());
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        };
        let weights: Weights = config
            .weight_shapes()
            .into_iter()
            .map(|(k, shape)| {
                let n = shape.iter().product();
                let offset = if k.ends_with(".gamma") { 1.0 } else { 0.0 };
                let v = (0..n).map(|_| (offset + 0.05 * normal()) as f32).collect();
                (k, (shape, v))
            })
            .collect();
        Ok(Self::build(config, &weights, device))
    }

    /// The encoder's weights under their reference names (what [`Self::from_safetensors`]
    /// reads), as `(name, shape, values)`.
    pub fn weight_shapes(&self) -> Vec<(String, Vec<usize>)> {
        self.config.weight_shapes()
    }

    fn build(config: &WanVaeConfig, w: &Weights, device: &Device) -> Self {
        let t1 = |k: &str| -> Tensor<1> {
            let (_, v) = &w[k];
            Tensor::from_data(TensorData::new(v.clone(), [v.len()]), device)
        };
        let t5 = |k: &str| -> Tensor<5> {
            let (s, v) = &w[k];
            Tensor::from_data(TensorData::new(v.clone(), [s[0], s[1], s[2], s[3], s[4]]), device)
        };
        let t4 = |k: &str| -> Tensor<4> {
            let (s, v) = &w[k];
            Tensor::from_data(TensorData::new(v.clone(), [s[0], s[1], s[2], s[3]]), device)
        };
        let conv = |k: &str, stride_t: usize| CausalConv {
            weight: t5(&format!("{k}.weight")),
            bias: t1(&format!("{k}.bias")),
            stride_t,
        };
        let res = |k: &str, cin: usize, cout: usize| ResBlock {
            norm0: t1(&format!("{k}.residual.0.gamma")),
            conv2: conv(&format!("{k}.residual.2"), 1),
            norm3: t1(&format!("{k}.residual.3.gamma")),
            conv6: conv(&format!("{k}.residual.6"), 1),
            shortcut: (cin != cout).then(|| conv(&format!("{k}.shortcut"), 1)),
        };
        let stages = config
            .stages()
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let mut cin = s.cin;
                let blocks = (0..config.num_res_blocks)
                    .map(|j| {
                        let b = res(&format!("encoder.downsamples.{i}.downsamples.{j}"), cin, s.cout);
                        cin = s.cout;
                        b
                    })
                    .collect();
                let r = format!("encoder.downsamples.{i}.downsamples.{}", config.num_res_blocks);
                Stage {
                    blocks,
                    space: s
                        .down_space
                        .then(|| (t4(&format!("{r}.resample.1.weight")), t1(&format!("{r}.resample.1.bias")))),
                    time: s.down_time.then(|| conv(&format!("{r}.time_conv"), 2)),
                    cin: s.cin,
                    cout: s.cout,
                    avg: (if s.down_time { 2 } else { 1 }, if s.down_space { 2 } else { 1 }),
                }
            })
            .collect();
        let top = *config.dims().last().expect("dims");
        let pointwise = |k: &str| -> Tensor<2> {
            let (s, v) = &w[k];
            Tensor::from_data(TensorData::new(v.clone(), [s[0], s[1]]), device)
        };
        // `check` holds `z_dim` to the 48 channels these statistics describe.
        let mean = LATENT_MEAN.to_vec();
        let inv_std: Vec<f32> = LATENT_STD.iter().map(|s| 1.0 / s).collect();
        Self {
            config: config.clone(),
            conv1: conv("encoder.conv1", 1),
            stages,
            middle0: res("encoder.middle.0", top, top),
            attention: Attention {
                gamma: t1("encoder.middle.1.norm.gamma"),
                qkv_w: pointwise("encoder.middle.1.to_qkv.weight"),
                qkv_b: t1("encoder.middle.1.to_qkv.bias"),
                proj_w: pointwise("encoder.middle.1.proj.weight"),
                proj_b: t1("encoder.middle.1.proj.bias"),
            },
            middle2: res("encoder.middle.2", top, top),
            head_norm: t1("encoder.head.0.gamma"),
            head_conv: conv("encoder.head.2", 1),
            quant: conv("conv1", 1),
            mean: Tensor::from_data(TensorData::new(mean, [config.z_dim]), device),
            inv_std: Tensor::from_data(TensorData::new(inv_std, [config.z_dim]), device),
        }
    }

    /// The architecture.
    pub fn config(&self) -> &WanVaeConfig {
        &self.config
    }

    fn check_input(&self, dims: [usize; 5], streaming: Option<bool>) -> Result<(), WanVaeError> {
        let [_, c, t, h, w] = dims;
        let f = self.config.spatial_factor();
        let tf = self.config.temporal_factor();
        let bad = |why: String| Err(WanVaeError::Input { dims: dims.to_vec(), why });
        if c != 3 {
            return bad(format!("expected 3 colour channels, got {c}"));
        }
        if h == 0 || w == 0 || h % f != 0 || w % f != 0 {
            return bad(format!("height and width must be positive multiples of {f}"));
        }
        match streaming {
            None if t == 0 || (t - 1) % tf != 0 => bad(format!("expected {tf} n + 1 frames")),
            Some(true) if t != 1 => bad("the first chunk is frame 0 alone".into()),
            Some(false) if t != tf => bad(format!("every chunk after the first holds {tf} frames")),
            _ => Ok(()),
        }
    }

    /// Latents `[B, z_dim, n + 1, H / 16, W / 16]` of a video `[B, 3, 4n + 1, H, W]` in
    /// `[-1, 1]`, normalized as Wan2.2 does (`(mu - mean) / std`), in one pass.
    pub fn encode(&self, video: Tensor<5>) -> Result<Tensor<5>, WanVaeError> {
        self.check_input(video.dims(), None)?;
        let head = self.encoder(patchify(video), &mut Mode::Whole, &mut |_, _| {});
        Ok(self.normalize(self.quant_mu(head).0))
    }

    /// [`Self::encode`] keeping every intermediate (the reference's debug points), plus the
    /// un-normalized `mu` and the discarded `logvar`.
    pub fn encode_traced(&self, video: Tensor<5>) -> Result<Trace, WanVaeError> {
        self.check_input(video.dims(), None)?;
        let mut points = Vec::new();
        let p = patchify(video);
        points.push(("patchify", p.clone()));
        let head = self.encoder(p, &mut Mode::Whole, &mut |name, t| points.push((name, t.clone())));
        points.push(("head", head.clone()));
        let (mu, logvar) = self.quant_mu(head);
        points.push(("mu", mu.clone()));
        points.push(("logvar", logvar));
        points.push(("latent", self.normalize(mu)));
        Ok(Trace { points })
    }

    /// A streaming encoder over this one's weights.
    pub fn streaming(&self) -> StreamingEncoder<'_> {
        StreamingEncoder { encoder: self, cache: StreamCache::default(), frames: 0 }
    }

    fn quant_mu(&self, head: Tensor<5>) -> (Tensor<5>, Tensor<5>) {
        let out = self.quant.apply(head, None, false);
        let z = self.config.z_dim;
        (out.clone().narrow(1, 0, z), out.narrow(1, z, z))
    }

    fn normalize(&self, mu: Tensor<5>) -> Tensor<5> {
        let z = self.config.z_dim;
        (mu - self.mean.clone().reshape([1, z, 1, 1, 1])) * self.inv_std.clone().reshape([1, z, 1, 1, 1])
    }

    /// `Encoder3d` on patchified frames (the whole sequence, or one chunk with the cache), up to
    /// the head's output (before the quant conv). `trace` sees each stage's output.
    fn encoder(&self, x: Tensor<5>, mode: &mut Mode<'_>, trace: &mut dyn FnMut(&'static str, &Tensor<5>)) -> Tensor<5> {
        let mut x = causal(&self.conv1, x, mode);
        trace("conv1", &x);
        const DOWN: [&str; 4] = ["down0", "down1", "down2", "down3"];
        for (i, stage) in self.stages.iter().enumerate() {
            let input = x.clone();
            for b in &stage.blocks {
                x = residual(b, x, mode);
            }
            if let Some((w, bias)) = &stage.space {
                x = downsample_space(x, w, bias);
            }
            if let Some(time) = &stage.time {
                x = downsample_time(time, x, mode);
            }
            x = x + avg_down(input, stage.cin, stage.cout, stage.avg.0, stage.avg.1);
            if let Some(name) = DOWN.get(i) {
                trace(name, &x);
            }
        }
        x = residual(&self.middle0, x, mode);
        trace("mid_res0", &x);
        x = attention(&self.attention, x);
        trace("mid_attn", &x);
        x = residual(&self.middle2, x, mode);
        trace("mid_res2", &x);
        causal(&self.head_conv, silu(rms_norm(x, &self.head_norm)), mode)
    }
}

/// The reference's chunked encoder: frame 0 first, then 4 frames per call, each call giving one
/// latent frame; the causal convs keep the last two frames of their inputs between calls.
/// After `1 + n` calls the concatenated latents equal [`WanVaeEncoder::encode`] of the same
/// `4n + 1` frames to rounding.
#[derive(Debug)]
pub struct StreamingEncoder<'a> {
    encoder: &'a WanVaeEncoder,
    cache: StreamCache,
    frames: usize,
}

impl StreamingEncoder<'_> {
    /// The next latent frame `[B, z_dim, 1, H / 16, W / 16]` (normalized) from the next chunk
    /// `[B, 3, t, H, W]`: `t = 1` on the first call, 4 on every later one.
    pub fn push(&mut self, chunk: Tensor<5>) -> Result<Tensor<5>, WanVaeError> {
        self.encoder.check_input(chunk.dims(), Some(self.frames == 0))?;
        self.frames += chunk.dims()[2];
        self.cache.next = 0;
        let head = self.encoder.encoder(patchify(chunk), &mut Mode::Stream(&mut self.cache), &mut |_, _| {});
        Ok(self.encoder.normalize(self.encoder.quant_mu(head).0))
    }

    /// Frames encoded so far.
    pub fn frames(&self) -> usize {
        self.frames
    }
}

/// The image path (a video of one frame) as an appearance encoder: `[B, 3, H, W]` in `[0, 1]`
/// (the project's image convention, mapped to Wan2.2's `[-1, 1]`) -> `[B, 48, H / 16, W / 16]`.
///
/// # Panics
/// On a size the encoder cannot compress (not 3 channels, or a side that is not a multiple of
/// 16): callers check sizes at their boundary, as for every [`AppearanceEncoder`].
impl AppearanceEncoder for WanVaeEncoder {
    fn channels(&self) -> usize {
        self.config.z_dim
    }

    fn factor(&self) -> usize {
        self.config.spatial_factor()
    }

    fn encode(&self, image: Tensor<4>) -> Tensor<4> {
        let [b, c, h, w] = image.dims();
        let video = image.mul_scalar(2.0).sub_scalar(1.0).reshape([b, c, 1, h, w]);
        let z = WanVaeEncoder::encode(self, video).unwrap_or_else(|e| panic!("{e}"));
        let [_, zc, _, zh, zw] = z.dims();
        z.reshape([b, zc, zh, zw])
    }
}

/// 2 x 2 space-to-depth: channel `4c + 2r + q` holds colour `c` at row offset `q`, column offset
/// `r` (the column offset is the slower index, as the reference's rearrange writes it).
fn patchify(x: Tensor<5>) -> Tensor<5> {
    let [b, c, t, h, w] = x.dims();
    x.reshape([b * c * t, h / 2, 2, w / 2, 2]) // [(b c t), i, q, j, r]
        .permute([0, 4, 2, 1, 3]) // [(b c t), r, q, i, j]
        .reshape([b, c, t, 4, h / 2, w / 2])
        .permute([0, 1, 3, 2, 4, 5]) // [b, c, (r q), t, i, j]
        .reshape([b, 4 * c, t, h / 2, w / 2])
}

/// A causal conv: over the whole sequence with zero frames in front, or on one chunk after the
/// cached frames (the reference's `CausalConv3d` with `feat_cache`).
fn causal(conv: &CausalConv, x: Tensor<5>, mode: &mut Mode<'_>) -> Tensor<5> {
    if conv.kt() == 1 {
        return conv.apply(x, None, false);
    }
    match mode {
        Mode::Whole => conv.apply(x, None, true),
        Mode::Stream(cache) => {
            let (slot, prev) = cache.take();
            let keep = conv.kt() - 1;
            let joined = match &prev {
                Some(p) => Tensor::cat(vec![p.clone(), x.clone()], 2),
                None => x.clone(),
            };
            cache.slots[slot] = Some(last_frames(&joined, keep));
            conv.apply(x, prev, true)
        }
    }
}

/// `F.normalize(x, dim=1) * sqrt(C) * gamma`: unit L2 norm over the channels at each position.
fn rms_norm(x: Tensor<5>, gamma: &Tensor<1>) -> Tensor<5> {
    let c = x.dims()[1];
    let norm = (x.clone() * x.clone()).sum_dim(1).sqrt().clamp_min(1e-12);
    (x / norm).mul_scalar((c as f64).sqrt()) * gamma.clone().reshape([1, c, 1, 1, 1])
}

fn residual(b: &ResBlock, x: Tensor<5>, mode: &mut Mode<'_>) -> Tensor<5> {
    let h = match &b.shortcut {
        Some(s) => s.apply(x.clone(), None, false),
        None => x.clone(),
    };
    let r = causal(&b.conv2, silu(rms_norm(x, &b.norm0)), mode);
    let r = causal(&b.conv6, silu(rms_norm(r, &b.norm3)), mode);
    r + h
}

/// `Resample`'s spatial part: each frame padded by one on the right and bottom, then a 3 x 3
/// conv of stride 2.
fn downsample_space(x: Tensor<5>, w: &Tensor<4>, bias: &Tensor<1>) -> Tensor<5> {
    let [b, c, t, h, wd] = x.dims();
    let frames = x.permute([0, 2, 1, 3, 4]).reshape([b * t, c, h, wd]);
    let options = ConvOptions { stride: [2, 2], padding: [(0, 1), (0, 1)], dilation: [1, 1], groups: 1 };
    let y = conv2d(frames, w.clone(), Some(bias.clone()), options);
    let [_, co, ho, wo] = y.dims();
    y.reshape([b, t, co, ho, wo]).permute([0, 2, 1, 3, 4])
}

/// `downsample3d`'s time conv: the first frame of the sequence passes; every later output is the
/// stride-2 conv over (previous frame, two new frames).
fn downsample_time(conv: &CausalConv, x: Tensor<5>, mode: &mut Mode<'_>) -> Tensor<5> {
    match mode {
        Mode::Whole => {
            let t = x.dims()[2];
            let first = x.clone().narrow(2, 0, 1);
            if t == 1 {
                return first;
            }
            Tensor::cat(vec![first, conv.apply(x, None, false)], 2)
        }
        Mode::Stream(cache) => {
            let (slot, prev) = cache.take();
            cache.slots[slot] = Some(last_frames(&x, 1));
            match prev {
                None => x,
                Some(p) => conv.apply(x, Some(last_frames(&p, 1)), false),
            }
        }
    }
}

/// `AvgDown3D(cin, cout, ft, fs)`: time padded in front to a multiple of `ft`, every `ft x fs x
/// fs` block moved into the channels (index `c ft fs^2 + a fs^2 + p fs + s`), then each run of
/// `cin ft fs^2 / cout` consecutive channels averaged.
fn avg_down(x: Tensor<5>, cin: usize, cout: usize, ft: usize, fs: usize) -> Tensor<5> {
    if ft == 1 && fs == 1 && cin == cout {
        return x;
    }
    let [b, c, t, h, w] = x.dims();
    let pad = (ft - t % ft) % ft;
    let x = if pad > 0 { Tensor::cat(vec![Tensor::<5>::zeros([b, c, pad, h, w], &x.device()), x], 2) } else { x };
    let t = t + pad;
    let (tt, hh, ww) = (t / ft, h / fs, w / fs);
    // [B, C, T', ft, H', fs, W', fs] as two steps of rank 6 (time, then space).
    let x = x
        .reshape([b * c, tt, ft, h, w])
        .permute([0, 2, 1, 3, 4]) // [(B C), ft, T', H, W]
        .reshape([b * c * ft * tt, hh, fs, ww, fs])
        .permute([0, 2, 4, 1, 3]) // [(B C ft T'), p, s, H', W']
        .reshape([b * c, ft, tt, fs * fs, hh * ww])
        .permute([0, 1, 3, 2, 4]) // [(B C), ft, (p s), T', (H' W')]
        .reshape([b, c * ft * fs * fs, tt, hh, ww]);
    let g = c * ft * fs * fs / cout;
    x.reshape([b * cout, g, tt * hh * ww]).mean_dim(1).reshape([b, cout, tt, hh, ww])
}

/// The middle attention block: per frame, RMS norm, pointwise q/k/v, one head over the H W
/// positions, softmax(q k^T / sqrt(C)) v, pointwise projection, plus the input.
fn attention(a: &Attention, x: Tensor<5>) -> Tensor<5> {
    let [b, c, t, h, w] = x.dims();
    let n = h * w;
    let normed = rms_norm(x.clone(), &a.gamma);
    let tokens = normed.permute([0, 2, 3, 4, 1]).reshape([b * t * n, c]); // [(B T HW), C]
    let qkv =
        (tokens.matmul(a.qkv_w.clone().transpose()) + a.qkv_b.clone().reshape([1, 3 * c])).reshape([b * t, n, 3 * c]);
    let q = qkv.clone().narrow(2, 0, c);
    let k = qkv.clone().narrow(2, c, c);
    let v = qkv.narrow(2, 2 * c, c);
    let scores = q.matmul(k.transpose()).div_scalar((c as f64).sqrt());
    let y = softmax(scores, 2).matmul(v).reshape([b * t * n, c]);
    let y = y.matmul(a.proj_w.clone().transpose()) + a.proj_b.clone().reshape([1, c]);
    let y = y.reshape([b, t, h, w, c]).permute([0, 4, 1, 2, 3]);
    y + x
}

/// One output of the parity fixture recomputed and compared.
#[derive(Clone, Debug, PartialEq)]
pub struct FixtureDiff {
    /// The case's key (`video_latent`, `dbg_video9_down1`, ...; `video9_streamed_latent` for
    /// the streaming encoder's latents against the reference's).
    pub name: String,
    /// Largest absolute difference from the reference.
    pub max_abs: f64,
}

/// The fixture's tolerance on every compared tensor (float32 against a float64 reference).
pub const FIXTURE_TOLERANCE: f64 = 1e-4;

/// Every output of the Wan2.2 VAE parity fixture (`fixtures/wan-vae-encoder`: `weights` and
/// `case` are its two safetensors files) recomputed at width 8: for the cases `video`, `image`
/// and `video9`, each debug point, `mu`, `logvar` and the latent, then `video9` through the
/// streaming encoder.
pub fn compare_fixture(weights: &[u8], case: &[u8], device: &Device) -> Result<Vec<FixtureDiff>, WanVaeError> {
    let enc = WanVaeEncoder::from_safetensors(&WanVaeConfig::with_width(8), weights, "weights", device)?;
    let st =
        SafeTensors::deserialize(case).map_err(|source| WanVaeError::Format { source_name: "case".into(), source })?;
    let get = |k: &str| -> Result<(Vec<usize>, Vec<f32>), WanVaeError> {
        let v = st.tensor(k).map_err(|e| WanVaeError::Case(format!("{k}: {e}")))?;
        let data = tensor_values::float_values(v.dtype(), v.data())
            .ok_or_else(|| WanVaeError::Case(format!("{k}: not a float tensor")))?;
        Ok((v.shape().to_vec(), data))
    };
    let input = |k: &str| -> Result<Tensor<5>, WanVaeError> {
        let (s, v) = get(k)?;
        let dims: [usize; 5] =
            s.clone().try_into().map_err(|_| WanVaeError::Case(format!("{k}: shape {s:?} is not 5-D")))?;
        Ok(Tensor::from_data(TensorData::new(v, dims), device))
    };
    let compare = |name: String, t: Tensor<5>| -> Result<FixtureDiff, WanVaeError> {
        let (shape, reference) = get(&name)?;
        if t.dims().as_slice() != shape.as_slice() {
            return Err(WanVaeError::Case(format!("{name}: computed {:?}, stored {shape:?}", t.dims())));
        }
        let ours = t
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .map_err(|e| WanVaeError::Case(format!("{name}: {e:?}")))?;
        let max_abs = ours.iter().zip(&reference).map(|(a, b)| f64::from((a - b).abs())).fold(0.0, f64::max);
        Ok(FixtureDiff { name, max_abs })
    };
    let mut out = Vec::new();
    for case in ["video", "image", "video9"] {
        for (point, t) in enc.encode_traced(input(&format!("{case}_in"))?)?.points {
            let key = match point {
                "mu" | "logvar" | "latent" => format!("{case}_{point}"),
                other => format!("dbg_{case}_{other}"),
            };
            out.push(compare(key, t)?);
        }
    }
    let video = input("video9_in")?;
    let t = video.dims()[2];
    let mut stream = enc.streaming();
    let mut latents = vec![stream.push(video.clone().narrow(2, 0, 1))?];
    for k in 0..(t - 1) / 4 {
        latents.push(stream.push(video.clone().narrow(2, 1 + 4 * k, 4))?);
    }
    let streamed = compare("video9_latent".into(), Tensor::cat(latents, 2))?;
    out.push(FixtureDiff { name: "video9_streamed_latent".into(), ..streamed });
    Ok(out)
}
