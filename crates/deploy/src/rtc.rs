//! Real-time chunking (RTC; Black, Galliker and Levine 2025, arXiv 2506.07339): while chunk `k`
//! runs, chunk `k + 1` is sampled with its first `d` actions (the inference delay, in ticks)
//! frozen to what will be executed meanwhile and a soft, decaying guidance toward the rest of
//! what chunk `k` still planned. The guidance is the paper's ΠGDM correction of the
//! flow-matching velocity, in this project's convention (`x_σ = (1 − σ) x0 + σ ε`, `v ≈ ε − x0`,
//! Euler steps of negative `Δσ`):
//!
//! - `x̂0 = x_σ − σ v` (the clean estimate),
//! - `v_g = v − w(σ) · W ⊙ (Y − x̂0)` with `w(σ) = min(β, (σ² + (1 − σ)²) / (σ (1 − σ)))`,
//!
//! `Y` the previous chunk's unexecuted actions (zero-padded to the horizon) and `W` the soft
//! mask of [`prefix_weights`]. The minus sign makes the negative Euler step pull `x` toward
//! `Y`. The Jacobian of `x̂0` is taken as the identity (the correction is `W ⊙ (Y − x̂0)` itself,
//! no backward pass through the network): what LeRobot's `RTCProcessor.denoise_step` computes,
//! since it evaluates `v` before enabling gradients, and what users of the authors' code report
//! works better than the exact vector-Jacobian product.

use serde::Serialize;
use tactile_io::payload::Action;

/// How the guidance weight falls over the actions after the frozen prefix (paper, Eq. 5).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PrefixSchedule {
    /// `c (e^c − 1) / (e − 1)` with `c = (H − s − i) / (H − s − d + 1)`: the paper's, which its
    /// ablation found best (App. A.4).
    #[default]
    Exp,
    /// `c` itself, LeRobot's default.
    Linear,
    /// Frozen prefix only, no guidance after it ("hard masking", the paper's baseline).
    Hard,
}

impl std::str::FromStr for PrefixSchedule {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "exp" => Ok(Self::Exp),
            "linear" => Ok(Self::Linear),
            "hard" => Ok(Self::Hard),
            other => Err(format!("`{other}`: expected exp, linear or hard")),
        }
    }
}

/// The RTC settings of a deployment.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct RtcConfig {
    /// The mask over the actions after the frozen prefix.
    pub schedule: PrefixSchedule,
    /// β, the clip of the guidance weight (the paper's 5: no gain above it, and the maximum
    /// acceleration grows with it, App. A.2). 0 turns the guidance off (the frozen prefix stays).
    pub max_guidance: f32,
    /// The frozen prefix is the largest delay observed over this many chunks (the paper's
    /// `b` = 10): the delay is measured online, never assumed.
    pub delay_window: usize,
}

impl Default for RtcConfig {
    fn default() -> Self {
        Self { schedule: PrefixSchedule::Exp, max_guidance: 5.0, delay_window: 10 }
    }
}

/// What the loop asks of a guided inference call: the actions the running chunk still plans
/// from the new observation's tick on, and how many of them are frozen.
#[derive(Clone, Debug, PartialEq)]
pub struct ChunkGuide {
    /// The running chunk's actions for the ticks from the observation on (`H − s` of them).
    pub prefix: Vec<Action>,
    /// Actions that will run before the new chunk can (the estimated delay `d`, at most
    /// `prefix.len()`): the new chunk reproduces them.
    pub frozen: usize,
    /// The mask and the weight clip.
    pub config: RtcConfig,
}

impl ChunkGuide {
    /// The soft mask over a chunk of `horizon` actions ([`prefix_weights`]).
    pub fn weights(&self, horizon: usize) -> Vec<f32> {
        prefix_weights(self.frozen, self.prefix.len(), horizon, self.config.schedule)
    }
}

/// The soft mask `W_i` over a chunk of `horizon` actions, for `frozen` (`d`) frozen actions and
/// a previous chunk with `leftover` (`H − s`) actions to guide toward: 1 for `i < d`, the
/// schedule's ramp for `d ≤ i < H − s`, 0 from `H − s` on (paper, Eq. 5). `frozen` is clipped to
/// `leftover` and `leftover` to `horizon`.
pub fn prefix_weights(frozen: usize, leftover: usize, horizon: usize, schedule: PrefixSchedule) -> Vec<f32> {
    let end = leftover.min(horizon);
    let d = frozen.min(end);
    (0..horizon)
        .map(|i| {
            if i < d {
                return 1.0;
            }
            if i >= end {
                return 0.0;
            }
            let c = (end - i) as f64 / (end - d + 1) as f64;
            let w = match schedule {
                PrefixSchedule::Exp => c * c.exp_m1() / (std::f64::consts::E - 1.0),
                PrefixSchedule::Linear => c,
                PrefixSchedule::Hard => 0.0,
            };
            w as f32
        })
        .collect()
}

/// The guidance weight at noise level `sigma`: `min(β, (σ² + (1 − σ)²) / (σ (1 − σ)))`
/// (`β` at both ends of the path, where the ratio has no bound).
pub fn guidance_weight(sigma: f32, max_guidance: f32) -> f32 {
    let s = f64::from(sigma);
    let denom = s * (1.0 - s);
    if denom <= 0.0 {
        return max_guidance;
    }
    (((s * s + (1.0 - s) * (1.0 - s)) / denom) as f32).min(max_guidance)
}

/// The guided velocity of one Euler step, on host values of one chunk or a batch of them
/// (`x`, `v`: `[.., H, A]` flattened; `target`: `Y` normalized as the sampler's actions,
/// `[H * A]`, repeated over the batch; `weights`: `W`, `[H]`).
pub fn guided_velocity(
    x: &[f32],
    v: &[f32],
    target: &[f32],
    weights: &[f32],
    sigma: f32,
    max_guidance: f32,
) -> Vec<f32> {
    let w = guidance_weight(sigma, max_guidance);
    let per_chunk = target.len();
    let dims = per_chunk / weights.len().max(1);
    x.iter()
        .zip(v)
        .enumerate()
        .map(|(j, (&x, &v))| {
            let k = j % per_chunk;
            let mask = weights[k / dims.max(1)];
            let x0 = x - sigma * v;
            v - w * mask * (target[k] - x0)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_exp_mask_has_the_papers_values() {
        // H = 32, d = 5, H - s = 16 (RTC.md's worked example).
        let w = prefix_weights(5, 16, 32, PrefixSchedule::Exp);
        assert_eq!(&w[..5], &[1.0; 5]);
        let want = [0.80, 0.63, 0.49, 0.37, 0.27, 0.19, 0.13, 0.08, 0.04, 0.02, 0.004];
        for (i, (&got, want)) in w[5..16].iter().zip(want).enumerate() {
            assert!((got - want).abs() < 0.006, "W[{}] = {got}, want {want}", i + 5);
        }
        assert!(w[16..].iter().all(|&x| x == 0.0));
        // LeRobot's test: EXP with start 5, end 14, total 25 gives 0.7645 first and 0.0061 last.
        let w = prefix_weights(5, 14, 25, PrefixSchedule::Exp);
        assert!((w[5] - 0.7645).abs() < 1e-4 && (w[13] - 0.0061).abs() < 1e-4, "{w:?}");
    }

    #[test]
    fn linear_and_hard_masks_and_a_delay_past_the_leftover() {
        let w = prefix_weights(2, 6, 8, PrefixSchedule::Linear);
        assert_eq!(w, vec![1.0, 1.0, 0.8, 0.6, 0.4, 0.2, 0.0, 0.0]);
        assert_eq!(prefix_weights(2, 6, 8, PrefixSchedule::Hard), vec![1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        // A delay longer than what the old chunk still plans freezes all of it, nothing more.
        assert_eq!(prefix_weights(9, 3, 5, PrefixSchedule::Exp), vec![1.0, 1.0, 1.0, 0.0, 0.0]);
    }

    #[test]
    fn the_guidance_weight_is_clipped_at_beta_and_symmetric() {
        assert_eq!(guidance_weight(1.0, 5.0), 5.0);
        assert_eq!(guidance_weight(0.0, 5.0), 5.0);
        assert!((guidance_weight(0.5, 5.0) - 2.0).abs() < 1e-6);
        assert!((guidance_weight(0.1, 50.0) - guidance_weight(0.9, 50.0)).abs() < 1e-4);
        assert!((guidance_weight(0.1, 50.0) - 0.82 / 0.09).abs() < 1e-3);
        assert_eq!(guidance_weight(0.3, 0.0), 0.0);
    }

    #[test]
    fn the_guided_velocity_pulls_the_clean_estimate_toward_the_target_where_the_mask_is_on() {
        // One chunk of 2 actions x 1 dim: x = [1, 1], v = [1, 1] at sigma 0.5: x0_hat = 0.5.
        let (x, v, y) = ([1.0, 1.0], [1.0, 1.0], [2.5, 2.5]);
        let g = guided_velocity(&x, &v, &y, &[1.0, 0.0], 0.5, 5.0);
        // w(0.5) = 2: v - 2 * (2.5 - 0.5) = -3 where W = 1; unchanged where W = 0.
        assert_eq!(g, vec![-3.0, 1.0]);
        // An Euler step of negative delta then moves x0_hat toward Y.
        let stepped = x[0] + (-0.1) * g[0];
        assert!(stepped > x[0]);
        // The batch repeats the target and mask.
        let g2 = guided_velocity(&[1.0; 4], &[1.0; 4], &y, &[1.0, 0.0], 0.5, 5.0);
        assert_eq!(g2, vec![-3.0, 1.0, -3.0, 1.0]);
    }
}
