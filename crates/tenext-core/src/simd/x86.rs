//! `#[target_feature]` instantiations of the portable kernels. Each function only inlines its
//! kernel body, so it is as safe as the body; it is `unsafe` because calling code compiled for
//! instructions the CPU may lack is undefined behaviour, which the dispatcher in `mod.rs` rules
//! out with `is_x86_feature_detected!` before every call.

use super::kernels;

/// # Safety
/// The CPU must support AVX-512F.
#[target_feature(enable = "avx512f,avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn fma_rows_avx512<const ACC: bool>(x: &[f32], cin: usize, w: &[f32], cout: usize, src: &[u32], dst: &[u32], base: usize, out: &mut [f32]) {
    kernels::fma_rows::<true, ACC>(x, cin, w, cout, src, dst, base, out)
}

/// # Safety
/// The CPU must support AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn fma_rows_avx2<const ACC: bool>(x: &[f32], cin: usize, w: &[f32], cout: usize, src: &[u32], dst: &[u32], base: usize, out: &mut [f32]) {
    kernels::fma_rows::<false, ACC>(x, cin, w, cout, src, dst, base, out)
}

/// # Safety
/// The CPU must support AVX-512F.
#[target_feature(enable = "avx512f,avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn outer_acc_avx512(x: &[f32], cin: usize, g: &[f32], cout: usize, src: &[u32], dst: &[u32], acc: &mut [f32]) {
    kernels::outer_acc::<true>(x, cin, g, cout, src, dst, acc)
}

/// # Safety
/// The CPU must support AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn outer_acc_avx2(x: &[f32], cin: usize, g: &[f32], cout: usize, src: &[u32], dst: &[u32], acc: &mut [f32]) {
    kernels::outer_acc::<false>(x, cin, g, cout, src, dst, acc)
}

/// # Safety
/// The CPU must support AVX-512F.
#[target_feature(enable = "avx512f,avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn norm_act_rows_avx512<const ACT: u8>(inp: Option<&[f32]>, c: usize, gamma: &[f32], beta: &[f32], eps: f32,
                                                        residual: Option<&[f32]>, out: &mut [f32]) {
    kernels::norm_act_rows::<ACT>(inp, c, gamma, beta, eps, residual, out)
}

/// # Safety
/// The CPU must support AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn norm_act_rows_avx2<const ACT: u8>(inp: Option<&[f32]>, c: usize, gamma: &[f32], beta: &[f32], eps: f32,
                                                      residual: Option<&[f32]>, out: &mut [f32]) {
    kernels::norm_act_rows::<ACT>(inp, c, gamma, beta, eps, residual, out)
}
