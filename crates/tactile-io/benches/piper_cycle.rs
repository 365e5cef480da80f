//! The Piper driver's 200 Hz control cycle against the simulated firmware over an in-memory
//! bus: the time for 20 cycles (100 command frames), i.e. 100 ms when the pacing holds. The
//! test suite only checks that the cycle is never faster than its period; how close to the
//! period it stays on a given machine is this benchmark's question.
//!
//! Run: `cargo bench -p tactile-io --bench piper_cycle`.

use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use tactile_io::piper::{ArmConfig, MemoryBus, PiperArm, SimulatedPiper};

const HOME: [f64; 7] = [0.0, 1.0, -1.0, 0.0, 0.5, 0.0, 0.02];

fn bench(c: &mut Criterion) {
    let (host, device) = MemoryBus::pair();
    let peer = SimulatedPiper::spawn(device, HOME);
    let arm = PiperArm::connect(host, ArmConfig { enable_timeout: Duration::from_millis(800), ..ArmConfig::default() })
        .expect("connecting to the simulated firmware");
    arm.enable().expect("enabling the simulated arm");
    let mut group = c.benchmark_group("piper_cycle");
    group.sample_size(10);
    group.bench_function("20_cycles", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                let (start, t) = (peer.state().commands, Instant::now());
                while peer.state().commands < start + 100 {
                    std::thread::sleep(Duration::from_micros(200));
                }
                total += t.elapsed();
            }
            total
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
