//! The fused sparse convolution: `out[o] = sum over pairs (i, o, k) of x[i] @ W[k]`, with its
//! exact backward, without materialising the gathered rows or the per-pair products.
//!
//! A [`ConvPlan`] is built once per kernel map. It splits the output rows into blocks of
//! consecutive rows and, for every block, lists the runs of pairs per offset (*segments*) that
//! write into it; the feature gradient uses the same layout by input row. One task owns one block
//! of output rows and walks its segments in ascending offset, so every row is accumulated by one
//! thread in a fixed order (offsets ascending, then input channels ascending, one fused
//! multiply-add each): the result does not depend on the thread count, the block size or the ISA.
//! The weight gradient `dW[k] = sum x[i]^T dy[o]` runs over fixed chunks of each offset's pairs
//! (independent of the thread count) whose partial sums are added in chunk order.
//!
//! Shapes follow `rows @ weight`: features `(N_in, C_in)`, weight `(K, C_in, C_out)`, output
//! `(N_out, C_out)`, all row-major `f32`.

use crate::error::{check_matrix_len, Error, Result};
use crate::kernel_map::{KernelMap, OrderedMap};
use crate::parallel;
use crate::dense::RowNorm;
use crate::simd::{self, Isa};

/// Pairs per weight-gradient task (fixed, so that the summation order is too).
const WGRAD_CHUNK: usize = 4096;
/// Pairs per pass of the weight-gradient kernel inside a task (their rows stay in cache while
/// the kernel sweeps them once per register tile). 64 rather than 128: at 64 channels 128 pairs'
/// copied rows (64 KB) overflow the 32 KB L1 that every tile sweeps them from. Real scan at 0.2 m,
/// alternating in one process, bitwise the same: 0.80-0.83x the time at 64 channels (3^3 and 7^3,
/// sorted and shuffled rows, 1 and 2 threads), 0.89-0.96x at 24, 0.94-0.98x at 16 and 32 (one
/// four-repeat 7^3 cell at 32 channels read 1.12x); 32 pairs measured about the same, 16 slower.
const WGRAD_SUB: usize = 64;

/// One direction of a plan: pairs of every block of destination rows, as runs per offset.
#[derive(Debug, Clone)]
struct Blocked {
    rows_per_block: usize,
    n_dst: usize,
    /// Segments of block `b` are `block_ptr[b]..block_ptr[b + 1]`.
    block_ptr: Vec<usize>,
    /// Offset of each segment.
    seg_k: Vec<u32>,
    /// Pair range `seg_lo[s]..seg_hi[s]` of each segment (into `src` / `dst`).
    seg_lo: Vec<usize>,
    seg_hi: Vec<usize>,
    /// Source and destination row of every pair, grouped by offset, `dst` strictly ascending
    /// within each offset.
    src: Vec<u32>,
    dst: Vec<u32>,
    /// No destination row has more than one pair (a transposed stride-2 map: each fine voxel has
    /// one parent), so the kernels write rows instead of adding onto the zeroed output.
    dst_once: bool,
    /// The sources of consecutive pairs lie far apart ([`sources_scattered`]: a map of shuffled
    /// rows kept in caller order), so the kernels prefetch each next tile's rows.
    scattered: bool,
}

/// Median distance, in rows, between the sources of consecutive pairs above which a plan's
/// sources count as scattered. In a map of sorted rows a voxel's neighbours sit next to the
/// previous voxel's (the real scan at 0.2 m, 3^3 and 7^3: a median of 1 row, 90% within 8 and 23
/// rows), in a map of the same rows shuffled a quarter of the set away (medians of 7,617 and 9,018
/// rows of 31,833); prefetching pays only in the second case (see `simd::fma_rows`).
const SCATTERED_GAP_ROWS: u32 = 64;
/// Consecutive-pair gaps sampled, evenly over the pairs, to decide [`sources_scattered`].
const SCATTER_SAMPLES: usize = 1024;

/// Whether the median gap between the sources of sampled consecutive pairs exceeds
/// [`SCATTERED_GAP_ROWS`]. A sampled pair may straddle two offsets; those few gaps do not move the median.
fn sources_scattered(src: &[u32]) -> bool {
    if src.len() < 2 {
        return false;
    }
    let step = (src.len() / SCATTER_SAMPLES).max(1);
    let mut gaps: Vec<u32> = (0..src.len() - 1).step_by(step).map(|j| src[j].abs_diff(src[j + 1])).collect();
    let mid = gaps.len() / 2;
    *gaps.select_nth_unstable(mid).1 > SCATTERED_GAP_ROWS
}

/// A per-row Linear (then optionally LayerNorm + activation) applied to each block of a
/// convolution's output while it is in cache ([`ConvPlan::forward_norm_then`]): the next layer's
/// first step when it reads only this output (a TE-NeXt block's reduce after a decoder's up-step).
#[derive(Debug, Clone, Copy)]
pub struct ThenLinear<'a> {
    /// `(c_conv_out, c)` row-major (the transpose of `torch.nn.Linear.weight`).
    pub weight: &'a [f32],
    /// Output columns.
    pub c: usize,
    /// `c` values, or none.
    pub bias: Option<&'a [f32]>,
    /// LayerNorm + activation over the `c` columns, or none.
    pub norm: Option<RowNorm<'a>>,
}

/// A kernel map prepared for the fused convolution kernels (see the module docs).
#[derive(Debug, Clone)]
pub struct ConvPlan {
    n_in: usize,
    n_out: usize,
    n_offsets: usize,
    offset_ptr: Vec<usize>,
    /// By output position (forward). Positions are caller rows, except for a plan in the
    /// coordinate sets' sorted order ([`ConvPlan::from_ordered_map`]), whose positions on a side
    /// with a permutation are that set's sorted positions: its features are gathered into sorted
    /// order first, and each finished output row is written to its caller row.
    fwd: Blocked,
    /// Output position -> caller output row (a sorted-order plan whose output rows were unsorted).
    out_perm: Option<parallel::Permutation>,
    /// Input position -> caller input row (likewise for the input rows).
    in_perm: Option<parallel::Permutation>,
    /// By input position (feature gradient): built on the first backward call, since inference
    /// never needs it and it costs a full re-sort of the map.
    bwd: std::sync::OnceLock<Result<Blocked>>,
    /// With a permutation: the map in the caller's rows and order ([`ConvPlan::pairs`]), built on
    /// first use.
    caller_pairs: std::sync::OnceLock<(Vec<u32>, Vec<u32>)>,
}

fn check_rows(idx: &[i32], n: usize, what: &str) -> Result<Vec<u32>> {
    // One parallel pass converts and takes each chunk's min / max (branch-free, so it vectorises);
    // only a failure walks the array again to name the first bad index.
    let chunk = parallel::chunk_len(idx.len(), 1 << 16);
    let mut out = vec![0u32; idx.len()];
    let mut bounds = vec![(i32::MAX, i32::MIN); idx.len().div_ceil(chunk.max(1))];
    parallel::for_each_owned(out.chunks_mut(chunk.max(1)).zip(bounds.iter_mut()).collect(), |c, (dst, b)| {
        let src = &idx[c * chunk..c * chunk + dst.len()];
        let (mut lo, mut hi) = (i32::MAX, i32::MIN);
        for (d, &v) in dst.iter_mut().zip(src) {
            *d = v as u32;
            lo = lo.min(v);
            hi = hi.max(v);
        }
        *b = (lo, hi);
    });
    check_bounds(idx, &bounds, n, what)?;
    Ok(out)
}

/// `idx` as rows (in place: the vector is reused) after the same check as [`check_rows`].
///
/// The check is one unsigned compare per index, OR-ed together: x86-64's baseline (SSE2) has no
/// vector `i32` min / max, so the min / max fold of [`check_rows`] ran scalar, about 4
/// instructions an index (a 3^3 map's plan spent 5% of the map's instructions there).
fn into_rows(idx: Vec<i32>, n: usize, what: &str) -> Result<Vec<u32>> {
    // rows are int32: `0 <= v < n` iff `v as u32 < min(n, 2^31)` (a negative v is at least 2^31)
    let limit = n.min(1 << 31) as u32;
    let chunk = parallel::chunk_len(idx.len(), 1 << 16);
    let bad = parallel::map_tasks(idx.len().div_ceil(chunk.max(1)), |c| {
        idx[c * chunk..((c + 1) * chunk).min(idx.len())].iter().fold(0u32, |bad, &v| bad | (v as u32 >= limit) as u32)
    });
    if bad.iter().any(|&b| b != 0) {
        let first = idx.iter().copied().find(|&v| v < 0 || v as i64 >= n as i64).unwrap_or(-1);
        return Err(Error::IndexOutOfBounds { what: what.into(), index: first as i64, len: n });
    }
    Ok(reinterpret_rows(idx))
}

/// The same vector read as `u32` (every value was just checked to be `>= 0`), without the pass
/// `into_iter().map(|v| v as u32).collect()` makes over it (1.4 ms for a 7^3 map's two arrays).
#[allow(unsafe_code)]
fn reinterpret_rows(idx: Vec<i32>) -> Vec<u32> {
    let mut idx = std::mem::ManuallyDrop::new(idx);
    // SAFETY: `i32` and `u32` have the same size and alignment and every bit pattern is valid for
    // both, so the allocation (pointer, length, capacity, layout) is a valid `Vec<u32>`; the
    // `ManuallyDrop` keeps the original from freeing it.
    unsafe { Vec::from_raw_parts(idx.as_mut_ptr().cast::<u32>(), idx.len(), idx.capacity()) }
}

/// The error for the first index of `idx` outside `0..n`, if the per-chunk `(min, max)` say there is one.
fn check_bounds(idx: &[i32], bounds: &[(i32, i32)], n: usize, what: &str) -> Result<()> {
    let (lo, hi) = bounds.iter().fold((i32::MAX, i32::MIN), |(lo, hi), &(a, b)| (lo.min(a), hi.max(b)));
    if !idx.is_empty() && (lo < 0 || hi as i64 >= n as i64) {
        let bad = idx.iter().copied().find(|&v| v < 0 || v as i64 >= n as i64).unwrap_or(hi);
        return Err(Error::IndexOutOfBounds { what: what.into(), index: bad as i64, len: n });
    }
    Ok(())
}

/// Whether every offset's destinations strictly ascend (offsets in parallel; the comparisons
/// branch-free so they vectorise: maps from [`crate::kernel_map`] always pass, so there is no
/// early exit to gain).
fn ascending_per_offset(dst: &[u32], offset_ptr: &[usize]) -> bool {
    parallel::map_tasks(offset_ptr.len() - 1, |k| {
        let d = &dst[offset_ptr[k]..offset_ptr[k + 1]];
        d.iter().zip(d.iter().skip(1)).fold(true, |ok, (a, b)| ok & (a < b))
    })
    .into_iter()
    .all(|ok| ok)
}

/// The number of leading values of the ascending `v` below `bound`: an exponential search from the
/// front, then a binary search in the last step. A block's run of one offset is a few dozen pairs
/// at the front of thousands, so this stays within a few cache lines where a binary search over
/// the whole rest missed the cache at every step.
fn gallop_below(v: &[u32], bound: u32) -> usize {
    let mut lo = 0;
    let mut step = 1;
    while lo + step <= v.len() && v[lo + step - 1] < bound {
        lo += step;
        step *= 2;
    }
    let hi = (lo + step).min(v.len());
    lo + v[lo..hi].partition_point(|&d| d < bound)
}

/// Rows per block: enough that an offset has about 64 pairs per block (weight reuse, and fewer
/// leftover rows outside full register tiles), few enough that every thread gets at least two
/// blocks (and any machine at least eight). The blocks never change a result: every row adds its
/// contributions in ascending offset order whatever block it falls in. Against a target of 32
/// pairs and at least 16 blocks, this cut the cached TE-NeXt forward on a 2-core AVX-512 VM by
/// about 2 ms of 65 (alternating runs; the full-resolution 7^3 convs went from 512 to 1024 rows).
fn block_rows(n_pairs: usize, n_offsets: usize, n_dst: usize) -> usize {
    let per_row = (n_pairs as f64 / n_dst.max(1) as f64).max(1.0);
    let want = (64.0 * n_offsets as f64 / per_row).clamp(32.0, 1024.0) as usize;
    let min_blocks = (2 * parallel::num_threads()).max(8);
    let mut b = want.next_power_of_two().min(1024);
    while b > 32 && n_dst / b < min_blocks {
        b /= 2;
    }
    b
}

/// Every pair sorted by (offset, destination), and the first (offset, destination) that two pairs
/// share, if any: one stable radix sort of all pairs instead of a comparison sort per offset (the
/// by-input layout of every map, and the caller-order map of a plan in sorted order).
fn sort_by_offset_and_dst(src: &[u32], dst: &[u32], offset_ptr: &[usize]) -> (Vec<u32>, Vec<u32>, Option<(u64, u64)>) {
    let mut keys = vec![0u64; dst.len()];
    for k in 0..offset_ptr.len() - 1 {
        for p in offset_ptr[k]..offset_ptr[k + 1] {
            keys[p] = ((k as u64) << 36) | dst[p] as u64;
        }
    }
    let order = crate::sort::argsort(&keys);
    let repeated = order.keys.windows(2).find(|w| w[0] == w[1]).map(|w| (w[0] >> 36, w[0] & ((1 << 36) - 1)));
    let src = order.perm.iter().map(|&p| src[p as usize]).collect();
    let dst = order.keys.iter().map(|&key| (key & ((1 << 36) - 1)) as u32).collect();
    (src, dst, repeated)
}

/// `perm[v]` for every `v` in `values` (in parallel).
fn through(perm: &[u32], values: &[u32]) -> Vec<u32> {
    parallel::map_chunks(values, |&v| perm[v as usize])
}

/// `(n, c)` row-major rows in the order of their positions: row `s` of the result is row
/// `perm[s]` of `x` (borrowed unchanged without a permutation).
fn gathered<'a>(x: &'a [f32], c: usize, perm: Option<&parallel::Permutation>) -> std::borrow::Cow<'a, [f32]> {
    let Some(perm) = perm else { return std::borrow::Cow::Borrowed(x) };
    let rows = perm.as_slice();
    let chunk = parallel::chunk_len(rows.len(), 1024);
    std::borrow::Cow::Owned(parallel::zeroed_chunks(rows.len() * c, chunk * c, |t, out| {
        for (dst, &r) in out.chunks_exact_mut(c.max(1)).zip(&rows[t * chunk..]) {
            dst.copy_from_slice(&x[r as usize * c..(r as usize + 1) * c]);
        }
    }))
}

impl Blocked {
    /// Sorts every offset's pairs by destination (stable; a no-op for maps from [`crate::kernel_map`])
    /// and cuts them into segments per block of destination rows.
    fn build(src: Vec<u32>, dst: Vec<u32>, offset_ptr: &[usize], n_dst: usize, dst_name: &str) -> Result<Blocked> {
        Self::build_known(src, dst, offset_ptr, n_dst, dst_name, false)
    }

    /// [`build`](Self::build); `ascending`: the caller knows every offset's destinations strictly
    /// ascend (a searched map), so they are not checked again (a debug assertion).
    fn build_known(mut src: Vec<u32>, mut dst: Vec<u32>, offset_ptr: &[usize], n_dst: usize, dst_name: &str, ascending: bool) -> Result<Blocked> {
        debug_assert!(!ascending || ascending_per_offset(&dst, offset_ptr), "a searched map ascends within each offset");
        if !ascending && !ascending_per_offset(&dst, offset_ptr) {
            let repeated;
            (src, dst, repeated) = sort_by_offset_and_dst(&src, &dst, offset_ptr);
            if let Some((k, row)) = repeated {
                return Err(Error::invalid(format!("the kernel map has two pairs with {dst_name} row {row} at offset {k}")));
            }
        }
        let k_count = offset_ptr.len() - 1;
        let rows_per_block = block_rows(src.len(), k_count, n_dst);
        let n_blocks = n_dst.div_ceil(rows_per_block);
        // Runs of each offset per block (offsets in parallel, concatenated in ascending order).
        let runs: Vec<(u32, usize, usize, usize)> = parallel::map_tasks(k_count, |k| {
            let (mut p, hi) = (offset_ptr[k], offset_ptr[k + 1]);
            let mut out = Vec::new(); // (k, lo, hi, block)
            while p < hi {
                let b = dst[p] as usize / rows_per_block;
                let end_row = ((b + 1) * rows_per_block) as u32;
                let q = p + gallop_below(&dst[p..hi], end_row);
                out.push((k as u32, p, q, b));
                p = q;
            }
            out
        })
        .concat();
        // Segments per block: count, prefix-sum, fill (offsets visited in ascending order).
        let mut count = vec![0usize; n_blocks + 1];
        for &(_, _, _, b) in &runs {
            count[b + 1] += 1;
        }
        for b in 0..n_blocks {
            count[b + 1] += count[b];
        }
        let n_seg = runs.len();
        let (mut seg_k, mut seg_lo, mut seg_hi) = (vec![0u32; n_seg], vec![0usize; n_seg], vec![0usize; n_seg]);
        let mut fill = count.clone();
        for &(k, lo, hi, b) in &runs {
            let s = fill[b];
            fill[b] += 1;
            seg_k[s] = k;
            seg_lo[s] = lo;
            seg_hi[s] = hi;
        }
        let dst_once = dst.len() <= n_dst && {
            let mut seen = vec![false; n_dst];
            dst.iter().all(|&d| !std::mem::replace(&mut seen[d as usize], true))
        };
        let scattered = sources_scattered(&src);
        Ok(Blocked { rows_per_block, n_dst, block_ptr: count, seg_k, seg_lo, seg_hi, src, dst, dst_once, scattered })
    }

    /// `out[d] += sum over pairs (s, d, k) of a[s] @ w[k]`, `w` `(K, ca, cb)`, out `(n_dst, cb)`;
    /// then, if given, `norm` on every row of the block while it is in cache. With `rows`
    /// (destination position -> output row, a permutation), position `d`'s row is written to
    /// output row `rows[d]`.
    #[allow(clippy::too_many_arguments)]
    fn run(&self, isa: Isa, a: &[f32], ca: usize, w: &[f32], cb: usize, norm: Option<&RowNorm<'_>>, rows: Option<&parallel::Permutation>) -> Vec<f32> {
        if cb == 0 || self.n_dst == 0 {
            return vec![0.0; self.n_dst * cb];
        }
        let fill = |b: usize, block: &mut [f32]| {
            self.accumulate_block(isa, a, ca, w, cb, b, block);
            if let Some(nm) = norm {
                simd::norm_act_rows(isa, nm.act, None, cb, nm.gamma, nm.beta, nm.eps, None, block);
            }
        };
        match rows {
            None => parallel::zeroed_chunks(self.n_dst * cb, self.rows_per_block * cb, fill),
            Some(rows) => parallel::scattered_blocks2(rows, self.rows_per_block, cb, 0, |b, block, _| fill(b, block)).0,
        }
    }

    /// [`run`](Self::run) with `norm`, then `then` on each normalised block: both outputs.
    #[allow(clippy::too_many_arguments)]
    fn run_then(&self, isa: Isa, a: &[f32], ca: usize, w: &[f32], cb: usize, norm: &RowNorm<'_>, then: &ThenLinear<'_>, rows: Option<&parallel::Permutation>)
                -> (Vec<f32>, Vec<f32>) {
        if cb == 0 || self.n_dst == 0 || then.c == 0 {
            let h = self.run(isa, a, ca, w, cb, Some(norm), rows);
            return (h, vec![0.0; self.n_dst * then.c]);
        }
        let fill = |b: usize, block: &mut [f32], next: &mut [f32]| {
            self.accumulate_block(isa, a, ca, w, cb, b, block);
            simd::norm_act_rows(isa, norm.act, None, cb, norm.gamma, norm.beta, norm.eps, None, block);
            let src: Vec<u32> = (0..(block.len() / cb) as u32).collect();
            let part = [crate::dense::LinearPart { x: block, c_in: cb, weight: then.weight }];
            crate::dense::linear_block(isa, &part, &src, then.c, then.bias, then.norm.as_ref(), None, None, next);
        };
        match rows {
            None => parallel::zeroed_chunks2(self.n_dst * cb, self.rows_per_block * cb, self.n_dst * then.c, self.rows_per_block * then.c, fill),
            Some(rows) => parallel::scattered_blocks2(rows, self.rows_per_block, cb, then.c, fill),
        }
    }

    /// Block `b`'s rows of the product (`block` zeroed): every segment, offsets in ascending order.
    #[allow(clippy::too_many_arguments)]
    fn accumulate_block(&self, isa: Isa, a: &[f32], ca: usize, w: &[f32], cb: usize, b: usize, block: &mut [f32]) {
        let (kw, base) = (ca * cb, b * self.rows_per_block);
        for s in self.block_ptr[b]..self.block_ptr[b + 1] {
            let k = self.seg_k[s] as usize;
            let (lo, hi) = (self.seg_lo[s], self.seg_hi[s]);
            simd::fma_rows(isa, !self.dst_once, a, ca, &w[k * kw..(k + 1) * kw], cb, &self.src[lo..hi], &self.dst[lo..hi], base, block,
                           self.scattered);
        }
    }
}

/// Checks what [`ConvPlan::new`] checks besides the rows themselves; returns `offset_ptr` as `usize`.
fn check_plan_args(n_src: usize, n_dst: usize, offset_ptr: &[i64], n_in: usize, n_out: usize) -> Result<Vec<usize>> {
    if n_src != n_dst {
        return Err(Error::invalid(format!("in_idx has {n_src} pairs but out_idx has {n_dst}")));
    }
    if n_in > u32::MAX as usize || n_out > u32::MAX as usize {
        return Err(Error::TooLarge("more than 2^32 rows".into()));
    }
    let p = n_src as i64;
    let ok = !offset_ptr.is_empty() && offset_ptr[0] == 0 && *offset_ptr.last().unwrap_or(&-1) == p && offset_ptr.windows(2).all(|w| w[0] <= w[1]);
    if !ok {
        return Err(Error::invalid(format!("offset_ptr must rise from 0 to the number of pairs ({p})")));
    }
    Ok(offset_ptr.iter().map(|&v| v as usize).collect())
}

/// [`crate::kernel_map_ordered`] and the fused convolution's plan of its map in one call: the
/// same plan as [`ConvPlan::from_ordered_map`] of that map, without re-checking the pairs the
/// search has just made (0.97x the time of a 3^3 map + plan of the real scan at 0.2 m from
/// shuffled rows, two threads, paired in one process). Errors: those of
/// [`crate::kernel_map_ordered`].
///
/// ```
/// use tenext_core::{kernel_map_ordered, kernel_map_plan, ConvPlan, KernelMapParams};
/// let c = [[0, 0, 0, 1], [0, 0, 0, 0], [0, 1, 0, 0]];
/// let p = KernelMapParams::new(3);
/// let checked = ConvPlan::from_ordered_map(kernel_map_ordered(&c, &c, p).unwrap(), 3, 3).unwrap();
/// assert_eq!(kernel_map_plan(&c, &c, p).unwrap().pairs(), checked.pairs());
/// ```
pub fn kernel_map_plan(in_coords: &[[i32; 4]], out_coords: &[[i32; 4]], p: crate::KernelMapParams) -> Result<ConvPlan> {
    ConvPlan::of_ordered(crate::kernel_map_ordered(in_coords, out_coords, p)?, in_coords.len(), out_coords.len(), true)
}

impl ConvPlan {
    /// Prepares a kernel map (`in_idx`, `out_idx`, `offset_ptr` as in [`crate::KernelMap`]) between
    /// `n_in` input rows and `n_out` output rows.
    ///
    /// Errors: an index outside its rows ([`Error::IndexOutOfBounds`]); a malformed `offset_ptr`
    /// or two pairs of one offset with the same output row ([`Error::InvalidArgument`]). Two
    /// pairs of one offset with the same input row are reported by the first
    /// [`backward_features`](Self::backward_features), which builds the by-input layout.
    ///
    /// ```
    /// use tenext_core::ConvPlan;
    /// // two rows, offset 0 maps each row to itself, offset 1 maps row 0 to row 1
    /// let plan = ConvPlan::new(&[0, 1, 0], &[0, 1, 1], &[0, 2, 3], 2, 2).unwrap();
    /// let w = [1.0, 10.0]; // K = 2, C_in = C_out = 1
    /// assert_eq!(plan.forward(&[1.0, 2.0], &w, 1, 1).unwrap(), vec![1.0, 12.0]);
    /// ```
    pub fn new(in_idx: &[i32], out_idx: &[i32], offset_ptr: &[i64], n_in: usize, n_out: usize) -> Result<ConvPlan> {
        let offset_ptr = check_plan_args(in_idx.len(), out_idx.len(), offset_ptr, n_in, n_out)?;
        let src = check_rows(in_idx, n_in, "in_idx")?;
        let dst = check_rows(out_idx, n_out, "out_idx")?;
        Self::from_rows(src, dst, offset_ptr, n_in, n_out)
    }

    /// [`new`](Self::new) on a map that is no longer needed: its pair arrays become the plan's
    /// without a copy (the same checks run; a map from [`crate::kernel_map`] between `n_in` and
    /// `n_out` rows always passes them). [`pairs`](Self::pairs) gives them back.
    ///
    /// ```
    /// use tenext_core::{kernel_map, ConvPlan};
    /// let c = [[0, 0, 0, 0], [0, 0, 0, 1]];
    /// let map = kernel_map(&c, &c, 3).unwrap();
    /// let (ins, outs): (Vec<u32>, Vec<u32>) = (map.in_idx.iter().map(|&i| i as u32).collect(), map.out_idx.iter().map(|&o| o as u32).collect());
    /// let plan = ConvPlan::from_map(map, 2, 2).unwrap();
    /// assert_eq!(plan.pairs(), (&ins[..], &outs[..]));
    /// assert_eq!(plan.forward(&[1.0, 2.0], &[1.0; 27], 1, 1).unwrap(), vec![3.0, 3.0]);
    /// ```
    pub fn from_map(map: KernelMap, n_in: usize, n_out: usize) -> Result<ConvPlan> {
        let KernelMap { in_idx, out_idx, offset_ptr, .. } = map;
        let offset_ptr = check_plan_args(in_idx.len(), out_idx.len(), &offset_ptr, n_in, n_out)?;
        let src = into_rows(in_idx, n_in, "in_idx")?;
        let dst = into_rows(out_idx, n_out, "out_idx")?;
        Self::from_rows(src, dst, offset_ptr, n_in, n_out)
    }

    /// The plan of a map in the coordinate sets' sorted order ([`crate::kernel_map_ordered`]): the
    /// same convolution as [`from_map`](Self::from_map) of the caller-order map, bitwise for the
    /// forward and the feature gradient (each row still sums its offsets in ascending order); the
    /// weight gradient sums each offset's pairs in sorted order, so its rounding may differ. The
    /// features are gathered into sorted order and each block of sorted positions writes its
    /// finished rows to their caller rows, so a block reads neighbouring voxels from neighbouring
    /// rows wherever the caller's rows put them.
    ///
    /// Errors: as [`from_map`](Self::from_map), and a permutation of the wrong length or with a
    /// repeated row.
    ///
    /// ```
    /// use tenext_core::{kernel_map, kernel_map_ordered, ConvPlan, KernelMapParams};
    /// // a 3 x 3 x 3 block of voxels in descending order (a dense map: kept in sorted order)
    /// let mut c: Vec<[i32; 4]> = (0..27).map(|i| [0, i / 9, i / 3 % 3, i % 3]).collect();
    /// c.reverse();
    /// let ordered = ConvPlan::from_ordered_map(kernel_map_ordered(&c, &c, KernelMapParams::new(3)).unwrap(), 27, 27).unwrap();
    /// let caller = ConvPlan::from_map(kernel_map(&c, &c, 3).unwrap(), 27, 27).unwrap();
    /// let (x, w): (Vec<f32>, Vec<f32>) = ((0..27).map(|i| i as f32).collect(), (0..27).map(|k| k as f32 / 8.0).collect());
    /// assert_eq!(ordered.forward(&x, &w, 1, 1).unwrap(), caller.forward(&x, &w, 1, 1).unwrap());
    /// assert_eq!(ordered.pairs(), caller.pairs());
    /// ```
    pub fn from_ordered_map(map: OrderedMap, n_in: usize, n_out: usize) -> Result<ConvPlan> {
        Self::of_ordered(map, n_in, n_out, false)
    }

    /// [`from_ordered_map`](Self::from_ordered_map); `searched`: the map is one
    /// [`crate::kernel_map_ordered`] has just made ([`kernel_map_plan`]), whose positions lie in
    /// their sets and ascend within each offset by construction, so they are taken without the
    /// three passes over the pairs that check a map from elsewhere (debug assertions instead).
    /// The permutations are checked either way (one pass over the rows).
    fn of_ordered(map: OrderedMap, n_in: usize, n_out: usize, searched: bool) -> Result<ConvPlan> {
        let OrderedMap { in_pos, out_pos, offset_ptr, out_perm, in_perm, .. } = map;
        let offset_ptr = check_plan_args(in_pos.len(), out_pos.len(), &offset_ptr, n_in, n_out)?;
        let checked = |perm: Option<Vec<u32>>, n: usize, what: &str| -> Result<Option<parallel::Permutation>> {
            let Some(p) = perm else { return Ok(None) };
            let len = p.len();
            match parallel::Permutation::new(p) {
                Some(p) if len == n => Ok(Some(p)),
                _ => Err(Error::invalid(format!("{what} must be a permutation of the {n} rows (got {len} values)"))),
            }
        };
        let (out_perm, in_perm) = (checked(out_perm, n_out, "out_perm")?, checked(in_perm, n_in, "in_perm")?);
        let (src, dst) = if searched {
            debug_assert!(
                in_pos.iter().all(|&v| (v as u32 as usize) < n_in) && out_pos.iter().all(|&v| (v as u32 as usize) < n_out),
                "searched positions lie in their sets"
            );
            (reinterpret_rows(in_pos), reinterpret_rows(out_pos))
        } else {
            (into_rows(in_pos, n_in, "in_pos")?, into_rows(out_pos, n_out, "out_pos")?)
        };
        let fwd = Blocked::build_known(src, dst, &offset_ptr, n_out, "output", searched)?;
        let mut plan = Self::with_forward(fwd, offset_ptr, n_in, n_out);
        plan.out_perm = out_perm;
        plan.in_perm = in_perm;
        Ok(plan)
    }

    fn from_rows(src: Vec<u32>, dst: Vec<u32>, offset_ptr: Vec<usize>, n_in: usize, n_out: usize) -> Result<ConvPlan> {
        let fwd = Blocked::build(src, dst, &offset_ptr, n_out, "output")?;
        Ok(Self::with_forward(fwd, offset_ptr, n_in, n_out))
    }

    /// A plan of the forward layout `fwd` in the caller's rows (no permutations yet).
    fn with_forward(fwd: Blocked, offset_ptr: Vec<usize>, n_in: usize, n_out: usize) -> ConvPlan {
        ConvPlan {
            n_in,
            n_out,
            n_offsets: offset_ptr.len() - 1,
            offset_ptr,
            fwd,
            out_perm: None,
            in_perm: None,
            bwd: std::sync::OnceLock::new(),
            caller_pairs: std::sync::OnceLock::new(),
        }
    }

    /// Input and output row of every pair, grouped by offset and ascending by output row within
    /// each (a map's own order; a plan in sorted order builds this on first use).
    pub fn pairs(&self) -> (&[u32], &[u32]) {
        if self.out_perm.is_none() && self.in_perm.is_none() {
            return (&self.fwd.src, &self.fwd.dst);
        }
        let (src, dst) = self.caller_pairs.get_or_init(|| {
            let rows = |perm: &Option<parallel::Permutation>, pos: &[u32]| perm.as_ref().map_or_else(|| pos.to_vec(), |p| through(p.as_slice(), pos));
            let (src, dst) = (rows(&self.in_perm, &self.fwd.src), rows(&self.out_perm, &self.fwd.dst));
            if self.out_perm.is_none() {
                return (src, dst); // already ascending by caller output row
            }
            // positions are distinct within an offset and the permutation is one-to-one, so no
            // two pairs of one offset share a caller row
            let (src, dst, _) = sort_by_offset_and_dst(&src, &dst, &self.offset_ptr);
            (src, dst)
        });
        (src, dst)
    }

    /// The pointer array of [`pairs`](Self::pairs): offset `k` holds pairs `offset_ptr[k]..offset_ptr[k + 1]`.
    pub fn offset_ptr(&self) -> &[usize] {
        &self.offset_ptr
    }

    /// The plan of the map made of offsets `rows[0], rows[1], ...` of this one (new weight row `j`
    /// is old offset `rows[j]`), without rebuilding it: the pairs of those offsets are copied and
    /// the block segments are those of this plan, filtered. A submanifold map of a smaller odd
    /// kernel is such a subset of a larger one's (see `CoordinateManager.expect_kernels`).
    ///
    /// Errors: `rows` not strictly increasing or an offset out of range.
    ///
    /// ```
    /// use tenext_core::ConvPlan;
    /// let plan = ConvPlan::new(&[0, 1, 0], &[0, 1, 1], &[0, 2, 3], 2, 2).unwrap();
    /// let sub = plan.sub_kernel(&[1]).unwrap(); // only old offset 1: row 0 -> row 1
    /// assert_eq!(sub.forward(&[1.0, 2.0], &[10.0], 1, 1).unwrap(), vec![0.0, 10.0]);
    /// ```
    pub fn sub_kernel(&self, rows: &[usize]) -> Result<ConvPlan> {
        if let Some(w) = rows.windows(2).find(|w| w[0] >= w[1]) {
            return Err(Error::invalid(format!("sub-kernel rows must be strictly increasing, got {} then {}", w[0], w[1])));
        }
        if let Some(&r) = rows.iter().find(|&&r| r >= self.n_offsets) {
            return Err(Error::IndexOutOfBounds { what: "sub-kernel row".into(), index: r as i64, len: self.n_offsets });
        }
        let mut new_of = vec![u32::MAX; self.n_offsets];
        let mut offset_ptr = vec![0usize; rows.len() + 1];
        for (j, &r) in rows.iter().enumerate() {
            new_of[r] = j as u32;
            offset_ptr[j + 1] = offset_ptr[j] + self.offset_ptr[r + 1] - self.offset_ptr[r];
        }
        let p = &self.fwd;
        let mut src = Vec::with_capacity(offset_ptr[rows.len()]);
        let mut dst = Vec::with_capacity(offset_ptr[rows.len()]);
        for &r in rows {
            src.extend_from_slice(&p.src[self.offset_ptr[r]..self.offset_ptr[r + 1]]);
            dst.extend_from_slice(&p.dst[self.offset_ptr[r]..self.offset_ptr[r + 1]]);
        }
        let n_blocks = p.block_ptr.len() - 1;
        let (mut block_ptr, mut seg_k, mut seg_lo, mut seg_hi) = (vec![0usize; n_blocks + 1], Vec::new(), Vec::new(), Vec::new());
        for b in 0..n_blocks {
            for s in p.block_ptr[b]..p.block_ptr[b + 1] {
                let k = p.seg_k[s] as usize;
                let j = new_of[k];
                if j != u32::MAX {
                    let shift = offset_ptr[j as usize] as isize - self.offset_ptr[k] as isize;
                    seg_k.push(j);
                    seg_lo.push((p.seg_lo[s] as isize + shift) as usize);
                    seg_hi.push((p.seg_hi[s] as isize + shift) as usize);
                }
            }
            block_ptr[b + 1] = seg_k.len();
        }
        // a subset of the pairs repeats no destination its superset did not, and its sources are as scattered
        let fwd = Blocked {
            rows_per_block: p.rows_per_block,
            n_dst: p.n_dst,
            block_ptr,
            seg_k,
            seg_lo,
            seg_hi,
            src,
            dst,
            dst_once: p.dst_once,
            scattered: p.scattered,
        };
        Ok(ConvPlan {
            n_in: self.n_in,
            n_out: self.n_out,
            n_offsets: rows.len(),
            offset_ptr,
            fwd,
            out_perm: self.out_perm.clone(),
            in_perm: self.in_perm.clone(),
            bwd: std::sync::OnceLock::new(),
            caller_pairs: std::sync::OnceLock::new(),
        })
    }

    /// Whether the plan runs in a coordinate set's sorted order ([`from_ordered_map`](Self::from_ordered_map)
    /// of unsorted rows): its features are gathered into that order and its rows written back.
    pub fn sorted_order(&self) -> bool {
        self.out_perm.is_some() || self.in_perm.is_some()
    }
    /// Number of input rows.
    pub fn n_in(&self) -> usize {
        self.n_in
    }
    /// Number of output rows.
    pub fn n_out(&self) -> usize {
        self.n_out
    }
    /// Number of kernel offsets (weight rows `K`).
    pub fn n_offsets(&self) -> usize {
        self.n_offsets
    }
    /// Number of (input, output) pairs.
    pub fn n_pairs(&self) -> usize {
        self.fwd.src.len()
    }

    fn check_weight(&self, weight: &[f32], c_in: usize, c_out: usize) -> Result<()> {
        let per = c_in.checked_mul(c_out).ok_or_else(|| Error::TooLarge("C_in x C_out overflows".into()))?;
        check_matrix_len("weight", weight.len(), self.n_offsets, per)
    }

    /// `out[o] = sum over pairs (i, o, k) of feats[i] @ weight[k]`: feats `(N_in, C_in)`, weight
    /// `(K, C_in, C_out)`, out `(N_out, C_out)`, row-major.
    ///
    /// ```
    /// use tenext_core::ConvPlan;
    /// let plan = ConvPlan::new(&[0, 1], &[0, 0], &[0, 1, 2], 2, 1).unwrap();
    /// // weight rows: identity and 2 x identity (C = 2)
    /// let w = [1.0, 0.0, 0.0, 1.0, 2.0, 0.0, 0.0, 2.0];
    /// assert_eq!(plan.forward(&[1.0, 2.0, 3.0, 4.0], &w, 2, 2).unwrap(), vec![7.0, 10.0]);
    /// ```
    pub fn forward(&self, feats: &[f32], weight: &[f32], c_in: usize, c_out: usize) -> Result<Vec<f32>> {
        check_matrix_len("feats", feats.len(), self.n_in, c_in)?;
        self.check_weight(weight, c_in, c_out)?;
        let feats = gathered(feats, c_in, self.in_perm.as_ref());
        Ok(self.fwd.run(Isa::detect(), &feats, c_in, weight, c_out, None, self.out_perm.as_ref()))
    }

    /// [`forward`](Self::forward), then `norm` (LayerNorm + activation) on every output row, fused
    /// into the same pass over each block of rows (inference: no gradient).
    ///
    /// ```
    /// use tenext_core::{Activation, ConvPlan, RowNorm};
    /// let plan = ConvPlan::new(&[0, 1], &[0, 0], &[0, 1, 2], 2, 1).unwrap();
    /// let w = [1.0, 0.0, 0.0, 1.0, 2.0, 0.0, 0.0, 2.0]; // K = 2, C = 2: identity and 2 x identity
    /// let norm = RowNorm { gamma: &[1.0, 1.0], beta: &[0.0, 0.0], eps: 1e-5, act: Activation::Relu };
    /// let y = plan.forward_norm(&[1.0, 2.0, 3.0, 4.0], &w, 2, 2, &norm).unwrap(); // (7, 10) normalised
    /// assert!(y[0] == 0.0 && (y[1] - 1.0).abs() < 1e-4);
    /// ```
    pub fn forward_norm(&self, feats: &[f32], weight: &[f32], c_in: usize, c_out: usize, norm: &RowNorm<'_>) -> Result<Vec<f32>> {
        check_matrix_len("feats", feats.len(), self.n_in, c_in)?;
        self.check_weight(weight, c_in, c_out)?;
        crate::dense::check_norm(norm, c_out)?;
        let feats = gathered(feats, c_in, self.in_perm.as_ref());
        Ok(self.fwd.run(Isa::detect(), &feats, c_in, weight, c_out, Some(norm), self.out_perm.as_ref()))
    }

    /// [`forward_norm`](Self::forward_norm), then `then` (a Linear, optionally LayerNorm +
    /// activation) on every normalised output row in the same pass: `(h, then(h))`. Bitwise the
    /// same as `forward_norm` followed by [`crate::linear`] on its output, without reading `h`
    /// back from memory.
    ///
    /// ```
    /// use tenext_core::{linear, Activation, ConvPlan, RowNorm, ThenLinear};
    /// let plan = ConvPlan::new(&[0, 1], &[0, 0], &[0, 1, 2], 2, 1).unwrap();
    /// let w = [1.0, 0.0, 0.0, 1.0, 2.0, 0.0, 0.0, 2.0]; // K = 2, C = 2
    /// let norm = RowNorm { gamma: &[1.0, 1.0], beta: &[0.0, 0.0], eps: 1e-5, act: Activation::Relu };
    /// let then = ThenLinear { weight: &[1.0, 2.0], c: 1, bias: Some(&[0.5]), norm: None };
    /// let (h, y) = plan.forward_norm_then(&[1.0, 2.0, 3.0, 4.0], &w, 2, 2, &norm, &then).unwrap();
    /// assert_eq!(y, linear(&h, 1, 2, &[1.0, 2.0], 1, Some(&[0.5]), None, None, None).unwrap());
    /// ```
    pub fn forward_norm_then(&self, feats: &[f32], weight: &[f32], c_in: usize, c_out: usize, norm: &RowNorm<'_>, then: &ThenLinear<'_>)
                             -> Result<(Vec<f32>, Vec<f32>)> {
        check_matrix_len("feats", feats.len(), self.n_in, c_in)?;
        self.check_weight(weight, c_in, c_out)?;
        crate::dense::check_norm(norm, c_out)?;
        check_matrix_len("then weight", then.weight.len(), c_out, then.c)?;
        if let Some(b) = then.bias {
            crate::error::check_len("then bias", b.len(), then.c)?;
        }
        if let Some(nm) = &then.norm {
            crate::dense::check_norm(nm, then.c)?;
        }
        crate::error::rows_times("then output", self.n_out, then.c)?;
        let feats = gathered(feats, c_in, self.in_perm.as_ref());
        Ok(self.fwd.run_then(Isa::detect(), &feats, c_in, weight, c_out, norm, then, self.out_perm.as_ref()))
    }

    /// The gradient of [`forward`](Self::forward) with respect to `feats`:
    /// `grad_in[i] = sum over pairs (i, o, k) of grad_out[o] @ weight[k]^T`, shape `(N_in, C_in)`.
    ///
    /// ```
    /// use tenext_core::ConvPlan;
    /// let plan = ConvPlan::new(&[0, 1], &[0, 0], &[0, 1, 2], 2, 1).unwrap();
    /// let w = [3.0, 5.0]; // K = 2, C_in = C_out = 1
    /// assert_eq!(plan.backward_features(&[2.0], &w, 1, 1).unwrap(), vec![6.0, 10.0]);
    /// ```
    pub fn backward_features(&self, grad_out: &[f32], weight: &[f32], c_in: usize, c_out: usize) -> Result<Vec<f32>> {
        check_matrix_len("grad_out", grad_out.len(), self.n_out, c_out)?;
        self.check_weight(weight, c_in, c_out)?;
        // W[k]^T, (K, C_out, C_in), once per call
        let mut wt = vec![0f32; weight.len()];
        let kw = c_in * c_out;
        for k in 0..self.n_offsets {
            for c in 0..c_in {
                for d in 0..c_out {
                    wt[k * kw + d * c_in + c] = weight[k * kw + c * c_out + d];
                }
            }
        }
        let bwd = self
            .bwd
            .get_or_init(|| Blocked::build(self.fwd.dst.clone(), self.fwd.src.clone(), &self.offset_ptr, self.n_in, "input"))
            .as_ref()
            .map_err(Clone::clone)?;
        let grad_out = gathered(grad_out, c_out, self.out_perm.as_ref());
        Ok(bwd.run(Isa::detect(), &grad_out, c_out, &wt, c_in, None, self.in_perm.as_ref()))
    }

    /// The gradient of [`forward`](Self::forward) with respect to `weight`:
    /// `grad_w[k] = sum over pairs (i, o) of offset k of feats[i]^T grad_out[o]`, `(K, C_in, C_out)`.
    ///
    /// ```
    /// use tenext_core::ConvPlan;
    /// let plan = ConvPlan::new(&[0, 1], &[0, 0], &[0, 1, 2], 2, 1).unwrap();
    /// assert_eq!(plan.backward_weight(&[1.0, 2.0], &[3.0], 1, 1).unwrap(), vec![3.0, 6.0]);
    /// ```
    pub fn backward_weight(&self, feats: &[f32], grad_out: &[f32], c_in: usize, c_out: usize) -> Result<Vec<f32>> {
        check_matrix_len("feats", feats.len(), self.n_in, c_in)?;
        check_matrix_len("grad_out", grad_out.len(), self.n_out, c_out)?;
        let kw = c_in.checked_mul(c_out).ok_or_else(|| Error::TooLarge("C_in x C_out overflows".into()))?;
        let mut grad = vec![0f32; self.n_offsets * kw];
        if kw == 0 {
            return Ok(grad);
        }
        let isa = Isa::detect();
        // Tasks: fixed chunks of every offset's pairs (by-output order of the forward layout).
        let mut tasks: Vec<(usize, usize, usize)> = Vec::new();
        for k in 0..self.n_offsets {
            let (lo, hi) = (self.offset_ptr[k], self.offset_ptr[k + 1]);
            let mut p = lo;
            while p < hi {
                let q = (p + WGRAD_CHUNK).min(hi);
                tasks.push((k, p, q));
                p = q;
            }
        }
        let (feats, grad_out) = (gathered(feats, c_in, self.in_perm.as_ref()), gathered(grad_out, c_out, self.out_perm.as_ref()));
        let (feats, grad_out) = (&feats[..], &grad_out[..]);
        let (src, dst) = (&self.fwd.src, &self.fwd.dst);
        let prefetch = self.fwd.scattered;
        let partials = parallel::map_tasks(tasks.len(), |t| {
            let (_, lo, hi) = tasks[t];
            let mut acc = vec![0f32; kw];
            let mut scratch = Vec::new();
            let mut p = lo;
            while p < hi {
                let q = (p + WGRAD_SUB).min(hi);
                if prefetch {
                    // scattered feature rows: fetch the next sub-chunk's while this one is summed
                    simd::prefetch_rows(feats, c_in, &src[q..(q + WGRAD_SUB).min(hi)]);
                }
                simd::outer_acc(isa, feats, c_in, grad_out, c_out, &src[p..q], &dst[p..q], &mut acc, &mut scratch);
                p = q;
            }
            acc
        });
        for (&(k, _, _), part) in tasks.iter().zip(&partials) {
            for (g, v) in grad[k * kw..(k + 1) * kw].iter_mut().zip(part) {
                *g += v;
            }
        }
        Ok(grad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_utils::{lidar_like_scan, Lcg};

    fn rand_vec(rng: &mut Lcg, n: usize) -> Vec<f32> {
        (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect()
    }

    struct Case {
        in_idx: Vec<i32>,
        out_idx: Vec<i32>,
        ptr: Vec<i64>,
        n_in: usize,
        n_out: usize,
    }

    fn scan_case(kernel: u32) -> Case {
        let v = crate::voxelize(&lidar_like_scan(3, 6000, 20.0), [0.3; 3]).unwrap();
        let m = crate::kernel_map(&v.coords, &v.coords, kernel).unwrap();
        let n = v.coords.len();
        Case { in_idx: m.in_idx, out_idx: m.out_idx, ptr: m.offset_ptr, n_in: n, n_out: n }
    }

    fn strided_case() -> Case {
        let v = crate::voxelize(&lidar_like_scan(4, 6000, 20.0), [0.3; 3]).unwrap();
        let d = crate::downsample(&v.coords, 2, 1).unwrap();
        let m = crate::kernel_map(&v.coords, &d.coords, 2).unwrap();
        Case { in_idx: m.in_idx, out_idx: m.out_idx, ptr: m.offset_ptr, n_in: v.coords.len(), n_out: d.coords.len() }
    }

    /// The strided map reversed (coarse -> fine, one pair per fine row, as a transposed conv);
    /// with `every > 1`, only every `every`-th pair, so that some output rows have none.
    fn transposed_case(every: usize) -> Case {
        let s = strided_case();
        let (mut in_idx, mut out_idx, mut ptr) = (Vec::new(), Vec::new(), vec![0i64]);
        for k in 0..s.ptr.len() - 1 {
            for p in (s.ptr[k] as usize..s.ptr[k + 1] as usize).filter(|p| p % every == 0) {
                in_idx.push(s.out_idx[p]);
                out_idx.push(s.in_idx[p]);
            }
            ptr.push(in_idx.len() as i64);
        }
        Case { in_idx, out_idx, ptr, n_in: s.n_out, n_out: s.n_in }
    }

    /// Naive triple loop in f64.
    fn naive(c: &Case, x: &[f32], w: &[f32], ci: usize, co: usize, dy: &[f32]) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let k_n = c.ptr.len() - 1;
        let (mut y, mut dx, mut dw) = (vec![0f64; c.n_out * co], vec![0f64; c.n_in * ci], vec![0f64; k_n * ci * co]);
        for k in 0..k_n {
            for p in c.ptr[k] as usize..c.ptr[k + 1] as usize {
                let (i, o) = (c.in_idx[p] as usize, c.out_idx[p] as usize);
                for a in 0..ci {
                    for b in 0..co {
                        let wv = w[(k * ci + a) * co + b] as f64;
                        y[o * co + b] += x[i * ci + a] as f64 * wv;
                        dx[i * ci + a] += dy[o * co + b] as f64 * wv;
                        dw[(k * ci + a) * co + b] += x[i * ci + a] as f64 * dy[o * co + b] as f64;
                    }
                }
            }
        }
        (y, dx, dw)
    }

    fn close(got: &[f32], want: &[f64], what: &str) {
        assert_eq!(got.len(), want.len(), "{what} length");
        let scale = want.iter().fold(1e-3f64, |m, v| m.max(v.abs()));
        for (j, (&g, &w)) in got.iter().zip(want).enumerate() {
            assert!((g as f64 - w).abs() <= 1e-5 * scale + 1e-5 * w.abs(), "{what}[{j}]: {g} vs {w}");
        }
    }

    /// A scan's voxels in shuffled rows, and a coarser shuffled set of them.
    fn shuffled_sets(seed: u64) -> (Vec<[i32; 4]>, Vec<[i32; 4]>) {
        let mut rng = Lcg::new(seed);
        let mut shuffle = |mut c: Vec<[i32; 4]>| {
            for i in (1..c.len()).rev() {
                c.swap(i, rng.next() as usize % (i + 1));
            }
            c
        };
        let fine = crate::voxelize(&lidar_like_scan(seed, 6000, 20.0), [0.3; 3]).unwrap().coords;
        let coarse = crate::downsample(&fine, 2, 1).unwrap().coords;
        (shuffle(fine), shuffle(coarse))
    }

    #[test]
    fn a_plan_in_sorted_order_equals_the_caller_order_plan() {
        use crate::{kernel_map_with_params, KernelMapParams};
        let (fine, coarse) = shuffled_sets(11);
        let mut sorted = fine.clone();
        sorted.sort_unstable();
        let mut coarse_sorted = coarse.clone();
        coarse_sorted.sort_unstable();
        let (ci, co) = (5, 7);
        let mut rng = Lcg::new(3);
        // submanifold (shared permutation), strided down (two sets), transposed up, sorted rows,
        // strided down onto sorted rows (only the input side permuted), and a searched transposed map
        type Coords<'a> = &'a [[i32; 4]];
        let cases: [(Coords, Coords, KernelMapParams); 7] = [
            (&fine, &fine, KernelMapParams::new(3)),
            (&fine, &fine, KernelMapParams::new(5)),
            (&fine, &coarse, KernelMapParams::new(3)),
            (&coarse, &fine, KernelMapParams { transposed: true, ..KernelMapParams::new(2) }),
            (&sorted, &sorted, KernelMapParams::new(3)),
            (&fine, &coarse_sorted, KernelMapParams::new(3)),
            (&coarse, &fine, KernelMapParams { transposed: true, ..KernelMapParams::new(3) }),
        ];
        for (t, (a, b, p)) in cases.into_iter().enumerate() {
            let (n_in, n_out) = (a.len(), b.len());
            let ordered = crate::kernel_map::kernel_map_sorted_from(a, b, p, 0).unwrap();
            // the even-kernel up-step is read off its lattice in caller order; sorted rows need no
            // permutation
            assert_eq!(ordered.out_perm.is_some(), t < 3 || t == 6, "case {t}: an output permutation exactly when the output rows were unsorted");
            assert_eq!(ordered.in_perm.is_some(), t != 3 && t != 4, "case {t}: an input permutation exactly when the input rows were unsorted");
            let caller = ConvPlan::from_map(kernel_map_with_params(a, b, p).unwrap(), n_in, n_out).unwrap();
            let plan = ConvPlan::from_ordered_map(ordered, n_in, n_out).unwrap();
            assert_eq!(plan.pairs(), caller.pairs(), "case {t}: the caller-order map");
            // the plan of a searched map, unchecked (in sorted order only where the map is dense)
            let searched = kernel_map_plan(a, b, p).unwrap();
            let checked = ConvPlan::from_ordered_map(crate::kernel_map_ordered(a, b, p).unwrap(), n_in, n_out).unwrap();
            assert_eq!((searched.sorted_order(), searched.pairs()), (checked.sorted_order(), caller.pairs()), "case {t}: searched plan");
            let k = plan.n_offsets();
            let (x, w, dy) = (rand_vec(&mut rng, n_in * ci), rand_vec(&mut rng, k * ci * co), rand_vec(&mut rng, n_out * co));
            let gamma: Vec<f32> = (0..co).map(|j| 1.0 + j as f32 / 10.0).collect();
            let beta = vec![0.25f32; co];
            let norm = crate::dense::RowNorm { gamma: &gamma, beta: &beta, eps: 1e-5, act: crate::dense::Activation::Gelu };
            let tw = rand_vec(&mut rng, co * 3);
            let then = ThenLinear { weight: &tw, c: 3, bias: None, norm: None };
            for threads in [1, 2] {
                crate::set_num_threads(threads);
                // each row sums its offsets in ascending order either way: bitwise the same
                assert_eq!(plan.forward(&x, &w, ci, co).unwrap(), caller.forward(&x, &w, ci, co).unwrap(), "case {t}: forward");
                assert_eq!(plan.forward_norm(&x, &w, ci, co, &norm).unwrap(), caller.forward_norm(&x, &w, ci, co, &norm).unwrap(), "case {t}");
                assert_eq!(plan.forward_norm_then(&x, &w, ci, co, &norm, &then).unwrap(),
                           caller.forward_norm_then(&x, &w, ci, co, &norm, &then).unwrap(), "case {t}: then");
                assert_eq!(plan.backward_features(&dy, &w, ci, co).unwrap(), caller.backward_features(&dy, &w, ci, co).unwrap(), "case {t}: dx");
                assert_eq!(searched.forward(&x, &w, ci, co).unwrap(), caller.forward(&x, &w, ci, co).unwrap(), "case {t}: searched forward");
                assert_eq!(searched.backward_features(&dy, &w, ci, co).unwrap(), caller.backward_features(&dy, &w, ci, co).unwrap(), "case {t}");
                assert_eq!(searched.backward_weight(&x, &dy, ci, co).unwrap(), checked.backward_weight(&x, &dy, ci, co).unwrap(), "case {t}: searched dw");
                // the weight gradient sums each offset's pairs in another order: equal up to rounding
                let c = Case {
                    in_idx: caller.pairs().0.iter().map(|&v| v as i32).collect(),
                    out_idx: caller.pairs().1.iter().map(|&v| v as i32).collect(),
                    ptr: caller.offset_ptr().iter().map(|&v| v as i64).collect(),
                    n_in,
                    n_out,
                };
                let (_, _, dw) = naive(&c, &x, &w, ci, co, &dy);
                close(&plan.backward_weight(&x, &dy, ci, co).unwrap(), &dw, "ordered dw");
            }
            let sub = plan.sub_kernel(&[0, k / 2]).unwrap();
            let sub_caller = caller.sub_kernel(&[0, k / 2]).unwrap();
            let w2 = &w[..2 * ci * co];
            assert_eq!(sub.forward(&x, w2, ci, co).unwrap(), sub_caller.forward(&x, w2, ci, co).unwrap(), "case {t}: sub-kernel");
            assert_eq!(sub.pairs(), sub_caller.pairs(), "case {t}: sub-kernel pairs");
        }
    }

    #[test]
    fn only_plans_of_shuffled_rows_in_caller_order_prefetch() {
        use crate::{kernel_map_with_params, KernelMapParams};
        let (shuffled, _) = shuffled_sets(12);
        let mut sorted = shuffled.clone();
        sorted.sort_unstable();
        let n = shuffled.len();
        let scattered = |plan: &ConvPlan| {
            // the feature gradient's layout is built by the first backward call
            plan.backward_features(&vec![0.0; n], &vec![0.0; plan.n_offsets()], 1, 1).unwrap();
            let bwd = plan.bwd.get().unwrap().as_ref().unwrap();
            (plan.fwd.scattered, bwd.scattered)
        };
        for k in [3u32, 7] {
            let p = KernelMapParams::new(k);
            let caller = ConvPlan::from_map(kernel_map_with_params(&shuffled, &shuffled, p).unwrap(), n, n).unwrap();
            assert_eq!(scattered(&caller), (true, true), "k{k}: shuffled rows in caller order");
            let of_sorted = ConvPlan::from_map(kernel_map_with_params(&sorted, &sorted, p).unwrap(), n, n).unwrap();
            assert_eq!(scattered(&of_sorted), (false, false), "k{k}: sorted rows");
            let ordered = ConvPlan::from_ordered_map(crate::kernel_map::kernel_map_sorted_from(&shuffled, &shuffled, p, 0).unwrap(), n, n).unwrap();
            assert_eq!(scattered(&ordered), (false, false), "k{k}: shuffled rows in sorted order");
        }
        assert!(!sources_scattered(&[]) && !sources_scattered(&[5]));
    }

    #[test]
    fn an_ordered_map_with_a_bad_permutation_is_an_error() {
        use crate::KernelMapParams;
        let (fine, _) = shuffled_sets(12);
        let n = fine.len();
        let good = crate::kernel_map::kernel_map_sorted_from(&fine, &fine, KernelMapParams::new(3), 0).unwrap();
        let mut repeated = good.clone();
        repeated.out_perm.as_mut().unwrap()[0] = repeated.out_perm.as_ref().unwrap()[1];
        let mut short = good.clone();
        short.in_perm.as_mut().unwrap().pop();
        for (m, what) in [(repeated, "out_perm"), (short, "in_perm")] {
            let e = ConvPlan::from_ordered_map(m, n, n).unwrap_err().to_string();
            assert!(e.contains(what) && e.contains("permutation"), "{e}");
        }
        assert!(ConvPlan::from_ordered_map(good, n, n).is_ok());
    }

    #[test]
    fn gallop_below_equals_partition_point() {
        let v: Vec<u32> = (0..300u32).map(|i| i * 3 + (i % 7)).collect();
        for n in [0usize, 1, 2, 5, 64, 300] {
            for bound in [0u32, 1, 2, 3, 50, 511, 897, 2000] {
                assert_eq!(gallop_below(&v[..n], bound), v[..n].partition_point(|&d| d < bound), "n {n} bound {bound}");
            }
        }
    }

    #[test]
    fn matches_naive_loop_and_is_thread_independent() {
        let mut rng = Lcg::new(11);
        let cases = [
            (scan_case(3), vec![(1, 8), (8, 8), (16, 24), (32, 32)], false),
            (scan_case(5), vec![(64, 64), (24, 13)], false),
            (strided_case(), vec![(32, 64), (7, 96)], false),
            // one pair per output row: the kernels write rows instead of adding onto zeros
            (transposed_case(1), vec![(64, 32), (96, 7)], true),
            (transposed_case(3), vec![(24, 24)], true), // and rows without a pair stay zero
        ];
        for (case, chans, once) in cases {
            let k_n = case.ptr.len() - 1;
            let plan = ConvPlan::new(&case.in_idx, &case.out_idx, &case.ptr, case.n_in, case.n_out).unwrap();
            assert_eq!(plan.n_pairs(), case.in_idx.len());
            assert_eq!(plan.fwd.dst_once, once);
            for (ci, co) in chans {
                let x = rand_vec(&mut rng, case.n_in * ci);
                let w = rand_vec(&mut rng, k_n * ci * co);
                let dy = rand_vec(&mut rng, case.n_out * co);
                let (y, dx, dw) = naive(&case, &x, &w, ci, co, &dy);
                let mut runs = Vec::new();
                for t in [1, 2, 3] {
                    crate::set_num_threads(t);
                    let got = (
                        plan.forward(&x, &w, ci, co).unwrap(),
                        plan.backward_features(&dy, &w, ci, co).unwrap(),
                        plan.backward_weight(&x, &dy, ci, co).unwrap(),
                    );
                    close(&got.0, &y, "forward");
                    close(&got.1, &dx, "grad feats");
                    close(&got.2, &dw, "grad weight");
                    runs.push(got);
                }
                assert!(runs.windows(2).all(|r| r[0] == r[1]), "results differ between thread counts ({ci}, {co})");
            }
        }
        crate::set_num_threads(2);
    }

    #[test]
    fn forward_norm_equals_forward_then_layer_norm_at_any_thread_count() {
        use crate::dense::{layer_norm, Activation};
        let mut rng = Lcg::new(12);
        let case = scan_case(3);
        let plan = ConvPlan::new(&case.in_idx, &case.out_idx, &case.ptr, case.n_in, case.n_out).unwrap();
        for (ci, co) in [(1, 32), (16, 24), (32, 96)] {
            let x = rand_vec(&mut rng, case.n_in * ci);
            let w = rand_vec(&mut rng, plan.n_offsets() * ci * co);
            let (gamma, beta) = (rand_vec(&mut rng, co), rand_vec(&mut rng, co));
            for act in [Activation::Identity, Activation::Relu, Activation::Gelu] {
                let norm = RowNorm { gamma: &gamma, beta: &beta, eps: 1e-5, act };
                let expect = layer_norm(&plan.forward(&x, &w, ci, co).unwrap(), case.n_out, co, &norm, None).unwrap();
                crate::set_num_threads(1);
                let one = plan.forward_norm(&x, &w, ci, co, &norm).unwrap();
                crate::set_num_threads(3);
                let three = plan.forward_norm(&x, &w, ci, co, &norm).unwrap();
                assert_eq!(one, expect, "{act:?} ({ci}, {co})");
                assert_eq!(three, expect, "{act:?} ({ci}, {co}) at 3 threads");
            }
            let bad = RowNorm { gamma: &gamma[..co - 1], beta: &beta, eps: 1e-5, act: Activation::Relu };
            assert!(matches!(plan.forward_norm(&x, &w, ci, co, &bad), Err(Error::InvalidArgument(_))));
        }
        crate::set_num_threads(2);
    }

    #[test]
    fn forward_norm_then_equals_forward_norm_then_linear_bitwise() {
        use crate::dense::{linear, Activation};
        let mut rng = Lcg::new(14);
        for (case, ci, co, c2) in [(transposed_case(1), 40, 96, 24), (scan_case(3), 16, 24, 8), (strided_case(), 8, 32, 1)] {
            let k_n = case.ptr.len() - 1;
            let plan = ConvPlan::new(&case.in_idx, &case.out_idx, &case.ptr, case.n_in, case.n_out).unwrap();
            let (x, w) = (rand_vec(&mut rng, case.n_in * ci), rand_vec(&mut rng, k_n * ci * co));
            let (g, b) = (rand_vec(&mut rng, co), rand_vec(&mut rng, co));
            let (w2, b2, g2, beta2) = (rand_vec(&mut rng, co * c2), rand_vec(&mut rng, c2), rand_vec(&mut rng, c2), rand_vec(&mut rng, c2));
            let norm = RowNorm { gamma: &g, beta: &b, eps: 1e-5, act: Activation::Relu };
            for (bias, norm2) in [(None, None), (Some(&b2[..]), Some(RowNorm { gamma: &g2, beta: &beta2, eps: 1e-5, act: Activation::Gelu }))] {
                let then = ThenLinear { weight: &w2, c: c2, bias, norm: norm2 };
                for t in [1, 2, 3] {
                    crate::set_num_threads(t);
                    let (h, y) = plan.forward_norm_then(&x, &w, ci, co, &norm, &then).unwrap();
                    let h_alone = plan.forward_norm(&x, &w, ci, co, &norm).unwrap();
                    assert_eq!(h, h_alone, "h, {t} threads");
                    assert_eq!(y, linear(&h_alone, case.n_out, co, &w2, c2, bias, norm2.as_ref(), None, None).unwrap(), "then, {t} threads");
                }
            }
        }
        crate::set_num_threads(2);
        let plan = ConvPlan::new(&[0, 1], &[0, 0], &[0, 1, 2], 2, 1).unwrap();
        let norm = RowNorm { gamma: &[1.0, 1.0], beta: &[0.0, 0.0], eps: 1e-5, act: Activation::Identity };
        let then = ThenLinear { weight: &[1.0, 2.0, 3.0], c: 1, bias: None, norm: None };
        assert!(plan.forward_norm_then(&[1.0, 2.0, 3.0, 4.0], &[0.0; 8], 2, 2, &norm, &then).is_err(), "a then weight of the wrong size");
    }

    #[test]
    fn a_sub_kernel_plan_equals_the_plan_of_the_sub_map() {
        let mut rng = Lcg::new(13);
        let c = crate::test_utils::lidar_like_voxels(7, 20_000, 0.2);
        let big = crate::kernel_map(&c, &c, 5).unwrap();
        let small = crate::kernel_map(&c, &c, 3).unwrap();
        let rows: Vec<usize> = crate::kernel_offsets(3)
            .iter()
            .map(|d| (((d[0] + 2) * 5 + d[1] + 2) * 5 + d[2] + 2) as usize)
            .collect();
        let plan = ConvPlan::new(&big.in_idx, &big.out_idx, &big.offset_ptr, c.len(), c.len()).unwrap();
        let sub = plan.sub_kernel(&rows).unwrap();
        let direct = ConvPlan::new(&small.in_idx, &small.out_idx, &small.offset_ptr, c.len(), c.len()).unwrap();
        assert_eq!(sub.n_pairs(), direct.n_pairs());
        let (ci, co) = (8, 16);
        let x = rand_vec(&mut rng, c.len() * ci);
        let w = rand_vec(&mut rng, 27 * ci * co);
        let g = rand_vec(&mut rng, c.len() * co);
        assert_eq!(sub.forward(&x, &w, ci, co).unwrap(), direct.forward(&x, &w, ci, co).unwrap());
        assert_eq!(sub.backward_features(&g, &w, ci, co).unwrap(), direct.backward_features(&g, &w, ci, co).unwrap());
        assert_eq!(sub.backward_weight(&x, &g, ci, co).unwrap(), direct.backward_weight(&x, &g, ci, co).unwrap());
        assert!(matches!(plan.sub_kernel(&[3, 2]), Err(Error::InvalidArgument(_))));
        assert!(matches!(plan.sub_kernel(&[125]), Err(Error::IndexOutOfBounds { .. })));
    }

    #[test]
    fn unsorted_pairs_give_the_same_result() {
        let case = scan_case(3);
        let plan = ConvPlan::new(&case.in_idx, &case.out_idx, &case.ptr, case.n_in, case.n_out).unwrap();
        // reverse the pairs inside every offset
        let (mut ii, mut oo) = (case.in_idx.clone(), case.out_idx.clone());
        for k in 0..case.ptr.len() - 1 {
            ii[case.ptr[k] as usize..case.ptr[k + 1] as usize].reverse();
            oo[case.ptr[k] as usize..case.ptr[k + 1] as usize].reverse();
        }
        let rev = ConvPlan::new(&ii, &oo, &case.ptr, case.n_in, case.n_out).unwrap();
        let mut rng = Lcg::new(5);
        let x = rand_vec(&mut rng, case.n_in * 8);
        let w = rand_vec(&mut rng, 27 * 64);
        assert_eq!(plan.forward(&x, &w, 8, 8).unwrap(), rev.forward(&x, &w, 8, 8).unwrap());
        let dy = rand_vec(&mut rng, case.n_out * 8);
        assert_eq!(plan.backward_features(&dy, &w, 8, 8).unwrap(), rev.backward_features(&dy, &w, 8, 8).unwrap());
    }

    #[test]
    fn bad_input_is_an_error() {
        assert!(matches!(ConvPlan::new(&[0, 2], &[0, 0], &[0, 1, 2], 2, 1), Err(Error::IndexOutOfBounds { .. })));
        assert!(matches!(ConvPlan::new(&[0, 1], &[0, 1], &[0, 2, 2], 2, 1), Err(Error::IndexOutOfBounds { .. })));
        assert!(matches!(ConvPlan::new(&[0, -1], &[0, 0], &[0, 1, 2], 2, 1), Err(Error::IndexOutOfBounds { .. })));
        assert!(matches!(ConvPlan::new(&[0, 1], &[0, 0], &[0, 1], 2, 1), Err(Error::InvalidArgument(_))));
        assert!(matches!(ConvPlan::new(&[0, 1], &[0, 0], &[0, 2], 2, 1), Err(Error::InvalidArgument(_)))); // duplicate output at offset 0
        assert!(matches!(ConvPlan::new(&[0], &[0, 0], &[0, 1], 2, 1), Err(Error::InvalidArgument(_))));
        let plan = ConvPlan::new(&[0, 1], &[0, 0], &[0, 1, 2], 2, 1).unwrap();
        assert!(matches!(plan.forward(&[1.0; 3], &[1.0; 2], 1, 1), Err(Error::InvalidArgument(_))));
        assert!(matches!(plan.forward(&[1.0; 2], &[1.0; 3], 1, 1), Err(Error::InvalidArgument(_))));
        assert!(matches!(plan.backward_features(&[1.0; 2], &[1.0; 2], 1, 1), Err(Error::InvalidArgument(_))));
        assert!(matches!(plan.backward_weight(&[1.0; 2], &[1.0; 2], 1, 1), Err(Error::InvalidArgument(_))));
        assert_eq!(plan.forward(&[], &[], 0, 0).unwrap(), Vec::<f32>::new());
        let empty = ConvPlan::new(&[], &[], &[0, 0], 3, 2).unwrap();
        assert_eq!(empty.forward(&[1.0; 6], &[1.0; 4], 2, 2).unwrap(), vec![0.0; 4]);
        assert_eq!(empty.backward_weight(&[1.0; 6], &[1.0; 4], 2, 2).unwrap(), vec![0.0; 4]);
    }

    #[test]
    fn a_plan_from_a_map_equals_the_plan_of_its_copied_pairs() {
        let mut rng = Lcg::new(17);
        for case in [scan_case(3), scan_case(7), strided_case()] {
            let copied = ConvPlan::new(&case.in_idx, &case.out_idx, &case.ptr, case.n_in, case.n_out).unwrap();
            let map = KernelMap { offsets: vec![], in_idx: case.in_idx.clone(), out_idx: case.out_idx.clone(), offset_ptr: case.ptr.clone() };
            let owned = ConvPlan::from_map(map, case.n_in, case.n_out).unwrap();
            let as_rows = |v: &[i32]| v.iter().map(|&i| i as u32).collect::<Vec<u32>>();
            assert_eq!(owned.pairs(), (&as_rows(&case.in_idx)[..], &as_rows(&case.out_idx)[..]));
            assert_eq!(owned.offset_ptr(), case.ptr.iter().map(|&p| p as usize).collect::<Vec<_>>());
            let k = case.ptr.len() - 1;
            let (x, w) = (rand_vec(&mut rng, case.n_in * 8), rand_vec(&mut rng, k * 8 * 16));
            assert_eq!(owned.forward(&x, &w, 8, 16).unwrap(), copied.forward(&x, &w, 8, 16).unwrap());
        }
    }

    #[test]
    fn a_map_that_does_not_fit_its_rows_is_an_error() {
        let map = |i: Vec<i32>, o: Vec<i32>, p: Vec<i64>| KernelMap { offsets: vec![], in_idx: i, out_idx: o, offset_ptr: p };
        assert!(matches!(ConvPlan::from_map(map(vec![0, 2], vec![0, 0], vec![0, 1, 2]), 2, 1), Err(Error::IndexOutOfBounds { index: 2, .. })));
        assert!(matches!(ConvPlan::from_map(map(vec![0, 1], vec![0, -1], vec![0, 1, 2]), 2, 1), Err(Error::IndexOutOfBounds { index: -1, .. })));
        assert!(matches!(ConvPlan::from_map(map(vec![0, 1], vec![0, 0], vec![0, 2]), 2, 1), Err(Error::InvalidArgument(_))));
        assert!(matches!(ConvPlan::from_map(map(vec![0], vec![0, 0], vec![0, 1]), 2, 1), Err(Error::InvalidArgument(_))));
        assert!(matches!(ConvPlan::from_map(map(vec![0], vec![0], vec![0, 2]), 2, 1), Err(Error::InvalidArgument(_))));
    }
}
