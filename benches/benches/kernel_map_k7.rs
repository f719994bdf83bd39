//! kernel map, submanifold 7^3 (343 offsets), from shuffled coordinates (sort included).
mod common;
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("kernel_map_k7");
    for &n in &common::SIZES {
        let coords = common::shuffled_voxels(&common::points_for_voxels(n), 0.05);
        g.throughput(Throughput::Elements(coords.len() as u64));
        g.bench_with_input(BenchmarkId::new("lidar_like_0.05m", coords.len()), &coords, |b, c| b.iter(|| tenext_core::kernel_map(c, c, 7).unwrap()));
    }
    if let Some(real) = common::real_scan() {
        for v in [0.05, 0.2] {
            let coords = common::shuffled_voxels(&real, v);
            g.throughput(Throughput::Elements(coords.len() as u64));
            g.bench_with_input(BenchmarkId::new(format!("real_kitti_{v}m"), coords.len()), &coords, |b, c| b.iter(|| tenext_core::kernel_map(c, c, 7).unwrap()));
        }
    }
    g.finish();
}

criterion_group! { name = benches; config = common::criterion(); targets = bench }
criterion_main!(benches);
