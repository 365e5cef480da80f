//! Generator speed at the `tiny` preset on CPU, batch 1 for inference, batch 8 for training:
//! one joint denoising step, one fast-path step, a full 20-step chunk both ways, and a training
//! forward + backward step, for `tacwam` (agt, with touch) and `fast_wam` (video + action).
//! Inference runs in a one-thread rayon pool (flex hands every small op to its pool otherwise;
//! measured in this crate's own benchmarks); training is measured with one and with two threads.
//!
//! `cargo bench -p mot-generator --bench mot`

use std::hint::black_box;

use agt_mask::Variant;
use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor};
use criterion::{Criterion, criterion_group, criterion_main};
use losses::flow::{FlowMatching, add_noise, velocity_target};
use losses::objective::{action_flow_loss, tactile_flow_loss, video_flow_loss};
use mot_generator::config::MotConfig;
use mot_generator::model::{JointInput, Mixing, MotModel};
use mot_generator::sampler::{ActionQuery, sample_actions, sample_joint};

fn input(cfg: &MotConfig, b: usize, device: &Device) -> JointInput {
    JointInput::random(cfg, b, 9, [4, 8], device)
}

fn shard(x: &JointInput, r: std::ops::Range<usize>) -> JointInput {
    let n = r.len();
    JointInput {
        video: x.video.clone().narrow(0, r.start, n),
        video_t: x.video_t[r.clone()].to_vec(),
        tactile: x.tactile.clone().map(|t| t.narrow(0, r.start, n)),
        tactile_t: x.tactile_t[r.clone()].to_vec(),
        action: x.action.clone().narrow(0, r.start, n),
        action_t: x.action_t[r.clone()].to_vec(),
        context: x.context.clone().narrow(0, r.start, n),
        proprio: x.proprio.clone().narrow(0, r.start, n),
        history: x.history.clone().map(|h| h.narrow(0, r.start, n)),
    }
}

fn bench(c: &mut Criterion) {
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
    let two = rayon::ThreadPoolBuilder::new().num_threads(2).build().expect("pool");
    let schedule = FlowMatching::default().inference_schedule(20);
    for (name, cfg, variant) in [
        ("tacwam", MotConfig::tiny(), Variant::Agt),
        ("fast_wam", MotConfig::tiny().without_tactile(), Variant::FastWam),
    ] {
        let mixing = Mixing::new(variant);
        let device = Device::flex();
        let model = MotModel::new(cfg, &device);
        let x = input(&cfg, 1, &device);
        let query = ActionQuery::anchors_of(&x);
        let mut g = c.benchmark_group(format!("mot_tiny_{name}"));
        g.sample_size(20);
        g.bench_function("joint_step_b1", |b| {
            b.iter(|| one.install(|| black_box(model.forward(x.clone(), mixing).expect("forward").action.into_data())))
        });
        let cache = model
            .prefill(
                query.video0.clone(),
                query.tactile0.clone(),
                query.context.clone(),
                query.proprio.clone(),
                mixing,
                32,
            )
            .expect("prefill");
        let rope = model.action_rope(32);
        let t_mod = model.action_t_mod(&[300.0]);
        g.bench_function("fast_step_b1", |b| {
            b.iter(|| {
                one.install(|| black_box(model.action_step(&cache, x.action.clone(), t_mod.clone(), &rope).into_data()))
            })
        });
        g.bench_function("chunk20_fast_b1", |b| {
            b.iter(|| {
                one.install(|| {
                    black_box(sample_actions(&model, query.clone(), &schedule, mixing).expect("fast").into_data())
                })
            })
        });
        g.sample_size(10);
        g.bench_function("chunk20_joint_b1", |b| {
            b.iter(|| {
                one.install(|| {
                    black_box(sample_joint(&model, x.clone(), &schedule, mixing).expect("joint").action.into_data())
                })
            })
        });

        // Training: forward at batch 8 on an autodiff device, the flow losses, backward.
        let ad = Device::flex().autodiff();
        let train_model = MotModel::new(cfg, &ad);
        let xb = input(&cfg, 8, &ad);
        let fm = FlowMatching::default();
        let w = Tensor::<1>::from_floats(fm.weights(&[500.0; 8]).as_slice(), &ad);
        let sigma = Tensor::<1>::from_floats([0.5f32; 8], &ad);
        let step = |model: &MotModel, y: JointInput, w: Tensor<1>, sigma: Tensor<1>| {
            let mut y = y;
            let eps_a = Tensor::<3>::random(y.action.dims(), Distribution::Normal(0.0, 1.0), &ad);
            let target_a = velocity_target(y.action.clone(), eps_a.clone());
            y.action = add_noise(y.action.clone(), eps_a, sigma);
            let target_v = velocity_target(y.video.clone(), Tensor::zeros(y.video.dims(), &ad));
            let out = model.forward(y.clone(), mixing).expect("forward");
            let mut loss = video_flow_loss(out.video, target_v, w.clone())
                + action_flow_loss(out.action, target_a, w.clone(), None);
            if let (Some(p), Some(t)) = (out.tactile, y.tactile) {
                loss = loss + tactile_flow_loss(p, t, w);
            }
            loss.backward()
        };
        for (threads, pool) in [(1, &one), (2, &two)] {
            g.bench_function(format!("train_fwd_bwd_b8_threads{threads}"), |b| {
                b.iter(|| pool.install(|| black_box(step(&train_model, xb.clone(), w.clone(), sigma.clone()))))
            });
        }
        // Two data-parallel workers, each on its own replica and one-thread pool, 4 samples each.
        let pools: Vec<_> =
            (0..2).map(|_| rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool")).collect();
        let halves: Vec<JointInput> = (0..2).map(|i| shard(&xb, i * 4..i * 4 + 4)).collect();
        g.bench_function("train_fwd_bwd_b8_dp2", |b| {
            b.iter(|| {
                std::thread::scope(|scope| {
                    let hs: Vec<_> = (0..2)
                        .map(|i| {
                            let (pool, half, w, sigma) = (&pools[i], halves[i].clone(), w.clone(), sigma.clone());
                            let replica = train_model.clone().fork(&ad);
                            let step = &step;
                            scope.spawn(move || {
                                pool.install(|| step(&replica, half, w.narrow(0, 0, 4), sigma.narrow(0, 0, 4)))
                            })
                        })
                        .collect();
                    for h in hs {
                        black_box(h.join().expect("worker"));
                    }
                })
            })
        });
        g.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
