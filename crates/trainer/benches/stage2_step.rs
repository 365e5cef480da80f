//! Stage 2 training throughput at the `tiny` preset on CPU (batch 8; one worker, and two
//! data-parallel workers of one thread each, as the `cpu` preset trains; f32, and bf16 compute
//! with f32 master weights): one optimizer
//! step (noise, forward, objective, backward, global clip, AdamW) from a warm latent cache, and
//! the same step when the batch's frames must first go through the frozen encoders (what a run
//! without the cache pays per sample), for `tacwam` and `fast_wam`; `wo_history` (the history
//! encoder's price) and `vt_wam` (the tactile stream without the decoded term); `tacwam` with the
//! frozen `R_tac` run as its modules instead of folded (`SafDecoder::fold`, what training runs);
//! `tacwam` and `fast_wam` with the `sim` preset's wider action expert; and, at those widths, one
//! action-only step (`train.action_steps`: the action term through the anchors' prefill).
//!
//! `cargo bench -p trainer --bench stage2_step`

use std::hint::black_box;

use burn::module::Module;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use losses::objective::Stage2Weights;
use mot_generator::config::MotConfig;
use saf::appearance::{PixelUnshuffleEncoder, PooledUnshuffle, VideoEncoder};
use tactile_io::demo::DemoConfig;
use tactile_io::episode::{EpisodeWriter, SyncConfig, WriterConfig};
use tactile_io::payload::{ContactThreshold, EpisodeOutcome};
use tactile_io::stats::DatasetStats;
use trainer::parallel::Workers;
use trainer::precision::Precision;
use trainer::stage2::chunk::ChunkGeometry;
use trainer::stage2::data::{EpisodeLatents, Stage2Dataset};
use trainer::stage2::encode::{VideoSource, encode_episode};
use trainer::stage2::objective::{Stage2Model, draw_noise};
use trainer::stage2::{Stage2Config, Stage2Variant};
use trainer::stage2::{action_gradients, batch_gradients};

/// An 80-frame synthetic demonstration in `dir`, and its statistics.
fn demo_episode(dir: &std::path::Path) -> (std::path::PathBuf, DatasetStats) {
    let demo = DemoConfig { n_frames: 80, ..DemoConfig::tiny() };
    let path = dir.join("demo.mcap");
    let mut w = EpisodeWriter::create(&path, demo.meta(), &WriterConfig::default()).expect("writer");
    for f in demo.frames() {
        w.write_frame(&f).expect("frame");
    }
    w.finish(&EpisodeOutcome { success: None, failure_reason: None }).expect("finish");
    let stats = DatasetStats::compute(&[&path], SyncConfig::default(), 5.0).expect("stats");
    (path, stats)
}

fn bench(c: &mut Criterion) {
    let tmp = tempfile::tempdir().expect("temp dir");
    let (path, stats) = demo_episode(tmp.path());
    let plain = backend::cpu();
    let ad = plain.clone().autodiff();
    let saf = saf::network::SafConfig::paper();
    let encoder = saf.init_encoder(&plain);
    // Frozen, as Stage 2 trains it, and folded, as Stage 2 runs it.
    let decoder = saf.init_decoder(&ad).freeze();
    let folded = decoder.fold();
    let video = VideoEncoder::Pooled(PooledUnshuffle::DEFAULT);
    let encode = || {
        let source = VideoSource { encoder: &video, clips: None };
        encode_episode(&path, &stats, &encoder, &PixelUnshuffleEncoder, source, ContactThreshold::default(), &plain)
    };
    let shard = encode().expect("encode");
    let cfg = Stage2Config::cpu();
    let ds =
        Stage2Dataset::new(vec![EpisodeLatents::from_shard(shard, "demo").expect("shard")], ChunkGeometry::paper(), 4)
            .with_decoded(cfg.loss.decoded_steps);
    let idx: Vec<usize> = (0..8).collect();
    let mut g = c.benchmark_group("stage2_step_tiny_b8");
    g.sample_size(10);
    g.throughput(Throughput::Elements(8));
    // The `sim` preset (what `cargo xtask train` trains) widens the action expert to 128 / 256.
    let sim_widths = {
        let mut m = MotConfig::tiny();
        m.action.hidden = 128;
        m.action.ffn = 256;
        m
    };
    // (variant, generator widths and their name, workers, precision, cold-cache case too):
    // `wo_history` beside `tacwam` prices the history encoder, `fast_wam` the whole tactile path.
    let mut cases = Vec::new();
    for variant in [Stage2Variant::Tacwam, Stage2Variant::FastWam] {
        for (n_workers, precision) in [(1, Precision::F32), (2, Precision::F32), (2, Precision::Bf16)] {
            cases.push((variant, MotConfig::tiny(), "", n_workers, precision, precision == Precision::F32, true));
        }
    }
    cases.push((Stage2Variant::WoHistory, MotConfig::tiny(), "", 2, Precision::F32, false, true));
    // `vt_wam` has the tactile stream without the decoded term: the frozen decoder's price.
    cases.push((Stage2Variant::VtWam, MotConfig::tiny(), "", 2, Precision::F32, false, true));
    // The decoder as modules: the fold's gain.
    cases.push((Stage2Variant::Tacwam, MotConfig::tiny(), "unfolded_decoder_", 2, Precision::F32, false, false));
    for variant in [Stage2Variant::Tacwam, Stage2Variant::FastWam] {
        cases.push((variant, sim_widths, "sim_widths_", 2, Precision::F32, false, true));
    }
    for (variant, mot, widths, n_workers, precision, cold_too, fold) in cases {
        let decoder: &dyn saf::network::Reconstruct = if fold { &folded } else { &decoder };
        {
            let workers = Workers::new(n_workers, 1).expect("workers");
            let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
            let mut model = Some(trainer::init::seeded(Stage2Model::new(mot, variant, 16, &ad), 42).unwrap());
            let mut optim = cfg.optim.adamw();
            let mut step = 0u64;
            let mut run = |cold: bool| {
                pool.install(|| {
                    if cold {
                        // Without the cache every sample's frames go through the frozen encoders;
                        // an 80-frame episode covers the 8 chunks of the batch (starts 0..28 at
                        // stride 4).
                        black_box(encode().expect("encode"));
                    }
                    let batch = ds.batch(&idx, &ad);
                    let noise = draw_noise(&batch, 42, step, &ad);
                    step += 1;
                    let m = model.take().expect("model");
                    let (mut grads, _) = batch_gradients(
                        &workers,
                        &m,
                        decoder,
                        &batch,
                        &noise,
                        variant,
                        Stage2Weights::paper(),
                        precision,
                        1.0,
                    )
                    .expect("gradients");
                    trainer::optim::clip_global_norm(&m, &mut grads, 1.0);
                    model = Some(optim.step(1e-4, m, grads));
                })
            };
            g.bench_function(format!("{variant}_{widths}warm_cache_workers{n_workers}_{precision}"), |b| {
                b.iter(|| run(false))
            });
            if cold_too {
                g.bench_function(format!("{variant}_no_cache_workers{n_workers}"), |b| b.iter(|| run(true)));
            }
        }
    }
    // An action-only step (`train.action_steps`): the action term through the anchors' prefill.
    for variant in [Stage2Variant::Tacwam, Stage2Variant::FastWam] {
        let workers = Workers::new(2, 1).expect("workers");
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
        let mut model = Some(trainer::init::seeded(Stage2Model::new(sim_widths, variant, 16, &ad), 42).unwrap());
        let mut optim = cfg.optim.adamw();
        let mut step = 0u64;
        g.bench_function(format!("{variant}_sim_widths_action_only_workers2_f32"), |b| {
            b.iter(|| {
                pool.install(|| {
                    let batch = ds.batch(&idx, &ad);
                    let noise = draw_noise(&batch, 42, step, &ad);
                    step += 1;
                    let m = model.take().expect("model");
                    let (mut grads, _) = action_gradients(&workers, &m, &batch, &noise, variant, Precision::F32, 1.0)
                        .expect("gradients");
                    trainer::optim::clip_global_norm(&m, &mut grads, 1.0);
                    model = Some(optim.step(1e-4, m, grads));
                })
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
