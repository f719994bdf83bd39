//! Times ConvPlan::new and ConvPlan::from_map on a real scan's 7^3 map (development profiling aid). Usage: plan [threads] [voxel]
use tenext_core::*;
fn main() {
    let threads = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(2);
    set_num_threads(threads);
    let b = std::fs::read("/work/shared/data/real/semantickitti/seq00_000000_mini-kitti/000000.bin").unwrap();
    let pts: Vec<[f32; 3]> = b.chunks_exact(16).map(|r| { let f = |i: usize| f32::from_le_bytes(r[i..i + 4].try_into().unwrap()); [f(0), f(4), f(8)] }).collect();
    let c = voxelize(&pts, [std::env::args().nth(2).and_then(|s| s.parse().ok()).unwrap_or(0.05); 3]).unwrap().coords;
    let m = kernel_map(&c, &c, 7).unwrap();
    let mut t: Vec<f64> = (0..15).map(|_| { let s = std::time::Instant::now(); std::hint::black_box(ConvPlan::new(&m.in_idx, &m.out_idx, &m.offset_ptr, c.len(), c.len()).unwrap()); s.elapsed().as_secs_f64() * 1e3 }).collect();
    t.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let mut f: Vec<f64> = (0..15).map(|_| { let owned = m.clone(); let s = std::time::Instant::now(); std::hint::black_box(ConvPlan::from_map(owned, c.len(), c.len()).unwrap()); s.elapsed().as_secs_f64() * 1e3 }).collect();
    f.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!("k=7 ({} pairs): ConvPlan::new median {:.2} ms, ConvPlan::from_map median {:.2} ms", m.len(), t[7], f[7]);
}
