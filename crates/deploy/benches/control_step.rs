//! Closed-loop control-step latency at the `tiny` preset on CPU: the inference call a control
//! tick waits for (observation to 32-action chunk: appearance and SAF encoding of the anchors,
//! then the sampler), for `tacwam` and `fast_wam` on the fast path and for `tacwam` with joint
//! sampling and decoded tactile predictions. Criterion measures the means; after it, a table of
//! the latency distribution (p50 / p90 / p99 / max over 300 calls on simulator observations)
//! is printed. Weights are random: the compute is that of a trained policy.
//!
//! `cargo bench -p deploy --bench control_step`

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use deploy::testing::write_untrained_policy;
use deploy::{PolicyRuntime, RuntimeOptions};
use mot_generator::config::MotConfig;
use policy::Stage2Variant;
use sim::env::EnvConfig;
use sim::robot::SimRobot;
use sim::tasks::TaskKind;
use tactile_io::payload::{Action, Observation, Timestamp};
use tactile_io::robot::Robot;

fn observations(n: usize) -> Vec<Observation> {
    let mut robot = SimRobot::new(TaskKind::Cherry, 3, EnvConfig::tiny());
    (0..n)
        .map(|_| {
            let o = robot.observe().expect("sim").obs;
            robot.command(&Action::new(&o.joints.position()).expect("finite")).expect("sim");
            o
        })
        .collect()
}

struct Case {
    name: &'static str,
    runtime: PolicyRuntime,
}

fn cases(dir: &std::path::Path) -> Vec<Case> {
    let device = backend::cpu();
    let stats = checkpoint::doc_stats();
    let mut out = Vec::new();
    for (name, variant, predict) in [
        ("tacwam_fast", Stage2Variant::Tacwam, false),
        ("fast_wam_fast", Stage2Variant::FastWam, false),
        ("tacwam_joint_predict", Stage2Variant::Tacwam, true),
    ] {
        let path = write_untrained_policy(&dir.join(name), variant, MotConfig::tiny(), "tiny", &stats, &device)
            .expect("policy");
        let runtime =
            PolicyRuntime::load(&path, &device, RuntimeOptions { predict_tactile: predict, ..Default::default() })
                .expect("load");
        out.push(Case { name, runtime });
    }
    out
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() as f64 - 1.0) * p).round() as usize]
}

/// One chunk period of the loop: 31 ticks observed, then the timed inference call on the 32nd
/// (so the joint sampler's history encodes the 32 frames that arrived since the last chunk).
fn chunk_period(rt: &mut PolicyRuntime, obs: &[Observation], tick: &mut u64, pool: &rayon::ThreadPool) -> Duration {
    let next = |tick: &mut u64| {
        let mut o = obs[(*tick % obs.len() as u64) as usize].clone();
        o.time = Timestamp((*tick as f64 * 1e9 / 30.0) as u64);
        *tick += 1;
        o
    };
    for _ in 0..31 {
        let o = next(tick);
        rt.observe(&o).expect("observe");
    }
    let o = next(tick);
    let t = Instant::now();
    pool.install(|| black_box(rt.infer(&o, *tick).expect("infer")));
    t.elapsed()
}

fn bench(c: &mut Criterion) {
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
    let dir = tempfile::tempdir().expect("tempdir");
    let obs = observations(64);
    let mut cases = cases(dir.path());
    let mut group = c.benchmark_group("control_step_tiny");
    group.sample_size(20);
    for case in &mut cases {
        case.runtime.reset(TaskKind::Cherry.prompt()).expect("reset");
        let mut tick = 0u64;
        group.bench_function(case.name, |b| {
            b.iter_custom(|n| (0..n).map(|_| chunk_period(&mut case.runtime, &obs, &mut tick, &one)).sum())
        });
    }
    group.finish();

    println!("\ninference-call latency, tiny preset, 1 thread, 300 chunk periods each (ms)");
    println!("| policy | p50 | p90 | p99 | max |");
    println!("|---|---|---|---|---|");
    for case in &mut cases {
        case.runtime.reset(TaskKind::Cherry.prompt()).expect("reset");
        let mut tick = 0u64;
        let mut lat: Vec<f64> =
            (0..300).map(|_| chunk_period(&mut case.runtime, &obs, &mut tick, &one).as_secs_f64() * 1e3).collect();
        lat.sort_by(f64::total_cmp);
        println!(
            "| {} | {:.1} | {:.1} | {:.1} | {:.1} |",
            case.name,
            percentile(&lat, 0.5),
            percentile(&lat, 0.9),
            percentile(&lat, 0.99),
            lat[lat.len() - 1]
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
