//! The Wan2.2 VAE encoder against `fixtures/wan-vae-encoder` (a width-8 build of the public
//! Wan2.2 classes, float64 reference): every debug point, `mu`, `logvar` and the normalized
//! latent of the three cases within 1e-4; the streaming (chunked, cached) encoder equal to the
//! whole-sequence one; strict loading.

use std::collections::HashMap;
use std::path::PathBuf;

use burn::tensor::{Device, Tensor, TensorData};
use saf::wan_vae::{LATENT_MEAN, LATENT_STD, WanVaeConfig, WanVaeEncoder, WanVaeError};
use safetensors::SafeTensors;

fn fixture(name: &str) -> Vec<u8> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/wan-vae-encoder").join(name);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn case() -> HashMap<String, (Vec<usize>, Vec<f32>)> {
    let bytes = fixture("case.safetensors");
    let st = SafeTensors::deserialize(&bytes).expect("case");
    st.tensors()
        .into_iter()
        .map(|(k, v)| {
            let data = v.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
            (k, (v.shape().to_vec(), data))
        })
        .collect()
}

fn tensor5(case: &HashMap<String, (Vec<usize>, Vec<f32>)>, k: &str, device: &Device) -> Tensor<5> {
    let (s, v) = &case[k];
    Tensor::from_data(TensorData::new(v.clone(), [s[0], s[1], s[2], s[3], s[4]]), device)
}

fn values(t: Tensor<5>) -> (Vec<usize>, Vec<f32>) {
    let dims = t.dims().to_vec();
    (dims, t.into_data().convert::<f32>().try_into_vec::<f32>().expect("f32"))
}

fn max_abs(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| f64::from((x - y).abs())).fold(0.0, f64::max)
}

fn encoder(device: &Device) -> WanVaeEncoder {
    WanVaeEncoder::from_safetensors(&WanVaeConfig::with_width(8), &fixture("weights.safetensors"), "weights", device)
        .expect("the fixture's weights load strictly")
}

#[test]
fn the_fixture_comparison_covers_every_stored_output_and_passes() {
    let diffs =
        saf::wan_vae::compare_fixture(&fixture("weights.safetensors"), &fixture("case.safetensors"), &Device::flex())
            .expect("compare");
    // 3 cases x (patchify, conv1, 4 stages, 3 middle, head, mu, logvar, latent) + the streamed latents.
    assert_eq!(diffs.len(), 3 * 13 + 1);
    for d in &diffs {
        assert!(d.max_abs <= saf::wan_vae::FIXTURE_TOLERANCE, "{}: {:.3e}", d.name, d.max_abs);
    }
}

#[test]
fn every_output_of_the_three_cases_matches_the_reference_within_1e_4() {
    let device = Device::flex();
    let (case, enc) = (case(), encoder(&device));
    let mut report = Vec::new();
    for name in ["video", "image", "video9"] {
        let trace = enc.encode_traced(tensor5(&case, &format!("{name}_in"), &device)).expect("encode");
        assert_eq!(trace.points.len(), 13, "every debug point");
        for (point, t) in trace.points {
            let key = match point {
                "mu" | "logvar" | "latent" => format!("{name}_{point}"),
                other => format!("dbg_{name}_{other}"),
            };
            let (dims, ours) = values(t);
            let (shape, reference) = &case[&key];
            assert_eq!(&dims, shape, "{key}: shape");
            let d = max_abs(&ours, reference);
            report.push(format!("{key}: {d:.2e}"));
            assert!(d <= 1e-4, "{key}: max abs diff {d:.3e} > 1e-4\n{}", report.join("\n"));
        }
    }
}

#[test]
fn the_normalization_constants_are_wan22s() {
    let case = case();
    let (_, mean) = &case["latent_mean"];
    let (_, std) = &case["latent_std"];
    assert_eq!(mean.as_slice(), LATENT_MEAN.as_slice());
    assert_eq!(std.as_slice(), LATENT_STD.as_slice());
}

#[test]
fn streaming_chunk_by_chunk_equals_the_whole_sequence() {
    let device = Device::flex();
    let (case, enc) = (case(), encoder(&device));
    let video = tensor5(&case, "video9_in", &device); // 9 frames: three chunks, so caches hold two real frames
    let whole = values(enc.encode(video.clone()).expect("whole"));
    let mut stream = enc.streaming();
    let mut latents = vec![stream.push(video.clone().narrow(2, 0, 1)).expect("frame 0")];
    for k in 0..2 {
        latents.push(stream.push(video.clone().narrow(2, 1 + 4 * k, 4)).expect("chunk"));
    }
    assert_eq!(stream.frames(), 9);
    let streamed = values(Tensor::cat(latents, 2));
    assert_eq!(streamed.0, whole.0);
    let d = max_abs(&streamed.1, &whole.1);
    assert!(d <= 1e-5, "streaming and whole-sequence latents differ by {d:.3e}");
    let reference = &case["video9_latent"].1;
    assert!(max_abs(&streamed.1, reference) <= 1e-4, "the streamed latents are the reference's");
}

#[test]
fn a_chunk_of_the_wrong_length_or_a_size_the_encoder_cannot_compress_is_named() {
    let device = Device::flex();
    let enc = encoder(&device);
    let err = |r: Result<Tensor<5>, WanVaeError>| r.expect_err("refused").to_string();
    let e = err(enc.encode(Tensor::zeros([1, 3, 4, 32, 32], &device)));
    assert!(e.contains("4 n + 1 frames") && e.contains("[1, 3, 4, 32, 32]"), "{e}");
    let e = err(enc.encode(Tensor::zeros([1, 3, 1, 32, 40], &device)));
    assert!(e.contains("multiples of 16"), "{e}");
    let e = err(enc.encode(Tensor::zeros([1, 1, 1, 32, 32], &device)));
    assert!(e.contains("3 colour channels"), "{e}");
    let mut stream = enc.streaming();
    let e = err(stream.push(Tensor::zeros([1, 3, 4, 32, 32], &device)));
    assert!(e.contains("frame 0 alone"), "{e}");
    stream.push(Tensor::zeros([1, 3, 1, 32, 32], &device)).expect("frame 0");
    let e = err(stream.push(Tensor::zeros([1, 3, 2, 32, 32], &device)));
    assert!(e.contains("4 frames"), "{e}");
}

#[test]
fn loading_is_strict_and_names_every_missing_unexpected_or_misshaped_key() {
    let device = Device::flex();
    let bytes = fixture("weights.safetensors");
    let st = SafeTensors::deserialize(&bytes).expect("weights");
    let mut tensors: Vec<(String, Vec<usize>, Vec<u8>)> =
        st.tensors().into_iter().map(|(k, v)| (k, v.shape().to_vec(), v.data().to_vec())).collect();
    // The whole VAE's decoder keys are skipped, not unexpected.
    tensors.push(("decoder.conv1.bias".into(), vec![2], vec![0; 8]));
    tensors.push(("encoder.extra.weight".into(), vec![2], vec![0; 8]));
    tensors.retain(|(k, _, _)| k != "encoder.middle.1.proj.bias");
    for (k, shape, data) in &mut tensors {
        if k == "conv1.bias" {
            *shape = vec![95];
            data.truncate(95 * 4);
        }
    }
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = tensors
        .iter()
        .map(|(k, s, d)| {
            (k.clone(), safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), d).expect("view"))
        })
        .collect();
    let edited = safetensors::serialize(views, None).expect("serialize");
    let e = WanVaeEncoder::from_safetensors(&WanVaeConfig::with_width(8), &edited, "edited.safetensors", &device)
        .expect_err("refused")
        .to_string();
    assert!(e.contains("edited.safetensors") && e.contains("width 8"), "{e}");
    assert!(e.contains("missing encoder.middle.1.proj.bias"), "{e}");
    assert!(e.contains("unexpected encoder.extra.weight"), "{e}");
    assert!(e.contains("conv1.bias: shape [95], expected [96]"), "{e}");
    assert!(!e.contains("decoder.conv1"), "{e}");
    // Another width names the mis-shaped keys.
    let e = WanVaeEncoder::from_safetensors(&WanVaeConfig::with_width(16), &bytes, "weights", &device)
        .expect_err("width 16")
        .to_string();
    assert!(e.contains("encoder.conv1.weight: shape [8, 12, 3, 3, 3], expected [16, 12, 3, 3, 3]"), "{e}");
}

#[test]
fn the_weight_table_is_the_references_and_the_real_width_is_160() {
    let shapes = WanVaeConfig::with_width(8).weight_shapes();
    let bytes = fixture("weights.safetensors");
    let st = SafeTensors::deserialize(&bytes).expect("weights");
    let mut stored: Vec<(String, Vec<usize>)> =
        st.tensors().into_iter().map(|(k, v)| (k, v.shape().to_vec())).collect();
    stored.sort();
    let mut ours = shapes.clone();
    ours.sort();
    assert_eq!(ours, stored, "86 keys, the same names and shapes");
    let real = WanVaeConfig::wan22();
    assert_eq!((real.dim, real.spatial_factor(), real.temporal_factor()), (160, 16, 4));
    let params: usize = real.weight_shapes().iter().map(|(_, s)| s.iter().product::<usize>()).sum();
    // 465,960 at width 8; the convs grow with the square of the width.
    let small: usize = shapes.iter().map(|(_, s)| s.iter().product::<usize>()).sum();
    assert_eq!(small, 465_960);
    assert!(params > 100_000_000, "{params}");
}

#[test]
/// The camera pair's video encoder: the VAE maps a 9-frame clip in `[0, 1]` causally to 3
/// latents whose first is frame 0 alone (what a robot encodes from its current images) and
/// whose later ones see the frames before them; the pixel unshuffle encodes each frame alone.
fn a_clips_first_latent_is_its_first_frame_alone_and_later_latents_are_causal() {
    use saf::appearance::{AppearanceEncoder, VideoEncoder};
    let device = Device::flex();
    let enc = VideoEncoder::build("wan_vae", 4, Some(&fixture("weights.safetensors")), "fixture", &device).unwrap();
    assert!(enc.is_causal() && enc.temporal_factor() == 4 && enc.channels() == 48);
    let n = 3 * 9 * 32 * 48;
    let pixels: Vec<f32> = (0..n).map(|i| ((i * 7919) % 1000) as f32 / 1000.0).collect();
    let clip = Tensor::<5>::from_data(TensorData::new(pixels.clone(), [1, 3, 9, 32, 48]), &device);
    let (dims, z) = values(enc.encode_clip(clip.clone()).unwrap());
    assert_eq!(dims, [1, 48, 3, 2, 3]);
    let frame0 = clip.clone().narrow(2, 0, 1).reshape([1, 3, 32, 48]);
    let alone = enc.encode(frame0).into_data().convert::<f32>().try_into_vec::<f32>().unwrap();
    let first: Vec<f32> = (0..48).flat_map(|c| z[c * 18..c * 18 + 6].to_vec()).collect();
    assert!(max_abs(&first, &alone) <= 1e-5, "latent 0 = frame 0 alone: {}", max_abs(&first, &alone));
    // Changing frame 8 changes latent 2 only; changing frame 1 changes latents 1 and 2.
    let perturbed = |frame: usize| {
        let mut p = pixels.clone();
        for c in 0..3 {
            let base = (c * 9 + frame) * 32 * 48;
            p[base..base + 32 * 48].iter_mut().for_each(|v| *v = 1.0 - *v);
        }
        values(enc.encode_clip(Tensor::from_data(TensorData::new(p, [1, 3, 9, 32, 48]), &device)).unwrap()).1
    };
    let changed = |z2: &[f32]| -> Vec<bool> {
        (0..3)
            .map(|f| (0..48).any(|c| (0..6).any(|j| (z[c * 18 + f * 6 + j] - z2[c * 18 + f * 6 + j]).abs() > 1e-6)))
            .collect()
    };
    assert_eq!(changed(&perturbed(8)), [false, false, true]);
    assert_eq!(changed(&perturbed(1)), [false, true, true]);
    // A clip the VAE cannot map (not 4 n + 1 frames) is an error, not a panic.
    assert!(enc.encode_clip(clip.narrow(2, 0, 8)).is_err());

    let pooled = VideoEncoder::build("pixel_unshuffle", 4, None, "cfg", &device).unwrap();
    let clip = Tensor::<5>::from_data(TensorData::new(pixels, [1, 3, 9, 32, 48]), &device);
    let (dims, z) = values(pooled.encode_clip(clip.clone()).unwrap());
    assert_eq!(dims, [1, 48, 9, 2, 3], "frame by frame: one latent per frame");
    let frame5 = clip.narrow(2, 5, 1).reshape([1, 3, 32, 48]);
    let alone = pooled.encode(frame5).into_data().convert::<f32>().try_into_vec::<f32>().unwrap();
    let fifth: Vec<f32> = (0..48).flat_map(|c| z[c * 54 + 5 * 6..c * 54 + 6 * 6].to_vec()).collect();
    assert_eq!(fifth, alone);
    let e = VideoEncoder::build("vqgan", 4, None, "model.video_encoder", &device).unwrap_err().to_string();
    assert!(e.contains("vqgan") && e.contains("wan_vae"), "{e}");
}
