//! RRT (Kuffner & LaValle) over (x, y), with z from the support query, and the RRT* (Karaman &
//! Frazzoli) and path-shortcutting options of DESIGN.md section 7.
//!
//! A node is valid when a disc of radius `robot_radius + margin` there is free of obstacle points
//! and the point is supported; an edge is valid when the disc swept along it is free
//! ([`KdTree::segment_free`], exact) and its interior is supported at samples at most
//! `edge_resolution` apart (its endpoints are nodes, already checked). A per-plan cell bitmap
//! (`clearance.rs`) answers the disc and swept-disc tests where its cells decide them; the k-d
//! tree answers the rest, so every answer is the exact one.
//!
//! Randomness comes from a xoshiro256** generator seeded through splitmix64, so a plan depends
//! only on its inputs and `seed` whenever the iteration cap ends the search; a time cap that fires
//! first makes the result depend on timing. Every loop is bounded (iterations, time, tree size).

use std::time::Instant;

use crate::clearance::ClearanceMask;
use crate::error::{Error, Result};
use crate::spatial::{check_rows, coord_ok, KdTree, Scratch, Support, SPATIAL_COORD_LIMIT};

/// Most support samples along one edge; a longer edge is invalid (5 km at the default 0.25 m). Bounds
/// the work one edge check can cost whatever the inputs (a fuzz input with 1e29 m steps once spun).
const MAX_EDGE_SAMPLES: f64 = 2e4;

/// Largest side of the sampling region in metres: a planner over more than 10 km is an input error.
pub const MAX_PLANNING_EXTENT: f64 = 1e4;

/// Parameters of [`plan_rrt`].
#[derive(Debug, Clone, PartialEq)]
pub struct RrtParams {
    /// Robot disc radius `r` in metres (default 0.3); the driven trajectory is checked with it.
    pub robot_radius: f64,
    /// Tracking margin added to the radius for planning (default 0.15 m).
    pub margin: f64,
    /// Largest extension per iteration in metres (default 0.5).
    pub step: f64,
    /// Probability of sampling the goal (default 0.05, OMPL's default).
    pub goal_bias: f64,
    /// A node this close to the goal in xy reaches it (default 0.3 m).
    pub goal_tolerance: f64,
    /// Sampling region `[xmin, xmax, ymin, ymax]`; `None`: the xy box of the traversable points,
    /// start and goal.
    pub bounds: Option<[f64; 4]>,
    /// Iteration cap (default 10,000); 0 means no cap, allowed only with a time cap.
    pub max_iterations: usize,
    /// Time cap in seconds (default none). A time cap that fires makes the result timing-dependent.
    pub max_time: Option<f64>,
    /// Random seed (default 0).
    pub seed: u64,
    /// RRT*: choose the cheapest parent and rewire neighbours; the search then runs to its caps
    /// and returns the cheapest path found (default false: RRT, which stops at the first path).
    pub star: bool,
    /// Greedy shortcutting of the returned path with the same edge check (default false).
    pub shortcut: bool,
    /// Largest spacing of support samples along an edge in metres (default 0.25).
    pub edge_resolution: f64,
    /// RRT* radius constant `gamma`; `None`: `sqrt(2 (1 + 1/d) area / pi)` with `d = 2` and the
    /// area of the bounds (Karaman & Frazzoli's lower bound with the bounds as free space).
    pub star_gamma: Option<f64>,
    /// Cap of the RRT* radius `gamma * sqrt(ln n / n)`, in multiples of `step` (default 2).
    pub star_radius_steps: f64,
}

impl Default for RrtParams {
    fn default() -> Self {
        RrtParams {
            robot_radius: 0.3,
            margin: 0.15,
            step: 0.5,
            goal_bias: 0.05,
            goal_tolerance: 0.3,
            bounds: None,
            max_iterations: 10_000,
            max_time: None,
            seed: 0,
            star: false,
            shortcut: false,
            edge_resolution: 0.25,
            star_gamma: None,
            star_radius_steps: 2.0,
        }
    }
}

impl RrtParams {
    /// Checks every field (not the bounds against start and goal; [`plan_rrt`] does that).
    pub fn validate(&self) -> Result<()> {
        let positive = |v: f64, what: &str| {
            if v.is_finite() && v > 0.0 && v <= SPATIAL_COORD_LIMIT {
                Ok(())
            } else {
                Err(Error::invalid(format!("{what} must be finite and > 0, got {v}")))
            }
        };
        positive(self.robot_radius, "robot_radius")?;
        positive(self.step, "step")?;
        positive(self.edge_resolution, "edge_resolution")?;
        positive(self.star_radius_steps, "star_radius_steps")?;
        if let Some(g) = self.star_gamma {
            positive(g, "star_gamma")?;
        }
        if !(self.margin >= 0.0 && self.margin <= SPATIAL_COORD_LIMIT) {
            return Err(Error::invalid(format!("margin must be finite and >= 0, got {}", self.margin)));
        }
        if !(self.goal_tolerance >= 0.0 && self.goal_tolerance <= SPATIAL_COORD_LIMIT) {
            return Err(Error::invalid(format!("goal_tolerance must be finite and >= 0, got {}", self.goal_tolerance)));
        }
        if !(0.0..=1.0).contains(&self.goal_bias) {
            return Err(Error::invalid(format!("goal_bias must be in [0, 1], got {}", self.goal_bias)));
        }
        match self.max_time {
            Some(t) if !(t.is_finite() && t > 0.0) => {
                return Err(Error::invalid(format!("max_time must be finite and > 0 seconds, got {t}")));
            }
            None if self.max_iterations == 0 => {
                return Err(Error::invalid("max_iterations = 0 (no iteration cap) needs a max_time"));
            }
            _ => {}
        }
        if let Some(b) = self.bounds {
            check_bounds(b)?;
        }
        Ok(())
    }
}

fn check_bounds(b: [f64; 4]) -> Result<()> {
    if b.iter().any(|&v| !coord_ok(v)) || b[0] >= b[1] || b[2] >= b[3] {
        return Err(Error::invalid(format!("bounds must be finite [xmin, xmax, ymin, ymax] with xmin < xmax and ymin < ymax, got {b:?}")));
    }
    Ok(())
}

/// The result of [`plan_rrt`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RrtResult {
    /// Whether a path to the goal was found.
    pub success: bool,
    /// Why the search ended ("reached the goal", or why it failed).
    pub reason: String,
    /// The path from start to goal, `(x, y, z)` with z from the support query; empty on failure.
    pub path: Vec<[f64; 3]>,
    /// Length of `path` (3-D polyline; 0 on failure).
    pub path_length: f64,
    /// Iterations (samples) run.
    pub iterations: usize,
    /// Nodes added to the tree (the start not counted).
    pub nodes_expanded: usize,
    /// Node and edge validity checks made (each counts once).
    pub validity_checks: usize,
    /// Wall-clock time of the call in seconds.
    pub elapsed_s: f64,
    /// Tree node positions (the start first).
    pub tree_nodes: Vec<[f64; 2]>,
    /// Parent of every tree node (-1 for the start).
    pub tree_parents: Vec<i64>,
}

/// xoshiro256** seeded with splitmix64: small, fast, and the same on every platform.
struct Rng([u64; 4]);

impl Rng {
    fn new(seed: u64) -> Self {
        let mut x = seed;
        let mut split = || {
            x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = x;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        };
        Rng([split(), split(), split(), split()])
    }

    fn next_u64(&mut self) -> u64 {
        let s = &mut self.0;
        let out = s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        out
    }

    /// Uniform in `[0, 1)`.
    fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

#[inline]
fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

#[inline]
fn dist3(a: [f64; 3], b: [f64; 3]) -> f64 {
    let (dx, dy, dz) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    (dx * dx + dy * dy + dz * dz).sqrt()
}

/// The validity checks, counting each call.
struct Checker<'a> {
    obstacles: &'a KdTree<2>,
    /// Decides most disc and swept-disc tests at radius `r` without the k-d tree (set once start
    /// and goal are checked).
    clearance: Option<ClearanceMask>,
    support: &'a Support,
    r: f64,
    resolution: f64,
    scratch: Scratch,
    checks: usize,
}

/// Why a node is invalid.
enum NodeFail {
    Collision,
    Unsupported,
}

impl Checker<'_> {
    /// Whether the disc of radius `r` at `p` is free of obstacle points.
    #[inline]
    fn disc_free(&mut self, p: [f64; 2]) -> bool {
        match self.clearance.as_ref().and_then(|m| m.disc_free(p)) {
            Some(free) => free,
            None => self.obstacles.disc_free_unchecked(&p, self.r, &mut self.scratch),
        }
    }

    /// The node's z, or why it is invalid.
    fn node(&mut self, p: [f64; 2]) -> std::result::Result<f64, NodeFail> {
        self.checks += 1;
        if !self.disc_free(p) {
            return Err(NodeFail::Collision);
        }
        self.support.query_with(p, &mut self.scratch).ok_or(NodeFail::Unsupported)
    }

    /// Whether the node is valid, as [`Checker::node`] (one check) but without computing its z
    /// (see [`Checker::z`]), which only the nodes of the returned path need.
    fn node_ok(&mut self, p: [f64; 2]) -> std::result::Result<(), NodeFail> {
        self.checks += 1;
        if !self.disc_free(p) {
            return Err(NodeFail::Collision);
        }
        if !self.support.supported_with(p, &mut self.scratch) {
            return Err(NodeFail::Unsupported);
        }
        Ok(())
    }

    /// The z of a node that passed [`Checker::node_ok`] (not counted as a check).
    fn z(&mut self, p: [f64; 2]) -> Option<f64> {
        self.support.query_with(p, &mut self.scratch)
    }

    /// Whether the edge `a -> b` (between valid nodes) is valid.
    fn edge(&mut self, a: [f64; 2], b: [f64; 2]) -> bool {
        self.checks += 1;
        let n = (dist(a, b) / self.resolution).ceil();
        if n.is_nan() || n > MAX_EDGE_SAMPLES {
            return false;
        }
        let cells_free = self.clearance.as_ref().is_some_and(|m| m.segment_free(a, b));
        if !cells_free && !self.obstacles.segment_free_unchecked(&a, &b, self.r, &mut self.scratch) {
            return false;
        }
        let n = n as usize;
        (1..n).all(|i| {
            let t = i as f64 / n as f64;
            let q = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
            self.support.supported_with(q, &mut self.scratch)
        })
    }
}

/// Up to this many tree nodes, [`Grid::nearest`] scans them all ([`crate::simd::nearest_2d`])
/// instead of searching the grid: on the bench's scenes (trees of 310 nodes at the median) this
/// took 0.92x the planning time of the grid search alone, and 512 measured as fast as 768 or 1024.
const SCAN_NODES: usize = 512;

/// Fine cells per side of a coarse block of [`Grid`].
const BLOCK: usize = 8;

/// Rings of fine cells [`Grid::nearest`] searches before it switches to the coarse blocks.
const FINE_RINGS: usize = 2;

/// Up to this many blocks with nodes, [`Grid::nearest`] scans their list instead of rings of
/// blocks.
const LIST_BLOCKS: usize = 64;

/// A coarse block of the grid: the tight box of its nodes, their ids (insertion order) and
/// positions.
#[derive(Clone)]
struct Block {
    lo: [f64; 2],
    hi: [f64; 2],
    ids: Vec<u32>,
    pos: Vec<[f64; 2]>,
}

/// A uniform grid of tree nodes over the bounds, for nearest and radius queries as the tree grows,
/// with a coarse level of [`BLOCK`] x [`BLOCK`] cells (node lists and tight boxes) so that a
/// nearest search far from the tree skips empty space instead of visiting every cell.
struct Grid {
    origin: [f64; 2],
    cell: f64,
    nx: usize,
    ny: usize,
    cells: Vec<Vec<u32>>,
    bx: usize,
    by: usize,
    blocks: Vec<Block>,
    /// The blocks that hold nodes, in the order they got their first.
    used: Vec<u32>,
    /// Absolute slack subtracted from the ring bounds, so that rounding in the cell index of a
    /// node can never end a search early.
    slack: f64,
    /// Node coordinates by id (x and y apart), for the brute-force scan of a small tree.
    xs: Vec<f64>,
    ys: Vec<f64>,
}

impl Grid {
    /// Cells of at least `step` and at most 256 per axis.
    fn new(b: [f64; 4], step: f64) -> Self {
        let (w, h) = (b[1] - b[0], b[3] - b[2]);
        let cell = step.max(w.max(h) / 256.0);
        let nx = ((w / cell).ceil() as usize).clamp(1, 257);
        let ny = ((h / cell).ceil() as usize).clamp(1, 257);
        let (bx, by) = (nx.div_ceil(BLOCK), ny.div_ceil(BLOCK));
        let block = Block { lo: [f64::INFINITY; 2], hi: [f64::NEG_INFINITY; 2], ids: Vec::new(), pos: Vec::new() };
        let scale = b.iter().fold(w.max(h), |m, v| m.max(v.abs()));
        Grid {
            origin: [b[0], b[2]],
            cell,
            nx,
            ny,
            cells: vec![Vec::new(); nx * ny],
            bx,
            by,
            blocks: vec![block; bx * by],
            used: Vec::new(),
            slack: 1e-9 * (1.0 + scale),
            xs: Vec::new(),
            ys: Vec::new(),
        }
    }

    /// The cell of `p`, clamped into the grid (a float-to-int cast saturates, NaN to 0).
    fn cell_of(&self, p: [f64; 2]) -> (usize, usize) {
        let cx = ((p[0] - self.origin[0]) / self.cell).floor().max(0.0) as usize;
        let cy = ((p[1] - self.origin[1]) / self.cell).floor().max(0.0) as usize;
        (cx.min(self.nx - 1), cy.min(self.ny - 1))
    }

    fn insert(&mut self, id: u32, p: [f64; 2]) {
        debug_assert_eq!(id as usize, self.xs.len());
        self.xs.push(p[0]);
        self.ys.push(p[1]);
        let (cx, cy) = self.cell_of(p);
        self.cells[cy * self.nx + cx].push(id);
        let bi = (cy / BLOCK) * self.bx + cx / BLOCK;
        let b = &mut self.blocks[bi];
        if b.ids.is_empty() {
            self.used.push(bi as u32);
        }
        b.lo = [b.lo[0].min(p[0]), b.lo[1].min(p[1])];
        b.hi = [b.hi[0].max(p[0]), b.hi[1].max(p[1])];
        b.ids.push(id);
        b.pos.push(p);
    }

    /// Whether a ring search around `p`, in cell `c` of a grid of `n` cells `size` wide, may stop
    /// after ring `k`: every cell outside the square of rings `0..=k` is farther from `p` than
    /// `best` (less the slack). A side of the square at the grid's edge has no cells beyond it.
    fn done(&self, p: [f64; 2], c: [usize; 2], n: [usize; 2], size: f64, k: usize, best: f64) -> bool {
        let mut bound = f64::INFINITY;
        for a in 0..2 {
            if c[a] > k {
                bound = bound.min(p[a] - (self.origin[a] + (c[a] - k) as f64 * size));
            }
            if c[a] + k + 1 < n[a] {
                bound = bound.min(self.origin[a] + (c[a] + k + 1) as f64 * size - p[a]);
            }
        }
        if bound == f64::INFINITY {
            return true; // the square covers the grid
        }
        let bound = bound - self.slack;
        bound > 0.0 && best < bound * bound
    }

    /// The nearest node to `p` (ties: lowest id): a vector scan of every node while the tree
    /// has at most [`SCAN_NODES`], else [`Grid::search`] (the same answer). `None` only for an
    /// empty grid.
    fn nearest(&self, p: [f64; 2], nodes: &[[f64; 2]]) -> Option<u32> {
        if self.xs.len() <= SCAN_NODES {
            return crate::simd::nearest_2d(crate::simd::Isa::detect(), p, &self.xs, &self.ys);
        }
        self.search(p, nodes)
    }

    /// The nearest node to `p` (ties: lowest id). Searches rings of cells outwards for
    /// [`FINE_RINGS`] rings (skipped when `p`'s block is empty), then the blocks: the list of
    /// those with nodes while it is short, else rings of blocks; either skips blocks whose box is
    /// farther than the best node found, until no farther cell or block can hold a closer node.
    /// `None` only for an empty grid.
    fn search(&self, p: [f64; 2], nodes: &[[f64; 2]]) -> Option<u32> {
        let consider = |best: &mut (f64, u32), id: u32, n: [f64; 2]| {
            let (dx, dy) = (n[0] - p[0], n[1] - p[1]);
            let d2 = dx * dx + dy * dy;
            if d2 < best.0 || (d2 == best.0 && id < best.1) {
                *best = (d2, id);
            }
        };
        let mut best = (f64::INFINITY, u32::MAX);
        let (cx, cy) = self.cell_of(p);
        let (bx, by) = (cx / BLOCK, cy / BLOCK);
        let fine = [self.nx, self.ny];
        let visit_cell = |best: &mut (f64, u32), gx: usize, gy: usize| {
            for &id in &self.cells[gy * self.nx + gx] {
                consider(best, id, nodes[id as usize]);
            }
        };
        let done_fine = |best: &(f64, u32), k: usize| self.done(p, [cx, cy], fine, self.cell, k, best.0);
        let searched = !self.blocks[by * self.bx + bx].ids.is_empty() && rings([cx, cy], fine, FINE_RINGS, &mut best, visit_cell, done_fine);
        let scan = |best: &mut (f64, u32), b: &Block| {
            for (&id, &n) in b.ids.iter().zip(&b.pos) {
                consider(best, id, n);
            }
        };
        if !searched && self.used.len() <= LIST_BLOCKS {
            // Few blocks hold nodes: the nearest block box first, then every block that is not
            // farther than the best node found.
            let mut d2 = [0.0f64; LIST_BLOCKS];
            let mut first = 0;
            for (j, &bi) in self.used.iter().enumerate() {
                let b = &self.blocks[bi as usize];
                d2[j] = box_dist2(p, b.lo, b.hi);
                if d2[j] < d2[first] {
                    first = j;
                }
            }
            if let Some(&bi) = self.used.get(first) {
                scan(&mut best, &self.blocks[bi as usize]);
            }
            for (j, &bi) in self.used.iter().enumerate() {
                if j != first && d2[j] <= best.0 {
                    scan(&mut best, &self.blocks[bi as usize]);
                }
            }
        } else if !searched {
            let visit_block = |best: &mut (f64, u32), gx: usize, gy: usize| {
                let b = &self.blocks[gy * self.bx + gx];
                if !b.ids.is_empty() && box_dist2(p, b.lo, b.hi) <= best.0 {
                    scan(best, b);
                }
            };
            let coarse = [self.bx, self.by];
            let size = self.cell * BLOCK as f64;
            let done_coarse = |best: &(f64, u32), k: usize| self.done(p, [bx, by], coarse, size, k, best.0);
            rings([bx, by], coarse, self.bx.max(self.by), &mut best, visit_block, done_coarse);
        }
        (best.1 != u32::MAX).then_some(best.1)
    }

    /// Ids of the nodes within `r` of `p` (`d^2 <= r^2`), ascending, into `out`.
    fn within(&self, p: [f64; 2], r: f64, nodes: &[[f64; 2]], out: &mut Vec<u32>) {
        out.clear();
        let (x0, y0) = self.cell_of([p[0] - r, p[1] - r]);
        let (x1, y1) = self.cell_of([p[0] + r, p[1] + r]);
        for gy in y0..=y1 {
            for gx in x0..=x1 {
                for &id in &self.cells[gy * self.nx + gx] {
                    let n = nodes[id as usize];
                    let (dx, dy) = (n[0] - p[0], n[1] - p[1]);
                    if dx * dx + dy * dy <= r * r {
                        out.push(id);
                    }
                }
            }
        }
        out.sort_unstable();
    }
}

/// Visits the cells of the square rings `0, 1, ..., kmax` around cell `c` of a grid of `n` cells
/// (only the parts inside the grid), ring by ring: `visit(state, gx, gy)` for every cell, then
/// `stop(state, k)` once ring `k` is complete. Returns true when `stop` ended the search.
fn rings<S>(c: [usize; 2], n: [usize; 2], kmax: usize, state: &mut S, visit: impl Fn(&mut S, usize, usize), stop: impl Fn(&S, usize) -> bool) -> bool {
    let (cx, cy) = (c[0] as isize, c[1] as isize);
    let (nx, ny) = (n[0] as isize, n[1] as isize);
    for k in 0..=kmax as isize {
        if k == 0 {
            visit(state, c[0], c[1]);
        } else {
            let (x0, x1) = ((cx - k).max(0), (cx + k).min(nx - 1));
            for gy in [cy - k, cy + k] {
                if (0..ny).contains(&gy) {
                    for gx in x0..=x1 {
                        visit(state, gx as usize, gy as usize);
                    }
                }
            }
            let (y0, y1) = ((cy - k + 1).max(0), (cy + k - 1).min(ny - 1));
            for gx in [cx - k, cx + k] {
                if (0..nx).contains(&gx) {
                    for gy in y0..=y1 {
                        visit(state, gx as usize, gy as usize);
                    }
                }
            }
        }
        if stop(state, k as usize) {
            return true;
        }
    }
    false
}

/// Squared distance from `p` to the box `[lo, hi]` (0 inside); never more than the distance to
/// any point in the box, as it is summed the same way.
#[inline]
fn box_dist2(p: [f64; 2], lo: [f64; 2], hi: [f64; 2]) -> f64 {
    let mut s = 0.0;
    for a in 0..2 {
        let d = if p[a] < lo[a] {
            lo[a] - p[a]
        } else if p[a] > hi[a] {
            p[a] - hi[a]
        } else {
            0.0
        };
        s += d * d;
    }
    s
}

/// The growing tree.
struct Tree {
    pos: Vec<[f64; 2]>,
    parent: Vec<u32>,
    cost: Vec<f64>,
    /// Children lists, kept only for RRT* (cost propagation after a rewire).
    children: Vec<Vec<u32>>,
}

const ROOT: u32 = u32::MAX;

impl Tree {
    fn push(&mut self, p: [f64; 2], parent: u32, cost: f64, star: bool) -> u32 {
        let id = self.pos.len() as u32;
        self.pos.push(p);
        self.parent.push(parent);
        self.cost.push(cost);
        if star {
            self.children.push(Vec::new());
            if parent != ROOT {
                self.children[parent as usize].push(id);
            }
        }
        id
    }

    /// Makes `new_parent` the parent of `j` at cost `c`, lowering the costs of `j`'s subtree.
    fn rewire(&mut self, j: u32, new_parent: u32, c: f64) {
        let old = self.parent[j as usize];
        if old != ROOT {
            self.children[old as usize].retain(|&x| x != j);
        }
        self.parent[j as usize] = new_parent;
        self.children[new_parent as usize].push(j);
        let delta = self.cost[j as usize] - c;
        self.cost[j as usize] = c;
        let mut stack: Vec<u32> = self.children[j as usize].clone();
        let mut budget = self.pos.len(); // a tree has no cycles; the budget only guards the loop
        while let Some(x) = stack.pop() {
            if budget == 0 {
                break;
            }
            budget -= 1;
            self.cost[x as usize] -= delta;
            stack.extend_from_slice(&self.children[x as usize]);
        }
    }

    /// Node ids from the root to `id`.
    fn branch(&self, id: u32) -> Vec<u32> {
        let mut out = vec![id];
        let mut cur = id;
        while self.parent[cur as usize] != ROOT && out.len() <= self.pos.len() {
            cur = self.parent[cur as usize];
            out.push(cur);
        }
        out.reverse();
        out
    }
}

fn polyline_length(path: &[[f64; 3]]) -> f64 {
    path.windows(2).map(|w| dist3(w[0], w[1])).sum()
}

/// Greedy shortcutting: from each vertex, jump to the farthest later vertex whose straight edge
/// is valid and shorter than the path between them.
fn shortcut(path: Vec<[f64; 3]>, chk: &mut Checker<'_>) -> Vec<[f64; 3]> {
    if path.len() < 3 {
        return path;
    }
    let mut prefix = vec![0.0; path.len()];
    for i in 1..path.len() {
        prefix[i] = prefix[i - 1] + dist3(path[i - 1], path[i]);
    }
    let xy = |p: [f64; 3]| [p[0], p[1]];
    let last = path.len() - 1;
    let mut out = vec![path[0]];
    let mut i = 0;
    while i < last {
        let mut next = i + 1;
        for j in (i + 2..=last).rev() {
            if dist3(path[i], path[j]) < prefix[j] - prefix[i] && chk.edge(xy(path[i]), xy(path[j])) {
                next = j;
                break;
            }
        }
        out.push(path[next]);
        i = next;
    }
    out
}

/// Plans a path from `start` to `goal` (both (x, y)) with RRT or RRT* (see [`RrtParams`]).
///
/// Errors ([`Error::InvalidArgument`]): non-finite start or goal, start or goal outside the
/// bounds, invalid parameters. A start or goal in collision or without support, or a search that
/// ends at its caps, is a reported failure (`success = false` with a reason), never an error.
///
/// ```
/// use tenext_core::{plan_rrt, KdTree, RrtParams, Support, SupportParams};
/// let ground: Vec<[f64; 3]> = (0..41 * 41).map(|i| [(i % 41) as f64 * 0.25 - 5.0, (i / 41) as f64 * 0.25 - 5.0, 0.0]).collect();
/// let support = Support::new(&ground, SupportParams::default()).unwrap();
/// let obstacles = KdTree::new(&[[0.0f64, 0.0], [0.0, 0.1], [0.0, -0.1]]).unwrap();
/// let res = plan_rrt(&obstacles, &support, [-3.0, 0.0], [3.0, 0.0], &RrtParams::default()).unwrap();
/// assert!(res.success, "{}", res.reason);
/// assert_eq!(res.path.last().map(|p| [p[0], p[1]]), Some([3.0, 0.0]));
/// ```
pub fn plan_rrt(obstacles: &KdTree<2>, support: &Support, start: [f64; 2], goal: [f64; 2], params: &RrtParams) -> Result<RrtResult> {
    let t0 = Instant::now();
    params.validate()?;
    check_rows(&[start], "start")?;
    check_rows(&[goal], "goal")?;
    let bounds = match params.bounds {
        Some(b) => b,
        None => derived_bounds(support, start, goal, params.step),
    };
    check_bounds(bounds)?;
    if bounds[1] - bounds[0] > MAX_PLANNING_EXTENT || bounds[3] - bounds[2] > MAX_PLANNING_EXTENT {
        return Err(Error::invalid(format!(
            "the sampling region {bounds:?} is wider than {MAX_PLANNING_EXTENT} m (start, goal or support points far apart): \
             pass tighter bounds"
        )));
    }
    if params.step > MAX_PLANNING_EXTENT {
        return Err(Error::invalid(format!("step {} m exceeds {MAX_PLANNING_EXTENT} m", params.step)));
    }
    let inside = |p: [f64; 2]| p[0] >= bounds[0] && p[0] <= bounds[1] && p[1] >= bounds[2] && p[1] <= bounds[3];
    if !inside(start) {
        return Err(Error::invalid(format!("start {start:?} is outside the bounds {bounds:?}")));
    }
    if !inside(goal) {
        return Err(Error::invalid(format!("goal {goal:?} is outside the bounds {bounds:?}")));
    }

    let r = params.robot_radius + params.margin;
    let mut chk = Checker {
        obstacles,
        clearance: None,
        support,
        r,
        resolution: params.edge_resolution,
        scratch: Scratch::default(),
        checks: 0,
    };
    let mut res = RrtResult::default();
    let finish = |mut res: RrtResult, chk: &Checker<'_>, tree: Option<&Tree>| {
        res.validity_checks = chk.checks;
        if let Some(t) = tree {
            res.tree_nodes = t.pos.clone();
            res.tree_parents = t.parent.iter().map(|&p| if p == ROOT { -1 } else { p as i64 }).collect();
            res.nodes_expanded = t.pos.len() - 1;
        }
        res.elapsed_s = t0.elapsed().as_secs_f64();
        res
    };
    let fail_node = |what: &str, f: NodeFail| match f {
        NodeFail::Collision => format!("{what} is in collision (an obstacle point is closer than robot_radius + margin)"),
        NodeFail::Unsupported => format!("{what} has no support (no traversable point nearby; unknown space is not free)"),
    };
    let z_start = match chk.node(start) {
        Ok(z) => z,
        Err(f) => {
            res.reason = fail_node("start", f);
            return Ok(finish(res, &chk, None));
        }
    };
    let z_goal = match chk.node(goal) {
        Ok(z) => z,
        Err(f) => {
            res.reason = fail_node("goal", f);
            return Ok(finish(res, &chk, None));
        }
    };

    // Built per plan, for the plan's radius, once start and goal are valid (a plan that fails
    // there skips it; their two checks are exact): 0.14 ms on a bench scene of 9.7k obstacle
    // points, which the search's tests repay (0.91-0.93x the planning time at the median pair).
    chk.clearance = ClearanceMask::new(obstacles, r, bounds);
    let star = params.star;
    let mut tree = Tree { pos: Vec::new(), parent: Vec::new(), cost: Vec::new(), children: Vec::new() };
    tree.push(start, ROOT, 0.0, star);
    let mut grid = Grid::new(bounds, params.step);
    grid.insert(0, start);
    let mut rng = Rng::new(params.seed);
    let area = (bounds[1] - bounds[0]) * (bounds[3] - bounds[2]);
    let gamma = params.star_gamma.unwrap_or_else(|| (3.0 * area / std::f64::consts::PI).sqrt());
    let radius_cap = params.star_radius_steps * params.step;
    let cap = if params.max_iterations == 0 { usize::MAX } else { params.max_iterations };
    let max_nodes = u32::MAX as usize - 1;

    let mut goal_nodes: Vec<u32> = Vec::new();
    if dist(start, goal) <= params.goal_tolerance {
        goal_nodes.push(0);
    }
    let mut near: Vec<u32> = Vec::new();
    let mut cands: Vec<(f64, u32)> = Vec::new();
    let mut timed_out = false;
    while res.iterations < cap && (star || goal_nodes.is_empty()) && tree.pos.len() < max_nodes {
        if let Some(tmax) = params.max_time {
            if t0.elapsed().as_secs_f64() >= tmax {
                timed_out = true;
                break;
            }
        }
        res.iterations += 1;
        let sample = if rng.uniform() < params.goal_bias {
            goal
        } else {
            let (u, v) = (rng.uniform(), rng.uniform());
            [bounds[0] + u * (bounds[1] - bounds[0]), bounds[2] + v * (bounds[3] - bounds[2])]
        };
        let Some(nearest) = grid.nearest(sample, &tree.pos) else { break };
        let pn = tree.pos[nearest as usize];
        let d = dist(pn, sample);
        if d.is_nan() || d <= 0.0 {
            continue;
        }
        let new = if d <= params.step {
            sample
        } else {
            let s = params.step / d;
            [pn[0] + s * (sample[0] - pn[0]), pn[1] + s * (sample[1] - pn[1])]
        };
        if chk.node_ok(new).is_err() || !chk.edge(pn, new) {
            continue;
        }
        let mut parent = nearest;
        let mut cost = tree.cost[nearest as usize] + dist(pn, new);
        if star {
            let n = tree.pos.len() as f64;
            let radius = (gamma * (n.ln() / n).sqrt()).min(radius_cap);
            grid.within(new, radius, &tree.pos, &mut near);
            cands.clear();
            cands.extend(near.iter().filter(|&&j| j != nearest).map(|&j| (tree.cost[j as usize] + dist(tree.pos[j as usize], new), j)));
            cands.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            for &(c, j) in &cands {
                if c >= cost {
                    break;
                }
                if chk.edge(tree.pos[j as usize], new) {
                    parent = j;
                    cost = c;
                    break;
                }
            }
        }
        let id = tree.push(new, parent, cost, star);
        grid.insert(id, new);
        if star {
            for &j in &near {
                if j == parent {
                    continue;
                }
                let c = cost + dist(new, tree.pos[j as usize]);
                if c < tree.cost[j as usize] && chk.edge(new, tree.pos[j as usize]) {
                    tree.rewire(j, id, c);
                }
            }
        }
        if dist(new, goal) <= params.goal_tolerance {
            goal_nodes.push(id);
        }
    }

    // The cheapest node within tolerance (plain RRT has at most one).
    let best = goal_nodes.iter().map(|&g| (tree.cost[g as usize] + dist(tree.pos[g as usize], goal), g)).min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let Some((_, g)) = best else {
        res.reason = if timed_out {
            format!("time cap ({} s) reached without reaching the goal", params.max_time.unwrap_or(0.0))
        } else if res.iterations >= cap {
            format!("iteration cap ({cap}) reached without reaching the goal")
        } else {
            "tree size limit reached without reaching the goal".to_string()
        };
        return Ok(finish(res, &chk, Some(&tree)));
    };
    // z only for the nodes of the path: every tree node is supported, so the support query has a
    // value there (the start's is the one its node check found).
    let mut path: Vec<[f64; 3]> = tree.branch(g).into_iter().map(|i| {
        let p = tree.pos[i as usize];
        let z = if i == 0 { z_start } else { chk.z(p).unwrap_or(f64::NAN) };
        [p[0], p[1], z]
    }).collect();
    let end = tree.pos[g as usize];
    if end != goal && chk.edge(end, goal) {
        path.push([goal[0], goal[1], z_goal]);
    }
    if params.shortcut {
        path = shortcut(path, &mut chk);
    }
    if path.len() == 1 {
        // The start itself is within tolerance (the goal, exactly, or its edge is blocked): a success is
        // still a polyline of at least two points, so that callers never special-case it.
        path.push(path[0]);
    }
    res.success = true;
    res.reason = "reached the goal".to_string();
    res.path_length = polyline_length(&path);
    res.path = path;
    Ok(finish(res, &chk, Some(&tree)))
}

/// The xy box of the traversable points, start and goal; a degenerate axis is padded by `step`.
fn derived_bounds(support: &Support, start: [f64; 2], goal: [f64; 2], step: f64) -> [f64; 4] {
    let mut b = support.bounds().unwrap_or([start[0], start[0], start[1], start[1]]);
    for p in [start, goal] {
        b[0] = b[0].min(p[0]);
        b[1] = b[1].max(p[0]);
        b[2] = b[2].min(p[1]);
        b[3] = b[3].max(p[1]);
    }
    for a in [0, 2] {
        if b[a] >= b[a + 1] {
            b[a] -= step;
            b[a + 1] += step;
        }
    }
    b
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spatial::SupportParams;
    use crate::test_utils::Lcg;

    /// Flat ground on a 0.25 m grid over `[-h, h]^2`.
    fn ground(h: f64) -> Support {
        let n = (2.0 * h / 0.25).round() as usize + 1;
        let pts: Vec<[f64; 3]> = (0..n * n).map(|i| [(i % n) as f64 * 0.25 - h, (i / n) as f64 * 0.25 - h, 0.0]).collect();
        Support::new(&pts, SupportParams::default()).unwrap()
    }

    /// Points on circles (obstacle outlines), 0.05 m apart.
    fn circles(list: &[([f64; 2], f64)]) -> KdTree<2> {
        let mut pts = Vec::new();
        for &(c, r) in list {
            let n = ((std::f64::consts::TAU * r / 0.05).ceil() as usize).max(8);
            pts.extend((0..n).map(|i| {
                let a = std::f64::consts::TAU * i as f64 / n as f64;
                [c[0] + r * a.cos(), c[1] + r * a.sin()]
            }));
        }
        KdTree::new(&pts).unwrap()
    }

    fn random_discs(seed: u64, count: usize, h: f64) -> KdTree<2> {
        let mut rng = Lcg::new(seed);
        let list: Vec<([f64; 2], f64)> = (0..count)
            .map(|_| ([rng.uniform(-h as f32, h as f32) as f64, rng.uniform(-h as f32, h as f32) as f64], rng.uniform(0.2, 1.0) as f64))
            .filter(|(c, r)| dist(*c, [-8.0, -8.0]) > r + 1.0 && dist(*c, [8.0, 8.0]) > r + 1.0)
            .collect();
        circles(&list)
    }

    fn assert_valid(res: &RrtResult, obstacles: &KdTree<2>, p: &RrtParams, start: [f64; 2], goal: [f64; 2]) {
        assert!(res.success, "{}", res.reason);
        let first = res.path.first().unwrap();
        assert_eq!([first[0], first[1]], start);
        let last = res.path.last().unwrap();
        assert!(dist([last[0], last[1]], goal) <= p.goal_tolerance);
        let r = p.robot_radius + p.margin;
        for w in res.path.windows(2) {
            assert!(obstacles.segment_free(&[w[0][0], w[0][1]], &[w[1][0], w[1][1]], r).unwrap(), "segment {:?} collides", w);
        }
        assert!((polyline_length(&res.path) - res.path_length).abs() < 1e-12);
        assert_eq!(res.tree_nodes.len(), res.tree_parents.len());
        assert_eq!(res.tree_parents[0], -1);
        assert!(res.tree_parents[1..].iter().all(|&q| q >= 0 && (q as usize) < res.tree_nodes.len()));
    }

    fn params(seed: u64) -> RrtParams {
        RrtParams { seed, bounds: Some([-10.0, 10.0, -10.0, 10.0]), max_iterations: 4000, ..RrtParams::default() }
    }

    #[test]
    fn rrt_finds_a_path_in_open_space() {
        let support = ground(10.0);
        let obstacles = random_discs(1, 12, 9.0);
        for seed in 0..3 {
            let p = params(seed);
            let res = plan_rrt(&obstacles, &support, [-8.0, -8.0], [8.0, 8.0], &p).unwrap();
            assert_valid(&res, &obstacles, &p, [-8.0, -8.0], [8.0, 8.0]);
            assert_eq!(res.path.last().map(|q| [q[0], q[1]]), Some([8.0, 8.0]));
            assert!(res.path.iter().all(|q| q[2] == 0.0));
            assert!(res.validity_checks >= res.nodes_expanded * 2);
            assert_eq!(res.nodes_expanded + 1, res.tree_nodes.len());
        }
    }

    #[test]
    fn rrt_reports_failure_when_the_goal_is_walled_off() {
        let support = ground(10.0);
        let obstacles = circles(&[([5.0, 5.0], 2.0)]);
        let p = RrtParams { max_iterations: 1500, ..params(3) };
        let res = plan_rrt(&obstacles, &support, [-5.0, -5.0], [5.0, 5.0], &p).unwrap();
        assert!(!res.success);
        assert!(res.path.is_empty() && res.path_length == 0.0);
        assert!(res.reason.contains("iteration cap"), "{}", res.reason);
        assert_eq!(res.iterations, 1500);
        // every tree node stays outside the wall
        assert!(res.tree_nodes.iter().all(|&q| dist(q, [5.0, 5.0]) > 2.0));
        // the same with RRT* and a time cap only
        let p = RrtParams { max_iterations: 0, max_time: Some(0.05), star: true, ..params(3) };
        let res = plan_rrt(&obstacles, &support, [-5.0, -5.0], [5.0, 5.0], &p).unwrap();
        assert!(!res.success && res.reason.contains("time cap"), "{}", res.reason);
        assert!(res.elapsed_s < 1.0);
    }

    #[test]
    fn rrt_is_deterministic_for_a_seed() {
        let support = ground(10.0);
        let obstacles = random_discs(2, 12, 9.0);
        for star in [false, true] {
            let p = RrtParams { star, max_iterations: if star { 800 } else { 4000 }, ..params(42) };
            let a = plan_rrt(&obstacles, &support, [-8.0, -8.0], [8.0, 8.0], &p).unwrap();
            let b = plan_rrt(&obstacles, &support, [-8.0, -8.0], [8.0, 8.0], &p).unwrap();
            assert_eq!((&a.path, &a.tree_nodes, &a.tree_parents, a.validity_checks), (&b.path, &b.tree_nodes, &b.tree_parents, b.validity_checks));
            let c = plan_rrt(&obstacles, &support, [-8.0, -8.0], [8.0, 8.0], &RrtParams { seed: 43, ..p }).unwrap();
            assert_ne!(a.tree_nodes, c.tree_nodes);
        }
    }

    #[test]
    fn rrt_star_is_no_longer_than_rrt_and_near_optimal_in_open_space() {
        let support = ground(10.0);
        let obstacles = KdTree::<2>::new::<f64>(&[]).unwrap();
        let (start, goal) = ([-8.0, -8.0], [8.0, 8.0]);
        let straight = dist(start, goal);
        for seed in 0..3 {
            let plain = plan_rrt(&obstacles, &support, start, goal, &params(seed)).unwrap();
            let p = RrtParams { star: true, max_iterations: 1500, ..params(seed) };
            let star = plan_rrt(&obstacles, &support, start, goal, &p).unwrap();
            assert_valid(&star, &obstacles, &p, start, goal);
            assert!(star.path_length <= plain.path_length, "seed {seed}: RRT* {} > RRT {}", star.path_length, plain.path_length);
            assert!(star.path_length <= 1.1 * straight, "seed {seed}: RRT* {} vs straight {straight}", star.path_length);
        }
    }

    #[test]
    fn rrt_shortcutting_never_lengthens_a_path() {
        let support = ground(10.0);
        for seed in 0..6 {
            let obstacles = random_discs(10 + seed, 15, 9.0);
            let raw = plan_rrt(&obstacles, &support, [-8.0, -8.0], [8.0, 8.0], &params(seed)).unwrap();
            let p = RrtParams { shortcut: true, ..params(seed) };
            let short = plan_rrt(&obstacles, &support, [-8.0, -8.0], [8.0, 8.0], &p).unwrap();
            assert_valid(&short, &obstacles, &p, [-8.0, -8.0], [8.0, 8.0]);
            assert_eq!(raw.tree_nodes, short.tree_nodes); // shortcutting draws no random numbers
            assert!(short.path_length <= raw.path_length + 1e-9);
            assert!(short.path.len() <= raw.path.len());
        }
        // in open space the shortcut path is the straight line
        let none = KdTree::<2>::new::<f64>(&[]).unwrap();
        let p = RrtParams { shortcut: true, ..params(0) };
        let res = plan_rrt(&none, &support, [-8.0, -8.0], [8.0, 8.0], &p).unwrap();
        assert_eq!(res.path.len(), 2);
        assert!((res.path_length - dist([-8.0, -8.0], [8.0, 8.0])).abs() < 1e-9);
    }

    #[test]
    fn rrt_start_or_goal_invalid_is_a_reported_failure() {
        let support = ground(5.0);
        let obstacles = circles(&[([0.0, 0.0], 1.0)]);
        let p = RrtParams { bounds: Some([-10.0, 10.0, -10.0, 10.0]), ..RrtParams::default() };
        let r = plan_rrt(&obstacles, &support, [1.2, 0.0], [3.0, 3.0], &p).unwrap();
        assert!(!r.success && r.reason.contains("start is in collision"), "{}", r.reason);
        let r = plan_rrt(&obstacles, &support, [-8.0, 0.0], [3.0, 3.0], &p).unwrap();
        assert!(!r.success && r.reason.contains("start has no support"), "{}", r.reason);
        let r = plan_rrt(&obstacles, &support, [3.0, 3.0], [8.0, 8.0], &p).unwrap();
        assert!(!r.success && r.reason.contains("goal has no support"), "{}", r.reason);
        assert_eq!(r.validity_checks, 2);
        // start within tolerance of the goal: a trivial success
        let r = plan_rrt(&obstacles, &support, [3.0, 3.0], [3.1, 3.0], &p).unwrap();
        assert!(r.success && r.path.len() == 2 && r.iterations == 0);
        // default bounds: the traversable box
        let r = plan_rrt(&obstacles, &support, [-4.0, -4.0], [4.0, 4.0], &RrtParams::default()).unwrap();
        assert!(r.success, "{}", r.reason);
        assert!(r.tree_nodes.iter().all(|q| q[0].abs() <= 5.0 && q[1].abs() <= 5.0));
    }

    #[test]
    fn rrt_bad_input_is_an_error() {
        let support = ground(5.0);
        let obstacles = circles(&[([0.0, 0.0], 1.0)]);
        let ok = RrtParams { bounds: Some([-5.0, 5.0, -5.0, 5.0]), ..RrtParams::default() };
        let run = |s: [f64; 2], g: [f64; 2], p: RrtParams| plan_rrt(&obstacles, &support, s, g, &p).map(|_| ()).unwrap_err().to_string();
        assert!(run([f64::NAN, 0.0], [3.0, 3.0], ok.clone()).contains("start"));
        assert!(run([3.0, 3.0], [0.0, f64::INFINITY], ok.clone()).contains("goal"));
        assert!(run([6.0, 3.0], [3.0, 3.0], ok.clone()).contains("outside the bounds"));
        assert!(run([3.0, 3.0], [3.0, -6.0], ok.clone()).contains("outside the bounds"));
        assert!(run([3.0, 3.0], [-3.0, -3.0], RrtParams { step: 0.0, ..ok.clone() }).contains("step"));
        assert!(run([3.0, 3.0], [-3.0, -3.0], RrtParams { step: f64::NAN, ..ok.clone() }).contains("step"));
        assert!(run([3.0, 3.0], [-3.0, -3.0], RrtParams { robot_radius: -1.0, ..ok.clone() }).contains("robot_radius"));
        assert!(run([3.0, 3.0], [-3.0, -3.0], RrtParams { max_iterations: 0, ..ok.clone() }).contains("max_time"));
        assert!(run([3.0, 3.0], [-3.0, -3.0], RrtParams { max_time: Some(-1.0), ..ok.clone() }).contains("max_time"));
        assert!(run([3.0, 3.0], [-3.0, -3.0], RrtParams { goal_bias: 1.5, ..ok.clone() }).contains("goal_bias"));
        assert!(run([3.0, 3.0], [-3.0, -3.0], RrtParams { bounds: Some([1.0, 0.0, 0.0, 1.0]), ..ok.clone() }).contains("bounds"));
    }

    #[test]
    fn rrt_grid_nearest_matches_brute_force_on_a_large_grid() {
        // 256 x 256 cells, 32 x 32 blocks: the fine rings, the short block list and (once more
        // than LIST_BLOCKS blocks hold nodes) rings of blocks all answer queries
        let mut rng = Lcg::new(9);
        let b = [-50.0, 50.0, -40.0, 60.0];
        let mut grid = Grid::new(b, 0.1);
        assert_eq!((grid.nx, grid.bx), (256, 32));
        let mut nodes: Vec<[f64; 2]> = Vec::new();
        let mut uniform = |lo: f64, hi: f64| rng.uniform(lo as f32, hi as f32) as f64;
        for i in 0..3000u32 {
            // a cluster first (few blocks), then the whole box
            let p = if i < 300 { [uniform(-3.0, 3.0), uniform(10.0, 12.0)] } else { [uniform(-50.0, 50.0), uniform(-40.0, 60.0)] };
            let p = if i % 5 == 0 { [p[0].round(), p[1].round()] } else { p };
            grid.insert(i, p);
            nodes.push(p);
            for _ in 0..3 {
                let q = [uniform(-50.0, 50.0), uniform(-40.0, 60.0)];
                let q = if i % 3 == 0 { [q[0].round(), q[1].round()] } else { q };
                let d2 = |n: &[f64; 2]| (n[0] - q[0]) * (n[0] - q[0]) + (n[1] - q[1]) * (n[1] - q[1]);
                let want = (0..nodes.len()).min_by(|&x, &y| d2(&nodes[x]).total_cmp(&d2(&nodes[y])).then(x.cmp(&y))).unwrap();
                assert_eq!(grid.search(q, &nodes), Some(want as u32), "query {q:?} after {} nodes", nodes.len());
                assert_eq!(grid.nearest(q, &nodes), Some(want as u32), "query {q:?} after {} nodes", nodes.len());
            }
        }
        assert!(grid.used.len() > LIST_BLOCKS);
        assert_eq!(Grid::new(b, 0.1).nearest([0.0, 0.0], &nodes), None);
        assert_eq!(Grid::new(b, 0.1).search([0.0, 0.0], &nodes), None);
    }

    #[test]
    fn rrt_grid_nearest_matches_brute_force() {
        let mut rng = Lcg::new(5);
        let b = [-3.0, 7.0, -1.0, 2.0];
        let mut grid = Grid::new(b, 0.4);
        let mut nodes: Vec<[f64; 2]> = Vec::new();
        for i in 0..400u32 {
            let p = [rng.uniform(-3.0, 7.0) as f64, rng.uniform(-1.0, 2.0) as f64];
            let p = if i % 7 == 0 { [(p[0] * 2.0).round() / 2.0, (p[1] * 2.0).round() / 2.0] } else { p };
            grid.insert(i, p);
            nodes.push(p);
            let q = [rng.uniform(-3.0, 7.0) as f64, rng.uniform(-1.0, 2.0) as f64];
            let d2 = |n: &[f64; 2]| (n[0] - q[0]) * (n[0] - q[0]) + (n[1] - q[1]) * (n[1] - q[1]);
            let want = (0..nodes.len()).min_by(|&x, &y| d2(&nodes[x]).total_cmp(&d2(&nodes[y])).then(x.cmp(&y))).unwrap();
            assert_eq!(grid.search(q, &nodes), Some(want as u32));
            assert_eq!(grid.nearest(q, &nodes), Some(want as u32));
            let mut got = Vec::new();
            grid.within(q, 0.9, &nodes, &mut got);
            let want: Vec<u32> = (0..nodes.len() as u32).filter(|&j| d2(&nodes[j as usize]) <= 0.81).collect();
            assert_eq!(got, want);
        }
    }
}

#[cfg(test)]
mod limit_tests {
    use super::*;
    use crate::spatial::SupportParams;

    /// Found by `cargo fuzz run rrt`: a far-away goal and a 1e29 m step made one call spin for 15 s.
    #[test]
    fn absurd_extents_and_steps_are_input_errors() {
        let ground: Vec<[f64; 3]> = (0..100).map(|i| [f64::from(i % 10), f64::from(i / 10), 0.0]).collect();
        let support = Support::new(&ground, SupportParams::default()).unwrap();
        let obstacles = KdTree::<2>::new(&[[50.0f64, 50.0]]).unwrap();
        let far = plan_rrt(&obstacles, &support, [1.0, 1.0], [1e12, 1.0], &RrtParams::default());
        assert!(far.unwrap_err().to_string().contains("wider than"));
        let params = RrtParams { step: 1e29, bounds: Some([0.0, 10.0, 0.0, 10.0]), ..RrtParams::default() };
        assert!(plan_rrt(&obstacles, &support, [1.0, 1.0], [8.0, 8.0], &params).unwrap_err().to_string().contains("step"));
    }

    /// Found by `cargo fuzz run rrt` (10-minute campaign): start exactly at the goal returned a
    /// one-point "path"; and a start within tolerance whose straight edge to the goal is blocked.
    #[test]
    fn start_at_the_goal_gives_a_two_point_path() {
        let ground: Vec<[f64; 3]> = (0..400).map(|i| [f64::from(i % 20) * 0.25, f64::from(i / 20) * 0.25, 0.0]).collect();
        let support = Support::new(&ground, SupportParams::default()).unwrap();
        let obstacles = KdTree::<2>::new(&[[4.0f64, 4.0]]).unwrap();
        for shortcut in [false, true] {
            let p = RrtParams { shortcut, ..RrtParams::default() };
            let r = plan_rrt(&obstacles, &support, [1.0, 1.0], [1.0, 1.0], &p).unwrap();
            assert!(r.success && r.path.len() == 2 && r.path_length == 0.0, "{:?}", r.path);
        }
        // within tolerance (0.3 m) of the goal, but the 0.2 m edge to it passes an obstacle
        let wall = KdTree::<2>::new(&[[1.1f64, 1.0]]).unwrap();
        let p = RrtParams { robot_radius: 0.05, margin: 0.0, ..RrtParams::default() };
        let r = plan_rrt(&wall, &support, [1.0, 1.0], [1.2, 1.0], &p).unwrap();
        assert!(r.success && r.path.len() >= 2, "{:?}", r.path);
    }
}
