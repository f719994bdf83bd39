//! GFLOP/s of the fused convolution and linear kernels at TE-NeXt's widths and of the conv grid's
//! 3^3 convs, one thread by default (for tuning the register tiles). Usage: convk [threads] [reps]
use std::time::Instant;
use tenext_core::*;

fn median_ms(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..reps).map(|_| { let s = Instant::now(); f(); s.elapsed().as_secs_f64() * 1e3 }).collect();
    t.sort_by(|a, b| a.partial_cmp(b).unwrap());
    t[0] // the fastest run: these kernels are compute-bound, and this host's noise only slows them
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let threads: usize = a.get(1).and_then(|s| s.parse().ok()).unwrap_or(1);
    let reps: usize = a.get(2).and_then(|s| s.parse().ok()).unwrap_or(9);
    set_num_threads(threads);
    let b = std::fs::read("/work/shared/data/real/semantickitti/seq00_000000_mini-kitti/000000.bin").unwrap();
    let pts: Vec<[f32; 3]> = b.chunks_exact(16).map(|r| { let f = |i: usize| f32::from_le_bytes(r[i..i + 4].try_into().unwrap()); [f(0), f(4), f(8)] }).collect();
    let c = voxelize(&pts, [0.2; 3]).unwrap().coords;
    let n = c.len();
    let mut rng = tenext_core::test_utils::Lcg::new(1);
    let mut rv = |len: usize| -> Vec<f32> { (0..len).map(|_| (rng.next() % 1000) as f32 / 1000.0 - 0.5).collect() };
    let mut total = 0.0;
    // TE-NeXt's 7^3 block convs (in the total), then the conv grid's 3^3 ones
    for k in [7u32, 3] {
        let m = kernel_map(&c, &c, k).unwrap();
        let plan = ConvPlan::new(&m.in_idx, &m.out_idx, &m.offset_ptr, n, n).unwrap();
        for ch in [8usize, 16, 24, 32, 64] {
            let x = rv(n * ch);
            let w = rv(m.offsets.len() * ch * ch);
            let ms = median_ms(reps, || { std::hint::black_box(plan.forward(&x, &w, ch, ch).unwrap()); });
            if k == 7 {
                total += ms;
            }
            println!("conv k{k} C={ch:>3}: {ms:7.2} ms  {:5.1} GFLOP/s", 2.0 * m.in_idx.len() as f64 * (ch * ch) as f64 / ms / 1e6);
        }
    }
    // the stem (5^3, 1 -> 32) and B1's 7^3 8 -> 8 conv at tensor stride 2
    let m5 = kernel_map(&c, &c, 5).unwrap();
    let plan5 = ConvPlan::new(&m5.in_idx, &m5.out_idx, &m5.offset_ptr, n, n).unwrap();
    let (x, w) = (rv(n), rv(125 * 32));
    let ms = median_ms(reps, || { std::hint::black_box(plan5.forward(&x, &w, 1, 32).unwrap()); });
    total += ms;
    println!("stem k5 1->32: {ms:7.2} ms  {:5.1} GFLOP/s", 2.0 * m5.in_idx.len() as f64 * 32.0 / ms / 1e6);
    let c2 = downsample(&c, 2, 1).unwrap().coords;
    let m2 = kernel_map_with_params(&c2, &c2, KernelMapParams { tensor_stride: 2, ..KernelMapParams::new(7) }).unwrap();
    let plan2 = ConvPlan::new(&m2.in_idx, &m2.out_idx, &m2.offset_ptr, c2.len(), c2.len()).unwrap();
    let (x, w) = (rv(c2.len() * 8), rv(343 * 64));
    let ms = median_ms(reps, || { std::hint::black_box(plan2.forward(&x, &w, 8, 8).unwrap()); });
    total += ms;
    println!("conv k7 s2 C=8: {ms:7.2} ms  {:5.1} GFLOP/s", 2.0 * m2.in_idx.len() as f64 * 64.0 / ms / 1e6);
    for (ci, co) in [(96usize, 24usize), (24, 96), (384, 64), (64, 256), (256, 64), (32, 8), (8, 32)] {
        let x = rv(n * ci);
        let w = rv(ci * co);
        let ms = median_ms(reps, || { std::hint::black_box(linear(&x, n, ci, &w, co, None, None, None, None).unwrap()); });
        total += ms;
        println!("linear {ci:>3}->{co:>3}: {ms:7.2} ms  {:5.1} GFLOP/s", 2.0 * (n * ci * co) as f64 / ms / 1e6);
    }
    println!("total {total:.2} ms");
}
