//! Flow-matching samplers (paper, "Training and Inference"): the joint sampler (all streams denoised together,
//! anchors clamped clean) and the action-only fast path (anchors prefilled once, cached K/V,
//! precomputed timestep modulations, only the action expert per step).

use burn::tensor::Tensor;
use losses::flow::Schedule;

use crate::model::{JointInput, Mixing, MotError, MotModel};

/// What the joint sampler returns: the final clean estimates of every stream.
#[derive(Clone, Debug)]
pub struct JointSample {
    /// Actions `[B, H, 7]`.
    pub action: Tensor<3>,
    /// Video latents `[B, C, F, H, W]` (frame 0 = the anchor).
    pub video: Tensor<5>,
    /// Tactile latents `[B, 1 + H, 128]` (index 0 = the anchor).
    pub tactile: Option<Tensor<3>>,
}

fn step_future<const D: usize>(x: Tensor<D>, v: Tensor<D>, dim: usize, delta: f32) -> Tensor<D> {
    let n = x.dims()[dim];
    if n <= 1 {
        return x;
    }
    let anchor = x.clone().narrow(dim, 0, 1);
    let future = x.narrow(dim, 1, n - 1) + v.narrow(dim, 1, n - 1).mul_scalar(delta);
    Tensor::cat(vec![anchor, future], dim)
}

/// Joint sampling from `start` (anchors clean, futures and actions = noise; its timestep fields
/// are ignored) over `schedule`. Anchors stay clean every step.
pub fn sample_joint(
    model: &MotModel,
    start: JointInput,
    schedule: &Schedule,
    mixing: Mixing,
) -> Result<JointSample, MotError> {
    sample_joint_steered(model, start, schedule, mixing, |_, _, v| v)
}

/// Joint sampling whose action stream steps with `steer(k, x_k, v_k)` instead of the network's
/// velocity `v_k` (guidance such as real-time chunking's; the video and tactile streams step
/// with their own velocities).
pub fn sample_joint_steered(
    model: &MotModel,
    start: JointInput,
    schedule: &Schedule,
    mixing: Mixing,
    mut steer: impl FnMut(usize, &Tensor<3>, Tensor<3>) -> Tensor<3>,
) -> Result<JointSample, MotError> {
    let b = start.action.dims()[0];
    let mut x = start;
    for (k, &t) in schedule.timesteps.iter().enumerate() {
        let delta = schedule.deltas[k];
        x.video_t = vec![t; b];
        x.tactile_t = vec![t; b];
        x.action_t = vec![t; b];
        let v = model.forward(x.clone(), mixing)?;
        x.video = step_future(x.video, v.video, 2, delta);
        x.tactile = match (x.tactile, v.tactile) {
            (Some(t), Some(vt)) => Some(step_future(t, vt, 1, delta)),
            (t, _) => t,
        };
        let va = steer(k, &x.action, v.action);
        x.action = x.action + va.mul_scalar(delta);
    }
    Ok(JointSample { action: x.action, video: x.video, tactile: x.tactile })
}

/// Inputs of the action-only sampler.
#[derive(Clone, Debug)]
pub struct ActionQuery {
    /// The clean anchor frame `[B, C, 1, H, W]`.
    pub video0: Tensor<5>,
    /// The clean tactile anchor `[B, 1, 128]` (variants with touch).
    pub tactile0: Option<Tensor<3>>,
    /// Initial noise `[B, H, 7]`.
    pub noise: Tensor<3>,
    /// Text embeddings `[B, L, text_dim]`.
    pub context: Tensor<3>,
    /// Proprioception `[B, 7]`.
    pub proprio: Tensor<2>,
}

impl ActionQuery {
    /// The fast path's query for the chunk of a joint input: its anchors (video frame 0, tactile
    /// token 0), its actions as the initial noise, its context and proprioception; the fast
    /// path then samples what the joint sampler samples from `x`.
    pub fn anchors_of(x: &JointInput) -> Self {
        Self {
            video0: x.video.clone().narrow(2, 0, 1),
            tactile0: x.tactile.clone().map(|t| t.narrow(1, 0, 1)),
            noise: x.action.clone(),
            context: x.context.clone(),
            proprio: x.proprio.clone(),
        }
    }
}

/// The action-only fast path; `on_step(k, x_k, v_k)` sees each step's state and velocity.
pub fn sample_actions_with(
    model: &MotModel,
    query: ActionQuery,
    schedule: &Schedule,
    mixing: Mixing,
    mut on_step: impl FnMut(usize, &Tensor<3>, &Tensor<3>),
) -> Result<Tensor<3>, MotError> {
    sample_actions_steered(model, query, schedule, mixing, |k, x, v| {
        on_step(k, x, &v);
        v
    })
}

/// The action-only fast path stepping with `steer(k, x_k, v_k)` instead of the network's
/// velocity `v_k` (guidance such as real-time chunking's).
pub fn sample_actions_steered(
    model: &MotModel,
    query: ActionQuery,
    schedule: &Schedule,
    mixing: Mixing,
    mut steer: impl FnMut(usize, &Tensor<3>, Tensor<3>) -> Tensor<3>,
) -> Result<Tensor<3>, MotError> {
    let [b, h, _] = query.noise.dims();
    let cache = model.prefill(query.video0, query.tactile0, query.context, query.proprio, mixing, h)?;
    let rope = model.action_rope(h);
    // Timestep modulations of every step, computed before the loop.
    let mods: Vec<Tensor<4>> = schedule.timesteps.iter().map(|&t| model.action_t_mod(&vec![t; b])).collect();
    let mut x = query.noise;
    for (k, t_mod) in mods.into_iter().enumerate() {
        let v = steer(k, &x, model.action_step(&cache, x.clone(), t_mod, &rope));
        x = x + v.mul_scalar(schedule.deltas[k]);
    }
    Ok(x)
}

/// The action-only fast path (FastWAM's action-only inference: video anchors prefilled once).
pub fn sample_actions(
    model: &MotModel,
    query: ActionQuery,
    schedule: &Schedule,
    mixing: Mixing,
) -> Result<Tensor<3>, MotError> {
    sample_actions_with(model, query, schedule, mixing, |_, _, _| {})
}
