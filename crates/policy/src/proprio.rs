//! [`ProprioEncoding`]: what the generator's proprio context token reads, one definition for
//! the trainer (from cached episodes) and the runtime (from the observations it has seen).
//!
//! The paper's token reads the joints at the chunk's start, normalized with the dataset
//! statistics ([`ProprioEncoding::position`], the default). With `lags` `[l1, l2, ...]` it
//! also reads the recent motion: per lag the displacement `(q_t - q_{t-l}) / scale` per
//! component, with `scale` the root mean square of those displacements over the training
//! frames. At an episode's start `q_{t-l}` is the first frame's joints (the history window's
//! padding). Two observation steps are what Diffusion Policy conditions on by default
//! (`n_obs_steps = 2`): one frame cannot tell which way a joint is moving (the twirling wrist's
//! phase) or how fast a demonstration runs; `docs/policies.md` has what it did here.

use serde::{Deserialize, Serialize};
use tactile_io::payload::N_JOINTS;
use tactile_io::stats::{DatasetStats, Quantity, StatsError};

/// Smallest displacement scale per component (rad or m), so a joint that never moves still
/// gets a finite input.
pub const MOTION_SCALE_FLOOR: f32 = 1e-4;

/// Why a proprio input could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ProprioError {
    /// The scales do not fit the lags.
    #[error("proprio motion scale: {got} values for {lags} lags (expected {N_JOINTS} per lag)")]
    Scale {
        /// Values present.
        got: usize,
        /// Lags.
        lags: usize,
    },
    /// A scale that is not positive and finite.
    #[error("proprio motion scale {index}: {value} is not a positive finite number")]
    BadScale {
        /// Index into `scale`.
        index: usize,
        /// Its value.
        value: f32,
    },
    /// A lag of zero, or one reaching past the history window the runtime keeps.
    #[error("proprio lag {lag}: must lie in 1..{window} (the {window}-frame history window)")]
    Lag {
        /// The lag.
        lag: usize,
        /// The window's length.
        window: usize,
    },
    /// The statistics could not normalize the joints.
    #[error("normalizing joints: {0}")]
    Stats(#[source] StatsError),
}

/// What the proprio token reads (see the module docs).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProprioEncoding {
    /// Frames back of each displacement term; empty: the joints only (the paper).
    #[serde(default)]
    pub lags: Vec<usize>,
    /// `N_JOINTS` scales per lag (rad for J1..J6, m for the gripper).
    #[serde(default)]
    pub scale: Vec<f32>,
}

impl ProprioEncoding {
    /// The paper's token: the normalized joints.
    pub fn position() -> Self {
        Self::default()
    }

    /// Input width: `N_JOINTS * (1 + lags)`.
    pub fn dim(&self) -> usize {
        N_JOINTS * (1 + self.lags.len())
    }

    /// The encoding with `lags` and, per lag, the root mean square of `q_t - q_{t-lag}` over
    /// every frame of `episodes` (physical joints, `N_JOINTS` per frame, the start padded with
    /// the first frame), floored at [`MOTION_SCALE_FLOOR`].
    pub fn fit<'a>(lags: &[usize], episodes: impl IntoIterator<Item = &'a [f32]> + Clone) -> Self {
        let mut scale = Vec::with_capacity(lags.len() * N_JOINTS);
        for &lag in lags {
            let (mut sum, mut n) = ([0f64; N_JOINTS], 0u64);
            for ep in episodes.clone() {
                let frames = ep.len() / N_JOINTS;
                for t in 0..frames {
                    let p = t.saturating_sub(lag);
                    for (j, s) in sum.iter_mut().enumerate() {
                        let d = f64::from(ep[t * N_JOINTS + j] - ep[p * N_JOINTS + j]);
                        *s += d * d;
                    }
                    n += 1;
                }
            }
            scale.extend(
                sum.iter().map(|&s| if n == 0 { 1.0 } else { ((s / n as f64).sqrt() as f32).max(MOTION_SCALE_FLOOR) }),
            );
        }
        Self { lags: lags.to_vec(), scale }
    }

    /// Checks that every lag lies in `1..window` (the runtime keeps the last `window` frames)
    /// and that the scales fit the lags and are positive and finite.
    pub fn validate(&self, window: usize) -> Result<(), ProprioError> {
        if let Some(&lag) = self.lags.iter().find(|&&l| l == 0 || l >= window) {
            return Err(ProprioError::Lag { lag, window });
        }
        self.check_scale()
    }

    fn check_scale(&self) -> Result<(), ProprioError> {
        if self.scale.len() != self.lags.len() * N_JOINTS {
            return Err(ProprioError::Scale { got: self.scale.len(), lags: self.lags.len() });
        }
        if let Some((index, &value)) = self.scale.iter().enumerate().find(|(_, s)| !(s.is_finite() && **s > 0.0)) {
            return Err(ProprioError::BadScale { index, value });
        }
        Ok(())
    }

    /// The token's input for the joints `q` (physical) observed now, with `past(lag)` the
    /// physical joints `lag` frames earlier (the first frame's where the episode is younger):
    /// the normalized joints, then [`ProprioEncoding::motion`].
    pub fn encode(
        &self,
        stats: &DatasetStats,
        q: &[f32; N_JOINTS],
        past: impl Fn(usize) -> [f32; N_JOINTS],
    ) -> Result<Vec<f32>, ProprioError> {
        let mut out = q.to_vec();
        stats.normalize(Quantity::Joints, &mut out).map_err(ProprioError::Stats)?;
        out.extend(self.motion(q, past)?);
        Ok(out)
    }

    /// The displacement terms alone, `N_JOINTS` per lag (empty for the position token): what
    /// follows the normalized joints in the token's input.
    pub fn motion(
        &self,
        q: &[f32; N_JOINTS],
        past: impl Fn(usize) -> [f32; N_JOINTS],
    ) -> Result<Vec<f32>, ProprioError> {
        self.check_scale()?;
        let mut out = Vec::with_capacity(self.lags.len() * N_JOINTS);
        for (k, &lag) in self.lags.iter().enumerate() {
            let before = past(lag);
            let s = &self.scale[k * N_JOINTS..(k + 1) * N_JOINTS];
            out.extend((0..N_JOINTS).map(|j| (q[j] - before[j]) / s[j]));
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_stats as stats;

    fn normalized(q: &[f32; 7]) -> Vec<f32> {
        let mut v = q.to_vec();
        stats().normalize(Quantity::Joints, &mut v).unwrap();
        v
    }

    #[test]
    fn the_default_is_the_papers_position_token() {
        let e = ProprioEncoding::position();
        assert_eq!(e.dim(), 7);
        let q = [0.5; 7];
        assert_eq!(e.encode(&stats(), &q, |_| unreachable!()).unwrap(), normalized(&q));
    }

    #[test]
    fn lags_append_scaled_displacements_and_the_fit_is_their_rms() {
        // One joint moving 0.01 rad per frame, the others still.
        let ep: Vec<f32> = (0..10).flat_map(|t| [t as f32 * 0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 0.02]).collect();
        let e = ProprioEncoding::fit(&[3], [ep.as_slice()]);
        assert_eq!(e.dim(), 14);
        // Displacements over 3 frames: 0, 0.01, 0.02, then 0.03 seven times.
        let rms = ((0.0001 + 0.0004 + 7.0 * 0.0009) / 10.0f64).sqrt() as f32;
        assert!((e.scale[0] - rms).abs() < 1e-6, "{} vs {rms}", e.scale[0]);
        assert_eq!(e.scale[1], MOTION_SCALE_FLOOR, "a still joint gets the floor");
        let frame = |t: usize| -> [f32; 7] { std::array::from_fn(|j| ep[t * 7 + j]) };
        let v = e.encode(&stats(), &frame(9), |lag| frame(9 - lag)).unwrap();
        assert_eq!(&v[..7], normalized(&frame(9)).as_slice());
        assert!((v[7] - 0.03 / rms).abs() < 1e-4);
        assert_eq!(v[8], 0.0);
    }

    #[test]
    fn scales_that_do_not_fit_are_refused() {
        let bad = ProprioEncoding { lags: vec![2], scale: vec![1.0; 6] };
        assert!(matches!(bad.encode(&stats(), &[0.0; 7], |_| [0.0; 7]), Err(ProprioError::Scale { got: 6, lags: 1 })));
        let zero = ProprioEncoding { lags: vec![2], scale: vec![0.0; 7] };
        assert!(matches!(zero.encode(&stats(), &[0.0; 7], |_| [0.0; 7]), Err(ProprioError::BadScale { index: 0, .. })));
        let lag0 = ProprioEncoding { lags: vec![0], scale: vec![1.0; 7] };
        assert!(matches!(lag0.validate(32), Err(ProprioError::Lag { lag: 0, window: 32 })));
        let long = ProprioEncoding { lags: vec![32], scale: vec![1.0; 7] };
        assert!(matches!(long.validate(32), Err(ProprioError::Lag { lag: 32, .. })));
        assert!(ProprioEncoding { lags: vec![31], scale: vec![1.0; 7] }.validate(32).is_ok());
        // A spec written before the field existed reads as the position token.
        let old: ProprioEncoding = serde_json::from_str("{}").unwrap();
        assert_eq!(old, ProprioEncoding::position());
    }
}
