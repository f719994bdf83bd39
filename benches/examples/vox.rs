use tenext_core::*;
fn main() {
    let b = std::fs::read("/work/shared/data/real/semantickitti/seq00_000000_mini-kitti/000000.bin").unwrap();
    let pts: Vec<[f32; 3]> = b.chunks_exact(16).map(|r| { let f = |i: usize| f32::from_le_bytes(r[i..i + 4].try_into().unwrap()); [f(0), f(4), f(8)] }).collect();
    set_num_threads(1);
    let t = std::time::Instant::now();
    for _ in 0..200 { voxelize(&pts, [0.05; 3]).unwrap(); }
    println!("{:.3} ms", t.elapsed().as_secs_f64() * 1e3 / 200.0);
}
