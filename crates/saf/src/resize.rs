//! Bilinear resizing as fixed interpolation matrices (PyTorch `align_corners = False`).

use burn::tensor::{Device, Tensor, TensorData};

/// The `[out, in]` matrix of 1-D bilinear interpolation with half-pixel centres:
/// source coordinate `(i + 0.5) * in / out - 0.5`, clamped at 0 (PyTorch's rule), blending the
/// two nearest input samples.
pub fn bilinear_matrix(n_in: usize, n_out: usize) -> Vec<f32> {
    let mut m = vec![0.0f32; n_out * n_in];
    let scale = n_in as f64 / n_out as f64;
    for i in 0..n_out {
        let src = ((i as f64 + 0.5) * scale - 0.5).max(0.0);
        let i0 = (src.floor() as usize).min(n_in - 1);
        let i1 = (i0 + 1).min(n_in - 1);
        let lambda = (src - i0 as f64) as f32;
        m[i * n_in + i0] += 1.0 - lambda;
        m[i * n_in + i1] += lambda;
    }
    m
}

/// A fixed 2-D bilinear resize `[B, C, H, W] -> [B, C, H', W']`, differentiable on every backend.
#[derive(Clone, Debug)]
pub struct BilinearResize {
    rows: Tensor<2>,
    cols_t: Tensor<2>,
    out: [usize; 2],
}

impl BilinearResize {
    /// A resize from `input` = `[H, W]` to `output` = `[H', W']`.
    pub fn new(input: [usize; 2], output: [usize; 2], device: &Device) -> Self {
        let rows =
            Tensor::from_data(TensorData::new(bilinear_matrix(input[0], output[0]), [output[0], input[0]]), device);
        let cols = Tensor::<2>::from_data(
            TensorData::new(bilinear_matrix(input[1], output[1]), [output[1], input[1]]),
            device,
        );
        Self { rows, cols_t: cols.transpose(), out: output }
    }

    /// # Shapes
    /// `x`: `[B, C, H, W]` -> `[B, C, H', W']`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let [b, c, h, w] = x.dims();
        let device = x.device();
        // The tables follow the input's precision (a bf16 replica computes in bf16).
        let like = |t: &Tensor<2>| {
            let t = t.clone().to_device(&device);
            if t.dtype() == x.dtype() { t } else { t.cast(burn::tensor::FloatDType::from(x.dtype())) }
        };
        let rows = like(&self.rows).reshape([1, 1, self.out[0], h]).expand([b, c, self.out[0], h]);
        let cols = like(&self.cols_t).reshape([1, 1, w, self.out[1]]).expand([b, c, w, self.out[1]]);
        rows.matmul(x).matmul(cols) // [B, C, H', W]  then  [B, C, H', W']
    }
}
