//! The AGT invariants on the real model (random weights, `tiny` preset), and the fast path
//! against the joint sampler at both presets.

use agt_mask::Variant;
use burn::tensor::{Device, Tensor};
use losses::flow::FlowMatching;
use mot_generator::config::MotConfig;
use mot_generator::model::{JointInput, JointOutput, Mixing, MotError, MotModel};
use mot_generator::sampler::{ActionQuery, sample_actions, sample_joint};

fn normal<const D: usize>(shape: [usize; D], seed: u64, device: &Device) -> Tensor<D> {
    // Host-side draws so every tensor is reproducible whatever else runs.
    let n: usize = shape.iter().product();
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let v: Vec<f32> = (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 3.4
        })
        .collect();
    Tensor::from_data(burn::tensor::TensorData::new(v, shape), device)
}

struct Setup {
    device: Device,
    model: MotModel,
}

fn setup(cfg: MotConfig) -> Setup {
    let device = Device::flex();
    Setup { model: MotModel::new(cfg, &device), device }
}

/// A chunk of `frames` video frames on a 4 x 8 latent grid, 32 tactile futures, 32 actions.
fn input(s: &Setup, frames: usize, seed: u64) -> JointInput {
    let d = &s.device;
    let c = s.model.config();
    JointInput {
        video: normal([1, c.video.io_dim, frames, 4, 8], seed, d),
        video_t: vec![700.0],
        tactile: c.tactile.map(|t| normal([1, 33, t.io_dim], seed + 1, d)),
        tactile_t: vec![400.0],
        action: normal([1, 32, 7], seed + 2, d),
        action_t: vec![300.0],
        context: normal([1, 16, c.text_dim], seed + 3, d),
        proprio: normal([1, 7], seed + 4, d),
        history: Some(normal([1, c.history_dim], seed + 5, d)),
    }
}

fn max_diff<const D: usize>(a: &Tensor<D>, b: &Tensor<D>) -> f32 {
    (a.clone() - b.clone()).abs().max().into_scalar::<f32>()
}

fn run(s: &Setup, x: &JointInput, v: Variant) -> JointOutput {
    s.model.forward(x.clone(), Mixing::new(v)).unwrap()
}

/// Replaces the future part (`1:`) along `dim` with other values.
fn perturb_future<const D: usize>(x: &Tensor<D>, dim: usize, seed: u64, device: &Device) -> Tensor<D> {
    let n = x.dims()[dim];
    let other: Tensor<D> = normal(x.dims(), seed, device);
    Tensor::cat(vec![x.clone().narrow(dim, 0, 1), other.narrow(dim, 1, n - 1)], dim)
}

#[test]
fn agt_invariants_hold_and_attn_at_breaks_the_one_it_should() {
    let s = setup(MotConfig::tiny());
    let d = &s.device;
    let x = input(&s, 9, 10);
    let base = run(&s, &x, Variant::Agt);
    let tactile = x.tactile.clone().unwrap();

    let mut changed = Vec::new();
    // Future video, future touch, their timesteps, the history: actions must not move.
    let mut y = x.clone();
    y.video = perturb_future(&x.video, 2, 99, d);
    changed.push(("future video", y));
    let mut y = x.clone();
    y.tactile = Some(perturb_future(&tactile, 1, 98, d));
    changed.push(("future touch", y));
    let mut y = x.clone();
    y.video_t = vec![100.0];
    changed.push(("video timestep", y));
    let mut y = x.clone();
    y.tactile_t = vec![950.0];
    changed.push(("tactile timestep", y));
    let mut y = x.clone();
    y.history = Some(normal([1, 256], 97, d));
    changed.push(("history context", y));
    for (what, y) in &changed {
        let out = run(&s, y, Variant::Agt);
        let diff = max_diff(&out.action, &base.action);
        assert!(diff <= 1e-6, "agt: {what} moved the actions by {diff}");
    }
    // The perturbations are real: each moves something else.
    let moved = max_diff(&run(&s, &changed[1].1, Variant::Agt).tactile.unwrap(), base.tactile.as_ref().unwrap());
    assert!(moved > 1e-3, "future touch changes the tactile output ({moved})");
    let moved = max_diff(&run(&s, &changed[4].1, Variant::Agt).tactile.unwrap(), base.tactile.as_ref().unwrap());
    assert!(moved > 1e-3, "history changes the tactile output ({moved})");

    // Video ignores touch (anchor included) and actions; touch ignores actions.
    let mut y = x.clone();
    y.tactile = Some(normal(tactile.dims(), 96, d));
    y.action = normal([1, 32, 7], 95, d);
    y.action_t = vec![999.0];
    let out = run(&s, &y, Variant::Agt);
    assert!(max_diff(&out.video, &base.video) <= 1e-6, "video read touch or actions");
    let mut z = x.clone();
    z.action = y.action.clone();
    z.action_t = y.action_t.clone();
    let out = run(&s, &z, Variant::Agt);
    let diff = max_diff(&out.tactile.unwrap(), base.tactile.as_ref().unwrap());
    assert!(diff <= 1e-6, "touch read actions ({diff})");

    // Under attn_at the actions read T1:H, so the same perturbation must move them.
    let a = run(&s, &x, Variant::AttnAt);
    let b = run(&s, &changed[1].1, Variant::AttnAt);
    let diff = max_diff(&a.action, &b.action);
    assert!(diff > 1e-4, "attn_at: future touch should move the actions ({diff})");
}

fn fast_vs_joint(cfg: MotConfig, frames: usize, steps: usize, variant: Variant) -> f32 {
    let s = setup(cfg);
    let x = input(&s, frames, 20);
    let x = if variant.has_tactile() { x } else { JointInput { tactile: None, ..x } };
    let schedule = FlowMatching::default().inference_schedule(steps);
    let mixing = Mixing::new(variant);
    let joint = sample_joint(&s.model, x.clone(), &schedule, mixing).unwrap();
    let query = ActionQuery::anchors_of(&x);
    let fast = sample_actions(&s.model, query, &schedule, mixing).unwrap();
    let d = max_diff(&fast, &joint.action);
    eprintln!("{variant} {frames} frames {steps} steps: fast vs joint max abs {d:e}");
    d
}

#[test]
fn fast_path_equals_the_joint_sampler_tiny() {
    let d = fast_vs_joint(MotConfig::tiny(), 9, 20, Variant::Agt);
    assert!(d <= 1e-4, "tacwam tiny, 20 steps: {d}");
    let d = fast_vs_joint(MotConfig::tiny().without_tactile(), 9, 20, Variant::FastWam);
    assert!(d <= 1e-4, "fast_wam tiny: {d}");
}

#[test]
fn fast_path_equals_the_joint_sampler_paper_widths() {
    // Paper widths (video 3072 / 14336, tactile and action 1024 / 4096, 24 x 128 heads, text 4096)
    // with one layer, two latent frames and 3 steps, to fit a CPU test.
    let mut cfg = MotConfig::paper();
    cfg.layers = 1;
    let d = fast_vs_joint(cfg, 2, 3, Variant::Agt);
    assert!(d <= 1e-4, "tacwam paper widths: {d}");
}

#[test]
fn the_fast_path_is_refused_where_actions_read_the_future() {
    let s = setup(MotConfig::tiny());
    let x = input(&s, 9, 30);
    for v in [Variant::AttnAt, Variant::AttnVt, Variant::VtWam] {
        let r = s.model.prefill(
            x.video.clone().narrow(2, 0, 1),
            x.tactile.clone().map(|t| t.narrow(1, 0, 1)),
            x.context.clone(),
            x.proprio.clone(),
            Mixing::new(v),
            32,
        );
        match r {
            Err(MotError::Variant { variant, detail }) => {
                assert_eq!(variant, v);
                assert!(detail.contains("joint sampling"), "{detail}");
            }
            other => panic!("{v}: expected a refusal, got {:?}", other.map(|_| ())),
        }
    }
}

#[test]
fn vla_runs_on_the_anchor_frame_alone() {
    let s = setup(MotConfig::tiny().without_tactile());
    let x = input(&s, 1, 40);
    let x = JointInput { tactile: None, ..x };
    let out = s.model.forward(x.clone(), Mixing::new(Variant::Vla)).unwrap();
    assert_eq!(out.action.dims(), [1, 32, 7]);
    let nine = JointInput { video: normal([1, 48, 9, 4, 8], 41, &s.device), ..x };
    assert!(s.model.forward(nine, Mixing::new(Variant::Vla)).is_err(), "vla predicts no video frames");
}
