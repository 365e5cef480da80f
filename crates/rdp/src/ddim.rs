//! The noise schedule and sampler of RDP's latent diffusion policy: diffusers' `DDIMScheduler`
//! as Diffusion Policy configures it (`num_train_timesteps` 100, `beta_schedule
//! squaredcos_cap_v2`, `clip_sample` true, `set_alpha_to_one` true, `steps_offset` 0, epsilon
//! prediction, `eta` 0), with RDP's 8 inference steps at deployment.
//!
//! - `squaredcos_cap_v2` (`betas_for_alpha_bar`): `ᾱ(u) = cos((u + 0.008) / 1.008 · π/2)²`,
//!   `β_i = min(1 − ᾱ((i+1)/N) / ᾱ(i/N), 0.999)`, `ᾱ_t = Π_{i<=t} (1 − β_i)`.
//! - Training: `x_t = sqrt(ᾱ_t) x0 + sqrt(1 − ᾱ_t) ε`, `t` uniform in `0..N`, MSE on `ε`.
//! - Inference ("leading" spacing): `t_k = k · (N / n)` for `k = n−1 .. 0`; each step
//!   `x̂0 = (x − sqrt(1 − ᾱ_t) ε̂) / sqrt(ᾱ_t)` clipped to `[−1, 1]`, then
//!   `x ← sqrt(ᾱ_prev) x̂0 + sqrt(1 − ᾱ_prev) ε̂` with `ᾱ_prev = ᾱ_{t − N/n}` (1 below 0).

use burn::tensor::Tensor;
use serde::Serialize;

/// The schedule.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Ddim {
    /// `ᾱ_t` for `t = 0..N`.
    pub alphas_cumprod: Vec<f64>,
    /// `β_t`.
    pub betas: Vec<f64>,
    /// Clip `x̂0` to `[−1, 1]` at every step.
    pub clip_sample: bool,
}

impl Ddim {
    /// Diffusion Policy's schedule over `train_steps` (100) steps.
    pub fn squaredcos_cap_v2(train_steps: usize) -> Self {
        let alpha_bar = |u: f64| ((u + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2).cos().powi(2);
        let n = train_steps as f64;
        let betas: Vec<f64> = (0..train_steps)
            .map(|i| (1.0 - alpha_bar((i + 1) as f64 / n) / alpha_bar(i as f64 / n)).min(0.999))
            .collect();
        let mut acc = 1.0;
        let alphas_cumprod = betas
            .iter()
            .map(|b| {
                acc *= 1.0 - b;
                acc
            })
            .collect();
        Self { alphas_cumprod, betas, clip_sample: true }
    }

    /// Training steps `N`.
    pub fn train_steps(&self) -> usize {
        self.alphas_cumprod.len()
    }

    /// The inference timesteps for `n` steps, largest first ("leading" spacing, offset 0).
    pub fn timesteps(&self, n: usize) -> Vec<usize> {
        let ratio = self.train_steps() / n.max(1);
        (0..n.max(1)).rev().map(|k| k * ratio).collect()
    }

    /// `sqrt(ᾱ_t)` and `sqrt(1 − ᾱ_t)` for each `t`, as the per-sample scales of
    /// [`Ddim::add_noise`].
    fn scales(&self, t: &[usize]) -> (Vec<f32>, Vec<f32>) {
        t.iter().map(|&t| (self.alphas_cumprod[t].sqrt() as f32, (1.0 - self.alphas_cumprod[t]).sqrt() as f32)).unzip()
    }

    /// `x_t = sqrt(ᾱ_t) x0 + sqrt(1 − ᾱ_t) ε`, one `t` per sample of `[B, ..]`.
    pub fn add_noise(&self, x0: Tensor<3>, noise: Tensor<3>, t: &[usize]) -> Tensor<3> {
        let device = x0.device();
        let (a, s) = self.scales(t);
        let b = t.len();
        let a = Tensor::<1>::from_floats(a.as_slice(), &device).reshape([b, 1, 1]);
        let s = Tensor::<1>::from_floats(s.as_slice(), &device).reshape([b, 1, 1]);
        x0 * a + noise * s
    }

    /// One DDIM step (`eta` 0) from `x` at timestep `t` with the predicted noise `eps`, to
    /// `t − ratio` (`ratio = N / n` of the inference schedule).
    pub fn step(&self, x: Tensor<3>, eps: Tensor<3>, t: usize, ratio: usize) -> Tensor<3> {
        let a_t = self.alphas_cumprod[t];
        let a_prev = t.checked_sub(ratio).map_or(1.0, |p| self.alphas_cumprod[p]);
        let mut x0 = (x - eps.clone().mul_scalar((1.0 - a_t).sqrt())).div_scalar(a_t.sqrt());
        if self.clip_sample {
            x0 = x0.clamp(-1.0, 1.0);
        }
        x0.mul_scalar(a_prev.sqrt()) + eps.mul_scalar((1.0 - a_prev).sqrt())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schedule_has_diffusers_values() {
        let d = Ddim::squaredcos_cap_v2(100);
        // Values computed from diffusers' formula (betas_for_alpha_bar, cosine), in f64.
        let ab = |u: f64| ((u + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2).cos().powi(2);
        assert!((d.betas[0] - (1.0 - ab(0.01) / ab(0.0))).abs() < 1e-15);
        assert_eq!(d.betas[99], 0.999, "the last beta is capped");
        assert!((d.alphas_cumprod[0] - (1.0 - d.betas[0])).abs() < 1e-15);
        // ᾱ telescopes to ᾱ(u) / ᾱ(0) where no beta is capped.
        assert!((d.alphas_cumprod[49] - ab(0.5) / ab(0.0)).abs() < 1e-12);
        assert!(d.alphas_cumprod.windows(2).all(|w| w[1] < w[0]));
        assert_eq!(d.timesteps(8), vec![84, 72, 60, 48, 36, 24, 12, 0]);
        assert_eq!(d.timesteps(100).len(), 100);
    }

    #[test]
    fn a_step_with_the_true_noise_recovers_a_clean_sample_inside_the_clip() {
        let device = burn::tensor::Device::flex();
        let d = Ddim::squaredcos_cap_v2(100);
        let x0 = Tensor::<1>::from_floats([0.3f32, -0.7, 0.9, 0.0].as_slice(), &device).reshape([1, 2, 2]);
        let eps = Tensor::<1>::from_floats([1.0f32, -0.5, 0.2, 2.0].as_slice(), &device).reshape([1, 2, 2]);
        let xt = d.add_noise(x0.clone(), eps.clone(), &[84]);
        // The last step (t = 0 to "before 0", ᾱ_prev = 1) returns x̂0 itself.
        let mut x = xt;
        let mut prev = 84;
        for t in d.timesteps(8) {
            assert_eq!(t, prev);
            x = d.step(x, eps.clone(), t, 12);
            prev = t.saturating_sub(12);
            // Each intermediate state is x0 noised to the next timestep with the same noise.
            if t >= 12 {
                let want = d.add_noise(x0.clone(), eps.clone(), &[t - 12]);
                let err = (x.clone() - want).abs().max().into_scalar::<f32>();
                assert!(err < 1e-5, "t {t}: {err}");
            }
        }
        let err = (x - x0).abs().max().into_scalar::<f32>();
        assert!(err < 1e-5, "{err}");
    }
}
