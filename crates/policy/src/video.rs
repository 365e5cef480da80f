//! [`VideoNorm`]: the per-channel z-score of the video latents that the generator reads.
//!
//! Wan2.2's VAE hands the DiT latents normalized per channel (its published latent mean and
//! std), so that the video stream's data has about the unit scale of its flow-matching noise. The
//! parameter-free pixel-unshuffle encoder (the embedded default) has no such constants: its latents are
//! averaged pixel values in [0, 1], so a placed object changes a few cells by a tenth against a
//! mean of about a half, and the generator's first normalization washes that out. `VideoNorm`
//! fills the VAE's role for that encoder: per-channel mean and std measured over the training
//! frames, saved in the policy's spec and applied by the trainer and the runtime alike.

use serde::{Deserialize, Serialize};

/// The smallest std a channel is divided by (a channel constant over the training frames is
/// shifted, not blown up).
pub const STD_FLOOR: f32 = 1e-3;

/// Per-channel normalization of `[C, h, w]` video latents; empty: the identity (the latents as
/// the encoder gives them, and every checkpoint written before it was recorded).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct VideoNorm {
    /// Mean per channel.
    pub mean: Vec<f32>,
    /// Std per channel, at least [`STD_FLOOR`].
    pub std: Vec<f32>,
}

/// Latents that do not fit the normalization.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("video latent of {len} values with {channels} channels of {plane} cells: {detail}")]
pub struct VideoNormError {
    len: usize,
    channels: usize,
    plane: usize,
    detail: &'static str,
}

impl VideoNorm {
    /// The identity.
    pub fn identity() -> Self {
        Self::default()
    }

    /// True for the identity.
    pub fn is_identity(&self) -> bool {
        self.mean.is_empty()
    }

    /// The per-channel mean and std over `frames`, each `[channels, plane]` values (frames of any
    /// count per slice: a slice holds whole frames).
    pub fn fit<'a>(
        frames: impl IntoIterator<Item = &'a [f32]>,
        channels: usize,
        plane: usize,
    ) -> Result<Self, VideoNormError> {
        let (mut sum, mut sq, mut n) = (vec![0f64; channels], vec![0f64; channels], 0u64);
        for values in frames {
            check(values.len(), channels, plane)?;
            for frame in values.chunks(channels * plane) {
                for (c, cells) in frame.chunks(plane).enumerate() {
                    sum[c] += cells.iter().map(|&v| f64::from(v)).sum::<f64>();
                    sq[c] += cells.iter().map(|&v| f64::from(v) * f64::from(v)).sum::<f64>();
                }
                n += plane as u64;
            }
        }
        if n == 0 {
            return Err(VideoNormError { len: 0, channels, plane, detail: "no frames to measure" });
        }
        let mean: Vec<f64> = sum.iter().map(|s| s / n as f64).collect();
        let std = sq.iter().zip(&mean).map(|(q, m)| ((q / n as f64 - m * m).max(0.0).sqrt() as f32).max(STD_FLOOR));
        Ok(Self { mean: mean.iter().map(|&m| m as f32).collect(), std: std.collect() })
    }

    /// Normalizes `values` (whole `[channels, plane]` frames) in place.
    pub fn apply(&self, values: &mut [f32], plane: usize) -> Result<(), VideoNormError> {
        if self.is_identity() {
            return Ok(());
        }
        let channels = self.mean.len();
        check(values.len(), channels, plane)?;
        for frame in values.chunks_mut(channels * plane) {
            for (c, cells) in frame.chunks_mut(plane).enumerate() {
                let (m, s) = (self.mean[c], self.std[c]);
                cells.iter_mut().for_each(|v| *v = (*v - m) / s);
            }
        }
        Ok(())
    }
}

fn check(len: usize, channels: usize, plane: usize) -> Result<(), VideoNormError> {
    let frame = channels * plane;
    if frame == 0 || !len.is_multiple_of(frame) {
        return Err(VideoNormError { len, channels, plane, detail: "not a whole number of frames" });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fitted_channels_come_out_with_zero_mean_and_unit_std() {
        // Two channels of two cells, three frames: channel 0 varies, channel 1 is constant.
        let frames = [vec![0.2, 0.4, 0.5, 0.5], vec![0.6, 0.8, 0.5, 0.5], vec![0.2, 0.8, 0.5, 0.5]];
        let norm = VideoNorm::fit(frames.iter().map(Vec::as_slice), 2, 2).unwrap();
        assert!((norm.mean[0] - 0.5).abs() < 1e-6 && (norm.mean[1] - 0.5).abs() < 1e-6);
        assert_eq!(norm.std[1], STD_FLOOR, "a constant channel is floored, not divided by zero");
        let mut all: Vec<f32> = frames.concat();
        norm.apply(&mut all, 2).unwrap();
        let ch0: Vec<f32> = all.chunks(4).flat_map(|f| f[..2].to_vec()).collect();
        let mean = ch0.iter().sum::<f32>() / 6.0;
        let var = ch0.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / 6.0;
        assert!(mean.abs() < 1e-5 && (var - 1.0).abs() < 1e-4, "channel 0: mean {mean}, variance {var}");
        assert!(all.chunks(4).all(|f| f[2].abs() < 1e-4 && f[3].abs() < 1e-4), "channel 1 shifted to 0");
    }

    #[test]
    fn the_identity_changes_nothing_and_sizes_are_checked() {
        let mut v = vec![0.3, 0.7];
        VideoNorm::identity().apply(&mut v, 1).unwrap();
        assert_eq!(v, [0.3, 0.7]);
        let norm = VideoNorm { mean: vec![0.0; 2], std: vec![1.0; 2] };
        let err = norm.apply(&mut [0.0; 3], 1).unwrap_err();
        assert!(err.to_string().contains("3 values with 2 channels"), "{err}");
        assert!(VideoNorm::fit(std::iter::empty(), 2, 1).is_err());
    }
}
