//! Frames per second of the Wan2.2 VAE encoder (`saf::wan_vae`) at the fixture's width 8 and
//! the real width 160 (Wan2.2-TI2V-5B), on 64 x 64 and 224 x 224 frames: the image path (one
//! frame) and a 5-frame video (two latent frames); and one Stage 2 chunk's clip as the
//! camera-pair video encoder sees it (`model.video_encoder = "wan_vae"`): 33 frames of the
//! simulator's two 64 px views side by side (64 x 128) to 9 latents. Seeded weights; the speed
//! does not depend on their values.
//!
//! Run: `cargo bench -p saf --bench wan_vae`.

use burn::tensor::{Device, Tensor};
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use saf::wan_vae::{WanVaeConfig, WanVaeEncoder};

fn bench(c: &mut Criterion) {
    let device = Device::flex();
    let mut group = c.benchmark_group("wan_vae_encode");
    group.sample_size(10);
    for width in [8usize, 160] {
        let enc = WanVaeEncoder::seeded(&WanVaeConfig::with_width(width), 1, &device).expect("a Wan2.2 config");
        for size in [64usize, 224] {
            for frames in [1usize, 5] {
                group.throughput(Throughput::Elements(frames as u64));
                let video = Tensor::<5>::zeros([1, 3, frames, size, size], &device);
                let id = BenchmarkId::from_parameter(format!("width{width}_{size}x{size}_{frames}frames"));
                group.bench_function(id, |b| b.iter(|| enc.encode(video.clone()).expect("encode").into_data()));
            }
        }
    }
    group.finish();
    let mut group = c.benchmark_group("wan_vae_chunk_clip");
    group.sample_size(10);
    for width in [8usize, 160] {
        let enc = WanVaeEncoder::seeded(&WanVaeConfig::with_width(width), 1, &device).expect("a Wan2.2 config");
        group.throughput(Throughput::Elements(33));
        let clip = Tensor::<5>::zeros([1, 3, 33, 64, 128], &device);
        let id = BenchmarkId::from_parameter(format!("width{width}_64x128_33frames"));
        group.bench_function(id, |b| b.iter(|| enc.encode(clip.clone()).expect("encode").into_data()));
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
