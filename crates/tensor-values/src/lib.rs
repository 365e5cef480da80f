//! `tensor-values`: the values of a safetensors tensor of a float dtype as `f32`, for the crates
//! that read safetensors files by hand (the reference-named generator weights, the Wan2.2 VAE,
//! the parity case, precomputed text embeddings, the latent cache). Safetensors stores
//! little-endian values; f64 is rounded to f32, f16 and bf16 widen exactly.
//!
//! ```
//! use safetensors::Dtype;
//! let bytes: Vec<u8> = [1.5f32, -2.0].iter().flat_map(|v| v.to_le_bytes()).collect();
//! assert_eq!(tensor_values::float_values(Dtype::F32, &bytes), Some(vec![1.5, -2.0]));
//! let bf16 = half::bf16::from_f32(0.25).to_le_bytes();
//! assert_eq!(tensor_values::float_values(Dtype::BF16, &bf16), Some(vec![0.25]));
//! assert_eq!(tensor_values::float_values(Dtype::I64, &[0; 8]), None, "not a float dtype");
//! ```

use safetensors::Dtype;

/// The values of a tensor of `dtype` stored as `data` (f32, f64, f16, bf16) as f32; `None` for
/// any other dtype. Trailing bytes short of one value are ignored: safetensors' own checks
/// have matched the data's length to its shape before a view is handed out.
pub fn float_values(dtype: Dtype, data: &[u8]) -> Option<Vec<f32>> {
    Some(match dtype {
        Dtype::F32 => data.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect(),
        Dtype::F64 => data
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f32)
            .collect(),
        Dtype::BF16 => data.chunks_exact(2).map(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f32()).collect(),
        Dtype::F16 => data.chunks_exact(2).map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32()).collect(),
        _ => return None,
    })
}

/// [`float_values`] of an f32 tensor only: `None` for any other dtype (where a file must hold
/// f32, as the latent cache and the text embeddings this project writes do).
pub fn f32_values(dtype: Dtype, data: &[u8]) -> Option<Vec<f32>> {
    (dtype == Dtype::F32).then(|| float_values(dtype, data)).flatten()
}

/// A row-major `[rows, cols]` matrix transposed to `[cols, rows]`: how a linear layer's weight
/// goes between burn's `[in, out]` and PyTorch's `[out, in]`.
///
/// ```
/// assert_eq!(tensor_values::transposed(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 2, 3), vec![1.0, 4.0, 2.0, 5.0, 3.0, 6.0]);
/// ```
pub fn transposed(values: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut out = vec![0.0; values.len()];
    for r in 0..rows {
        for c in 0..cols {
            out[c * rows + r] = values[r * cols + c];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_float_dtype_reads_back_its_values() {
        let v = [0.5f32, -3.25, 1024.0];
        let f64s: Vec<u8> = v.iter().flat_map(|&x| f64::from(x).to_le_bytes()).collect();
        let f16s: Vec<u8> = v.iter().flat_map(|&x| half::f16::from_f32(x).to_le_bytes()).collect();
        let bf16s: Vec<u8> = v.iter().flat_map(|&x| half::bf16::from_f32(x).to_le_bytes()).collect();
        for (dtype, bytes) in [(Dtype::F64, f64s), (Dtype::F16, f16s), (Dtype::BF16, bf16s)] {
            assert_eq!(float_values(dtype, &bytes).unwrap(), v, "{dtype:?}");
        }
        assert_eq!(f32_values(Dtype::F16, &[0, 0]), None, "f16 is not f32");
    }
}
