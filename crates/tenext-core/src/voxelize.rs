//! Points to unique voxels: the quantisation every sparse network starts with.
//!
//! Arithmetic follows DESIGN.md section 3 exactly: `c = floor(f64(p) / f64(v))` per axis. Never
//! `p * (1 / v)` and never in f32, which would move a point or two of every real scan into a
//! neighbouring voxel. Voxels come out in ascending signed lexicographic `(b, x, y, z)` order,
//! whatever the thread count, and memory is proportional to the number of points (no dense grid).

use crate::error::{Error, Result};
use crate::key::{pack_unchecked, unpack_key, BATCH_MAX, COORD_MAX, COORD_MIN};
use crate::parallel;
use crate::simd::{point_bounds, voxel_words, Isa, VoxelWords};
use crate::sort::{
    new_hist, sort_ranges, sort_segments, sort_words, split_lengths, unique, unique_sorted, unique_sorted_into, word_buffer, DenseLayout, FieldRange, Hist, WordPlan,
};
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering::Relaxed};

/// A point coordinate type (`f32` or `f64`); both are widened to `f64` before dividing.
pub trait Scalar: Copy + Send + Sync {
    /// Exact widening to `f64`.
    fn to_f64(self) -> f64;
    /// The points as `f32` when they are (the vectorised quantiser reads `f32` only).
    fn as_f32(points: &[[Self; 3]]) -> Option<&[[f32; 3]]>;
    /// Per-axis `[min, max]` widened to `f64`, and whether every coordinate is finite.
    fn bounds(points: &[[Self; 3]]) -> ([[f64; 3]; 2], bool);
}
impl Scalar for f32 {
    #[inline]
    fn to_f64(self) -> f64 {
        self as f64
    }
    fn as_f32(points: &[[f32; 3]]) -> Option<&[[f32; 3]]> {
        Some(points)
    }
    fn bounds(points: &[[f32; 3]]) -> ([[f64; 3]; 2], bool) {
        let (r, finite) = point_bounds(Isa::detect(), points);
        (r.map(|e| e.map(f64::from)), finite)
    }
}
impl Scalar for f64 {
    #[inline]
    fn to_f64(self) -> f64 {
        self
    }
    fn as_f32(_: &[[f64; 3]]) -> Option<&[[f32; 3]]> {
        None
    }
    fn bounds(points: &[[f64; 3]]) -> ([[f64; 3]; 2], bool) {
        point_bounds(Isa::detect(), points)
    }
}

/// Options of [`voxelize_with_params`].
#[derive(Debug, Clone, Copy, Default)]
pub struct VoxelizeParams {
    /// Drop points with NaN or Inf coordinates (their inverse is -1) instead of failing.
    pub drop_non_finite: bool,
}

/// The result of voxelization.
#[derive(Debug, Clone, PartialEq)]
pub struct Voxels {
    /// Unique `[b, x, y, z]` voxel coordinates in ascending lexicographic order.
    pub coords: Vec<[i32; 4]>,
    /// For every input point, the row of its voxel in `coords` (-1 for a dropped point).
    pub inverse: Vec<i64>,
    /// Number of points in each voxel.
    pub counts: Vec<u32>,
    /// Number of points dropped for non-finite coordinates.
    pub dropped: usize,
}

/// Voxelizes one scan (batch index 0) with the default options.
///
/// ```
/// use tenext_core::voxelize;
/// let v = voxelize(&[[0.1f32, 0.1, 0.1], [-0.1, 0.0, 0.0], [0.15, 0.0, 0.19]], [0.2; 3]).unwrap();
/// assert_eq!(v.coords, vec![[0, -1, 0, 0], [0, 0, 0, 0]]);
/// assert_eq!(v.inverse, vec![1, 0, 1]);
/// assert_eq!(v.counts, vec![1, 2]);
/// ```
pub fn voxelize<T: Scalar>(points: &[[T; 3]], voxel_size: [f64; 3]) -> Result<Voxels> {
    voxelize_with_params(points, voxel_size, None, VoxelizeParams::default())
}

/// Voxelizes points with optional per-point batch indices and options.
///
/// Errors: a voxel size that is not finite and positive, a batch array of the wrong length or
/// with values outside `[0, BATCH_MAX]` ([`Error::InvalidArgument`] / [`Error::Overflow`]),
/// non-finite points unless dropped ([`Error::NonFinite`]), and voxel coordinates outside the key
/// range ([`Error::Overflow`]).
///
/// ```
/// use tenext_core::{voxelize_with_params, VoxelizeParams};
/// let pts = [[0.0f64, 0.0, 0.0], [f64::NAN, 0.0, 0.0], [0.0, 0.0, 0.0]];
/// let p = VoxelizeParams { drop_non_finite: true };
/// let v = voxelize_with_params(&pts, [1.0; 3], Some(&[1, 0, 0]), p).unwrap();
/// assert_eq!(v.coords, vec![[0, 0, 0, 0], [1, 0, 0, 0]]);
/// assert_eq!(v.inverse, vec![1, -1, 0]);
/// assert_eq!(v.dropped, 1);
/// ```
pub fn voxelize_with_params<T: Scalar>(
    points: &[[T; 3]],
    voxel_size: [f64; 3],
    batch: Option<&[i32]>,
    params: VoxelizeParams,
) -> Result<Voxels> {
    for (axis, &v) in ["x", "y", "z"].iter().zip(&voxel_size) {
        if !(v.is_finite() && v > 0.0) {
            return Err(Error::invalid(format!("voxel size along {axis} must be finite and > 0, got {v}")));
        }
    }
    let n = points.len();
    if n > u32::MAX as usize - 1 {
        return Err(Error::TooLarge(format!("{n} points exceed the limit of {} per call", u32::MAX - 1)));
    }
    if let Some(b) = batch {
        if b.len() != n {
            return Err(Error::invalid(format!("batch has {} entries but there are {n} points", b.len())));
        }
    }

    if let Some((layout, plan)) = fast_layout(points, voxel_size, batch) {
        return Ok(voxelize_fast(points, voxel_size, batch, &layout, &plan));
    }
    voxelize_checked(points, voxel_size, batch, params)
}

/// The layout of the fast path, or `None` when some point is not finite, some voxel or batch
/// index is out of range, or keys do not fit a word (the checked path then reports errors).
///
/// One cheap pass takes each axis' min and max; as `floor(p / v)` is monotone in `p` (division
/// is correctly rounded), the voxel range is that of the extreme points, so every point is
/// known to be in range before any is quantised, and the key layout is known in advance.
fn fast_layout<T: Scalar>(points: &[[T; 3]], voxel_size: [f64; 3], batch: Option<&[i32]>) -> Option<(DenseLayout, WordPlan)> {
    let n = points.len();
    if n < 64 {
        return None;
    }
    let ranges = sort_ranges(n);
    let parts = parallel::map_tasks(ranges.len(), |t| axis_bounds(&points[ranges[t].clone()], batch.map(|b| &b[ranges[t].clone()])));
    let mut r = FieldRange::EMPTY;
    for ([lo, hi], finite, (blo, bhi)) in parts {
        if !finite || blo < 0 || bhi > BATCH_MAX {
            return None;
        }
        let mut c = [[blo; 4], [bhi; 4]];
        for a in 0..3 {
            for (e, v) in [lo[a], hi[a]].into_iter().enumerate() {
                let q = v / voxel_size[a];
                if !(q >= COORD_MIN as f64 && q < COORD_MAX as f64 + 1.0) {
                    return None;
                }
                c[e][a + 1] = floor_in_range(q);
            }
        }
        r.add_key(pack_unchecked(c[0]));
        r.add_key(pack_unchecked(c[1]));
    }
    let layout = DenseLayout::new(&r);
    Some((layout, WordPlan::new(n, layout.bits)?))
}

/// Per-axis min and max, whether all values are finite, and the batch range.
fn axis_bounds<T: Scalar>(points: &[[T; 3]], batch: Option<&[i32]>) -> ([[f64; 3]; 2], bool, (i32, i32)) {
    let b = batch.map_or((0, 0), |b| b.iter().fold((i32::MAX, i32::MIN), |(l, h), &b| (l.min(b), h.max(b))));
    let (r, finite) = T::bounds(points);
    (r, finite, b)
}

/// Points per step of the quantiser (16 at a time on AVX-512 for `f32` input).
const BLOCK: usize = 256;
/// Largest share of points that open a run (sampled) at which [`voxelize_runs`] is taken:
/// scan-ordered clouds have 0.35-0.8 (KITTI at 0.2 and 0.05 m), shuffled ones about 1, where
/// the per-point path is 1.5-1.8x faster.
const MAX_RUN_SHARE: f64 = 0.6;
/// Blocks of consecutive points sampled for the run share.
const SAMPLE_BLOCKS: usize = 16;

/// Makes sort words (`dense key << idx_bits | point index`) of blocks of points.
struct WordMaker<'a, T> {
    points: &'a [[T; 3]],
    batch: Option<&'a [i32]>,
    q: VoxelWords,
    batch_min: i64,
    batch_shl: u32,
    isa: Isa,
}

impl<T: Scalar> WordMaker<'_, T> {
    /// The words of points `s..s + out.len()` into `out`.
    fn block(&self, s: usize, out: &mut [u64]) {
        let e = s + out.len();
        match T::as_f32(&self.points[s..e]) {
            Some(p) => voxel_words(self.isa, p, &self.q, s as u64, out),
            None => out.iter_mut().zip(&self.points[s..e]).enumerate().for_each(|(j, (o, p))| *o = self.q.word(p.map(T::to_f64), (s + j) as u64)),
        }
        if let Some(b) = self.batch {
            out.iter_mut().zip(&b[s..e]).for_each(|(o, &b)| *o += ((b as i64 - self.batch_min) as u64) << self.batch_shl);
        }
    }

    /// The share of points, over up to [`SAMPLE_BLOCKS`] blocks spread through the cloud (never
    /// more points than it has), whose voxel differs from the point before.
    fn run_share(&self, plan: &WordPlan) -> f64 {
        let n = self.points.len();
        let len = BLOCK.min(n);
        let blocks = SAMPLE_BLOCKS.min(n / len);
        let mut buf = [0u64; BLOCK];
        let (mut opened, mut seen) = (0usize, 0usize);
        for k in 0..blocks {
            let s = k * (n - len) / (blocks - 1).max(1);
            let out = &mut buf[..len];
            self.block(s, out);
            opened += out.windows(2).filter(|w| plan.dense(w[0]) != plan.dense(w[1])).count();
            seen += len - 1;
        }
        opened as f64 / seen.max(1) as f64
    }
}

/// Quantises straight into sort words, sorts them, and reads voxels, counts and inverse off the
/// sorted words: one word per run of consecutive points in one voxel ([`voxelize_runs`]) when
/// the points come in scan order, else one per point ([`voxelize_points`]).
fn voxelize_fast<T: Scalar>(points: &[[T; 3]], v: [f64; 3], batch: Option<&[i32]>, layout: &DenseLayout, plan: &WordPlan) -> Voxels {
    let field = |f: usize| layout.field(f);
    let q = VoxelWords { size: v, min: [1, 2, 3].map(|f| field(f).0), shl: [1, 2, 3].map(|f| field(f).1 + plan.idx_bits) };
    let (batch_min, batch_shl) = (field(0).0, field(0).1 + plan.idx_bits);
    let maker = WordMaker { points, batch, q, batch_min, batch_shl, isa: Isa::detect() };
    if maker.run_share(plan) <= MAX_RUN_SHARE {
        voxelize_runs(&maker, layout, plan)
    } else {
        voxelize_points(&maker, layout, plan)
    }
}

/// Adds every word's digit `digit` to `h` and `h2` in turn (summed by the caller): runs of points
/// in one voxel would otherwise chain every increment on the one before through memory.
#[inline(always)]
fn count_digit<W>(words: &[W], word: impl Fn(&W) -> u64, digit: (u32, u64), h: &mut Hist, h2: &mut Hist) {
    let pairs = words.chunks_exact(2);
    if let [w] = pairs.remainder() {
        h[WordPlan::bucket(word(w), digit)] += 1;
    }
    for w in pairs {
        h[WordPlan::bucket(word(&w[0]), digit)] += 1;
        h2[WordPlan::bucket(word(&w[1]), digit)] += 1;
    }
}

/// One word per point: the words are stored and their first radix digit counted on the way
/// ([`count_digit`]). The sort's spare buffer becomes the inverse. Three buffers of one word per
/// point in all.
fn voxelize_points<T: Scalar>(maker: &WordMaker<'_, T>, layout: &DenseLayout, plan: &WordPlan) -> Voxels {
    let n = maker.points.len();
    let words = word_buffer(n);
    let ranges = sort_ranges(n);
    let digit = plan.digit(0);
    let hist = parallel::map_tasks(ranges.len(), |t| {
        let (mut h, mut h2) = (new_hist(), new_hist());
        let mut buf = [0u64; BLOCK];
        let r = ranges[t].clone();
        let mut s = r.start;
        while s < r.end {
            let e = (s + BLOCK).min(r.end);
            let out = &mut buf[..e - s];
            maker.block(s, out);
            count_digit(out, |&w| w, digit, &mut h, &mut h2);
            words[s..e].iter().zip(out.iter()).for_each(|(a, &w)| a.store(w, Relaxed));
            s = e;
        }
        h.iter_mut().zip(h2.iter()).for_each(|(a, b)| *a += b);
        h
    });
    let (sorted, spare) = sort_words(words, word_buffer(n), plan, &ranges, Some(hist));
    let (coords, counts, inverse) = unique_sorted(&sorted, plan, spare, |d| layout.coords_of(d));
    Voxels { coords, inverse, counts, dropped: 0 }
}

/// One word per run of consecutive points in one voxel; the sort, the heaviest step, then only
/// sees the runs (the real KITTI scan has 0.35 runs per point at 0.2 m: 1.3x faster than
/// [`voxelize_points`] back to back at one and two threads; after a pause both wait on cold
/// memory alike), and each run's row is expanded to its points at the end.
///
/// Each task keeps its runs in its own part of the word buffer (slot = the task's first point +
/// run number), every point storing its run's word and length into the current slot, so the
/// loop has no branch. A run never crosses a task boundary, so the split (the thread count)
/// changes which runs there are, never the result.
fn voxelize_runs<T: Scalar>(maker: &WordMaker<'_, T>, layout: &DenseLayout, plan: &WordPlan) -> Voxels {
    let n = maker.points.len();
    let words = word_buffer(n);
    let lens: Vec<AtomicU32> = (0..n).map(|_| AtomicU32::new(0)).collect();
    let ranges = sort_ranges(n);
    let digit = plan.digit(0);
    let (w_all, l_all): (&[AtomicU64], &[AtomicU32]) = (&words, &lens);
    let per_task = parallel::map_tasks(ranges.len(), |t| {
        let mut buf = [0u64; BLOCK];
        let r = ranges[t].clone();
        // `prev` starts as no dense key (they are below 2^(64 - idx_bits)), so point 0 opens run 1
        let (mut runs, mut prev, mut run_first) = (0usize, u64::MAX, r.start);
        let mut s = r.start;
        while s < r.end {
            let e = (s + BLOCK).min(r.end);
            let out = &mut buf[..e - s];
            maker.block(s, out); // (the point's index in the low bits gives way to the run's slot)
            for (i, &w) in (s..e).zip(out.iter()) {
                let d = plan.dense(w);
                let new = d != prev;
                runs += new as usize;
                run_first = if new { i } else { run_first };
                prev = d;
                let slot = r.start + runs - 1;
                w_all[slot].store(plan.word(d, slot), Relaxed);
                l_all[slot].store((i + 1 - run_first) as u32, Relaxed);
            }
            s = e;
        }
        // the first digit of the runs' words
        let (mut h, mut h2) = (new_hist(), new_hist());
        count_digit(&w_all[r.start..r.start + runs], |w| w.load(Relaxed), digit, &mut h, &mut h2);
        h.iter_mut().zip(h2.iter()).for_each(|(a, b)| *a += b);
        (h, runs)
    });
    let segments: Vec<std::ops::Range<usize>> = ranges.iter().zip(&per_task).map(|(r, &(_, runs))| r.start..r.start + runs).collect();
    let total = segments.iter().map(|r| r.len()).sum();
    let hist = per_task.into_iter().map(|(h, _)| h).collect();
    let (sorted, spare) = sort_segments(words, word_buffer(n), plan, &segments, Some(hist), total);
    // `spare` (n slots) takes each run's voxel row, at the run's slot
    let (coords, counts) = unique_sorted_into(&sorted[..total], plan, &spare, |d| layout.coords_of(d), |slot| lens[slot].load(Relaxed));
    let mut inverse = vec![0i64; n];
    let pieces = split_lengths(&mut inverse, &ranges.iter().map(|r| r.len()).collect::<Vec<_>>());
    parallel::for_each_owned(pieces, |t, piece| {
        // Each run stores WIDE copies of its row at once and the next run overwrites the excess
        // (a branch on every run's length would be mispredicted at every other run); the last
        // WIDE points and longer runs take the plain loop.
        const WIDE: usize = 4;
        let mut at = 0;
        for slot in segments[t].clone() {
            let len = lens[slot].load(Relaxed) as usize;
            let row = spare[slot].load(Relaxed) as i64;
            if len <= WIDE && at + WIDE <= piece.len() {
                piece[at..at + WIDE].copy_from_slice(&[row; WIDE]);
            } else {
                piece[at..at + len].fill(row);
            }
            at += len;
        }
        debug_assert_eq!(at, piece.len(), "the runs of a task cover its points");
    });
    Voxels { coords, inverse, counts, dropped: 0 }
}

/// The general path: checks every point (non-finite ones, range errors with the first failing
/// point named) and handles dropped points.
fn voxelize_checked<T: Scalar>(points: &[[T; 3]], voxel_size: [f64; 3], batch: Option<&[i32]>, params: VoxelizeParams) -> Result<Voxels> {
    let n = points.len();
    let chunk = parallel::chunk_len(n, 1 << 14);
    let n_chunks = n.div_ceil(chunk);
    let per_chunk = parallel::map_tasks(n_chunks, |ci| {
        let lo = ci * chunk;
        let hi = (lo + chunk).min(n);
        quantize_range(points, voxel_size, batch, lo, hi)
    });

    let mut non_finite = 0usize;
    let mut first_non_finite = usize::MAX;
    for c in &per_chunk {
        let c = c.as_ref().map_err(Clone::clone)?;
        non_finite += c.non_finite;
        first_non_finite = first_non_finite.min(c.first_non_finite);
    }
    if non_finite > 0 && !params.drop_non_finite {
        return Err(Error::NonFinite { count: non_finite, first: first_non_finite });
    }

    // Concatenate the keys of the kept points, remembering which point each came from.
    let mut keys = Vec::with_capacity(n - non_finite);
    let mut kept: Option<Vec<u32>> = (non_finite > 0).then(|| Vec::with_capacity(n - non_finite));
    for c in per_chunk.into_iter().flatten() {
        keys.extend_from_slice(&c.keys);
        if let Some(k) = kept.as_mut() {
            if c.non_finite == 0 {
                k.extend(c.lo as u32..(c.lo + c.keys.len()) as u32);
            } else {
                k.extend(c.kept_idx);
            }
        }
    }

    let uniq = unique(&keys);
    let coords = uniq.keys.iter().map(|&k| unpack_key(k)).collect();
    let inverse = match &kept {
        Some(k) => {
            let mut inverse = vec![-1i64; n];
            k.iter().zip(&uniq.inverse).for_each(|(&p, &v)| inverse[p as usize] = v);
            inverse
        }
        None => uniq.inverse,
    };
    let counts = uniq.counts;
    Ok(Voxels { coords, inverse, counts, dropped: non_finite })
}

struct ChunkKeys {
    lo: usize,
    keys: Vec<u64>,
    kept_idx: Vec<u32>,
    non_finite: usize,
    first_non_finite: usize,
}

fn quantize_range<T: Scalar>(
    points: &[[T; 3]],
    voxel_size: [f64; 3],
    batch: Option<&[i32]>,
    lo: usize,
    hi: usize,
) -> Result<ChunkKeys> {
    let mut out = ChunkKeys { lo, keys: Vec::with_capacity(hi - lo), kept_idx: Vec::new(), non_finite: 0, first_non_finite: usize::MAX };
    for i in lo..hi {
        let p = points[i];
        let q = [p[0].to_f64() / voxel_size[0], p[1].to_f64() / voxel_size[1], p[2].to_f64() / voxel_size[2]];
        // In range iff COORD_MIN <= floor(q) <= COORD_MAX, i.e. COORD_MIN <= q < COORD_MAX + 1;
        // NaN fails every comparison and lands here too.
        if !q.iter().all(|&v| v >= COORD_MIN as f64 && v < COORD_MAX as f64 + 1.0) {
            if q.iter().all(|v| v.is_finite()) || p.iter().all(|v| v.to_f64().is_finite()) {
                // A finite point divided by a tiny voxel size can overflow to Inf: that is a
                // range problem, not a bad point.
                return Err(overflow(i, q.map(f64::floor)));
            }
            if out.non_finite == 0 {
                // First bad point: from now on remember which points are kept.
                out.kept_idx.extend(lo as u32..i as u32);
                out.first_non_finite = i;
            }
            out.non_finite += 1;
            continue;
        }
        let q = [floor_in_range(q[0]), floor_in_range(q[1]), floor_in_range(q[2])];
        let b = match batch {
            Some(b) => {
                let b = b[i];
                if !(0..=BATCH_MAX).contains(&b) {
                    return Err(Error::Overflow { what: format!("batch index of point {i}"), value: b as i64, min: 0, max: BATCH_MAX as i64 });
                }
                b
            }
            None => 0,
        };
        out.keys.push(pack_unchecked([b, q[0], q[1], q[2]]));
        if out.non_finite > 0 {
            out.kept_idx.push(i as u32);
        }
    }
    if out.non_finite == 0 {
        out.kept_idx.clear();
    }
    Ok(out)
}

/// `floor(v)` for `v` already known to lie in `[COORD_MIN, COORD_MAX + 1)`: truncation plus a
/// correction, exact there, and without the libm call `f64::floor` compiles to on baseline x86-64.
#[inline]
pub(crate) fn floor_in_range(v: f64) -> i32 {
    let t = v as i32;
    t - ((t as f64) > v) as i32
}

fn overflow(i: usize, q: [f64; 3]) -> Error {
    let (axis, v) = ["x", "y", "z"]
        .into_iter()
        .zip(q)
        .find(|&(_, v)| !(v >= COORD_MIN as f64 && v <= COORD_MAX as f64))
        .unwrap_or(("x", q[0]));
    let value = if v.is_finite() { v as i64 } else if v > 0.0 { i64::MAX } else { i64::MIN };
    Error::Overflow { what: format!("voxel {axis} coordinate of point {i}"), value, min: COORD_MIN as i64, max: COORD_MAX as i64 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_utils::{lcg_points, Lcg};
    use std::collections::BTreeMap;

    /// Brute force: a BTreeMap over coordinate tuples, independent of the key packing and sort.
    fn brute(points: &[[f32; 3]], v: [f64; 3], batch: Option<&[i32]>) -> Voxels {
        let mut map: BTreeMap<[i32; 4], Vec<usize>> = BTreeMap::new();
        for (i, p) in points.iter().enumerate() {
            let c = [
                batch.map_or(0, |b| b[i]),
                (p[0] as f64 / v[0]).floor() as i32,
                (p[1] as f64 / v[1]).floor() as i32,
                (p[2] as f64 / v[2]).floor() as i32,
            ];
            map.entry(c).or_default().push(i);
        }
        let mut inverse = vec![0i64; points.len()];
        let mut coords = Vec::new();
        let mut counts = Vec::new();
        for (j, (c, pts)) in map.iter().enumerate() {
            coords.push(*c);
            counts.push(pts.len() as u32);
            for &p in pts {
                inverse[p] = j as i64;
            }
        }
        Voxels { coords, inverse, counts, dropped: 0 }
    }

    #[test]
    fn matches_brute_force_with_and_without_batches() {
        let mut rng = Lcg::new(7);
        for &(n, scale) in &[(0usize, 1.0f32), (1, 1.0), (500, 0.5), (20_000, 30.0), (150_000, 60.0)] {
            let pts = lcg_points(&mut rng, n, scale);
            let batch: Vec<i32> = (0..n).map(|_| (rng.next() % 3) as i32).collect();
            for v in [[0.2; 3], [0.05, 0.1, 0.3]] {
                assert_eq!(voxelize(&pts, v).unwrap(), brute(&pts, v, None));
                let got = voxelize_with_params(&pts, v, Some(&batch), VoxelizeParams::default()).unwrap();
                assert_eq!(got, brute(&pts, v, Some(&batch)));
            }
        }
    }

    #[test]
    fn identical_at_any_thread_count() {
        let mut rng = Lcg::new(11);
        let pts = lcg_points(&mut rng, 200_000, 40.0);
        crate::set_num_threads(1);
        let one = voxelize(&pts, [0.05; 3]).unwrap();
        crate::set_num_threads(2);
        let two = voxelize(&pts, [0.05; 3]).unwrap();
        crate::set_num_threads(3);
        let three = voxelize(&pts, [0.05; 3]).unwrap();
        assert!(one.coords.len() > 100_000);
        assert_eq!(one, two);
        assert_eq!(one, three);
    }

    #[test]
    fn runs_of_points_in_one_voxel_match_brute_force_at_any_thread_count() {
        // Scan-like order (a walk: about ten points in a row per voxel, runs across the tasks'
        // boundaries), and every point in one voxel (no radix digit left), with and without
        // batch ids in blocks; 70k points make up to four tasks.
        let mut rng = Lcg::new(5);
        let n = 70_000;
        let mut at = [0.0f32; 3];
        let walk: Vec<[f32; 3]> = (0..n)
            .map(|_| {
                at.iter_mut().for_each(|a| *a += rng.uniform(-0.01, 0.03));
                at
            })
            .collect();
        let one_voxel: Vec<[f32; 3]> = (0..n).map(|_| [rng.uniform(0.01, 0.19), rng.uniform(0.01, 0.19), rng.uniform(0.01, 0.19)]).collect();
        let batch: Vec<i32> = (0..n).map(|i| (i * 3 / n) as i32).collect();
        for threads in [1, 2, 3, 5] {
            crate::set_num_threads(threads);
            for pts in [&walk, &one_voxel] {
                let want = brute(pts, [0.2; 3], None);
                assert_eq!(voxelize(pts, [0.2; 3]).unwrap(), want, "{threads} threads");
                let got = voxelize_with_params(pts, [0.2; 3], Some(&batch), VoxelizeParams::default()).unwrap();
                assert_eq!(got, brute(pts, [0.2; 3], Some(&batch)), "{threads} threads, batches");
            }
        }
        let runs = 1 + walk.windows(2).filter(|w| brute(w, [0.2; 3], None).coords.len() == 2).count();
        assert!(runs < n / 5, "the walk has {runs} runs: too few points per run to test runs");
    }

    #[test]
    fn division_is_f64_not_reciprocal_multiplication() {
        // 0.6 / 0.2 == 2.9999999999999996 in f64, so floor gives 2, while 0.6 * (1 / 0.2) == 3.
        let v = voxelize(&[[0.6f64, 0.0, 0.0]], [0.2; 3]).unwrap();
        assert_eq!(v.coords[0][1], (0.6f64 / 0.2).floor() as i32);
        assert_eq!(v.coords[0][1], 2);
    }

    #[test]
    fn bad_input_is_an_error() {
        let p = [[0.0f32, 0.0, 0.0], [f32::INFINITY, 0.0, 0.0], [f32::NAN, 1.0, 0.0]];
        assert_eq!(voxelize(&p, [0.2; 3]).unwrap_err(), Error::NonFinite { count: 2, first: 1 });
        let dropped = voxelize_with_params(&p, [0.2; 3], None, VoxelizeParams { drop_non_finite: true }).unwrap();
        assert_eq!((dropped.dropped, dropped.inverse.clone()), (2, vec![0, -1, -1]));
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(matches!(voxelize(&p[..1], [bad, 1.0, 1.0]), Err(Error::InvalidArgument(_))));
        }
        let far = [[1.0e5f32, 0.0, 0.0]];
        assert!(matches!(voxelize(&far, [0.2; 3]), Err(Error::Overflow { .. })));
        assert!(matches!(voxelize(&[[1.0f64, 0.0, 0.0]], [1e-320; 3]), Err(Error::Overflow { .. })));
        let e = voxelize_with_params(&p[..1], [1.0; 3], Some(&[BATCH_MAX + 1]), VoxelizeParams::default());
        assert!(matches!(e, Err(Error::Overflow { .. })));
        assert!(matches!(voxelize_with_params(&p[..1], [1.0; 3], Some(&[]), VoxelizeParams::default()), Err(Error::InvalidArgument(_))));
        let empty: [[f32; 3]; 0] = [];
        assert_eq!(voxelize(&empty, [0.2; 3]).unwrap().coords.len(), 0);
    }
}
