//! voxelize: any points (NaN, Inf, huge) and any voxel size either voxelize consistently or error.
#![no_main]
use libfuzzer_sys::fuzz_target;
use tenext_core::{voxelize_with_params, VoxelizeParams};

include!("common.rs");

fuzz_target!(|data: &[u8]| {
    let mut b = Bytes(data);
    let voxel = [b.f64(), b.f64(), b.f64()];
    let drop = b.u8() & 1 == 1;
    let mut pts = Vec::new();
    while !b.is_empty() && pts.len() < 4096 {
        pts.push([b.f32(), b.f32(), b.f32()]);
    }
    if let Ok(v) = voxelize_with_params(&pts, voxel, None, VoxelizeParams { drop_non_finite: drop }) {
        assert_eq!(v.inverse.len(), pts.len());
        assert!(v.coords.windows(2).all(|w| w[0] < w[1]), "voxels not strictly ascending");
        for &i in &v.inverse {
            assert!(i < 0 || (i as usize) < v.coords.len());
        }
    }
});
