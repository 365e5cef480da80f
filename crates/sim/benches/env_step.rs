//! Simulated frames per second with sensing and rendering (both cameras and both tactile pads)
//! at the `tiny` preset, one thread: 60 expert steps of the cherry task from reset.
//!
//! Run: `cargo bench -p sim --bench env_step`. Real time is 30 frames/s.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use sim::env::{Env, EnvConfig};
use sim::expert::{Policy, Scripted};
use sim::tasks::TaskKind;

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("sim_frames");
    const STEPS: u64 = 60;
    group.throughput(Throughput::Elements(STEPS));
    for task in [TaskKind::Cherry, TaskKind::Wiping] {
        group.bench_function(format!("{}_tiny_rendered", task.name()), |b| {
            b.iter(|| {
                let mut env = Env::new(task, EnvConfig::tiny());
                env.reset(3);
                let mut ctrl = Scripted::new(Policy::Expert, &env, 3);
                let mut contacts = 0;
                for _ in 0..STEPS {
                    let a = ctrl.act(&env);
                    let step = env.step(&a).expect("step");
                    contacts += usize::from(step.obs.contact);
                }
                contacts
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
