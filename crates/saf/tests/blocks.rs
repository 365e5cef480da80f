//! The interpolation matrices against burn's own bilinear forward, their gradients, and the
//! pixel-unshuffle appearance encoder.

use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use saf::appearance::{AppearanceEncoder, PixelUnshuffleEncoder};
use saf::resize::{BilinearResize, bilinear_matrix};

#[test]
fn matrix_rows_sum_to_one_and_equal_sizes_are_the_identity() {
    for (n_in, n_out) in [(35, 14), (20, 8), (7, 35), (5, 20), (35, 7), (20, 4)] {
        let m = bilinear_matrix(n_in, n_out);
        for row in m.chunks(n_in) {
            assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        }
    }
    let id = bilinear_matrix(6, 6);
    for i in 0..6 {
        for j in 0..6 {
            assert_eq!(id[i * 6 + j], if i == j { 1.0 } else { 0.0 });
        }
    }
}

#[test]
fn matrices_equal_burns_bilinear_forward() {
    let device = Device::flex();
    // SAF's resizes: grids to the appearance grid (paper 14 x 8, tiny 7 x 4) and the decoder's 7 x 5 -> 35 x 20.
    for (input, output) in [([35, 20], [14, 8]), ([35, 20], [7, 4]), ([7, 5], [35, 20])] {
        let x = Tensor::<4>::random([2, 3, input[0], input[1]], Distribution::Normal(0.0, 1.0), &device);
        let ours: Vec<f32> =
            BilinearResize::new(input, output, &device).forward(x.clone()).into_data().try_to_vec().unwrap();
        let opts =
            InterpolateOptions::new(InterpolateMode::Bilinear).with_align_corners(false).with_output_size(output);
        let burn: Vec<f32> = interpolate(x, opts).into_data().try_to_vec().unwrap();
        let max = ours.iter().zip(&burn).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(max < 1e-5, "{input:?} -> {output:?}: max diff {max}");
    }
}

#[test]
fn the_matrix_resize_is_differentiable() {
    let device = Device::flex().autodiff();
    let x = Tensor::<4>::ones([1, 1, 7, 5], &device).require_grad();
    let y = BilinearResize::new([7, 5], [35, 20], &device).forward(x.clone());
    let grads = y.sum().backward();
    let g: Vec<f32> = x.grad(&grads).unwrap().into_data().try_to_vec().unwrap();
    // Every output pixel distributes weight 1 over the inputs: the gradient sums to 35 * 20.
    assert!((g.iter().sum::<f32>() - 700.0).abs() < 1e-3);
    assert!(g.iter().all(|&v| v > 0.0));
}

#[test]
fn pixel_unshuffle_has_48_channels_at_16x() {
    let device = Device::flex();
    let enc = PixelUnshuffleEncoder;
    let img = Tensor::<4>::random([1, 3, 224, 128], Distribution::Uniform(0.0, 1.0), &device);
    assert_eq!(enc.encode(img).dims(), [1, 48, 14, 8]);
    // One bright 4 x 4 block of red at pooled pixel (dy, dx) = (1, 2) of output cell (0, 0).
    let mut v = vec![0.0f32; 3 * 16 * 16];
    for y in 4..8 {
        for x in 8..12 {
            v[y * 16 + x] = 1.0; // channel 0 (red)
        }
    }
    let out: Vec<f32> =
        enc.encode(Tensor::from_data(TensorData::new(v, [1, 3, 16, 16]), &device)).into_data().try_to_vec().unwrap();
    assert_eq!(out.len(), 48);
    for (ch, &val) in out.iter().enumerate() {
        assert_eq!(val, if ch == 4 + 2 { 1.0 } else { 0.0 }, "channel {ch}");
    }
}
