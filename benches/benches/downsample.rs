//! downsample: coarse coordinates at stride 2 and the fine-to-coarse map.
mod common;
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("downsample");
    for &n in &common::SIZES {
        let coords = common::shuffled_voxels(&common::points_for_voxels(n), 0.05);
        g.throughput(Throughput::Elements(coords.len() as u64));
        g.bench_with_input(BenchmarkId::new("lidar_like_0.05m", coords.len()), &coords, |b, c| b.iter(|| tenext_core::downsample(c, 2, 1).unwrap()));
    }
    if let Some(real) = common::real_scan() {
        let coords = common::shuffled_voxels(&real, 0.2);
        g.throughput(Throughput::Elements(coords.len() as u64));
        g.bench_with_input(BenchmarkId::new("real_kitti_0.2m", coords.len()), &coords, |b, c| b.iter(|| tenext_core::downsample(c, 2, 1).unwrap()));
    }
    g.finish();
}

criterion_group! { name = benches; config = common::criterion(); targets = bench }
criterion_main!(benches);
