//! Stable parallel radix sorting of coordinate keys.
//!
//! A scan's voxel keys span a few thousand values per axis, so the 64-bit keys of `key.rs` are
//! first re-packed into a dense bit-field key ([`DenseLayout`]: each field minus its minimum, in
//! just enough bits), which keeps their order and shrinks a LiDAR scan's 48 significant bits to
//! about 30. Dense key and element index then fit one word (`dense << idx_bits | index`), and a
//! least-significant-digit radix sort of the key bits (two or three passes of <= 11 bits) sorts
//! keys and carries the permutation at once. Because the layout is bit fields, the original key
//! decodes from a sorted word with shifts: no gather of the input keys is needed.
//!
//! Passes run on one task per thread: a histogram per task, then each task scatters its piece
//! of the input to positions fixed by the histograms. Positions do not depend on the split (the
//! sort is stable and every element's place is unique), so results are identical at any thread
//! count. Tasks write disjoint but interleaved positions, which safe Rust expresses as `Relaxed`
//! stores into a shared `[AtomicU64]` (plain `mov`s on x86-64; the pool's join orders them).

use crate::key::{AXIS_BITS, BATCH_BITS};
use crate::parallel;
use std::ops::Range;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

/// Widest radix digit: taken only where it saves a whole pass (see [`WordPlan::new`]).
const MAX_DIGIT_BITS: u32 = 13;
/// The usual digit limit: narrower digits keep a pass's histogram and its write streams closer
/// to L1 (8, 9 and 10 bits measured slower than 11, for their extra pass).
const NARROW_DIGIT_BITS: u32 = 11;
/// Elements from which wide digits' histograms (8192 buckets per task) cost less than the pass
/// they save.
const WIDE_DIGIT_MIN: usize = 1 << 14;
const BUCKETS: usize = 1 << MAX_DIGIT_BITS;
/// Elements per task below which a pass is not split. With 2^14 the 31,833 keys of a real scan
/// at 0.2 m were sorted in one task at any thread count; split in two, a 3^3 kernel map of them
/// from shuffled rows takes 0.93-0.95x the time at two threads (and 20k keys at 0.3 m
/// 0.94x; 2,000 alternating calls in one process, five runs).
const MIN_TASK: usize = 1 << 13;
/// Bucket counts of one digit over one task's elements.
pub(crate) type Hist = Box<[u32; BUCKETS]>;

/// Where the b, x, y, z fields sit in a `key.rs` key.
const FIELD_SHIFT: [u32; 4] = [3 * AXIS_BITS, 2 * AXIS_BITS, AXIS_BITS, 0];
const FIELD_MASK: [u64; 4] = [(1 << BATCH_BITS) - 1, (1 << AXIS_BITS) - 1, (1 << AXIS_BITS) - 1, (1 << AXIS_BITS) - 1];

/// Smallest and largest value of each (biased) key field.
#[derive(Debug, Clone, Copy)]
pub(crate) struct FieldRange {
    pub min: [u64; 4],
    pub max: [u64; 4],
}

impl FieldRange {
    pub const EMPTY: FieldRange = FieldRange { min: [u64::MAX; 4], max: [0; 4] };

    #[inline]
    pub fn add_key(&mut self, k: u64) {
        for f in 0..4 {
            let v = (k >> FIELD_SHIFT[f]) & FIELD_MASK[f];
            self.min[f] = self.min[f].min(v);
            self.max[f] = self.max[f].max(v);
        }
    }
    pub fn merge(self, o: FieldRange) -> FieldRange {
        FieldRange { min: std::array::from_fn(|f| self.min[f].min(o.min[f])), max: std::array::from_fn(|f| self.max[f].max(o.max[f])) }
    }
    /// The range of the keys of coordinate rows (non-empty, checked with [`crate::check_coords`]),
    /// read off the rows' per-field minima and maxima.
    pub fn of_coords(lo: [i32; 4], hi: [i32; 4]) -> FieldRange {
        let bias = |f: usize| if f == 0 { 0 } else { 1i64 << (AXIS_BITS - 1) };
        FieldRange { min: std::array::from_fn(|f| (lo[f] as i64 + bias(f)) as u64), max: std::array::from_fn(|f| (hi[f] as i64 + bias(f)) as u64) }
    }
    /// The range of `keys` (non-empty), in parallel.
    pub fn of_keys(keys: &[u64]) -> FieldRange {
        let ranges = parallel::task_ranges(keys.len(), MIN_TASK);
        let parts = parallel::map_tasks(ranges.len(), |t| {
            let mut r = FieldRange::EMPTY;
            keys[ranges[t].clone()].iter().for_each(|&k| r.add_key(k));
            r
        });
        parts.into_iter().fold(FieldRange::EMPTY, FieldRange::merge)
    }
}

/// The order-preserving bit-field re-packing of keys within a [`FieldRange`]. (Its methods index
/// four parallel per-field arrays, clearer as `for f in 0..4` than as zips.)
#[derive(Debug, Clone, Copy)]
pub(crate) struct DenseLayout {
    min: [u64; 4],
    shift: [u32; 4],
    mask: [u64; 4],
    /// `min` as coordinates.
    coord_min: [i64; 4],
    /// Bits of the dense key.
    pub bits: u32,
}

#[allow(clippy::needless_range_loop)]
impl DenseLayout {
    pub fn new(r: &FieldRange) -> Self {
        let width: [u32; 4] = std::array::from_fn(|f| 64 - (r.max[f] - r.min[f]).leading_zeros());
        let mut shift = [0u32; 4];
        let mut bits = 0;
        for f in (0..4).rev() {
            shift[f] = bits;
            bits += width[f];
        }
        let mask = std::array::from_fn(|f| if width[f] == 0 { 0 } else { u64::MAX >> (64 - width[f]) });
        let coord_min = std::array::from_fn(|f| r.min[f] as i64 - if f == 0 { 0 } else { 1 << (AXIS_BITS - 1) });
        DenseLayout { min: r.min, shift, mask, coord_min, bits }
    }
    /// Smallest coordinate and bit shift of field `f` (0 = batch, 1..=3 = x, y, z).
    pub fn field(&self, f: usize) -> (i64, u32) {
        (self.coord_min[f], self.shift[f])
    }
    /// The coordinate `[b, x, y, z]` of a dense key.
    #[inline]
    pub fn coords_of(&self, dense: u64) -> [i32; 4] {
        std::array::from_fn(|f| (((dense >> self.shift[f]) & self.mask[f]) as i64 + self.coord_min[f]) as i32)
    }
    /// Dense key of `key` (which must lie in the range).
    #[inline]
    pub fn dense(&self, key: u64) -> u64 {
        let mut d = 0;
        for f in 0..4 {
            d |= (((key >> FIELD_SHIFT[f]) & FIELD_MASK[f]) - self.min[f]) << self.shift[f];
        }
        d
    }
    /// Dense key of the coordinate row `c` (which must lie in the range).
    #[inline]
    pub fn dense_of_coords(&self, c: [i32; 4]) -> u64 {
        let mut d = 0;
        for f in 0..4 {
            d |= ((c[f] as i64 - self.coord_min[f]) as u64) << self.shift[f];
        }
        d
    }
    /// The `key.rs` key of a dense key.
    #[inline]
    pub fn key(&self, dense: u64) -> u64 {
        let mut k = 0;
        for f in 0..4 {
            k |= (((dense >> self.shift[f]) & self.mask[f]) + self.min[f]) << FIELD_SHIFT[f];
        }
        k
    }
}

/// A word layout: dense key in the high bits, element index in the low `idx_bits`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct WordPlan {
    pub idx_bits: u32,
    key_bits: u32,
    passes: u32,
    width: u32,
}

impl WordPlan {
    /// The plan for `n` elements and `key_bits`-bit keys, or `None` if they do not fit a word.
    pub fn new(n: usize, key_bits: u32) -> Option<Self> {
        let idx_bits = 64 - (n.max(1) as u64 - 1).leading_zeros();
        if idx_bits + key_bits > 64 {
            return None;
        }
        let (narrow, wide) = (key_bits.div_ceil(NARROW_DIGIT_BITS), key_bits.div_ceil(MAX_DIGIT_BITS));
        let passes = if n >= WIDE_DIGIT_MIN && wide < narrow { wide } else { narrow };
        let width = if passes == 0 { 0 } else { key_bits.div_ceil(passes) };
        Some(WordPlan { idx_bits, key_bits, passes, width })
    }
    #[inline]
    pub fn word(&self, dense: u64, i: usize) -> u64 {
        (dense << self.idx_bits) | i as u64
    }
    #[inline]
    pub fn index(&self, w: u64) -> usize {
        (w & !(u64::MAX << self.idx_bits)) as usize
    }
    #[inline]
    pub fn dense(&self, w: u64) -> u64 {
        w >> self.idx_bits // idx_bits <= 32: at most u32::MAX elements
    }
    /// `(shift, mask)` of radix digit `p` (`p < passes`).
    #[inline]
    pub fn digit(&self, p: u32) -> (u32, u64) {
        let lo = p * self.width;
        let w = self.width.min(self.key_bits - lo);
        (self.idx_bits + lo, (1u64 << w) - 1)
    }
    /// Bucket of word `w` in digit `(shift, mask)`.
    #[inline]
    pub fn bucket(w: u64, (shift, mask): (u32, u64)) -> usize {
        ((w >> shift) & mask) as usize & (BUCKETS - 1)
    }
}

/// An empty histogram.
pub(crate) fn new_hist() -> Hist {
    vec![0; BUCKETS].into_boxed_slice().try_into().expect("BUCKETS entries")
}

/// Bytes from which [`word_buffer`] zeroes its buffer on the pool's threads. With voxelize's two
/// buffers at 0.05 m (110-125k points, 0.9-1 MB each) zeroed so, and the unique pass's keys and
/// counts zeroed by the tasks that fill them ([`unique_sorted_into`]), voxelize took 0.93-0.96x
/// the time at two threads (simulated and real scans, 0.05 and 0.2 m, back to back and after
/// 20 ms pauses, alternating in one process; level at one thread).
const PARALLEL_ZERO_BYTES: usize = 1 << 18;

/// A zeroed buffer of `n` words.
pub(crate) fn word_buffer(n: usize) -> Vec<AtomicU64> {
    // same size and alignment: the collect reuses the allocation
    parallel::zeros_from::<u64>(n, PARALLEL_ZERO_BYTES).into_iter().map(AtomicU64::new).collect()
}

/// Radix-sorts `words` (built with `plan`) by key, stably, using `scratch` (same length), one
/// task per range of `ranges` (from [`sort_ranges`], passed in so that a concurrent
/// `set_num_threads` cannot change the split between counting and scattering). `first_hist` are
/// the per-task histograms of digit 0 over `ranges` when the caller counted them while building
/// the words. Returns `(sorted, spare)`.
pub(crate) fn sort_words(
    words: Vec<AtomicU64>,
    scratch: Vec<AtomicU64>,
    plan: &WordPlan,
    ranges: &[Range<usize>],
    first_hist: Option<Vec<Hist>>,
) -> (Vec<AtomicU64>, Vec<AtomicU64>) {
    let n = words.len();
    sort_segments(words, scratch, plan, ranges, first_hist, n)
}

/// [`sort_words`] of the words in `segments` of `words` only (one segment per task, in order, with
/// gaps between them allowed; `first_hist` counted over them), `total` words in all: the sorted
/// words end up in the first `total` positions of the returned `sorted` buffer. Both buffers hold
/// at least the segments' extent.
pub(crate) fn sort_segments(
    mut words: Vec<AtomicU64>,
    mut scratch: Vec<AtomicU64>,
    plan: &WordPlan,
    segments: &[Range<usize>],
    mut first_hist: Option<Vec<Hist>>,
    total: usize,
) -> (Vec<AtomicU64>, Vec<AtomicU64>) {
    debug_assert_eq!(segments.iter().map(|r| r.len()).sum::<usize>(), total);
    let compact = segments.iter().scan(0, |at, r| Some(std::mem::replace(at, r.end) == r.start)).all(|c| c);
    if plan.passes == 0 && !compact {
        // no digit to sort by (one key): only close the gaps
        let mut at = 0;
        for r in segments {
            for w in &words[r.clone()] {
                scratch[at].store(w.load(Relaxed), Relaxed);
                at += 1;
            }
        }
        return (scratch, words);
    }
    let later = sort_ranges(total);
    for p in 0..plan.passes {
        let ranges = if p == 0 { segments } else { &later[..] };
        let digit = plan.digit(p);
        let hists = first_hist.take().unwrap_or_else(|| {
            parallel::map_tasks(ranges.len(), |t| {
                let mut h: Hist = new_hist();
                words[ranges[t].clone()].iter().for_each(|w| h[WordPlan::bucket(w.load(Relaxed), digit)] += 1);
                h
            })
        });
        let mut starts = hists.clone();
        let mut sum = 0u32;
        for b in 0..=digit.1 as usize {
            for (s, h) in starts.iter_mut().zip(&hists) {
                s[b] = sum;
                sum += h[b];
            }
        }
        // slices, not `&Vec`s: the stores cannot move a slice's pointer and length, so they stay
        // in registers instead of being reloaded from the vector after every store
        let (src, dst): (&[AtomicU64], &[AtomicU64]) = (&words, &scratch);
        parallel::for_each_owned(starts, |t, mut off| {
            for w in &src[ranges[t].clone()] {
                let w = w.load(Relaxed);
                let b = WordPlan::bucket(w, digit);
                let o = off[b];
                off[b] = o + 1;
                dst[o as usize].store(w, Relaxed);
            }
        });
        std::mem::swap(&mut words, &mut scratch);
    }
    (words, scratch)
}

/// The task split of [`sort_words`] (callers that count the first histogram use it too).
pub(crate) fn sort_ranges(n: usize) -> Vec<Range<usize>> {
    parallel::task_ranges(n, MIN_TASK)
}

/// Runs of equal keys in sorted words, split into one piece per task at run boundaries.
pub(crate) struct Runs {
    /// Sorted positions of each task; every piece starts a run.
    pub pieces: Vec<Range<usize>>,
    /// Number of runs (distinct keys) in each piece.
    pub counts: Vec<usize>,
}

impl Runs {
    pub fn new(sorted: &[AtomicU64], plan: &WordPlan) -> Runs {
        let n = sorted.len();
        let key = |j: usize| plan.dense(sorted[j].load(Relaxed));
        let mut cuts: Vec<usize> = sort_ranges(n).iter().map(|r| r.start).collect();
        for c in cuts.iter_mut().skip(1) {
            while *c < n && key(*c) == key(*c - 1) {
                *c += 1;
            }
        }
        cuts.push(n);
        let pieces: Vec<Range<usize>> = cuts.windows(2).map(|w| w[0]..w[1]).collect();
        let counts = parallel::map_tasks(pieces.len(), |t| {
            let r = pieces[t].clone();
            if r.is_empty() {
                return 0;
            }
            let mut prev = key(r.start);
            let mut runs = 1;
            for w in &sorted[r.start + 1..r.end] {
                let d = plan.dense(w.load(Relaxed));
                runs += (d != prev) as usize;
                prev = d;
            }
            runs
        });
        Runs { pieces, counts }
    }
}

/// Splits `out` into consecutive pieces of the given lengths.
pub(crate) fn split_lengths<'a, T>(mut out: &'a mut [T], lens: &[usize]) -> Vec<&'a mut [T]> {
    lens.iter()
        .map(|&l| {
            let (a, b) = std::mem::take(&mut out).split_at_mut(l);
            out = b;
            a
        })
        .collect()
}

/// Keys in ascending order together with the permutation that sorts them
/// (`sorted[j] == keys[perm[j]]`, ties in input order).
pub(crate) struct Sorted {
    pub keys: Vec<u64>,
    pub perm: Vec<u32>,
}

/// The words of `keys`, their plan and layout, and the first digit's histograms; `None` when
/// key and index do not fit one word.
type Words = (Vec<AtomicU64>, WordPlan, DenseLayout, Vec<Range<usize>>, Vec<Hist>);

/// Below this many keys a comparison sort beats building radix words.
const MIN_RADIX: usize = 64;

/// The words of `keys` (see [`Words`]); `None` for fewer than [`MIN_RADIX`] keys (so never for an
/// empty slice, whose field range is empty) or when key and index do not fit one word.
fn build_words(keys: &[u64]) -> Option<Words> {
    if keys.len() < MIN_RADIX {
        return None;
    }
    let layout = DenseLayout::new(&FieldRange::of_keys(keys));
    words_of(keys.len(), layout, |i| layout.dense(keys[i]))
}

/// The words of `n` elements whose dense keys `dense(i)` fit `layout`, and the first digit's
/// histograms per task of [`sort_ranges`]; `None` when key and index do not fit one word.
fn words_of(n: usize, layout: DenseLayout, dense: impl Fn(usize) -> u64 + Sync) -> Option<Words> {
    let plan = WordPlan::new(n, layout.bits)?;
    let words = word_buffer(n);
    let ranges = sort_ranges(n);
    let digit = plan.digit(0);
    // two histograms in turn: sorted or scan-ordered input puts runs of equal digits next to
    // each other, which would chain every increment on the one before through memory
    let hist = parallel::map_tasks(ranges.len(), |t| {
        let (mut h, mut h2): (Hist, Hist) = (new_hist(), new_hist());
        let r = ranges[t].clone();
        let mut i = r.start;
        while i + 1 < r.end {
            let (w, w2) = (plan.word(dense(i), i), plan.word(dense(i + 1), i + 1));
            words[i].store(w, Relaxed);
            words[i + 1].store(w2, Relaxed);
            h[WordPlan::bucket(w, digit)] += 1;
            h2[WordPlan::bucket(w2, digit)] += 1;
            i += 2;
        }
        if i < r.end {
            let w = plan.word(dense(i), i);
            words[i].store(w, Relaxed);
            h[WordPlan::bucket(w, digit)] += 1;
        }
        h.iter_mut().zip(h2.iter()).for_each(|(a, b)| *a += b);
        h
    });
    Some((words, plan, layout, ranges, hist))
}

/// Sorts coordinate keys (at most `u32::MAX` of them), stable.
pub(crate) fn argsort(keys: &[u64]) -> Sorted {
    match build_words(keys) {
        Some(words) => sorted_of_words(words),
        None => comparison_argsort(keys),
    }
}

/// [`argsort`] of the keys of coordinate rows (checked with [`crate::check_coords`]) whose fields
/// span `range` ([`FieldRange::of_coords`]): the words are made from the rows, without packing
/// every row into a key and taking the keys' range first (two passes of a small map's sort).
pub(crate) fn argsort_coords(coords: &[[i32; 4]], range: &FieldRange) -> Sorted {
    let layout = DenseLayout::new(range);
    let words = if coords.len() >= MIN_RADIX { words_of(coords.len(), layout, |i| layout.dense_of_coords(coords[i])) } else { None };
    match words {
        Some(words) => sorted_of_words(words),
        None => argsort(&crate::key::pack_all(coords)),
    }
}

/// The distinct rows among `row(0..n)` (checked coordinates whose fields span `range`, from
/// [`FieldRange::of_coords`]) in ascending order, their counts, and each row's index among them:
/// [`unique`] without packing every row into a key and taking the keys' range first, with the
/// rows read straight off the sorted words (no unpacking pass).
pub(crate) fn unique_rows(n: usize, range: &FieldRange, row: impl Fn(usize) -> [i32; 4] + Sync) -> (Vec<[i32; 4]>, Vec<u32>, Vec<i64>) {
    let layout = DenseLayout::new(range);
    let words = if n >= 64 { words_of(n, layout, |i| layout.dense_of_coords(row(i))) } else { None };
    let Some((words, plan, layout, ranges, hist)) = words else {
        let u = unique(&(0..n).map(|i| crate::key::pack_unchecked(row(i))).collect::<Vec<u64>>());
        return (u.keys.iter().map(|&k| crate::key::unpack_key(k)).collect(), u.counts, u.inverse);
    };
    let (sorted, spare) = sort_words(words, word_buffer(n), &plan, &ranges, Some(hist));
    unique_sorted(&sorted, &plan, spare, |d| layout.coords_of(d))
}

/// Sorts the words and reads keys and permutation off them.
fn sorted_of_words((words, plan, layout, ranges, hist): Words) -> Sorted {
    let n = words.len();
    debug_assert!(n <= u32::MAX as usize, "the permutation is u32");
    let (sorted, _) = sort_words(words, word_buffer(n), &plan, &ranges, Some(hist));
    let chunk = parallel::chunk_len(n, MIN_TASK);
    // each task zeroes its pieces of keys and permutation just before filling them (a 3^3 map of
    // 25-32k shuffled rows: 0.97-0.99x the time at two threads, paired in one process)
    let (keys, perm) = parallel::zeroed_chunks2(n, chunk, n, chunk, |t, k: &mut [u64], p: &mut [u32]| {
        for ((k, p), w) in k.iter_mut().zip(p.iter_mut()).zip(&sorted[t * chunk..]) {
            let w = w.load(Relaxed);
            *k = layout.key(plan.dense(w));
            *p = plan.index(w) as u32;
        }
    });
    Sorted { keys, perm }
}

fn comparison_argsort(keys: &[u64]) -> Sorted {
    let mut pairs: Vec<(u64, u32)> = keys.iter().enumerate().map(|(i, &k)| (k, i as u32)).collect();
    pairs.sort_unstable();
    Sorted { keys: pairs.iter().map(|p| p.0).collect(), perm: pairs.iter().map(|p| p.1).collect() }
}

/// Unique keys in ascending order, the row of each input key among them, and how often each
/// occurs.
pub(crate) struct Unique {
    pub keys: Vec<u64>,
    pub inverse: Vec<i64>,
    pub counts: Vec<u32>,
}

/// Sorts and de-duplicates `keys`.
pub(crate) fn unique(keys: &[u64]) -> Unique {
    let n = keys.len();
    let Some((words, plan, layout, ranges, hist)) = build_words(keys) else {
        return unique_of_sorted(&comparison_argsort(keys));
    };
    let (sorted, spare) = sort_words(words, word_buffer(n), &plan, &ranges, Some(hist));
    let (keys, counts, inverse) = unique_sorted(&sorted, &plan, spare, |d| layout.key(d));
    Unique { keys, inverse, counts }
}

/// The distinct keys of sorted words (`make(dense key)` for each), how many words have each, and
/// for every element index the row of its key, written into `inverse` (one slot per index;
/// slots of indices that do not occur keep their value). In parallel, one piece per task.
pub(crate) fn unique_sorted<K, F>(sorted: &[AtomicU64], plan: &WordPlan, inverse: Vec<AtomicU64>, make: F) -> (Vec<K>, Vec<u32>, Vec<i64>)
where
    K: Copy + Default + Send,
    F: Fn(u64) -> K + Sync,
{
    let (keys, counts) = unique_sorted_into(sorted, plan, &inverse, make, |_| 1);
    // Same size and alignment: the collect reuses the allocation.
    (keys, counts, inverse.into_iter().map(|a| a.into_inner() as i64).collect())
}

/// [`unique_sorted`] writing the rows into `inverse` in place, with each element counted as
/// `weight(element index)` (a run of equal points stands for `weight` of them).
pub(crate) fn unique_sorted_into<K, F, W>(sorted: &[AtomicU64], plan: &WordPlan, inverse: &[AtomicU64], make: F, weight: W) -> (Vec<K>, Vec<u32>)
where
    K: Copy + Default + Send,
    F: Fn(u64) -> K + Sync,
    W: Fn(usize) -> u32 + Sync,
{
    let runs = Runs::new(sorted, plan);
    let first: Vec<usize> = runs.counts.iter().scan(0, |s, &c| Some(std::mem::replace(s, *s + c))).collect();
    // (`sorted` and `inverse` are slices, not `&Vec`s, so that the stores leave their pointers in
    // registers.) Each task zeroes its own pieces of keys and counts just before filling them,
    // instead of one memset of both on the caller's thread first (1.5 MB at 77k voxels).
    parallel::zeroed_pieces2(&runs.counts, &runs.counts, |t, uk: &mut [K], cn: &mut [u32]| {
        let r = runs.pieces[t].clone();
        if r.is_empty() {
            return;
        }
        let mut prev = plan.dense(sorted[r.start].load(Relaxed));
        let mut v = 0usize; // run index within the piece
        let mut count = 0u32;
        uk[0] = make(prev);
        let mut row = first[t] as u64;
        for w in &sorted[r.clone()] {
            let w = w.load(Relaxed);
            let d = plan.dense(w);
            if d != prev {
                cn[v] = count;
                count = 0;
                v += 1;
                row += 1;
                uk[v] = make(d);
                prev = d;
            }
            let i = plan.index(w);
            count += weight(i);
            inverse[i].store(row, Relaxed);
        }
        cn[v] = count;
    })
}

fn unique_of_sorted(sorted: &Sorted) -> Unique {
    let mut out = Unique { keys: Vec::new(), inverse: vec![0; sorted.keys.len()], counts: Vec::new() };
    for (&key, &j) in sorted.keys.iter().zip(&sorted.perm) {
        if out.keys.last() != Some(&key) {
            out.keys.push(key);
            out.counts.push(0);
        }
        *out.counts.last_mut().expect("pushed above") += 1;
        out.inverse[j as usize] = (out.keys.len() - 1) as i64;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn check(keys: &[u64]) {
        let s = argsort(keys);
        let mut expect: Vec<(u64, u32)> = keys.iter().enumerate().map(|(i, &k)| (k, i as u32)).collect();
        expect.sort();
        assert_eq!(s.perm, expect.iter().map(|e| e.1).collect::<Vec<_>>());
        assert_eq!(s.keys, expect.iter().map(|e| e.0).collect::<Vec<_>>());
        let u = unique(keys);
        let b = unique_of_sorted(&comparison_argsort(keys));
        assert_eq!((u.keys, u.inverse, u.counts), (b.keys, b.inverse, b.counts));
    }

    #[test]
    fn coordinate_rows_sort_as_their_keys() {
        let mut rng = crate::test_utils::Lcg::new(21);
        for (n, span, batches) in [(1usize, 3u32, 1u32), (40, 5, 2), (5000, 200, 3), (70_000, 4000, 2), (3000, 1 << 17, 1)] {
            let c: Vec<[i32; 4]> = (0..n)
                .map(|_| [(rng.next() % batches) as i32, (rng.next() % span) as i32 - span as i32 / 2, (rng.next() % span) as i32, -((rng.next() % 7) as i32)])
                .collect();
            let (lo, hi) = c.iter().fold(([i32::MAX; 4], [i32::MIN; 4]), |(lo, hi), r| (std::array::from_fn(|f| lo[f].min(r[f])), std::array::from_fn(|f| hi[f].max(r[f]))));
            for t in [1, 2] {
                crate::set_num_threads(t);
                let got = argsort_coords(&c, &FieldRange::of_coords(lo, hi));
                let want = argsort(&crate::key::pack_all(&c));
                assert_eq!((got.keys, got.perm), (want.keys, want.perm), "{n} rows spanning {span}");
            }
        }
        crate::set_num_threads(2);
    }

    #[test]
    fn wide_keys_fall_back_to_comparison() {
        check(&[u64::MAX, 0, 5, u64::MAX, 1 << 63, 3]);
        let big: Vec<u64> = (0..5000u64).map(|i| i.wrapping_mul(0x9E37_79B9_7F4A_7C15)).collect();
        check(&big);
    }

    #[test]
    fn large_sorts_match_at_any_thread_count() {
        let mut rng = crate::test_utils::Lcg::new(9);
        let key = |rng: &mut crate::test_utils::Lcg| crate::key::pack_unchecked([(rng.next() % 3) as i32, (rng.next() % 3000) as i32 - 1500, (rng.next() % 3000) as i32, (rng.next() % 60) as i32 - 30]);
        let keys: Vec<u64> = (0..200_000).map(|_| key(&mut rng)).collect();
        for t in [1, 2, 3] {
            crate::set_num_threads(t);
            check(&keys);
            check(&keys[..70_001]);
            check(&keys[..20_001]); // two tasks of at least MIN_TASK at two and three threads
        }
        crate::set_num_threads(2);
    }

    #[test]
    fn wide_digits_save_a_pass_on_large_inputs_only() {
        let passes = |n: usize, bits: u32| WordPlan::new(n, bits).expect("fits").passes;
        assert_eq!([passes(1 << 14, 13), passes(1 << 14, 25), passes(1 << 14, 31), passes(1 << 14, 36)], [1, 2, 3, 3]);
        assert_eq!([passes(1000, 13), passes(1000, 25), passes(1000, 36)], [2, 3, 4]);
        // 13-bit, 25-bit and 36-bit keys sorted with wide digits (one, two and three passes)
        let mut rng = crate::test_utils::Lcg::new(4);
        for (xs, ys, zs) in [(1u32, 1u32, 1u32 << 13), (1 << 9, 1 << 9, 100), (1 << 13, 1 << 13, 1000)] {
            let keys: Vec<u64> = (0..40_000)
                .map(|_| crate::key::pack_unchecked([0, (rng.next() % xs) as i32 - 7, (rng.next() % ys) as i32, (rng.next() % zs) as i32 - 50]))
                .collect();
            for t in [1, 2] {
                crate::set_num_threads(t);
                check(&keys);
            }
        }
        crate::set_num_threads(2);
    }

    proptest! {
        #[test]
        fn argsort_is_a_stable_sort(keys in prop::collection::vec(0u64..5000, 0..3000), base in 0u64..(1 << 40)) {
            let keys: Vec<u64> = keys.iter().map(|k| k + base).collect();
            check(&keys);
        }
    }
}
