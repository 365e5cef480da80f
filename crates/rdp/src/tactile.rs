//! RDP's tactile input for this project's sensor, and the per-dimension range normalizer RDP
//! applies to every low-dimensional key and to the latents.
//!
//! RDP feeds marker offsets of a GelSight Mini (63 markers x 2-D, divided by the image size)
//! through a PCA to 15 components without standardization (`emb = (x - mean) W`), fitted on a
//! separate hand-object interaction set; one 15-d key per pad, concatenated in sorted key order
//! (its bimanual config: two pads, 30-d). This project's pads measure a 35 x 20 mesh flow per pad;
//! its tangential components `(u_x, u_y)` are the marker-offset analogue (RDP's
//! `marker_dimension: 2`), so [`PcaEmbedding`] is fitted on them per pad, held out from the
//! demonstrations, and the two 15-d embeddings make the 30-d signal (`left_pad_emb`,
//! `right_pad_emb`). RDP's force variant (the 6-D wrench per key, no PCA) is the alternative
//! [`TactileInput::Wrench`]. The normal flow component and the 35 x 20 x 3 force field have no RDP
//! counterpart: feeding them would be a deviation.

use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

use crate::RdpError;

/// Which of the sensor's signals become RDP's tactile key.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TactileInput {
    /// The tangential mesh flow of each pad through its PCA (RDP-tactile, the faithful one).
    #[default]
    FlowPca,
    /// Each pad's 6-D resultant wrench (RDP-force, its `*_wrench_*` configs).
    Wrench,
}

/// A PCA embedding `emb = (x - mean) W` with `W` `[dim, k]` (no standardization).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PcaEmbedding {
    /// The mean, `[dim]`.
    pub mean: Vec<f32>,
    /// The components, row-major `[dim, k]` (column `j` the `j`-th principal axis).
    pub components: Vec<f32>,
    /// `k`.
    pub k: usize,
}

impl PcaEmbedding {
    /// Fits `k` components to `rows` (each `dim` wide) by subspace iteration on the centred
    /// data (deterministic: the start basis is fixed), `iterations` rounds.
    pub fn fit(rows: &[Vec<f32>], k: usize, iterations: usize) -> Result<Self, RdpError> {
        let dim = rows.first().map_or(0, Vec::len);
        if rows.len() < 2 || dim == 0 || k == 0 || k > dim {
            return Err(RdpError::Config(format!("pca: {k} components of {} rows of {dim} values", rows.len())));
        }
        if let Some((i, r)) = rows.iter().enumerate().find(|(_, r)| r.len() != dim) {
            return Err(RdpError::Shape(format!("pca: row {i} has {} values, row 0 {dim}", r.len())));
        }
        if rows.iter().flatten().any(|v| !v.is_finite()) {
            return Err(RdpError::Shape("pca: a value is not finite".into()));
        }
        let n = rows.len() as f64;
        let mut mean = vec![0.0f64; dim];
        for r in rows {
            mean.iter_mut().zip(r).for_each(|(m, &v)| *m += f64::from(v) / n);
        }
        let centred: Vec<Vec<f64>> =
            rows.iter().map(|r| r.iter().zip(&mean).map(|(&v, m)| f64::from(v) - m).collect()).collect();
        // Start: the first k coordinate axes plus a fixed ramp, so no axis is orthogonal to
        // the data by construction.
        let mut q: Vec<Vec<f64>> = (0..k)
            .map(|j| (0..dim).map(|i| if i == j { 1.0 } else { 1e-3 * ((i * 31 + j * 17) % 97) as f64 }).collect())
            .collect();
        orthonormalize(&mut q);
        for _ in 0..iterations.max(1) {
            // q <- orth(X^T X q)
            let mut next = vec![vec![0.0f64; dim]; k];
            for x in &centred {
                for (j, qj) in q.iter().enumerate() {
                    let p: f64 = x.iter().zip(qj).map(|(a, b)| a * b).sum();
                    next[j].iter_mut().zip(x).for_each(|(o, a)| *o += p * a);
                }
            }
            orthonormalize(&mut next);
            q = next;
        }
        // Order by explained variance.
        let var = |v: &Vec<f64>| -> f64 {
            centred.iter().map(|x| x.iter().zip(v).map(|(a, b)| a * b).sum::<f64>().powi(2)).sum()
        };
        q.sort_by(|a, b| var(b).total_cmp(&var(a)));
        let mut components = vec![0.0f32; dim * k];
        for (j, v) in q.iter().enumerate() {
            for (i, &x) in v.iter().enumerate() {
                components[i * k + j] = x as f32;
            }
        }
        Ok(Self { mean: mean.iter().map(|&m| m as f32).collect(), components, k })
    }

    /// The embedding of one row.
    pub fn embed(&self, x: &[f32]) -> Result<Vec<f32>, RdpError> {
        if x.len() != self.mean.len() {
            return Err(RdpError::Shape(format!("pca: {} values for a {}-wide embedding", x.len(), self.mean.len())));
        }
        let mut out = vec![0.0f32; self.k];
        for (i, (&v, &m)) in x.iter().zip(&self.mean).enumerate() {
            let c = v - m;
            for (o, w) in out.iter_mut().zip(&self.components[i * self.k..(i + 1) * self.k]) {
                *o += c * w;
            }
        }
        Ok(out)
    }
}

fn orthonormalize(q: &mut [Vec<f64>]) {
    for j in 0..q.len() {
        for _ in 0..2 {
            for p in 0..j {
                let dot: f64 = q[j].iter().zip(&q[p]).map(|(a, b)| a * b).sum();
                let prev = q[p].clone();
                q[j].iter_mut().zip(&prev).for_each(|(a, b)| *a -= dot * b);
            }
        }
        let norm = q[j].iter().map(|a| a * a).sum::<f64>().sqrt().max(1e-300);
        q[j].iter_mut().for_each(|a| *a /= norm);
    }
}

/// RDP's per-dimension range normalizer: `[min, max]` to `[-1, 1]` (a constant dimension maps
/// to 0).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RangeNormalizer {
    /// Per-dimension minimum.
    pub min: Vec<f32>,
    /// Per-dimension maximum.
    pub max: Vec<f32>,
}

impl RangeNormalizer {
    /// The range of `rows`.
    pub fn fit(rows: &[Vec<f32>]) -> Result<Self, RdpError> {
        let dim = rows.first().map_or(0, Vec::len);
        if dim == 0 {
            return Err(RdpError::Config("range normalizer: no data".into()));
        }
        let mut min = vec![f32::INFINITY; dim];
        let mut max = vec![f32::NEG_INFINITY; dim];
        for (i, r) in rows.iter().enumerate() {
            if r.len() != dim || r.iter().any(|v| !v.is_finite()) {
                return Err(RdpError::Shape(format!(
                    "range normalizer: row {i} has {} values (want {dim}) or a non-finite one",
                    r.len()
                )));
            }
            for (d, &v) in r.iter().enumerate() {
                min[d] = min[d].min(v);
                max[d] = max[d].max(v);
            }
        }
        Ok(Self { min, max })
    }

    fn scale(&self, d: usize) -> (f32, f32) {
        let span = self.max[d] - self.min[d];
        if span > 1e-12 { (2.0 / span, -1.0 - 2.0 * self.min[d] / span) } else { (0.0, 0.0) }
    }

    /// Normalizes `x` in place (its length a multiple of the width: several rows).
    pub fn apply(&self, x: &mut [f32]) {
        let dim = self.min.len();
        for (i, v) in x.iter_mut().enumerate() {
            let (a, b) = self.scale(i % dim);
            *v = a * *v + b;
        }
    }

    /// The inverse of [`RangeNormalizer::apply`] (a constant dimension returns its value).
    pub fn invert(&self, x: &mut [f32]) {
        let dim = self.min.len();
        for (i, v) in x.iter_mut().enumerate() {
            let d = i % dim;
            let (a, b) = self.scale(d);
            *v = if a == 0.0 { self.min[d] } else { (*v - b) / a };
        }
    }

    /// [`RangeNormalizer::apply`] on a tensor whose last dimension is the width, on its device.
    pub fn apply_tensor<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        let (a, b): (Vec<f32>, Vec<f32>) = (0..self.min.len()).map(|d| self.scale(d)).unzip();
        affine(x, &a, &b)
    }

    /// [`RangeNormalizer::invert`] on a tensor whose last dimension is the width, on its device.
    pub fn invert_tensor<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        let (a, b): (Vec<f32>, Vec<f32>) = (0..self.min.len())
            .map(|d| match self.scale(d) {
                (0.0, _) => (0.0, self.min[d]),
                (a, b) => (1.0 / a, -b / a),
            })
            .unzip();
        affine(x, &a, &b)
    }
}

/// `x * a + b` with `a` and `b` along the last dimension.
fn affine<const D: usize>(x: Tensor<D>, a: &[f32], b: &[f32]) -> Tensor<D> {
    let device = x.device();
    let mut dims = [1usize; D];
    dims[D - 1] = a.len();
    let row = |v: &[f32]| Tensor::<1>::from_floats(v, &device).reshape(dims);
    x * row(a) + row(b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_range_normalizer_on_tensors_matches_it_on_slices() {
        let rows = vec![vec![0.0f32, 2.0, 5.0], vec![4.0, -2.0, 5.0], vec![1.0, 0.5, 5.0]];
        let r = RangeNormalizer::fit(&rows).unwrap();
        let x: Vec<f32> = rows.concat();
        let mut want = x.clone();
        r.apply(&mut want);
        let device = burn::tensor::Device::flex();
        let t = Tensor::<3>::from_data(burn::tensor::TensorData::new(x.clone(), [1, 3, 3]), &device);
        let got = r.apply_tensor(t).into_data().convert::<f32>().try_into_vec::<f32>().unwrap();
        let back =
            r.invert_tensor(Tensor::<3>::from_data(burn::tensor::TensorData::new(got.clone(), [1, 3, 3]), &device));
        let back = back.into_data().convert::<f32>().try_into_vec::<f32>().unwrap();
        let mut inverted = got.clone();
        r.invert(&mut inverted);
        for i in 0..9 {
            assert!((got[i] - want[i]).abs() < 1e-6, "apply {i}: {} against {}", got[i], want[i]);
            assert!((back[i] - inverted[i]).abs() < 1e-5, "invert {i}: {} against {}", back[i], inverted[i]);
        }
        assert_eq!(back[2], 5.0, "a constant dimension comes back as its value");
    }

    #[test]
    fn the_pca_finds_the_planted_axes_in_order() {
        // Data on two planted orthogonal axes in 6-D (variance 9 and 1) plus a small noise.
        let a = [1.0f32, 1.0, 0.0, 0.0, 0.0, 0.0].map(|v| v / 2f32.sqrt());
        let b = [0.0f32, 0.0, 1.0, -1.0, 0.0, 0.0].map(|v| v / 2f32.sqrt());
        let rows: Vec<Vec<f32>> = (0..200)
            .map(|i| {
                let s = 3.0 * ((i as f32) * 0.37).sin();
                let t = ((i as f32) * 1.91).cos();
                (0..6).map(|d| 5.0 + s * a[d] + t * b[d] + 1e-3 * (((i * 7 + d * 3) % 11) as f32 - 5.0)).collect()
            })
            .collect();
        let pca = PcaEmbedding::fit(&rows, 2, 50).unwrap();
        assert!((pca.mean[0] - 5.0).abs() < 0.2);
        let col = |j: usize| (0..6).map(|i| pca.components[i * 2 + j]).collect::<Vec<_>>();
        let dot = |u: &[f32], v: &[f32]| u.iter().zip(v).map(|(x, y)| x * y).sum::<f32>().abs();
        assert!(dot(&col(0), &a) > 0.999, "{:?}", col(0));
        assert!(dot(&col(1), &b) > 0.999, "{:?}", col(1));
        let e = pca.embed(&rows[3]).unwrap();
        assert_eq!(e.len(), 2);
        assert!(pca.embed(&[0.0; 5]).is_err());
        assert!(PcaEmbedding::fit(&rows[..1], 2, 5).is_err());
    }

    #[test]
    fn the_range_normalizer_maps_the_range_to_unit_and_back() {
        let n = RangeNormalizer::fit(&[vec![0.0, 3.0, 1.0], vec![2.0, 3.0, -1.0]]).unwrap();
        let mut x = vec![0.0, 3.0, 1.0, 2.0, 3.0, 0.0];
        n.apply(&mut x);
        assert_eq!(x, vec![-1.0, 0.0, 1.0, 1.0, 0.0, 0.0]);
        n.invert(&mut x);
        assert_eq!(x, vec![0.0, 3.0, 1.0, 2.0, 3.0, 0.0]);
    }
}
