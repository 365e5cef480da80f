//! Building blocks shared by the experts: timestep features and embeddings, text embedding,
//! norms, tanh-GELU, modulation, FFN, and the interleaved rotary embedding.

use burn::module::{Module, Param};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::{sigmoid, silu};
use burn::tensor::{DType, Device, Distribution, FloatDType, Tensor, TensorData};

/// `tanh`-approximated GELU, `0.5 x (1 + tanh(sqrt(2/pi) (x + 0.044715 x^3)))`, written as the
/// identical `x * sigmoid(2 sqrt(2/pi) (x + 0.044715 x^3))` (a few fused ops instead of burn's
/// scalar `powf`/`tanh` chain).
pub fn gelu_tanh<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    const K: f64 = 1.595_769_121_605_730_7; // 2 * sqrt(2 / pi)
    // K (x + 0.044715 x^3) = x (K + 0.044715 K x^2): a square instead of `powi`, whose flex
    // kernel is a scalar `powf` per element.
    let inner = x.clone() * x.clone().square().mul_scalar(0.044715 * K).add_scalar(K);
    x * sigmoid(inner)
}

/// `layer(x)` with every leading dim folded into the rows: one `[rows, in] @ [in, out]` matmul,
/// whose backward is two plain matmuls. burn's `Linear::forward` broadcasts the weight over the
/// batch instead, so its weight gradient is a batched matmul plus a sum over the batch.
pub fn dense<const D: usize>(layer: &Linear, x: Tensor<D>) -> Tensor<D> {
    let mut dims = x.dims();
    let d_in = dims[D - 1];
    let rows = dims[..D - 1].iter().product();
    let w = layer.weight.val();
    dims[D - 1] = w.dims()[1];
    let mut y = x.reshape([rows, d_in]).matmul(w);
    if let Some(b) = &layer.bias {
        y = y + b.val().unsqueeze::<2>();
    }
    y.reshape(dims)
}

/// `x` in `dtype`, unchanged (no op recorded) when it already is.
pub fn cast_to<const D: usize>(x: Tensor<D>, dtype: DType) -> Tensor<D> {
    if x.dtype() == dtype { x } else { x.cast(FloatDType::from(dtype)) }
}

/// LayerNorm without affine parameters over the last dim.
pub fn layer_norm<const D: usize>(x: Tensor<D>, eps: f64) -> Tensor<D> {
    let mean = x.clone().mean_dim(D - 1);
    let centered = x - mean;
    let var = centered.clone().square().mean_dim(D - 1);
    centered * var.add_scalar(eps).sqrt().recip()
}

/// `x * (1 + scale) + shift`.
pub fn modulate<const D: usize>(x: Tensor<D>, shift: Tensor<D>, scale: Tensor<D>) -> Tensor<D> {
    x * scale.add_scalar(1.0) + shift
}

/// Sinusoidal timestep features `[cos(t w_k), sin(t w_k)]`, `w_k = 10000^(-k / (dim/2))`,
/// cosines first, computed in f64 on the host (FastWAM), `[N, dim]` for `N` timesteps on the
/// raw 0..1000 scale.
pub fn sinusoid(ts: &[f64], dim: usize, device: &Device) -> Tensor<2> {
    let half = dim / 2;
    let mut out = Vec::with_capacity(ts.len() * dim);
    for &t in ts {
        let freqs: Vec<f64> = (0..half).map(|k| t * 10000f64.powf(-(k as f64) / half as f64)).collect();
        out.extend(freqs.iter().map(|a| a.cos() as f32));
        out.extend(freqs.iter().map(|a| a.sin() as f32));
    }
    Tensor::from_data(TensorData::new(out, [ts.len(), dim]), device)
}

/// RMSNorm with a learned gain, `y = x rsqrt(mean(x^2) + eps) g`, over the last dim.
#[derive(Module, Debug)]
pub struct RmsNorm {
    /// Gain `g`.
    pub weight: Param<Tensor<1>>,
}

impl RmsNorm {
    /// Gain ones.
    pub fn new(dim: usize, device: &Device) -> Self {
        Self { weight: Param::from_tensor(Tensor::ones([dim], device)) }
    }

    /// Normalizes over the last dim.
    pub fn forward<const D: usize>(&self, x: Tensor<D>, eps: f64) -> Tensor<D> {
        let rms = x.clone().square().mean_dim(D - 1).add_scalar(eps).sqrt().recip();
        let g = self.weight.val().unsqueeze::<D>();
        x * rms * g
    }
}

/// A two-layer MLP `fc2(act(fc0(x)))` (FastWAM's `nn.Sequential(Linear, act, Linear)`, keys
/// `.0` and `.2`).
#[derive(Module, Debug)]
pub struct Mlp2 {
    /// First layer (`.0`).
    pub fc0: Linear,
    /// Second layer (`.2`).
    pub fc2: Linear,
}

impl Mlp2 {
    /// `d_in -> d_mid -> d_out`.
    pub fn new(d_in: usize, d_mid: usize, d_out: usize, device: &Device) -> Self {
        Self { fc0: LinearConfig::new(d_in, d_mid).init(device), fc2: LinearConfig::new(d_mid, d_out).init(device) }
    }

    /// With tanh-GELU in between (text embedding, FFN).
    pub fn forward_gelu<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        dense(&self.fc2, gelu_tanh(dense(&self.fc0, x)))
    }

    /// With SiLU in between (timestep embedding, history modulation).
    pub fn forward_silu<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        dense(&self.fc2, silu(dense(&self.fc0, x)))
    }
}

/// A parameter tensor drawn from `N(0, std^2)`.
pub fn normal_param<const D: usize>(shape: [usize; D], std: f64, device: &Device) -> Param<Tensor<D>> {
    Param::from_tensor(Tensor::random(shape, Distribution::Normal(0.0, std), device))
}

/// Per-token rotation tables for interleaved RoPE: `cos` repeated over each pair and `sin`
/// with the pair's sign folded in (`-sin` on the even dim, `+sin` on the odd one), both
/// `[S, head_dim]`, so that `rope(x) = x * cos + swap_pairs(x) * sin`.
#[derive(Clone, Debug)]
pub struct RopeTables {
    /// `[S, head_dim]`.
    pub cos: Tensor<2>,
    /// `[S, head_dim]`.
    pub sin: Tensor<2>,
}

impl RopeTables {
    /// From per-token angles `[S][head_dim / 2]` (radians).
    pub fn from_angles(angles: &[Vec<f64>], head_dim: usize, device: &Device) -> Self {
        let s = angles.len();
        let (mut cos, mut sin) = (Vec::with_capacity(s * head_dim), Vec::with_capacity(s * head_dim));
        for a in angles {
            for &th in a {
                let (c, si) = (th.cos() as f32, th.sin() as f32);
                cos.extend([c, c]);
                sin.extend([-si, si]);
            }
        }
        Self {
            cos: Tensor::from_data(TensorData::new(cos, [s, head_dim]), device),
            sin: Tensor::from_data(TensorData::new(sin, [s, head_dim]), device),
        }
    }

    /// 1-D positions `0..len` over the full head_dim: `theta_j = p 10000^(-2j / d)`.
    pub fn positions_1d(len: usize, head_dim: usize, device: &Device) -> Self {
        let angles: Vec<Vec<f64>> = (0..len).map(|p| axis_angles(p as f64, head_dim)).collect();
        Self::from_angles(&angles, head_dim, device)
    }

    /// 3-D video positions over a `frames x rows x cols` token grid in (f, h, w) order, the
    /// head_dim split `[df, dh, dw]` real dims among frame, row and column.
    pub fn video_3d(grid: [usize; 3], split: [usize; 3], device: &Device) -> Self {
        let mut angles = Vec::with_capacity(grid.iter().product());
        for f in 0..grid[0] {
            for h in 0..grid[1] {
                for w in 0..grid[2] {
                    let mut a = axis_angles(f as f64, split[0]);
                    a.extend(axis_angles(h as f64, split[1]));
                    a.extend(axis_angles(w as f64, split[2]));
                    angles.push(a);
                }
            }
        }
        Self::from_angles(&angles, split.iter().sum(), device)
    }

    /// The tables in `dtype` (the model's compute precision).
    pub fn cast(self, dtype: DType) -> Self {
        Self { cos: cast_to(self.cos, dtype), sin: cast_to(self.sin, dtype) }
    }

    /// Rows `range` of the tables.
    pub fn slice(&self, start: usize, len: usize) -> Self {
        Self { cos: self.cos.clone().narrow(0, start, len), sin: self.sin.clone().narrow(0, start, len) }
    }

    /// Rotates `x` `[B, H, S, head_dim]`.
    pub fn apply(&self, x: Tensor<4>) -> Tensor<4> {
        let [b, h, s, d] = x.dims();
        let swapped = x.clone().reshape([b, h, s, d / 2, 2]).flip([4]).reshape([b, h, s, d]);
        x * self.cos.clone().unsqueeze::<4>() + swapped * self.sin.clone().unsqueeze::<4>()
    }
}

/// `p * 10000^(-2j / dim)` for `j < dim / 2`.
fn axis_angles(p: f64, dim: usize) -> Vec<f64> {
    (0..dim / 2).map(|j| p * 10000f64.powf(-2.0 * j as f64 / dim as f64)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gelu_matches_the_tanh_formula() {
        let device = Device::flex();
        let xs: Vec<f32> = (-40..=40).map(|i| i as f32 * 0.15).collect();
        let y: Vec<f32> = gelu_tanh(Tensor::<1>::from_floats(xs.as_slice(), &device)).into_data().try_to_vec().unwrap();
        for (x, y) in xs.iter().zip(y) {
            let x = f64::from(*x);
            let want = 0.5 * x * (1.0 + ((2.0 / std::f64::consts::PI).sqrt() * (x + 0.044715 * x.powi(3))).tanh());
            assert!((want - f64::from(y)).abs() < 1e-6, "{x}: {want} vs {y}");
        }
    }

    #[test]
    fn rope_rotates_interleaved_pairs() {
        let device = Device::flex();
        let t = RopeTables::positions_1d(3, 4, &device);
        // x = (1, 0, 0, 1) at position 2: pair 0 rotates by 2 rad, pair 1 by 2 * 10000^-0.5.
        let x = Tensor::<4>::from_data(TensorData::new(vec![1f32, 0., 0., 1.], [1, 1, 1, 4]), &device);
        let y: Vec<f32> = t.slice(2, 1).apply(x).into_data().try_to_vec().unwrap();
        let (a, b) = (2.0f64, 2.0f64 * 0.01);
        let want = [a.cos(), a.sin(), -b.sin(), b.cos()];
        for (g, w) in y.iter().zip(want) {
            assert!((f64::from(*g) - w).abs() < 1e-6, "{y:?} vs {want:?}");
        }
    }

    #[test]
    fn sinusoid_is_cos_first() {
        let device = Device::flex();
        let s: Vec<f32> = sinusoid(&[0.0, 1.0], 4, &device).into_data().try_to_vec().unwrap();
        assert_eq!(&s[..4], &[1.0, 1.0, 0.0, 0.0]);
        assert!((s[4] - 1f32.cos()).abs() < 1e-7 && (s[6] - 1f32.sin()).abs() < 1e-7);
        assert!((s[5] - 0.01f32.cos()).abs() < 1e-7, "w_1 = 10000^(-1/2)");
    }
}
