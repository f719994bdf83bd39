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
//! Algorithm: both coordinate sets are sorted by key (no hashing). For a kernel column
//! `(dx, dy)` the inputs of an output key `K` are a contiguous run of the sorted input keys,
//! `K + (dx, dy, z window)`, whose lower end only grows with `K`: up to 3^3 one merge join per
//! kernel column finds every pair (the centre column of a 3^3 submanifold map needs none: a
//! site's neighbour below it is the previous key or absent). Larger kernels walk the `(b, x, y)`
//! columns instead: for each output column a merge over the sorted column list finds the
//! neighbouring input columns and moving pointers the z windows, visiting only columns that
//! exist. Either way the work is linear in voxels and pairs rather than one hash probe per voxel
//! and offset. Pairs are gathered per
//! output, then placed per offset in the caller's output order, which gives the required
//! "grouped by offset, sorted by output row" layout without a comparison sort. An even kernel
//! whose coarse side lies on its own lattice (a stride-2 map on a downsampled set) takes one
//! hash probe per fine site instead (`lattice.rs`).

use crate::error::{Error, Result};
use crate::key::{check_scanned, pack_all, RowScan, AXIS_BITS, COORD_MAX};
use crate::parallel;
use crate::sort::{argsort_coords, FieldRange};

mod lattice;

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

/// A kernel map laid out in the coordinate sets' sorted order, for the fused convolution
/// ([`crate::ConvPlan::from_ordered_map`]): what [`kernel_map_with_params`] finds, before the pairs
/// are placed in the caller's row order.
///
/// When the caller's rows are not in sorted order, placing every offset's pairs in caller order
/// is two fifths of a 7^3 map from shuffled rows, and a convolution over blocks of consecutive caller
/// rows then gathers from all over the input (1.1-1.9x slower than over the same voxels in sorted
/// order, real scan, 8-64 channels). The fused kernels need neither: they gather the features
/// into sorted order once, walk blocks of sorted positions, and write each finished row to its
/// caller row.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OrderedMap {
    /// The unit kernel offsets, as in [`KernelMap::offsets`].
    pub offsets: Vec<[i32; 3]>,
    /// The input position of every pair, grouped by offset: the input's sorted position when
    /// `in_perm` is given, else the caller's input row.
    pub in_pos: Vec<i32>,
    /// The output position of every pair, grouped by offset and ascending within each: the output's
    /// sorted position when `out_perm` is given, else the caller's output row.
    pub out_pos: Vec<i32>,
    /// Pairs of offset `k` are `offset_ptr[k]..offset_ptr[k + 1]` (as in the caller-order map).
    pub offset_ptr: Vec<i64>,
    /// Sorted position -> caller row of the output set; `None` when its rows are already sorted,
    /// or when the map stays in caller order (see [`kernel_map_ordered`]).
    pub out_perm: Option<Vec<u32>>,
    /// Sorted position -> caller row of the input set; `None` when its rows are already sorted or
    /// the map is in caller order.
    pub in_perm: Option<Vec<u32>>,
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
    match search(in_coords, out_coords, p, None)? {
        Found::Caller(map) => Ok(map),
        Found::Ordered(m) => Ok(KernelMap { offsets: m.offsets, in_idx: m.in_pos, out_idx: m.out_pos, offset_ptr: m.offset_ptr }),
    }
}

/// [`kernel_map_with_params`] in the sets' sorted order ([`OrderedMap`]): the same pairs, without
/// placing them in the caller's output order, when the map has at least
/// [`MIN_PAIRS_PER_ROW_SORTED`] pairs per output row; a sparser map is returned in caller order
/// (no permutations), where a fused convolution runs faster. Same arguments and errors.
///
/// ```
/// use tenext_core::{kernel_map, kernel_map_ordered, KernelMapParams};
/// // a 3 x 3 x 3 block of voxels in descending order: 343 pairs at 3^3, 12.7 a row
/// let mut c: Vec<[i32; 4]> = (0..27).map(|i| [0, i / 9, i / 3 % 3, i % 3]).collect();
/// c.reverse();
/// let m = kernel_map_ordered(&c, &c, KernelMapParams::new(3)).unwrap();
/// assert_eq!(m.out_perm.as_ref().unwrap()[0], 26); // sorted position 0 is (0, 0, 0), the last row
/// let k = 13; // the centre offset pairs every position with itself
/// let (lo, hi) = (m.offset_ptr[k] as usize, m.offset_ptr[k + 1] as usize);
/// assert_eq!(m.out_pos[lo..hi], (0..27).collect::<Vec<i32>>()[..]);
/// assert_eq!(m.offset_ptr, kernel_map(&c, &c, 3).unwrap().offset_ptr);
/// // two voxels: 2 pairs a row, kept in caller order
/// assert!(kernel_map_ordered(&c[..2], &c[..2], KernelMapParams::new(3)).unwrap().out_perm.is_none());
/// ```
pub fn kernel_map_ordered(in_coords: &[[i32; 4]], out_coords: &[[i32; 4]], p: KernelMapParams) -> Result<OrderedMap> {
    kernel_map_sorted_from(in_coords, out_coords, p, MIN_PAIRS_PER_ROW_SORTED)
}

/// [`kernel_map_ordered`] with its density threshold (0: sorted order whenever a side's rows
/// are unsorted).
pub(crate) fn kernel_map_sorted_from(in_coords: &[[i32; 4]], out_coords: &[[i32; 4]], p: KernelMapParams, min_pairs_per_row: usize) -> Result<OrderedMap> {
    match search(in_coords, out_coords, p, Some(min_pairs_per_row))? {
        Found::Ordered(m) => Ok(m),
        Found::Caller(map) => {
            Ok(OrderedMap { offsets: map.offsets, in_pos: map.in_idx, out_pos: map.out_idx, offset_ptr: map.offset_ptr, out_perm: None, in_perm: None })
        }
    }
}

/// What [`search`] found: a map already in caller order (the lattice path), or an ordered one.
enum Found {
    Caller(KernelMap),
    Ordered(OrderedMap),
}

/// Pairs per output row from which [`kernel_map_ordered`] keeps a map of unsorted rows in sorted
/// order. Gathering the features into sorted order and writing the rows back costs a fused
/// convolution two passes over its rows, which the neighbours' locality repays only when each row
/// has enough pairs: on the real scan from shuffled rows (forward, 8-64 channels, alternating in
/// one process) the sorted order ran 0.6-1.2x as fast as the caller order at 3^3 (4-8 pairs a
/// row; 0.8-0.9x at 8 and 16 channels after a pause), and 1.1-1.6x as fast at 7^3 (17-38).
pub const MIN_PAIRS_PER_ROW_SORTED: usize = 12;

/// The checks and the search of every kernel map. The pairs are placed in the caller's output
/// order (the [`KernelMap`] layout), unless `sorted_from` is given and the map has at least that
/// many pairs per output row: then they stay in sorted order.
fn search(in_coords: &[[i32; 4]], out_coords: &[[i32; 4]], p: KernelMapParams, sorted_from: Option<usize>) -> Result<Found> {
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
    let same = std::ptr::eq(in_coords, out_coords);
    let out_scan = RowScan::of(out_coords);
    check_scanned(out_coords, &out_scan, reach)?;
    let in_scan = if same { out_scan } else { RowScan::of(in_coords) };
    if !same {
        check_scanned(in_coords, &in_scan, 0)?;
    }

    if let Some(map) = lattice::lattice_map(in_coords, out_coords, p)? {
        return Ok(Found::Caller(map));
    }
    let offsets = kernel_offsets(p.kernel_size);
    let input = SortedSet::new(in_coords, &in_scan);
    if let Some(w) = input.keys.windows(2).find(|w| w[0] == w[1]) {
        return Err(Error::invalid(format!("in_coords has duplicate rows ({:?})", crate::key::unpack_key(w[0]))));
    }
    // The same slice for both sides (a submanifold map) shares one sort.
    let output = (!same).then(|| SortedSet::new(out_coords, &out_scan));
    let output = output.as_ref().unwrap_or(&input);

    let sign = if p.transposed { -1 } else { 1 };
    let axis = AxisDeltas::new(p.kernel_size, sign * p.tensor_stride * p.dilation);
    // A submanifold map of an odd kernel is symmetric: `(i, o)` at offset `d` is `(o, i)` at `-d`,
    // and the centre pairs every site with itself. Only the offsets before the centre are searched.
    let half = same && p.kernel_size % 2 == 1 && !p.transposed;
    // Small kernels: one merge join of the sorted keys per (dx, dy) kernel column. Larger ones:
    // the column search, which visits only the input columns that exist next to each output
    // column, where the merge joins would visit every output once per kernel column (49 at 7^3).
    // Measured on LiDAR sets (0.05 and 0.2 m, alternating binaries, 2 threads): 3^3 maps 10-25%
    // faster by merge joins, 7^3 maps level or slower.
    let lists = if p.kernel_size <= 3 {
        merge_pairs(&input, output, &axis, offsets.len(), half)
    } else {
        let cin = Columns::new(&input.keys);
        let cout = (!std::ptr::eq(&input, output)).then(|| Columns::new(&output.keys));
        gather_pairs(&cin, cout.as_ref().unwrap_or(&cin), &axis, offsets.len(), half)
    };
    let found: usize = lists.iter().flatten().map(Vec::len).sum();
    let n_pairs = if half { 2 * found + output.keys.len() } else { found };
    let caller_order = sorted_from.is_none_or(|m| n_pairs < m * output.keys.len());
    let (in_pos, out_pos, offset_ptr) = assemble(&lists, &input, output, offsets.len(), half, caller_order)?;
    // In caller order the map needs neither permutation; in sorted order a sorted output set
    // needs none either (its sorted positions are its rows).
    let (out_perm, in_perm) = if caller_order { (None, None) } else { (output.perm.clone(), input.perm.clone()) };
    Ok(Found::Ordered(OrderedMap { offsets, in_pos, out_pos, offset_ptr, out_perm, in_perm }))
}

/// The map of a strided convolution whose even kernel equals its stride (TE-NeXt's `k = 2`,
/// stride 2), read off a [`crate::downsample`] result instead of searched.
///
/// With `kernel_size == stride`, the windows do not overlap: input `i` (at `tensor_stride`) pairs
/// with exactly its own coarse site `inverse[i]`, at offset `(c_in(i) - c_out) / tensor_stride`.
/// Pairs are grouped by offset and sorted by output row within each (a stable counting sort by
/// offset: for inputs in ascending key order the outputs already ascend; otherwise each offset is
/// sorted). The result equals [`kernel_map_with_params`] on the same sets.
///
/// Errors: an even `kernel_size` required, `inverse` not of `fine`'s length or pointing outside
/// `coarse`, or a pair that is not a kernel offset (the sets do not come from one downsample).
///
/// ```
/// use tenext_core::{downsample, kernel_map_with_params, strided_map_from_downsample, KernelMapParams};
/// let fine = [[0, 0, 0, 0], [0, 1, 0, 0], [0, 2, 0, 1], [0, -1, 3, 3]];
/// let d = downsample(&fine, 2, 1).unwrap();
/// let m = strided_map_from_downsample(&fine, &d.coords, &d.inverse, 2, 1).unwrap();
/// assert_eq!(m, kernel_map_with_params(&fine, &d.coords, KernelMapParams::new(2)).unwrap());
/// ```
pub fn strided_map_from_downsample(fine: &[[i32; 4]], coarse: &[[i32; 4]], inverse: &[i64], kernel_size: u32, tensor_stride: i32) -> Result<KernelMap> {
    if kernel_size == 0 || kernel_size % 2 == 1 || kernel_size > MAX_KERNEL_SIZE {
        return Err(Error::invalid(format!("kernel_size must be even and at most {MAX_KERNEL_SIZE}, got {kernel_size}")));
    }
    if tensor_stride < 1 {
        return Err(Error::invalid(format!("tensor_stride must be >= 1, got {tensor_stride}")));
    }
    if inverse.len() != fine.len() {
        return Err(Error::invalid(format!("inverse has {} rows, fine has {}", inverse.len(), fine.len())));
    }
    if fine.len() > i32::MAX as usize || coarse.len() > i32::MAX as usize {
        return Err(Error::TooLarge("more than 2^31 rows".into()));
    }
    let k = kernel_size as i64;
    let ts = tensor_stride as i64;
    // Offset row of every input: (dx * K + dy) * K + dz with d = (c_in - c_out) / ts in 0..K.
    // One cheap pass (a few operations per row): sequential.
    let rows: Vec<i64> = fine.iter().zip(inverse).map(|(&c, &o)| {
        if o < 0 || o as usize >= coarse.len() {
            return -1;
        }
        let q = coarse[o as usize];
        if c[0] != q[0] {
            return -2;
        }
        let mut row = 0i64;
        for a in 1..4 {
            let r = c[a] as i64 - q[a] as i64;
            if r < 0 || r % ts != 0 || r / ts >= k {
                return -2;
            }
            row = row * k + r / ts;
        }
        row
    }).collect();
    if let Some(i) = rows.iter().position(|&r| r < 0) {
        let why = if rows[i] == -1 { "points outside coarse" } else { "is not at a kernel offset of its coarse site" };
        return Err(Error::invalid(format!("inverse[{i}] = {} {why}", inverse[i])));
    }
    let n_offsets = (k * k * k) as usize;
    let offset_ptr = counts_to_ptr(rows.iter().map(|&r| r as usize), n_offsets);
    let mut fill: Vec<usize> = offset_ptr[..n_offsets].iter().map(|&v| v as usize).collect();
    let (mut in_idx, mut out_idx) = (vec![0i32; fine.len()], vec![0i32; fine.len()]);
    for (i, &r) in rows.iter().enumerate() {
        let at = &mut fill[r as usize];
        in_idx[*at] = i as i32;
        out_idx[*at] = inverse[i] as i32;
        *at += 1;
    }
    for j in 0..n_offsets {
        let (lo, hi) = (offset_ptr[j] as usize, offset_ptr[j + 1] as usize);
        if out_idx[lo..hi].windows(2).any(|w| w[0] >= w[1]) {
            let mut pairs: Vec<(i32, i32)> = out_idx[lo..hi].iter().copied().zip(in_idx[lo..hi].iter().copied()).collect();
            pairs.sort_unstable();
            if pairs.windows(2).any(|w| w[0].0 == w[1].0) {
                return Err(Error::invalid("two fine rows share a coarse site and an offset (duplicate fine rows)".to_string()));
            }
            for (t, (o, i)) in pairs.into_iter().enumerate() {
                out_idx[lo + t] = o;
                in_idx[lo + t] = i;
            }
        }
    }
    Ok(KernelMap { offsets: kernel_offsets(kernel_size), in_idx, out_idx, offset_ptr })
}

/// The start of every group and the end of the last (`n_groups + 1` values) for items in the groups
/// `groups` names: a counting sort's offsets, as `offset_ptr` holds them.
pub(crate) fn counts_to_ptr(groups: impl Iterator<Item = usize>, n_groups: usize) -> Vec<i64> {
    let mut ptr = vec![0i64; n_groups + 1];
    for g in groups {
        ptr[g + 1] += 1;
    }
    for j in 0..n_groups {
        ptr[j + 1] += ptr[j];
    }
    ptr
}

/// A coordinate set sorted by key.
struct SortedSet {
    /// Sorted position -> caller's row; `None` when the caller's rows are already sorted.
    perm: Option<Vec<u32>>,
    /// The keys in ascending order.
    keys: Vec<u64>,
}

impl SortedSet {
    /// The sorted set of rows with the scan the range check took of them. Sorted input (a
    /// voxelize or downsample result, or a coarser set of the encoder) is not sorted again;
    /// unsorted rows go straight into the sort's words, whose layout the scan's bounds give.
    fn new(coords: &[[i32; 4]], scan: &RowScan) -> Self {
        if scan.ascending {
            return SortedSet { perm: None, keys: pack_all(coords) };
        }
        let s = argsort_coords(coords, &FieldRange::of_coords(scan.lo, scan.hi));
        SortedSet { perm: Some(s.perm), keys: s.keys }
    }
}

/// A sorted set split into (b, x, y) columns, for the column search ([`gather_pairs`]).
struct Columns {
    /// Column key (`key >> AXIS_BITS`) of each column, ascending.
    col_keys: Vec<u64>,
    /// Column `c` is sorted positions `col_start[c]..col_start[c + 1]`.
    col_start: Vec<u32>,
    /// z of each sorted position (precomputed: the inner loops read it for every candidate).
    z: Vec<i32>,
}

impl Columns {
    fn new(keys: &[u64]) -> Self {
        let mut col_keys = Vec::new();
        let mut col_start = Vec::new();
        let mut prev = u64::MAX;
        for (j, &k) in keys.iter().enumerate() {
            let ck = k >> AXIS_BITS;
            if ck != prev {
                col_keys.push(ck);
                col_start.push(j as u32);
                prev = ck;
            }
        }
        col_start.push(keys.len() as u32);
        let z = parallel::map_chunks(keys, |&k| ((k & ((1 << AXIS_BITS) - 1)) as i64 - (1i64 << (AXIS_BITS - 1))) as i32);
        Columns { col_keys, col_start, z }
    }
}

/// The coordinate deltas of one axis, ascending, with the kernel index of each.
struct AxisDeltas {
    /// Smallest and largest delta.
    min: i32,
    max: i32,
    /// `index[delta - min]`: the kernel index (ix / iy / iz) of a delta, `u32::MAX` off the grid.
    index: Vec<u32>,
    kernel_size: u32,
    /// A step of +1 or -1: every delta from `min` to `max` is on the grid, and its kernel index
    /// is `(delta - min)` (step +1) or `(max - delta)` (step -1), see [`AxisDeltas::unit_index`].
    unit: bool,
    /// `(base, sign)` of [`AxisDeltas::unit_index`]: `(min, 1)` or `(max, -1)`.
    unit_base_sign: (i32, i32),
}

impl AxisDeltas {
    fn new(kernel_size: u32, signed_step: i32) -> Self {
        let k = kernel_size as i32;
        let lo = if k % 2 == 1 { -(k - 1) / 2 } else { 0 };
        let deltas: Vec<i32> = (0..k).map(|i| signed_step * (lo + i)).collect();
        let (min, max) = (*deltas.iter().min().expect("k >= 1"), *deltas.iter().max().expect("k >= 1"));
        // The table spans at most 2 * COORD_MAX + 1 entries (the reach check), 1 MiB for the
        // largest legal reach, and 2k + 1 entries for the usual unit step.
        let mut index = vec![u32::MAX; (max - min) as usize + 1];
        for (i, &d) in deltas.iter().enumerate() {
            index[(d - min) as usize] = i as u32;
        }
        let unit = signed_step.abs() == 1;
        let unit_base_sign = if signed_step > 0 { (min, 1) } else { (max, -1) };
        AxisDeltas { min, max, index, kernel_size, unit, unit_base_sign }
    }
    /// The kernel index of `delta` within `min..=max` when the step is a unit (arithmetic, no
    /// table and no test).
    #[inline(always)]
    fn unit_index(&self, delta: i32) -> u32 {
        ((delta - self.unit_base_sign.0) * self.unit_base_sign.1) as u32
    }
    /// The kernel index of `delta`, if it is one of the deltas.
    #[inline]
    fn lookup(&self, delta: i32) -> Option<u32> {
        self.index.get(delta.wrapping_sub(self.min) as u32 as usize).copied().filter(|&i| i != u32::MAX)
    }
}

/// Pairs of one task (a range of output columns) per kernel offset, each
/// `sorted output position << 32 | sorted input position`, ascending.
type OffsetLists = Vec<Vec<u64>>;

/// Finds every pair by walking the output columns in sorted order: one merge pointer per x
/// delta into the input columns finds the neighbouring columns (the window's lower bound only
/// grows with the output column key), and a two-pointer merge of z values pairs an output column
/// with each neighbour column. For one offset, pairs come out in ascending output order.
///
/// With `half` (a submanifold map of an odd kernel with a positive step), only the offsets before
/// the centre (`dx < 0`, or `dx = 0` and `dy < 0`, or `dx = dy = 0` and `dz < 0`) are searched;
/// [`assemble`] mirrors them and adds the centre.
fn gather_pairs(input: &Columns, output: &Columns, d: &AxisDeltas, n_offsets: usize, half: bool) -> Vec<OffsetLists> {
    let n_cols = output.col_keys.len();
    let chunk = parallel::chunk_len(n_cols, 256);
    let kk = d.kernel_size;
    let row_of = |ck: u64, dx: i32| (ck as i64 + ((dx as i64) << AXIS_BITS)) as u64;
    let x_deltas: Vec<(i32, u32)> =
        (d.min..=d.max).filter_map(|dx| Some((dx, d.lookup(dx)?))).filter(|&(dx, _)| !half || dx <= 0).collect();
    // The largest y delta searched next to the same x, and the largest z delta within the same
    // column: the full window, or (half) only the deltas below zero.
    let (y_max_same_x, z_max_same_col) = if half { (0, -1) } else { (d.max, d.max) };
    let n_lists = if half { n_offsets / 2 } else { n_offsets };
    parallel::map_tasks(n_cols.div_ceil(chunk), |t| {
        let cols = t * chunk..((t + 1) * chunk).min(n_cols);
        let rows = (output.col_start[cols.end] - output.col_start[cols.start]) as usize;
        let mut lists: OffsetLists = (0..n_lists).map(|_| Vec::with_capacity(list_capacity(rows, kk))).collect();
        let first_ck = output.col_keys[cols.start];
        let mut ptr: Vec<usize> = x_deltas
            .iter()
            .map(|&(dx, _)| {
                let lo_key = (row_of(first_ck, dx) as i64 + d.min as i64) as u64;
                input.col_keys.partition_point(|&k| k < lo_key)
            })
            .collect();
        for c in cols {
            let ck = output.col_keys[c];
            let o_lo = output.col_start[c] as usize;
            let out_z = &output.z[o_lo..output.col_start[c + 1] as usize];
            for (&(dx, ix), ptr) in x_deltas.iter().zip(ptr.iter_mut()) {
                // Column keys hold (b, x + 2^17, y + 2^17); the reach check keeps x + dx and
                // y + dy inside their fields, so adding never carries into the next field.
                let row = row_of(ck, dx);
                let lo_key = (row as i64 + d.min as i64) as u64;
                let y_max = if dx == 0 { y_max_same_x } else { d.max };
                let hi_key = (row as i64 + y_max as i64) as u64;
                let mut ci = *ptr;
                while ci < input.col_keys.len() && input.col_keys[ci] < lo_key {
                    ci += 1;
                }
                *ptr = ci;
                while ci < input.col_keys.len() && input.col_keys[ci] <= hi_key {
                    let dy = (input.col_keys[ci] as i64 - row as i64) as i32;
                    if let Some(iy) = d.lookup(dy) {
                        let i_lo = input.col_start[ci] as usize;
                        let in_z = &input.z[i_lo..input.col_start[ci + 1] as usize];
                        let first = ((ix * kk + iy) * kk) as usize;
                        let z_max = if dx == 0 && dy == 0 { z_max_same_col } else { d.max };
                        let lists = &mut lists[first..(first + kk as usize).min(n_lists)];
                        if d.unit {
                            merge_column::<true>(out_z, o_lo, in_z, i_lo, d, z_max, lists);
                        } else {
                            merge_column::<false>(out_z, o_lo, in_z, i_lo, d, z_max, lists);
                        }
                    }
                    ci += 1;
                }
            }
        }
        lists
    })
}

/// First capacity of one offset's pair list for `rows` outputs of a `k^3` kernel: a scanned
/// surface gives each site about `k^2` neighbours (a LiDAR scan at 0.2 m: 7.5 of 27 and 38 of
/// 343), so about `rows / k` pairs per offset; guessing `2 rows` in all made most lists grow
/// twice.
fn list_capacity(rows: usize, k: u32) -> usize {
    rows / k as usize + 16
}

/// Finds every pair by one merge join of the sorted keys per `(dx, dy)` kernel column: for an
/// output key `K`, the inputs of that column are the keys in `[K + off + d.min, K + off + d.max]`
/// with `off = dx << 2F | dy << F` (`F = AXIS_BITS`), a contiguous run of the sorted input keys
/// (the reach check keeps every field from carrying), whose lower end only grows with `K`.
fn merge_pairs(input: &SortedSet, output: &SortedSet, d: &AxisDeltas, n_offsets: usize, half: bool) -> Vec<OffsetLists> {
    let n_out = output.keys.len();
    let kk = d.kernel_size;
    let deltas: Vec<(i32, u32)> = (d.min..=d.max).filter_map(|v| Some((v, d.lookup(v)?))).collect();
    // (offset of the column, first weight row, largest z delta) of every searched kernel column
    let mut combos: Vec<(i64, usize, i32)> = Vec::new();
    for &(dx, ix) in &deltas {
        for &(dy, iy) in &deltas {
            let before_centre = dx < 0 || (dx == 0 && dy < 0);
            let centre_col = dx == 0 && dy == 0;
            if half && !before_centre && !centre_col {
                continue;
            }
            let z_max = if half && centre_col { -1 } else { d.max };
            combos.push((((dx as i64) << (2 * AXIS_BITS)) + ((dy as i64) << AXIS_BITS), ((ix * kk + iy) * kk) as usize, z_max));
        }
    }
    let n_lists = if half { n_offsets / 2 } else { n_offsets };
    let chunk = parallel::chunk_len(n_out, 1024);
    let ik = &input.keys;
    // the input keys followed by `PAD` sentinels, for the branch-free join's fixed-width reads
    let padded: Vec<u64> = if d.unit { ik.iter().copied().chain([u64::MAX; PAD]).collect() } else { Vec::new() };
    parallel::map_tasks(n_out.div_ceil(chunk), |t| {
        let outs = &output.keys[t * chunk..((t + 1) * chunk).min(n_out)];
        let base = t * chunk;
        let guess = list_capacity(outs.len(), kk);
        let mut lists: OffsetLists = (0..n_lists).map(|_| Vec::with_capacity(guess)).collect();
        for &(off, first, z_max) in &combos {
            let lists = &mut lists[first..(first + kk as usize).min(n_lists)];
            if d.unit && half && off == 0 && z_max == d.min {
                // the centre column of a 3^3 map, dz = -1 only (a set's own column)
                join_previous(ik, outs, base, d.min, &mut lists[d.unit_index(d.min) as usize]);
            } else if d.unit {
                match z_max - d.min {
                    ..0 => {} // (a 1^3 submanifold map: nothing but the centre)
                    0 => join_unit::<0>(&padded, ik.len(), outs, base, off, d, lists),
                    1 => join_unit::<1>(&padded, ik.len(), outs, base, off, d, lists),
                    _ => join_unit::<2>(&padded, ik.len(), outs, base, off, d, lists),
                }
            } else {
                join_column(ik, outs, base, off, z_max, d, lists);
            }
        }
        lists
    })
}

/// The centre column's one searched offset of a 3^3 submanifold map with a unit step (`dz =
/// z_delta = -1`, the only z delta before the centre), without a merge join: inputs and outputs
/// are the same sorted distinct keys, so the key `K - 1` of the output at sorted position `j` can
/// only be the key just before it, at `j - 1`. One of the five joins per output fewer: 0.91-0.97x
/// the time of a 3^3 map (real scan, 0.05 and 0.2 m, sorted and shuffled rows, one and two threads,
/// paired in one process; 5% fewer instructions).
#[inline(always)]
fn join_previous(keys: &[u64], outs: &[u64], base: usize, z_delta: i32, list: &mut Vec<u64>) {
    debug_assert_eq!(z_delta, -1, "only the unit step's dz = -1 has its partner at the previous position");
    const BLOCK: usize = 256;
    let mut buf = [0u64; BLOCK];
    for (b, block) in outs.chunks(BLOCK).enumerate() {
        let mut count = 0;
        for (a, &k) in block.iter().enumerate() {
            let j = base + b * BLOCK + a;
            let prev = if j > 0 { keys[j - 1] } else { k };
            buf[count] = ((j as u64) << 32) | (j as u64).wrapping_sub(1);
            count += (prev == (k as i64 + z_delta as i64) as u64) as usize;
        }
        list.extend_from_slice(&buf[..count]);
    }
}

/// Sentinel keys after the input keys of [`join_unit`] (it reads four keys from a pointer).
const PAD: usize = 4;

/// [`join_column`] for a unit step (a window of `SPAN + 1 <= 3` consecutive z values) without
/// a data-dependent branch: `ik` is the `n_in` sorted input keys followed by [`PAD`] sentinels
/// (`u64::MAX`), and the pairs go to `lists[iz]`.
///
/// The merge pointer advances by counting how many of the next four keys lie below the window
/// `[lo, lo + SPAN]` (they are sorted, so that count is the advance unless all four do). The
/// keys are distinct and none from the pointer on lies below `lo`, so only the three keys from
/// the pointer can fall in the window, and each that does sets bit `key - lo` of a mask of the
/// window's present values; the input of value `lo + j` then lies at the pointer plus the number
/// of present values below it. Each output writes its candidate pair into every list's buffer
/// and advances that list's count by the mask bit, so nothing branches on the data: the branchy
/// join ([`join_column`]) mispredicted most of its window tests (a scan's neighbours are present
/// or absent almost at random). Measured on a real KITTI scan at 0.2 m (3^3, paired in one
/// process): the search 1.78 -> 1.29 ms at 1 thread, the whole map 0.83-0.95x the time.
///
/// A sentinel can only fall into a window that reaches the largest key, `u64::MAX` (batch 1023
/// at the top of every axis), so the index test that tells it from a real key runs only in a
/// join whose last (largest) window reaches that far.
#[inline(always)]
fn join_unit<const SPAN: usize>(ik: &[u64], n_in: usize, outs: &[u64], base: usize, off: i64, d: &AxisDeltas, lists: &mut [Vec<u64>]) {
    let Some(&k_last) = outs.last() else { return };
    if (k_last as i64 + off + d.min as i64) as u64 >= u64::MAX - SPAN as u64 {
        join_unit_from::<SPAN, true>(ik, n_in, outs, base, off, d, lists)
    } else {
        join_unit_from::<SPAN, false>(ik, n_in, outs, base, off, d, lists)
    }
}

/// [`join_unit`]'s join; `END`: a window may reach `u64::MAX`, where the sentinels are.
#[inline(always)]
fn join_unit_from<const SPAN: usize, const END: bool>(ik: &[u64], n_in: usize, outs: &[u64], base: usize, off: i64, d: &AxisDeltas, lists: &mut [Vec<u64>]) {
    const BLOCK: usize = 256;
    let Some(&k0) = outs.first() else { return };
    let list_of: [usize; 3] = [0, 1, 2].map(|j: i32| d.unit_index(d.min + j) as usize);
    let lo_off = off + d.min as i64;
    let mut p = ik[..n_in].partition_point(|&v| v < (k0 as i64 + lo_off) as u64);
    let mut buf = [[0u64; BLOCK]; 3];
    for (b, block) in outs.chunks(BLOCK).enumerate() {
        let mut count = [0usize; 3];
        for (a, &k) in block.iter().enumerate() {
            let lo = (k as i64 + lo_off) as u64;
            loop {
                let adv = (ik[p] < lo) as usize + (ik[p + 1] < lo) as usize + (ik[p + 2] < lo) as usize + (ik[p + 3] < lo) as usize;
                p += adv;
                if adv < PAD {
                    break;
                }
            }
            // bit j: window value lo + j is present (a sentinel past the inputs is not; only a
            // window reaching u64::MAX, `END`, needs the index test: a real key of u64::MAX is
            // possible at batch 1023)
            let bit = |t: usize| {
                let dist = ik[p + t].wrapping_sub(lo);
                (((dist <= SPAN as u64) & (!END || p + t < n_in)) as u32) << (dist & 3)
            };
            let present = bit(0) | bit(1) | bit(2);
            let s = ((base + b * BLOCK + a) as u64) << 32;
            for j in 0..=SPAN {
                let q = p + (present & ((1 << j) - 1)).count_ones() as usize;
                buf[j][count[j] % BLOCK] = s | q as u64;
                count[j] += ((present >> j) & 1) as usize;
            }
        }
        for j in 0..=SPAN {
            lists[list_of[j]].extend_from_slice(&buf[j][..count[j]]);
        }
    }
}

/// The pairs of one kernel column (key offset `off`, z deltas up to `z_max`) for the sorted
/// output keys `outs` (sorted positions from `base`), pushed to `lists[iz]`: one merge join with
/// the sorted input keys `ik`, for a step that is not a unit one (see [`join_unit`]).
#[inline(always)]
fn join_column(ik: &[u64], outs: &[u64], base: usize, off: i64, z_max: i32, d: &AxisDeltas, lists: &mut [Vec<u64>]) {
    let Some(&k0) = outs.first() else { return };
    let lo_of = |k: u64| (k as i64 + off + d.min as i64) as u64;
    let mut p = ik.partition_point(|&v| v < lo_of(k0));
    for (a, &k) in outs.iter().enumerate() {
        let centre = (k as i64 + off) as u64;
        let lo = lo_of(k);
        while p < ik.len() && ik[p] < lo {
            p += 1;
        }
        let hi = (centre as i64 + z_max as i64) as u64;
        let s = ((base + a) as u64) << 32;
        // an index loop: `iter().skip(p)` cost a third more instructions here
        let mut q = p;
        while q < ik.len() && ik[q] <= hi {
            let dz = (ik[q] as i64 - centre as i64) as i32;
            if let Some(iz) = d.lookup(dz) {
                lists[iz as usize].push(s | q as u64);
            }
            q += 1;
        }
    }
}

/// Pairs of one output column (z values `out_z` from sorted position `o_lo`) with one input
/// column, for z deltas up to `z_max`, pushed to `lists[iz]`. `UNIT` (a step of +1 or -1, see
/// [`AxisDeltas::unit`]): every delta in the window is on the grid and its index is arithmetic,
/// no table lookup and no test per candidate.
#[inline(always)]
fn merge_column<const UNIT: bool>(out_z: &[i32], o_lo: usize, in_z: &[i32], i_lo: usize, d: &AxisDeltas, z_max: i32, lists: &mut [Vec<u64>]) {
    if let [z] = *out_z {
        // One output site, as in 77% of the columns of a LiDAR scan at 0.2 m (85% at 0.05 m):
        // one pass over the input column, without the two merge pointers (3-5% off a 7^3 map).
        let s = (o_lo as u64) << 32;
        for (q, &zi) in in_z.iter().enumerate() {
            let dz = zi - z;
            if dz > z_max {
                break; // sorted: a tall column (a trunk, a wall) is not read past the window
            }
            if dz >= d.min {
                let iz = if UNIT { Some(d.unit_index(dz)) } else { d.lookup(dz) };
                if let Some(iz) = iz {
                    lists[iz as usize].push(s | (i_lo + q) as u64);
                }
            }
        }
        return;
    }
    let mut lo = 0;
    for (a, &z) in out_z.iter().enumerate() {
        while lo < in_z.len() && in_z[lo] < z + d.min {
            lo += 1;
        }
        let s = ((o_lo + a) as u64) << 32;
        let z_hi = z + z_max;
        let mut q = lo;
        while q < in_z.len() && in_z[q] <= z_hi {
            let iz = if UNIT { Some(d.unit_index(in_z[q] - z)) } else { d.lookup(in_z[q] - z) };
            if let Some(iz) = iz {
                lists[iz as usize].push(s | (i_lo + q) as u64);
            }
            q += 1;
        }
    }
}

type Grouped = (Vec<i32>, Vec<i32>, Vec<i64>);

/// Concatenates the tasks' lists per offset into the caller's rows. With the output rows
/// already sorted, a list in sorted-output order is in caller order; otherwise each offset's
/// pairs are radix-sorted by caller output row (distinct within one offset). Offsets are split
/// into tasks of about equal pair counts, each writing its own disjoint piece of the result.
///
/// With `half`, `lists` hold only the offsets before the centre: the centre is every site with
/// itself, and offset `K - 1 - k` is offset `k` with inputs and outputs swapped. Within one offset
/// both sides of a pair rise together (adding a fixed delta keeps the key order), so a swapped
/// list is still in ascending output order.
fn assemble(lists: &[OffsetLists], input: &SortedSet, output: &SortedSet, n_offsets: usize, half: bool, caller_order: bool) -> Result<Grouped> {
    let centre = n_offsets / 2;
    let n_sites = output.keys.len();
    // Where the pairs of offset k come from: (list index, swapped), or None for the centre.
    let source = |k: usize| -> Option<(usize, bool)> {
        match (half, k.cmp(&centre)) {
            (false, _) | (true, std::cmp::Ordering::Less) => Some((k, false)),
            (true, std::cmp::Ordering::Equal) => None,
            (true, std::cmp::Ordering::Greater) => Some((n_offsets - 1 - k, true)),
        }
    };
    let len_of = |k: usize| source(k).map_or(n_sites, |(l, _)| lists.iter().map(|t| t[l].len()).sum::<usize>());
    let mut offset_ptr = vec![0i64; n_offsets + 1];
    for k in 0..n_offsets {
        offset_ptr[k + 1] = offset_ptr[k] + len_of(k) as i64;
    }
    let total = offset_ptr[n_offsets] as usize;
    if total > i32::MAX as usize {
        return Err(Error::TooLarge(format!("the kernel map has {total} pairs, more than the int32 index limit")));
    }
    let n_tasks = (parallel::num_threads() * 4).min(n_offsets);
    // Task t takes the offsets whose pairs start in [t * total / n_tasks, (t + 1) * total / n_tasks).
    let mut bounds: Vec<usize> = (0..n_tasks).map(|t| offset_ptr.partition_point(|&p| (p as usize) < t * total / n_tasks)).collect();
    bounds.push(n_offsets);
    bounds.dedup();
    let lens: Vec<usize> = bounds.windows(2).map(|w| (offset_ptr[w[1]] - offset_ptr[w[0]]) as usize).collect();
    // caller order maps positions to rows and places pairs by caller output row; sorted order
    // writes the positions as they are
    let (in_perm, out_perm) = if caller_order { (input.perm.as_deref(), output.perm.as_deref()) } else { (None, None) };
    let task = |t: usize, ins: &mut [i32], outs: &mut [i32]| {
        let mut scratch = PairScratch::default();
        let mut at = 0;
        for k in bounds[t]..bounds[t + 1] {
            let n = len_of(k);
            let (ins, outs) = (&mut ins[at..at + n], &mut outs[at..at + n]);
            at += n;
            match source(k) {
                None => write_centre(in_perm, out_perm, ins, outs),
                Some((l, false)) => write_pairs::<false>(lists, l, in_perm, out_perm, ins, outs, &mut scratch),
                Some((l, true)) => write_pairs::<true>(lists, l, in_perm, out_perm, ins, outs, &mut scratch),
            }
        }
    };
    // each task zeroes its own pieces just before writing them, instead of one pass over both
    // outputs first (up to 2 x 4.8 MB for a 7^3 map at 0.2 m)
    let (in_idx, out_idx) = parallel::zeroed_pieces2(&lens, &lens, task);
    Ok((in_idx, out_idx, offset_ptr))
}

/// Scratch of [`write_pairs`] when the caller's output rows are not in sorted order: one bit per
/// caller output row (the rows one offset pairs), and each paired row's input row.
#[derive(Default)]
struct PairScratch {
    bits: Vec<u64>,
    input_of: Vec<i32>,
}

/// The (sorted output position, sorted input position) of a gathered pair; `SWAP` reads a mirrored
/// list, whose words hold (input, output).
#[inline(always)]
fn split_pair<const SWAP: bool>(w: u64) -> (usize, usize) {
    let (hi, lo) = ((w >> 32) as usize, (w & 0xFFFF_FFFF) as usize);
    if SWAP {
        (lo, hi)
    } else {
        (hi, lo)
    }
}

/// Row `pos` of a set through its permutation (`None`: the identity).
#[inline]
fn row_of(perm: Option<&[u32]>, pos: usize) -> i32 {
    perm.map_or(pos, |p| p[pos] as usize) as i32
}

/// The centre offset of a submanifold map: every site with itself, in caller order when the
/// output's permutation `out_perm` is given, else in position order (inputs through `in_perm`).
fn write_centre(in_perm: Option<&[u32]>, out_perm: Option<&[u32]>, ins: &mut [i32], outs: &mut [i32]) {
    match out_perm {
        // caller rows in order: row r pairs with itself
        Some(_) => {
            for (r, (i, o)) in ins.iter_mut().zip(outs.iter_mut()).enumerate() {
                (*i, *o) = (r as i32, r as i32);
            }
        }
        None => {
            for (j, (i, o)) in ins.iter_mut().zip(outs.iter_mut()).enumerate() {
                (*i, *o) = (row_of(in_perm, j), j as i32);
            }
        }
    }
}

/// Writes list `l` of every task (pairs of one offset, ascending output position across the
/// tasks) as caller rows in ascending caller output row, given the output's permutation
/// `out_perm`; without it, as (input, output position) in the lists' order. Input positions go
/// through `in_perm` when given.
///
/// An offset pairs each output at most once, so with the caller's rows not in sorted order one
/// pass marks every paired caller row in a bit set and notes its input row, and a pass over the
/// set bits in ascending order writes the pairs out. Two passes, where sorting by caller row took
/// two radix passes and ranking each pair by counting the bits below it took three.
fn write_pairs<const SWAP: bool>(
    lists: &[OffsetLists],
    l: usize,
    in_perm: Option<&[u32]>,
    out_perm: Option<&[u32]>,
    ins: &mut [i32],
    outs: &mut [i32],
    scratch: &mut PairScratch,
) {
    let Some(perm) = out_perm else {
        let mut at = 0;
        for list in lists.iter().map(|t| &t[l]) {
            for (&w, (i, o)) in list.iter().zip(ins[at..].iter_mut().zip(outs[at..].iter_mut())) {
                let (so, si) = split_pair::<SWAP>(w);
                (*i, *o) = (row_of(in_perm, si), so as i32);
            }
            at += list.len();
        }
        return;
    };
    let PairScratch { bits, input_of } = scratch;
    bits.clear();
    bits.resize(perm.len().div_ceil(64), 0);
    input_of.resize(perm.len(), 0);
    for list in lists.iter().map(|t| &t[l]) {
        for &w in list {
            let (so, si) = split_pair::<SWAP>(w);
            let r = perm[so] as usize;
            bits[r >> 6] |= 1 << (r & 63);
            input_of[r] = row_of(in_perm, si);
        }
    }
    let mut pairs = ins.iter_mut().zip(outs.iter_mut());
    for (wi, &word) in bits.iter().enumerate() {
        let mut word = word;
        while word != 0 {
            let r = (wi << 6) | word.trailing_zeros() as usize;
            word &= word - 1;
            if let Some((i, o)) = pairs.next() {
                (*i, *o) = (input_of[r], r as i32);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::key::{BATCH_MAX, COORD_MAX, COORD_MIN};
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

    /// The caller-order map of an ordered one: positions through the permutations, each offset's
    /// pairs sorted by caller output row.
    fn to_caller(m: &OrderedMap) -> KernelMap {
        let mut out = KernelMap { offsets: m.offsets.clone(), in_idx: vec![], out_idx: vec![], offset_ptr: m.offset_ptr.clone() };
        for k in 0..m.offsets.len() {
            let (lo, hi) = (m.offset_ptr[k] as usize, m.offset_ptr[k + 1] as usize);
            let row = |perm: &Option<Vec<u32>>, pos: i32| perm.as_ref().map_or(pos, |perm| perm[pos as usize] as i32);
            let mut pairs: Vec<(i32, i32)> = (lo..hi).map(|p| (row(&m.out_perm, m.out_pos[p]), row(&m.in_perm, m.in_pos[p]))).collect();
            pairs.sort_unstable();
            out.out_idx.extend(pairs.iter().map(|p| p.0));
            out.in_idx.extend(pairs.iter().map(|p| p.1));
        }
        out
    }

    #[test]
    fn an_ordered_map_is_the_caller_map_in_sorted_order() {
        let mut rng = Lcg::new(8);
        for &k in &[1u32, 2, 3, 5, 7] {
            for &(ts, dil) in &[(1, 1), (2, 1), (1, 2)] {
                let fine = random_coords(&mut rng, 500, 6, ts, 2);
                let coarse = coarsen(&fine, 2 * ts);
                let p = KernelMapParams { kernel_size: k, tensor_stride: ts, dilation: dil, transposed: false };
                let pt = KernelMapParams { transposed: true, ..p };
                for (a, b, q, what) in [(&fine, &fine, p, "sub"), (&fine, &coarse, p, "down"), (&coarse, &fine, pt, "up")] {
                    let m = kernel_map_sorted_from(a, b, q, 0).unwrap();
                    assert_eq!(to_caller(&m), kernel_map_with_params(a, b, q).unwrap(), "{what} k{k} ts{ts} d{dil}");
                    // the public call: sorted order exactly for the dense maps
                    let public = kernel_map_ordered(a, b, q).unwrap();
                    let dense = public.in_pos.len() >= MIN_PAIRS_PER_ROW_SORTED * b.len();
                    assert_eq!(public.out_perm.is_some(), dense && m.out_perm.is_some(), "{what} k{k}: sorted order only when dense");
                    assert_eq!(to_caller(&public), to_caller(&m), "{what} k{k}");
                    // within each offset the output positions ascend (the fused kernels' blocks need
                    // it), and so do the input positions (the by-input layout then needs no sort)
                    for w in m.offset_ptr.windows(2) {
                        let (lo, hi) = (w[0] as usize, w[1] as usize);
                        assert!(m.out_pos[lo..hi].windows(2).all(|v| v[0] < v[1]), "{what} k{k}: output positions ascend");
                        if m.out_perm.is_some() {
                            assert!(m.in_pos[lo..hi].windows(2).all(|v| v[0] < v[1]), "{what} k{k}: input positions ascend");
                        }
                    }
                    if let Some(perm) = &m.in_perm {
                        let rows: Vec<[i32; 4]> = perm.iter().map(|&r| a[r as usize]).collect();
                        assert!(rows.windows(2).all(|v| v[0] < v[1]), "{what} k{k}: in_perm lists the input rows in sorted order");
                    }
                    if let Some(perm) = &m.out_perm {
                        let rows: Vec<[i32; 4]> = perm.iter().map(|&r| b[r as usize]).collect();
                        assert!(rows.windows(2).all(|v| v[0] < v[1]), "{what} k{k}: out_perm lists the output rows in sorted order");
                    }
                }
            }
        }
    }

    #[test]
    fn a_site_and_the_one_below_it_pair_from_the_first_sorted_position_on() {
        // The centre column of a 3^3 map pairs each site with the site just below it, found at the
        // previous sorted position (`join_previous`): sets whose first sorted sites are z
        // neighbours, one of them only two sites, and a column crossing a thread task's boundary.
        let mut sets: Vec<Vec<[i32; 4]>> = vec![vec![[0, 0, 0, 0], [0, 0, 0, 1]], vec![[0, 0, 0, 1], [0, 0, 0, 0], [0, 0, 0, 2], [0, 0, 0, 4]]];
        sets.push((0..5000).map(|i| [0, i / 7, 0, i % 7 - 3]).rev().collect());
        sets.push((0..300).map(|i| [i % 2, 0, i / 50, i % 50]).collect());
        for c in &sets {
            for threads in [1, 2] {
                crate::set_num_threads(threads);
                let p = KernelMapParams::new(3);
                assert_eq!(kernel_map_with_params(c, c, p).unwrap(), brute(c, c, p), "{} sites, {threads} threads", c.len());
            }
        }
    }

    #[test]
    fn windows_that_reach_the_largest_key_see_no_sentinel() {
        // batch 1023 at the top of every axis: the key u64::MAX, which the merge join's sentinels
        // also hold; an output whose windows reach it, with and without an input there
        let (b, m) = (BATCH_MAX, COORD_MAX);
        let out = [[b, m - 1, m - 1, m - 1], [b, m - 1, m - 1, m - 2]];
        let ins = [vec![[b, m - 1, m - 1, m - 1], [b, m, m, m - 1]], vec![[b, m, m, m], [b, m, m, m - 2], [b, m - 1, m, m]]];
        for inp in &ins {
            for k in [2, 3] {
                let p = KernelMapParams::new(k);
                assert_eq!(kernel_map_with_params(inp, &out, p).unwrap(), brute(inp, &out, p), "k{k}, {inp:?}");
            }
        }
    }

    #[test]
    fn tall_columns_match_brute_force() {
        // (b, x, y) columns spanning up to 198 in z next to one-site columns, whose z windows the
        // searches cut at both ends of the tall ones
        let mut c: Vec<[i32; 4]> = (0..100).map(|z| [0, 0, 0, z * 2]).collect();
        c.extend((0..70).map(|z| [0, 1, 0, z]));
        c.extend([[0, 2, 1, 5], [0, -1, 0, 150], [0, 1, 2, -3], [0, 3, 3, 66], [0, 0, 1, 64], [0, 2, 0, 63]]);
        let mut rng = Lcg::new(4);
        for i in (1..c.len()).rev() {
            c.swap(i, rng.next() as usize % (i + 1));
        }
        let mut sorted = c.clone();
        sorted.sort_unstable();
        for &k in &[3u32, 5, 7] {
            for &dil in &[1, 2] {
                let p = KernelMapParams { kernel_size: k, tensor_stride: 1, dilation: dil, transposed: false };
                for set in [&c, &sorted] {
                    assert_eq!(kernel_map_with_params(set, set, p).unwrap(), brute(set, set, p), "k{k} d{dil}");
                }
            }
        }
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
                        // sorted rows skip the caller-order sort (and, for odd k, mirror half the offsets)
                        let mut sorted = fine.clone();
                        sorted.sort_unstable();
                        assert_eq!(kernel_map_with_params(&sorted, &sorted, p).unwrap(), brute(&sorted, &sorted, p), "sorted sub k{k}");
                        // equal sets in separate slices take the full search: the same map
                        let copy = fine.clone();
                        assert_eq!(kernel_map_with_params(&fine, &copy, p).unwrap(), brute(&fine, &copy, p), "copy sub k{k}");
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
    fn strided_map_from_a_downsample_equals_the_searched_map() {
        let mut rng = Lcg::new(9);
        for &ts in &[1, 2, 4] {
            for &k in &[2u32, 4] {
                for &batches in &[1, 3] {
                    let fine = random_coords(&mut rng, 500, 7, ts, batches);
                    let mut sorted = fine.clone();
                    sorted.sort_unstable();
                    for f in [&fine, &sorted] {
                        let d = crate::downsample(f, k as i32, ts).unwrap();
                        let p = KernelMapParams { kernel_size: k, tensor_stride: ts, dilation: 1, transposed: false };
                        let got = strided_map_from_downsample(f, &d.coords, &d.inverse, k, ts).unwrap();
                        assert_eq!(got, kernel_map_with_params(f, &d.coords, p).unwrap(), "k{k} ts{ts}");
                        assert_eq!(got, brute(f, &d.coords, p));
                    }
                }
            }
        }
        let fine = [[0, 0, 0, 0], [0, 1, 0, 0]];
        let d = crate::downsample(&fine, 2, 1).unwrap();
        assert!(strided_map_from_downsample(&fine, &d.coords, &d.inverse, 3, 1).is_err());
        assert!(strided_map_from_downsample(&fine, &d.coords, &[0], 2, 1).is_err());
        assert!(strided_map_from_downsample(&fine, &d.coords, &[0, 5], 2, 1).is_err());
        // a set that did not come from this downsample: a row two cells away from its "site"
        assert!(strided_map_from_downsample(&[[0, 4, 0, 0]], &[[0, 0, 0, 0]], &[0], 2, 1).is_err());
    }

    #[test]
    fn a_coarse_side_on_the_kernel_lattice_takes_the_hash_path_and_matches_brute_force() {
        let mut rng = Lcg::new(21);
        for &ts in &[1, 2, 4] {
            for &k in &[2u32, 4] {
                for &batches in &[1, 3] {
                    let fine = random_coords(&mut rng, 600, 9, ts, batches);
                    let coarse = coarsen(&fine, k as i32 * ts);
                    let mut shuffled = coarse.clone();
                    for i in (1..shuffled.len()).rev() {
                        shuffled.swap(i, rng.next() as usize % (i + 1));
                    }
                    for c in [&coarse, &shuffled] {
                        let p = KernelMapParams { kernel_size: k, tensor_stride: ts, dilation: 1, transposed: false };
                        let pt = KernelMapParams { transposed: true, ..p };
                        let down = lattice::lattice_map(&fine, c, p).unwrap().expect("on the lattice");
                        assert_eq!(down, brute(&fine, c, p), "down k{k} ts{ts}");
                        let up = lattice::lattice_map(c, &fine, pt).unwrap().expect("on the lattice");
                        assert_eq!(up, brute(c, &fine, pt), "up k{k} ts{ts}");
                    }
                    // a coarse side off the lattice (k * ts = 4 ts, sites at multiples of 2 ts) is searched
                    let half_coarse = coarsen(&fine, 2 * ts);
                    if k == 4 && half_coarse.iter().any(|c| c[1..].iter().any(|v| v % (4 * ts) != 0)) {
                        let p = KernelMapParams { kernel_size: k, tensor_stride: ts, dilation: 1, transposed: false };
                        assert!(lattice::lattice_map(&fine, &half_coarse, p).unwrap().is_none());
                    }
                }
            }
        }
        // next to the lowest coordinate with a lattice of 6 (not a power of two), the parent of the
        // lowest fine sites lies below the key range: they pair nothing
        let low_site = COORD_MIN + 8; // -131064: the lowest multiple of 6 whose kernel reach (5) stays in range
        let fine = [[0, COORD_MIN, 0, 0], [0, COORD_MIN + 3, 0, 1], [0, low_site + 5, 5, 5], [0, 7, 8, 9], [0, 8, 6, 6]];
        let coarse = [[0, low_site, 0, 0], [0, 6, 6, 6]];
        let p = KernelMapParams::new(6);
        let m = lattice::lattice_map(&fine, &coarse, p).unwrap().expect("on the lattice");
        assert_eq!(m, brute(&fine, &coarse, p));
        assert_eq!(m.len(), 3);
        assert_eq!(kernel_map_with_params(&fine, &coarse, p).unwrap(), m);
    }

    #[test]
    fn the_hash_path_reports_duplicate_inputs_and_leaves_repeated_outputs_to_the_search() {
        let p = KernelMapParams::new(2);
        let pt = KernelMapParams { transposed: true, ..p };
        let coarse = [[0, 0, 0, 0], [0, 2, 0, 0]];
        // duplicate fine rows, with a parent and without one
        for fine in [[[0, 1, 0, 0], [0, 1, 0, 0], [0, 3, 1, 1]], [[0, 9, 9, 9], [0, 9, 9, 9], [0, 1, 0, 0]]] {
            assert!(matches!(kernel_map_with_params(&fine, &coarse, p), Err(Error::InvalidArgument(_))), "{fine:?}");
        }
        // a repeated coarse output is searched as any other set; a repeated coarse input is an error
        let fine = [[0, 1, 0, 0], [0, 0, 1, 1], [0, 3, 1, 0]];
        let repeated = [[0, 0, 0, 0], [0, 2, 0, 0], [0, 0, 0, 0]];
        assert!(lattice::lattice_map(&fine, &repeated, p).unwrap().is_none());
        assert_eq!(kernel_map_with_params(&fine, &repeated, p).unwrap(), brute(&fine, &repeated, p));
        assert!(matches!(kernel_map_with_params(&repeated, &fine, pt), Err(Error::InvalidArgument(_))));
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
