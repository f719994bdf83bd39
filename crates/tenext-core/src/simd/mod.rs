//! Runtime-dispatched SIMD kernels of the fused sparse convolution, and of a few per-point loops
//! (voxelize's sort words and bounds, the planner's nearest-node scan): the crate's only `unsafe`.
//!
//! Each kernel has one portable body (the convolution's in `kernels.rs`, the others here).
//! Called directly, that body is the safe scalar twin; `x86.rs` instantiates it inside
//! `#[target_feature]` functions for AVX-512 and AVX2 + FMA. [`Isa::detect`] picks the best one
//! the CPU supports (once, cached), and the dispatchers below call a target-feature function only
//! for an ISA that was detected: that check is what makes the `unsafe` calls sound.
//! `TENEXT_SIMD=scalar|avx2|avx512` caps the choice (never above what the CPU has), e.g. to
//! compare ISAs from Python.
//!
//! All variants accumulate with fused multiply-adds in the same order (the point loops use no
//! fused operations), so they agree bitwise.

mod kernels;
#[cfg(target_arch = "x86_64")]
mod x86;

use crate::dense::Activation;
use std::sync::OnceLock;

/// An instruction set the kernels are compiled for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Isa {
    /// Portable Rust (the safe twin; `mul_add` without hardware FMA is slow but exact).
    Scalar,
    /// AVX2 with FMA: 16 registers of 8 floats.
    Avx2Fma,
    /// AVX-512F: 32 registers of 16 floats.
    Avx512f,
}

impl Isa {
    /// The best ISA this CPU supports, capped by `TENEXT_SIMD` (read once per process).
    pub fn detect() -> Isa {
        static ISA: OnceLock<Isa> = OnceLock::new();
        *ISA.get_or_init(|| {
            let best = Isa::best_supported();
            match std::env::var("TENEXT_SIMD").ok().as_deref() {
                Some("scalar") => Isa::Scalar,
                Some("avx2") => best.min(Isa::Avx2Fma),
                _ => best,
            }
        })
    }

    fn best_supported() -> Isa {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Isa::Avx512f;
            }
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                return Isa::Avx2Fma;
            }
        }
        Isa::Scalar
    }

    /// Whether this CPU can run kernels compiled for `self`.
    pub fn is_supported(self) -> bool {
        self <= Isa::best_supported()
    }

    /// The name reported by `build_info()`: `"avx512f"`, `"avx2+fma"` or `"scalar"`.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Scalar => "scalar",
            Isa::Avx2Fma => "avx2+fma",
            Isa::Avx512f => "avx512f",
        }
    }
}

/// The name of the ISA the fused convolution kernels dispatch to on this machine.
///
/// ```
/// assert!(["avx512f", "avx2+fma", "scalar"].contains(&tenext_core::simd_isa()));
/// ```
pub fn simd_isa() -> &'static str {
    Isa::detect().name()
}

/// `out[dst[j] - base] += x[src[j]] @ w` for every pair `j` (`w` is `cin x cout` row-major, `dst`
/// values distinct); with `accumulate` false, `=` instead of `+=` (the rows' old values are never
/// read). `prefetch`: the `src` rows lie far apart (a map of shuffled rows), so the kernels ask
/// for the next tile's rows before computing the current one; the result is the same either way.
/// Falls back to the scalar twin for an ISA the CPU lacks.
#[allow(clippy::too_many_arguments)]
pub(crate) fn fma_rows(isa: Isa, accumulate: bool, x: &[f32], cin: usize, w: &[f32], cout: usize, src: &[u32], dst: &[u32], base: usize,
                       out: &mut [f32], prefetch: bool) {
    macro_rules! run {
        ($m:ident :: $f:ident, $($wide:literal)?) => {
            if accumulate {
                $m::$f::<$($wide,)? true>(x, cin, w, cout, src, dst, base, out, prefetch)
            } else {
                $m::$f::<$($wide,)? false>(x, cin, w, cout, src, dst, base, out, prefetch)
            }
        };
    }
    #[cfg(target_arch = "x86_64")]
    if isa.is_supported() {
        match isa {
            // SAFETY: `is_supported` checked the CPU features the function is compiled for.
            Isa::Avx512f => return unsafe { run!(x86::fma_rows_avx512,) },
            // SAFETY: as above.
            Isa::Avx2Fma => return unsafe { run!(x86::fma_rows_avx2,) },
            Isa::Scalar => {}
        }
    }
    let _ = isa;
    run!(kernels::fma_rows, false)
}

/// `acc += sum_j x[src[j]]^T @ g[dst[j]]` (`acc` `cin x cout`, rows of `x` `cin`, of `g` `cout`);
/// `scratch` holds copied rows (reused between calls).
///
/// From 32 output columns the pairs' rows are first copied into `scratch` (the `x` rows, then the
/// `g` rows), and the register tiles walk those consecutive rows instead of computing every
/// pair's two row addresses again in each of the `cin / R x cout / T` tiles: a 3^3 weight
/// gradient on a real scan at 0.2 m (237,623 pairs, one Zen 3 core) at 32 and 64 channels
/// 12.5-13.8 -> 10.8-11.4 ms and 55.5 -> 43.8-44.1 ms. Below that the copies (a `memcpy` call
/// per row) cost more than they save (24 channels 5.1-5.4 -> 5.5-6.5 ms), and the tiles read
/// through the indices. The two loops are separate instantiations: compiled into one function,
/// the indexed one ran 1.1-1.7x slower.
#[allow(clippy::too_many_arguments)]
pub(crate) fn outer_acc(isa: Isa, x: &[f32], cin: usize, g: &[f32], cout: usize, src: &[u32], dst: &[u32], acc: &mut [f32],
                        scratch: &mut Vec<f32>) {
    let n = src.len().min(dst.len());
    let dense = cout >= 32 && cin > 0;
    let (x, g) = if dense { kernels::copy_pair_rows(x, cin, g, cout, &src[..n], &dst[..n], scratch) } else { (x, g) };
    let (src, dst) = (&src[..n], &dst[..n]);
    macro_rules! run {
        ($m:ident :: $f:ident, $($wide:literal)?) => {
            if dense {
                $m::$f::<$($wide,)? true>(x, cin, g, cout, src, dst, acc)
            } else {
                $m::$f::<$($wide,)? false>(x, cin, g, cout, src, dst, acc)
            }
        };
    }
    #[cfg(target_arch = "x86_64")]
    if isa.is_supported() {
        match isa {
            // SAFETY: `is_supported` checked the CPU features the function is compiled for.
            Isa::Avx512f => return unsafe { run!(x86::outer_acc_avx512,) },
            // SAFETY: as above.
            Isa::Avx2Fma => return unsafe { run!(x86::outer_acc_avx2,) },
            Isa::Scalar => {}
        }
    }
    let _ = isa;
    run!(kernels::outer_tiles, false)
}

/// Asks the cache for rows `rows` of `x` (`c` values each): a hint that changes no result (the
/// weight gradient of a scattered plan, `ConvPlan::backward_weight`, fetches its next chunk's
/// feature rows while it sums the current one: on shuffled rows, real scan at 0.2 m, 3^3, 2 threads,
/// alternating in one process, 0.85-0.93x the time at 16 channels, 0.85-0.94x at 24, 0.88-0.89x at
/// 32, 0.98-0.99x at 64).
pub(crate) fn prefetch_rows(x: &[f32], c: usize, rows: &[u32]) {
    for &r in rows {
        kernels::prefetch_row(x, r as usize * c, c);
    }
}

/// Row-wise LayerNorm, activation and residual add (see `kernels::norm_act_rows`): rows from `inp`,
/// or from `out` in place when `inp` is `None`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn norm_act_rows(isa: Isa, act: Activation, inp: Option<&[f32]>, c: usize, gamma: &[f32], beta: &[f32], eps: f32,
                            residual: Option<&[f32]>, out: &mut [f32]) {
    macro_rules! run {
        ($m:ident :: $f:ident) => {
            match act {
                Activation::Identity => $m::$f::<{ kernels::ACT_IDENTITY }>(inp, c, gamma, beta, eps, residual, out),
                Activation::Relu => $m::$f::<{ kernels::ACT_RELU }>(inp, c, gamma, beta, eps, residual, out),
                Activation::Gelu => $m::$f::<{ kernels::ACT_GELU }>(inp, c, gamma, beta, eps, residual, out),
            }
        };
    }
    #[cfg(target_arch = "x86_64")]
    if isa.is_supported() {
        match isa {
            // SAFETY: `is_supported` checked the CPU features the function is compiled for.
            Isa::Avx512f => return unsafe { run!(x86::norm_act_rows_avx512) },
            // SAFETY: as above.
            Isa::Avx2Fma => return unsafe { run!(x86::norm_act_rows_avx2) },
            Isa::Scalar => {}
        }
    }
    let _ = isa;
    run!(kernels::norm_act_rows)
}

/// How the voxelizer's fast path turns a point into its radix-sort word (voxelize.rs): the word is
/// the point's index plus, per axis, `floor(p / size) - min` shifted to its bit field. Every
/// point is known to be finite and in range before this runs, so no lane needs a check.
#[derive(Debug, Clone, Copy)]
pub(crate) struct VoxelWords {
    /// Voxel edge per axis.
    pub size: [f64; 3],
    /// Smallest voxel coordinate per axis over the points.
    pub min: [i64; 3],
    /// Left shift of each axis' field in the word (index bits plus the field's dense-key shift).
    pub shl: [u32; 3],
}

impl VoxelWords {
    /// The word of one point (already widened to `f64`) with element index `index`: the scalar
    /// twin of the vector kernels, and the path for `f64` input.
    #[inline(always)]
    pub fn word(&self, p: [f64; 3], index: u64) -> u64 {
        let mut w = index;
        for (((&p, &size), &min), &shl) in p.iter().zip(&self.size).zip(&self.min).zip(&self.shl) {
            let c = crate::voxelize::floor_in_range(p / size) as i64;
            w = w.wrapping_add(((c - min) as u64) << shl);
        }
        w
    }
}

/// `out[j] = q.word(points[j], first + j)` for every point (`out.len() == points.len()`), 16
/// points per step on AVX-512 and 8 on AVX2 (bitwise the same words: one correctly rounded
/// division and an exact floor per coordinate either way).
pub(crate) fn voxel_words(isa: Isa, points: &[[f32; 3]], q: &VoxelWords, first: u64, out: &mut [u64]) {
    assert_eq!(points.len(), out.len(), "one word per point");
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx512f && isa.is_supported() {
        // SAFETY: `is_supported` checked the CPU features the function is compiled for.
        return unsafe { x86::voxel_words_avx512(points, q, first, out) };
    }
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx2Fma && isa.is_supported() {
        // SAFETY: `is_supported` checked the CPU features the function is compiled for.
        return unsafe { x86::voxel_words_avx2(points, q, first, out) };
    }
    let _ = isa;
    voxel_words_portable(points, q, first, out)
}

/// A coordinate type [`point_bounds`] reads.
pub(crate) trait Coord: Copy + PartialOrd + std::ops::Mul<Output = Self> + std::ops::AddAssign + From<f32> {}
impl Coord for f32 {}
impl Coord for f64 {}

/// Per-axis minimum and maximum of points (`[[+inf; 3], [-inf; 3]]` for none), and whether every
/// coordinate is finite. Exact (comparisons only), so `f32` extremes widened to `f64` are the
/// `f64` extremes.
pub(crate) fn point_bounds<T: Coord>(isa: Isa, points: &[[T; 3]]) -> ([[T; 3]; 2], bool) {
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx512f && isa.is_supported() {
        // SAFETY: `is_supported` checked the CPU features the function is compiled for.
        return unsafe { x86::point_bounds_avx512(points) };
    }
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx2Fma && isa.is_supported() {
        // SAFETY: `is_supported` checked the CPU features the function is compiled for.
        return unsafe { x86::point_bounds_avx2(points) };
    }
    let _ = isa;
    point_bounds_portable(points)
}

/// The portable body of [`point_bounds`]: 48 independent lanes (16 points), so that the loop
/// vectorises instead of waiting on one `min` chain per axis; a NaN or Inf turns the `v * 0`
/// sums into NaN.
#[inline(always)]
fn point_bounds_portable<T: Coord>(points: &[[T; 3]]) -> ([[T; 3]; 2], bool) {
    const L: usize = 48;
    let (inf, zero0) = (T::from(f32::INFINITY), T::from(0.0));
    let neg_inf = T::from(f32::NEG_INFINITY);
    let (mut lo, mut hi, mut zero) = ([inf; L], [neg_inf; L], [zero0; L]);
    let chunks = points.as_flattened().chunks_exact(L);
    let rest = chunks.remainder();
    let mut lane = |j: usize, v: T| {
        lo[j] = if v < lo[j] { v } else { lo[j] };
        hi[j] = if v > hi[j] { v } else { hi[j] };
        zero[j] += v * zero0;
    };
    // whole chunks indexed with constant bounds (what lets the loop vectorise), then the rest
    #[allow(clippy::needless_range_loop)]
    for c in chunks {
        for j in 0..L {
            lane(j, c[j]);
        }
    }
    for (j, &v) in rest.iter().enumerate() {
        lane(j, v);
    }
    let mut out = [[inf; 3], [neg_inf; 3]];
    for j in 0..L {
        let a = j % 3;
        out[0][a] = if lo[j] < out[0][a] { lo[j] } else { out[0][a] };
        out[1][a] = if hi[j] > out[1][a] { hi[j] } else { out[1][a] };
    }
    (out, zero.iter().all(|&z| z == zero0))
}

/// The scalar twin of [`voxel_words`].
#[inline(always)]
fn voxel_words_portable(points: &[[f32; 3]], q: &VoxelWords, first: u64, out: &mut [u64]) {
    for (j, (p, o)) in points.iter().zip(out).enumerate() {
        *o = q.word(p.map(f64::from), first + j as u64);
    }
}

/// The index of the point `(xs[i], ys[i])` nearest to `p` (squared distance `dx * dx + dy * dy`;
/// ties: the lowest index), or `None` for no points. The RRT's nearest-node search on a small
/// tree, where a scan of every node in vector registers beats a grid search. Exact: every variant
/// computes the same distances and compares them, so all agree bitwise.
pub(crate) fn nearest_2d(isa: Isa, p: [f64; 2], xs: &[f64], ys: &[f64]) -> Option<u32> {
    assert_eq!(xs.len(), ys.len(), "one y per x");
    assert!(xs.len() <= u32::MAX as usize, "at most 2^32 - 1 points");
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx512f && isa.is_supported() {
        // SAFETY: `is_supported` checked the CPU features the function is compiled for.
        return unsafe { x86::nearest_2d_avx512(p, xs, ys) };
    }
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx2Fma && isa.is_supported() {
        // SAFETY: `is_supported` checked the CPU features the function is compiled for.
        return unsafe { x86::nearest_2d_avx2(p, xs, ys) };
    }
    let _ = isa;
    nearest_2d_portable(p, xs, ys)
}

/// The portable body of [`nearest_2d`]: [`NEAREST_LANES`] independent lanes with branch-free
/// selects (what lets the loop vectorise), each keeping its best distance and index; within a
/// lane indices only grow, so the strict `<` keeps a tie's lowest index, and the lanes are merged
/// by (distance, index).
#[inline(always)]
fn nearest_2d_portable(p: [f64; 2], xs: &[f64], ys: &[f64]) -> Option<u32> {
    const L: usize = NEAREST_LANES;
    let n = xs.len().min(ys.len());
    let (xs, ys) = (&xs[..n], &ys[..n]);
    let mut best = [f64::INFINITY; L];
    let mut best_id = [u64::MAX; L];
    let mut ids: [u64; L] = std::array::from_fn(|l| l as u64);
    // whole chunks indexed with constant bounds into register-held lane arrays (a closure over
    // them made LLVM keep them in memory and store through masks, slow on some CPUs)
    #[allow(clippy::needless_range_loop)]
    for (cx, cy) in xs.chunks_exact(L).zip(ys.chunks_exact(L)) {
        for l in 0..L {
            let (dx, dy) = (cx[l] - p[0], cy[l] - p[1]);
            let d2 = dx * dx + dy * dy;
            let closer = d2 < best[l];
            best[l] = if closer { d2 } else { best[l] };
            best_id[l] = if closer { ids[l] } else { best_id[l] };
            ids[l] += L as u64;
        }
    }
    let done = n - n % L;
    for (j, (&x, &y)) in xs[done..].iter().zip(&ys[done..]).enumerate() {
        let (dx, dy) = (x - p[0], y - p[1]);
        let d2 = dx * dx + dy * dy;
        if d2 < best[j] {
            best[j] = d2;
            best_id[j] = (done + j) as u64;
        }
    }
    let mut out = (f64::INFINITY, u64::MAX);
    for l in 0..L {
        if best[l] < out.0 || (best[l] == out.0 && best_id[l] < out.1) {
            out = (best[l], best_id[l]);
        }
    }
    (out.1 != u64::MAX).then_some(out.1 as u32)
}

/// Lanes of [`nearest_2d_portable`]: four AVX2 registers of four `f64`, enough independent
/// chains to hide the compare-and-blend latency.
const NEAREST_LANES: usize = 8;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_utils::Lcg;

    fn rand_vec(rng: &mut Lcg, n: usize) -> Vec<f32> {
        (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect()
    }

    fn all_isas() -> Vec<Isa> {
        [Isa::Scalar, Isa::Avx2Fma, Isa::Avx512f].into_iter().filter(|i| i.is_supported()).collect()
    }

    #[test]
    fn norm_act_twins_agree_bitwise_and_match_a_float64_reference() {
        let mut rng = Lcg::new(11);
        for &c in &[1usize, 3, 8, 9, 16, 24, 31, 32, 96, 256] {
            // 37 rows: two groups of 16 (AVX-512 computes their statistics together) or four of 8
            // (AVX2) and 5 more;
            // row 3 is all -0.0 and row 20 constant (zero variance: the epsilon alone)
            let n = 37;
            let mut x: Vec<f32> = (0..n * c).map(|_| rng.uniform(-4.0, 4.0)).collect();
            x[3 * c..4 * c].fill(-0.0);
            x[20 * c..21 * c].fill(2.5);
            let gamma = rand_vec(&mut rng, c);
            let beta = rand_vec(&mut rng, c);
            let res = rand_vec(&mut rng, n * c);
            for act in [Activation::Identity, Activation::Relu, Activation::Gelu] {
                for residual in [None, Some(&res[..])] {
                    let mut expect = vec![0f32; n * c];
                    norm_act_rows(Isa::Scalar, act, Some(&x), c, &gamma, &beta, 1e-5, residual, &mut expect);
                    for isa in all_isas() {
                        let mut got = vec![0f32; n * c];
                        norm_act_rows(isa, act, Some(&x), c, &gamma, &beta, 1e-5, residual, &mut got);
                        assert_eq!(got, expect, "{isa:?} {act:?} c {c}");
                        let mut inplace = x.clone();
                        norm_act_rows(isa, act, None, c, &gamma, &beta, 1e-5, residual, &mut inplace);
                        assert_eq!(inplace, expect, "in place {isa:?} {act:?} c {c}");
                    }
                    for r in 0..n {
                        let row: Vec<f64> = x[r * c..(r + 1) * c].iter().map(|&v| v as f64).collect();
                        let mean = row.iter().sum::<f64>() / c as f64;
                        let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / c as f64;
                        for t in 0..c {
                            let y = (row[t] - mean) / (var + 1e-5).sqrt() * gamma[t] as f64 + beta[t] as f64;
                            let y = match act {
                                Activation::Identity => y,
                                Activation::Relu => y.max(0.0),
                                Activation::Gelu => 0.5 * y * (1.0 + erf64(y / std::f64::consts::SQRT_2)),
                            } + residual.map_or(0.0, |v| v[r * c + t] as f64);
                            let got = expect[r * c + t] as f64;
                            assert!((got - y).abs() <= 2e-6 * (1.0 + y.abs()), "{act:?} c {c}: {got} vs {y}");
                        }
                    }
                }
            }
        }
    }

    /// erf by its Taylor series (|x| < 3) or the continued fraction of erfc: a float64 reference.
    fn erf64(x: f64) -> f64 {
        let a = x.abs();
        let v = if a < 3.0 {
            let (mut term, mut sum, mut k) = (a, a, 0.0);
            while term.abs() > 1e-17 * sum.abs() {
                k += 1.0;
                term *= -a * a / k;
                sum += term / (2.0 * k + 1.0);
            }
            sum * 2.0 / std::f64::consts::PI.sqrt()
        } else {
            let mut f = 0.0;
            for k in (1..60).rev() {
                f = (k as f64 / 2.0) / (a + f);
            }
            1.0 - (-a * a).exp() / (std::f64::consts::PI.sqrt() * (a + f))
        };
        v.copysign(x)
    }

    #[test]
    fn nearest_2d_twins_agree_with_brute_force() {
        let mut rng = Lcg::new(11);
        // lane groups and remainders; a coarse grid makes many exact ties, which the lowest index wins
        for n in [0usize, 1, 3, 15, 16, 17, 31, 33, 100, 1000] {
            for grid in [false, true] {
                let pts: Vec<[f64; 2]> = (0..n)
                    .map(|_| {
                        let (x, y) = (rng.uniform(-20.0, 20.0) as f64, rng.uniform(-20.0, 20.0) as f64);
                        if grid { [(x / 4.0).round() * 4.0, (y / 4.0).round() * 4.0] } else { [x, y] }
                    })
                    .collect();
                let (xs, ys): (Vec<f64>, Vec<f64>) = pts.iter().map(|p| (p[0], p[1])).unzip();
                for _ in 0..50 {
                    let q = [(rng.uniform(-24.0, 24.0) as f64).round() * if grid { 1.0 } else { 1.01 }, rng.uniform(-24.0, 24.0) as f64];
                    let d2 = |p: &[f64; 2]| (p[0] - q[0]) * (p[0] - q[0]) + (p[1] - q[1]) * (p[1] - q[1]);
                    let want = (0..n).min_by(|&a, &b| d2(&pts[a]).total_cmp(&d2(&pts[b])).then(a.cmp(&b))).map(|i| i as u32);
                    for isa in all_isas() {
                        assert_eq!(nearest_2d(isa, q, &xs, &ys), want, "{isa:?} n {n} grid {grid} q {q:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn point_bounds_twins_agree_with_a_plain_fold() {
        let mut rng = Lcg::new(9);
        for n in [0usize, 1, 15, 16, 17, 100, 1001] {
            let mut pts: Vec<[f32; 3]> = (0..n).map(|_| [rng.uniform(-50.0, 50.0), rng.uniform(-5.0, 5.0), rng.uniform(-2.0, 1.0)]).collect();
            for bad in [None, Some(f32::NAN), Some(f32::INFINITY), Some(f32::NEG_INFINITY)] {
                if let (Some(b), true) = (bad, n > 0) {
                    pts[n / 2][n % 3] = b;
                }
                let finite = pts.iter().flatten().all(|v| v.is_finite());
                let mut expect = [[f32::INFINITY; 3], [f32::NEG_INFINITY; 3]];
                for p in &pts {
                    for a in 0..3 {
                        expect[0][a] = expect[0][a].min(p[a]);
                        expect[1][a] = expect[1][a].max(p[a]);
                    }
                }
                for isa in all_isas() {
                    let (got, fin) = point_bounds(isa, &pts);
                    assert_eq!(fin, finite, "{isa:?} n {n} {bad:?}");
                    if finite {
                        assert_eq!(got, expect, "{isa:?} n {n}");
                    }
                }
            }
        }
    }

    #[test]
    fn voxel_word_twins_agree_bitwise() {
        let mut rng = Lcg::new(5);
        // 16-point (AVX-512) and 8-point (AVX2) groups and remainders; voxel faces hit exactly,
        // -0.0, negative coordinates
        for n in [0usize, 1, 7, 8, 9, 15, 16, 17, 47, 300] {
            let mut pts: Vec<[f32; 3]> = (0..n).map(|_| [rng.uniform(-40.0, 40.0), rng.uniform(-40.0, 40.0), rng.uniform(-3.0, 2.0)]).collect();
            if n > 2 {
                pts[0] = [-0.0, 0.0, -0.05];
                pts[1] = [0.05, -0.1, 0.15];
                pts[2] = [-40.0, 40.0, 1.95];
            }
            for size in [[0.05, 0.05, 0.05], [0.2, 0.1, 0.3]] {
                let min = std::array::from_fn(|a| pts.iter().map(|p| crate::voxelize::floor_in_range(p[a] as f64 / size[a]) as i64).min().unwrap_or(0));
                let q = VoxelWords { size, min, shl: [37, 25, 17] };
                let first = 1000u64;
                let mut expect = vec![0u64; n];
                voxel_words_portable(&pts, &q, first, &mut expect);
                for (j, p) in pts.iter().enumerate() {
                    let c: [i64; 3] = std::array::from_fn(|a| (p[a] as f64 / size[a]).floor() as i64 - min[a]);
                    assert_eq!(expect[j], first + j as u64 + ((c[0] as u64) << 37) + ((c[1] as u64) << 25) + ((c[2] as u64) << 17), "point {p:?}");
                }
                for isa in all_isas() {
                    let mut got = vec![0u64; n];
                    voxel_words(isa, &pts, &q, first, &mut got);
                    assert_eq!(got, expect, "{isa:?} n {n} size {size:?}");
                }
            }
        }
    }

    #[test]
    fn simd_twins_agree_bitwise_with_scalar() {
        let mut rng = Lcg::new(7);
        // pair counts leave every combination of 4-, 2- and 1-row leftover tiles after full tiles of 4, 6 and 8
        let shapes = [(1, 1), (40, 1), (96, 1), (3, 5), (8, 8), (16, 16), (24, 24), (32, 32), (13, 40), (64, 64), (64, 100), (96, 7), (1, 32), (1, 45), (1, 100),
                      // 24- and 8-column tiles at channel counts below, at and past one 16-lane chunk
                      (2, 24), (9, 24), (17, 24), (96, 24), (128, 24), (129, 24), (2, 8), (24, 8), (32, 8), (128, 8),
                      // 8 input channels: the 8 x 8 weight block in registers (8, 8, above) or row tiles
                      (8, 16), (8, 24), (8, 12)];
        for (&(cin, cout), n_pairs) in shapes.iter().flat_map(|s| [(s, 32u32), (s, 37), (s, 38), (s, 39)]) {
            let n_in = 50;
            let x = rand_vec(&mut rng, n_in * cin);
            let w = rand_vec(&mut rng, cin * cout);
            let src: Vec<u32> = (0..n_pairs).map(|_| rng.next() % n_in as u32).collect();
            let dst: Vec<u32> = (0..n_pairs).map(|j| 5 + 2 * j).collect();
            let base = 5;
            let init = rand_vec(&mut rng, 90 * cout);
            let mut expect = init.clone();
            kernels::fma_rows::<false, true>(&x, cin, &w, cout, &src, &dst, base, &mut expect, false);
            // a naive loop with the same fused multiply-add order
            let mut naive = init.clone();
            for (&s, &d) in src.iter().zip(&dst) {
                for col in 0..cout {
                    let mut a = naive[(d as usize - base) * cout + col];
                    for c in 0..cin {
                        a = x[s as usize * cin + c].mul_add(w[c * cout + col], a);
                    }
                    naive[(d as usize - base) * cout + col] = a;
                }
            }
            if cout == 1 {
                // one column is a dot product in lane sums: other rounding than the naive chain
                for (e, n) in expect.iter().zip(&naive) {
                    assert!((e - n).abs() <= 1e-5 * (1.0 + n.abs()), "dot vs naive, cin {cin}: {e} vs {n}");
                }
            } else {
                assert_eq!(expect, naive, "scalar twin vs naive, cin {cin} cout {cout}");
            }
            for (isa, prefetch) in all_isas().into_iter().flat_map(|isa| [(isa, false), (isa, true)]) {
                let mut got = init.clone();
                fma_rows(isa, true, &x, cin, &w, cout, &src, &dst, base, &mut got, prefetch);
                assert_eq!(got, expect, "fma_rows {isa:?} cin {cin} cout {cout} prefetch {prefetch}");
                // overwriting: the destination rows equal accumulating onto zeros, the others keep their values
                let mut zeroed = init.clone();
                for &d in &dst {
                    zeroed[(d as usize - base) * cout..(d as usize - base + 1) * cout].fill(0.0);
                }
                let mut onto_zero = zeroed.clone();
                kernels::fma_rows::<false, true>(&x, cin, &w, cout, &src, &dst, base, &mut onto_zero, false);
                let mut over = init.clone();
                fma_rows(isa, false, &x, cin, &w, cout, &src, &dst, base, &mut over, prefetch);
                assert_eq!(over, onto_zero, "fma_rows overwrite {isa:?} cin {cin} cout {cout} prefetch {prefetch}");
            }

            let n_out = 90;
            let g = rand_vec(&mut rng, n_out * cout);
            let acc0 = rand_vec(&mut rng, cin * cout);
            let mut expect = acc0.clone();
            outer_acc(Isa::Scalar, &x, cin, &g, cout, &src, &dst, &mut expect, &mut Vec::new());
            let mut naive = acc0.clone();
            for c in 0..cin {
                for col in 0..cout {
                    for (&s, &d) in src.iter().zip(&dst) {
                        let (s, d) = (s as usize, d as usize);
                        naive[c * cout + col] = x[s * cin + c].mul_add(g[d * cout + col], naive[c * cout + col]);
                    }
                }
            }
            assert_eq!(expect, naive, "outer scalar twin vs naive, cin {cin} cout {cout}");
            for isa in all_isas() {
                let mut got = acc0.clone();
                outer_acc(isa, &x, cin, &g, cout, &src, &dst, &mut got, &mut vec![f32::NAN; 7]); // a used scratch
                assert_eq!(got, expect, "outer_acc {isa:?} cin {cin} cout {cout}");
            }
        }
    }
}

