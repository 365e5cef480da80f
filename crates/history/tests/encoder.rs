//! Shapes, the episode-start rule, parameter count, determinism and gradients of `E_hist`.

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Distribution, Tensor};
use history::{HistoryConfig, window_indices};

#[test]
fn window_pads_the_episode_start_with_the_first_frame() {
    assert_eq!(window_indices(0, 32), vec![0; 32]);
    let w = window_indices(5, 32);
    assert_eq!(&w[..27], &[0; 27]);
    assert_eq!(&w[26..], &[0, 1, 2, 3, 4, 5]);
    assert_eq!(window_indices(40, 32), (9..=40).collect::<Vec<_>>());
    assert_eq!(window_indices(31, 32), (0..=31).collect::<Vec<_>>());
}

#[test]
fn parameter_count_matches_the_architecture() {
    let device = Device::flex();
    let enc = HistoryConfig::paper().init(&device);
    let lin = |i: usize, o: usize| i * o + o;
    let (h, k) = (256, 3);
    let block = 2 * h + (h * k + h) + lin(h, h); // LayerNorm gamma/beta, depthwise conv, pointwise
    let want = lin(128, h) + lin(h, h) + 3 * block + lin(4 * h, 512) + lin(512, 256) + lin(256, 6);
    assert_eq!(enc.num_params(), want);
}

#[test]
fn the_current_frame_and_the_order_matter() {
    let device = Device::flex();
    let enc = HistoryConfig::paper().init(&device);
    let z = Tensor::<3>::random([1, 32, 128], Distribution::Normal(0.0, 1.0), &device);
    let base: Vec<f32> = enc.forward(z.clone()).c_tac.into_data().try_to_vec().unwrap();
    // Reversing time changes the summary (the network is not a bag of frames).
    let reversed = z.clone().flip([1]);
    let rev: Vec<f32> = enc.forward(reversed).c_tac.into_data().try_to_vec().unwrap();
    assert!(base.iter().zip(&rev).any(|(a, b)| (a - b).abs() > 1e-4));
    // Batch rows are independent: a row computed alone equals the same row in a batch.
    let other = Tensor::<3>::random([1, 32, 128], Distribution::Normal(0.0, 1.0), &device);
    let both: Vec<f32> = enc.forward(Tensor::cat(vec![z, other], 0)).c_tac.into_data().try_to_vec().unwrap();
    assert!(base.iter().zip(&both[..256]).all(|(a, b)| (a - b).abs() < 1e-5));
}

#[test]
fn gradients_reach_the_input_and_every_parameter() {
    let device = Device::flex().autodiff();
    let enc = HistoryConfig::paper().init(&device);
    let z = Tensor::<3>::random([2, 32, 128], Distribution::Normal(0.0, 1.0), &device).require_grad();
    let out = enc.forward(z.clone());
    let loss = out.c_tac.square().mean() + out.contact_logits.mean();
    let mut grads = loss.backward();
    assert!(z.grad(&grads).is_some());
    let params = GradientsParams::from_module(&mut grads, &enc);
    // Weight and bias of 2 input-projection, 2 readout and 1 head Linear layers, and of each
    // block's LayerNorm, depthwise Conv1d and pointwise Linear: 2 * (5 + 3 * 3) = 28 tensors.
    assert_eq!(params.len(), 28);
}

#[test]
fn pooling_is_last_mean_max_std_per_channel() {
    let device = burn::tensor::Device::flex();
    // One sample, T = 4, two channels: [1, 2, 3, 10] and [-1, -1, -1, -1].
    let x = burn::tensor::Tensor::<3>::from_data(
        burn::tensor::TensorData::new(vec![1.0f32, -1.0, 2.0, -1.0, 3.0, -1.0, 10.0, -1.0], [1, 4, 2]),
        &device,
    );
    let p: Vec<f32> = history::temporal_pool(x).into_data().try_to_vec().unwrap();
    let var: f32 = [1.0f32, 2.0, 3.0, 10.0].iter().map(|v| (v - 4.0) * (v - 4.0)).sum::<f32>() / 4.0;
    let eps = history::STD_EPS as f32;
    let want = [10.0, -1.0, 4.0, -1.0, 10.0, -1.0, (var + eps).sqrt(), eps.sqrt()];
    for (g, w) in p.iter().zip(want) {
        assert!((g - w).abs() < 1e-5, "{p:?} vs {want:?}");
    }
}
