//! Per-voxel dense layers for inference: `x @ W + b` with an optional LayerNorm, activation and
//! residual add fused into the same pass over each block of rows, and the LayerNorm alone.
//!
//! A network step such as TE-NeXt's `GELU(LN(x @ W)) + skip` is four torch kernels, each a full
//! pass over the feature matrix and a wake-up of torch's thread pool between our own kernels. Here
//! it is one pass: a task computes a block of rows of `x @ W` (the sparse convolution's register
//! kernel over consecutive rows), then normalises the block while it is still in cache. Every row
//! is computed by one task in a fixed order, so the result does not depend on the thread count.
//! No gradient: training takes the torch path.

use crate::error::{check_len, check_matrix_len, rows_times, Error, Result};
use crate::parallel;
use crate::simd::{self, Isa};

/// Rows per task of [`linear`] and [`layer_norm`].
const BLOCK_ROWS: usize = 128;

/// The activation applied after a [`RowNorm`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    /// None.
    Identity,
    /// `max(x, 0)` (NaN stays NaN).
    Relu,
    /// The exact GELU `0.5 x (1 + erf(x / sqrt 2))`, with erf to about 3e-7.
    Gelu,
}

/// A LayerNorm over each row's `C` values (biased variance, as `torch.nn.LayerNorm`), then an
/// activation: `act((x - mean) / sqrt(var + eps) * gamma + beta)`.
#[derive(Debug, Clone, Copy)]
pub struct RowNorm<'a> {
    /// Scale, `C` values.
    pub gamma: &'a [f32],
    /// Shift, `C` values.
    pub beta: &'a [f32],
    /// Added to the variance.
    pub eps: f32,
    /// Applied after the affine step.
    pub act: Activation,
}

pub(crate) fn check_norm(norm: &RowNorm<'_>, c: usize) -> Result<()> {
    check_len("gamma", norm.gamma.len(), c)?;
    check_len("beta", norm.beta.len(), c)?;
    if !(norm.eps.is_finite() && norm.eps > 0.0) {
        return Err(Error::invalid(format!("eps must be a positive finite number, got {}", norm.eps)));
    }
    Ok(())
}

/// A second per-row linear layer applied to each block of [`linear`]'s output while it is in cache
/// (a network's head after its last block): then only its `c` columns per row are written.
#[derive(Debug, Clone, Copy)]
pub struct Head<'a> {
    /// `(c_out, c)` row-major (the transpose of `torch.nn.Linear.weight`).
    pub weight: &'a [f32],
    /// Output columns.
    pub c: usize,
    /// `c` values, or none.
    pub bias: Option<&'a [f32]>,
}

/// One input of [`linear_parts`]: rows of `x` (`c_in` values each) and their weight `(c_in, c_out)`.
#[derive(Debug, Clone, Copy)]
pub struct LinearPart<'a> {
    /// `(n_rows, c_in)` row-major.
    pub x: &'a [f32],
    /// Columns of `x`.
    pub c_in: usize,
    /// `(c_in, c_out)` row-major.
    pub weight: &'a [f32],
}

/// `y = x @ weight + bias`, then (if given) `y = norm(y)`, then (if given) `y += residual`, then
/// (if given) `y = y @ head.weight + head.bias`.
///
/// `x` is `(n_rows, c_in)`, `weight` `(c_in, c_out)` (the transpose of `torch.nn.Linear.weight`),
/// `bias` and the norm's parameters `c_out` values, `residual` `(n_rows, c_out)`, all row-major.
/// The result has `c_out` columns, or `head.c` with a head.
///
/// ```
/// use tenext_core::{linear, Activation, Head, RowNorm};
/// let x = [1.0, 2.0, 3.0, -1.0];                  // 2 rows, C_in = 2
/// let w = [1.0, 0.0, 0.0, 1.0, 1.0, 1.0];         // rows of W: (1, 0, 0) and (1, 1, 1)
/// assert_eq!(linear(&x, 2, 2, &w, 3, None, None, None, None).unwrap(), vec![3.0, 2.0, 2.0, 2.0, -1.0, -1.0]);
/// let norm = RowNorm { gamma: &[1.0; 3], beta: &[0.0; 3], eps: 1e-5, act: Activation::Relu };
/// let y = linear(&x, 2, 2, &w, 3, None, Some(&norm), None, None).unwrap();
/// assert!(y[0] > 1.4 && y[1] == 0.0 && y[2] == 0.0); // (3, 2, 2) normalised: (1.41, -0.71, -0.71), ReLU
/// let head = Head { weight: &[1.0, 1.0, 1.0], c: 1, bias: Some(&[0.5]) }; // sum of the columns + 0.5
/// assert_eq!(linear(&x, 2, 2, &w, 3, None, None, None, Some(&head)).unwrap(), vec![7.5, 0.5]);
/// ```
#[allow(clippy::too_many_arguments)]
pub fn linear(x: &[f32], n_rows: usize, c_in: usize, weight: &[f32], c_out: usize, bias: Option<&[f32]>, norm: Option<&RowNorm<'_>>,
              residual: Option<&[f32]>, head: Option<&Head<'_>>) -> Result<Vec<f32>> {
    linear_parts(&[LinearPart { x, c_in, weight }], n_rows, c_out, bias, norm, residual, head)
}

/// [`linear`] over inputs given in parts: `y = sum_j parts[j].x @ parts[j].weight + bias`, then
/// the same norm, residual and head. The result is bitwise that of [`linear`] on the parts'
/// columns concatenated (with their weights stacked): each element adds the same products in the
/// same order, and the concatenated input is never built (a U-Net's skip connection).
///
/// ```
/// use tenext_core::{linear, linear_parts, LinearPart};
/// let (a, b) = ([1.0, 2.0], [3.0, -1.0]);          // 2 rows, one column each
/// let parts = [LinearPart { x: &a, c_in: 1, weight: &[1.0, 0.5] }, LinearPart { x: &b, c_in: 1, weight: &[2.0, 1.0] }];
/// let joined = linear(&[1.0, 3.0, 2.0, -1.0], 2, 2, &[1.0, 0.5, 2.0, 1.0], 2, None, None, None, None).unwrap();
/// assert_eq!(linear_parts(&parts, 2, 2, None, None, None, None).unwrap(), joined);
/// ```
pub fn linear_parts(parts: &[LinearPart<'_>], n_rows: usize, c_out: usize, bias: Option<&[f32]>, norm: Option<&RowNorm<'_>>,
                    residual: Option<&[f32]>, head: Option<&Head<'_>>) -> Result<Vec<f32>> {
    for (j, p) in parts.iter().enumerate() {
        let (xn, wn) = if j == 0 { ("x".to_string(), "weight".to_string()) } else { (format!("x part {j}"), format!("weight part {j}")) };
        check_matrix_len(&xn, p.x.len(), n_rows, p.c_in)?;
        check_matrix_len(&wn, p.weight.len(), p.c_in, c_out)?;
    }
    let n_mid = rows_times("output", n_rows, c_out)?;
    if let Some(b) = bias {
        check_len("bias", b.len(), c_out)?;
    }
    if let Some(nm) = norm {
        check_norm(nm, c_out)?;
    }
    if let Some(r) = residual {
        check_len("residual", r.len(), n_mid)?;
    }
    if let Some(h) = head {
        check_matrix_len("head weight", h.weight.len(), c_out, h.c)?;
        if let Some(b) = h.bias {
            check_len("head bias", b.len(), h.c)?;
        }
    }
    if n_rows > u32::MAX as usize {
        return Err(Error::TooLarge(format!("{n_rows} rows, more than 2^32")));
    }
    let c_res = head.map_or(c_out, |h| h.c);
    let n_out = rows_times("output", n_rows, c_res)?;
    if c_res == 0 || n_rows == 0 {
        return Ok(vec![0.0; n_out]);
    }
    let isa = Isa::detect();
    let out = parallel::zeroed_chunks(n_out, BLOCK_ROWS * c_res, |b, block| {
        let r0 = b * BLOCK_ROWS;
        let rows = block.len() / c_res;
        let idx: Vec<u32> = (r0 as u32..(r0 + rows) as u32).collect();
        let res = residual.map(|r| &r[r0 * c_out..(r0 + rows) * c_out]);
        linear_block(isa, parts, &idx, c_out, bias, norm, res, head, block);
    });
    Ok(out)
}

/// One block of [`linear_parts`]: row `i` of `block` (zeroed; `c_out` values per row, or the
/// head's `c`) is `norm(sum_j parts[j].x[src[i]] @ parts[j].weight + bias) + residual[i]`, then
/// through `head`. A row's result depends only on that row, so any block of rows gets the same
/// bits (`ConvPlan::forward_norm_then` runs it on a convolution's block while it is in cache).
#[allow(clippy::too_many_arguments)]
pub(crate) fn linear_block(isa: Isa, parts: &[LinearPart<'_>], src: &[u32], c_out: usize, bias: Option<&[f32]>, norm: Option<&RowNorm<'_>>,
                           residual: Option<&[f32]>, head: Option<&Head<'_>>, block: &mut [f32]) {
    let local: Vec<u32> = (0..src.len() as u32).collect();
    let mut mid_buf = Vec::new();
    let mid: &mut [f32] = if head.is_some() {
        mid_buf.resize(src.len() * c_out, 0f32);
        &mut mid_buf
    } else {
        &mut *block
    };
    if let Some(bias) = bias {
        mid.chunks_exact_mut(c_out).for_each(|row| row.copy_from_slice(bias));
    }
    // Without a bias the first part overwrites the rows and never reads the fresh buffer;
    // later parts add onto the partial sums (stored and reloaded exactly).
    for (j, p) in parts.iter().enumerate() {
        simd::fma_rows(isa, bias.is_some() || j > 0, p.x, p.c_in, p.weight, c_out, src, &local, 0, mid, false);
    }
    if let Some(nm) = norm {
        simd::norm_act_rows(isa, nm.act, None, c_out, nm.gamma, nm.beta, nm.eps, residual, mid);
    } else if let Some(r) = residual {
        mid.iter_mut().zip(r).for_each(|(o, &v)| *o += v);
    }
    if let Some(h) = head {
        if let Some(hb) = h.bias {
            block.chunks_exact_mut(h.c).for_each(|row| row.copy_from_slice(hb));
        }
        simd::fma_rows(isa, h.bias.is_some(), &mid_buf, c_out, h.weight, h.c, &local, &local, 0, block, false);
    }
}

/// `y = norm(x)`, then (if given) `y += residual`; `x` and `residual` are `(n_rows, c)` row-major.
///
/// ```
/// use tenext_core::{layer_norm, Activation, RowNorm};
/// let norm = RowNorm { gamma: &[2.0, 2.0], beta: &[0.5, 0.5], eps: 1e-5, act: Activation::Identity };
/// let y = layer_norm(&[1.0, 3.0], 1, 2, &norm, Some(&[10.0, 10.0])).unwrap();
/// assert!((y[0] - 8.5).abs() < 1e-4 && (y[1] - 12.5).abs() < 1e-4);
/// ```
pub fn layer_norm(x: &[f32], n_rows: usize, c: usize, norm: &RowNorm<'_>, residual: Option<&[f32]>) -> Result<Vec<f32>> {
    let n = rows_times("x", n_rows, c)?;
    check_len("x", x.len(), n)?;
    check_norm(norm, c)?;
    if let Some(r) = residual {
        check_len("residual", r.len(), n)?;
    }
    let mut out = parallel::zeros(n);
    if n == 0 {
        return Ok(out);
    }
    let isa = Isa::detect();
    parallel::for_each_chunk_mut(&mut out, BLOCK_ROWS * c, |b, block| {
        let (lo, hi) = (b * BLOCK_ROWS * c, b * BLOCK_ROWS * c + block.len());
        let res = residual.map(|r| &r[lo..hi]);
        simd::norm_act_rows(isa, norm.act, Some(&x[lo..hi]), c, norm.gamma, norm.beta, norm.eps, res, block);
    });
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_utils::Lcg;

    fn rand_vec(rng: &mut Lcg, n: usize) -> Vec<f32> {
        (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect()
    }

    /// float64 reference of `linear` with a norm and residual.
    #[allow(clippy::too_many_arguments)]
    fn reference(x: &[f32], n: usize, ci: usize, w: &[f32], co: usize, bias: &[f32], norm: &RowNorm<'_>, res: &[f32]) -> Vec<f64> {
        let mut out = vec![0f64; n * co];
        for r in 0..n {
            let y: Vec<f64> = (0..co)
                .map(|j| bias[j] as f64 + (0..ci).map(|c| x[r * ci + c] as f64 * w[c * co + j] as f64).sum::<f64>())
                .collect();
            let mean = y.iter().sum::<f64>() / co as f64;
            let var = y.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / co as f64;
            for j in 0..co {
                let v = (y[j] - mean) / (var + norm.eps as f64).sqrt() * norm.gamma[j] as f64 + norm.beta[j] as f64;
                let v = if norm.act == Activation::Relu { v.max(0.0) } else { v };
                out[r * co + j] = v + res[r * co + j] as f64;
            }
        }
        out
    }

    #[test]
    fn linear_with_norm_matches_a_float64_reference_at_any_thread_count() {
        let mut rng = Lcg::new(3);
        for &(n, ci, co) in &[(1, 1, 1), (300, 24, 96), (257, 96, 24), (130, 33, 7), (40, 256, 256)] {
            let x = rand_vec(&mut rng, n * ci);
            let w = rand_vec(&mut rng, ci * co);
            let bias = rand_vec(&mut rng, co);
            let (gamma, beta) = (rand_vec(&mut rng, co), rand_vec(&mut rng, co));
            let res = rand_vec(&mut rng, n * co);
            let norm = RowNorm { gamma: &gamma, beta: &beta, eps: 1e-5, act: Activation::Relu };
            let expect = reference(&x, n, ci, &w, co, &bias, &norm, &res);
            crate::set_num_threads(1);
            let one = linear(&x, n, ci, &w, co, Some(&bias), Some(&norm), Some(&res), None).unwrap();
            crate::set_num_threads(3);
            let three = linear(&x, n, ci, &w, co, Some(&bias), Some(&norm), Some(&res), None).unwrap();
            assert_eq!(one, three, "thread count changed the bits ({n}, {ci}, {co})");
            for (g, e) in one.iter().zip(&expect) {
                assert!((*g as f64 - e).abs() <= 1e-4 * (1.0 + e.abs()), "({n}, {ci}, {co}): {g} vs {e}");
            }
            let plain = linear(&x, n, ci, &w, co, None, None, None, None).unwrap();
            for r in 0..n {
                for j in 0..co {
                    let e: f64 = (0..ci).map(|c| x[r * ci + c] as f64 * w[c * co + j] as f64).sum();
                    assert!((plain[r * co + j] as f64 - e).abs() <= 1e-4 * (1.0 + e.abs()));
                }
            }
            let ln = layer_norm(&plain, n, co, &norm, None).unwrap();
            let fused = linear(&x, n, ci, &w, co, None, Some(&norm), None, None).unwrap();
            assert_eq!(ln, fused, "norm after the block and norm as its own pass differ");
            for hc in [1, 3, 17] {
                let (hw, hb) = (rand_vec(&mut rng, co * hc), rand_vec(&mut rng, hc));
                let head = Head { weight: &hw, c: hc, bias: Some(&hb) };
                let two_calls = linear(&one, n, co, &hw, hc, Some(&hb), None, None, None).unwrap();
                crate::set_num_threads(1);
                let fused1 = linear(&x, n, ci, &w, co, Some(&bias), Some(&norm), Some(&res), Some(&head)).unwrap();
                crate::set_num_threads(3);
                let fused3 = linear(&x, n, ci, &w, co, Some(&bias), Some(&norm), Some(&res), Some(&head)).unwrap();
                assert_eq!(fused1, two_calls, "head in the same pass vs a second call ({n}, {ci}, {co}) -> {hc}");
                assert_eq!(fused1, fused3, "thread count changed the head's bits");
            }
        }
        crate::set_num_threads(2);
    }

    #[test]
    fn parts_equal_their_concatenation_bitwise() {
        let mut rng = Lcg::new(4);
        let n = 300;
        for widths in [vec![256usize, 128], vec![24, 8, 40], vec![64]] {
            let c_in: usize = widths.iter().sum();
            let co = 96;
            let xs: Vec<Vec<f32>> = widths.iter().map(|&c| rand_vec(&mut rng, n * c)).collect();
            let w = rand_vec(&mut rng, c_in * co);
            let mut joined = vec![0f32; n * c_in];
            let mut at = 0;
            for (x, &c) in xs.iter().zip(&widths) {
                for r in 0..n {
                    joined[r * c_in + at..r * c_in + at + c].copy_from_slice(&x[r * c..(r + 1) * c]);
                }
                at += c;
            }
            let (gamma, beta, res) = (rand_vec(&mut rng, co), rand_vec(&mut rng, co), rand_vec(&mut rng, n * co));
            let norm = RowNorm { gamma: &gamma, beta: &beta, eps: 1e-5, act: Activation::Gelu };
            let mut row0 = 0;
            let parts: Vec<LinearPart<'_>> = xs
                .iter()
                .zip(&widths)
                .map(|(x, &c)| {
                    let p = LinearPart { x, c_in: c, weight: &w[row0 * co..(row0 + c) * co] };
                    row0 += c;
                    p
                })
                .collect();
            for bias in [None, Some(&gamma[..])] {
                let expect = linear(&joined, n, c_in, &w, co, bias, Some(&norm), Some(&res), None).unwrap();
                for t in [1, 3] {
                    crate::set_num_threads(t);
                    assert_eq!(linear_parts(&parts, n, co, bias, Some(&norm), Some(&res), None).unwrap(), expect, "{widths:?}");
                }
            }
            let bad = [LinearPart { x: &xs[0][1..], c_in: widths[0], weight: parts[0].weight }];
            assert!(matches!(linear_parts(&bad, n, co, None, None, None, None), Err(Error::InvalidArgument(_))));
        }
        crate::set_num_threads(2);
    }

    #[test]
    fn bad_shapes_are_errors() {
        let norm = RowNorm { gamma: &[1.0; 2], beta: &[0.0; 2], eps: 1e-5, act: Activation::Identity };
        assert!(matches!(linear(&[1.0; 3], 2, 2, &[1.0; 4], 2, None, None, None, None), Err(Error::InvalidArgument(_))));
        assert!(matches!(linear(&[1.0; 4], 2, 2, &[1.0; 3], 2, None, None, None, None), Err(Error::InvalidArgument(_))));
        assert!(matches!(linear(&[1.0; 4], 2, 2, &[1.0; 4], 2, Some(&[0.0]), None, None, None), Err(Error::InvalidArgument(_))));
        assert!(matches!(linear(&[1.0; 4], 2, 2, &[1.0; 4], 2, None, None, Some(&[0.0; 3]), None), Err(Error::InvalidArgument(_))));
        assert!(matches!(layer_norm(&[1.0; 4], 2, 2, &RowNorm { eps: 0.0, ..norm }, None), Err(Error::InvalidArgument(_))));
        assert!(matches!(layer_norm(&[1.0; 4], 2, 2, &RowNorm { gamma: &[1.0], ..norm }, None), Err(Error::InvalidArgument(_))));
        assert!(matches!(linear(&[], usize::MAX, 2, &[1.0; 4], 2, None, None, None, None), Err(Error::TooLarge(_))));
        let bad_head = Head { weight: &[1.0; 3], c: 1, bias: None };
        assert!(matches!(linear(&[1.0; 4], 2, 2, &[1.0; 4], 2, None, None, None, Some(&bad_head)), Err(Error::InvalidArgument(_))));
        let bad_bias = Head { weight: &[1.0; 2], c: 1, bias: Some(&[0.0; 2]) };
        assert!(matches!(linear(&[1.0; 4], 2, 2, &[1.0; 4], 2, None, None, None, Some(&bad_bias)), Err(Error::InvalidArgument(_))));
        assert_eq!(layer_norm(&[], 0, 2, &norm, None).unwrap(), Vec::<f32>::new());
    }
}
