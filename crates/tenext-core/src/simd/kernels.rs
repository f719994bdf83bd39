//! The portable bodies of the convolution micro-kernels. Called directly they are the safe scalar
//! twins; inlined into the `#[target_feature]` wrappers of `x86.rs` they compile to AVX2 / AVX-512.
//!
//! Every product is accumulated with `f32::mul_add` (one rounding), in a fixed order per output
//! element, so every ISA and every tiling produces bitwise the same result. (A single output
//! column is a dot product in 16 lane sums instead, the same on every ISA too.) Register tiles are
//! `[[f32; T]; R]` arrays with constant bounds, which LLVM keeps in vector registers.
//!
//! `WIDE` picks register tiles sized for 32 registers of 16 lanes (AVX-512) instead of 16
//! registers of 8 lanes (AVX2 and the scalar twin); the result does not depend on it.

// Kernels take plain slices and sizes (many arguments), and index register tiles with constant
// bounds on purpose (that is what keeps them in registers), so these two lints do not apply.
#![allow(clippy::too_many_arguments, clippy::needless_range_loop)]

/// `out[dst[j] - base] += x[src[j]] @ w` for every pair `j`, where rows of `x` have `cin` values,
/// rows of `out` `cout` values, and `w` is `cin x cout` row-major. `dst` values are distinct.
/// Without `ACC` the rows are overwritten (`=` instead of `+=`): the kernel never reads `out`.
/// `prefetch`: see `simd::fma_rows` (it changes no result).
#[inline(always)]
pub(super) fn fma_rows<const WIDE: bool, const ACC: bool>(x: &[f32], cin: usize, w: &[f32], cout: usize, src: &[u32], dst: &[u32], base: usize, out: &mut [f32],
                                                          prefetch: bool) {
    if cout == 1 {
        // one output column (a per-voxel logit): a dot product along the row, not a scalar
        // multiply-add chain per input channel
        for (&s, &d) in src.iter().zip(dst) {
            let s = s as usize * cin;
            let v = lane_dot(&x[s..s + cin], &w[..cin]);
            let o = &mut out[d as usize - base];
            *o = if ACC { *o + v } else { v };
        }
        return;
    }
    if cin == 1 {
        // one input channel (the stem): a row tile would reload the weight row for every few
        // pairs and spend more on its set-up than on its one multiply-add per column
        let mut col0 = 0;
        while col0 < cout {
            let rem = cout - col0;
            col0 += if WIDE && rem >= 64 {
                scale_rows::<64, ACC>(x, w, cout, col0, src, dst, base, out)
            } else if rem >= 32 {
                scale_rows::<32, ACC>(x, w, cout, col0, src, dst, base, out)
            } else if rem >= 8 {
                scale_rows::<8, ACC>(x, w, cout, col0, src, dst, base, out)
            } else {
                scale_rows::<1, ACC>(x, w, cout, col0, src, dst, base, out)
            };
        }
        return;
    }
    if cin == 8 && cout == 8 && !WIDE {
        // 8 -> 8 channels (TE-NeXt's finest 7^3 convs): the 8 x 8 weight block stays in registers
        // and pairs go four at a time. (With more columns, 8-column strips each re-reading the
        // input rows lost to the row tiles: a 14,467 x 8 -> 32 Linear took 0.26 instead of 0.19 ms.)
        fma_pairs_c8::<ACC>(x, w, src, dst, base, out);
        return;
    }
    // AVX2 tiles keep T/8 x R accumulators, one weight row (T/8) and a broadcast within 15 of the
    // 16 ymm registers: <32, 3> (17) and <24, 4> (16) made LLVM spill accumulators to the stack,
    // a store-load chain in the inner loop (C = 24..64 ran 1.4-1.7x slower on a Zen 2 host,
    // `benches/examples/convk.rs`).
    let mut col0 = 0;
    while col0 < cout {
        let rem = cout - col0;
        // the first strip fetches the rows; the later strips find them in cache
        let pf = prefetch && col0 == 0;
        let step = if WIDE && rem >= 64 {
            fma_tile::<64, 4, ACC>(x, cin, w, cout, col0, src, dst, base, out, pf);
            64
        } else if WIDE && rem >= 32 {
            fma_tile::<32, 6, ACC>(x, cin, w, cout, col0, src, dst, base, out, pf);
            32
        } else if !WIDE && rem >= 32 {
            fma_tile::<16, 6, ACC>(x, cin, w, cout, col0, src, dst, base, out, pf);
            16
        } else if rem >= 24 {
            if WIDE {
                fma_tile::<24, 8, ACC>(x, cin, w, cout, col0, src, dst, base, out, pf);
            } else {
                fma_tile::<24, 3, ACC>(x, cin, w, cout, col0, src, dst, base, out, pf);
            }
            24
        } else if rem >= 16 {
            if WIDE {
                fma_tile::<16, 8, ACC>(x, cin, w, cout, col0, src, dst, base, out, pf);
            } else {
                fma_tile::<16, 6, ACC>(x, cin, w, cout, col0, src, dst, base, out, pf);
            }
            16
        } else if rem >= 8 {
            fma_tile::<8, 8, ACC>(x, cin, w, cout, col0, src, dst, base, out, pf);
            8
        } else {
            fma_tile::<1, 8, ACC>(x, cin, w, cout, col0, src, dst, base, out, pf);
            1
        };
        col0 += step;
    }
}

/// `out[dst[j] - base] (+)= x[src[j]] @ w` for 8 input and 8 output channels: the 8 x 8 weight
/// block is loaded once for all pairs, and each pair is one chain of 8 multiply-adds per column in
/// ascending channel order (the row tiles' order, so their bits), [`C8_PAIRS`] chains in flight
/// at a time. A 7^3 conv at 8 channels (14,467 voxels, one Zen 3 core) took 2.6-2.9 ms in the row
/// tiles (`fma_tile::<8, 8>`, or `<8, 4>`) and takes 1.9-2.0 ms here.
#[inline(always)]
fn fma_pairs_c8<const ACC: bool>(x: &[f32], w: &[f32], src: &[u32], dst: &[u32], base: usize, out: &mut [f32]) {
    let mut wr = [[0f32; 8]; 8];
    for (c, row) in wr.iter_mut().enumerate() {
        row.copy_from_slice(&w[c * 8..c * 8 + 8]);
    }
    let n = src.len().min(dst.len());
    let mut j = 0;
    while j + C8_PAIRS <= n {
        c8_step::<ACC, C8_PAIRS>(x, &wr, &src[j..j + C8_PAIRS], &dst[j..j + C8_PAIRS], base, out);
        j += C8_PAIRS;
    }
    while j < n {
        c8_step::<ACC, 1>(x, &wr, &src[j..j + 1], &dst[j..j + 1], base, out);
        j += 1;
    }
}

/// Pairs per step of [`fma_pairs_c8`]: each pair's 8 multiply-adds per column form one dependent
/// chain (32 cycles of latency), so one pair at a time left the core waiting; two in flight took
/// a 7^3 conv at 8 channels (14,467 voxels, 1 thread, Zen 3) from 2.5 to 2.2 ms, four to 2.0.
const C8_PAIRS: usize = 4;

/// `P` pairs of [`fma_pairs_c8`] at once (`src` and `dst` hold `P` values).
#[inline(always)]
fn c8_step<const ACC: bool, const P: usize>(x: &[f32], wr: &[[f32; 8]; 8], src: &[u32], dst: &[u32], base: usize, out: &mut [f32]) {
    let mut xs: [&[f32]; P] = [&[]; P];
    let mut at = [0usize; P];
    let mut acc = [[0f32; 8]; P];
    for q in 0..P {
        let s = src[q] as usize * 8;
        xs[q] = &x[s..s + 8];
        at[q] = (dst[q] as usize - base) * 8;
        if ACC {
            acc[q].copy_from_slice(&out[at[q]..at[q] + 8]);
        }
    }
    for c in 0..8 {
        for q in 0..P {
            for t in 0..8 {
                acc[q][t] = xs[q][c].mul_add(wr[c][t], acc[q][t]);
            }
        }
    }
    for q in 0..P {
        out[at[q]..at[q] + 8].copy_from_slice(&acc[q]);
    }
}

/// Columns `col0..col0 + T` of `out[dst[j] - base] (+)= x[src[j]] * w` for a single input channel,
/// the weight columns held in registers across all pairs; returns `T`. The same multiply-add per
/// element as the row tiles (onto +0.0 without `ACC`), so the result is bitwise theirs.
#[inline(always)]
fn scale_rows<const T: usize, const ACC: bool>(x: &[f32], w: &[f32], cout: usize, col0: usize, src: &[u32], dst: &[u32], base: usize,
                                               out: &mut [f32]) -> usize {
    let mut wr = [0f32; T];
    wr.copy_from_slice(&w[col0..col0 + T]);
    for (&s, &d) in src.iter().zip(dst) {
        let xv = x[s as usize];
        let o = (d as usize - base) * cout + col0;
        let row: &mut [f32] = &mut out[o..o + T];
        for t in 0..T {
            row[t] = xv.mul_add(wr[t], if ACC { row[t] } else { 0.0 });
        }
    }
    T
}

/// Pairs `R` at a time through [`fma_block`]; with `prefetch`, each tile first asks for the rows of
/// the tile after it. Measured on shuffled rows (real scan at 0.2 m, 3^3 conv after 20 ms pauses,
/// 2 threads, with and without alternating in one process): forward 0.95-0.97x the time at 16
/// channels, 0.80-0.84x at 24 (whose 3-row tiles keep the fewest loads in flight), 0.89-0.94x at
/// 32, 0.92x at 64; on a map of sorted rows, whose neighbours are already near in memory, a first
/// version that always prefetched took 1.03-1.2x as long, so only scattered plans ask.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn fma_tile<const T: usize, const R: usize, const ACC: bool>(x: &[f32], cin: usize, w: &[f32], cout: usize, col0: usize, src: &[u32], dst: &[u32], base: usize, out: &mut [f32],
                                                             prefetch: bool) {
    let n = src.len().min(dst.len());
    let mut j = 0;
    while j + R <= n {
        if prefetch && j + 2 * R <= n {
            for &s in &src[j + R..j + 2 * R] {
                prefetch_row(x, s as usize * cin, cin);
            }
        }
        fma_block::<T, R, ACC>(x, cin, w, cout, col0, &src[j..j + R], &dst[j..j + R], base, out);
        j += R;
    }
    // The leftover rows in tiles of 4 and 2 before single rows: a one-row tile is a chain of
    // dependent multiply-adds (latency-bound, about 4x slower per pair), and with segments of a
    // few dozen pairs the leftovers are a large share of the work.
    if R > 4 && n - j >= 4 {
        fma_block::<T, 4, ACC>(x, cin, w, cout, col0, &src[j..j + 4], &dst[j..j + 4], base, out);
        j += 4;
    }
    if R > 2 && n - j >= 2 {
        fma_block::<T, 2, ACC>(x, cin, w, cout, col0, &src[j..j + 2], &dst[j..j + 2], base, out);
        j += 2;
    }
    while j < n {
        fma_block::<T, 1, ACC>(x, cin, w, cout, col0, &src[j..j + 1], &dst[j..j + 1], base, out);
        j += 1;
    }
}

/// Asks the cache for the `len` values of `x` from `at`, one request per 16 values from the first
/// (a row that starts inside a 64-byte line may leave its last line to the load itself: asking
/// for the last value too measured no better); a hint that changes no result, and nothing off
/// x86-64 or outside `x`.
#[inline(always)]
pub(super) fn prefetch_row(x: &[f32], at: usize, len: usize) {
    #[cfg(target_arch = "x86_64")]
    for v in x.get(at..at + len).unwrap_or(&[]).iter().step_by(16) {
        // SAFETY: `_mm_prefetch` (SSE, part of every x86-64 CPU) only hints the cache: it never
        // faults and reads nothing into the program, and `v` is a valid reference besides.
        unsafe { std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>((v as *const f32).cast::<i8>()) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (x, at, len);
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn fma_block<const T: usize, const R: usize, const ACC: bool>(x: &[f32], cin: usize, w: &[f32], cout: usize, col0: usize, src: &[u32], dst: &[u32], base: usize, out: &mut [f32]) {
    let mut xs: [&[f32]; R] = [&[]; R];
    for r in 0..R {
        let s = src[r] as usize * cin;
        xs[r] = &x[s..s + cin];
    }
    let mut acc = [[0f32; T]; R];
    if ACC {
        for r in 0..R {
            let d = (dst[r] as usize - base) * cout + col0;
            acc[r].copy_from_slice(&out[d..d + T]);
        }
    }
    for c in 0..cin {
        let wr: &[f32] = &w[c * cout + col0..c * cout + col0 + T];
        for r in 0..R {
            let xv = xs[r][c];
            for t in 0..T {
                acc[r][t] = xv.mul_add(wr[t], acc[r][t]);
            }
        }
    }
    for r in 0..R {
        let d = (dst[r] as usize - base) * cout + col0;
        out[d..d + T].copy_from_slice(&acc[r]);
    }
}

/// The rows of every pair copied into `scratch`, one after another: `(x rows, g rows)`, pair `j`'s
/// at row `j` of each (the `DENSE` layout of [`outer_tiles`]).
pub(super) fn copy_pair_rows<'a>(x: &[f32], cin: usize, g: &[f32], cout: usize, src: &[u32], dst: &[u32],
                                 scratch: &'a mut Vec<f32>) -> (&'a [f32], &'a [f32]) {
    scratch.clear();
    scratch.reserve(src.len() * cin + dst.len() * cout);
    for &s in src {
        scratch.extend_from_slice(&x[s as usize * cin..(s as usize + 1) * cin]);
    }
    for &d in dst {
        scratch.extend_from_slice(&g[d as usize * cout..(d as usize + 1) * cout]);
    }
    scratch.split_at(src.len() * cin)
}

/// `acc += sum_j x[src[j]]^T @ g[dst[j]]`: rows of `x` have `cin` values, rows of `g` `cout`,
/// `acc` is `cin x cout` row-major; each element sums its pairs in ascending `j`. With `DENSE`,
/// row `j` of `x` and of `g` is pair `j`'s (rows copied by `simd::outer_acc`; `src` and `dst`
/// unused).
#[inline(always)]
pub(super) fn outer_tiles<const WIDE: bool, const DENSE: bool>(x: &[f32], cin: usize, g: &[f32], cout: usize, src: &[u32], dst: &[u32], acc: &mut [f32]) {
    let mut col0 = 0;
    while col0 < cout {
        let rem = cout - col0;
        let step = if rem >= 64 && WIDE {
            outer_cols::<64, 4, DENSE>(x, cin, g, cout, col0, src, dst, acc);
            64
        } else if rem >= 32 {
            if WIDE {
                outer_cols::<32, 4, DENSE>(x, cin, g, cout, col0, src, dst, acc);
            } else {
                outer_cols::<32, 2, DENSE>(x, cin, g, cout, col0, src, dst, acc);
            }
            32
        } else if rem >= 24 {
            outer_cols::<24, 4, DENSE>(x, cin, g, cout, col0, src, dst, acc);
            24
        } else if rem >= 16 {
            // <16, 8> compiles to far slower code (measured 5 vs 33 GFLOP/s); keep 4 rows.
            outer_cols::<16, 4, DENSE>(x, cin, g, cout, col0, src, dst, acc);
            16
        } else if rem >= 8 {
            outer_cols::<8, 8, DENSE>(x, cin, g, cout, col0, src, dst, acc);
            8
        } else {
            outer_cols::<1, 8, DENSE>(x, cin, g, cout, col0, src, dst, acc);
            1
        };
        col0 += step;
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn outer_cols<const T: usize, const R: usize, const DENSE: bool>(x: &[f32], cin: usize, g: &[f32], cout: usize, col0: usize, src: &[u32],
                                                                 dst: &[u32], acc: &mut [f32]) {
    let mut c0 = 0;
    while c0 + R <= cin {
        outer_block::<T, R, DENSE>(x, cin, g, cout, col0, c0, src, dst, acc);
        c0 += R;
    }
    while c0 < cin {
        outer_block::<T, 1, DENSE>(x, cin, g, cout, col0, c0, src, dst, acc);
        c0 += 1;
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn outer_block<const T: usize, const R: usize, const DENSE: bool>(x: &[f32], cin: usize, g: &[f32], cout: usize, col0: usize, c0: usize,
                                                                  src: &[u32], dst: &[u32], acc: &mut [f32]) {
    let mut a = [[0f32; T]; R];
    for r in 0..R {
        let d = (c0 + r) * cout + col0;
        a[r].copy_from_slice(&acc[d..d + T]);
    }
    // The same multiply-adds in both loops (a closure for them kept the tile out of registers).
    if DENSE {
        for (xr, gr) in x.chunks_exact(cin).zip(g.chunks_exact(cout)) {
            let (xv, gr): (&[f32], &[f32]) = (&xr[c0..c0 + R], &gr[col0..col0 + T]);
            for r in 0..R {
                for t in 0..T {
                    a[r][t] = xv[r].mul_add(gr[t], a[r][t]);
                }
            }
        }
    } else {
        for (&s, &d) in src.iter().zip(dst) {
            let (xo, go) = (s as usize * cin + c0, d as usize * cout + col0);
            let (xv, gr): (&[f32], &[f32]) = (&x[xo..xo + R], &g[go..go + T]);
            for r in 0..R {
                for t in 0..T {
                    a[r][t] = xv[r].mul_add(gr[t], a[r][t]);
                }
            }
        }
    }
    for r in 0..R {
        let d = (c0 + r) * cout + col0;
        acc[d..d + T].copy_from_slice(&a[r]);
    }
}

/// Activation codes of [`norm_act_rows`] (const generic, so each variant is its own loop).
pub(super) const ACT_IDENTITY: u8 = 0;
pub(super) const ACT_RELU: u8 = 1;
pub(super) const ACT_GELU: u8 = 2;

/// Sum of `v` in a fixed order: 16 lane sums (element `j` into lane `j % 16`), then a fixed tree.
/// The same code on every ISA, so every ISA gets the same bits.
#[inline(always)]
fn lane_sum(v: &[f32], mut f: impl FnMut(f32) -> f32) -> f32 {
    let mut acc = [0f32; 16];
    let mut chunks = v.chunks_exact(16);
    for ch in &mut chunks {
        for t in 0..16 {
            acc[t] += f(ch[t]);
        }
    }
    for (t, &x) in chunks.remainder().iter().enumerate() {
        acc[t] += f(x);
    }
    lane_tree(acc)
}

/// The sum of 16 lane sums by a fixed tree (lane `t` plus lane `t + 8`, then `t + 4`, ...).
#[inline(always)]
fn lane_tree(mut acc: [f32; 16]) -> f32 {
    let mut w = 8;
    while w > 0 {
        for t in 0..w {
            acc[t] += acc[t + w];
        }
        w /= 2;
    }
    acc[0]
}

/// `a . b` in a fixed order: 16 lane sums of fused multiply-adds (element `j` into lane `j % 16`),
/// then the fixed tree of [`lane_sum`].
#[inline(always)]
fn lane_dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 16];
    let (mut ca, mut cb) = (a.chunks_exact(16), b.chunks_exact(16));
    for (xa, xb) in (&mut ca).zip(&mut cb) {
        for t in 0..16 {
            acc[t] = xa[t].mul_add(xb[t], acc[t]);
        }
    }
    for (t, (&xa, &xb)) in ca.remainder().iter().zip(cb.remainder()).enumerate() {
        acc[t] = xa.mul_add(xb, acc[t]);
    }
    lane_tree(acc)
}

/// `erfc(t)` for `t >= 0` by Abramowitz & Stegun 7.1.28 (`1 / (1 + a1 t + ... + a6 t^6)^16`,
/// absolute error below 3e-7): only multiply-adds and one division, so it vectorises.
#[inline(always)]
fn erfc_nonneg(t: f32) -> f32 {
    const A: [f32; 6] = [0.070_523_08, 0.042_282_01, 0.009_270_527, 0.000_152_014_3, 0.000_276_567_2, 0.000_043_063_8];
    let mut p = A[5];
    for &a in A[..5].iter().rev() {
        p = p.mul_add(t, a);
    }
    p = p.mul_add(t, 1.0);
    let p2 = p * p;
    let p4 = p2 * p2;
    let p8 = p4 * p4;
    1.0 / (p8 * p8)
}

/// The exact (erf) GELU, `0.5 x (1 + erf(x / sqrt 2))`, to about 3e-7 |x| absolute.
#[inline(always)]
pub(super) fn gelu(x: f32) -> f32 {
    let q = erfc_nonneg(x.abs() * std::f32::consts::FRAC_1_SQRT_2);
    let s = if x >= 0.0 { 2.0 - q } else { q };
    0.5 * x * s
}

/// Per row of `c` values: `out = act((row - mean) / sqrt(var + eps) * gamma + beta) + residual`,
/// with the biased variance (as `torch.nn.LayerNorm`). Rows come from `inp` or, when `inp` is
/// `None`, from `out` itself (normalised in place).
#[inline(always)]
pub(super) fn norm_act_rows<const ACT: u8>(inp: Option<&[f32]>, c: usize, gamma: &[f32], beta: &[f32], eps: f32, residual: Option<&[f32]>,
                                          out: &mut [f32]) {
    if c == 0 {
        return;
    }
    for (r, row_out) in out.chunks_exact_mut(c).enumerate() {
        // In place, each element is read before it is written: no copy of the row (a copy into a
        // scratch row stalled the vector loads that read it back, about 100 cycles a row).
        let row: &[f32] = match inp {
            Some(x) => &x[r * c..(r + 1) * c],
            None => row_out,
        };
        let (mean, rstd) = row_stats(row, eps);
        finish_row::<ACT>(inp.map(|x| &x[r * c..(r + 1) * c]), row_out, mean, rstd, gamma, beta, residual.map(|v| &v[r * c..(r + 1) * c]));
    }
}

/// `(mean, 1 / sqrt(biased variance + eps))` of one row: lane sums (`lane_sum`), the first for
/// the mean, the second of squared deviations from it. AVX-512 computes the same numbers for 16
/// rows at a time (`x86::norm_act_rows_avx512`) and must follow these operations exactly.
#[inline(always)]
pub(super) fn row_stats(row: &[f32], eps: f32) -> (f32, f32) {
    let inv_c = 1.0 / row.len() as f32;
    let mean = lane_sum(row, |v| v) * inv_c;
    let var = lane_sum(row, |v| (v - mean) * (v - mean)) * inv_c;
    (mean, 1.0 / (var + eps).sqrt())
}

/// One row's normalisation, activation and residual add, given its statistics: `out = act((v -
/// mean) * rstd * gamma + beta) + residual`, `v` from `inp` or (when `None`) from `row_out` itself.
#[inline(always)]
pub(super) fn finish_row<const ACT: u8>(inp: Option<&[f32]>, row_out: &mut [f32], mean: f32, rstd: f32, gamma: &[f32], beta: &[f32],
                                        residual: Option<&[f32]>) {
    let c = row_out.len();
    let (gamma, beta) = (&gamma[..c], &beta[..c]);
    let y_of = |v: f32, g: f32, b: f32| {
        let y = ((v - mean) * rstd).mul_add(g, b);
        match ACT {
            ACT_RELU => {
                if y < 0.0 {
                    0.0
                } else {
                    y
                }
            }
            ACT_GELU => gelu(y),
            _ => y,
        }
    };
    // zipped iterators of equal length: no bounds checks, so the loops vectorise
    match inp {
        Some(x) => {
            for ((o, &v), (&g, &b)) in row_out.iter_mut().zip(&x[..c]).zip(gamma.iter().zip(beta)) {
                *o = y_of(v, g, b);
            }
        }
        None => {
            for (o, (&g, &b)) in row_out.iter_mut().zip(gamma.iter().zip(beta)) {
                *o = y_of(*o, g, b);
            }
        }
    }
    if let Some(res) = residual {
        for (o, &v) in row_out.iter_mut().zip(&res[..c]) {
            *o += v;
        }
    }
}
