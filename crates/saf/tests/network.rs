//! E_SAF and R_tac: shapes at both presets, left/right weight sharing, and the frozen decoder
//! passing gradients to its input while its own parameters get none.

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Distribution, Tensor};
use saf::appearance::PixelUnshuffleEncoder;
use saf::network::{SafConfig, SafInput};

/// burn's seeded generator is process-wide: tests of this file that draw from it run one at a
/// time, so that a seeded test sees its own stream and not one interleaved with its neighbours'.
static RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn rng_lock() -> std::sync::MutexGuard<'static, ()> {
    RNG.lock().unwrap_or_else(|e| e.into_inner())
}

fn input(b: usize, h: usize, w: usize, device: &Device) -> SafInput {
    SafInput {
        image: Tensor::random([b, 2, 3, h, w], Distribution::Uniform(0.0, 1.0), device),
        force: Tensor::random([b, 2, 3, 35, 20], Distribution::Normal(0.0, 1.0), device),
        flow: Tensor::random([b, 2, 3, 35, 20], Distribution::Normal(0.0, 1.0), device),
    }
}

#[test]
fn shapes_at_the_tiny_and_paper_image_sizes() {
    let _rng = rng_lock();
    let device = Device::flex();
    let cfg = SafConfig::paper();
    let (enc, dec) = (cfg.init_encoder(&device), cfg.init_decoder(&device));
    for (h, w) in [(112, 64), (224, 128)] {
        let z = enc.forward(&PixelUnshuffleEncoder, input(2, h, w, &device));
        assert_eq!(z.dims(), [2, 128]);
        let r = dec.forward(z);
        assert_eq!((r.force.dims(), r.flow.dims(), r.wrench.dims()), ([2, 2, 3, 35, 20], [2, 2, 3, 35, 20], [2, 12]));
    }
}

#[test]
fn swapping_the_sides_swaps_the_per_side_features() {
    let _rng = rng_lock();
    // One set of per-side weights: the left features of the swapped input are exactly the right
    // features of the original. The bilateral fusion then knows which side is which.
    let device = Device::flex();
    let enc = SafConfig::paper().init_encoder(&device);
    let x = input(2, 112, 64, &device);
    let swapped =
        SafInput { image: x.image.clone().flip([1]), force: x.force.clone().flip([1]), flow: x.flow.clone().flip([1]) };
    let f = enc.side_features(&PixelUnshuffleEncoder, x.clone());
    let g = enc.side_features(&PixelUnshuffleEncoder, swapped.clone());
    assert_eq!(f.dims(), [2, 2, 64, 7, 4]);
    let f_flipped: Vec<f32> = f.flip([1]).into_data().try_to_vec().unwrap();
    let g: Vec<f32> = g.into_data().try_to_vec().unwrap();
    let max_diff = f_flipped.iter().zip(&g).map(|(p, q)| (p - q).abs()).fold(0f32, f32::max);
    assert!(max_diff <= 1e-6, "per-side features swap with the sides: {max_diff}");
    let a: Vec<f32> = enc.forward(&PixelUnshuffleEncoder, x).into_data().try_to_vec().unwrap();
    let b: Vec<f32> = enc.forward(&PixelUnshuffleEncoder, swapped).into_data().try_to_vec().unwrap();
    assert!(a.iter().zip(&b).any(|(p, q)| (p - q).abs() > 1e-6), "the latent is side-aware");
}

#[test]
fn a_frozen_decoder_passes_gradients_to_its_input_only() {
    let _rng = rng_lock();
    let device = Device::flex().autodiff();
    let dec = SafConfig::paper().init_decoder(&device).freeze();
    let z = Tensor::<2>::random([2, 128], Distribution::Normal(0.0, 1.0), &device).require_grad();
    let r = dec.forward(z.clone());
    let loss = r.force.square().mean() + r.flow.square().mean() + r.wrench.square().mean();
    let mut grads = loss.backward();
    let g: Vec<f32> = z.grad(&grads).expect("gradient reaches the latent").into_data().try_to_vec().unwrap();
    assert!(g.iter().any(|v| *v != 0.0));
    assert_eq!(GradientsParams::from_module(&mut grads, &dec).len(), 0);
}

#[test]
fn the_encoder_trains_end_to_end() {
    let _rng = rng_lock();
    // Gradients of the reconstruction reach the encoder, and Adam steps on them fit one batch:
    // the reconstruction error of force, flow and wrench (random targets, 16,824 values from a
    // 128-wide latent) falls by a fifth or more (a step that changes nothing leaves it where
    // it is; measured: 2.62 -> 1.89 after 40 steps).
    use burn::optim::AdamConfig;
    let device = Device::flex().autodiff();
    device.seed(3);
    let cfg = SafConfig::paper();
    let (mut enc, mut dec) = (cfg.init_encoder(&device), cfg.init_decoder(&device));
    let x = input(2, 112, 64, &device);
    let wrench = Tensor::<2>::random([2, 12], Distribution::Normal(0.0, 1.0), &device);
    let loss = |enc: &saf::network::SafEncoder, dec: &saf::network::SafDecoder| {
        let r = dec.forward(enc.forward(&PixelUnshuffleEncoder, x.clone()));
        (r.force - x.force.clone()).square().mean()
            + (r.flow - x.flow.clone()).square().mean()
            + (r.wrench - wrench.clone()).square().mean()
    };
    let (mut opt_e, mut opt_d) = (AdamConfig::new().init(), AdamConfig::new().init());
    let first = loss(&enc, &dec).into_scalar::<f32>();
    for step in 0..60 {
        let mut grads = loss(&enc, &dec).backward();
        let ge = GradientsParams::from_module(&mut grads, &enc);
        if step == 0 {
            assert!(!ge.is_empty(), "the encoder gets gradients through the decoder");
        }
        let gd = GradientsParams::from_module(&mut grads, &dec);
        enc = opt_e.step(3e-3, enc, ge);
        dec = opt_d.step(3e-3, dec, gd);
    }
    let last = loss(&enc, &dec).into_scalar::<f32>();
    assert!(last < 0.8 * first, "reconstruction loss {first} -> {last} after 60 Adam steps");
}

#[test]
fn the_folded_decoder_is_the_decoder() {
    let _rng = rng_lock();
    // The fold changes only the order of the sums: the reconstruction and the gradient it
    // sends back to the latent (what Stage 2's consistency term uses) agree to rounding.
    use saf::network::Reconstruct;
    let device = Device::flex().autodiff();
    device.seed(11);
    let dec = SafConfig::paper().init_decoder(&device).freeze();
    let folded = dec.fold();
    let z = Tensor::<2>::random([5, 128], Distribution::Normal(0.0, 2.0), &device).require_grad();
    let target = Tensor::<5>::random([5, 2, 3, 35, 20], Distribution::Normal(0.0, 1.0), &device);
    let run = |r: saf::network::SafReconstruction| {
        let loss = (r.force.clone() - target.clone()).square().mean()
            + (r.flow.clone() - target.clone()).square().mean()
            + r.wrench.clone().square().mean();
        let grads = loss.backward();
        let g: Vec<f32> = z.grad(&grads).expect("gradient reaches the latent").into_data().try_to_vec().unwrap();
        let out: Vec<f32> =
            Tensor::cat(vec![r.force.flatten::<1>(0, 4), r.flow.flatten::<1>(0, 4), r.wrench.flatten(0, 1)], 0)
                .into_data()
                .try_to_vec()
                .unwrap();
        (out, g)
    };
    let (a, ga) = run(dec.forward(z.clone()));
    let (b, gb) = run(folded.reconstruct(z.clone()));
    let scale = a.iter().fold(0f32, |m, v| m.max(v.abs()));
    let diff = a.iter().zip(&b).map(|(p, q)| (p - q).abs()).fold(0f32, f32::max);
    assert!(scale > 0.05, "outputs of a usable size: {scale}");
    assert!(diff <= 1e-5 * scale.max(1.0), "outputs agree: {diff} against {scale}");
    let gscale = ga.iter().fold(0f32, |m, v| m.max(v.abs()));
    let gdiff = ga.iter().zip(&gb).map(|(p, q)| (p - q).abs()).fold(0f32, f32::max);
    assert!(gscale > 0.0 && gdiff <= 1e-4 * gscale, "input gradients agree: {gdiff} against {gscale}");
}
