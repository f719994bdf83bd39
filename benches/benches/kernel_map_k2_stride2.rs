//! kernel map of a k=2, stride-2 convolution (fine -> coarse), from shuffled coordinates.
mod common;
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("kernel_map_k2_stride2");
    let mut cases: Vec<(String, Vec<[i32; 4]>)> =
        common::SIZES.iter().map(|&n| ("lidar_like_0.05m".to_string(), common::shuffled_voxels(&common::points_for_voxels(n), 0.05))).collect();
    if let Some(real) = common::real_scan() {
        cases.push(("real_kitti_0.05m".into(), common::shuffled_voxels(&real, 0.05)));
        cases.push(("real_kitti_0.2m".into(), common::shuffled_voxels(&real, 0.2)));
    }
    for (name, fine) in &cases {
        let coarse = tenext_core::downsample(fine, 2, 1).unwrap().coords;
        g.throughput(Throughput::Elements(fine.len() as u64));
        g.bench_with_input(BenchmarkId::new(name.as_str(), fine.len()), fine, |b, f| b.iter(|| tenext_core::kernel_map(f, &coarse, 2).unwrap()));
    }
    g.finish();
}

criterion_group! { name = benches; config = common::criterion(); targets = bench }
criterion_main!(benches);
