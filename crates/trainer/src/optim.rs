//! The optimization core both stages share: AdamW with PyTorch's semantics and the paper's
//! settings, a warmup + cosine learning-rate schedule as a pure function of the step (so a
//! resumed run needs no scheduler state), and clipping by the global gradient norm.

use burn::module::{Module, ModuleVisitor, Param, ParamId};
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

/// Optimizer and schedule settings (paper Table `tab:train_hp`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OptimConfig {
    /// Peak learning rate.
    pub lr: f64,
    /// Learning rate at the end of the cosine.
    pub min_lr: f64,
    /// Linear warmup steps from `lr / warmup_steps` to `lr` (0 = none).
    pub warmup_steps: u64,
    /// Adam beta 1.
    pub beta1: f32,
    /// Adam beta 2.
    pub beta2: f32,
    /// Adam epsilon (PyTorch's 1e-8; burn's default is 1e-5).
    pub eps: f32,
    /// Decoupled weight decay (1e-2; burn's default is 1e-4).
    pub weight_decay: f32,
    /// Clip the global gradient norm to this value (0 = no clipping).
    pub max_grad_norm: f32,
}

impl OptimConfig {
    /// The paper's settings: AdamW, lr 1e-4, cosine to 0, wd 1e-2, clip 1.0, PyTorch betas and eps.
    pub fn paper() -> Self {
        Self {
            lr: 1e-4,
            min_lr: 0.0,
            warmup_steps: 0,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 1e-2,
            max_grad_norm: 1.0,
        }
    }

    /// The AdamW optimizer (no per-tensor clipping: use [`clip_global_norm`]).
    pub fn adamw(&self) -> ModuleOptimizer {
        AdamWConfig::new()
            .with_beta_1(self.beta1)
            .with_beta_2(self.beta2)
            .with_epsilon(self.eps)
            .with_weight_decay(self.weight_decay)
            .init()
    }

    /// The learning rate of optimizer step `step` (0-based) out of `total` steps: linear warmup,
    /// then PyTorch's `CosineAnnealingLR` from `lr` down to `min_lr` over the remaining steps.
    pub fn lr_at(&self, step: u64, total: u64) -> f64 {
        if self.warmup_steps > 0 && step < self.warmup_steps {
            return self.lr * (step + 1) as f64 / self.warmup_steps as f64;
        }
        let span = total.saturating_sub(self.warmup_steps).max(1) as f64;
        let t = (step.saturating_sub(self.warmup_steps) as f64 / span).min(1.0);
        self.min_lr + 0.5 * (self.lr - self.min_lr) * (1.0 + (std::f64::consts::PI * t).cos())
    }
}

struct SquaredNorm<'a> {
    grads: &'a GradientsParams,
    total: Option<Tensor<1>>,
}

impl ModuleVisitor for SquaredNorm<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            let sq = g.square().sum();
            self.total = Some(match self.total.take() {
                Some(t) => t + sq,
                None => sq,
            });
        }
    }
}

struct Scale<'a> {
    grads: &'a mut GradientsParams,
    factor: Tensor<1>,
}

impl ModuleVisitor for Scale<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let id: ParamId = param.id;
        if let Some(g) = self.grads.remove::<D>(id) {
            let factor = self.factor.clone().reshape([1; D]);
            self.grads.register::<D>(id, g * factor);
        }
    }
}

/// Clips `grads` in place by their global L2 norm over every parameter of `module`, as PyTorch's
/// `clip_grad_norm_` does (`scale = min(1, max_norm / (norm + 1e-6))`), and returns the norm
/// before clipping. `max_norm <= 0` only measures. The scale stays on the device; only the
/// returned norm is read back.
pub fn clip_global_norm<M: Module>(module: &M, grads: &mut GradientsParams, max_norm: f32) -> f32 {
    let mut visitor = SquaredNorm { grads, total: None };
    module.visit(&mut visitor);
    let Some(sq) = visitor.total else { return 0.0 };
    let norm = sq.sqrt();
    let value = norm.clone().into_scalar::<f32>();
    if max_norm > 0.0 && value > max_norm {
        let factor = norm.add_scalar(1e-6).recip().mul_scalar(max_norm).clamp_max(1.0);
        module.visit(&mut Scale { grads, factor });
    }
    value
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{Linear, LinearConfig};
    use burn::tensor::{Device, Distribution};

    #[derive(Module, Debug)]
    struct Two {
        a: Linear,
        b: Linear,
    }

    fn grads_of(m: &Two, device: &Device, scale: f32) -> GradientsParams {
        let x = Tensor::<2>::random([8, 4], Distribution::Normal(0.0, 1.0), device);
        let y = m.b.forward(m.a.forward(x));
        GradientsParams::from_grads(y.sum().mul_scalar(scale).backward(), m)
    }

    fn norm(m: &Two, g: &GradientsParams) -> f32 {
        let mut v = SquaredNorm { grads: g, total: None };
        m.visit(&mut v);
        v.total.unwrap().sqrt().into_scalar::<f32>()
    }

    #[test]
    fn clipping_is_global_not_per_tensor() {
        let device = Device::flex().autodiff();
        let m = Two { a: LinearConfig::new(4, 16).init(&device), b: LinearConfig::new(16, 3).init(&device) };
        let mut g = grads_of(&m, &device, 100.0);
        let before_a: Vec<f32> = g.get::<2>(m.a.weight.id).unwrap().into_data().try_into_vec::<f32>().unwrap();
        let before = clip_global_norm(&m, &mut g, 1.0);
        assert!(before > 1.0, "test needs a large gradient: {before}");
        let after = norm(&m, &g);
        assert!((after - 1.0).abs() < 1e-4, "global norm after clipping: {after}");
        // Every tensor is scaled by the same factor (direction kept), unlike per-tensor clipping.
        let after_a: Vec<f32> = g.get::<2>(m.a.weight.id).unwrap().into_data().try_into_vec::<f32>().unwrap();
        let k = 1.0 / (before + 1e-6);
        for (x, y) in before_a.iter().zip(&after_a) {
            assert!((x * k - y).abs() <= 1e-5 * x.abs().max(1.0), "{x} * {k} vs {y}");
        }
        // A small gradient is left alone.
        let mut g = grads_of(&m, &device, 1e-4);
        let n0 = norm(&m, &g);
        assert_eq!(clip_global_norm(&m, &mut g, 1.0), n0);
        assert_eq!(norm(&m, &g), n0);
    }

    #[test]
    fn schedule_is_cosine_with_warmup() {
        let c = OptimConfig { warmup_steps: 10, min_lr: 1e-6, ..OptimConfig::paper() };
        assert!((c.lr_at(0, 110) - 1e-5).abs() < 1e-12);
        assert!((c.lr_at(9, 110) - 1e-4).abs() < 1e-12);
        assert!((c.lr_at(10, 110) - 1e-4).abs() < 1e-12, "cosine starts at the peak");
        assert!((c.lr_at(60, 110) - (1e-6 + 0.5 * (1e-4 - 1e-6))).abs() < 1e-12, "half way");
        assert!((c.lr_at(110, 110) - 1e-6).abs() < 1e-12);
        let p = OptimConfig::paper();
        assert!((p.lr_at(0, 100) - 1e-4).abs() < 1e-15);
        let lrs: Vec<f64> = (0..100).map(|s| p.lr_at(s, 100)).collect();
        assert!(lrs.windows(2).all(|w| w[1] <= w[0]), "monotone decay");
    }

    #[test]
    fn adamw_uses_pytorch_settings() {
        // One step on a scalar-like problem, compared with PyTorch's AdamW formula:
        // p <- p (1 - lr wd) - lr * m_hat / (sqrt(v_hat) + eps); first step m_hat = g, v_hat = g^2.
        let device = Device::flex().autodiff();
        let m = Two { a: LinearConfig::new(4, 16).init(&device), b: LinearConfig::new(16, 3).init(&device) };
        let p0: Vec<f32> = m.a.weight.val().into_data().try_into_vec::<f32>().unwrap();
        let g = grads_of(&m, &device, 1.0);
        let g0: Vec<f32> = g.get::<2>(m.a.weight.id).unwrap().into_data().try_into_vec::<f32>().unwrap();
        let cfg = OptimConfig::paper();
        let mut opt = cfg.adamw();
        let m = opt.step(1e-3, m, g);
        let p1: Vec<f32> = m.a.weight.val().into_data().try_into_vec::<f32>().unwrap();
        for ((p, g), q) in p0.iter().zip(&g0).zip(&p1) {
            let want = p * (1.0 - 1e-3 * 1e-2) - 1e-3 * g / (g.abs() + 1e-8);
            assert!((want - q).abs() < 1e-6, "{want} vs {q}");
        }
    }
}
