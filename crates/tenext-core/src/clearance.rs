//! Cell bitmaps that decide most of the planner's disc and swept-disc tests for one radius.
//!
//! The RRT asks, thousands of times per plan, whether a disc of radius `r` (robot plus margin)
//! holds an obstacle point, and whether the disc swept along a short edge does. Far from every
//! obstacle, or right on top of one, the answer follows from which cells of a grid hold obstacle
//! points; only the band around the obstacles needs the exact k-d tree test. A [`ClearanceMask`]
//! holds two bitmaps for one `r`, both dilations of the obstacle cells, and answers only where
//! they decide, so the planner's answers stay exactly those of the k-d tree.
//!
//! Cells are `r / 4` wide, and the kernels below are integer tests on cell offsets. The mask is
//! built from the k-d tree's leaves (a few thousand boxes, not every point: per point the build
//! cost more than a median plan saves): a small leaf box marks its rectangle of cells as possibly
//! held and the cell of one of its points as held; a wide one marks its points' cells. A point is
//! counted in the cell its coordinates floor to; a coordinate that rounds into the neighbouring
//! cell is covered by widening every kernel by one cell.

use crate::spatial::KdTree;

/// Cells per `r` along an axis: the cell side is `r / CELLS_PER_RADIUS`.
const CELLS_PER_RADIUS: i64 = 4;

/// The radius squared in squared cells.
const RADIUS2_CELLS: i64 = CELLS_PER_RADIUS * CELLS_PER_RADIUS;

/// Offsets reach at most this many cells from the centre in either kernel.
const REACH: i64 = CELLS_PER_RADIUS + 2;

/// A leaf box at most this many cells wide on both axes marks its whole rectangle as near
/// (a leaf holds a few points close together); a wider one marks the cells of its points.
const BOX_CELLS: usize = 4;

/// Most cells a mask holds (4M, 512 KB per bitmap): a larger plan region leaves every test exact.
const MAX_CELLS: usize = 1 << 22;

/// The near and hit dilations of the obstacle cells over a region (see the module docs).
#[derive(Debug, Clone)]
pub(crate) struct ClearanceMask {
    lo: [f64; 2],
    inv_cell: f64,
    n: [i64; 2],
    /// Words per row (rows run along y, bits along x).
    words: usize,
    /// A set bit: an obstacle point may lie within `r` of some point of the cell.
    near: Vec<u64>,
    /// A set bit: an obstacle point lies within `r` of every point of the cell.
    hit: Vec<u64>,
}

/// Whether offset `(dx, dy)` (cells) can hold an obstacle point within `r` of a point of the
/// centre cell, conservatively: the least distance between two cells that far apart, less one
/// cell per axis for rounding, is `max(0, |d| - 2)` cells per axis, and on each axis alone it
/// must be below `r` (a square, slightly more than the disc, that dilates in one pass per axis).
fn near_kernel(dx: i64, dy: i64) -> bool {
    let gap = |d: i64| (d.abs() - 2).max(0);
    gap(dx) < CELLS_PER_RADIUS && gap(dy) < CELLS_PER_RADIUS
}

/// Whether an obstacle point anywhere in the cell at offset `(dx, dy)` is within `r` of every
/// point of the centre cell: the farthest distance, plus one cell per axis for rounding,
/// `|d| + 2` cells, is below `r`.
fn hit_kernel(dx: i64, dy: i64) -> bool {
    let span = |d: i64| d.abs() + 2;
    span(dx) * span(dx) + span(dy) * span(dy) < RADIUS2_CELLS
}

impl ClearanceMask {
    /// The mask for radius `r` over the points of `obstacles` (xy), deciding queries inside
    /// `region` `[xmin, xmax, ymin, ymax]`. `None` when `r` is not positive and finite, or the
    /// region needs more than [`MAX_CELLS`] cells.
    pub(crate) fn new(obstacles: &KdTree<2>, r: f64, region: [f64; 4]) -> Option<Self> {
        if !(r.is_finite() && r > 0.0) || region.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let cell = r / CELLS_PER_RADIUS as f64;
        // Pad by the kernels' reach plus one cell, so that every disc around a decided query lies
        // inside the mask, whose points are all recorded.
        let pad = (REACH + 2) as f64 * cell;
        let lo = [region[0] - pad, region[2] - pad];
        let span = [region[1] - region[0] + 2.0 * pad, region[3] - region[2] + 2.0 * pad];
        let n = span.map(|s| (s / cell).ceil());
        if !(n[0] >= 1.0 && n[1] >= 1.0 && n[0] * n[1] <= MAX_CELLS as f64) {
            return None;
        }
        let n = n.map(|v| v as i64);
        let words = (n[0] as usize).div_ceil(64);
        let rows = n[1] as usize;
        let mut mask = ClearanceMask { lo, inv_cell: 1.0 / cell, n, words, near: Vec::new(), hit: Vec::new() };
        // `maybe`: cells that may hold a point (whole leaf boxes); `held`: cells that do
        let (mut maybe, mut held) = (vec![0u64; words * rows], vec![0u64; words * rows]);
        let mark = |bits: &mut [u64], ix: usize, iy: usize| bits[iy * words + (ix >> 6)] |= 1 << (ix & 63);
        for (blo, bhi, pts) in obstacles.leaves() {
            let (x0, y0) = mask.clamped_cell(blo);
            let (x1, y1) = mask.clamped_cell(bhi);
            let small = x1 - x0 < BOX_CELLS && y1 - y0 < BOX_CELLS;
            for (j, p) in pts.iter().enumerate() {
                if j > 0 && small {
                    break; // one point is enough to prove its cell held
                }
                if let Some((ix, iy)) = mask.cell_of(*p, 0) {
                    mark(&mut held, ix, iy);
                    mark(&mut maybe, ix, iy);
                }
            }
            if small {
                for row in maybe[y0 * words..(y1 + 1) * words].chunks_exact_mut(words) {
                    mark_span(row, x0, x1);
                }
            }
        }
        mask.near = mask.dilate(&maybe, near_kernel);
        mask.hit = mask.dilate(&held, hit_kernel);
        Some(mask)
    }

    /// The cell of `p` clamped into the mask (NaN to 0): the rectangle of a leaf box that pokes
    /// out of the mask ends at its border cells, which no decided query is near.
    #[inline]
    fn clamped_cell(&self, p: [f64; 2]) -> (usize, usize) {
        let c = |a: usize| ((p[a] - self.lo[a]) * self.inv_cell).clamp(0.0, (self.n[a] - 1) as f64) as usize;
        (c(0), c(1))
    }

    /// Scaled by the inverse cell side (the same product for points and queries, so the cells
    /// agree; the kernels' one-cell widening covers its rounding), checked, then truncated, which
    /// floors a value that is not negative.
    #[inline]
    fn cell_of(&self, p: [f64; 2], margin: i64) -> Option<(usize, usize)> {
        let c = [(p[0] - self.lo[0]) * self.inv_cell, (p[1] - self.lo[1]) * self.inv_cell];
        let inside = |a: usize| c[a] >= margin as f64 && c[a] < (self.n[a] - margin) as f64;
        (inside(0) && inside(1)).then(|| (c[0] as usize, c[1] as usize))
    }

    #[inline]
    fn bit(bits: &[u64], words: usize, ix: usize, iy: usize) -> bool {
        bits[iy * words + (ix >> 6)] >> (ix & 63) & 1 == 1
    }

    /// `out` cell `c` is set when `kernel(d)` holds for an occupied cell `c + d`. Each kernel is
    /// symmetric and its rows are intervals `-w..=w` whose width does not grow with `|dy|`, so
    /// it is the union of rectangles `|dx| <= w, |dy| <= k(w)` over its distinct widths: one
    /// vertical and one horizontal spread each.
    fn dilate(&self, occupied: &[u64], kernel: fn(i64, i64) -> bool) -> Vec<u64> {
        let (words, rows) = (self.words, self.n[1] as usize);
        let mut out = vec![0u64; words * rows];
        let mut scratch = Vec::new();
        for (w, k) in rectangles(kernel) {
            let mut rect = occupied.to_vec();
            spread_rows(&mut rect, words, k as usize, &mut scratch);
            for row in rect.chunks_exact_mut(words) {
                spread_bits(row, w as u32);
            }
            for (o, r) in out.iter_mut().zip(&rect) {
                *o |= r;
            }
        }
        out
    }

    /// `Some(true)` when no obstacle point is within `r` of `p`, `Some(false)` when one is, and
    /// `None` when only the exact test can tell.
    #[inline]
    pub(crate) fn disc_free(&self, p: [f64; 2]) -> Option<bool> {
        let (ix, iy) = self.cell_of(p, REACH + 1)?;
        if Self::bit(&self.hit, self.words, ix, iy) {
            return Some(false);
        }
        (!Self::bit(&self.near, self.words, ix, iy)).then_some(true)
    }

    /// True when no obstacle point is within `r` of any point of the segment `a -> b`: every cell
    /// of the segment's bounding box is clear of the near bitmap (every point of the segment
    /// lies in one of those cells). False means unknown (the exact test decides).
    pub(crate) fn segment_free(&self, a: [f64; 2], b: [f64; 2]) -> bool {
        let lo = [a[0].min(b[0]), a[1].min(b[1])];
        let hi = [a[0].max(b[0]), a[1].max(b[1])];
        let (Some((x0, y0)), Some((x1, y1))) = (self.cell_of(lo, REACH + 1), self.cell_of(hi, REACH + 1)) else {
            return false;
        };
        if (x1 - x0 + 1) * (y1 - y0 + 1) > 64 {
            return false; // a long edge: the exact test is cheaper than the cells
        }
        (y0..=y1).all(|iy| (x0..=x1).all(|ix| !Self::bit(&self.near, self.words, ix, iy)))
    }
}

/// Sets bits `x0..=x1` of a multi-word row (`x0 <= x1 < 64 * row.len()`).
fn mark_span(row: &mut [u64], x0: usize, x1: usize) {
    let ones_from = |b: usize| u64::MAX << (b & 63);
    let ones_to = |b: usize| u64::MAX >> (63 - (b & 63));
    let (w0, w1) = (x0 >> 6, x1 >> 6);
    if w0 == w1 {
        row[w0] |= ones_from(x0) & ones_to(x1);
        return;
    }
    row[w0] |= ones_from(x0);
    for w in &mut row[w0 + 1..w1] {
        *w = u64::MAX;
    }
    row[w1] |= ones_to(x1);
}

/// The rectangles `(w, k)` (half-widths in x and y) whose union is `kernel` (see
/// [`ClearanceMask::dilate`]).
fn rectangles(kernel: fn(i64, i64) -> bool) -> Vec<(i64, i64)> {
    let width = |dy: i64| (0..=REACH).rev().find(|&dx| kernel(dx, dy));
    let mut out: Vec<(i64, i64)> = Vec::new();
    for dy in 0..=REACH {
        let Some(w) = width(dy) else { break };
        match out.last_mut() {
            Some(last) if last.0 == w => last.1 = dy,
            _ => out.push((w, dy)),
        }
    }
    out
}

/// Row `y` becomes the OR of rows `y - k ..= y + k` (those that exist), by doubling spans;
/// `scratch` is any buffer (resized to `bits`).
fn spread_rows(bits: &mut [u64], words: usize, k: usize, scratch: &mut Vec<u64>) {
    let mut covered = 0;
    while covered < k {
        let s = (covered + 1).min(k - covered);
        scratch.clear();
        scratch.extend_from_slice(bits);
        let shift = (s * words).min(bits.len());
        let n = bits.len();
        for (b, a) in bits[shift..].iter_mut().zip(&scratch[..n - shift]) {
            *b |= a;
        }
        for (b, a) in bits[..n - shift].iter_mut().zip(&scratch[shift..]) {
            *b |= a;
        }
        covered += s;
    }
}

/// Bit `i` of the multi-word row (bit `i % 64` of word `i / 64`) becomes the OR of bits
/// `i - w ..= i + w`, by doubling spans (`w < 64`).
fn spread_bits(row: &mut [u64], w: u32) {
    let mut covered = 0;
    while covered < w {
        let s = (covered + 1).min(w - covered);
        let mut carry_up = 0u64;
        for j in 0..row.len() {
            let x = row[j];
            let next = row.get(j + 1).copied().unwrap_or(0);
            row[j] = x | x << s | carry_up | x >> s | next << (64 - s);
            carry_up = x >> (64 - s);
        }
        covered += s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_utils::Lcg;
    use proptest::prelude::*;

    fn brute_disc(pts: &[[f64; 2]], p: [f64; 2], r: f64) -> bool {
        pts.iter().all(|x| (x[0] - p[0]) * (x[0] - p[0]) + (x[1] - p[1]) * (x[1] - p[1]) >= r * r)
    }

    fn seg_d2(a: [f64; 2], b: [f64; 2], x: [f64; 2]) -> f64 {
        let d = [b[0] - a[0], b[1] - a[1]];
        let len2 = d[0] * d[0] + d[1] * d[1];
        let t = if len2 > 0.0 { (((x[0] - a[0]) * d[0] + (x[1] - a[1]) * d[1]) / len2).clamp(0.0, 1.0) } else { 0.0 };
        let q = [a[0] + t * d[0] - x[0], a[1] + t * d[1] - x[1]];
        q[0] * q[0] + q[1] * q[1]
    }

    #[test]
    fn kernels_are_intervals_within_reach() {
        for kernel in [near_kernel as fn(i64, i64) -> bool, hit_kernel] {
            for dy in -REACH - 2..=REACH + 2 {
                let row: Vec<i64> = (-REACH - 2..=REACH + 2).filter(|&dx| kernel(dx, dy)).collect();
                assert!(row.iter().all(|d| d.abs() <= REACH), "{row:?}");
                if let (Some(&a), Some(&b)) = (row.first(), row.last()) {
                    assert_eq!((a, row.len() as i64), (-b, 2 * b + 1), "row {dy} is a symmetric interval");
                }
            }
        }
        assert!(hit_kernel(0, 0) && !near_kernel(REACH, 0));
    }

    #[test]
    fn spreads_equal_brute_force() {
        let mut rng = Lcg::new(3);
        let (words, rows) = (3usize, 9usize);
        let get = |b: &[u64], x: usize, y: usize| b[y * words + x / 64] >> (x % 64) & 1 == 1;
        for w in [0u32, 1, 2, 3, 5, 6] {
            let bits: Vec<u64> = (0..words * rows).map(|_| if rng.uniform(0.0, 1.0) < 0.5 { 1u64 << (rng.uniform(0.0, 63.99) as u32) } else { 0 }).collect();
            let mut h = bits.clone();
            for row in h.chunks_exact_mut(words) {
                spread_bits(row, w);
            }
            let mut v = bits.clone();
            spread_rows(&mut v, words, w as usize, &mut Vec::new());
            for y in 0..rows {
                for x in 0..64 * words {
                    let near = |d: usize, i: usize, n: usize| i.saturating_sub(d)..=(i + d).min(n - 1);
                    assert_eq!(get(&h, x, y), near(w as usize, x, 64 * words).any(|x2| get(&bits, x2, y)), "h w {w} x {x} y {y}");
                    assert_eq!(get(&v, x, y), near(w as usize, y, rows).any(|y2| get(&bits, x, y2)), "v k {w} x {x} y {y}");
                }
            }
        }
    }

    #[test]
    fn mark_span_sets_exactly_the_span() {
        for (x0, x1) in [(0, 0), (3, 9), (60, 70), (63, 64), (0, 191), (64, 127), (5, 130)] {
            let mut row = [0u64; 3];
            mark_span(&mut row, x0, x1);
            for x in 0..192 {
                assert_eq!(row[x / 64] >> (x % 64) & 1 == 1, (x0..=x1).contains(&x), "span {x0}..={x1}, bit {x}");
            }
        }
    }

    #[test]
    fn rectangles_cover_the_kernels() {
        for kernel in [near_kernel as fn(i64, i64) -> bool, hit_kernel] {
            let rects = rectangles(kernel);
            for dy in -REACH - 2..=REACH + 2 {
                for dx in -REACH - 2..=REACH + 2 {
                    let inside = rects.iter().any(|&(w, k)| dx.abs() <= w && dy.abs() <= k);
                    assert_eq!(inside, kernel(dx, dy), "({dx}, {dy}) in {rects:?}");
                }
            }
        }
        assert_eq!(rectangles(hit_kernel), vec![(1, 0), (0, 1)]);
    }

    /// Clouds of clusters and lone points, queries anywhere (also at cell borders and outside the
    /// region): every decided answer is the brute-force one, and most queries are decided.
    fn check_cloud(seed: u64, r: f64) {
        let mut rng = Lcg::new(seed);
        let mut u = |lo: f64, hi: f64| rng.uniform(lo as f32, hi as f32) as f64;
        let mut pts = Vec::new();
        for _ in 0..12 {
            let c = [u(-9.0, 9.0), u(-9.0, 9.0)];
            let spread = u(0.0, 1.5);
            for _ in 0..40 {
                pts.push([c[0] + u(-spread, spread), c[1] + u(-spread, spread)]);
            }
        }
        for _ in 0..30 {
            pts.push([u(-12.0, 12.0), u(-12.0, 12.0)]);
        }
        let region = [-10.0, 10.0, -10.0, 10.0];
        let mask = ClearanceMask::new(&KdTree::new(&pts).unwrap(), r, region).unwrap();
        let cell = r / CELLS_PER_RADIUS as f64;
        let mut decided = 0;
        let total = 3000;
        for i in 0..total {
            let mut p = [u(-11.0, 11.0), u(-11.0, 11.0)];
            if i % 4 == 0 {
                // on a cell border, or a hair either side of one
                p[i % 2] = mask.lo[i % 2] + (((p[i % 2] - mask.lo[i % 2]) / cell).round() + [0.0, 1e-12, -1e-12][i % 3]) * cell;
            }
            if let Some(free) = mask.disc_free(p) {
                decided += 1;
                assert_eq!(free, brute_disc(&pts, p, r), "disc at {p:?}, r {r}");
            }
            let q = [p[0] + u(-0.7, 0.7), p[1] + u(-0.7, 0.7)];
            if mask.segment_free(p, q) {
                assert!(pts.iter().all(|&x| seg_d2(p, q, x) >= r * r), "segment {p:?} -> {q:?}, r {r}");
            }
        }
        assert!(decided > total / 2, "only {decided} of {total} queries decided");
    }

    #[test]
    fn decided_answers_equal_brute_force() {
        for (seed, r) in [(1, 0.45), (2, 0.3), (3, 0.8), (4, 0.45)] {
            check_cloud(seed, r);
        }
    }

    /// One small leaf (a tight cluster of up to 16 points, a single leaf bucket) probed just
    /// inside and just outside `r` of its points all around: a mask that under-marks a small
    /// leaf's cells calls some colliding discs free.
    #[test]
    fn discs_grazing_one_small_leaf_equal_brute_force() {
        let mut rng = Lcg::new(8);
        let mut u = |lo: f64, hi: f64| rng.uniform(lo as f32, hi as f32) as f64;
        let r = 0.45;
        let mut decided = 0;
        for _ in 0..50 {
            let c = [u(-3.0, 3.0), u(-3.0, 3.0)];
            let half = u(0.1, 0.19); // a box under BOX_CELLS cells of r / 4
            let pts: Vec<[f64; 2]> = (0..16).map(|_| [c[0] + u(-half, half), c[1] + u(-half, half)]).collect();
            let tree = KdTree::new(&pts).unwrap();
            assert_eq!(tree.leaves().count(), 1);
            let mask = ClearanceMask::new(&tree, r, [-5.0, 5.0, -5.0, 5.0]).unwrap();
            for x in &pts {
                for _ in 0..40 {
                    let angle = u(0.0, std::f64::consts::TAU);
                    let d = r * u(0.95, 1.0);
                    let p = [x[0] + d * angle.cos(), x[1] + d * angle.sin()];
                    if let Some(free) = mask.disc_free(p) {
                        decided += 1;
                        assert_eq!(free, brute_disc(&pts, p, r), "disc at {p:?}");
                    }
                }
            }
        }
        assert!(decided > 0);
    }

    #[test]
    fn undecidable_inputs_give_no_mask() {
        let pts = KdTree::new(&[[0.0, 0.0]]).unwrap();
        assert!(ClearanceMask::new(&pts, 0.0, [-1.0, 1.0, -1.0, 1.0]).is_none());
        assert!(ClearanceMask::new(&pts, f64::NAN, [-1.0, 1.0, -1.0, 1.0]).is_none());
        assert!(ClearanceMask::new(&pts, 1e-4, [-1e3, 1e3, -1e3, 1e3]).is_none(), "too many cells");
        let m = ClearanceMask::new(&pts, 0.45, [-1.0, 1.0, -1.0, 1.0]).unwrap();
        assert_eq!(m.disc_free([50.0, 0.0]), None, "outside the region");
        assert_eq!(m.disc_free([f64::NAN, 0.0]), None);
        assert_eq!(m.disc_free([0.0, 0.0]), Some(false));
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]
        #[test]
        fn decided_discs_match_brute_force(
            pts in proptest::collection::vec((-3.0f64..3.0, -3.0f64..3.0), 0..60),
            qs in proptest::collection::vec((-3.5f64..3.5, -3.5f64..3.5), 1..40),
            r in 0.05f64..1.5,
        ) {
            let pts: Vec<[f64; 2]> = pts.into_iter().map(|(x, y)| [x, y]).collect();
            let mask = ClearanceMask::new(&KdTree::new(&pts).unwrap(), r, [-3.0, 3.0, -3.0, 3.0]).unwrap();
            for (x, y) in qs {
                if let Some(free) = mask.disc_free([x, y]) {
                    prop_assert_eq!(free, brute_disc(&pts, [x, y], r));
                }
            }
        }
    }
}
