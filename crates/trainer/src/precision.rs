//! Training precision: f32, or bf16 compute with f32 master weights.
//!
//! burn has no autocast, and a device's default float dtype is fixed once per process. So bf16
//! here is mixed precision done by hand, the way PyTorch's bf16 autocast behaves: the model, its
//! optimizer moments, the clipping and the checkpoints stay f32; every step runs forward and
//! backward on a **bf16 replica** (each float parameter detached, cast, and made a new leaf under
//! the same parameter id), the models cast their inputs and tables to their parameters' dtype,
//! the loss is taken in f32 on outputs cast back, and the bf16 gradients are cast to f32 before
//! they reach the f32 weights. bf16 needs no loss scaling (it has f32's exponent range).
//!
//! Supported where the backend computes bf16: burn's flex CPU backend does (slower than f32 on a
//! CPU without bf16 arithmetic: it is there for parity with GPU runs and for memory), CUDA does,
//! wgpu depends on the adapter (Mesa lavapipe: no). Elsewhere the run is refused at the start.

use std::fmt;
use std::str::FromStr;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::{DType, Device, FloatDType, Tensor};

use crate::TrainError;

/// The float precision of a run's forward and backward passes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Precision {
    /// Everything f32 (the default).
    #[default]
    F32,
    /// bf16 compute, f32 master weights, optimizer state and checkpoints.
    Bf16,
}

impl Precision {
    /// The names `train.precision` accepts.
    pub const NAMES: [&'static str; 2] = ["f32", "bf16"];

    /// The compute dtype.
    pub fn dtype(self) -> DType {
        match self {
            Precision::F32 => DType::F32,
            Precision::Bf16 => DType::BF16,
        }
    }

    /// Refuses a precision `device` cannot compute in.
    pub fn check(self, device: &Device) -> Result<(), TrainError> {
        if self == Precision::F32 || device.supports_dtype(self.dtype()) {
            return Ok(());
        }
        Err(TrainError::Data {
            what: "train.precision".into(),
            detail: format!("the device {device:?} has no {self} arithmetic; use f32 or another --device"),
        })
    }

    /// The precision a run's `train.precision` names on `device`: `f32`, `bf16` (refused where
    /// the device has no bf16 arithmetic), or `auto` (bf16 where the backend supports it, as the paper trains,
    /// f32 on the CPU).
    pub fn resolve(name: &str, device: &Device) -> Result<Self, TrainError> {
        if name == "auto" {
            let cpu = device.clone().without_autodiff() == Device::flex();
            return Ok(if !cpu && device.supports_dtype(DType::BF16) { Precision::Bf16 } else { Precision::F32 });
        }
        let p: Precision = name.parse()?;
        p.check(device)?;
        Ok(p)
    }

    /// Whether steps need a cast replica (anything but f32).
    pub fn is_mixed(self) -> bool {
        self != Precision::F32
    }
}

impl fmt::Display for Precision {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Precision::F32 => "f32",
            Precision::Bf16 => "bf16",
        })
    }
}

impl FromStr for Precision {
    type Err = TrainError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "f32" => Ok(Precision::F32),
            "bf16" => Ok(Precision::Bf16),
            other => Err(TrainError::Data {
                what: "train.precision".into(),
                detail: format!("`{other}`: expected one of {}, or auto", Precision::NAMES.join(", ")),
            }),
        }
    }
}

/// Float parameters as new autodiff leaves in `dtype` (frozen ones stay frozen), ids kept.
struct Replicate {
    dtype: DType,
}

impl ModuleMapper for Replicate {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let dtype = self.dtype;
        param.map(|t| {
            let tracked = t.is_require_grad();
            // Untracked before the cast, so the cast output is a leaf that can require grad.
            let t = t.detach().set_require_grad(false);
            let t = if t.dtype() == dtype { t } else { t.cast(FloatDType::from(dtype)) };
            if tracked { t.require_grad() } else { t }
        })
    }
}

/// A replica of `model` whose float parameters are new autodiff leaves in `precision`'s dtype,
/// with the same parameter ids, so its gradients apply to `model`. Plain (non-autodiff) modules
/// come back cast, for evaluation in the same precision.
pub fn replica<M: Module>(model: &M, precision: Precision) -> M {
    model.clone().map(&mut Replicate { dtype: precision.dtype() })
}

struct GradsToF32<'a> {
    grads: &'a mut GradientsParams,
}

impl ModuleVisitor for GradsToF32<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.remove::<D>(param.id) {
            self.grads.register::<D>(param.id, to_f32(g));
        }
    }
}

/// Casts every gradient of `model`'s parameters in `grads` to f32 (the master weights' dtype).
pub fn grads_to_f32<M: Module>(model: &M, grads: &mut GradientsParams) {
    model.visit(&mut GradsToF32 { grads });
}

/// `x` in `precision`'s dtype (no op when it already is).
pub fn to_compute<const D: usize>(x: Tensor<D>, precision: Precision) -> Tensor<D> {
    mot_generator::nn::cast_to(x, precision.dtype())
}

/// `x` in f32, where every loss is taken (no op when it already is).
pub fn to_f32<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    mot_generator::nn::cast_to(x, DType::F32)
}

#[cfg(test)]
mod tests {
    use burn::nn::LinearConfig;

    use super::*;

    #[test]
    fn a_bf16_generator_replica_computes_in_bf16_close_to_f32() {
        use agt_mask::Variant;
        use burn::tensor::Distribution;
        use mot_generator::config::MotConfig;
        use mot_generator::model::{JointInput, Mixing, MotModel};

        let device = Device::flex();
        let cfg = MotConfig::tiny();
        let model = MotModel::new(cfg, &device);
        let n = |s: [usize; 3]| Tensor::<3>::random(s, Distribution::Normal(0.0, 1.0), &device);
        let input = JointInput {
            video: Tensor::random([1, 48, 3, 4, 8], Distribution::Normal(0.0, 1.0), &device),
            video_t: vec![700.0],
            tactile: cfg.tactile.map(|t| n([1, 5, t.io_dim])),
            tactile_t: vec![400.0],
            action: n([1, 8, 7]),
            action_t: vec![300.0],
            context: n([1, 4, cfg.text_dim]),
            proprio: Tensor::random([1, 7], Distribution::Normal(0.0, 1.0), &device),
            history: Some(Tensor::random([1, 256], Distribution::Normal(0.0, 1.0), &device)),
        };
        let full = model.forward(input.clone(), Mixing::new(Variant::Agt)).unwrap().action;
        let half = replica(&model, Precision::Bf16);
        assert_eq!(half.dtype(), DType::BF16);
        let out = half.forward(input, Mixing::new(Variant::Agt)).unwrap().action;
        assert_eq!(out.dtype(), DType::BF16, "inputs and tables follow the parameters");
        let (a, b) =
            (to_f32(out).into_data().try_to_vec::<f32>().unwrap(), full.into_data().try_to_vec::<f32>().unwrap());
        let scale = b.iter().fold(0f32, |m, v| m.max(v.abs()));
        let err = a.iter().zip(&b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
        assert!(err > 0.0 && err < 0.05 * scale, "max error {err} of max |v| {scale}");
    }

    #[test]
    fn names_parse_and_bad_ones_are_named() {
        assert_eq!("bf16".parse::<Precision>().unwrap(), Precision::Bf16);
        assert_eq!(Precision::F32.to_string(), "f32");
        let e = "fp16".parse::<Precision>().unwrap_err().to_string();
        assert!(e.contains("fp16") && e.contains("bf16"), "{e}");
        assert!(Precision::Bf16.check(&Device::flex()).is_ok(), "flex computes bf16");
        let cpu = Device::flex().autodiff();
        assert_eq!(Precision::resolve("auto", &cpu).unwrap(), Precision::F32, "f32 on the CPU");
        assert_eq!(Precision::resolve("bf16", &cpu).unwrap(), Precision::Bf16, "unless asked");
        assert!(Precision::resolve("f16", &cpu).is_err());
    }

    #[test]
    fn a_bf16_replica_keeps_ids_and_its_gradients_land_on_the_f32_weights() {
        let device = Device::flex().autodiff();
        // Seeded: burn's own initialization draws from a process-wide generator, so the weights
        // (and how much the bf16 rounding of the gradient's terms cancels) changed from run to run.
        let model = crate::init::seeded(LinearConfig::new(4, 2).init(&device), 7).unwrap();
        let rep = replica(&model, Precision::Bf16);
        assert_eq!(rep.weight.id, model.weight.id);
        assert_eq!(rep.weight.val().dtype(), DType::BF16);
        assert_eq!(model.weight.val().dtype(), DType::F32, "the master stays f32");
        let x = Tensor::<2>::ones([3, 4], &device);
        let loss = to_f32(rep.forward(to_compute(x, Precision::Bf16))).square().mean();
        let mut grads = GradientsParams::from_grads(loss.backward(), &rep);
        assert_eq!(grads.get::<2>(model.weight.id).unwrap().dtype(), DType::BF16);
        grads_to_f32(&model, &mut grads);
        let g = grads.get::<2>(model.weight.id).unwrap();
        assert_eq!(g.dtype(), DType::F32);

        // The same gradient in f32, to bf16's precision (8 bits of mantissa).
        let x = Tensor::<2>::ones([3, 4], &device);
        let full = model.forward(x).square().mean().backward();
        let want = model.weight.val().grad(&full).unwrap();
        let (g, want) = (g.into_data().try_to_vec::<f32>().unwrap(), want.into_data().try_to_vec::<f32>().unwrap());
        for (a, b) in g.iter().zip(&want) {
            assert!((a - b).abs() <= 0.02 * b.abs().max(0.05), "{a} vs {b}");
        }
    }
}
