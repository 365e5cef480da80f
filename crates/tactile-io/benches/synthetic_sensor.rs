//! Two-sensor synthetic tactile frames per second (mechanics + rendered image + noise), at the
//! `tiny` (112 x 64) and `paper` (224 x 128) image sizes, one thread.
//!
//! Run: `cargo bench -p tactile-io --bench synthetic_sensor`.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use tactile_io::payload::Side;
use tactile_io::synthetic::{Indenter, OpticsParams, PadParams, Slide, SyntheticSensor};

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("synthetic_two_sensor_frame");
    group.throughput(Throughput::Elements(1));
    // A cherry-sized sphere pressed 0.6 mm into each pad, sliding a little every frame.
    let ball = Indenter::Sphere { center: [1.0, -2.0, 12.0 - 0.6], radius: 12.0 };
    let slide = Slide { dx_mm: 0.005, ..Default::default() };
    for (name, wh) in [("112x64", (64u32, 112u32)), ("224x128", (128, 224))] {
        let mut pads = [
            SyntheticSensor::new(Side::Left, PadParams::default(), OpticsParams::default(), wh, 1),
            SyntheticSensor::new(Side::Right, PadParams::default(), OpticsParams::default(), wh, 1),
        ];
        group.bench_function(BenchmarkId::new("contact", name), |b| {
            b.iter(|| {
                let l = pads[0].step(&[ball], slide).unwrap();
                let r = pads[1].step(&[ball.mirrored_x()], slide).unwrap();
                (l.mechanics.wrench[2], r.mechanics.wrench[2])
            })
        });
        group.bench_function(BenchmarkId::new("no_contact", name), |b| {
            b.iter(|| {
                (
                    pads[0].step(&[], Slide::default()).unwrap().mechanics.wrench[2],
                    pads[1].step(&[], Slide::default()).unwrap().mechanics.wrench[2],
                )
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
