//! RDP's two levels on small random data: shapes, the decoder's causality, the tokenizer's round
//! trip on a fixed chunk after a short deterministic fit, and a latent diffusion fit whose loss
//! falls and whose DDIM samples stay in the normalized range.

use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams};
use burn::tensor::{Device, Distribution, Tensor};
use rdp::RdpConfig;

fn device() -> Device {
    backend::cpu()
}

/// burn's generator is global: tests that seed it run one at a time, so each run draws the
/// same numbers.
static RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn seeded(device: &Device, seed: u64) -> std::sync::MutexGuard<'static, ()> {
    let guard = RNG.lock().unwrap_or_else(|p| p.into_inner());
    device.seed(seed);
    guard
}

/// A smooth fixed chunk `[1, 32, 7]` in [-1, 1] and a tactile signal `[1, 32, 30]`.
fn fixed_chunk(device: &Device) -> (Tensor<3>, Tensor<3>) {
    let a: Vec<f32> = (0..32).flat_map(|t| (0..7).map(move |j| 0.8 * ((t as f32) * 0.1 + j as f32).sin())).collect();
    let tac: Vec<f32> = (0..32).flat_map(|t| (0..30).map(move |j| ((t * 3 + j) % 7) as f32 / 7.0 - 0.5)).collect();
    (
        Tensor::<1>::from_floats(a.as_slice(), device).reshape([1, 32, 7]),
        Tensor::<1>::from_floats(tac.as_slice(), device).reshape([1, 32, 30]),
    )
}

#[test]
fn the_decoder_is_causal_in_the_tactile_signal() {
    let d = device();
    let _rng = seeded(&d, 3);
    let at = RdpConfig::cpu(7, 30, 1, 37).tokenizer.init(&d).unwrap();
    let (a, tac) = fixed_chunk(&d);
    let code = at.code(at.encode(a).mean);
    let base = at.decode(code.clone(), tac.clone());
    // Change the tactile signal from step 20 on: steps 0..20 must not move, 20.. must.
    let bump = Tensor::<3>::ones([1, 12, 30], &d);
    let changed = Tensor::cat(vec![tac.clone().narrow(1, 0, 20), tac.narrow(1, 20, 12) + bump], 1);
    let other = at.decode(code, changed);
    let diff = (base - other).abs();
    let before = diff.clone().narrow(1, 0, 20).max().into_scalar::<f32>();
    let after = diff.narrow(1, 20, 12).max().into_scalar::<f32>();
    assert_eq!(before, 0.0);
    assert!(after > 1e-4, "{after}");
}

#[test]
fn bad_sizes_are_refused_with_the_reason() {
    let d = device();
    let mut c = RdpConfig::cpu(7, 30, 1, 37);
    c.tokenizer.horizon = 24;
    assert!(c.tokenizer.init(&d).unwrap_err().to_string().contains("multiple of 16"));
    let mut c = RdpConfig::cpu(7, 30, 1, 37);
    c.ldp.down_dims = vec![64, 128, 256, 512, 1024];
    let err = c.ldp.init(&d).map(|_| ()).unwrap_err().to_string();
    assert!(err.contains("8-step sequence cannot be halved 4 times"), "{err}");
    let ldp = RdpConfig::cpu(7, 30, 2, 37).ldp.init(&d).unwrap();
    let img = Tensor::<5>::zeros([1, 2, 3, 32, 32], &d);
    let err = ldp.condition(&[img], Tensor::<3>::zeros([1, 2, 37], &d)).unwrap_err().to_string();
    assert!(err.contains("1 camera streams") && err.contains("2 cameras"), "{err}");
}

#[test]
fn the_tokenizer_round_trips_a_fixed_chunk_after_a_short_fit() {
    let d = device().autodiff();
    let _rng = seeded(&d, 7);
    let cfg = RdpConfig::cpu(7, 30, 1, 37).tokenizer;
    let mut at = cfg.init(&d).unwrap();
    let (a, tac) = fixed_chunk(&d);
    let err0 = (at.reconstruct(a.clone(), tac.clone()) - a.clone()).abs().mean().into_scalar::<f32>();
    let mut optim = AdamWConfig::new().with_weight_decay(1e-4).init();
    let mut losses = Vec::new();
    for _ in 0..300 {
        let loss = at.loss(a.clone(), tac.clone());
        losses.push(loss.l1.clone().into_scalar::<f32>());
        let grads = GradientsParams::from_grads(loss.total.backward(), &at);
        at = optim.step(1e-3, at, grads);
    }
    let at = at.valid();
    let (a, tac) = fixed_chunk(&device());
    let err = (at.reconstruct(a.clone(), tac) - a).abs().mean().into_scalar::<f32>();
    assert!(losses[299] < 0.5 * losses[0], "L1 {} -> {}", losses[0], losses[299]);
    assert!(err < 0.1 && err < 0.3 * err0, "round trip mean |error| {err0} -> {err}");
}

#[test]
fn the_latent_diffusion_loss_falls_and_samples_stay_in_range() {
    let d = device().autodiff();
    let _rng = seeded(&d, 11);
    let mut cfg = RdpConfig::cpu(7, 30, 1, 37).ldp;
    cfg.camera.widths = vec![8, 16];
    cfg.down_dims = vec![16, 32, 64];
    cfg.step_embed_dim = 16;
    let mut ldp = cfg.init(&d).unwrap();
    // Two conditions, each with its own target latent in [-1, 1].
    let img: Vec<Tensor<5>> = vec![Tensor::<5>::random([2, 2, 3, 16, 16], Distribution::Normal(0.0, 1.0), &d)];
    let low = Tensor::<3>::random([2, 2, 37], Distribution::Normal(0.0, 1.0), &d);
    let target = Tensor::<3>::random([2, 8, 16], Distribution::Uniform(-0.9, 0.9), &d);
    let mut optim = AdamWConfig::new().init();
    // A fixed set of (noise, timestep) draws, cycled: the loss on them must fall.
    let steps = [[5usize, 60], [30, 90], [80, 12], [45, 2]];
    let noises: Vec<Tensor<3>> =
        (0..4).map(|_| Tensor::<3>::random([2, 8, 16], Distribution::Normal(0.0, 1.0), &d)).collect();
    let mut first = Vec::new();
    let mut last = Vec::new();
    for k in 0..240 {
        let noise = noises[k % 4].clone();
        let t = steps[k % 4];
        let cond = ldp.condition(&img, low.clone()).unwrap();
        let loss = ldp.loss(target.clone(), noise, &t, cond);
        let v = loss.clone().into_scalar::<f32>();
        if k < 4 {
            first.push(v);
        } else if k >= 236 {
            last.push(v);
        }
        let grads = GradientsParams::from_grads(loss.backward(), &ldp);
        ldp = optim.step(1e-3, ldp, grads);
    }
    let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
    assert!(mean(&last) < 0.3 * mean(&first), "loss {} -> {}", mean(&first), mean(&last));
    let ldp = ldp.valid();
    let dv = device();
    let img: Vec<Tensor<5>> = img.into_iter().map(|t| t.inner()).collect();
    let cond = ldp.condition(&img, low.inner()).unwrap();
    let x = ldp.sample(Tensor::<3>::random([2, 8, 16], Distribution::Normal(0.0, 1.0), &dv), cond);
    assert_eq!(x.dims(), [2, 8, 16]);
    // The last DDIM step returns the clipped clean estimate.
    assert!(x.abs().max().into_scalar::<f32>() <= 1.0 + 1e-6);
}
