//! Simulated frames per second with sensing and rendering (both cameras and both tactile pads)
//! at the `tiny` preset, one thread: whole expert episodes (approach, contact, transport), so
//! contact and no-contact frames are counted in their real proportions.
//!
//! Run: `cargo bench -p sim --bench env_step`. Real time is 30 frames/s.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use sim::env::{Env, EnvConfig};
use sim::expert::{Policy, Scripted};
use sim::tasks::TaskKind;

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("sim_frames");
    group.sample_size(10);
    for task in TaskKind::ALL {
        // Frames of this seed's whole episode (the throughput unit).
        let frames = sim::trial::run_trial_headless(task, Policy::Expert, 3, EnvConfig::tiny()).expect("trial").frames;
        group.throughput(Throughput::Elements(u64::from(frames)));
        group.bench_function(format!("{}_tiny_episode", task.name()), |b| {
            b.iter(|| {
                let mut env = Env::new(task, EnvConfig::tiny());
                env.reset(3);
                let mut ctrl = Scripted::new(Policy::Expert, &env, 3);
                let mut contacts = 0;
                loop {
                    let a = ctrl.act(&env);
                    let step = env.step(&a).expect("step");
                    contacts += usize::from(step.obs.contact);
                    if step.done {
                        break contacts;
                    }
                }
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
