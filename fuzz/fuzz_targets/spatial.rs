//! Spatial queries: any points and queries (NaN, Inf, huge, duplicates) answer consistently or error.
#![no_main]
use libfuzzer_sys::fuzz_target;
use tenext_core::{KdTree, Support, SupportParams};

include!("common.rs");

fuzz_target!(|data: &[u8]| {
    let mut b = Bytes(data);
    let k = usize::from(b.u8() % 20);
    let r = b.f64();
    let n = usize::from(b.u8()) + 1;
    let mut pts = Vec::new();
    let mut qs = Vec::new();
    while !b.is_empty() && pts.len() + qs.len() < 2048 {
        let p = [f64::from(b.f32()), f64::from(b.f32())];
        if pts.len() < n { pts.push(p) } else { qs.push(p) }
    }
    if let Ok(tree) = KdTree::<2>::new(&pts) {
        if let Ok(knn) = tree.knn_batch(&qs, k) {
            assert_eq!(knn.indices.len(), qs.len() * knn.k);
        }
        let _ = tree.radius_batch(&qs, r);
        let _ = tree.nearest_distance_batch(&qs);
        if qs.len() >= 2 {
            let _ = tree.segment_free(&qs[0], &qs[1], r);
        }
    }
    let xyz: Vec<[f64; 3]> = pts.iter().map(|p| [p[0], p[1], p[0] - p[1]]).collect();
    if let Ok(s) = Support::new(&xyz, SupportParams::default()) {
        let _ = s.query_batch(&qs);
    }
});
