//! Flow matching: the shift map, per-stream training timesteps, noising, velocity targets,
//! the bell-curve scheduler weight and the N-step Euler inference schedule (FastWAM's).

use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The continuous flow-matching scheduler (FastWAM's `WanContinuousFlowMatchScheduler`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FlowMatching {
    /// Shift `s` of `phi(u) = s u / (1 + (s - 1) u)` (5.0 for training and inference).
    pub shift: f64,
    /// Timestep scale: `t = num_train_timesteps * sigma` (1000).
    pub num_train_timesteps: f64,
}

impl Default for FlowMatching {
    fn default() -> Self {
        Self { shift: 5.0, num_train_timesteps: 1000.0 }
    }
}

/// The constants of the bell-curve weight, computed from the training grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WeightConstants {
    /// `min_i exp(-2 ((t_i - 500) / 1000)^2)` over the grid.
    pub y_min: f64,
    /// `mean_i (y_i - y_min)` over the grid.
    pub norm: f64,
}

/// Sigmas, timesteps and Euler step sizes of an N-step sampler.
#[derive(Clone, Debug, PartialEq)]
pub struct Schedule {
    /// `sigma_k = phi(linspace(1, 0, N + 1))`, N + 1 values from 1 to 0.
    pub sigmas: Vec<f32>,
    /// `t_k = 1000 sigma_k` for k < N.
    pub timesteps: Vec<f32>,
    /// `sigma_{k+1} - sigma_k` (negative), N values.
    pub deltas: Vec<f32>,
}

impl FlowMatching {
    /// `phi(u) = s u / (1 + (s - 1) u)`.
    pub fn phi(&self, u: f64) -> f64 {
        self.shift * u / (1.0 + (self.shift - 1.0) * u)
    }

    /// Timestep of a noise level: `t = 1000 sigma`.
    pub fn timestep(&self, sigma: f64) -> f64 {
        self.num_train_timesteps * sigma
    }

    /// The weight's constants from the training grid `t_i = 1000 phi(u_i)`,
    /// `u_i = linspace(1, 0, 1001)[..1000]` (FastWAM's grid), in f64.
    pub fn weight_constants(&self) -> WeightConstants {
        let n = 1000usize;
        let ys: Vec<f64> = (0..n)
            .map(|i| {
                let u = 1.0 - i as f64 / n as f64;
                bell(self.timestep(self.phi(u)))
            })
            .collect();
        let y_min = ys.iter().copied().fold(f64::INFINITY, f64::min);
        let norm = ys.iter().map(|y| y - y_min).sum::<f64>() / n as f64;
        WeightConstants { y_min, norm }
    }

    /// The scheduler weight `w(t) = (exp(-2 ((t - 500) / 1000)^2) - y_min) / (norm + 1e-10)`;
    /// its mean over the training grid is 1.
    pub fn weight(&self, t: f64) -> f64 {
        let c = self.weight_constants();
        (bell(t) - c.y_min) / (c.norm + 1e-10)
    }

    /// Weights of several timesteps (the constants computed once).
    pub fn weights(&self, ts: &[f32]) -> Vec<f32> {
        let c = self.weight_constants();
        ts.iter().map(|&t| ((bell(f64::from(t)) - c.y_min) / (c.norm + 1e-10)) as f32).collect()
    }

    /// The N-step inference schedule. Computed in f32 arithmetic like FastWAM's
    /// (`torch.linspace` in float32, then the shift map).
    pub fn inference_schedule(&self, n_steps: usize) -> Schedule {
        let n = n_steps.max(1);
        let s = self.shift as f32;
        let step = -1.0f32 / n as f32;
        // torch.linspace fills the first floor(steps / 2) values from the start, the rest from the end.
        let u: Vec<f32> = (0..=n)
            .map(|i| if i < n.div_ceil(2) { 1.0 + step * i as f32 } else { 0.0 - step * (n - i) as f32 })
            .collect();
        let sigmas: Vec<f32> = u.iter().map(|&u| s * u / (1.0 + (s - 1.0) * u)).collect();
        let scale = self.num_train_timesteps as f32;
        let timesteps = sigmas[..n].iter().map(|&x| scale * x).collect();
        let deltas = sigmas.windows(2).map(|w| w[1] - w[0]).collect();
        Schedule { sigmas, timesteps, deltas }
    }
}

fn bell(t: f64) -> f64 {
    (-2.0 * ((t - 500.0) / 1000.0).powi(2)).exp()
}

/// One draw of training noise levels, one value per sample.
#[derive(Clone, Debug, PartialEq)]
pub struct TimestepDraw {
    /// `u ~ U(0, 1)`.
    pub u: Vec<f32>,
    /// `sigma = phi(u)`.
    pub sigma: Vec<f32>,
    /// `t = 1000 sigma`.
    pub t: Vec<f32>,
}

/// Draws per-sample training timesteps from a seeded RNG; one sampler per stream gives every
/// stream its own independent timesteps.
#[derive(Clone, Debug)]
pub struct TimestepSampler {
    fm: FlowMatching,
    rng: ChaCha8Rng,
}

impl TimestepSampler {
    /// A sampler seeded with `seed`.
    pub fn new(fm: FlowMatching, seed: u64) -> Self {
        Self { fm, rng: ChaCha8Rng::seed_from_u64(seed) }
    }

    /// A sampler for one stream of a run: independent streams from one run seed.
    pub fn for_stream(fm: FlowMatching, run_seed: u64, stream_idx: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(run_seed);
        rng.set_stream(stream_idx + 1);
        Self { fm, rng }
    }

    /// `batch` values of `(u, sigma, t)`.
    pub fn sample(&mut self, batch: usize) -> TimestepDraw {
        let u: Vec<f64> = (0..batch).map(|_| self.rng.random::<f64>()).collect();
        let sigma: Vec<f64> = u.iter().map(|&u| self.fm.phi(u)).collect();
        TimestepDraw {
            u: u.iter().map(|&x| x as f32).collect(),
            sigma: sigma.iter().map(|&x| x as f32).collect(),
            t: sigma.iter().map(|&s| self.fm.timestep(s) as f32).collect(),
        }
    }
}

/// A tensor of shape `dims` holding [`standard_normals`] from `rng` in row-major order.
pub fn standard_normal_tensor<const D: usize>(rng: &mut impl Rng, dims: [usize; D], device: &Device) -> Tensor<D> {
    let v = standard_normals(rng, dims.iter().product());
    Tensor::from_data(TensorData::new(v, dims), device)
}

/// `n` standard normal draws from `rng` (Box-Muller in f64): the same values on every backend
/// and thread count, so seeded noise is reproducible wherever a model runs.
pub fn standard_normals(rng: &mut impl Rng, n: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(n + 1);
    while out.len() < n {
        let u1: f64 = rng.random::<f64>().max(1e-300);
        let u2: f64 = rng.random::<f64>();
        let r = (-2.0 * u1.ln()).sqrt();
        let a = std::f64::consts::TAU * u2;
        out.push((r * a.cos()) as f32);
        out.push((r * a.sin()) as f32);
    }
    out.truncate(n);
    out
}

/// `x_t = (1 - sigma) x0 + sigma eps`, with one `sigma` per sample (`sigma`: `[B]`).
pub fn add_noise<const D: usize>(x0: Tensor<D>, eps: Tensor<D>, sigma: Tensor<1>) -> Tensor<D> {
    let s = per_sample::<D>(sigma);
    let one_minus = s.clone().neg().add_scalar(1.0);
    x0 * one_minus + eps * s
}

/// The velocity target `v = eps - x0`.
pub fn velocity_target<const D: usize>(x0: Tensor<D>, eps: Tensor<D>) -> Tensor<D> {
    eps - x0
}

/// The clean-sample estimate `x0_hat = x_t - sigma v_hat` (`sigma`: `[B]`).
pub fn predicted_x0<const D: usize>(x_t: Tensor<D>, v_hat: Tensor<D>, sigma: Tensor<1>) -> Tensor<D> {
    x_t - v_hat * per_sample::<D>(sigma)
}

/// One Euler step `x <- x + v (sigma_{k+1} - sigma_k)`.
pub fn euler_step<const D: usize>(x: Tensor<D>, v: Tensor<D>, delta: f32) -> Tensor<D> {
    x + v.mul_scalar(delta)
}

/// `[B]` reshaped to `[B, 1, ..., 1]` so it broadcasts over a `D`-dimensional batch.
pub(crate) fn per_sample<const D: usize>(v: Tensor<1>) -> Tensor<D> {
    let b = v.dims()[0];
    let mut shape = [1usize; D];
    shape[0] = b;
    v.reshape(shape)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phi_fixes_the_ends_and_weights_average_to_one() {
        let fm = FlowMatching::default();
        assert_eq!((fm.phi(0.0), fm.phi(1.0)), (0.0, 1.0));
        let c = fm.weight_constants();
        assert!((c.y_min - 0.6065306597126334).abs() < 1e-15, "{}", c.y_min);
        assert!((c.norm - 0.1894955535951849).abs() < 1e-13, "{}", c.norm);
        let grid: Vec<f32> = (0..1000).map(|i| fm.timestep(fm.phi(1.0 - i as f64 / 1000.0)) as f32).collect();
        let mean = fm.weights(&grid).iter().map(|&w| f64::from(w)).sum::<f64>() / 1000.0;
        assert!((mean - 1.0).abs() < 1e-5, "{mean}");
    }

    #[test]
    fn sampling_is_seeded_and_streams_are_independent() {
        let fm = FlowMatching::default();
        let a = TimestepSampler::new(fm, 42).sample(8);
        assert_eq!(a, TimestepSampler::new(fm, 42).sample(8));
        assert_ne!(a, TimestepSampler::new(fm, 43).sample(8));
        let v = TimestepSampler::for_stream(fm, 42, 0).sample(8);
        let t = TimestepSampler::for_stream(fm, 42, 1).sample(8);
        assert_ne!(v.u, t.u);
        for i in 0..8 {
            assert!((a.sigma[i] - fm.phi(f64::from(a.u[i])) as f32).abs() < 1e-6);
            assert!((a.t[i] - 1000.0 * a.sigma[i]).abs() < 1e-3);
        }
    }

    #[test]
    fn noising_and_targets_per_sample() {
        let dev = burn::tensor::Device::flex();
        let x0 = Tensor::<2>::from_floats([[1.0, 2.0], [3.0, 4.0]], &dev);
        let eps = Tensor::<2>::from_floats([[0.0, 0.0], [1.0, 1.0]], &dev);
        let sigma = Tensor::<1>::from_floats([0.25, 1.0], &dev);
        let xt: Vec<f32> = add_noise(x0.clone(), eps.clone(), sigma.clone()).into_data().try_to_vec().unwrap();
        assert_eq!(xt, vec![0.75, 1.5, 1.0, 1.0]);
        let v = velocity_target(x0.clone(), eps);
        // x0_hat from the exact velocity recovers x0.
        let xt = add_noise(x0.clone(), Tensor::<2>::from_floats([[0.0, 0.0], [1.0, 1.0]], &dev), sigma.clone());
        let back: Vec<f32> = predicted_x0(xt, v, sigma).into_data().try_to_vec().unwrap();
        assert_eq!(back, vec![1.0, 2.0, 3.0, 4.0]);
    }
}
