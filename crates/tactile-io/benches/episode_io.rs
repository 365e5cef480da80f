//! Write and read throughput of 300-frame episodes, in frames/s and MB/s.
//!
//! "Frame" here is a tactile frame: both sensors' rectified images, force and flow fields and
//! wrenches (the four tactile channels). The episodes hold only those streams: each case writes
//! through `EpisodeWriter::write_tactile` and reads back through the validating sample stream,
//! which checks the file CRC, decompresses, checks chunk CRCs, decodes and validates every value.
//! Two tactile image sizes: `tiny` (64 x 112) and `paper` (128 x 224).
//!
//! Run: `cargo bench -p tactile-io --bench episode_io`. The read path runs on one thread.

use std::io::Cursor;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use tactile_io::demo::DemoConfig;
use tactile_io::episode::{EpisodeReader, EpisodeWriter, Sample, WriterConfig};
use tactile_io::payload::{EpisodeOutcome, Side};

const N_FRAMES: u32 = 300;

fn write_tactile_episode(demo: &DemoConfig) -> Vec<u8> {
    let frames: Vec<_> = demo.frames().collect();
    let mut w = EpisodeWriter::new(Cursor::new(Vec::new()), "bench.mcap", demo.meta(), &WriterConfig::default())
        .expect("writer");
    for f in &frames {
        for side in Side::BOTH {
            w.write_tactile(side, f.time, f.tactile.sensor(side)).expect("write");
        }
    }
    w.finish(&EpisodeOutcome::default()).expect("finish").into_inner()
}

/// Raw payload bytes of one tactile frame (both images + both field messages' floats).
fn payload_bytes(demo: &DemoConfig) -> u64 {
    let (w, h) = demo.tactile_wh;
    let image = u64::from(w * h * 3);
    let fields = (2 * 2100 + 6) * 4;
    2 * (image + fields as u64)
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("tactile_episode_300");
    group.sample_size(10);
    for (name, geometry) in [("tiny", DemoConfig::tiny()), ("paper", DemoConfig::paper())] {
        let demo = DemoConfig { n_frames: N_FRAMES, ..geometry };
        let frames: Vec<_> = demo.frames().collect();
        let bytes = write_tactile_episode(&demo);
        eprintln!(
            "{name}: {} payload bytes per tactile frame, file {} bytes for {N_FRAMES} frames",
            payload_bytes(&demo),
            bytes.len()
        );
        group.throughput(Throughput::Elements(u64::from(N_FRAMES)));
        group.bench_with_input(BenchmarkId::new("write_frames", name), &frames, |b, frames| {
            b.iter(|| {
                let mut w = EpisodeWriter::new(
                    Cursor::new(Vec::with_capacity(bytes.len())),
                    "bench.mcap",
                    demo.meta(),
                    &WriterConfig::default(),
                )
                .expect("writer");
                for f in frames {
                    for side in Side::BOTH {
                        w.write_tactile(side, f.time, f.tactile.sensor(side)).expect("write");
                    }
                }
                w.finish(&EpisodeOutcome::default()).expect("finish")
            })
        });
        group.bench_with_input(BenchmarkId::new("read_frames", name), &bytes, |b, bytes| {
            b.iter(|| {
                let reader = EpisodeReader::from_bytes("bench.mcap", bytes.clone()).expect("valid episode");
                let mut n = 0u32;
                for s in reader.samples() {
                    if let (_, _, Sample::Field { .. }) = s.expect("valid sample") {
                        n += 1;
                    }
                }
                assert_eq!(n, 2 * N_FRAMES);
            })
        });
        group.throughput(Throughput::Bytes(payload_bytes(&demo) * u64::from(N_FRAMES)));
        group.bench_with_input(BenchmarkId::new("read_bytes", name), &bytes, |b, bytes| {
            b.iter(|| EpisodeReader::from_bytes("bench.mcap", bytes.clone()).expect("valid episode").samples().count())
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
