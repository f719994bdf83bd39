//! Downsample timing of the real scan's 0.2 m voxels (batch column 0). Usage: ds [threads] [reps] [stride, 2]; prints median and min.
use tenext_core::*;
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let threads = a.get(1).and_then(|s| s.parse().ok()).unwrap_or(1);
    let reps = a.get(2).and_then(|s| s.parse().ok()).unwrap_or(500);
    let stride: i32 = a.get(3).and_then(|s| s.parse().ok()).unwrap_or(2);
    let b = std::fs::read("/work/shared/data/real/semantickitti/seq00_000000_mini-kitti/000000.bin").unwrap();
    let pts: Vec<[f32; 3]> = b.chunks_exact(16).map(|r| { let f = |i: usize| f32::from_le_bytes(r[i..i + 4].try_into().unwrap()); [f(0), f(4), f(8)] }).collect();
    set_num_threads(threads);
    let c = voxelize(&pts, [0.2; 3]).unwrap().coords;
    let mut t: Vec<f64> = (0..reps).map(|_| { let s = std::time::Instant::now(); std::hint::black_box(downsample(&c, stride, 1).unwrap()); s.elapsed().as_secs_f64() * 1e3 }).collect();
    t.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!("median {:.3} ms, min {:.3} ms", t[reps / 2], t[0]);
}
