//! Shared, seeded inputs of the criterion benches: LiDAR-like coordinate sets from 10^3 to 10^6
//! voxels and, when `../shared` is beside the checkout, a real 124,668-point SemanticKITTI scan.

#![allow(dead_code)]

use std::path::PathBuf;

use criterion::Criterion;
use tenext_core::test_utils::{lidar_like_scan, Lcg};

/// Voxel counts the size sweeps use.
pub const SIZES: [usize; 4] = [1_000, 10_000, 100_000, 1_000_000];

/// The real scan, if present: float32 x, y, z of `seq00_000000_mini-kitti/000000.bin`.
pub fn real_scan() -> Option<Vec<[f32; 3]>> {
    let path: PathBuf = [env!("CARGO_MANIFEST_DIR"), "..", "..", "shared", "data", "real", "semantickitti", "seq00_000000_mini-kitti", "000000.bin"]
        .iter()
        .collect();
    let bytes = std::fs::read(path).ok()?;
    Some(
        bytes
            .chunks_exact(16)
            .map(|r| {
                let f = |i: usize| f32::from_le_bytes([r[i], r[i + 1], r[i + 2], r[i + 3]]);
                [f(0), f(4), f(8)]
            })
            .collect(),
    )
}

/// A LiDAR-like point cloud whose 0.05 m voxelization has about `voxels` voxels.
pub fn points_for_voxels(voxels: usize) -> Vec<[f32; 3]> {
    // The generator yields ~0.85 voxels per point at 0.05 m; the radius grows with the size so
    // the density stays LiDAR-like.
    let n = (voxels as f64 / 0.85) as usize;
    let radius = (10.0 + (voxels as f32).sqrt() * 0.05).min(80.0);
    lidar_like_scan(42, n.max(10), radius)
}

/// Shuffled batch-0 voxel coordinates (the timings start from an unsorted array, like a user's).
pub fn shuffled_voxels(points: &[[f32; 3]], voxel: f64) -> Vec<[i32; 4]> {
    let mut c = tenext_core::voxelize(points, [voxel; 3]).expect("finite points").coords;
    let mut rng = Lcg::new(7);
    for i in (1..c.len()).rev() {
        c.swap(i, rng.next() as usize % (i + 1));
    }
    c
}

/// Criterion settings that keep the 10^6 cases affordable on 2 cores.
pub fn criterion() -> Criterion {
    tenext_core::set_num_threads(std::env::var("TENEXT_NUM_THREADS").ok().and_then(|v| v.parse().ok()).unwrap_or(2));
    Criterion::default().sample_size(10).warm_up_time(std::time::Duration::from_millis(500)).measurement_time(std::time::Duration::from_secs(2))
}
