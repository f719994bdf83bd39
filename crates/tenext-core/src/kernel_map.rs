//! Kernel maps: for every kernel offset, the (input row, output row) pairs a sparse convolution
//! multiplies by that offset's weight.
//!
//! Semantics (DESIGN.md section 3), with `step = tensor_stride * dilation` and unit kernel offsets
//! `d_k` (odd `k`: `-(k-1)/2 ..= (k-1)/2`, even `k`: `0 ..= k-1`, row `k = (ix*K + iy)*K + iz`):
//! - convolution: output `o` takes input `i` at offset `k` iff `c_in(i) = c_out(o) + step * d_k`
//!   (`tensor_stride` is the input's);
//! - transposed convolution: iff `c_out(o) = c_in(i) + step * d_k` (`tensor_stride` is the
//!   output's, the finer one), which is the down map with inputs and outputs swapped.
//!
//! Algorithm: both coordinate sets are sorted by key, so each `(b, x, y)` column is a contiguous
//! run of ascending z. For each output column the neighbouring input columns are found by a merge
//! over the sorted column list (no hashing), and the z windows by moving pointers, so the work is
//! linear in voxels and pairs rather than one hash probe per voxel and offset. Pairs are gathered
//! per output, then counting-sorted by offset in the caller's output order, which gives the
//! required "grouped by offset, sorted by output row" layout without a comparison sort.

use crate::error::{Error, Result};
use crate::key::{check_coords, pack_all, AXIS_BITS, COORD_MAX};
use crate::parallel;
use crate::sort::argsort;

/// Largest supported kernel size (31³ = 29,791 offsets).
pub const MAX_KERNEL_SIZE: u32 = 31;

/// Parameters of [`kernel_map_with_params`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KernelMapParams {
    /// Kernel size per axis (the kernel is a cube).
    pub kernel_size: u32,
    /// Stride of the finer coordinate set (the input of a convolution, the output of a transposed
    /// one): the unit of the offsets.
    pub tensor_stride: i32,
    /// Dilation of the kernel.
    pub dilation: i32,
    /// Build the map of a transposed convolution.
    pub transposed: bool,
}

impl KernelMapParams {
    /// A submanifold / strided convolution map with unit tensor stride and no dilation.
    pub fn new(kernel_size: u32) -> Self {
        KernelMapParams { kernel_size, tensor_stride: 1, dilation: 1, transposed: false }
    }
}

/// Pairs grouped by kernel offset.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KernelMap {
    /// The unit kernel offsets `d_k`, one row per weight row, in DESIGN order.
    pub offsets: Vec<[i32; 3]>,
    /// Input rows, grouped by offset.
    pub in_idx: Vec<i32>,
    /// Output rows, grouped by offset and ascending within each offset.
    pub out_idx: Vec<i32>,
    /// Pairs of offset `k` are `offset_ptr[k]..offset_ptr[k + 1]`.
    pub offset_ptr: Vec<i64>,
}

impl KernelMap {
    /// Number of (input, output) pairs.
    pub fn len(&self) -> usize {
        self.in_idx.len()
    }
    /// Whether the map has no pairs.
    pub fn is_empty(&self) -> bool {
        self.in_idx.is_empty()
    }
}

/// The unit offsets of a cubic kernel in weight-row order (z fastest).
///
/// ```
/// let o = tenext_core::kernel_offsets(3);
/// assert_eq!((o.len(), o[0], o[1], o[13]), (27, [-1, -1, -1], [-1, -1, 0], [0, 0, 0]));
/// assert_eq!(tenext_core::kernel_offsets(2)[1], [0, 0, 1]);
/// ```
pub fn kernel_offsets(kernel_size: u32) -> Vec<[i32; 3]> {
    let k = kernel_size as i32;
    let lo = if k % 2 == 1 { -(k - 1) / 2 } else { 0 };
    let mut out = Vec::with_capacity((k * k * k).max(0) as usize);
    for x in lo..lo + k {
        for y in lo..lo + k {
            for z in lo..lo + k {
                out.push([x, y, z]);
            }
        }
    }
    out
}

/// How far (in voxels) a kernel reaches from a site.
pub fn kernel_reach(kernel_size: u32, tensor_stride: i32, dilation: i32) -> i64 {
    let k = kernel_size as i64;
    let unit = if k % 2 == 1 { (k - 1) / 2 } else { k - 1 };
    unit * tensor_stride as i64 * dilation as i64
}

/// Kernel map of a convolution with unit tensor stride and dilation.
///
/// ```
/// use tenext_core::kernel_map;
/// let c = [[0, 0, 0, 0], [0, 0, 0, 1], [0, 5, 5, 5]];
/// let m = kernel_map(&c, &c, 3).unwrap();
/// // offset (0,0,-1) (row 12): output 1 reads input 0; offset (0,0,1) (row 14): 0 reads 1.
/// let pairs = |k: usize| (m.offset_ptr[k] as usize..m.offset_ptr[k + 1] as usize)
///     .map(|p| (m.in_idx[p], m.out_idx[p])).collect::<Vec<_>>();
/// assert_eq!(pairs(12), vec![(0, 1)]);
/// assert_eq!(pairs(13), vec![(0, 0), (1, 1), (2, 2)]);
/// assert_eq!(pairs(14), vec![(1, 0)]);
/// assert_eq!(m.len(), 5);
/// ```
pub fn kernel_map(in_coords: &[[i32; 4]], out_coords: &[[i32; 4]], kernel_size: u32) -> Result<KernelMap> {
    kernel_map_with_params(in_coords, out_coords, KernelMapParams::new(kernel_size))
}

/// Kernel map with every parameter (see the module docs for the semantics).
///
/// Errors: a kernel size outside `1..=31`, a tensor stride or dilation below 1, duplicate input
/// coordinates ([`Error::InvalidArgument`]); coordinates whose kernel reach leaves the key range
/// ([`Error::Overflow`]); more than `i32::MAX` rows or pairs ([`Error::TooLarge`]).
///
/// ```
/// use tenext_core::{kernel_map_with_params, KernelMapParams};
/// let fine = [[0, 0, 0, 0], [0, 1, 0, 0], [0, 2, 0, 0]];
/// let coarse = [[0, 0, 0, 0], [0, 2, 0, 0]];
/// let down = kernel_map_with_params(&fine, &coarse, KernelMapParams::new(2)).unwrap();
/// let up = kernel_map_with_params(&coarse, &fine,
///     KernelMapParams { transposed: true, ..KernelMapParams::new(2) }).unwrap();
/// assert_eq!(down.len(), 3);
/// assert_eq!((up.in_idx.clone(), up.out_idx.clone()), (down.out_idx.clone(), down.in_idx.clone()));
/// ```
pub fn kernel_map_with_params(in_coords: &[[i32; 4]], out_coords: &[[i32; 4]], p: KernelMapParams) -> Result<KernelMap> {
    if p.kernel_size == 0 || p.kernel_size > MAX_KERNEL_SIZE {
        return Err(Error::invalid(format!("kernel_size must be in 1..={MAX_KERNEL_SIZE}, got {}", p.kernel_size)));
    }
    if p.tensor_stride < 1 || p.dilation < 1 {
        return Err(Error::invalid(format!(
            "tensor_stride and dilation must be >= 1, got {} and {}",
            p.tensor_stride, p.dilation
        )));
    }
    for (what, len) in [("in_coords", in_coords.len()), ("out_coords", out_coords.len())] {
        if len > i32::MAX as usize {
            return Err(Error::TooLarge(format!("{what} has {len} rows, more than the int32 index limit")));
        }
    }
    let reach = kernel_reach(p.kernel_size, p.tensor_stride, p.dilation);
    if reach > COORD_MAX as i64 {
        return Err(Error::invalid(format!("kernel reach {reach} (kernel, stride and dilation) exceeds {COORD_MAX}")));
    }
    check_coords(out_coords, reach)?;
    check_coords(in_coords, 0)?;

    let offsets = kernel_offsets(p.kernel_size);
    let same_set = std::ptr::eq(in_coords, out_coords);
    let input = SortedSet::new(in_coords);
    if let Some(w) = input.keys.windows(2).find(|w| w[0] == w[1]) {
        return Err(Error::invalid(format!("in_coords has duplicate rows ({:?})", crate::key::unpack_key(w[0]))));
    }
    let output = if same_set { None } else { Some(SortedSet::new(out_coords)) };
    let output = output.as_ref().unwrap_or(&input);

    let sign = if p.transposed { -1 } else { 1 };
    let axis = AxisDeltas::new(p.kernel_size, sign * p.tensor_stride * p.dilation);
    let rows = gather_pairs_per_output(&input, output, &axis);
    let (in_idx, out_idx, offset_ptr) = group_by_offset(&rows, &input.perm, &output.perm, offsets.len())?;
    Ok(KernelMap { offsets, in_idx, out_idx, offset_ptr })
}

/// A coordinate set sorted by key, split into (b, x, y) columns.
struct SortedSet {
    keys: Vec<u64>,
    /// Sorted position -> caller's row.
    perm: Vec<u32>,
    /// Column key (`key >> AXIS_BITS`) of each column, ascending.
    col_keys: Vec<u64>,
    /// Column `c` is sorted positions `col_start[c]..col_start[c + 1]`.
    col_start: Vec<u32>,
}

impl SortedSet {
    fn new(coords: &[[i32; 4]]) -> Self {
        let sorted = argsort(&pack_all(coords));
        let mut col_keys = Vec::new();
        let mut col_start = Vec::new();
        for (j, &k) in sorted.keys.iter().enumerate() {
            let ck = k >> AXIS_BITS;
            if col_keys.last() != Some(&ck) {
                col_keys.push(ck);
                col_start.push(j as u32);
            }
        }
        col_start.push(sorted.keys.len() as u32);
        SortedSet { keys: sorted.keys, perm: sorted.perm, col_keys, col_start }
    }

    #[inline]
    fn z(&self, j: usize) -> i32 {
        ((self.keys[j] & ((1 << AXIS_BITS) - 1)) as i64 - (1i64 << (AXIS_BITS - 1))) as i32
    }
}

/// The coordinate deltas of one axis, ascending, with the kernel index of each.
struct AxisDeltas {
    /// Smallest delta.
    min: i32,
    /// Spacing between consecutive deltas (>= 1).
    step: i32,
    /// Kernel index (ix / iy / iz) of the delta `min + j * step`.
    index: Vec<u32>,
    kernel_size: u32,
}

impl AxisDeltas {
    fn new(kernel_size: u32, signed_step: i32) -> Self {
        let k = kernel_size as i32;
        let lo = if k % 2 == 1 { -(k - 1) / 2 } else { 0 };
        let mut d: Vec<(i32, u32)> = (0..k).map(|i| (signed_step * (lo + i), i as u32)).collect();
        d.sort_unstable();
        AxisDeltas { min: d[0].0, step: signed_step.abs(), index: d.iter().map(|e| e.1).collect(), kernel_size }
    }
    #[inline]
    fn max(&self) -> i32 {
        self.min + self.step * (self.index.len() as i32 - 1)
    }
    /// The kernel index of `delta`, if it is on the grid.
    #[inline]
    fn lookup(&self, delta: i32) -> Option<u32> {
        let rel = delta - self.min;
        if rel < 0 || rel % self.step != 0 {
            return None;
        }
        self.index.get((rel / self.step) as usize).copied()
    }
}

/// Pairs of one block of outputs, in sorted-output order: `row_len[j]` entries per output, each
/// `(offset << 32) | sorted input position`.
struct RowBlock {
    row_len: Vec<u32>,
    entries: Vec<u64>,
}

/// One neighbouring input column of the output column being processed.
struct NeighbourColumn {
    base_k: u32,
    cursor: usize,
    end: usize,
}

fn gather_pairs_per_output(input: &SortedSet, output: &SortedSet, d: &AxisDeltas) -> Vec<RowBlock> {
    let n_cols = output.col_keys.len();
    let chunk = parallel::chunk_len(n_cols, 256);
    let n_tasks = n_cols.div_ceil(chunk);
    let kk = d.kernel_size;
    parallel::map_tasks(n_tasks, |t| {
        let cols = t * chunk..((t + 1) * chunk).min(n_cols);
        let first = output.col_start[cols.start] as usize;
        let last = output.col_start[cols.end] as usize;
        let mut block = RowBlock { row_len: Vec::with_capacity(last - first), entries: Vec::with_capacity((last - first) * 8) };
        let mut neighbours: Vec<NeighbourColumn> = Vec::with_capacity((kk * kk) as usize);
        // One merge pointer per x delta into the input columns: the lower bound of the window
        // only grows as the output column key grows, so each pointer moves forward only.
        let row_of = |ck: u64, dx: i32| (ck as i64 + ((dx as i64) << AXIS_BITS)) as u64;
        let first_ck = output.col_keys[cols.start];
        let mut ptr: Vec<usize> = (0..d.index.len())
            .map(|jx| {
                let lo_key = (row_of(first_ck, d.min + jx as i32 * d.step) as i64 + d.min as i64) as u64;
                input.col_keys.partition_point(|&k| k < lo_key)
            })
            .collect();
        for c in cols {
            let ck = output.col_keys[c];
            neighbours.clear();
            for (jx, &ix) in d.index.iter().enumerate() {
                let dx = d.min + jx as i32 * d.step;
                // Column keys hold (b, x + 2^17, y + 2^17); the reach check keeps x + dx and
                // y + dy inside their fields, so adding never carries into the next field.
                let row = row_of(ck, dx);
                let lo_key = (row as i64 + d.min as i64) as u64;
                let hi_key = (row as i64 + d.max() as i64) as u64;
                let mut ci = ptr[jx];
                while ci < input.col_keys.len() && input.col_keys[ci] < lo_key {
                    ci += 1;
                }
                ptr[jx] = ci;
                while ci < input.col_keys.len() && input.col_keys[ci] <= hi_key {
                    let dy = (input.col_keys[ci] as i64 - row as i64) as i32;
                    if let Some(iy) = d.lookup(dy) {
                        neighbours.push(NeighbourColumn {
                            base_k: (ix * kk + iy) * kk,
                            cursor: input.col_start[ci] as usize,
                            end: input.col_start[ci + 1] as usize,
                        });
                    }
                    ci += 1;
                }
            }
            for j in output.col_start[c] as usize..output.col_start[c + 1] as usize {
                let z = output.z(j);
                let (z_lo, z_hi) = (z + d.min, z + d.max());
                let before = block.entries.len();
                for nb in neighbours.iter_mut() {
                    while nb.cursor < nb.end && input.z(nb.cursor) < z_lo {
                        nb.cursor += 1;
                    }
                    let mut q = nb.cursor;
                    while q < nb.end {
                        let zi = input.z(q);
                        if zi > z_hi {
                            break;
                        }
                        if let Some(iz) = d.lookup(zi - z) {
                            block.entries.push(((nb.base_k + iz) as u64) << 32 | q as u64);
                        }
                        q += 1;
                    }
                }
                block.row_len.push((block.entries.len() - before) as u32);
            }
        }
        block
    })
}

type Grouped = (Vec<i32>, Vec<i32>, Vec<i64>);

/// Counting sort of the per-output pairs by offset, visiting outputs in the caller's row order.
fn group_by_offset(blocks: &[RowBlock], in_perm: &[u32], out_perm: &[u32], n_offsets: usize) -> Result<Grouped> {
    let total: usize = blocks.iter().map(|b| b.entries.len()).sum();
    if total > i32::MAX as usize {
        return Err(Error::TooLarge(format!("the kernel map has {total} pairs, more than the int32 index limit")));
    }
    // Where each output's pairs are, in sorted-output order: (block, start within the block, len).
    let n_out = out_perm.len();
    let mut row_loc: Vec<(u32, u32, u32)> = Vec::with_capacity(n_out);
    for (bi, b) in blocks.iter().enumerate() {
        let mut local = 0u32;
        for &len in &b.row_len {
            row_loc.push((bi as u32, local, len));
            local += len;
        }
    }
    let rows_of = |s: usize| -> &[u64] {
        let (b, lo, len) = row_loc[s];
        &blocks[b as usize].entries[lo as usize..(lo + len) as usize]
    };
    // Sorted position of each caller output row.
    let mut sorted_pos = vec![0u32; n_out];
    for (s, &o) in out_perm.iter().enumerate() {
        sorted_pos[o as usize] = s as u32;
    }

    // Split the caller's outputs into tasks; count each task's pairs per offset.
    let chunk = parallel::chunk_len(n_out, 4096);
    let n_tasks = n_out.div_ceil(chunk).max(1);
    let counts: Vec<Vec<u32>> = parallel::map_tasks(n_tasks, |t| {
        let mut c = vec![0u32; n_offsets];
        for o in t * chunk..((t + 1) * chunk).min(n_out) {
            for &e in rows_of(sorted_pos[o] as usize) {
                c[(e >> 32) as usize] += 1;
            }
        }
        c
    });
    let mut offset_ptr = vec![0i64; n_offsets + 1];
    for k in 0..n_offsets {
        offset_ptr[k + 1] = offset_ptr[k] + counts.iter().map(|c| c[k] as i64).sum::<i64>();
    }

    // Carve the outputs into one disjoint piece per (task, offset) and fill them in parallel.
    let mut in_idx = vec![0i32; total];
    let mut out_idx = vec![0i32; total];
    let mut pieces: Vec<Vec<(&mut [i32], &mut [i32])>> = (0..n_tasks).map(|_| Vec::with_capacity(n_offsets)).collect();
    {
        let (mut rest_in, mut rest_out) = (&mut in_idx[..], &mut out_idx[..]);
        for k in 0..n_offsets {
            for (t, c) in counts.iter().enumerate() {
                let (a, r_in) = std::mem::take(&mut rest_in).split_at_mut(c[k] as usize);
                let (b, r_out) = std::mem::take(&mut rest_out).split_at_mut(c[k] as usize);
                pieces[t].push((a, b));
                rest_in = r_in;
                rest_out = r_out;
            }
        }
    }
    parallel::for_each_owned(pieces, |t, mut mine| {
        let mut fill = vec![0usize; n_offsets];
        for o in t * chunk..((t + 1) * chunk).min(n_out) {
            for &e in rows_of(sorted_pos[o] as usize) {
                let k = (e >> 32) as usize;
                let q = (e & 0xFFFF_FFFF) as usize;
                let (ins, outs) = &mut mine[k];
                ins[fill[k]] = in_perm[q] as i32;
                outs[fill[k]] = o as i32;
                fill[k] += 1;
            }
        }
    });
    Ok((in_idx, out_idx, offset_ptr))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_utils::{lidar_like_voxels, Lcg};
    use proptest::prelude::*;
    use std::collections::BTreeMap;

    /// O(N·K) reference: a BTreeMap over coordinate tuples, one probe per output and offset.
    fn brute(inp: &[[i32; 4]], out: &[[i32; 4]], p: KernelMapParams) -> KernelMap {
        let index: BTreeMap<[i32; 4], usize> = inp.iter().enumerate().map(|(i, c)| (*c, i)).collect();
        let offsets = kernel_offsets(p.kernel_size);
        let sign = if p.transposed { -1 } else { 1 };
        let step = sign * p.tensor_stride * p.dilation;
        let mut m = KernelMap { offsets: offsets.clone(), in_idx: vec![], out_idx: vec![], offset_ptr: vec![0] };
        for d in &offsets {
            for (o, c) in out.iter().enumerate() {
                let probe = [c[0], c[1] + step * d[0], c[2] + step * d[1], c[3] + step * d[2]];
                if let Some(&i) = index.get(&probe) {
                    m.in_idx.push(i as i32);
                    m.out_idx.push(o as i32);
                }
            }
            m.offset_ptr.push(m.in_idx.len() as i64);
        }
        m
    }

    fn random_coords(rng: &mut Lcg, n: usize, span: i32, multiple: i32, batches: u32) -> Vec<[i32; 4]> {
        let mut set = std::collections::BTreeSet::new();
        for _ in 0..n {
            let r = |rng: &mut Lcg| ((rng.next() % (2 * span as u32 + 1)) as i32 - span) * multiple;
            set.insert([(rng.next() % batches) as i32, r(rng), r(rng), r(rng)]);
        }
        let mut v: Vec<_> = set.into_iter().collect();
        for i in (1..v.len()).rev() {
            v.swap(i, rng.next() as usize % (i + 1));
        }
        v
    }

    fn coarsen(c: &[[i32; 4]], s: i32) -> Vec<[i32; 4]> {
        crate::downsample(c, s, 1).unwrap().coords
    }

    #[test]
    fn submanifold_strided_and_transposed_match_brute_force() {
        let mut rng = Lcg::new(5);
        for &k in &[1u32, 2, 3, 5, 7] {
            for &ts in &[1, 2, 4] {
                for &dil in &[1, 2] {
                    for &batches in &[1, 3] {
                        let fine = random_coords(&mut rng, 400, 6, ts, batches);
                        let p = KernelMapParams { kernel_size: k, tensor_stride: ts, dilation: dil, transposed: false };
                        assert_eq!(kernel_map_with_params(&fine, &fine, p).unwrap(), brute(&fine, &fine, p), "sub k{k} ts{ts} d{dil}");
                        let coarse = coarsen(&fine, 2 * ts);
                        assert_eq!(kernel_map_with_params(&fine, &coarse, p).unwrap(), brute(&fine, &coarse, p), "down k{k} ts{ts}");
                        let pt = KernelMapParams { transposed: true, ..p };
                        assert_eq!(kernel_map_with_params(&coarse, &fine, pt).unwrap(), brute(&coarse, &fine, pt), "up k{k} ts{ts}");
                    }
                }
            }
        }
    }

    #[test]
    fn lidar_scale_map_is_identical_at_any_thread_count() {
        let c = lidar_like_voxels(1, 150_000, 0.05);
        assert!(c.len() > 100_000, "{}", c.len());
        crate::set_num_threads(1);
        let one = kernel_map(&c, &c, 3).unwrap();
        crate::set_num_threads(2);
        let two = kernel_map(&c, &c, 3).unwrap();
        crate::set_num_threads(3);
        let three = kernel_map(&c, &c, 3).unwrap();
        assert_eq!(one, two);
        assert_eq!(one, three);
        assert_eq!(one, brute(&c, &c, KernelMapParams::new(3)));
    }

    #[test]
    fn bad_parameters_and_ranges_are_errors() {
        let c = [[0, 0, 0, 0]];
        for k in [0, MAX_KERNEL_SIZE + 1] {
            assert!(matches!(kernel_map(&c, &c, k), Err(Error::InvalidArgument(_))));
        }
        let p = KernelMapParams { tensor_stride: 0, ..KernelMapParams::new(3) };
        assert!(matches!(kernel_map_with_params(&c, &c, p), Err(Error::InvalidArgument(_))));
        let edge = [[0, COORD_MAX, 0, 0]];
        assert!(matches!(kernel_map(&edge, &edge, 3), Err(Error::Overflow { .. })));
        assert!(kernel_map(&edge, &edge, 1).is_ok());
        let dup = [[0, 1, 1, 1], [0, 1, 1, 1]];
        assert!(matches!(kernel_map(&dup, &c, 3), Err(Error::InvalidArgument(_))));
        let empty: [[i32; 4]; 0] = [];
        let m = kernel_map(&empty, &c, 3).unwrap();
        assert_eq!((m.len(), m.offset_ptr.len()), (0, 28));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn any_map_matches_brute_force(seed in 0u64..1_000_000, n in 0usize..300, k in 1u32..6,
                                       ts_pow in 0u32..3, dil in 1i32..3, transposed in any::<bool>()) {
            let mut rng = Lcg::new(seed);
            let ts = 1 << ts_pow;
            let fine = random_coords(&mut rng, n, 5, ts, 2);
            let coarse = coarsen(&fine, 2 * ts);
            let p = KernelMapParams { kernel_size: k, tensor_stride: ts, dilation: dil, transposed };
            let (a, b) = if transposed { (&coarse, &fine) } else { (&fine, &coarse) };
            prop_assert_eq!(kernel_map_with_params(a, b, p).unwrap(), brute(a, b, p));
            let sub = KernelMapParams { transposed: false, ..p };
            prop_assert_eq!(kernel_map_with_params(&fine, &fine, sub).unwrap(), brute(&fine, &fine, sub));
        }
    }
}
