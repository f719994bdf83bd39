//! The portable bodies of the convolution micro-kernels. Called directly they are the safe scalar
//! twins; inlined into the `#[target_feature]` wrappers of `x86.rs` they compile to AVX2 / AVX-512.
//!
//! Every product is accumulated with `f32::mul_add` (one rounding), in a fixed order per output
//! element, so every ISA and every tiling produces bitwise the same result. Register tiles are
//! `[[f32; T]; R]` arrays with constant bounds, which LLVM keeps in vector registers.
//!
//! `WIDE` picks register tiles sized for 32 registers of 16 lanes (AVX-512) instead of 16
//! registers of 8 lanes (AVX2 and the scalar twin); the result does not depend on it.

// Kernels take plain slices and sizes (many arguments), and index register tiles with constant
// bounds on purpose (that is what keeps them in registers), so these two lints do not apply.
#![allow(clippy::too_many_arguments, clippy::needless_range_loop)]

/// `out[dst[j] - base] += x[src[j]] @ w` for every pair `j`, where rows of `x` have `cin` values,
/// rows of `out` `cout` values, and `w` is `cin x cout` row-major. `dst` values are distinct.
#[inline(always)]
pub(super) fn fma_rows<const WIDE: bool>( x: &[f32], cin: usize, w: &[f32], cout: usize, src: &[u32], dst: &[u32], base: usize, out: &mut [f32]) {
    let mut col0 = 0;
    while col0 < cout {
        let rem = cout - col0;
        let step = if rem >= 64 {
            if WIDE {
                fma_tile::<64, 4>(x, cin, w, cout, col0, src, dst, base, out);
                64
            } else {
                fma_tile::<32, 3>(x, cin, w, cout, col0, src, dst, base, out);
                32
            }
        } else if rem >= 32 {
            if WIDE {
                fma_tile::<32, 6>(x, cin, w, cout, col0, src, dst, base, out);
            } else {
                fma_tile::<32, 3>(x, cin, w, cout, col0, src, dst, base, out);
            }
            32
        } else if rem >= 24 {
            fma_tile::<24, 4>(x, cin, w, cout, col0, src, dst, base, out);
            24
        } else if rem >= 16 {
            if WIDE {
                fma_tile::<16, 8>(x, cin, w, cout, col0, src, dst, base, out);
            } else {
                fma_tile::<16, 6>(x, cin, w, cout, col0, src, dst, base, out);
            }
            16
        } else if rem >= 8 {
            fma_tile::<8, 8>(x, cin, w, cout, col0, src, dst, base, out);
            8
        } else {
            fma_tile::<1, 8>(x, cin, w, cout, col0, src, dst, base, out);
            1
        };
        col0 += step;
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn fma_tile<const T: usize, const R: usize>(x: &[f32], cin: usize, w: &[f32], cout: usize, col0: usize, src: &[u32], dst: &[u32], base: usize, out: &mut [f32]) {
    let n = src.len().min(dst.len());
    let mut j = 0;
    while j + R <= n {
        fma_block::<T, R>(x, cin, w, cout, col0, &src[j..j + R], &dst[j..j + R], base, out);
        j += R;
    }
    while j < n {
        fma_block::<T, 1>(x, cin, w, cout, col0, &src[j..j + 1], &dst[j..j + 1], base, out);
        j += 1;
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn fma_block<const T: usize, const R: usize>(x: &[f32], cin: usize, w: &[f32], cout: usize, col0: usize, src: &[u32], dst: &[u32], base: usize, out: &mut [f32]) {
    let mut xs: [&[f32]; R] = [&[]; R];
    for r in 0..R {
        let s = src[r] as usize * cin;
        xs[r] = &x[s..s + cin];
    }
    let mut acc = [[0f32; T]; R];
    for r in 0..R {
        let d = (dst[r] as usize - base) * cout + col0;
        acc[r].copy_from_slice(&out[d..d + T]);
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

/// `acc += sum_j x[src[j]]^T @ g[dst[j]]`: rows of `x` have `cin` values, rows of `g` `cout`,
/// `acc` is `cin x cout` row-major; each element sums its pairs in ascending `j`.
#[inline(always)]
pub(super) fn outer_acc<const WIDE: bool>(x: &[f32], cin: usize, g: &[f32], cout: usize, src: &[u32], dst: &[u32], acc: &mut [f32]) {
    let mut col0 = 0;
    while col0 < cout {
        let rem = cout - col0;
        let step = if rem >= 64 && WIDE {
            outer_cols::<64, 4>(x, cin, g, cout, col0, src, dst, acc);
            64
        } else if rem >= 32 {
            if WIDE {
                outer_cols::<32, 4>(x, cin, g, cout, col0, src, dst, acc);
            } else {
                outer_cols::<32, 2>(x, cin, g, cout, col0, src, dst, acc);
            }
            32
        } else if rem >= 24 {
            outer_cols::<24, 4>(x, cin, g, cout, col0, src, dst, acc);
            24
        } else if rem >= 16 {
            // <16, 8> compiles to far slower code (measured 5 vs 33 GFLOP/s); keep 4 rows.
            outer_cols::<16, 4>(x, cin, g, cout, col0, src, dst, acc);
            16
        } else if rem >= 8 {
            outer_cols::<8, 8>(x, cin, g, cout, col0, src, dst, acc);
            8
        } else {
            outer_cols::<1, 8>(x, cin, g, cout, col0, src, dst, acc);
            1
        };
        col0 += step;
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn outer_cols<const T: usize, const R: usize>(x: &[f32], cin: usize, g: &[f32], cout: usize, col0: usize, src: &[u32], dst: &[u32], acc: &mut [f32]) {
    let mut c0 = 0;
    while c0 + R <= cin {
        outer_block::<T, R>(x, cin, g, cout, col0, c0, src, dst, acc);
        c0 += R;
    }
    while c0 < cin {
        outer_block::<T, 1>(x, cin, g, cout, col0, c0, src, dst, acc);
        c0 += 1;
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn outer_block<const T: usize, const R: usize>(x: &[f32], cin: usize, g: &[f32], cout: usize, col0: usize, c0: usize, src: &[u32], dst: &[u32], acc: &mut [f32]) {
    let mut a = [[0f32; T]; R];
    for r in 0..R {
        let d = (c0 + r) * cout + col0;
        a[r].copy_from_slice(&acc[d..d + T]);
    }
    for (&s, &d) in src.iter().zip(dst) {
        let go = d as usize * cout + col0;
        let gr: &[f32] = &g[go..go + T];
        let xo = s as usize * cin + c0;
        let xv: &[f32] = &x[xo..xo + R];
        for r in 0..R {
            for t in 0..T {
                a[r][t] = xv[r].mul_add(gr[t], a[r][t]);
            }
        }
    }
    for r in 0..R {
        let d = (c0 + r) * cout + col0;
        acc[d..d + T].copy_from_slice(&a[r]);
    }
}
