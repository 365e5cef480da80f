//! Loss terms with their masks and weights: Stage 1 (SAF reconstruction) and Stage 2 (flow
//! matching on video, action and tactile latents, decoded tactile consistency, contact BCE).
//!
//! Every function takes tensors and returns a scalar `Tensor<1>` (shape `[1]`) or a struct of
//! named terms; all are differentiable on any autodiff device.
//!
//! # Panics
//! On shape mismatches between `pred` and `target` (a bug in the caller: these tensors are made
//! by the model and the data pipeline, never read from outside).

use burn::tensor::{Bool, Tensor};

use crate::flow::per_sample;

/// Scheduler-weighted MSE: per sample, the mean of `(pred - target)^2` over its valid elements
/// (`valid`: 1 = counted, 0 = excluded; `None` = all), times that sample's weight, averaged over
/// the batch. `weight`: `[B]`.
pub fn weighted_mse<const D: usize>(
    pred: Tensor<D>,
    target: Tensor<D>,
    weight: Tensor<1>,
    valid: Option<Tensor<D>>,
) -> Tensor<1> {
    assert_eq!(pred.dims(), target.dims(), "pred and target shapes differ");
    let b = pred.dims()[0];
    let err = (pred - target).square();
    let per_sample = match valid {
        None => err.flatten::<2>(1, D - 1).mean_dim(1),
        Some(m) => {
            let m = m.flatten::<2>(1, D - 1);
            let num = (err.flatten::<2>(1, D - 1) * m.clone()).sum_dim(1);
            num / m.sum_dim(1).clamp_min(1.0)
        }
    };
    (per_sample.reshape([b]) * weight).mean()
}

/// Video flow-matching loss on frames `1:` only (the anchor frame 0 is excluded).
/// `pred`, `target`: `[B, C, F, H, W]`; `weight`: `[B]`.
pub fn video_flow_loss(pred: Tensor<5>, target: Tensor<5>, weight: Tensor<1>) -> Tensor<1> {
    let f = pred.dims()[2];
    assert!(f >= 2, "the video loss needs at least one frame after the anchor");
    weighted_mse(pred.narrow(2, 1, f - 1), target.narrow(2, 1, f - 1), weight, None)
}

/// Tactile-latent flow-matching loss on indices `1:H` only (the anchor `T0` is excluded).
/// `pred`, `target`: `[B, 1 + H, D_tac]`; `weight`: `[B]`.
pub fn tactile_flow_loss(pred: Tensor<3>, target: Tensor<3>, weight: Tensor<1>) -> Tensor<1> {
    let n = pred.dims()[1];
    assert!(n >= 2, "the tactile loss needs at least one future token after the anchor");
    weighted_mse(pred.narrow(1, 1, n - 1), target.narrow(1, 1, n - 1), weight, None)
}

/// Action flow-matching loss with padded steps masked out (FastWAM's `action_is_pad`):
/// `pred`, `target`: `[B, T, A]`; `weight`: `[B]`; `is_pad`: `[B, T]`, `true` = padding past the
/// episode end. Each sample averages over its real steps only.
pub fn action_flow_loss(
    pred: Tensor<3>,
    target: Tensor<3>,
    weight: Tensor<1>,
    is_pad: Option<Tensor<2, Bool>>,
) -> Tensor<1> {
    let [b, t, a] = pred.dims();
    let valid = is_pad.map(|p| p.bool_not().float().reshape([b, t, 1]).expand([b, t, a]));
    weighted_mse(pred, target, weight, valid)
}

/// Plain MSE (mean over every element): the decoded tactile consistency term.
pub fn mse<const D: usize>(pred: Tensor<D>, target: Tensor<D>) -> Tensor<1> {
    assert_eq!(pred.dims(), target.dims(), "pred and target shapes differ");
    (pred - target).square().mean()
}

/// SmoothL1 (Huber with `beta`), mean over every element: `0.5 d^2 / beta` for `|d| < beta`,
/// else `|d| - 0.5 beta` (PyTorch's `smooth_l1_loss`).
pub fn smooth_l1<const D: usize>(pred: Tensor<D>, target: Tensor<D>, beta: f32) -> Tensor<1> {
    assert_eq!(pred.dims(), target.dims(), "pred and target shapes differ");
    let d = (pred - target).abs();
    let small = d.clone().lower_elem(beta);
    let quad = d.clone().square().mul_scalar(0.5 / beta);
    let lin = d.sub_scalar(0.5 * beta);
    lin.mask_where(small, quad).mean()
}

/// Numerically stable binary cross-entropy on logits with float targets in [0, 1], mean over
/// every element: `-(y log sigmoid(x) + (1 - y) log sigmoid(-x))`, through burn's overflow-safe
/// `log_sigmoid` (its backward is exact at `x = 0`, where a `max(x, 0) + log1p(exp(-|x|))` form
/// would take the subgradient of `|x|` and be off by 0.5).
pub fn bce_with_logits<const D: usize>(logits: Tensor<D>, targets: Tensor<D>) -> Tensor<1> {
    use burn::tensor::activation::log_sigmoid;
    assert_eq!(logits.dims(), targets.dims(), "logits and targets shapes differ");
    let pos = log_sigmoid(logits.clone()) * targets.clone();
    let neg = log_sigmoid(logits.neg()) * targets.neg().add_scalar(1.0);
    (pos + neg).neg().mean()
}

/// Stage 1 loss weights (paper, "Tactile Representation Pretraining").
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stage1Weights {
    /// Force field SmoothL1 weight (1.0).
    pub force: f32,
    /// Wrench SmoothL1 weight (1.5).
    pub wrench: f32,
    /// Flow SmoothL1 weight (1.0).
    pub flow: f32,
    /// SmoothL1 beta (1.0, PyTorch's default).
    pub beta: f32,
}

impl Stage1Weights {
    /// The paper's weights.
    pub fn paper() -> Self {
        Self { force: 1.0, wrench: 1.5, flow: 1.0, beta: 1.0 }
    }
}

/// Stage 1 terms; `total` is the weighted sum.
#[derive(Clone, Debug)]
pub struct Stage1Terms {
    /// SmoothL1 on the normalized force field.
    pub force: Tensor<1>,
    /// SmoothL1 on the normalized wrench.
    pub wrench: Tensor<1>,
    /// SmoothL1 on the normalized flow.
    pub flow: Tensor<1>,
    /// `1.0 force + 1.5 wrench + 1.0 flow`.
    pub total: Tensor<1>,
}

/// Predictions or targets of the tactile reconstructor (normalized units).
#[derive(Clone, Debug)]
pub struct TactileRecon {
    /// `[B, 2, 3, 35, 20]` (the SAF decoder's layout; any layout works if prediction and target
    /// share it: the loss is element-wise).
    pub force: Tensor<5>,
    /// Same layout as `force`.
    pub flow: Tensor<5>,
    /// `[B, 12]`.
    pub wrench: Tensor<2>,
}

/// The Stage 1 objective.
pub fn stage1_loss(pred: TactileRecon, target: TactileRecon, w: Stage1Weights) -> Stage1Terms {
    let force = smooth_l1(pred.force, target.force, w.beta);
    let wrench = smooth_l1(pred.wrench, target.wrench, w.beta);
    let flow = smooth_l1(pred.flow, target.flow, w.beta);
    let total =
        force.clone().mul_scalar(w.force) + wrench.clone().mul_scalar(w.wrench) + flow.clone().mul_scalar(w.flow);
    Stage1Terms { force, wrench, flow, total }
}

/// Stage 2 loss weights (paper, "TacWAM Training with Frozen Tactile Representation").
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stage2Weights {
    /// Video flow matching (1.0).
    pub video: f32,
    /// Action flow matching (1.0).
    pub action: f32,
    /// Tactile-latent flow matching (1.0).
    pub tac_latent: f32,
    /// Decoded tactile consistency through the frozen `R_tac` (0.5).
    pub tac_decoded: f32,
    /// Contact BCE on the history head (0.1).
    pub contact: f32,
}

impl Stage2Weights {
    /// The paper's weights.
    pub fn paper() -> Self {
        Self { video: 1.0, action: 1.0, tac_latent: 1.0, tac_decoded: 0.5, contact: 0.1 }
    }
}

/// Stage 2 terms; absent terms (a variant without that stream) are `None`.
#[derive(Clone, Debug)]
pub struct Stage2Terms {
    /// Video flow matching.
    pub video: Option<Tensor<1>>,
    /// Action flow matching.
    pub action: Tensor<1>,
    /// Tactile-latent flow matching.
    pub tac_latent: Option<Tensor<1>>,
    /// Decoded tactile consistency.
    pub tac_decoded: Option<Tensor<1>>,
    /// Contact BCE.
    pub contact: Option<Tensor<1>>,
    /// The weighted sum of the present terms.
    pub total: Tensor<1>,
}

impl Stage2Terms {
    /// Combines already computed terms with `w`.
    pub fn combine(
        w: Stage2Weights,
        video: Option<Tensor<1>>,
        action: Tensor<1>,
        tac_latent: Option<Tensor<1>>,
        tac_decoded: Option<Tensor<1>>,
        contact: Option<Tensor<1>>,
    ) -> Self {
        let mut total = action.clone().mul_scalar(w.action);
        for (term, weight) in
            [(&video, w.video), (&tac_latent, w.tac_latent), (&tac_decoded, w.tac_decoded), (&contact, w.contact)]
        {
            if let Some(t) = term {
                total = total + t.clone().mul_scalar(weight);
            }
        }
        Self { video, action, tac_latent, tac_decoded, contact, total }
    }

    /// `(name, value)` of every present term and the total, for logging.
    pub fn named(&self) -> Vec<(&'static str, f32)> {
        let scalar = |t: &Tensor<1>| t.clone().into_scalar::<f32>();
        let mut out = Vec::new();
        for (name, t) in [
            ("video", &self.video),
            ("tac_latent", &self.tac_latent),
            ("tac_decoded", &self.tac_decoded),
            ("contact", &self.contact),
        ] {
            if let Some(t) = t {
                out.push((name, scalar(t)));
            }
        }
        out.push(("action", scalar(&self.action)));
        out.push(("total", scalar(&self.total)));
        out
    }
}

/// Per-sample scheduler weights as a `[B]` tensor on `device`.
pub fn weight_tensor(weights: &[f32], device: &burn::tensor::Device) -> Tensor<1> {
    Tensor::<1>::from_floats(weights, device)
}

/// `[B] -> [B, 1, ..]` broadcast helper, exposed for trainers that weight custom terms.
pub fn broadcast_per_sample<const D: usize>(v: Tensor<1>) -> Tensor<D> {
    per_sample::<D>(v)
}
