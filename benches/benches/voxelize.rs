//! voxelize: points -> unique voxels + inverse map + counts.
mod common;
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("voxelize");
    for &n in &common::SIZES {
        let pts = common::points_for_voxels(n);
        g.throughput(Throughput::Elements(pts.len() as u64));
        g.bench_with_input(BenchmarkId::new("lidar_like_0.05m", n), &pts, |b, p| b.iter(|| tenext_core::voxelize(p, [0.05; 3]).unwrap()));
    }
    if let Some(real) = common::real_scan() {
        g.throughput(Throughput::Elements(real.len() as u64));
        for v in [0.05, 0.2] {
            g.bench_with_input(BenchmarkId::new(format!("real_kitti_{v}m"), real.len()), &real, |b, p| b.iter(|| tenext_core::voxelize(p, [v; 3]).unwrap()));
        }
    }
    g.finish();
}

criterion_group! { name = benches; config = common::criterion(); targets = bench }
criterion_main!(benches);
