//! Quick one-shot timings of the core ops (for development; the real numbers come from `cargo bench`).
//! Usage: quick [threads] [scan.bin]
use std::time::Instant;
use tenext_core::test_utils::lidar_like_scan;
use tenext_core::*;

fn median_ms(mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..9).map(|_| { let s = Instant::now(); f(); s.elapsed().as_secs_f64() * 1e3 }).collect();
    t.sort_by(|a, b| a.partial_cmp(b).unwrap());
    t[4]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let threads: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(2);
    set_num_threads(threads);
    let pts: Vec<[f32; 3]> = match args.get(2) {
        Some(path) => {
            let b = std::fs::read(path).unwrap();
            b.chunks_exact(16).map(|r| { let f = |i: usize| f32::from_le_bytes(r[i..i + 4].try_into().unwrap()); [f(0), f(4), f(8)] }).collect()
        }
        None => lidar_like_scan(1, 111_531, 40.0),
    };
    println!("{} points", pts.len());
    for v in [0.05, 0.2] {
        println!("voxelize {v}: {:.2} ms", median_ms(|| { voxelize(&pts, [v; 3]).unwrap(); }));
    }
    for v in [0.05, 0.2] {
        let mut c = voxelize(&pts, [v; 3]).unwrap().coords;
        let sorted = c.clone();
        let mut rng = tenext_core::test_utils::Lcg::new(3);
        for i in (1..c.len()).rev() { c.swap(i, rng.next() as usize % (i + 1)); }
        println!("voxels at {v}: {}", c.len());
        for k in [3, 7] {
            let m = kernel_map(&c, &c, k).unwrap();
            println!("  k={k}: {} pairs, shuffled {:.2} ms, sorted {:.2} ms", m.len(),
                median_ms(|| { kernel_map(&c, &c, k).unwrap(); }), median_ms(|| { kernel_map(&sorted, &sorted, k).unwrap(); }));
        }
        let coarse = downsample(&c, 2, 1).unwrap().coords;
        println!("  downsample: {:.2} ms", median_ms(|| { downsample(&c, 2, 1).unwrap(); }));
        println!("  k=2 s=2: {:.2} ms", median_ms(|| { kernel_map(&c, &coarse, 2).unwrap(); }));
    }
}
