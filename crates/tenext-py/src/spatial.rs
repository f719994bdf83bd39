//! Bindings of the navigation queries (DESIGN.md section 7): the k-d tree, the support query and
//! the RRT planner. Convert, release the GIL, call core, convert back.

use std::borrow::Cow;

use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::convert::{extract_2d, rows, rows_to_numpy, vec_to_numpy};
use crate::error::{core, PyResult};
use tenext_core::{KdTree, RrtParams, Support, SupportParams};

/// The default vertical beam spacing: 26.8 degrees over 63 gaps (an HDL-64E), in radians.
const BEAM_SPACING_RAD: f64 = (26.8f64 / 63.0).to_radians();

/// A float32 or float64 2-D array.
enum FloatArray<'py> {
    F32(PyReadonlyArray2<'py, f32>),
    F64(PyReadonlyArray2<'py, f64>),
}

impl<'py> FloatArray<'py> {
    /// Extracts a 2-D float32 / float64 array; `expect` describes the shape for the error.
    fn new(obj: &Bound<'py, PyAny>, name: &str, expect: &str) -> PyResult<Self> {
        if let Ok(a) = obj.extract::<PyReadonlyArray2<'py, f64>>() {
            return Ok(FloatArray::F64(a));
        }
        Ok(FloatArray::F32(extract_2d::<f32>(obj, name, &format!("float32 or float64 {expect}"))?))
    }

    /// Number of columns.
    fn width(&self) -> usize {
        match self {
            FloatArray::F32(a) => a.shape()[1],
            FloatArray::F64(a) => a.shape()[1],
        }
    }

    fn shape_and_dtype(&self) -> (Vec<usize>, &'static str) {
        match self {
            FloatArray::F32(a) => (a.shape().to_vec(), "float32"),
            FloatArray::F64(a) => (a.shape().to_vec(), "float64"),
        }
    }

    /// The rows as `f64` (borrowed for float64, widened copies for float32); checks the width
    /// and C-contiguity. `n` names the row count in the error (`N` or `M`).
    fn rows<const W: usize>(&self, name: &str, n: &str) -> PyResult<Cow<'_, [[f64; W]]>> {
        if self.width() != W {
            return Err(self.wrong_shape(name, &format!("({n}, {W})")));
        }
        match self {
            FloatArray::F64(a) => Ok(Cow::Borrowed(rows::<f64, W>(a, name, "float64")?)),
            FloatArray::F32(a) => Ok(Cow::Owned(rows::<f32, W>(a, name, "float32")?.iter().map(|p| p.map(f64::from)).collect())),
        }
    }

    /// The `(x, y)` of rows of width 2 or 3.
    fn xy(&self, name: &str) -> PyResult<Cow<'_, [[f64; 2]]>> {
        match self.width() {
            2 => self.rows::<2>(name, "N"),
            3 => Ok(Cow::Owned(self.rows::<3>(name, "N")?.iter().map(|p| [p[0], p[1]]).collect())),
            _ => Err(self.wrong_shape(name, "(N, 2) or (N, 3)")),
        }
    }

    fn wrong_shape(&self, name: &str, expect: &str) -> PyErr {
        let (shape, dtype) = self.shape_and_dtype();
        PyValueError::new_err(format!("{name} must be a C-contiguous {expect} float32 or float64 array, got shape {shape:?} dtype {dtype}"))
    }
}

/// A non-negative integer argument, with a `ValueError` otherwise.
fn non_negative(v: i64, name: &str) -> PyResult<usize> {
    usize::try_from(v).map_err(|_| PyValueError::new_err(format!("{name} must be >= 0, got {v}")))
}

/// A sequence of floats of one of the accepted lengths (a tuple, list or 1-D array).
fn floats(obj: &Bound<'_, PyAny>, name: &str, lens: &[usize]) -> PyResult<Vec<f64>> {
    let bad = || {
        let shown = obj.repr().map(|r| r.to_string()).unwrap_or_else(|_| "?".into());
        let lens: Vec<String> = lens.iter().map(|l| l.to_string()).collect();
        PyValueError::new_err(format!("{name} must be a sequence of {} floats, got {shown}", lens.join(" or ")))
    };
    let mut out = Vec::new();
    for item in obj.try_iter().map_err(|_| bad())? {
        let v = item?.extract::<f64>().map_err(|_| bad())?;
        out.push(v);
        if out.len() > lens.iter().copied().max().unwrap_or(0) {
            return Err(bad());
        }
    }
    if !lens.contains(&out.len()) {
        return Err(bad());
    }
    Ok(out)
}

fn bool_array(py: Python<'_>, v: Vec<bool>) -> Bound<'_, PyArray1<bool>> {
    v.into_pyarray(py)
}

/// `(indices, distances)` of [`PyKdTree::knn`].
type KnnOut<'py> = (Bound<'py, PyArray2<i64>>, Bound<'py, PyArray2<f64>>);

// ---- KdTree ---------------------------------------------------------------------------------------

enum Tree {
    D2(KdTree<2>),
    D3(KdTree<3>),
}

/// A k-d tree over 2-D or 3-D points, for exact nearest-neighbour, radius and collision queries.
///
/// Built from a C-contiguous ``(N, 2)`` or ``(N, 3)`` float32 / float64 array (coordinates are
/// widened to float64). Indices returned by queries are rows of that array. Every query takes a
/// C-contiguous ``(M, dim)`` array, releases the GIL and runs on the tenext thread pool; results do
/// not depend on the thread count. Distances are Euclidean, compared as squared distances.
#[pyclass(name = "KdTree", frozen)]
pub struct PyKdTree {
    inner: Tree,
}

/// Dispatches `$body` over the tree's dimension with `$t` bound to the tree and `$D` to the
/// dimension, reading `$q` as `(M, $D)` rows named `$name`.
macro_rules! with_tree {
    ($self:expr, |$t:ident, $D:ident| $body:expr) => {
        match &$self.inner {
            Tree::D2($t) => {
                const $D: usize = 2;
                $body
            }
            Tree::D3($t) => {
                const $D: usize = 3;
                $body
            }
        }
    };
}

#[pymethods]
impl PyKdTree {
    /// Builds the tree (O(N log N)); raises ValueError for a wrong dtype or shape, a
    /// non-contiguous array or a non-finite coordinate (the message names the row).
    #[new]
    fn new(py: Python<'_>, points: &Bound<'_, PyAny>) -> PyResult<Self> {
        let arr = FloatArray::new(points, "points", "(N, 2) or (N, 3)")?;
        let inner = match (&arr, arr.width()) {
            (FloatArray::F64(a), 2) => {
                let r = rows::<f64, 2>(a, "points", "float64")?;
                Tree::D2(core(py.detach(|| KdTree::new(r)))?)
            }
            (FloatArray::F64(a), 3) => {
                let r = rows::<f64, 3>(a, "points", "float64")?;
                Tree::D3(core(py.detach(|| KdTree::new(r)))?)
            }
            (FloatArray::F32(a), 2) => {
                let r = rows::<f32, 2>(a, "points", "float32")?;
                Tree::D2(core(py.detach(|| KdTree::new(r)))?)
            }
            (FloatArray::F32(a), 3) => {
                let r = rows::<f32, 3>(a, "points", "float32")?;
                Tree::D3(core(py.detach(|| KdTree::new(r)))?)
            }
            _ => return Err(arr.wrong_shape("points", "(N, 2) or (N, 3)")),
        };
        Ok(PyKdTree { inner })
    }

    /// Number of points.
    #[getter]
    fn n(&self) -> usize {
        with_tree!(self, |t, _D| t.len())
    }

    /// Dimension of the points (2 or 3).
    #[getter]
    fn dim(&self) -> usize {
        with_tree!(self, |_t, D| D)
    }

    fn __len__(&self) -> usize {
        self.n()
    }

    fn __repr__(&self) -> String {
        format!("KdTree(n={}, dim={})", self.n(), self.dim())
    }

    /// The ``k`` nearest points to every query row.
    ///
    /// Returns ``(indices, distances)``, int64 and float64 arrays of shape ``(M, k)``, each row
    /// sorted by distance then index. When ``k`` exceeds the number of points the missing
    /// columns are ``-1`` / ``inf``; ``k = 0`` gives ``(M, 0)`` arrays.
    #[pyo3(signature = (queries, k))]
    fn knn<'py>(&self, py: Python<'py>, queries: &Bound<'py, PyAny>, k: i64) -> PyResult<KnnOut<'py>> {
        let k = non_negative(k, "k")?;
        let (m, knn) = with_tree!(self, |t, D| {
            let arr = FloatArray::new(queries, "queries", &format!("(M, {D})"))?;
            let q = arr.rows::<D>("queries", "M")?;
            (q.len(), core(py.detach(|| t.knn_batch(&q, k)))?)
        });
        // The padded output must fit in memory: at most 2^28 entries (4 GiB for both arrays).
        let total = m
            .checked_mul(k)
            .filter(|&t| t <= 1 << 28)
            .ok_or_else(|| PyValueError::new_err(format!("{m} queries x k = {k} neighbours is too large an output (limit 2**28 entries)")))?;
        let mut idx = vec![-1i64; total];
        let mut dist = vec![f64::INFINITY; total];
        for row in 0..m {
            for j in 0..knn.k {
                idx[row * k + j] = knn.indices[row * knn.k + j] as i64;
                dist[row * k + j] = knn.distances[row * knn.k + j];
            }
        }
        Ok((idx.into_pyarray(py).reshape([m, k])?, dist.into_pyarray(py).reshape([m, k])?))
    }

    /// Indices of all points within distance ``r`` (inclusive) of every query row: a list of
    /// ascending int64 arrays.
    #[pyo3(signature = (queries, r))]
    fn radius<'py>(&self, py: Python<'py>, queries: &Bound<'py, PyAny>, r: f64) -> PyResult<Bound<'py, PyList>> {
        let found = with_tree!(self, |t, D| {
            let arr = FloatArray::new(queries, "queries", &format!("(M, {D})"))?;
            let q = arr.rows::<D>("queries", "M")?;
            core(py.detach(|| t.radius_batch(&q, r)))?
        });
        PyList::new(py, found.into_iter().map(|v| v.into_iter().map(|i| i as i64).collect::<Vec<i64>>().into_pyarray(py)))
    }

    /// Distance from every query row to its nearest point: float64 ``(M,)``, ``inf`` for an
    /// empty tree.
    #[pyo3(signature = (queries))]
    fn nearest_distance<'py>(&self, py: Python<'py>, queries: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let d = with_tree!(self, |t, D| {
            let arr = FloatArray::new(queries, "queries", &format!("(M, {D})"))?;
            let q = arr.rows::<D>("queries", "M")?;
            core(py.detach(|| t.nearest_distance_batch(&q)))?
        });
        Ok(vec_to_numpy(py, d))
    }

    /// Whether a disc (ball for a 3-D tree) of radius ``r`` at every row is free: no point
    /// strictly closer than ``r``. Bool ``(M,)``.
    #[pyo3(signature = (points, r))]
    fn disc_free<'py>(&self, py: Python<'py>, points: &Bound<'py, PyAny>, r: f64) -> PyResult<Bound<'py, PyArray1<bool>>> {
        let free = with_tree!(self, |t, D| {
            let arr = FloatArray::new(points, "points", &format!("(M, {D})"))?;
            let p = arr.rows::<D>("points", "M")?;
            core(py.detach(|| t.disc_free_batch(&p, r)))?
        });
        Ok(bool_array(py, free))
    }

    /// Whether a disc of radius ``r`` swept along every segment ``a[i] -> b[i]`` is free: no
    /// point at distance ``< r`` from the segment (exact, not sampled). Bool ``(M,)``.
    #[pyo3(signature = (a, b, r))]
    fn segment_free<'py>(&self, py: Python<'py>, a: &Bound<'py, PyAny>, b: &Bound<'py, PyAny>, r: f64) -> PyResult<Bound<'py, PyArray1<bool>>> {
        let free = with_tree!(self, |t, D| {
            let aa = FloatArray::new(a, "a", &format!("(M, {D})"))?;
            let ba = FloatArray::new(b, "b", &format!("(M, {D})"))?;
            let (pa, pb) = (aa.rows::<D>("a", "M")?, ba.rows::<D>("b", "M")?);
            core(py.detach(|| t.segment_free_batch(&pa, &pb, r)))?
        });
        Ok(bool_array(py, free))
    }
}

// ---- Support --------------------------------------------------------------------------------------

#[allow(clippy::too_many_arguments)]
fn support_params(
    min_radius: f64,
    factor: f64,
    beam_spacing_rad: f64,
    sensor_height: f64,
    origin: Option<&Bound<'_, PyAny>>,
    max_radius: f64,
    origin_name: &str,
) -> PyResult<SupportParams> {
    let origin = match origin {
        Some(o) => {
            let v = floats(o, origin_name, &[2, 3])?;
            [v[0], v[1]]
        }
        None => [0.0, 0.0],
    };
    let p = SupportParams { min_radius, factor, beam_spacing_rad, sensor_height, origin, max_radius };
    core(p.validate())?;
    Ok(p)
}

/// Support over traversable points: the height of known ground (DESIGN.md section 7).
///
/// ``query(xy)`` is the median z of the traversable points within ``rho`` of ``(x, y)`` in xy,
/// ``rho = min(max_radius, max(min_radius, factor * R**2 * beam_spacing_rad / sensor_height))``
/// with ``R`` the horizontal distance from ``origin``; NaN where there is none (unknown space is
/// not free).
#[pyclass(name = "Support", frozen)]
pub struct PySupport {
    inner: Support,
}

#[pymethods]
impl PySupport {
    /// Builds the support structure from traversable ``(N, 3)`` float32 / float64 points.
    #[new]
    #[pyo3(signature = (points, *, min_radius = 0.5, factor = 0.6, beam_spacing_rad = BEAM_SPACING_RAD, sensor_height = 1.73, origin = None, max_radius = f64::INFINITY))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        points: &Bound<'_, PyAny>,
        min_radius: f64,
        factor: f64,
        beam_spacing_rad: f64,
        sensor_height: f64,
        origin: Option<&Bound<'_, PyAny>>,
        max_radius: f64,
    ) -> PyResult<Self> {
        let params = support_params(min_radius, factor, beam_spacing_rad, sensor_height, origin, max_radius, "origin")?;
        let inner = match FloatArray::new(points, "points", "(N, 3)")? {
            FloatArray::F64(a) => {
                let r = rows::<f64, 3>(&a, "points", "float64")?;
                core(py.detach(|| Support::new(r, params)))?
            }
            FloatArray::F32(a) => {
                let r = rows::<f32, 3>(&a, "points", "float32")?;
                core(py.detach(|| Support::new(r, params)))?
            }
        };
        Ok(PySupport { inner })
    }

    /// Number of traversable points.
    #[getter]
    fn n(&self) -> usize {
        self.inner.len()
    }

    fn __len__(&self) -> usize {
        self.inner.len()
    }

    fn __repr__(&self) -> String {
        let p = self.inner.params();
        format!(
            "Support(n={}, min_radius={}, factor={}, beam_spacing_rad={}, sensor_height={}, origin=({}, {}), max_radius={})",
            self.inner.len(),
            p.min_radius,
            p.factor,
            p.beam_spacing_rad,
            p.sensor_height,
            p.origin[0],
            p.origin[1],
            p.max_radius
        )
    }

    /// Median support z at every ``(M, 2)`` row: float64 ``(M,)``, NaN where unsupported.
    #[pyo3(signature = (xy))]
    fn query<'py>(&self, py: Python<'py>, xy: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let arr = FloatArray::new(xy, "xy", "(M, 2)")?;
        let q = arr.rows::<2>("xy", "M")?;
        let z = core(py.detach(|| self.inner.query_batch(&q)))?;
        Ok(vec_to_numpy(py, z.into_iter().map(|z| z.unwrap_or(f64::NAN)).collect()))
    }

    /// The support radius ``rho`` at every ``(M, 2)`` row: float64 ``(M,)``.
    #[pyo3(signature = (xy))]
    fn radius_at<'py>(&self, py: Python<'py>, xy: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let arr = FloatArray::new(xy, "xy", "(M, 2)")?;
        let q = arr.rows::<2>("xy", "M")?;
        Ok(vec_to_numpy(py, q.iter().map(|&p| self.inner.radius_at(p)).collect()))
    }
}

// ---- plan_rrt -------------------------------------------------------------------------------------

/// Plans a path with RRT (or RRT*) over (x, y), z from the support of the traversable points.
///
/// ``obstacles_xy``: ``(N, 2)`` (or ``(N, 3)``, projected to xy) non-traversable points;
/// ``traversable_xyz``: ``(N, 3)`` traversable points; ``start`` / ``goal``: ``(x, y)`` (a third
/// value is ignored). Planning uses the disc radius ``robot_radius + margin``. Returns a dict with
/// ``success``, ``reason``, ``path`` (``(K, 3)`` float64), ``path_length``, ``iterations``,
/// ``nodes_expanded``, ``validity_checks``, ``time_s`` (planning time, not counting building the
/// obstacle tree and the support structure), ``tree_nodes`` (``(M, 2)``) and
/// ``tree_parents`` (``(M,)`` int64, ``-1`` for the root). Deterministic for a ``seed`` unless
/// ``max_time`` ends the search. Invalid input raises ValueError; a start or goal in collision or
/// without support is a reported failure.
#[pyfunction]
#[pyo3(signature = (
    obstacles_xy, traversable_xyz, start, goal, *,
    robot_radius = 0.3, margin = 0.15, step = 0.5, goal_bias = 0.05, goal_tolerance = 0.3, bounds = None,
    max_iterations = 10_000, max_time = None, seed = 0, star = false, shortcut = false, edge_resolution = 0.25,
    star_gamma = None, star_radius_steps = 2.0,
    support_min_radius = 0.5, support_factor = 0.6, beam_spacing_rad = BEAM_SPACING_RAD, sensor_height = 1.73,
    sensor_origin = None, support_max_radius = f64::INFINITY
))]
#[allow(clippy::too_many_arguments)]
pub fn plan_rrt<'py>(
    py: Python<'py>,
    obstacles_xy: &Bound<'py, PyAny>,
    traversable_xyz: &Bound<'py, PyAny>,
    start: &Bound<'py, PyAny>,
    goal: &Bound<'py, PyAny>,
    robot_radius: f64,
    margin: f64,
    step: f64,
    goal_bias: f64,
    goal_tolerance: f64,
    bounds: Option<&Bound<'py, PyAny>>,
    max_iterations: i64,
    max_time: Option<f64>,
    seed: i64,
    star: bool,
    shortcut: bool,
    edge_resolution: f64,
    star_gamma: Option<f64>,
    star_radius_steps: f64,
    support_min_radius: f64,
    support_factor: f64,
    beam_spacing_rad: f64,
    sensor_height: f64,
    sensor_origin: Option<&Bound<'py, PyAny>>,
    support_max_radius: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let sp = support_params(support_min_radius, support_factor, beam_spacing_rad, sensor_height, sensor_origin, support_max_radius, "sensor_origin")?;
    let max_iterations = non_negative(max_iterations, "max_iterations")?;
    let bounds = match bounds {
        Some(b) => {
            let v = floats(b, "bounds", &[4])?;
            Some([v[0], v[1], v[2], v[3]])
        }
        None => None,
    };
    let seed = non_negative(seed, "seed")? as u64;
    let params = RrtParams {
        robot_radius,
        margin,
        step,
        goal_bias,
        goal_tolerance,
        bounds,
        max_iterations,
        max_time,
        seed,
        star,
        shortcut,
        edge_resolution,
        star_gamma,
        star_radius_steps,
    };
    core(params.validate())?;
    let s = floats(start, "start", &[2, 3])?;
    let g = floats(goal, "goal", &[2, 3])?;
    let (s, g) = ([s[0], s[1]], [g[0], g[1]]);
    let obs = FloatArray::new(obstacles_xy, "obstacles_xy", "(N, 2) or (N, 3)")?;
    let obs_xy = obs.xy("obstacles_xy")?;
    let trav = FloatArray::new(traversable_xyz, "traversable_xyz", "(N, 3)")?;
    let trav_rows = trav.rows::<3>("traversable_xyz", "N")?;
    let res = core(py.detach(|| {
        let tree = KdTree::new(&obs_xy).map_err(|e| rename(e, "obstacles_xy"))?;
        let support = Support::new(&trav_rows, sp)?;
        tenext_core::plan_rrt(&tree, &support, s, g, &params)
    }))?;
    let d = PyDict::new(py);
    d.set_item("success", res.success)?;
    d.set_item("reason", res.reason)?;
    d.set_item("path", rows_to_numpy(py, res.path)?)?;
    d.set_item("path_length", res.path_length)?;
    d.set_item("iterations", res.iterations)?;
    d.set_item("nodes_expanded", res.nodes_expanded)?;
    d.set_item("validity_checks", res.validity_checks)?;
    d.set_item("time_s", res.elapsed_s)?;
    d.set_item("tree_nodes", rows_to_numpy(py, res.tree_nodes)?)?;
    d.set_item("tree_parents", vec_to_numpy(py, res.tree_parents))?;
    Ok(d)
}

/// Names the argument in a core error about "points".
fn rename(e: tenext_core::Error, name: &str) -> tenext_core::Error {
    match e {
        tenext_core::Error::InvalidArgument(m) => tenext_core::Error::InvalidArgument(m.replacen("points", name, 1)),
        other => other,
    }
}
