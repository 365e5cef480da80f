//! An exponential moving average of a model's weights (Polyak averaging), the weights Diffusion
//! Policy evaluates: after optimizer step `k` (counted from 0),
//! `ema <- d_k ema + (1 - d_k) theta` with Diffusion Policy's warmup
//! `d_k = min(max_decay, 1 - (1 + k)^-0.75)` (its `EMAModel` with `inv_gamma` 1 and `power`
//! 0.75), so the first update copies the weights and the average's window grows with the run
//! (about `k^0.75` steps: 1000 at step 10,000) until `max_decay` caps it.
//!
//! ```
//! use trainer::ema::decay_at;
//! assert_eq!(decay_at(0.9999, 0), 0.0);
//! assert!((decay_at(0.9999, 9_999) - 0.999).abs() < 1e-6);
//! assert_eq!(decay_at(0.99, 1_000_000), 0.99);
//! ```

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::Tensor;

use crate::TrainError;

/// Diffusion Policy's warmup exponent.
pub const POWER: f64 = 0.75;

/// The attached file (`checkpoint::save_with_files`) that holds a Stage 2 checkpoint's trained
/// weights when its main weights are the moving average.
pub use policy::spec::RAW_WEIGHTS_FILE;

/// The decay of update `k` (0 for the first) under the cap `max_decay`.
pub fn decay_at(max_decay: f64, k: u64) -> f64 {
    (1.0 - (1.0 + k as f64).powf(-POWER)).clamp(0.0, max_decay)
}

/// Refuses a decay cap outside `[0, 1)` (0 is off), naming `train.ema_decay`.
pub fn check_decay(max_decay: f64) -> Result<(), TrainError> {
    if (0.0..1.0).contains(&max_decay) {
        return Ok(());
    }
    Err(crate::config::ConfigError::Invalid(format!(
        "train.ema_decay {max_decay}: expected 0 (off) or a decay in (0, 1), e.g. 0.9999"
    ))
    .into())
}

/// The moving average of a model's float parameters (a plain, non-autodiff copy).
#[derive(Clone, Debug)]
pub struct Ema<M> {
    model: M,
    max_decay: f64,
}

impl<M: Module> Ema<M> {
    /// An average that starts at `model` (a plain copy with the trained model's parameter ids,
    /// e.g. `trained.valid()`), its decay capped at `max_decay` in `[0, 1)`.
    pub fn new(model: M, max_decay: f64) -> Result<Self, TrainError> {
        check_decay(max_decay)?;
        Ok(Self { model, max_decay })
    }

    /// Folds `current` (a plain copy of the trained model after optimizer step `k`, counted from
    /// 0) into the average. Parameters are matched by id; one the average lacks is left alone.
    pub fn update(&mut self, current: &M, k: u64) {
        let decay = decay_at(self.max_decay, k);
        let mut store = GradientsParams::new();
        current.visit(&mut Collect { store: &mut store });
        let model = self.model.clone();
        self.model = model.map(&mut Blend { store: &mut store, decay });
    }

    /// The averaged model.
    pub fn model(&self) -> &M {
        &self.model
    }
}

struct Collect<'a> {
    store: &'a mut GradientsParams,
}

impl ModuleVisitor for Collect<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.store.register::<D>(param.id, param.val());
    }
}

struct Blend<'a> {
    store: &'a mut GradientsParams,
    decay: f64,
}

impl ModuleMapper for Blend<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let Some(current) = self.store.remove::<D>(param.id) else {
            return param;
        };
        let decay = self.decay;
        param.map(|avg| if decay == 0.0 { current } else { avg.mul_scalar(decay) + current.mul_scalar(1.0 - decay) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{Linear, LinearConfig};
    use burn::tensor::Device;

    fn weight(l: &Linear) -> Vec<f32> {
        l.weight.val().into_data().try_to_vec().unwrap()
    }

    #[test]
    fn the_average_follows_the_formula() {
        let device = Device::flex();
        let a = LinearConfig::new(3, 2).init(&device);
        // The same parameter ids with other values: a model after a step.
        let b = a.clone().map(&mut Shift(1.0));
        let c = a.clone().map(&mut Shift(-2.0));
        let mut ema = Ema::new(a.clone(), 0.9).unwrap();
        ema.update(&b, 0); // d = 0: a copy of b
        assert_eq!(weight(ema.model()), weight(&b));
        ema.update(&c, 3); // d = 1 - 4^-0.75 = 0.6464
        let d = 1.0 - 4f64.powf(-0.75);
        for ((e, x), y) in weight(ema.model()).iter().zip(weight(&b)).zip(weight(&c)) {
            let want = d * f64::from(x) + (1.0 - d) * f64::from(y);
            assert!((f64::from(*e) - want).abs() < 1e-6, "{e} against {want}");
        }
        let before = weight(ema.model());
        ema.update(&b, 1_000_000); // capped at 0.9
        for ((e, x), y) in weight(ema.model()).iter().zip(before).zip(weight(&b)) {
            let want = 0.9 * f64::from(x) + 0.1 * f64::from(y);
            assert!((f64::from(*e) - want).abs() < 1e-6, "{e} against {want}");
        }
        assert!(Ema::new(LinearConfig::new(1, 1).init(&device), 1.0).is_err());
        assert!(Ema::new(LinearConfig::new(1, 1).init(&device), -0.1).is_err());
    }

    struct Shift(f64);

    impl ModuleMapper for Shift {
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let s = self.0;
            param.map(|t| t.add_scalar(s))
        }
    }
}
