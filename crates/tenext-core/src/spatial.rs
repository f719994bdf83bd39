//! Spatial queries for navigation (DESIGN.md section 7): a k-d tree over 2-D or 3-D points with
//! k-nearest, radius and nearest-distance queries, disc and swept-disc collision checks, and the
//! support query that gives unknown space no height.
//!
//! The tree is built once in O(n log n) (median split on the widest axis of each node's box,
//! leaf buckets of at most [`LEAF_SIZE`] points) and stored as flat arrays: points in tree order,
//! their original indices, and nodes in pre-order with tight bounding boxes. The build splits
//! 16-byte items of `f32`-rounded order-preserving keys in place (no allocation per node), builds
//! the two halves of large subtrees in parallel into disjoint parts of the preallocated output
//! (the sizes of a median split are known in advance), and computes the boxes bottom-up from the
//! exact coordinates, so the tree is the same at any thread count. Every query is exact; boxes
//! only prune. Batched queries run on the crate's thread pool (large k-NN batches in a spatially
//! coherent order), and as every result depends only on its own query, outputs never depend on
//! the thread count or the order.
//!
//! Distances are compared as squared Euclidean distances `sum_a (q_a - p_a)^2`, summed in axis
//! order; reported distances are their square roots.
//!
//! ```
//! use tenext_core::KdTree;
//! let tree = KdTree::new(&[[0.0f64, 0.0], [1.0, 0.0], [0.0, 2.0]]).unwrap();
//! let near: Vec<usize> = tree.knn(&[0.9, 0.0], 2).unwrap().into_iter().map(|(i, _)| i).collect();
//! assert_eq!(near, vec![1, 0]);
//! assert_eq!(tree.radius(&[0.0, 0.0], 1.0).unwrap(), vec![0, 1]);
//! assert!(!tree.segment_free(&[-1.0, 1.0], &[1.0, 1.0], 1.5).unwrap()); // passes 1 m from all three
//! assert!(tree.segment_free(&[-1.0, 1.0], &[1.0, 1.0], 0.9).unwrap());
//! ```

use crate::error::{Error, Result};
use crate::parallel;
use crate::voxelize::Scalar;

/// The most points a leaf bucket holds.
pub const LEAF_SIZE: usize = 16;

/// The largest accepted coordinate magnitude (and radius), so that squared distances stay finite.
pub const SPATIAL_COORD_LIMIT: f64 = 1e150;

/// Marks a leaf in [`Node::right`].
const LEAF: u32 = u32::MAX;

/// One node of the tree: a tight box around points `start..end` (in tree order). An inner node's
/// left child is the next node (pre-order); its right child is `right`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Node<const D: usize> {
    lo: [f64; D],
    hi: [f64; D],
    start: u32,
    end: u32,
    right: u32,
}

/// A k-d tree over points of dimension `D` (2 or 3), with coordinates widened to `f64`.
///
/// Build with [`KdTree::new`]; indices in query results are rows of the input array.
#[derive(Debug, Clone)]
pub struct KdTree<const D: usize> {
    /// Points in tree order.
    pts: Vec<[f64; D]>,
    /// For every point in tree order, its row in the input.
    ids: Vec<u32>,
    /// Nodes in pre-order; empty for an empty tree.
    nodes: Vec<Node<D>>,
}

/// The result of [`KdTree::knn_batch`]: `k` neighbours per query (row-major, `queries * k`),
/// where `k = min(requested k, tree size)`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Knn {
    /// Neighbours per query.
    pub k: usize,
    /// Input rows of the neighbours, per query sorted by distance then index.
    pub indices: Vec<usize>,
    /// Their Euclidean distances.
    pub distances: Vec<f64>,
}

/// Whether `v` is finite and within [`SPATIAL_COORD_LIMIT`] (false for NaN).
#[inline]
pub(crate) fn coord_ok(v: f64) -> bool {
    v.abs() <= SPATIAL_COORD_LIMIT
}

/// Checks that every coordinate is finite and within [`SPATIAL_COORD_LIMIT`]; the error names
/// the first offending row.
pub(crate) fn check_rows<T: Scalar, const D: usize>(rows: &[[T; D]], what: &str) -> Result<()> {
    let bad = |p: &[T; D]| p.iter().any(|v| !coord_ok(v.to_f64()));
    if let Some(first) = rows.iter().position(bad) {
        let count = rows.iter().filter(|p| bad(p)).count();
        return Err(Error::invalid(format!(
            "{what}: {count} row(s) have non-finite coordinates (NaN or Inf) or coordinates beyond \
             +-{SPATIAL_COORD_LIMIT:e}; the first is row {first} = {:?}",
            rows[first].map(|v| v.to_f64())
        )));
    }
    Ok(())
}

/// Checks one point (a single query).
fn check_point<const D: usize>(p: &[f64; D], what: &str) -> Result<()> {
    if p.iter().any(|&v| !coord_ok(v)) {
        return Err(Error::invalid(format!("{what} = {p:?} is not finite (or beyond +-{SPATIAL_COORD_LIMIT:e})")));
    }
    Ok(())
}

/// Checks a radius: finite, `>= 0` and within [`SPATIAL_COORD_LIMIT`].
pub(crate) fn check_radius(r: f64, what: &str) -> Result<()> {
    if !(0.0..=SPATIAL_COORD_LIMIT).contains(&r) {
        return Err(Error::invalid(format!("{what} must be finite and >= 0, got {r}")));
    }
    Ok(())
}

#[inline]
fn dist2<const D: usize>(a: &[f64; D], b: &[f64; D]) -> f64 {
    let mut s = 0.0;
    for i in 0..D {
        let d = a[i] - b[i];
        s += d * d;
    }
    s
}

/// Squared distance from `q` to a box (0 inside). Summed in axis order like [`dist2`], so that it
/// never exceeds the computed distance to any point in the box (floating-point monotonicity).
#[inline]
fn box_dist2<const D: usize>(q: &[f64; D], lo: &[f64; D], hi: &[f64; D]) -> f64 {
    let mut s = 0.0;
    for i in 0..D {
        // Branch-free: at most one of the two gaps is positive (a box has lo <= hi).
        let d = fmax(fmax(lo[i] - q[i], q[i] - hi[i]), 0.0);
        s += d * d;
    }
    s
}

/// `max(a, b)` for non-NaN values, as a single `maxsd` (no NaN handling, unlike `f64::max`).
#[inline(always)]
fn fmax(a: f64, b: f64) -> f64 {
    if a > b {
        a
    } else {
        b
    }
}

/// Squared distance between two boxes (0 when they overlap): a lower bound of the distance
/// between any point of one and any point of the other.
#[inline]
fn box_box_dist2<const D: usize>(alo: &[f64; D], ahi: &[f64; D], blo: &[f64; D], bhi: &[f64; D]) -> f64 {
    let mut s = 0.0;
    for i in 0..D {
        let d = fmax(fmax(blo[i] - ahi[i], alo[i] - bhi[i]), 0.0);
        s += d * d;
    }
    s
}

/// Squared distance from `p` to the segment `a + t (b - a)`, `t` in `[0, 1]`: the exact test the
/// swept-disc check applies to every candidate point.
#[inline]
pub(crate) fn seg_point_dist2<const D: usize>(a: &[f64; D], b: &[f64; D], p: &[f64; D]) -> f64 {
    let mut len2 = 0.0;
    let mut dot = 0.0;
    for i in 0..D {
        let d = b[i] - a[i];
        len2 += d * d;
        dot += (p[i] - a[i]) * d;
    }
    let t = if len2 > 0.0 { (dot / len2).clamp(0.0, 1.0) } else { 0.0 };
    let mut s = 0.0;
    for i in 0..D {
        let c = a[i] + t * (b[i] - a[i]);
        let e = p[i] - c;
        s += e * e;
    }
    s
}

/// Squared distance from the segment `a + t d`, `t` in `[0, 1]`, to a box.
///
/// The squared distance to a box along the segment is convex and piecewise quadratic in `t`,
/// with breaks where the segment crosses a slab plane; it is minimised in closed form on every
/// piece. Used only to prune, with a slack (see [`KdTree::segment_free`]).
fn seg_box_dist2<const D: usize>(a: &[f64; D], d: &[f64; D], lo: &[f64; D], hi: &[f64; D]) -> f64 {
    let at = |t: f64| {
        let mut x = [0.0; D];
        for i in 0..D {
            x[i] = a[i] + t * d[i];
        }
        box_dist2(&x, lo, hi)
    };
    // Breakpoints: 0, 1 and up to two slab crossings per axis (at most 8 for D = 3).
    let mut ts = [0.0f64; 8];
    let mut m = 0;
    ts[m] = 0.0;
    m += 1;
    ts[m] = 1.0;
    m += 1;
    for i in 0..D {
        if d[i] != 0.0 {
            for bound in [lo[i], hi[i]] {
                let t = (bound - a[i]) / d[i];
                if t > 0.0 && t < 1.0 && m < ts.len() {
                    ts[m] = t;
                    m += 1;
                }
            }
        }
    }
    let ts = &mut ts[..m];
    ts.sort_unstable_by(f64::total_cmp);
    let mut best = at(0.0).min(at(1.0));
    for w in ts.windows(2) {
        let (t0, t1) = (w[0], w[1]);
        if t1 <= t0 {
            continue;
        }
        let tm = 0.5 * (t0 + t1);
        // On this piece the active axes are fixed: g(t) = sum over them of (c + t d)^2.
        let (mut num, mut den) = (0.0, 0.0);
        for i in 0..D {
            let x = a[i] + tm * d[i];
            let c = if x < lo[i] {
                a[i] - lo[i]
            } else if x > hi[i] {
                a[i] - hi[i]
            } else {
                continue;
            };
            num += c * d[i];
            den += d[i] * d[i];
        }
        let t = if den > 0.0 { (-num / den).clamp(t0, t1) } else { t0 };
        best = best.min(at(t));
        if best == 0.0 {
            break;
        }
    }
    best
}

/// `(d2, id)` ordering: by squared distance, then by index.
#[inline]
fn less(a: (f64, u32), b: (f64, u32)) -> bool {
    a.0 < b.0 || (a.0 == b.0 && a.1 < b.1)
}

/// Batches of at least this many queries run in a spatially coherent order.
const ORDER_MIN: usize = 1024;

/// The inverse of a permutation of `0..m` (`None` for the identity).
fn inverse(order: Option<&[u32]>, m: usize) -> Option<Vec<u32>> {
    let order = order?;
    let mut inv = vec![0u32; m];
    for (pos, &row) in order.iter().enumerate() {
        inv[row as usize] = pos as u32;
    }
    Some(inv)
}

/// Runs `f(item)` for every item into a new vector, in parallel chunks of at least `min_chunk`.
fn par_map<T, U, F>(items: &[T], min_chunk: usize, f: F) -> Vec<U>
where
    T: Sync,
    U: Send + Default + Clone,
    F: Fn(&T, &mut Scratch) -> U + Sync + Send,
{
    let mut out = vec![U::default(); items.len()];
    let chunk = parallel::chunk_len(items.len(), min_chunk);
    parallel::for_each_chunk_mut(&mut out, chunk, |ci, dst| {
        let mut scratch = Scratch::default();
        let src = &items[ci * chunk..ci * chunk + dst.len()];
        for (d, s) in dst.iter_mut().zip(src) {
            *d = f(s, &mut scratch);
        }
    });
    out
}

/// Per-task buffers reused across queries.
#[derive(Default)]
pub(crate) struct Scratch {
    stack: Vec<(u32, f64)>,
    pub(crate) heap: Vec<(f64, u32)>,
    pub(crate) values: Vec<f64>,
}

impl<const D: usize> KdTree<D> {
    /// Builds a tree over `points` (rows of `D` coordinates, `f32` or `f64`).
    ///
    /// Errors: `D` not 2 or 3, a non-finite coordinate (the error names the row), more than
    /// `u32::MAX - 1` points.
    ///
    /// ```
    /// let t = tenext_core::KdTree::new(&[[0.0f32, 1.0, 2.0]]).unwrap();
    /// assert_eq!(t.len(), 1);
    /// assert!(tenext_core::KdTree::new(&[[0.0f64, f64::NAN]]).is_err());
    /// ```
    pub fn new<T: Scalar>(points: &[[T; D]]) -> Result<Self> {
        if D != 2 && D != 3 {
            return Err(Error::invalid(format!("k-d tree points must have 2 or 3 coordinates, got {D}")));
        }
        let n = points.len();
        if n >= u32::MAX as usize {
            return Err(Error::TooLarge(format!("{n} points exceed the k-d tree limit of {}", u32::MAX - 1)));
        }
        if n == 0 {
            return Ok(KdTree { pts: Vec::new(), ids: Vec::new(), nodes: Vec::new() });
        }
        // Keys and the coordinate check in one pass; a failed check is then explained by
        // `check_rows` (it names the first bad row).
        let mut items = vec![Item::default(); n];
        let chunk = parallel::chunk_len(n, 1 << 15);
        let mut ok = vec![true; n.div_ceil(chunk)];
        let tasks: Vec<(&mut [Item], &mut bool)> = items.chunks_mut(chunk).zip(ok.iter_mut()).collect();
        parallel::for_each_owned(tasks, |ci, (dst, ok)| {
            for (j, it) in dst.iter_mut().enumerate() {
                let i = ci * chunk + j;
                *ok &= points[i].iter().all(|v| coord_ok(v.to_f64()));
                *it = Item::new(&points[i], i as u32);
            }
        });
        if ok.contains(&false) {
            check_rows(points, "points")?;
        }
        let leaf = Node { lo: [0.0; D], hi: [0.0; D], start: 0, end: 0, right: LEAF };
        let mut nodes = vec![leaf; node_count(n)];
        let mut pts = vec![[0.0; D]; n];
        let mut ids = vec![0u32; n];
        let parallel = parallel::num_threads() > 1 && n >= 2 * PAR_BUILD_MIN;
        build(Subtree { items: &mut items, nodes: &mut nodes, pts: &mut pts, ids: &mut ids, base: 0, offset: 0 }, points, parallel);
        Ok(KdTree { pts, ids, nodes })
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.pts.len()
    }

    /// Whether the tree has no points.
    pub fn is_empty(&self) -> bool {
        self.pts.is_empty()
    }

    /// The input point at row `index` (`None` when out of range).
    pub fn point(&self, index: usize) -> Option<[f64; D]> {
        // Tree order is a permutation; a linear search is fine for this rarely used accessor.
        self.ids.iter().position(|&i| i as usize == index).map(|j| self.pts[j])
    }

    /// The `k` nearest points to `q` as `(index, distance)`, sorted by distance then index;
    /// `min(k, len)` results (none for `k = 0` or an empty tree).
    pub fn knn(&self, q: &[f64; D], k: usize) -> Result<Vec<(usize, f64)>> {
        check_point(q, "query")?;
        let mut s = Scratch::default();
        self.knn_into(q, k, &mut s);
        Ok(s.heap.iter().map(|&(d2, i)| (i as usize, d2.sqrt())).collect())
    }

    /// [`KdTree::knn`] for many queries, in parallel.
    pub fn knn_batch(&self, queries: &[[f64; D]], k: usize) -> Result<Knn> {
        check_rows(queries, "queries")?;
        let k = k.min(self.len());
        if k == 0 {
            return Ok(Knn { k, indices: Vec::new(), distances: Vec::new() });
        }
        let m = queries.len();
        let total = m.checked_mul(k).ok_or_else(|| Error::TooLarge(format!("{m} queries x k = {k} neighbours overflow")))?;
        // Queries run in a spatially coherent order (see `query_order`); the results are then
        // gathered back into input order.
        let order = self.query_order(queries);
        let row_of = |pos: usize| order.as_ref().map_or(pos, |o| o[pos] as usize);
        let mut found = vec![(0u32, 0.0f64); total];
        let rows_per_chunk = parallel::chunk_len(m, 64);
        parallel::for_each_chunk_mut(&mut found, rows_per_chunk * k, |ci, dst| {
            let mut s = Scratch::default();
            for (r, row) in dst.chunks_mut(k).enumerate() {
                self.knn_into(&queries[row_of(ci * rows_per_chunk + r)], k, &mut s);
                for (o, &(d2, i)) in row.iter_mut().zip(&s.heap) {
                    *o = (i, d2);
                }
            }
        });
        let pos_of = inverse(order.as_deref(), m);
        let mut out = vec![(0usize, 0.0f64); total];
        parallel::for_each_chunk_mut(&mut out, rows_per_chunk * k, |ci, dst| {
            for (r, row) in dst.chunks_mut(k).enumerate() {
                let p = pos_of.as_ref().map_or(ci * rows_per_chunk + r, |v| v[ci * rows_per_chunk + r] as usize);
                for (o, &(i, d2)) in row.iter_mut().zip(&found[p * k..(p + 1) * k]) {
                    *o = (i as usize, d2.sqrt());
                }
            }
        });
        let (indices, distances) = out.into_iter().unzip();
        Ok(Knn { k, indices, distances })
    }

    /// Indices of all points within distance `r` of `q` (`|p - q|^2 <= r^2`), ascending.
    pub fn radius(&self, q: &[f64; D], r: f64) -> Result<Vec<usize>> {
        check_point(q, "query")?;
        check_radius(r, "radius")?;
        let mut s = Scratch::default();
        Ok(self.radius_sorted(q, r * r, &mut s))
    }

    /// [`KdTree::radius`] for many queries, in parallel.
    pub fn radius_batch(&self, queries: &[[f64; D]], r: f64) -> Result<Vec<Vec<usize>>> {
        check_rows(queries, "queries")?;
        check_radius(r, "radius")?;
        Ok(par_map(queries, 64, |q, s| self.radius_sorted(q, r * r, s)))
    }

    /// Distance from `q` to the nearest point (`+inf` for an empty tree).
    pub fn nearest_distance(&self, q: &[f64; D]) -> Result<f64> {
        check_point(q, "query")?;
        let mut s = Scratch::default();
        Ok(self.nearest_d2(q, &mut s).sqrt())
    }

    /// [`KdTree::nearest_distance`] for many queries, in parallel.
    pub fn nearest_distance_batch(&self, queries: &[[f64; D]]) -> Result<Vec<f64>> {
        check_rows(queries, "queries")?;
        Ok(par_map(queries, 64, |q, s| self.nearest_d2(q, s).sqrt()))
    }

    /// Whether a disc (ball) of radius `r` at `p` is free: no point strictly closer than `r`
    /// (`|x - p|^2 < r^2`). Always true for `r = 0` or an empty tree.
    pub fn disc_free(&self, p: &[f64; D], r: f64) -> Result<bool> {
        check_point(p, "point")?;
        check_radius(r, "robot radius")?;
        let mut s = Scratch::default();
        Ok(self.disc_free_unchecked(p, r, &mut s))
    }

    /// [`KdTree::disc_free`] for many centres, in parallel.
    pub fn disc_free_batch(&self, points: &[[f64; D]], r: f64) -> Result<Vec<bool>> {
        check_rows(points, "points")?;
        check_radius(r, "robot radius")?;
        Ok(par_map(points, 256, |p, s| self.disc_free_unchecked(p, r, s)))
    }

    /// Whether a disc of radius `r` swept from `a` to `b` is free: no point at distance `< r` from
    /// the segment (exact: the closest point of the segment is `a + t (b - a)` with `t` clamped to
    /// `[0, 1]`; `a = b` is a disc check).
    ///
    /// Branch and bound over the tree: a node is skipped when the segment's distance to its box
    /// exceeds `r` by a relative slack of `1e-9`, so that rounding in the box bound can never skip
    /// a point the exact test would flag.
    pub fn segment_free(&self, a: &[f64; D], b: &[f64; D], r: f64) -> Result<bool> {
        check_point(a, "segment start")?;
        check_point(b, "segment end")?;
        check_radius(r, "robot radius")?;
        let mut s = Scratch::default();
        Ok(self.segment_free_unchecked(a, b, r, &mut s))
    }

    /// [`KdTree::segment_free`] for many segments `a[i] -> b[i]`, in parallel.
    pub fn segment_free_batch(&self, a: &[[f64; D]], b: &[[f64; D]], r: f64) -> Result<Vec<bool>> {
        if a.len() != b.len() {
            return Err(Error::invalid(format!("segment starts ({}) and ends ({}) differ in number", a.len(), b.len())));
        }
        check_rows(a, "segment starts (a)")?;
        check_rows(b, "segment ends (b)")?;
        check_radius(r, "robot radius")?;
        let pairs: Vec<usize> = (0..a.len()).collect();
        Ok(par_map(&pairs, 64, |&i, s| self.segment_free_unchecked(&a[i], &b[i], r, s)))
    }

    /// A spatially coherent order of a batch of queries: by the Morton code of their cell in a
    /// `2^(32 / D)`-per-axis grid over the root box (ties by row), so that consecutive queries
    /// visit the same nodes and points while they are in cache. `None` (input order) for small
    /// batches. Every result depends only on its own query, so the order changes no output.
    fn query_order(&self, queries: &[[f64; D]]) -> Option<Vec<u32>> {
        let root = self.nodes.first()?;
        if queries.len() < ORDER_MIN {
            return None;
        }
        let bits = 32 / D as u32;
        let cells = (1u64 << bits) as f64;
        let scale: [f64; D] = std::array::from_fn(|a| {
            let w = root.hi[a] - root.lo[a];
            if w > 0.0 {
                cells / w
            } else {
                0.0
            }
        });
        let mut keys: Vec<u64> = queries
            .iter()
            .enumerate()
            .map(|(i, q)| {
                let mut code = 0u64;
                for a in 0..D {
                    let c = ((q[a] - root.lo[a]) * scale[a]).clamp(0.0, cells - 1.0) as u64;
                    for b in 0..bits {
                        code |= ((c >> b) & 1) << (b as usize * D + a);
                    }
                }
                code << 32 | i as u64
            })
            .collect();
        keys.sort_unstable();
        Some(keys.into_iter().map(|k| k as u32).collect())
    }

    // ---- unchecked kernels (inputs already validated) -------------------------------------------

    /// Depth-first search from the root, the nearer child (by box distance) first: a node is
    /// visited when `keep(state, box distance)` holds (checked again when a deferred node is
    /// resumed, as `state` may have changed), and `leaf(state, range)` scans the points of a leaf
    /// (tree positions), returning true to end the search. Returns whether `leaf` ended it.
    #[inline(always)]
    fn search<S>(
        &self,
        q: &[f64; D],
        stack: &mut Vec<(u32, f64)>,
        state: &mut S,
        keep: impl Fn(&S, f64) -> bool,
        mut leaf: impl FnMut(&mut S, std::ops::Range<usize>) -> bool,
    ) -> bool {
        stack.clear();
        let Some(root) = self.nodes.first() else { return false };
        if !keep(state, box_dist2(q, &root.lo, &root.hi)) {
            return false;
        }
        let mut ni = 0u32;
        loop {
            let node = &self.nodes[ni as usize];
            if node.right == LEAF {
                if leaf(state, node.start as usize..node.end as usize) {
                    return true;
                }
            } else {
                let (l, r) = (ni + 1, node.right);
                let (nl, nr) = (&self.nodes[l as usize], &self.nodes[r as usize]);
                let (dl, dr) = (box_dist2(q, &nl.lo, &nl.hi), box_dist2(q, &nr.lo, &nr.hi));
                let (near, dn, far, df) = if dl <= dr { (l, dl, r, dr) } else { (r, dr, l, dl) };
                if keep(state, df) {
                    stack.push((far, df));
                }
                if keep(state, dn) {
                    ni = near;
                    continue;
                }
            }
            loop {
                match stack.pop() {
                    None => return false,
                    Some((n, bd)) if keep(state, bd) => {
                        ni = n;
                        break;
                    }
                    Some(_) => {}
                }
            }
        }
    }

    /// The k nearest into `s.heap` as sorted `(d2, id)`.
    pub(crate) fn knn_into(&self, q: &[f64; D], k: usize, s: &mut Scratch) {
        let k = k.min(self.len());
        s.heap.clear();
        s.stack.clear();
        if k == 0 {
            return;
        }
        let Scratch { stack, heap, .. } = s;
        // The k-th distance found so far (infinite until k are found): a node or point farther
        // cannot enter; one at exactly that distance may, with a lower index.
        let mut worst = f64::INFINITY;
        self.search(q, stack, &mut worst, |w, bd| bd <= *w, |w, range| {
            for j in range {
                let d2 = dist2(q, &self.pts[j]);
                if d2 > *w {
                    continue;
                }
                let c = (d2, self.ids[j]);
                // Insertion into the sorted list, from its end (short: k entries at most).
                let mut pos = heap.len();
                if pos == k {
                    if !less(c, heap[k - 1]) {
                        continue;
                    }
                    pos -= 1;
                } else {
                    heap.push(c);
                }
                while pos > 0 && less(c, heap[pos - 1]) {
                    heap[pos] = heap[pos - 1];
                    pos -= 1;
                }
                heap[pos] = c;
                if heap.len() == k {
                    *w = heap[k - 1].0;
                }
            }
            false
        });
    }

    /// Calls `f(id, d2)` for every point with `d2 <= r2`.
    pub(crate) fn for_each_within(&self, q: &[f64; D], r2: f64, stack: &mut Vec<(u32, f64)>, mut f: impl FnMut(u32, f64)) {
        self.search(q, stack, &mut (), |_, bd| bd <= r2, |_, range| {
            for j in range {
                let d2 = dist2(q, &self.pts[j]);
                if d2 <= r2 {
                    f(self.ids[j], d2);
                }
            }
            false
        });
    }

    /// Whether any point has `d2 <= r2` (the test of [`KdTree::for_each_within`]), stopping at the
    /// first.
    pub(crate) fn any_within(&self, q: &[f64; D], r2: f64, stack: &mut Vec<(u32, f64)>) -> bool {
        self.search(q, stack, &mut (), |_, bd| bd <= r2, |_, range| self.pts[range].iter().any(|x| dist2(q, x) <= r2))
    }

    fn radius_sorted(&self, q: &[f64; D], r2: f64, s: &mut Scratch) -> Vec<usize> {
        let mut out = Vec::new();
        self.for_each_within(q, r2, &mut s.stack, |i, _| out.push(i as usize));
        out.sort_unstable();
        out
    }

    fn nearest_d2(&self, q: &[f64; D], s: &mut Scratch) -> f64 {
        self.knn_into(q, 1, s);
        s.heap.first().map_or(f64::INFINITY, |h| h.0)
    }

    /// The leaf buckets: each one's tight box `(lo, hi)` and its points.
    pub(crate) fn leaves(&self) -> impl Iterator<Item = ([f64; D], [f64; D], &[[f64; D]])> + '_ {
        self.nodes.iter().filter(|n| n.right == LEAF).map(|n| (n.lo, n.hi, &self.pts[n.start as usize..n.end as usize]))
    }

    /// [`KdTree::disc_free`] without input checks.
    pub(crate) fn disc_free_unchecked(&self, p: &[f64; D], r: f64, s: &mut Scratch) -> bool {
        let r2 = r * r;
        if r2 == 0.0 {
            return true;
        }
        !self.search(p, &mut s.stack, &mut (), |_, bd| bd < r2, |_, range| self.pts[range].iter().any(|x| dist2(p, x) < r2))
    }

    /// [`KdTree::segment_free`] without input checks.
    pub(crate) fn segment_free_unchecked(&self, a: &[f64; D], b: &[f64; D], r: f64, s: &mut Scratch) -> bool {
        let r2 = r * r;
        if self.nodes.is_empty() || r2 == 0.0 {
            return true;
        }
        let mut d = [0.0; D];
        let mut scale = 1.0 + r;
        for i in 0..D {
            d[i] = b[i] - a[i];
            scale = scale.max(a[i].abs()).max(b[i].abs());
        }
        let slack = r + 1e-9 * scale;
        let prune2 = slack * slack;
        // The segment's own box: its distance to a node's box is a cheap lower bound of the
        // segment's, which prunes most nodes before the exact piecewise bound.
        let mut seg_lo = *a;
        let mut seg_hi = *a;
        for i in 0..D {
            seg_lo[i] = seg_lo[i].min(b[i]);
            seg_hi[i] = seg_hi[i].max(b[i]);
        }
        let stack = &mut s.stack;
        stack.clear();
        stack.push((0, 0.0));
        while let Some((ni, _)) = stack.pop() {
            let node = &self.nodes[ni as usize];
            if box_box_dist2(&seg_lo, &seg_hi, &node.lo, &node.hi) > prune2 || seg_box_dist2(a, &d, &node.lo, &node.hi) > prune2 {
                continue;
            }
            if node.right == LEAF {
                if self.pts[node.start as usize..node.end as usize].iter().any(|x| seg_point_dist2(a, b, x) < r2) {
                    return false;
                }
                continue;
            }
            stack.push((node.right, 0.0));
            stack.push((ni + 1, 0.0));
        }
        true
    }
}

/// Subtrees at least this large build their two halves in parallel (when the pool has threads).
const PAR_BUILD_MIN: usize = 1 << 14;

/// A point during the build: its coordinates rounded to `f32` as order-preserving integer keys
/// (`w[0]` holds axes 0 and 1, `w[1]` axis 2 and the input row in its high half; two words, so
/// that moves are whole).
///
/// The build only compares keys, to choose split axes and median splits; any split gives a correct
/// tree, as the boxes of the nodes are computed from the exact `f64` coordinates afterwards. Keys
/// are monotone in the coordinates (rounding is), so splits are medians up to rounding ties.
#[derive(Debug, Clone, Copy, Default)]
struct Item {
    w: [u64; 2],
}

impl Item {
    fn new<T: Scalar, const D: usize>(p: &[T; D], id: u32) -> Self {
        let mut k = [0u32; 3];
        for a in 0..D.min(3) {
            k[a] = sort_key(p[a].to_f64());
        }
        Item { w: [k[0] as u64 | (k[1] as u64) << 32, k[2] as u64 | (id as u64) << 32] }
    }

    #[inline(always)]
    fn key<const A: usize>(&self) -> u32 {
        (self.w[A / 2] >> (32 * (A % 2))) as u32
    }

    #[inline(always)]
    fn keys(&self) -> [u32; 3] {
        [self.key::<0>(), self.key::<1>(), self.key::<2>()]
    }

    #[inline(always)]
    fn id(&self) -> u32 {
        (self.w[1] >> 32) as u32
    }
}

/// An order-preserving `u32` key of `v` rounded to `f32` (values beyond the `f32` range become
/// infinities; `v` is never NaN here).
#[inline]
fn sort_key(v: f64) -> u32 {
    let b = (v as f32).to_bits();
    if b >> 31 == 1 {
        !b
    } else {
        b | 0x8000_0000
    }
}

/// The `f32` value of a [`sort_key`].
#[inline]
fn key_value(k: u32) -> f32 {
    f32::from_bits(if k >> 31 == 1 { k & 0x7fff_ffff } else { !k })
}

/// Number of nodes of the tree over `m` points: one, or one plus those of its halves `m / 2` and
/// `m - m / 2`. Computed as the pair `(count(m), count(m + 1))` in O(log m), as the sizes of one
/// level differ by at most one.
fn node_count(m: usize) -> usize {
    fn pair(m: usize) -> (usize, usize) {
        if m < LEAF_SIZE {
            return (1, 1);
        }
        let (a, b) = pair(m / 2);
        let c = |x: usize, split: usize| if x <= LEAF_SIZE { 1 } else { split };
        if m.is_multiple_of(2) {
            (c(m, 1 + 2 * a), c(m + 1, 1 + a + b))
        } else {
            (c(m, 1 + a + b), c(m + 1, 1 + 2 * b))
        }
    }
    pair(m).0
}

/// The split axis of a node: the widest axis of the box of its keys (of a strided sample of at
/// most 32 of them for a large node; ties: the lowest axis).
fn split_axis<const D: usize>(items: &[Item]) -> usize {
    let stride = (items.len() / 16).max(1);
    let mut lo = [u32::MAX; 3];
    let mut hi = [0u32; 3];
    for it in items.iter().step_by(stride) {
        let k = it.keys();
        for a in 0..3 {
            lo[a] = lo[a].min(k[a]);
            hi[a] = hi[a].max(k[a]);
        }
    }
    let width = |a: usize| if hi[a] == lo[a] { 0.0 } else { key_value(hi[a]) as f64 - key_value(lo[a]) as f64 };
    (0..D).max_by(|&x, &y| width(x).total_cmp(&width(y)).then(y.cmp(&x))).unwrap_or(0)
}

/// Reorders `items` so that position `mid` holds the item of rank `mid` along `axis`, with no
/// greater key before it and no smaller one after it.
fn select_median(items: &mut [Item], mid: usize, axis: usize) {
    match axis {
        0 => items.select_nth_unstable_by_key(mid, Item::key::<0>),
        1 => items.select_nth_unstable_by_key(mid, Item::key::<1>),
        _ => items.select_nth_unstable_by_key(mid, Item::key::<2>),
    };
}

/// The pieces of the output that belong to one subtree: its items, its nodes (pre-order, the
/// first is its root, at global index `base`) and its points and ids (tree positions `offset..`).
struct Subtree<'a, const D: usize> {
    items: &'a mut [Item],
    nodes: &'a mut [Node<D>],
    pts: &'a mut [[f64; D]],
    ids: &'a mut [u32],
    base: u32,
    offset: usize,
}

/// Builds a subtree: median split on the widest axis until at most [`LEAF_SIZE`] points remain;
/// leaves take their exact points from `src`, and every box is the tight box of its points (a
/// leaf's from the points, an inner node's as the union of its children's). Halves of large
/// subtrees are built in parallel; the result does not depend on it.
fn build<T: Scalar, const D: usize>(t: Subtree<'_, D>, src: &[[T; D]], parallel: bool) {
    let Subtree { items, nodes, pts, ids, base, offset } = t;
    let m = items.len();
    let (start, end) = (offset as u32, (offset + m) as u32);
    if m <= LEAF_SIZE {
        let mut lo = [f64::INFINITY; D];
        let mut hi = [f64::NEG_INFINITY; D];
        for ((it, p), id) in items.iter().zip(pts.iter_mut()).zip(ids.iter_mut()) {
            *id = it.id();
            *p = src[*id as usize].map(|v| v.to_f64());
            for a in 0..D {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        nodes[0] = Node { lo, hi, start, end, right: LEAF };
        return;
    }
    let mid = m / 2;
    select_median(items, mid, split_axis::<D>(items));
    let left_nodes = node_count(mid);
    let right = base + 1 + left_nodes as u32;
    let (root, rest) = nodes.split_at_mut(1);
    let (ln, rn) = rest.split_at_mut(left_nodes);
    let (li, ri) = items.split_at_mut(mid);
    let (lp, rp) = pts.split_at_mut(mid);
    let (lid, rid) = ids.split_at_mut(mid);
    let halves = [
        Subtree { items: li, nodes: ln, pts: lp, ids: lid, base: base + 1, offset },
        Subtree { items: ri, nodes: rn, pts: rp, ids: rid, base: right, offset: offset + mid },
    ];
    if parallel && m >= PAR_BUILD_MIN {
        parallel::for_each_owned(halves.into(), |_, h| build(h, src, true));
    } else {
        for h in halves {
            build(h, src, false);
        }
    }
    let (l, r) = (&ln[0], &rn[0]);
    let mut node = Node { lo: l.lo, hi: l.hi, start, end, right };
    for a in 0..D {
        node.lo[a] = node.lo[a].min(r.lo[a]);
        node.hi[a] = node.hi[a].max(r.hi[a]);
    }
    root[0] = node;
}

/// Disc check against a tree: see [`KdTree::disc_free`].
pub fn disc_free<const D: usize>(tree: &KdTree<D>, p: &[f64; D], r: f64) -> Result<bool> {
    tree.disc_free(p, r)
}

/// Swept-disc segment check against a tree: see [`KdTree::segment_free`].
pub fn segment_free<const D: usize>(tree: &KdTree<D>, a: &[f64; D], b: &[f64; D], r: f64) -> Result<bool> {
    tree.segment_free(a, b, r)
}

/// Batched [`disc_free`]: see [`KdTree::disc_free_batch`].
pub fn disc_free_batch<const D: usize>(tree: &KdTree<D>, points: &[[f64; D]], r: f64) -> Result<Vec<bool>> {
    tree.disc_free_batch(points, r)
}

/// Batched [`segment_free`]: see [`KdTree::segment_free_batch`].
pub fn segment_free_batch<const D: usize>(tree: &KdTree<D>, a: &[[f64; D]], b: &[[f64; D]], r: f64) -> Result<Vec<bool>> {
    tree.segment_free_batch(a, b, r)
}

// ---- support ---------------------------------------------------------------------------------------

/// Parameters of the support query (DESIGN.md section 7).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupportParams {
    /// Smallest support radius in metres (default 0.5).
    pub min_radius: f64,
    /// Multiple of the expected ring spacing (default 0.6).
    pub factor: f64,
    /// Vertical angle between adjacent beams in radians (default 26.8 deg / 63, an HDL-64E).
    pub beam_spacing_rad: f64,
    /// Height of the sensor above the ground in metres (default 1.73, KITTI).
    pub sensor_height: f64,
    /// The sensor's (x, y), from which the range is measured (default the origin).
    pub origin: [f64; 2],
    /// Largest support radius in metres (default unbounded).
    pub max_radius: f64,
}

impl Default for SupportParams {
    fn default() -> Self {
        SupportParams {
            min_radius: 0.5,
            factor: 0.6,
            beam_spacing_rad: (26.8f64 / 63.0).to_radians(),
            sensor_height: 1.73,
            origin: [0.0, 0.0],
            max_radius: f64::INFINITY,
        }
    }
}

impl SupportParams {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        let pos = |v: f64, what: &str| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::invalid(format!("support {what} must be finite and > 0, got {v}")))
            }
        };
        pos(self.min_radius, "min_radius")?;
        pos(self.beam_spacing_rad, "beam_spacing_rad")?;
        pos(self.sensor_height, "sensor_height")?;
        if !(self.factor.is_finite() && self.factor >= 0.0) {
            return Err(Error::invalid(format!("support factor must be finite and >= 0, got {}", self.factor)));
        }
        if self.max_radius.is_nan() || self.max_radius < self.min_radius {
            return Err(Error::invalid(format!(
                "support max_radius ({}) must be >= min_radius ({})",
                self.max_radius, self.min_radius
            )));
        }
        check_point(&self.origin, "sensor origin")
    }

    /// Expected spacing between LiDAR rings on flat ground at horizontal range `range`:
    /// `range^2 * beam_spacing_rad / sensor_height`.
    pub fn ring_spacing(&self, range: f64) -> f64 {
        range * range * self.beam_spacing_rad / self.sensor_height
    }

    /// The support radius at `(x, y)`: `max(min_radius, factor * ring_spacing(range))`, capped at
    /// `max_radius`, with the range measured from `origin`.
    pub fn radius_at(&self, p: [f64; 2]) -> f64 {
        let range = (p[0] - self.origin[0]).hypot(p[1] - self.origin[1]);
        self.min_radius.max(self.factor * self.ring_spacing(range)).min(self.max_radius)
    }
}

/// Support over traversable points: `query(x, y)` is the median z of the traversable points
/// within the support radius in xy, or `None` (unknown space, which is not free).
///
/// ```
/// use tenext_core::{Support, SupportParams};
/// let s = Support::new(&[[0.0f64, 0.0, 1.0], [0.2, 0.0, 2.0], [0.0, 0.2, 4.0]], SupportParams::default()).unwrap();
/// assert_eq!(s.query([0.1, 0.1]), Some(2.0));
/// assert_eq!(s.query([5.0, 5.0]), None);
/// ```
#[derive(Debug, Clone)]
pub struct Support {
    tree: KdTree<2>,
    z: Vec<f64>,
    params: SupportParams,
    /// Which cells hold a traversable point, for the planner's support test (`None` for a cloud
    /// too spread out for [`CellMask::MAX_CELLS`]).
    mask: Option<CellMask>,
}

/// Occupancy of square cells of [`CellMask::CELL`] metres over the traversable points' extent,
/// one bit per cell. Most of an RRT's samples in a scan's box fall off the scanned ground, where
/// the exact test (no traversable point within the support radius) has to visit every k-d tree
/// node near the sample; the mask decides most samples with a few bit tests instead, and leaves
/// the rest to the exact test, so its answer is always the exact one.
#[derive(Debug, Clone)]
struct CellMask {
    lo: [f64; 2],
    n: [usize; 2],
    bits: Vec<u64>,
}

impl CellMask {
    /// Cell side (m): its diagonal, 0.354 m, is inside the default smallest support radius
    /// (0.5 m), so a sample in an occupied cell is supported (smaller radii go to the exact test,
    /// see [`CellMask::decide`]).
    const CELL: f64 = 0.25;
    /// Most cells a mask holds (2^24 bits, 2 MB: a 1 km square).
    const MAX_CELLS: usize = 1 << 24;
    /// Most cells [`CellMask::decide`] tests before leaving a sample to the exact test.
    const MAX_TESTS: usize = 100;

    /// The mask of `xy`, whose bounding box `[xmin, xmax, ymin, ymax]` is `bounds` (the k-d
    /// tree's root box, which is at hand); `None` without points.
    fn new(xy: &[[f64; 2]], bounds: Option<[f64; 4]>) -> Option<Self> {
        let [x0, x1, y0, y1] = bounds?;
        let (lo, hi) = ([x0, y0], [x1, y1]);
        let n = [0, 1].map(|a| ((hi[a] - lo[a]) / Self::CELL).floor() as usize + 1);
        if n[0].checked_mul(n[1]).is_none_or(|c| c > Self::MAX_CELLS) {
            return None;
        }
        let mut mask = CellMask { lo, n, bits: vec![0; (n[0] * n[1]).div_ceil(64)] };
        for p in xy {
            let i = mask.index(mask.cell(p[0], 0) as usize, mask.cell(p[1], 1) as usize);
            mask.bits[i >> 6] |= 1 << (i & 63);
        }
        Some(mask)
    }

    /// The (unclamped) cell coordinate of `v` along axis `a`.
    #[inline]
    fn cell(&self, v: f64, a: usize) -> i64 {
        ((v - self.lo[a]) / Self::CELL).floor() as i64
    }

    #[inline]
    fn index(&self, ix: usize, iy: usize) -> usize {
        ix * self.n[1] + iy
    }

    #[inline]
    fn occupied(&self, ix: usize, iy: usize) -> bool {
        let i = self.index(ix, iy);
        self.bits[i >> 6] >> (i & 63) & 1 == 1
    }

    /// `Some(supported)` when the cells decide whether a traversable point lies within `rho` of
    /// `p`, `None` when only the exact test can.
    ///
    /// Supported: `p`'s own cell is occupied and its diagonal is well inside `rho` (every point of
    /// the cell is within the diagonal of `p`). Unsupported: no cell that meets the disc's
    /// bounding box, widened by one cell against rounding at the borders, is occupied.
    #[inline]
    fn decide(&self, p: [f64; 2], rho: f64) -> Option<bool> {
        let (cx, cy) = (self.cell(p[0], 0), self.cell(p[1], 1));
        let inside = |c: i64, a: usize| c >= 0 && (c as usize) < self.n[a];
        if inside(cx, 0) && inside(cy, 1) && self.occupied(cx as usize, cy as usize) && Self::CELL * std::f64::consts::SQRT_2 < 0.9 * rho {
            return Some(true);
        }
        let span = |c: f64, a: usize| -> Option<(usize, usize)> {
            // saturating: a far sample's cell saturates at the i64 range (and its radius may be inf)
            let (l, h) = (self.cell(c - rho, a).saturating_sub(1), self.cell(c + rho, a).saturating_add(1));
            let (l, h) = (l.max(0), h.min(self.n[a] as i64 - 1));
            (l <= h).then_some((l as usize, h as usize))
        };
        let (Some((x0, x1)), Some((y0, y1))) = (span(p[0], 0), span(p[1], 1)) else {
            return Some(false); // the disc misses the points' extent
        };
        if (x1 - x0 + 1) * (y1 - y0 + 1) > Self::MAX_TESTS {
            return None;
        }
        let any = (x0..=x1).any(|ix| (y0..=y1).any(|iy| self.occupied(ix, iy)));
        if any {
            None
        } else {
            Some(false)
        }
    }
}

impl Support {
    /// Builds the support structure over traversable `(x, y, z)` points.
    pub fn new<T: Scalar>(points: &[[T; 3]], params: SupportParams) -> Result<Self> {
        params.validate()?;
        check_rows(points, "traversable points")?;
        let xy: Vec<[f64; 2]> = points.iter().map(|p| [p[0].to_f64(), p[1].to_f64()]).collect();
        let tree = KdTree::new(&xy)?;
        let z = points.iter().map(|p| p[2].to_f64()).collect();
        let mut support = Support { tree, z, params, mask: None };
        support.mask = CellMask::new(&xy, support.bounds());
        Ok(support)
    }

    /// The parameters.
    pub fn params(&self) -> &SupportParams {
        &self.params
    }

    /// Number of traversable points.
    pub fn len(&self) -> usize {
        self.z.len()
    }

    /// Whether there are no traversable points (then nothing is supported).
    pub fn is_empty(&self) -> bool {
        self.z.is_empty()
    }

    /// The xy bounding box `[xmin, xmax, ymin, ymax]` of the points (`None` when empty).
    pub fn bounds(&self) -> Option<[f64; 4]> {
        let root = self.tree.nodes.first()?;
        Some([root.lo[0], root.hi[0], root.lo[1], root.hi[1]])
    }

    /// The support radius at `p` (see [`SupportParams::radius_at`]).
    pub fn radius_at(&self, p: [f64; 2]) -> f64 {
        self.params.radius_at(p)
    }

    /// Median z of the traversable points within the support radius of `p` in xy (the mean of
    /// the two middle values for an even count); `None` without any, or for a non-finite `p`.
    pub fn query(&self, p: [f64; 2]) -> Option<f64> {
        self.query_with(p, &mut Scratch::default())
    }

    /// [`Support::query`] for many points, in parallel; fails on a non-finite row.
    pub fn query_batch(&self, xy: &[[f64; 2]]) -> Result<Vec<Option<f64>>> {
        check_rows(xy, "query points")?;
        Ok(par_map(xy, 64, |p, s| self.query_with(*p, s)))
    }

    /// Whether `p` is supported (`query(p)` is not `None`), without computing the median.
    pub(crate) fn supported_with(&self, p: [f64; 2], s: &mut Scratch) -> bool {
        if check_point(&p, "").is_err() {
            return false;
        }
        let rho = self.radius_at(p);
        if let Some(decided) = self.mask.as_ref().and_then(|m| m.decide(p, rho)) {
            return decided;
        }
        self.tree.any_within(&p, rho * rho, &mut s.stack)
    }

    pub(crate) fn query_with(&self, p: [f64; 2], s: &mut Scratch) -> Option<f64> {
        if check_point(&p, "").is_err() {
            return None;
        }
        let rho = self.radius_at(p);
        let Scratch { stack, values, .. } = s;
        values.clear();
        let z = &self.z;
        self.tree.for_each_within(&p, rho * rho, stack, |i, _| values.push(z[i as usize]));
        median(values)
    }
}

/// Median of `v` (reordered in place); `None` when empty.
fn median(v: &mut [f64]) -> Option<f64> {
    let n = v.len();
    if n == 0 {
        return None;
    }
    let mid = n / 2;
    let (lower, &mut upper, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    if n % 2 == 1 {
        return Some(upper);
    }
    let below = lower.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Some(0.5 * (below + upper))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_utils::Lcg;
    use proptest::prelude::*;

    fn rand_points<const D: usize>(rng: &mut Lcg, n: usize, scale: f64, grid: bool) -> Vec<[f64; D]> {
        (0..n)
            .map(|_| {
                let mut p = [0.0; D];
                for v in p.iter_mut() {
                    let u = rng.uniform(-1.0, 1.0) as f64 * scale;
                    *v = if grid { (u * 2.0).round() / 2.0 } else { u };
                }
                p
            })
            .collect()
    }

    fn brute_knn<const D: usize>(pts: &[[f64; D]], q: &[f64; D], k: usize) -> Vec<(usize, f64)> {
        let mut all: Vec<(f64, usize)> = pts.iter().enumerate().map(|(i, p)| (dist2(q, p), i)).collect();
        all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        all.into_iter().take(k).map(|(d2, i)| (i, d2.sqrt())).collect()
    }

    fn brute_radius<const D: usize>(pts: &[[f64; D]], q: &[f64; D], r: f64) -> Vec<usize> {
        (0..pts.len()).filter(|&i| dist2(q, &pts[i]) <= r * r).collect()
    }

    fn brute_disc<const D: usize>(pts: &[[f64; D]], p: &[f64; D], r: f64) -> bool {
        pts.iter().all(|x| dist2(p, x) >= r * r)
    }

    fn brute_segment<const D: usize>(pts: &[[f64; D]], a: &[f64; D], b: &[f64; D], r: f64) -> bool {
        pts.iter().all(|x| seg_point_dist2(a, b, x) >= r * r)
    }

    fn check_all<const D: usize>(pts: &[[f64; D]], queries: &[[f64; D]], k: usize, r: f64) {
        let tree = KdTree::new(pts).unwrap();
        let knn = tree.knn_batch(queries, k).unwrap();
        assert_eq!(knn.k, k.min(pts.len()));
        for (qi, q) in queries.iter().enumerate() {
            let want = brute_knn(pts, q, k);
            let got: Vec<(usize, f64)> = (0..knn.k).map(|j| (knn.indices[qi * knn.k + j], knn.distances[qi * knn.k + j])).collect();
            assert_eq!(got, want, "knn of {q:?}");
            assert_eq!(tree.knn(q, k).unwrap(), want);
            assert_eq!(tree.radius(q, r).unwrap(), brute_radius(pts, q, r));
            let nd = brute_knn(pts, q, 1).first().map_or(f64::INFINITY, |x| x.1);
            assert_eq!(tree.nearest_distance(q).unwrap(), nd);
            assert_eq!(tree.disc_free(q, r).unwrap(), brute_disc(pts, q, r), "disc at {q:?}");
            let b = &queries[(qi + 1) % queries.len()];
            assert_eq!(tree.segment_free(q, b, r).unwrap(), brute_segment(pts, q, b, r), "segment {q:?} -> {b:?}");
            let mut short = *q;
            for i in 0..D {
                short[i] += 0.15 * (b[i] - q[i]);
            }
            assert_eq!(tree.segment_free(q, &short, r).unwrap(), brute_segment(pts, q, &short, r), "segment {q:?} -> {short:?}");
        }
        let rb = tree.radius_batch(queries, r).unwrap();
        let nb = tree.nearest_distance_batch(queries).unwrap();
        let db = tree.disc_free_batch(queries, r).unwrap();
        let ends: Vec<[f64; D]> = (0..queries.len()).map(|i| queries[(i + 1) % queries.len()]).collect();
        let sb = tree.segment_free_batch(queries, &ends, r).unwrap();
        for (i, q) in queries.iter().enumerate() {
            assert_eq!(rb[i], tree.radius(q, r).unwrap());
            assert_eq!(nb[i], tree.nearest_distance(q).unwrap());
            assert_eq!(db[i], tree.disc_free(q, r).unwrap());
            assert_eq!(sb[i], tree.segment_free(q, &ends[i], r).unwrap());
        }
    }

    #[test]
    fn spatial_queries_match_brute_force_2d_and_3d() {
        let mut rng = Lcg::new(7);
        for (n, grid) in [(0, false), (1, false), (5, false), (17, false), (300, false), (300, true), (2000, false)] {
            let p2 = rand_points::<2>(&mut rng, n, 5.0, grid);
            let q2 = rand_points::<2>(&mut rng, 40, 6.0, grid);
            for k in [0, 1, 3, 16, 2500] {
                check_all(&p2, &q2, k, 0.7);
            }
            let p3 = rand_points::<3>(&mut rng, n, 5.0, grid);
            let q3 = rand_points::<3>(&mut rng, 40, 6.0, grid);
            check_all(&p3, &q3, 5, 1.3);
        }
    }

    #[test]
    fn spatial_duplicates_and_collinear_points() {
        let mut pts: Vec<[f64; 2]> = (0..200).map(|i| [(i % 10) as f64 * 0.25, 1.0]).collect();
        pts.extend(std::iter::repeat_n([0.5, 0.5], 40));
        let queries: Vec<[f64; 2]> = (0..30).map(|i| [i as f64 * 0.1 - 0.5, (i % 4) as f64 * 0.4]).collect();
        for r in [0.0, 0.25, 0.5, 1.0] {
            check_all(&pts, &queries, 7, r);
        }
        let tree = KdTree::new(&pts).unwrap();
        // ties: 40 identical points at distance 0, returned by ascending index
        let got = tree.knn(&[0.5, 0.5], 3).unwrap();
        assert_eq!(got, vec![(200, 0.0), (201, 0.0), (202, 0.0)]);
        // a segment along the line of points at distance exactly r is free (strict test)
        assert!(tree.segment_free(&[-1.0, 1.5], &[4.0, 1.5], 0.5).unwrap());
        assert!(!tree.segment_free(&[-1.0, 1.5], &[4.0, 1.5], 0.5000001).unwrap());
    }

    #[test]
    fn spatial_bad_input_and_edge_cases() {
        let e = KdTree::new(&[[0.0f64, 0.0], [1.0, f64::INFINITY]]).unwrap_err().to_string();
        assert!(e.contains("row 1"), "{e}");
        let t = KdTree::new(&[[0.0f64, 0.0], [1.0, 1.0]]).unwrap();
        let e = t.knn_batch(&[[0.0, 0.0], [0.0, 0.0], [f64::NAN, 0.0]], 1).unwrap_err().to_string();
        assert!(e.contains("queries") && e.contains("row 2"), "{e}");
        assert!(t.radius(&[0.0, 0.0], -1.0).is_err());
        assert!(t.disc_free(&[0.0, 0.0], f64::NAN).is_err());
        assert!(t.segment_free_batch(&[[0.0, 0.0]], &[], 1.0).is_err());
        assert!(KdTree::<4>::new(&[[0.0f64; 4]]).is_err());
        let empty = KdTree::<2>::new::<f64>(&[]).unwrap();
        assert_eq!(empty.nearest_distance(&[0.0, 0.0]).unwrap(), f64::INFINITY);
        assert!(empty.knn(&[0.0, 0.0], 5).unwrap().is_empty());
        assert_eq!(empty.knn_batch(&[[0.0, 0.0]], 5).unwrap().k, 0);
        assert!(empty.disc_free(&[0.0, 0.0], 1.0).unwrap());
        assert!(empty.segment_free(&[0.0, 0.0], &[1.0, 1.0], 1.0).unwrap());
        assert_eq!(t.knn(&[0.0, 0.0], 10).unwrap().len(), 2);
        assert_eq!(t.point(1), Some([1.0, 1.0]));
        assert_eq!(t.point(2), None);
    }

    #[test]
    fn spatial_batches_do_not_depend_on_thread_count() {
        let mut rng = Lcg::new(3);
        let pts = rand_points::<3>(&mut rng, 5000, 10.0, false);
        let qs = rand_points::<3>(&mut rng, 3000, 10.0, false);
        let tree = KdTree::new(&pts).unwrap();
        let mut runs = Vec::new();
        for t in [1, 2, 3] {
            crate::set_num_threads(t);
            runs.push((tree.knn_batch(&qs, 4).unwrap(), tree.radius_batch(&qs, 0.8).unwrap()));
        }
        crate::set_num_threads(2);
        assert!(runs.windows(2).all(|w| w[0] == w[1]));
    }

    /// Checks the layout invariants: pre-order with the right child after the left subtree,
    /// median sizes, leaves of at most `LEAF_SIZE`, tight boxes, and `ids` a permutation with
    /// `pts` the input rows.
    fn check_structure<const D: usize>(tree: &KdTree<D>, input: &[[f64; D]]) {
        let n = input.len();
        assert_eq!(tree.nodes.len(), if n == 0 { 0 } else { node_count(n) });
        let mut seen = vec![false; n];
        for (j, &id) in tree.ids.iter().enumerate() {
            assert!(!seen[id as usize]);
            seen[id as usize] = true;
            assert_eq!(tree.pts[j], input[id as usize]);
        }
        fn walk<const D: usize>(t: &KdTree<D>, ni: usize, start: usize, end: usize) -> usize {
            let node = &t.nodes[ni];
            assert_eq!((node.start as usize, node.end as usize), (start, end));
            let (mut lo, mut hi) = ([f64::INFINITY; D], [f64::NEG_INFINITY; D]);
            for p in &t.pts[start..end] {
                for a in 0..D {
                    lo[a] = lo[a].min(p[a]);
                    hi[a] = hi[a].max(p[a]);
                }
            }
            assert_eq!((node.lo, node.hi), (lo, hi), "node {ni}");
            if node.right == LEAF {
                assert!(end - start <= LEAF_SIZE);
                return 1;
            }
            let mid = start + (end - start) / 2;
            let left = walk(t, ni + 1, start, mid);
            assert_eq!(node.right as usize, ni + 1 + left);
            1 + left + walk(t, node.right as usize, mid, end)
        }
        if n > 0 {
            assert_eq!(walk(tree, 0, 0, n), tree.nodes.len());
        }
    }

    #[test]
    fn spatial_node_count_and_layout() {
        fn slow(m: usize) -> usize {
            if m <= LEAF_SIZE {
                1
            } else {
                1 + slow(m / 2) + slow(m - m / 2)
            }
        }
        for m in 1..5000 {
            assert_eq!(node_count(m), slow(m), "{m}");
        }
        let mut rng = Lcg::new(21);
        for n in [1, 16, 17, 33, 1000, 4097] {
            for grid in [false, true] {
                let p2 = rand_points::<2>(&mut rng, n, 3.0, grid);
                check_structure(&KdTree::new(&p2).unwrap(), &p2);
                let p3 = rand_points::<3>(&mut rng, n, 3.0, grid);
                check_structure(&KdTree::new(&p3).unwrap(), &p3);
            }
        }
        // all points equal, and a huge coordinate range (keys saturate to infinities in f32)
        let same = vec![[1.5, -2.0, 0.25]; 300];
        check_structure(&KdTree::new(&same).unwrap(), &same);
        let wide: Vec<[f64; 2]> = (0..500).map(|i| [(i as f64 - 250.0) * 1e140, (i % 7) as f64 * 1e-300]).collect();
        check_structure(&KdTree::new(&wide).unwrap(), &wide);
        let q: Vec<[f64; 2]> = (0..30).map(|i| [(i as f64 - 15.0) * 3e140, 0.0]).collect();
        check_all(&wide, &q, 3, 1e141);
        // f32 input: the tree holds the exact widened values
        let f: Vec<[f32; 3]> = rand_points::<3>(&mut rng, 2000, 50.0, false).iter().map(|p| p.map(|v| v as f32)).collect();
        let widened: Vec<[f64; 3]> = f.iter().map(|p| p.map(f64::from)).collect();
        check_structure(&KdTree::new(&f).unwrap(), &widened);
    }

    #[test]
    fn spatial_parallel_build_is_identical_at_any_thread_count() {
        let mut rng = Lcg::new(8);
        // large enough for the halves of the top levels to be built in parallel
        let pts = rand_points::<3>(&mut rng, 5 * PAR_BUILD_MIN + 123, 20.0, false);
        let flat: Vec<[f64; 2]> = pts.iter().map(|p| [p[0], (p[1] * 4.0).round() / 4.0]).collect();
        let mut trees = Vec::new();
        for t in [1, 2, 3] {
            crate::set_num_threads(t);
            trees.push((KdTree::new(&pts).unwrap(), KdTree::new(&flat).unwrap()));
        }
        crate::set_num_threads(2);
        for (a, b) in trees.iter().zip(&trees[1..]) {
            assert!(a.0.pts == b.0.pts && a.0.ids == b.0.ids && a.0.nodes == b.0.nodes);
            assert!(a.1.pts == b.1.pts && a.1.ids == b.1.ids && a.1.nodes == b.1.nodes);
        }
        check_structure(&trees[0].0, &pts);
        check_structure(&trees[0].1, &flat);
    }

    #[test]
    fn spatial_large_batches_match_single_queries() {
        // batches of at least ORDER_MIN queries run in Morton order; outputs stay in input order
        let mut rng = Lcg::new(17);
        let pts = rand_points::<3>(&mut rng, 20_000, 10.0, false);
        let mut qs = rand_points::<3>(&mut rng, ORDER_MIN + 500, 12.0, true);
        qs.extend_from_slice(&pts[..200]); // exact hits (distance 0)
        let tree = KdTree::new(&pts).unwrap();
        for k in [1, 8] {
            let knn = tree.knn_batch(&qs, k).unwrap();
            for (i, q) in qs.iter().enumerate() {
                let got: Vec<(usize, f64)> = (0..k).map(|j| (knn.indices[i * k + j], knn.distances[i * k + j])).collect();
                assert_eq!(got, tree.knn(q, k).unwrap());
            }
        }
        let p2: Vec<[f64; 2]> = pts.iter().map(|p| [p[0], p[1]]).collect();
        let q2: Vec<[f64; 2]> = qs.iter().map(|p| [p[0], p[1]]).collect();
        let tree = KdTree::new(&p2).unwrap();
        let knn = tree.knn_batch(&q2, 5).unwrap();
        for (i, q) in q2.iter().enumerate().step_by(7) {
            let want = brute_knn(&p2, q, 5);
            assert_eq!((knn.indices[i * 5..i * 5 + 5].to_vec(), knn.distances[i * 5..i * 5 + 5].to_vec()), want.into_iter().unzip());
        }
    }

    #[test]
    fn spatial_segment_box_distance_is_a_lower_bound() {
        let mut rng = Lcg::new(11);
        for _ in 0..2000 {
            let a = rand_points::<3>(&mut rng, 1, 3.0, false)[0];
            let b = rand_points::<3>(&mut rng, 1, 3.0, false)[0];
            let c1 = rand_points::<3>(&mut rng, 1, 2.0, false)[0];
            let c2 = rand_points::<3>(&mut rng, 1, 2.0, false)[0];
            let lo = [c1[0].min(c2[0]), c1[1].min(c2[1]), c1[2].min(c2[2])];
            let hi = [c1[0].max(c2[0]), c1[1].max(c2[1]), c1[2].max(c2[2])];
            let d = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            let g = seg_box_dist2(&a, &d, &lo, &hi);
            // dense sampling of the segment and of box points never beats the bound
            for s in 0..=50 {
                let t = s as f64 / 50.0;
                let x = [a[0] + t * d[0], a[1] + t * d[1], a[2] + t * d[2]];
                assert!(box_dist2(&x, &lo, &hi) >= g - 1e-12);
            }
            // and the bound is attained up to sampling error
            let sampled = (0..=2000).map(|s| s as f64 / 2000.0).map(|t| box_dist2(&[a[0] + t * d[0], a[1] + t * d[1], a[2] + t * d[2]], &lo, &hi));
            let min = sampled.fold(f64::INFINITY, f64::min);
            assert!(min - g < 1e-2, "bound {g} far below sampled minimum {min}");
        }
    }

    #[test]
    fn spatial_support_median_and_radius() {
        let p = SupportParams::default();
        assert!((p.beam_spacing_rad - 26.8f64.to_radians() / 63.0).abs() < 1e-15);
        assert_eq!(p.radius_at([1.0, 0.0]), 0.5);
        let far = p.radius_at([20.0, 0.0]);
        assert!((far - 0.6 * 400.0 * p.beam_spacing_rad / 1.73).abs() < 1e-12);
        let pts = [[0.0, 0.0, 1.0], [0.1, 0.0, 3.0], [0.0, 0.1, 2.0], [0.2, 0.2, 10.0], [3.0, 3.0, 7.0]];
        let s = Support::new(&pts, p).unwrap();
        assert_eq!(s.query([0.0, 0.0]), Some(2.5)); // four points within 0.5 m: 1, 2, 3, 10
        assert_eq!(s.query([3.0, 3.2]), Some(7.0));
        assert_eq!(s.query([1.5, 1.5]), None);
        assert_eq!(s.query([f64::NAN, 0.0]), None);
        assert!(s.query_batch(&[[f64::NAN, 0.0]]).is_err());
        assert_eq!(s.bounds(), Some([0.0, 3.0, 0.0, 3.0]));
        assert!(Support::new(&pts, SupportParams { min_radius: 0.0, ..p }).is_err());
        assert!(Support::new(&pts, SupportParams { max_radius: 0.1, ..p }).is_err());
        let empty = Support::new::<f64>(&[], p).unwrap();
        assert_eq!(empty.query([0.0, 0.0]), None);
        assert_eq!(empty.bounds(), None);
    }

    fn brute_support(pts: &[[f64; 3]], p: SupportParams, q: [f64; 2]) -> Option<f64> {
        let rho = p.radius_at(q);
        let mut z: Vec<f64> = pts.iter().filter(|x| dist2(&[x[0], x[1]], &q) <= rho * rho).map(|x| x[2]).collect();
        z.sort_by(f64::total_cmp);
        let n = z.len();
        match n {
            0 => None,
            _ if n % 2 == 1 => Some(z[n / 2]),
            _ => Some(0.5 * (z[n / 2 - 1] + z[n / 2])),
        }
    }

    #[test]
    fn spatial_cell_mask_decides_clear_cases_and_leaves_the_rest() {
        let m = CellMask::new(&[[0.0, 0.0], [3.0, 2.0]], Some([0.0, 3.0, 0.0, 2.0])).unwrap();
        assert_eq!(m.decide([0.01, 0.01], 0.5), Some(true), "a sample in an occupied cell");
        assert_eq!(m.decide([0.01, 0.01], 0.3), None, "a radius below the cell's diagonal");
        assert_eq!(m.decide([1.5, 1.0], 0.5), Some(false), "no occupied cell near the disc");
        assert_eq!(m.decide([-9.0, 40.0], 0.5), Some(false), "a disc outside the extent");
        assert_eq!(m.decide([0.6, 0.0], 0.5), None, "an occupied cell within the widened box");
        assert_eq!(m.decide([1.5, 1.0], 30.0), None, "too many cells to test");
        assert_eq!(m.decide([1e300, -1e300], 0.5), Some(false), "a far sample (cells saturate)");
        assert_eq!(m.decide([1.5, 1.0], f64::INFINITY), None, "an unbounded radius");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn spatial_prop_supported_matches_brute_force(seed in 0u64..1_000_000, n in 1usize..300, min_radius in 0.05f64..1.0,
                                                      on_grid in any::<bool>()) {
            // patches of points with empty ground between them, and queries on cell borders
            let mut rng = Lcg::new(seed);
            let centres = rand_points::<2>(&mut rng, 4, 6.0, false);
            let snap = |v: f64| if on_grid { (v * 4.0).round() / 4.0 } else { v };
            let pts: Vec<[f64; 3]> = (0..n).map(|i| {
                let c = centres[i % 4];
                [snap(c[0] + rng.uniform(-1.0, 1.0) as f64), snap(c[1] + rng.uniform(-1.0, 1.0) as f64), 0.0]
            }).collect();
            let p = SupportParams { min_radius, factor: 0.6, origin: [0.5, -0.5], ..SupportParams::default() };
            let s = Support::new(&pts, p).unwrap();
            prop_assert!(s.mask.is_some());
            let mut scratch = Scratch::default();
            for q in rand_points::<2>(&mut rng, 60, 9.0, on_grid) {
                prop_assert_eq!(s.supported_with(q, &mut scratch), brute_support(&pts, p, q).is_some(), "at {:?}", q);
            }
        }

        #[test]
        fn spatial_prop_2d_matches_brute_force(seed in 0u64..1_000_000, n in 0usize..400, k in 0usize..40,
                                               r in 0.0f64..3.0, grid in any::<bool>()) {
            let mut rng = Lcg::new(seed);
            let mut pts = rand_points::<2>(&mut rng, n, 4.0, grid);
            // duplicates and a collinear run
            let dup: Vec<[f64; 2]> = pts.iter().take(n / 4).copied().collect();
            pts.extend(dup);
            pts.extend((0..n / 8).map(|i| [i as f64 * 0.3 - 2.0, 0.7]));
            let qs = rand_points::<2>(&mut rng, 25, 5.0, grid);
            check_all(&pts, &qs, k, r);
        }

        #[test]
        fn spatial_prop_3d_matches_brute_force(seed in 0u64..1_000_000, n in 0usize..300, k in 0usize..20,
                                               r in 0.0f64..3.0, grid in any::<bool>()) {
            let mut rng = Lcg::new(seed);
            let mut pts = rand_points::<3>(&mut rng, n, 4.0, grid);
            let dup: Vec<[f64; 3]> = pts.iter().take(n / 4).copied().collect();
            pts.extend(dup);
            pts.extend((0..n / 8).map(|i| [i as f64 * 0.3 - 2.0, 0.7, -0.2]));
            let qs = rand_points::<3>(&mut rng, 25, 5.0, grid);
            check_all(&pts, &qs, k, r);
        }

        #[test]
        fn spatial_prop_support_matches_brute_force(seed in 0u64..1_000_000, n in 0usize..300, factor in 0.0f64..2.0) {
            let mut rng = Lcg::new(seed);
            let pts: Vec<[f64; 3]> = rand_points::<3>(&mut rng, n, 15.0, false);
            let p = SupportParams { factor, origin: [1.0, -2.0], ..SupportParams::default() };
            let s = Support::new(&pts, p).unwrap();
            let qs = rand_points::<2>(&mut rng, 30, 16.0, false);
            let got = s.query_batch(&qs).unwrap();
            for (q, g) in qs.iter().zip(got) {
                prop_assert_eq!(g, brute_support(&pts, p, *q));
            }
        }
    }
}
