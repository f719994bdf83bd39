//! Repeats one kernel map for profiling. Usage: km threads voxel k stride(1|2) shuffled(0|1) reps [map|plan|caller-plan]
//! (`plan`: the fused conv's map and plan, `kernel_map_ordered` + `ConvPlan::from_ordered_map`; `caller-plan`: `kernel_map` +
//! `ConvPlan::from_map`); `KM_SLEEP_MS=m` sleeps m ms before each timed call
use tenext_core::*;
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let arg = |i: usize, d: &str| a.get(i).cloned().unwrap_or(d.into());
    let (threads, voxel, k, stride, shuf, reps): (usize, f64, u32, i32, u32, usize) = (arg(1, "2").parse().unwrap(), arg(2, "0.05").parse().unwrap(),
        arg(3, "3").parse().unwrap(), arg(4, "1").parse().unwrap(), arg(5, "1").parse().unwrap(), arg(6, "50").parse().unwrap());
    let mode = arg(7, "map");
    let b = std::fs::read("/work/shared/data/real/semantickitti/seq00_000000_mini-kitti/000000.bin").unwrap();
    let pts: Vec<[f32; 3]> = b.chunks_exact(16).map(|r| { let f = |i: usize| f32::from_le_bytes(r[i..i + 4].try_into().unwrap()); [f(0), f(4), f(8)] }).collect();
    set_num_threads(threads);
    let mut c = voxelize(&pts, [voxel; 3]).unwrap().coords;
    if shuf == 1 {
        let mut rng = tenext_core::test_utils::Lcg::new(3);
        for i in (1..c.len()).rev() { c.swap(i, rng.next() as usize % (i + 1)); }
    }
    let out = if stride == 1 { c.clone() } else { downsample(&c, stride, 1).unwrap().coords };
    let c0 = cpu_ms();
    let sleep_ms: u64 = std::env::var("KM_SLEEP_MS").ok().and_then(|v| v.parse().ok()).unwrap_or(0);
    let mut t: Vec<f64> = (0..reps).map(|_| { if sleep_ms > 0 { std::thread::sleep(std::time::Duration::from_millis(sleep_ms)); } let s = std::time::Instant::now();
        let target = if stride == 1 { &c } else { &out };
        match mode.as_str() {
            "plan" => { std::hint::black_box(ConvPlan::from_ordered_map(kernel_map_ordered(&c, target, KernelMapParams::new(k)).unwrap(), c.len(), target.len()).unwrap()); }
            "caller-plan" => { std::hint::black_box(ConvPlan::from_map(kernel_map(&c, target, k).unwrap(), c.len(), target.len()).unwrap()); }
            _ => { std::hint::black_box(kernel_map(&c, target, k).unwrap()); }
        }
        s.elapsed().as_secs_f64() * 1e3 }).collect();
    t.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!("median {:.2} ms, cpu {:.2} ms/rep", t[reps / 2], (cpu_ms() - c0) / reps as f64);
}

/// Process CPU time (user + system) in ms, from /proc/self/stat (100 Hz ticks): robust to other
/// work on a shared machine, unlike wall time.
fn cpu_ms() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let f: Vec<&str> = s.rsplit(')').next().unwrap_or("").split_whitespace().collect();
    (f.get(11).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0) + f.get(12).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0)) * 10.0
}
