//! Payloads to network inputs, one definition for training and deployment.
//!
//! - cameras: the overhead view left, the wrist view right, `[3, H, 2W]` in `[0, 1]`;
//! - tactile: per sensor the rectified image (u8, channel-first) and the force and flow fields
//!   normalized with the dataset statistics and transposed to `[3, 35, 20]`; the bilateral
//!   wrench normalized;
//! - joints and actions: normalized per component.

use burn::tensor::{Device, Tensor, TensorData};
use saf::network::SafInput;
use tactile_io::payload::{
    BILATERAL_WRENCH_LEN, GRID_CHANNELS, GRID_COLS, GRID_LEN, GRID_ROWS, N_SENSORS, RgbImage, TactileFrame,
};
use tactile_io::stats::{DatasetStats, Quantity};

/// Nodes of one tactile field.
pub const CELLS: usize = GRID_ROWS * GRID_COLS;
/// Values of both sensors' force (or flow) field: `[2, 3, 35, 20]`.
pub const FIELD: usize = N_SENSORS * GRID_LEN;

/// Why a payload cannot become network input.
#[derive(Debug, thiserror::Error)]
pub enum FeatureError {
    /// The two camera views differ in size.
    #[error("wrist image {wrist:?} (w x h) differs from the overhead's {overhead:?}")]
    CameraSizes {
        /// Overhead width and height.
        overhead: [u32; 2],
        /// Wrist width and height.
        wrist: [u32; 2],
    },
    /// The statistics do not fit the payload.
    #[error("normalizing {what}: {source}")]
    Stats {
        /// The quantity.
        what: &'static str,
        /// The statistics' error.
        #[source]
        source: tactile_io::stats::StatsError,
    },
}

/// Appends the two views side by side, `[3, H, 2W]` in `[0, 1]`, to `out`; returns `[H, 2W]`.
pub fn camera_pair(overhead: &RgbImage, wrist: &RgbImage, out: &mut Vec<f32>) -> Result<[usize; 2], FeatureError> {
    let (w, h) = (overhead.width() as usize, overhead.height() as usize);
    if (wrist.width() as usize, wrist.height() as usize) != (w, h) {
        return Err(FeatureError::CameraSizes {
            overhead: [overhead.width(), overhead.height()],
            wrist: [wrist.width(), wrist.height()],
        });
    }
    let (a, b) = (overhead.data(), wrist.data());
    out.reserve(3 * h * 2 * w);
    for c in 0..3 {
        for y in 0..h {
            out.extend((0..w).map(|x| f32::from(a[(y * w + x) * 3 + c]) / 255.0));
            out.extend((0..w).map(|x| f32::from(b[(y * w + x) * 3 + c]) / 255.0));
        }
    }
    Ok([h, 2 * w])
}

/// Appends a node-major `[35 * 20, 3]` field as channel-first `[3, 35, 20]`.
pub fn channels_first(field: &[f32], out: &mut Vec<f32>) {
    for c in 0..GRID_CHANNELS {
        out.extend((0..CELLS).map(|n| field[n * GRID_CHANNELS + c]));
    }
}

fn normalize(stats: &DatasetStats, q: Quantity, values: &mut [f32]) -> Result<(), FeatureError> {
    stats.normalize(q, values).map_err(|source| FeatureError::Stats { what: q.name(), source })
}

/// One tactile frame as the SAF encoder takes it.
#[derive(Clone, Debug, PartialEq)]
pub struct TactileFeatures {
    /// Image height and width.
    pub image_hw: [usize; 2],
    /// Both rectified images, `[2, 3, H, W]`, u8.
    pub image: Vec<u8>,
    /// Normalized force, `[2, 3, 35, 20]`.
    pub force: Vec<f32>,
    /// Normalized flow, `[2, 3, 35, 20]`.
    pub flow: Vec<f32>,
    /// Normalized bilateral wrench, 12 values.
    pub wrench: Vec<f32>,
}

impl TactileFeatures {
    /// The features of `tactile` under `stats`.
    pub fn from_frame(tactile: &TactileFrame, stats: &DatasetStats) -> Result<Self, FeatureError> {
        let first = &tactile.sensors()[0].image;
        let (h, w) = (first.height() as usize, first.width() as usize);
        let mut out = Self {
            image_hw: [h, w],
            image: Vec::with_capacity(N_SENSORS * 3 * h * w),
            force: Vec::with_capacity(FIELD),
            flow: Vec::with_capacity(FIELD),
            wrench: tactile.bilateral_wrench().to_vec(),
        };
        for s in tactile.sensors() {
            let px = s.image.data();
            for c in 0..3 {
                out.image.extend((0..h * w).map(|i| px[i * 3 + c]));
            }
            let mut f = s.force.as_slice().to_vec();
            normalize(stats, Quantity::Force, &mut f)?;
            channels_first(&f, &mut out.force);
            let mut m = s.flow.as_slice().to_vec();
            normalize(stats, Quantity::Flow, &mut m)?;
            channels_first(&m, &mut out.flow);
        }
        normalize(stats, Quantity::Wrench, &mut out.wrench)?;
        debug_assert_eq!(out.wrench.len(), BILATERAL_WRENCH_LEN);
        Ok(out)
    }
}

/// A batch of tactile frames (all of one image size) as SAF input on `device`.
pub fn saf_input(frames: &[&TactileFeatures], device: &Device) -> SafInput {
    let b = frames.len();
    let [h, w] = frames.first().map_or([0, 0], |f| f.image_hw);
    let (mut image, mut force, mut flow) = (Vec::new(), Vec::new(), Vec::new());
    for f in frames {
        image.extend(f.image.iter().map(|&p| f32::from(p) / 255.0));
        force.extend_from_slice(&f.force);
        flow.extend_from_slice(&f.flow);
    }
    let field =
        |v: Vec<f32>| Tensor::<5>::from_data(TensorData::new(v, [b, N_SENSORS, 3, GRID_ROWS, GRID_COLS]), device);
    SafInput {
        image: Tensor::from_data(TensorData::new(image, [b, N_SENSORS, 3, h, w]), device),
        force: field(force),
        flow: field(flow),
    }
}

/// Normalized joints (or actions: `q` = [`Quantity::Actions`]).
pub fn normalized(stats: &DatasetStats, q: Quantity, values: &[f32]) -> Result<Vec<f32>, FeatureError> {
    let mut v = values.to_vec();
    normalize(stats, q, &mut v)?;
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn channels_first_transposes() {
        let field: Vec<f32> = (0..GRID_LEN).map(|i| i as f32).collect();
        let mut out = Vec::new();
        channels_first(&field, &mut out);
        assert_eq!(out[0], 0.0);
        assert_eq!(out[1], 3.0, "next node, same channel");
        assert_eq!(out[CELLS], 1.0, "channel 1 of node 0");
    }

    #[test]
    fn views_of_different_sizes_are_refused() {
        let a = RgbImage::filled(4, 2, [0, 0, 0]).unwrap();
        let b = RgbImage::filled(4, 3, [0, 0, 0]).unwrap();
        let e = camera_pair(&a, &b, &mut Vec::new()).unwrap_err();
        assert!(matches!(e, FeatureError::CameraSizes { overhead: [4, 2], wrist: [4, 3] }), "{e:?}");
    }
}
