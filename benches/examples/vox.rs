//! Voxelize timing of the real scan. Usage: vox [threads] [reps] [voxel m, 0.05]; prints median and min.
//! `VOX_SHUFFLE=1` shuffles the points first (scan order against random order); `VOX_REPEAT=k`
//! voxelizes k copies of the scan side by side; `VOX_SLEEP_MS=m` sleeps m ms before each timed call;
//! `VOX_POINTS=path` reads raw little-endian f32 x, y, z triples instead of the real scan.
use tenext_core::*;
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let threads = a.get(1).and_then(|s| s.parse().ok()).unwrap_or(1);
    let reps = a.get(2).and_then(|s| s.parse().ok()).unwrap_or(200);
    let v: f64 = a.get(3).and_then(|s| s.parse().ok()).unwrap_or(0.05);
    let (path, stride) = match std::env::var("VOX_POINTS") { Ok(p) => (p, 12), Err(_) => ("/work/shared/data/real/semantickitti/seq00_000000_mini-kitti/000000.bin".into(), 16) };
    let b = std::fs::read(path).unwrap();
    let pts: Vec<[f32; 3]> = b.chunks_exact(stride).map(|r| { let f = |i: usize| f32::from_le_bytes(r[i..i + 4].try_into().unwrap()); [f(0), f(4), f(8)] }).collect();
    let mut pts = pts;
    if let Some(k) = std::env::var("VOX_REPEAT").ok().and_then(|v| v.parse::<usize>().ok()) {
        // k copies of the scan side by side, 160 m apart along x: a k times larger cloud
        pts = (0..k).flat_map(|c| pts.iter().map(move |p| [p[0] + 160.0 * c as f32, p[1], p[2]])).collect();
    }
    if std::env::var("VOX_SHUFFLE").is_ok() {
        let mut x = 12345u64;
        for i in (1..pts.len()).rev() {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            pts.swap(i, (x >> 33) as usize % (i + 1));
        }
    }
    set_num_threads(threads);
    let c0 = cpu_ms();
    let sleep_ms: u64 = std::env::var("VOX_SLEEP_MS").ok().and_then(|v| v.parse().ok()).unwrap_or(0);
    let mut t: Vec<f64> = (0..reps).map(|_| { if sleep_ms > 0 { std::thread::sleep(std::time::Duration::from_millis(sleep_ms)); } let s = std::time::Instant::now(); std::hint::black_box(voxelize(&pts, [v; 3]).unwrap()); s.elapsed().as_secs_f64() * 1e3 }).collect();
    t.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!("median {:.3} ms, min {:.3} ms, cpu {:.3} ms/rep", t[reps / 2], t[0], (cpu_ms() - c0) / reps as f64);
}

/// Process CPU time (user + system) in ms, from /proc/self/stat (100 Hz ticks): robust to other
/// work on a shared machine, unlike wall time.
fn cpu_ms() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let f: Vec<&str> = s.rsplit(')').next().unwrap_or("").split_whitespace().collect();
    (f.get(11).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0) + f.get(12).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0)) * 10.0
}
