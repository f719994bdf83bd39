//! `#[target_feature]` instantiations of the portable kernels. Each function only inlines its
//! kernel body, so it is as safe as the body; it is `unsafe` because calling code compiled for
//! instructions the CPU may lack is undefined behaviour, which the dispatcher in `mod.rs` rules
//! out with `is_x86_feature_detected!` before every call.
//!
//! Some pieces are hand-written with `std::arch` intrinsics instead, among them the LayerNorm
//! statistics of 16 rows (AVX-512, `row_stats16`) or 8 rows (AVX2, `row_stats8`) at a time, which
//! perform the portable code's operations in its order and are compared with the scalar twin bit
//! for bit in the tests.

use super::kernels;

/// # Safety
/// The CPU must support AVX-512F.
#[target_feature(enable = "avx512f,avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn fma_rows_avx512<const ACC: bool>(x: &[f32], cin: usize, w: &[f32], cout: usize, src: &[u32], dst: &[u32], base: usize, out: &mut [f32],
                                                prefetch: bool) {
    kernels::fma_rows::<true, ACC>(x, cin, w, cout, src, dst, base, out, prefetch)
}

/// # Safety
/// The CPU must support AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn fma_rows_avx2<const ACC: bool>(x: &[f32], cin: usize, w: &[f32], cout: usize, src: &[u32], dst: &[u32], base: usize, out: &mut [f32],
                                                prefetch: bool) {
    kernels::fma_rows::<false, ACC>(x, cin, w, cout, src, dst, base, out, prefetch)
}

/// # Safety
/// The CPU must support AVX-512F.
#[target_feature(enable = "avx512f,avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn outer_acc_avx512<const DENSE: bool>(x: &[f32], cin: usize, g: &[f32], cout: usize, src: &[u32], dst: &[u32], acc: &mut [f32]) {
    kernels::outer_tiles::<true, DENSE>(x, cin, g, cout, src, dst, acc)
}

/// # Safety
/// The CPU must support AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn outer_acc_avx2<const DENSE: bool>(x: &[f32], cin: usize, g: &[f32], cout: usize, src: &[u32], dst: &[u32], acc: &mut [f32]) {
    kernels::outer_tiles::<false, DENSE>(x, cin, g, cout, src, dst, acc)
}

/// # Safety
/// The CPU must support AVX-512F.
#[target_feature(enable = "avx512f,avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn norm_act_rows_avx512<const ACT: u8>(inp: Option<&[f32]>, c: usize, gamma: &[f32], beta: &[f32], eps: f32,
                                                        residual: Option<&[f32]>, out: &mut [f32]) {
    // SAFETY: this function's own contract (AVX-512F) is the helper's only one.
    norm_act_grouped::<ACT, 16>(inp, c, gamma, beta, eps, residual, out, |rows| unsafe { row_stats16(rows, c, eps) })
}

/// `kernels::norm_act_rows` with the statistics of `G` rows at a time from `stats` (which must
/// return `kernels::row_stats` of each of the `G` rows it is given, bitwise), the rest per row.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn norm_act_grouped<const ACT: u8, const G: usize>(inp: Option<&[f32]>, c: usize, gamma: &[f32], beta: &[f32], eps: f32,
                                                   residual: Option<&[f32]>, out: &mut [f32],
                                                   stats: impl Fn(&[f32]) -> ([f32; G], [f32; G])) {
    if c == 0 {
        return;
    }
    let groups = out.len() / c / G;
    for g in 0..groups {
        let rows = g * G * c..(g + 1) * G * c;
        let (mean, rstd) = stats(match inp {
            Some(x) => &x[rows.clone()],
            None => &out[rows.clone()],
        });
        for r in 0..G {
            let at = (g * G + r) * c..(g * G + r + 1) * c;
            kernels::finish_row::<ACT>(inp.map(|x| &x[at.clone()]), &mut out[at.clone()], mean[r], rstd[r], gamma, beta,
                                       residual.map(|v| &v[at.clone()]));
        }
    }
    let done = groups * G * c;
    kernels::norm_act_rows::<ACT>(inp.map(|x| &x[done..]), c, gamma, beta, eps, residual.map(|v| &v[done..]), &mut out[done..])
}

/// `kernels::row_stats` of 16 consecutive rows of `c` values (`rows.len() >= 16 c`), bitwise the
/// same. Per row that is two lane sums, each finished by a fixed tree of horizontal adds (lane
/// `t` plus lane `t + 8`, then `t + 4`, ...) that leaves one value in a whole register, and a
/// scalar square root and division: about 45 cycles a row of dependent latency for rows of 16-32
/// values. Here the trees of 16 rows run together as a transpose-and-add (each level adds the
/// same pairs of lanes, two or four rows per register), and the square roots and divisions as one
/// vector each.
///
/// # Safety
/// The CPU must support AVX-512F.
#[target_feature(enable = "avx512f,avx2,fma")]
unsafe fn row_stats16(rows: &[f32], c: usize, eps: f32) -> ([f32; 16], [f32; 16]) {
    use std::arch::x86_64::*;
    assert!(c > 0 && rows.len() >= 16 * c, "16 rows of c values");
    let inv_c = 1.0 / c as f32;
    // SAFETY: `rows` holds 16 rows of `c` values (checked above), which is `lane_sums16`'s contract.
    unsafe {
        let p = rows.as_ptr();
        let mean = _mm512_mul_ps(lane_sums16(p, c, |v, _| v), _mm512_set1_ps(inv_c));
        let mut m = [0f32; 16];
        _mm512_storeu_ps(m.as_mut_ptr(), mean);
        let var = _mm512_mul_ps(
            lane_sums16(p, c, |v, r| {
                let d = _mm512_sub_ps(v, _mm512_set1_ps(m[r]));
                _mm512_mul_ps(d, d)
            }),
            _mm512_set1_ps(inv_c),
        );
        let rstd = _mm512_div_ps(_mm512_set1_ps(1.0), _mm512_sqrt_ps(_mm512_add_ps(var, _mm512_set1_ps(eps))));
        let mut out = [0f32; 16];
        _mm512_storeu_ps(out.as_mut_ptr(), rstd);
        (m, out)
    }
}

/// `kernels::lane_sum` of `f(v, row)` over 16 rows of `c` values from `p`, one register per row,
/// then their 16 tree sums in one register: onto +0.0 chunk by chunk, then the remainder into the
/// first lanes (the masked add leaves the other lanes as they are), exactly as the portable code.
///
/// # Safety
/// Only inlined into AVX-512F code; `p` must point to 16 rows of `c` values.
#[inline(always)]
unsafe fn lane_sums16(p: *const f32, c: usize, f: impl Fn(std::arch::x86_64::__m512, usize) -> std::arch::x86_64::__m512) -> std::arch::x86_64::__m512 {
    use std::arch::x86_64::*;
    let (full, rem) = (c / 16, c % 16);
    let tail: __mmask16 = ((1u32 << rem) - 1) as __mmask16;
    // SAFETY: the caller's contract: every load stays inside row `r` (`r c .. (r + 1) c`).
    unsafe {
        let mut acc = [_mm512_setzero_ps(); 16];
        for (r, a) in acc.iter_mut().enumerate() {
            let row = p.add(r * c);
            for j in 0..full {
                *a = _mm512_add_ps(*a, f(_mm512_loadu_ps(row.add(16 * j)), r));
            }
            if rem > 0 {
                *a = _mm512_mask_add_ps(*a, tail, *a, f(_mm512_maskz_loadu_ps(tail, row.add(16 * full)), r));
            }
        }
        tree16(acc)
    }
}

/// `kernels::lane_tree` of 16 registers at once: lane `r` of the result is register `r`'s tree sum.
#[target_feature(enable = "avx512f,avx2,fma")]
fn tree16(acc: [std::arch::x86_64::__m512; 16]) -> std::arch::x86_64::__m512 {
    use std::arch::x86_64::*;
    // level 1 (t + 8): [A0..7 | B0..7] + [A8..15 | B8..15], rows 2i and 2i + 1 in 256-bit halves
    let mut l1 = [_mm512_setzero_ps(); 8];
    for (i, v) in l1.iter_mut().enumerate() {
        let (a, b) = (acc[2 * i], acc[2 * i + 1]);
        *v = _mm512_add_ps(_mm512_shuffle_f32x4::<0b01_00_01_00>(a, b), _mm512_shuffle_f32x4::<0b11_10_11_10>(a, b));
    }
    // level 2 (t + 4): 128-bit lanes hold rows 4j .. 4j + 3, four values each
    let mut l2 = [_mm512_setzero_ps(); 4];
    for (j, v) in l2.iter_mut().enumerate() {
        let (a, b) = (l1[2 * j], l1[2 * j + 1]);
        *v = _mm512_add_ps(_mm512_shuffle_f32x4::<0b10_00_10_00>(a, b), _mm512_shuffle_f32x4::<0b11_01_11_01>(a, b));
    }
    // level 3 (t + 2): within each 128-bit lane L, [row 4j + L: 2 values, row 4k + L: 2 values]
    let l3 = |a: __m512, b: __m512| _mm512_add_ps(_mm512_shuffle_ps::<0b01_00_01_00>(a, b), _mm512_shuffle_ps::<0b11_10_11_10>(a, b));
    let (x0, x1) = (l3(l2[0], l2[1]), l3(l2[2], l2[3]));
    // level 4 (t + 1): lane 4 L + i holds row 4 i + L
    let s = _mm512_add_ps(_mm512_shuffle_ps::<0b10_00_10_00>(x0, x1), _mm512_shuffle_ps::<0b11_01_11_01>(x0, x1));
    // back to row order: row r sits in lane 4 (r % 4) + r / 4
    _mm512_permutexvar_ps(_mm512_set_epi32(15, 11, 7, 3, 14, 10, 6, 2, 13, 9, 5, 1, 12, 8, 4, 0), s)
}

/// # Safety
/// The CPU must support AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn norm_act_rows_avx2<const ACT: u8>(inp: Option<&[f32]>, c: usize, gamma: &[f32], beta: &[f32], eps: f32,
                                                      residual: Option<&[f32]>, out: &mut [f32]) {
    // SAFETY: this function's own contract (AVX2 + FMA) is the helper's only one.
    norm_act_grouped::<ACT, 8>(inp, c, gamma, beta, eps, residual, out, |rows| unsafe { row_stats8(rows, c, eps) })
}

/// `kernels::row_stats` of 8 consecutive rows of `c` values (`rows.len() >= 8 c`), bitwise the
/// same: the AVX2 counterpart of `row_stats16`. Each row's 16 lane sums are two registers (lanes
/// 0-7 and 8-15), whose sum is the tree's first level; the other three levels run for the 8 rows
/// together as a transpose-and-add, and the square roots and divisions as one vector each. One
/// row at a time, the trees, square root and division were a chain of dependent latencies that
/// cost 25-55 ns a row on a Zen host, more than the row's multiply-adds.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
unsafe fn row_stats8(rows: &[f32], c: usize, eps: f32) -> ([f32; 8], [f32; 8]) {
    use std::arch::x86_64::*;
    assert!(c > 0 && rows.len() >= 8 * c, "8 rows of c values");
    let inv_c = 1.0 / c as f32;
    // SAFETY: `rows` holds 8 rows of `c` values (checked above), which is `lane_sums8`'s contract.
    unsafe {
        let p = rows.as_ptr();
        let mean = _mm256_mul_ps(lane_sums8(p, c, |v, _| v), _mm256_set1_ps(inv_c));
        let mut m = [0f32; 8];
        _mm256_storeu_ps(m.as_mut_ptr(), mean);
        let var = _mm256_mul_ps(
            lane_sums8(p, c, |v, r| {
                let d = _mm256_sub_ps(v, _mm256_set1_ps(m[r]));
                _mm256_mul_ps(d, d)
            }),
            _mm256_set1_ps(inv_c),
        );
        let rstd = _mm256_div_ps(_mm256_set1_ps(1.0), _mm256_sqrt_ps(_mm256_add_ps(var, _mm256_set1_ps(eps))));
        let mut out = [0f32; 8];
        _mm256_storeu_ps(out.as_mut_ptr(), rstd);
        (m, out)
    }
}

/// `kernels::lane_sum` of `f(v, row)` over 8 rows of `c` values from `p`, then their 8 tree sums
/// in one register (lane `r`: row `r`). Per row, lanes 0-7 and 8-15 accumulate in two registers
/// chunk by chunk onto +0.0; the remainder's missing lanes add +0.0 (masked loads, and `f`'s
/// value cleared there), which leaves a sum that started at +0.0 bitwise unchanged, so this is
/// the portable code's sum exactly.
///
/// # Safety
/// Only inlined into AVX2 code; `p` must point to 8 rows of `c` values.
#[inline(always)]
unsafe fn lane_sums8(p: *const f32, c: usize, f: impl Fn(std::arch::x86_64::__m256, usize) -> std::arch::x86_64::__m256) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    let (full, rem) = (c / 16, c % 16);
    // SAFETY: the caller's contract: AVX2 code, and every load stays inside row `r` (`r c .. (r +
    // 1) c`); the masked loads read only the lanes below `rem`.
    unsafe {
        let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        // lanes below `rem` (first register) and below `rem - 8` (second): all ones where loaded
        let mask_lo = _mm256_cmpgt_epi32(_mm256_set1_epi32(rem as i32), lane);
        let mask_hi = _mm256_cmpgt_epi32(_mm256_set1_epi32(rem as i32 - 8), lane);
        let mut b = [_mm256_setzero_ps(); 8];
        for (r, br) in b.iter_mut().enumerate() {
            let row = p.add(r * c);
            let (mut lo, mut hi) = (_mm256_setzero_ps(), _mm256_setzero_ps());
            for j in 0..full {
                lo = _mm256_add_ps(lo, f(_mm256_loadu_ps(row.add(16 * j)), r));
                hi = _mm256_add_ps(hi, f(_mm256_loadu_ps(row.add(16 * j + 8)), r));
            }
            if rem > 0 {
                let tail = row.add(16 * full);
                lo = _mm256_add_ps(lo, _mm256_and_ps(f(_mm256_maskload_ps(tail, mask_lo), r), _mm256_castsi256_ps(mask_lo)));
                if rem > 8 {
                    hi = _mm256_add_ps(hi, _mm256_and_ps(f(_mm256_maskload_ps(tail.add(8), mask_hi), r), _mm256_castsi256_ps(mask_hi)));
                }
            }
            // the tree's first level (lane t plus lane t + 8)
            *br = _mm256_add_ps(lo, hi);
        }
        tree8(b)
    }
}

/// Levels 2-4 of `kernels::lane_tree` (lane `t` plus `t + 4`, `t + 2`, `t + 1`) of 8 registers at
/// once: lane `r` of the result is register `r`'s sum.
#[target_feature(enable = "avx2,fma")]
fn tree8(b: [std::arch::x86_64::__m256; 8]) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    // t + 4: [rows 2i | 2i + 1], four values each
    let mut l2 = [_mm256_setzero_ps(); 4];
    for (i, v) in l2.iter_mut().enumerate() {
        let (x, y) = (b[2 * i], b[2 * i + 1]);
        *v = _mm256_add_ps(_mm256_permute2f128_ps::<0x20>(x, y), _mm256_permute2f128_ps::<0x31>(x, y));
    }
    // t + 2: [row 4j: 2 values, row 4j + 2: 2 | row 4j + 1: 2, row 4j + 3: 2]
    let l3 = |x: __m256, y: __m256| _mm256_add_ps(_mm256_shuffle_ps::<0b01_00_01_00>(x, y), _mm256_shuffle_ps::<0b11_10_11_10>(x, y));
    let (s0, s1) = (l3(l2[0], l2[1]), l3(l2[2], l2[3]));
    // t + 1: [rows 0, 2, 4, 6 | rows 1, 3, 5, 7]
    let s = _mm256_add_ps(_mm256_shuffle_ps::<0b10_00_10_00>(s0, s1), _mm256_shuffle_ps::<0b11_01_11_01>(s0, s1));
    _mm256_permutevar8x32_ps(s, _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7))
}

/// `super::voxel_words` 16 points at a time: the 48 floats of 16 points are split into x, y and
/// z registers by two two-source permutes each, widened to f64 in halves of 8, divided
/// (correctly rounded, as the scalar division), floored exactly, converted (in range: below
/// 2^17 in magnitude, so through i32) and shifted into place. Bitwise the scalar twin's words.
///
/// # Safety
/// The CPU must support AVX-512F.
#[target_feature(enable = "avx512f,avx2,fma")]
pub(super) unsafe fn voxel_words_avx512(points: &[[f32; 3]], q: &super::VoxelWords, first: u64, out: &mut [u64]) {
    use std::arch::x86_64::*;
    let n = points.len();
    assert_eq!(out.len(), n, "one word per point");
    let groups = n / 16;
    // lane i of axis a is float 3i + a of the group's 48: floats below 32 from the first two
    // registers, the rest from the third
    let pick = |a: usize| -> ([i32; 16], [i32; 16]) {
        let (mut ab, mut tc) = ([0i32; 16], [0i32; 16]);
        for i in 0..16 {
            let f = (3 * i + a) as i32;
            (ab[i], tc[i]) = if f < 32 { (f, i as i32) } else { (0, 16 + f - 32) };
        }
        (ab, tc)
    };
    // SAFETY: every load reads floats of group g < n / 16 (48 g .. 48 g + 48 <= 3 n), every store
    // writes words 16 g .. 16 g + 16 <= n; the remaining points take the portable path.
    unsafe {
        let mut idx = [[_mm512_setzero_si512(); 2]; 3];
        for (a, slot) in idx.iter_mut().enumerate() {
            let (ab, tc) = pick(a);
            *slot = [_mm512_loadu_si512(ab.as_ptr().cast()), _mm512_loadu_si512(tc.as_ptr().cast())];
        }
        let size = q.size.map(|s| _mm512_set1_pd(s));
        let min = q.min.map(|m| _mm512_set1_epi64(m));
        let shl = q.shl.map(|s| _mm_set_epi64x(0, s as i64));
        let lanes = _mm512_set_epi64(7, 6, 5, 4, 3, 2, 1, 0);
        let flat = points.as_ptr().cast::<f32>();
        for g in 0..groups {
            let p = flat.add(48 * g);
            let (r0, r1, r2) = (_mm512_loadu_ps(p), _mm512_loadu_ps(p.add(16)), _mm512_loadu_ps(p.add(32)));
            let start = _mm512_add_epi64(lanes, _mm512_set1_epi64((first + 16 * g as u64) as i64));
            let mut w = [start, _mm512_add_epi64(start, _mm512_set1_epi64(8))];
            for a in 0..3 {
                let v = _mm512_permutex2var_ps(_mm512_permutex2var_ps(r0, idx[a][0], r1), idx[a][1], r2);
                let halves = [_mm512_castps512_ps256(v), _mm256_castpd_ps(_mm512_extractf64x4_pd::<1>(_mm512_castps_pd(v)))];
                for (h, wh) in halves.into_iter().zip(w.iter_mut()) {
                    // 0x09: round toward -inf, exceptions suppressed
                    let f = _mm512_roundscale_pd::<0x09>(_mm512_div_pd(_mm512_cvtps_pd(h), size[a]));
                    let c = _mm512_sub_epi64(_mm512_cvtepi32_epi64(_mm512_cvttpd_epi32(f)), min[a]);
                    *wh = _mm512_add_epi64(*wh, _mm512_sll_epi64(c, shl[a]));
                }
            }
            let o = out.as_mut_ptr().add(16 * g);
            _mm512_storeu_si512(o.cast(), w[0]);
            _mm512_storeu_si512(o.add(8).cast(), w[1]);
        }
    }
    let done = 16 * groups;
    super::voxel_words_portable(&points[done..], q, first + done as u64, &mut out[done..]);
}

/// `super::voxel_words` 8 points at a time on AVX2: the 24 floats of 8 points arrive in three
/// registers, and each axis takes its 8 lanes from disjoint positions of the three (x from 0, 3, 6
/// of the first, 1, 4, 7 of the second, 2, 5 of the third, and so on), so two blends and one
/// permute gather it. Then, per half of 4: widened to f64, divided (correctly rounded), floored
/// exactly, converted through i32 (in range) and shifted into place. Bitwise the scalar twin's
/// words.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn voxel_words_avx2(points: &[[f32; 3]], q: &super::VoxelWords, first: u64, out: &mut [u64]) {
    use std::arch::x86_64::*;
    let n = points.len();
    assert_eq!(out.len(), n, "one word per point");
    let groups = n / 8;
    // SAFETY: every load reads floats of group g < n / 8 (24 g .. 24 g + 24 <= 3 n), every store
    // writes words 8 g .. 8 g + 8 <= n; the remaining points take the portable path.
    unsafe {
        // after the blends, point i of axis a sits in lane (3 i + a) % 8; the permute moves it to i
        let order: [__m256i; 3] = std::array::from_fn(|a| {
            let idx: [i32; 8] = std::array::from_fn(|i| ((3 * i + a) % 8) as i32);
            _mm256_loadu_si256(idx.as_ptr().cast())
        });
        let size = q.size.map(|s| _mm256_set1_pd(s));
        let min = q.min.map(|m| _mm256_set1_epi64x(m));
        let shl = q.shl.map(|s| _mm_set_epi64x(0, s as i64));
        let lanes = _mm256_set_epi64x(3, 2, 1, 0);
        let flat = points.as_ptr().cast::<f32>();
        for g in 0..groups {
            let p = flat.add(24 * g);
            let (r0, r1, r2) = (_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(8)), _mm256_loadu_ps(p.add(16)));
            // axis x: r0 at lanes 0, 3, 6; r1 at 1, 4, 7; r2 at 2, 5 (0b1001_0010 = lanes 1, 4, 7)
            let xs = _mm256_blend_ps::<0b0010_0100>(_mm256_blend_ps::<0b1001_0010>(r0, r1), r2);
            // axis y: r0 at 1, 4, 7; r1 at 2, 5; r2 at 0, 3, 6
            let ys = _mm256_blend_ps::<0b0100_1001>(_mm256_blend_ps::<0b0010_0100>(r0, r1), r2);
            // axis z: r0 at 2, 5; r1 at 0, 3, 6; r2 at 1, 4, 7
            let zs = _mm256_blend_ps::<0b1001_0010>(_mm256_blend_ps::<0b0100_1001>(r0, r1), r2);
            let start = _mm256_add_epi64(lanes, _mm256_set1_epi64x((first + 8 * g as u64) as i64));
            let mut w = [start, _mm256_add_epi64(start, _mm256_set1_epi64x(4))];
            for (a, v) in [xs, ys, zs].into_iter().enumerate() {
                let v = _mm256_permutevar8x32_ps(v, order[a]);
                let halves = [_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v)];
                for (h, wh) in halves.into_iter().zip(w.iter_mut()) {
                    let f = _mm256_round_pd::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(_mm256_div_pd(_mm256_cvtps_pd(h), size[a]));
                    let c = _mm256_sub_epi64(_mm256_cvtepi32_epi64(_mm256_cvttpd_epi32(f)), min[a]);
                    *wh = _mm256_add_epi64(*wh, _mm256_sll_epi64(c, shl[a]));
                }
            }
            let o = out.as_mut_ptr().add(8 * g);
            _mm256_storeu_si256(o.cast(), w[0]);
            _mm256_storeu_si256(o.add(4).cast(), w[1]);
        }
    }
    let done = 8 * groups;
    super::voxel_words_portable(&points[done..], q, first + done as u64, &mut out[done..]);
}

/// `super::point_bounds` compiled for AVX2.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn point_bounds_avx2<T: super::Coord>(points: &[[T; 3]]) -> ([[T; 3]; 2], bool) {
    super::point_bounds_portable(points)
}

/// `super::point_bounds` compiled for AVX-512.
///
/// # Safety
/// The CPU must support AVX-512F.
#[target_feature(enable = "avx512f,avx2,fma")]
pub(super) unsafe fn point_bounds_avx512<T: super::Coord>(points: &[[T; 3]]) -> ([[T; 3]; 2], bool) {
    super::point_bounds_portable(points)
}

/// `super::nearest_2d` compiled for AVX2.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn nearest_2d_avx2(p: [f64; 2], xs: &[f64], ys: &[f64]) -> Option<u32> {
    super::nearest_2d_portable(p, xs, ys)
}

/// `super::nearest_2d` compiled for AVX-512.
///
/// # Safety
/// The CPU must support AVX-512F.
#[target_feature(enable = "avx512f,avx2,fma")]
pub(super) unsafe fn nearest_2d_avx512(p: [f64; 2], xs: &[f64], ys: &[f64]) -> Option<u32> {
    super::nearest_2d_portable(p, xs, ys)
}
