//! Rendered camera frames per second (overhead + wrist), at 64 x 64 and 224 x 224 per view.
//!
//! Run: `cargo bench -p sim --bench render`.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::{Point3, Vector3};
use sim::render::{Object, Scene, Shape};
use sim::rig::Rig;

fn bench(c: &mut Criterion) {
    let rig = Rig::new([0.0, 1.2, -1.0, 0.0, 0.5, 0.0, 0.04]);
    let mut scene = Scene::default();
    scene.objects.push(Object {
        shape: Shape::Plane { point: Point3::origin(), normal: Vector3::z_axis() },
        colour: [0.6, 0.5, 0.4],
    });
    scene.objects.push(Object {
        shape: Shape::Sphere { center: Point3::new(250.0, 0.0, 12.5), radius: 12.5 },
        colour: [0.7, 0.05, 0.1],
    });
    scene.objects.extend(rig.objects());
    let mut group = c.benchmark_group("render_both_views");
    group.throughput(Throughput::Elements(1));
    for size in [64u32, 224] {
        let (over, wrist) = (Rig::overhead_camera(size, size), rig.wrist_camera(size, size));
        group.bench_function(BenchmarkId::from_parameter(format!("{size}x{size}")), |b| {
            b.iter(|| (over.render(&scene), wrist.render(&scene)))
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
