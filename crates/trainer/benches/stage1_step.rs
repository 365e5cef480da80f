//! Stage 1 training throughput on CPU at the `tiny` preset's tactile size (112 x 64 images,
//! 35 x 20 fields): one optimizer step (forward, SmoothL1, backward, global-norm clip, AdamW)
//! on a batch of 32 frames, reported as frames per second: one worker with a one- and a two-thread
//! pool, and two data-parallel workers of one thread each (the `cpu` preset).
//!
//! `cargo bench -p trainer --bench stage1_step`

use std::hint::black_box;

use burn::tensor::Device;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use saf::appearance::Appearance;
use tactile_io::demo::DemoConfig;
use tactile_io::episode::{EpisodeWriter, SyncConfig, WriterConfig};
use tactile_io::payload::{ContactThreshold, EpisodeOutcome};
use tactile_io::stats::DatasetStats;
use trainer::parallel::Workers;
use trainer::precision::Precision;
use trainer::stage1::data::{LoadOptions, TactileDataset};
use trainer::stage1::{Stage1Config, train_step};

fn bench(c: &mut Criterion) {
    let tmp = tempfile::tempdir().expect("temp dir");
    let demo = DemoConfig { n_frames: 64, ..DemoConfig::tiny() };
    let path = tmp.path().join("demo.mcap");
    let mut w = EpisodeWriter::create(&path, demo.meta(), &WriterConfig::default()).expect("writer");
    for f in demo.frames() {
        w.write_frame(&f).expect("frame");
    }
    w.finish(&EpisodeOutcome { success: None, failure_reason: None }).expect("finish");
    let paths = vec![path];
    let stats = DatasetStats::compute(&paths, SyncConfig::default(), 5.0).expect("stats");
    let options = LoadOptions { contact: ContactThreshold::default(), stride: 1 };
    let data = TactileDataset::load(&paths, &stats, options, |_, _| {}).expect("load");

    let cfg = Stage1Config::cpu();
    let device = Device::flex().autodiff();
    let batch_size = cfg.train.batch_size;
    let idx: Vec<usize> = (0..batch_size).collect();
    let mut group = c.benchmark_group("stage1_step_tiny");
    group.sample_size(10);
    group.throughput(Throughput::Elements(batch_size as u64));
    for (workers, threads) in [(1usize, 1usize), (1, 2), (2, 1)] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool");
        let workers_ = Workers::new(workers, threads).expect("workers");
        let mut model = Some(trainer::init::seeded(cfg.saf().init_autoencoder(&device), 42).unwrap());
        let mut optim = cfg.optim.adamw();
        group.bench_function(format!("batch{batch_size}_workers{workers}_threads{threads}"), |b| {
            b.iter(|| {
                pool.install(|| {
                    let batch = data.batch(&idx, &device);
                    let m = model.take().expect("model");
                    let (m, out) = train_step(
                        trainer::distributed::world(),
                        &workers_,
                        &Appearance::PixelUnshuffle,
                        Precision::F32,
                        m,
                        &mut optim,
                        batch,
                        idx.len(),
                        cfg.weights(),
                        1.0,
                        1e-4,
                    )
                    .expect("one process: no collective to fail");
                    model = Some(m);
                    black_box(out.terms[0])
                })
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
