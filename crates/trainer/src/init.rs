//! Seeded, order-independent parameter initialization.
//!
//! burn 0.22.1 draws initial weights from one process-wide generator per backend, lazily, at a
//! parameter's first use: the values depend on what else ran first (another test thread, a
//! different access order), so `Device::seed(42)` alone does not make two runs start equal.
//! [`seeded`] re-draws every parameter from its own ChaCha8 stream keyed by `(seed, path)` with
//! burn's default distributions, and gives each parameter an id derived from its path, so a
//! model restored from a checkpoint matches the optimizer state saved with it.

use burn::module::{Module, ModuleMapper, Param, ParamId};
use burn::tensor::{Tensor, TensorData};

use crate::TrainError;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// FNV-1a 64 of a parameter path: its stable [`ParamId`].
pub fn path_id(path: &str) -> ParamId {
    ParamId::from(checkpoint::fnv64(path.as_bytes()))
}

/// What [`Reinit`] does to each parameter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Mode {
    /// Re-draw values and set path ids.
    Draw(u64),
    /// Keep values, set path ids.
    IdsOnly,
}

struct Reinit {
    mode: Mode,
    path: Vec<String>,
    containers: Vec<String>,
    /// fan-in of the last weight seen, per owning module path (bias uses its weight's fan-in).
    last_fan_in: Option<(String, usize)>,
    /// The first parameter whose values could not be read back, and why.
    failed: Option<(String, burn::tensor::DataError)>,
}

impl Reinit {
    fn new(mode: Mode) -> Self {
        Self { mode, path: Vec::new(), containers: Vec::new(), last_fan_in: None, failed: None }
    }
}

impl Reinit {
    fn fan_in(&mut self, owner: &str, name: &str, dims: &[usize]) -> usize {
        let container = self.containers.last().map(String::as_str).unwrap_or("");
        let is_conv = container.starts_with("Struct:Conv");
        let fan_in = match dims.len() {
            // A bias (or any vector) shares its layer's weight fan-in, else its own length.
            0 | 1 => match &self.last_fan_in {
                Some((o, f)) if o == owner => *f,
                _ => dims.first().copied().unwrap_or(1),
            },
            // Linear weights are stored [d_input, d_output].
            2 if !is_conv => dims[0],
            // Conv weights are [c_out, c_in / groups, k...].
            _ => dims[1..].iter().product(),
        };
        if name == "weight" || dims.len() >= 2 {
            self.last_fan_in = Some((owner.to_string(), fan_in));
        }
        fan_in.max(1)
    }
}

impl ModuleMapper for Reinit {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        self.path.push(name.to_string());
        self.containers.push(container_type.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
        self.containers.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (_, tensor, mapper) = param.consume();
        let path = self.path.join(".");
        let Mode::Draw(seed) = self.mode else {
            return Param::from_mapped_value(path_id(&path), tensor, mapper);
        };
        let dims = tensor.dims();
        let owner = self.path[..self.path.len().saturating_sub(1)].join(".");
        let name = self.path.last().cloned().unwrap_or_default();
        let fan_in = self.fan_in(&owner, &name, &dims);
        let device = tensor.device();
        let grad = tensor.is_require_grad();
        let old: Vec<f32> = match tensor.clone().into_data().convert::<f32>().try_into_vec::<f32>() {
            Ok(v) => v,
            Err(e) => {
                // Kept as it is; `seeded` reports the parameter instead of returning the model.
                self.failed.get_or_insert((path.clone(), e));
                return Param::from_mapped_value(path_id(&path), tensor, mapper);
            }
        };
        // Constant tensors (norm gains and biases, zero-initialized heads) keep their value.
        let constant = old.windows(2).all(|w| w[0] == w[1]);
        let values = if constant {
            old
        } else {
            let bound = 1.0 / (fan_in as f32).sqrt();
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ seeding::seed(&[path.as_bytes()]));
            (0..old.len()).map(|_| rng.random_range(-bound..=bound)).collect()
        };
        let mut fresh = Tensor::<D>::from_data(TensorData::new(values, dims), &device);
        if grad {
            fresh = fresh.require_grad();
        }
        Param::from_mapped_value(path_id(&path), fresh, mapper)
    }
}

/// Re-draws every float parameter of `module` deterministically from `seed` and sets path ids.
///
/// Non-constant tensors get burn's default `U(-1/sqrt(fan_in), 1/sqrt(fan_in))` (Kaiming
/// uniform with gain `1/sqrt(3)`, what `Linear` and `Conv*` use), with the fan-in of a Linear
/// weight `[d_in, d_out]` being `d_in`, of a conv weight `[c_out, c_in/g, k..]` being
/// `c_in/g * prod(k)`, and of a bias its layer's. Constant tensors (LayerNorm gamma = 1,
/// beta = 0) are kept.
///
/// # Errors
/// [`TrainError::ReadBack`] naming the first parameter whose values burn could not hand back
/// (a model is never returned half re-drawn).
pub fn seeded<M: Module>(module: M, seed: u64) -> Result<M, TrainError> {
    let mut reinit = Reinit::new(Mode::Draw(seed));
    let module = module.map(&mut reinit);
    match reinit.failed {
        None => Ok(module),
        Some((path, source)) => Err(TrainError::ReadBackParam { path, source }),
    }
}

/// Sets every parameter's id from its path, keeping values (use after loading weights, so an
/// optimizer state saved with them applies).
pub fn with_path_ids<M: Module>(module: M) -> M {
    module.map(&mut Reinit::new(Mode::IdsOnly))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::list_param_ids;
    use burn::nn::conv::{Conv2d, Conv2dConfig};
    use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
    use burn::tensor::Device;

    #[derive(Module, Debug)]
    struct Net {
        fc: Linear,
        conv: Conv2d,
        norm: LayerNorm,
    }

    fn net(device: &Device) -> Net {
        Net {
            fc: LinearConfig::new(16, 8).init(device),
            conv: Conv2dConfig::new([4, 6], [3, 3]).init(device),
            norm: LayerNormConfig::new(8).init(device),
        }
    }

    fn values<const D: usize>(p: &Param<Tensor<D>>) -> Vec<f32> {
        p.val().into_data().convert::<f32>().try_into_vec::<f32>().unwrap()
    }

    #[test]
    fn same_seed_same_weights_regardless_of_global_rng() {
        let device = Device::flex();
        let a = seeded(net(&device), 42).unwrap();
        let _noise = Tensor::<2>::random([64, 64], burn::tensor::Distribution::Default, &device);
        let b = seeded(net(&device), 42).unwrap();
        let c = seeded(net(&device), 43).unwrap();
        assert_eq!(values(&a.fc.weight), values(&b.fc.weight));
        assert_eq!(values(&a.conv.weight), values(&b.conv.weight));
        assert_ne!(values(&a.fc.weight), values(&c.fc.weight));
        assert_eq!(list_param_ids(&a), list_param_ids(&b), "ids come from paths");
        assert_eq!(list_param_ids(&a)[0], path_id("fc.weight"));
    }

    #[test]
    fn distributions_follow_the_fan_in() {
        let device = Device::flex();
        let m = seeded(net(&device), 7).unwrap();
        let max_abs = |v: Vec<f32>| v.iter().fold(0f32, |m, x| m.max(x.abs()));
        let fc = max_abs(values(&m.fc.weight));
        assert!(fc <= 0.25 && fc > 0.2, "fc bound 1/sqrt(16): {fc}");
        let fcb = max_abs(values(m.fc.bias.as_ref().unwrap()));
        assert!(fcb <= 0.25, "bias uses the weight fan-in: {fcb}");
        let conv = max_abs(values(&m.conv.weight));
        let bound = 1.0 / 36f32.sqrt();
        assert!(conv <= bound && conv > 0.8 * bound, "conv bound 1/sqrt(4*9): {conv}");
        assert!(values(&m.norm.gamma).iter().all(|&g| g == 1.0), "constant gamma kept");
    }

    #[test]
    fn ids_only_keeps_values() {
        let device = Device::flex();
        let m = net(&device);
        let before = values(&m.fc.weight);
        let m = with_path_ids(m);
        assert_eq!(values(&m.fc.weight), before);
        assert_eq!(list_param_ids(&m)[0], path_id("fc.weight"));
    }

    #[test]
    fn require_grad_survives_on_autodiff() {
        let device = Device::flex().autodiff();
        let m = seeded(net(&device), 1).unwrap();
        assert!(m.fc.weight.val().is_require_grad());
    }
}
