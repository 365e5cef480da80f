//! The Stage 2 model (generator, history encoder, text table) and objective (paper, "TacWAM Training with Frozen Tactile Representation"):
//! per-stream independent timesteps, clean anchors, the frozen `R_tac` decoding the predicted
//! clean tactile latents, the contact BCE on the history head; every noise draw is a function of
//! `(seed, step)` so a resumed run repeats an uninterrupted one.

use burn::tensor::{Device, Tensor, TensorData};
use losses::flow::{FlowMatching, TimestepDraw, add_noise, predicted_x0, velocity_target};
use losses::objective::{
    Stage2Terms, Stage2Weights, action_flow_loss, bce_with_logits, mse, tactile_flow_loss, video_flow_loss,
};
use mot_generator::model::{JointInput, JointOutput, Mixing, MotError};
use mot_generator::nn::cast_to;

use crate::precision::to_f32;
use mot_generator::text::TextEncoder;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use saf::network::Reconstruct;

use super::data::Stage2Batch;
use policy::Stage2Variant;

pub use policy::{Stage2Model, TEXT_VOCAB};

/// One step's noise: Gaussian draws and per-stream timesteps.
#[derive(Clone, Debug)]
pub struct Noise {
    /// Video noise, like the batch's video.
    pub video: Tensor<5>,
    /// Tactile noise, like the batch's tactile latents.
    pub tactile: Tensor<3>,
    /// Action noise.
    pub action: Tensor<3>,
    /// Video timesteps.
    pub t_video: TimestepDraw,
    /// Tactile timesteps.
    pub t_tactile: TimestepDraw,
    /// Action timesteps.
    pub t_action: TimestepDraw,
}

impl Noise {
    /// Samples `rows` of the draw (a data-parallel shard of the batch it was drawn for).
    pub fn rows(&self, rows: std::ops::Range<usize>) -> Self {
        let (start, n) = (rows.start, rows.len());
        let t = |d: &TimestepDraw| TimestepDraw {
            u: d.u[rows.clone()].to_vec(),
            sigma: d.sigma[rows.clone()].to_vec(),
            t: d.t[rows.clone()].to_vec(),
        };
        Self {
            video: self.video.clone().narrow(0, start, n),
            tactile: self.tactile.clone().narrow(0, start, n),
            action: self.action.clone().narrow(0, start, n),
            t_video: t(&self.t_video),
            t_tactile: t(&self.t_tactile),
            t_action: t(&self.t_action),
        }
    }
}

fn normals(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    losses::flow::standard_normals(rng, n)
}

fn draw_t(fm: FlowMatching, rng: &mut ChaCha8Rng, b: usize) -> TimestepDraw {
    let u: Vec<f64> = (0..b).map(|_| rng.random::<f64>()).collect();
    let sigma: Vec<f64> = u.iter().map(|&u| fm.phi(u)).collect();
    TimestepDraw {
        u: u.iter().map(|&x| x as f32).collect(),
        sigma: sigma.iter().map(|&s| s as f32).collect(),
        t: sigma.iter().map(|&s| fm.timestep(s) as f32).collect(),
    }
}

/// The noise of step `step` of a run seeded `seed`; each stream has its own generator.
pub fn draw_noise(batch: &Stage2Batch, seed: u64, step: u64, device: &Device) -> Noise {
    let fm = FlowMatching::default();
    let b = batch.action.dims()[0];
    let stream = |k: u64| seeding::rng(&[&seed.to_le_bytes(), &step.to_le_bytes(), &k.to_le_bytes()]);
    let tensor = |dims: Vec<usize>, rng: &mut ChaCha8Rng| -> TensorData {
        let n = dims.iter().product();
        TensorData::new(normals(rng, n), dims)
    };
    let (mut rv, mut rt, mut ra) = (stream(0), stream(1), stream(2));
    Noise {
        video: Tensor::from_data(tensor(batch.video.dims().to_vec(), &mut rv), device),
        tactile: Tensor::from_data(tensor(batch.tactile.dims().to_vec(), &mut rt), device),
        action: Tensor::from_data(tensor(batch.action.dims().to_vec(), &mut ra), device),
        t_video: draw_t(fm, &mut rv, b),
        t_tactile: draw_t(fm, &mut rt, b),
        t_action: draw_t(fm, &mut ra, b),
    }
}

fn keep_anchor<const D: usize>(clean: Tensor<D>, noisy: Tensor<D>, dim: usize) -> Tensor<D> {
    let n = clean.dims()[dim];
    if n <= 1 {
        return clean;
    }
    Tensor::cat(vec![clean.narrow(dim, 0, 1), noisy.narrow(dim, 1, n - 1)], dim)
}

/// The Stage 2 objective of one batch under `variant` (absent terms are `None`).
pub fn stage2_loss(
    model: &Stage2Model,
    decoder: &dyn Reconstruct,
    batch: Stage2Batch,
    noise: Noise,
    variant: Stage2Variant,
    weights: Stage2Weights,
) -> Result<Stage2Terms, MotError> {
    let device = batch.action.device();
    let fm = FlowMatching::default();
    let set = variant.losses();
    let sigma = |d: &TimestepDraw| Tensor::<1>::from_floats(d.sigma.as_slice(), &device);
    let weight = |d: &TimestepDraw| Tensor::<1>::from_floats(fm.weights(&d.t).as_slice(), &device);

    // Video: frame 0 clean; without future video only the anchor frame goes in.
    let video0 = batch.video.clone();
    let video_in = if set.video {
        keep_anchor(video0.clone(), add_noise(video0.clone(), noise.video.clone(), sigma(&noise.t_video)), 2)
    } else {
        video0.clone().narrow(2, 0, 1)
    };
    let tactile_x0 = batch.tactile.clone();
    let tactile_in = variant.has_tactile().then(|| {
        keep_anchor(
            tactile_x0.clone(),
            add_noise(tactile_x0.clone(), noise.tactile.clone(), sigma(&noise.t_tactile)),
            1,
        )
    });
    let action_in = add_noise(batch.action.clone(), noise.action.clone(), sigma(&noise.t_action));

    let (c_tac, contact) = match &model.history {
        Some(h) => {
            // The history encoder computes in the generator's precision (a bf16 replica's), the
            // loss in f32.
            let out = h.forward(cast_to(batch.history.clone(), model.mot.dtype()));
            let bce = set.contact.then(|| bce_with_logits(to_f32(out.contact_logits), batch.contact.clone()));
            (Some(out.c_tac), bce)
        }
        None => (None, None),
    };
    let prompts: Vec<&str> = batch.prompts.iter().map(String::as_str).collect();
    let context = model.text.encode(&prompts, &device)?;
    let input = JointInput {
        video: video_in,
        video_t: noise.t_video.t.clone(),
        tactile: tactile_in.clone(),
        tactile_t: noise.t_tactile.t.clone(),
        action: action_in,
        action_t: noise.t_action.t.clone(),
        context,
        proprio: batch.proprio.clone(),
        history: c_tac,
    };
    let out = model.mot.forward(input, Mixing::new(variant.mask()))?;
    // Losses in f32 whatever the compute precision (a no-op in f32).
    let out = JointOutput { video: to_f32(out.video), tactile: out.tactile.map(to_f32), action: to_f32(out.action) };

    let video = set.video.then(|| {
        video_flow_loss(out.video.clone(), velocity_target(video0.clone(), noise.video.clone()), weight(&noise.t_video))
    });
    let action = action_flow_loss(
        out.action,
        velocity_target(batch.action.clone(), noise.action.clone()),
        weight(&noise.t_action),
        Some(batch.action_is_pad.clone()),
    );
    let (mut tac_latent, mut tac_decoded) = (None, None);
    if let (Some(pred), Some(x_t)) = (out.tactile, tactile_in) {
        if set.tactile_latent {
            let target = velocity_target(tactile_x0.clone(), noise.tactile.clone());
            tac_latent = Some(tactile_flow_loss(pred.clone(), target, weight(&noise.t_tactile)));
        }
        if set.tactile_decoded {
            let [b, _, d] = pred.dims();
            let k = batch.decoded.len();
            let idx: Vec<i64> = batch.decoded.iter().map(|&i| i as i64).collect();
            let idx = Tensor::<1, burn::tensor::Int>::from_data(TensorData::new(idx, [k]), &device);
            let x0_hat = predicted_x0(x_t, pred, sigma(&noise.t_tactile)).select(1, idx).reshape([b * k, d]);
            let r = decoder.reconstruct(x0_hat);
            let m = mse(r.force, batch.target_force.clone())
                + mse(r.flow, batch.target_flow.clone())
                + mse(r.wrench, batch.target_wrench.clone());
            tac_decoded = Some(m.div_scalar(3.0));
        }
    }
    Ok(Stage2Terms::combine(weights, video, action, tac_latent, tac_decoded, contact))
}

/// The action term alone, computed the way the fast path samples: the anchors `V0`
/// and `T0` prefilled once, then the action expert on the noised chunk. Under a mask where the
/// actions read only the anchors and themselves (every variant with AGT) this is the joint
/// pass's action term to rounding, at a fraction of its cost: no future video or tactile
/// tokens, no history encoder, no `R_tac`. `train.action_steps` adds such steps between the
/// joint ones. Refused (as the fast path is) for masks where actions read more.
pub fn action_only_loss(
    model: &Stage2Model,
    batch: &Stage2Batch,
    noise: &Noise,
    variant: Stage2Variant,
) -> Result<Tensor<1>, MotError> {
    let device = batch.action.device();
    let fm = FlowMatching::default();
    let d = &noise.t_action;
    let sigma = Tensor::<1>::from_floats(d.sigma.as_slice(), &device);
    let weight = Tensor::<1>::from_floats(fm.weights(&d.t).as_slice(), &device);
    let video0 = batch.video.clone().narrow(2, 0, 1);
    let tactile0 = variant.has_tactile().then(|| batch.tactile.clone().narrow(1, 0, 1));
    let prompts: Vec<&str> = batch.prompts.iter().map(String::as_str).collect();
    let context = model.text.encode(&prompts, &device)?;
    let mot = &model.mot;
    let h = batch.action.dims()[1];
    let cache = mot.prefill(video0, tactile0, context, batch.proprio.clone(), Mixing::new(variant.mask()), h)?;
    let x_t = add_noise(batch.action.clone(), noise.action.clone(), sigma);
    let v = mot.action_step(&cache, x_t, mot.action_t_mod(&d.t), &mot.action_rope(h));
    Ok(action_flow_loss(
        to_f32(v),
        velocity_target(batch.action.clone(), noise.action.clone()),
        weight,
        Some(batch.action_is_pad.clone()),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stage2::cache::Shard;
    use crate::stage2::chunk::ChunkGeometry;
    use crate::stage2::data::{EpisodeLatents, Stage2Dataset};
    use burn::module::Module;
    use burn::optim::GradientsParams;
    use mot_generator::config::MotConfig;
    use rand::SeedableRng;

    fn dataset() -> Stage2Dataset {
        let n = 40;
        let mut s = Shard::default();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut put = |k: &str, shape: Vec<usize>| {
            let len: usize = shape.iter().product();
            s.tensors.insert(k.into(), (shape, normals(&mut rng, len)));
        };
        put("video", vec![n, 48, 4, 8]);
        put("z_tac", vec![n, 128]);
        put("force", vec![n, 2, 3, 35, 20]);
        put("flow", vec![n, 2, 3, 35, 20]);
        put("wrench", vec![n, 12]);
        put("joints", vec![n, 7]);
        put("actions", vec![n, 7]);
        s.tensors.insert("contact".into(), (vec![n], (0..n).map(|i| f32::from(u8::from(i > 20))).collect()));
        s.meta.insert("prompt".into(), "grasp the chip".into());
        Stage2Dataset::new(vec![EpisodeLatents::from_shard(s, "e").unwrap()], ChunkGeometry::paper(), 1)
    }

    fn tiny() -> MotConfig {
        let mut c = MotConfig::tiny();
        c.layers = 1;
        c
    }

    #[test]
    fn each_variant_optimizes_its_loss_set() {
        let device = backend::cpu();
        let ds = dataset();
        let decoder = saf::network::SafConfig::paper().init_decoder(&device);
        for v in Stage2Variant::ALL {
            let model = Stage2Model::new(tiny(), v, 16, &device);
            let batch = ds.batch(&[0, 30], &device);
            let noise = draw_noise(&batch, 42, 0, &device);
            let t = stage2_loss(&model, &decoder, batch, noise, v, Stage2Weights::paper()).unwrap();
            let set = v.losses();
            let present = (t.video.is_some(), t.tac_latent.is_some(), t.tac_decoded.is_some(), t.contact.is_some());
            assert_eq!(present, (set.video, set.tactile_latent, set.tactile_decoded, set.contact), "{v}");
            assert_eq!(model.history.is_some(), v == Stage2Variant::Tacwam, "{v}: history encoder only for tacwam");
            assert_eq!(model.mot.tactile.is_some(), v.has_tactile(), "{v}");
            assert!(t.total.into_scalar::<f32>().is_finite());
        }
        // And optimizes it: AdamW steps on one batch and its noise lower each variant's total,
        // and every expert the variant has gets a gradient from it.
        let ad = device.autodiff();
        let decoder = saf::network::SafConfig::paper().init_decoder(&ad).freeze();
        for v in Stage2Variant::ALL {
            let mut model = crate::init::seeded(Stage2Model::new(tiny(), v, 16, &ad), 5).unwrap();
            let mut optim = crate::optim::OptimConfig::paper().adamw();
            let batch = ds.batch(&[0, 30], &ad);
            let noise = draw_noise(&batch, 42, 0, &ad);
            let total = |model: &Stage2Model| {
                stage2_loss(model, &decoder, batch.clone(), noise.clone(), v, Stage2Weights::paper()).unwrap().total
            };
            let first = total(&model).into_scalar::<f32>();
            for step in 0..8 {
                let mut grads = total(&model).backward();
                if step == 0 {
                    assert!(
                        !GradientsParams::from_module(&mut grads, &model.mot.action).is_empty(),
                        "{v}: action expert"
                    );
                    assert!(
                        !GradientsParams::from_module(&mut grads, &model.mot.video).is_empty(),
                        "{v}: video expert"
                    );
                    if let Some(tactile) = &model.mot.tactile {
                        assert!(!GradientsParams::from_module(&mut grads, tactile).is_empty(), "{v}: tactile expert");
                    }
                    grads = total(&model).backward();
                }
                let grads = GradientsParams::from_grads(grads, &model);
                model = optim.step(1e-3, model, grads);
            }
            let last = total(&model).into_scalar::<f32>();
            assert!(last < 0.9 * first, "{v}: total {first} -> {last} after 8 steps");
        }
    }

    #[test]
    fn the_frozen_decoder_gets_no_gradient_but_passes_one_to_the_generator() {
        let device = backend::cpu().autodiff();
        let ds = dataset();
        let decoder = saf::network::SafConfig::paper().init_decoder(&device).freeze();
        let model = Stage2Model::new(tiny(), Stage2Variant::Tacwam, 16, &device);
        let batch = ds.batch(&[5, 25], &device);
        let noise = draw_noise(&batch, 42, 0, &device);
        let t = stage2_loss(&model, &decoder, batch, noise, Stage2Variant::Tacwam, Stage2Weights::paper()).unwrap();
        let mut grads = t.tac_decoded.unwrap().backward();
        assert_eq!(GradientsParams::from_module(&mut grads, &decoder).len(), 0, "R_tac stays frozen");
        let g = GradientsParams::from_module(&mut grads, &model.mot.tactile.unwrap());
        assert!(!g.is_empty(), "the decoded term trains the tactile expert");
    }

    #[test]
    fn the_action_only_step_is_the_joint_passs_action_term() {
        let device = backend::cpu();
        let ds = dataset();
        let decoder = saf::network::SafConfig::paper().init_decoder(&device);
        for v in Stage2Variant::ALL.into_iter().filter(|v| v.fast_path()) {
            let model = crate::init::seeded(Stage2Model::new(tiny(), v, 16, &device), 9).unwrap();
            let batch = ds.batch(&[3, 17, 31], &device);
            let noise = draw_noise(&batch, 42, 4, &device);
            let joint = stage2_loss(&model, &decoder, batch.clone(), noise.clone(), v, Stage2Weights::paper())
                .unwrap()
                .action
                .into_scalar::<f32>();
            let alone = action_only_loss(&model, &batch, &noise, v).unwrap().into_scalar::<f32>();
            assert!(joint > 0.1, "{v}: a real loss ({joint})");
            assert!((joint - alone).abs() <= 1e-5 * joint, "{v}: joint {joint}, action-only {alone}");
        }
    }

    #[test]
    fn noise_is_a_function_of_seed_and_step() {
        let device = backend::cpu();
        let ds = dataset();
        let batch = ds.batch(&[1, 2], &device);
        let a = draw_noise(&batch, 42, 7, &device);
        let b = draw_noise(&batch, 42, 7, &device);
        let c = draw_noise(&batch, 42, 8, &device);
        let v = |t: Tensor<3>| t.into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(v(a.action.clone()), v(b.action.clone()));
        assert_eq!(a.t_tactile, b.t_tactile);
        assert_ne!(v(a.action), v(c.action));
        assert_ne!(a.t_video.t, a.t_action.t, "independent timesteps per stream");
    }
}
