//! Bindings of the fused sparse convolution: a `ConvPlan` built once per kernel map, whose methods
//! convert, release the GIL, call core, and convert back.

use numpy::{PyArray1, PyArrayDyn};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::convert::{extract_1d, extract_2d, extract_3d, matrix, slice, vec_to_numpy, vec_to_numpy_shaped, weight_3d};
use crate::error::{core, PyResult};

#[pyclass(name = "ConvPlan", frozen)]
pub struct PyConvPlan {
    inner: tenext_core::ConvPlan,
}

impl From<tenext_core::ConvPlan> for PyConvPlan {
    fn from(inner: tenext_core::ConvPlan) -> Self {
        PyConvPlan { inner }
    }
}

fn shape_mismatch(what: &str, got: &[usize], want: &str) -> PyErr {
    PyValueError::new_err(format!("{what} has shape {got:?}, expected {want}"))
}

#[pymethods]
impl PyConvPlan {
    #[new]
    #[pyo3(signature = (in_idx, out_idx, offset_ptr, n_in, n_out))]
    fn new(py: Python<'_>, in_idx: &Bound<'_, PyAny>, out_idx: &Bound<'_, PyAny>, offset_ptr: &Bound<'_, PyAny>, n_in: usize, n_out: usize) -> PyResult<Self> {
        let a = extract_1d::<i32>(in_idx, "in_idx", "int32 (P,)")?;
        let b = extract_1d::<i32>(out_idx, "out_idx", "int32 (P,)")?;
        let c = extract_1d::<i64>(offset_ptr, "offset_ptr", "int64 (K + 1,)")?;
        let (a, b, c) = (slice(&a, "in_idx")?, slice(&b, "out_idx")?, slice(&c, "offset_ptr")?);
        let inner = core(py.detach(|| tenext_core::ConvPlan::new(a, b, c, n_in, n_out)))?;
        Ok(PyConvPlan { inner })
    }

    /// `(in_idx, out_idx)`: new int32 arrays of every pair's rows, grouped by offset, ascending by
    /// output row within each (the map's own order).
    fn pairs<'py>(&self, py: Python<'py>) -> (Bound<'py, PyArray1<i32>>, Bound<'py, PyArray1<i32>>) {
        let (src, dst) = self.inner.pairs();
        let rows = |v: &[u32]| -> Vec<i32> { v.iter().map(|&r| r as i32).collect() };
        let (a, b) = py.detach(|| (rows(src), rows(dst)));
        (vec_to_numpy(py, a), vec_to_numpy(py, b))
    }

    /// The plan of the map made of these offsets of this one (strictly increasing), without a rebuild.
    fn sub_kernel(&self, py: Python<'_>, rows: Vec<usize>) -> PyResult<Self> {
        let inner = core(py.detach(|| self.inner.sub_kernel(&rows)))?;
        Ok(PyConvPlan { inner })
    }

    /// Whether the plan runs in the coordinate sets' sorted order (a dense map of unsorted rows
    /// from `kernel_map_plan`): features gathered into that order, rows written back.
    #[getter]
    fn sorted_order(&self) -> bool {
        self.inner.sorted_order()
    }
    #[getter]
    fn n_in(&self) -> usize {
        self.inner.n_in()
    }
    #[getter]
    fn n_out(&self) -> usize {
        self.inner.n_out()
    }
    #[getter]
    fn n_offsets(&self) -> usize {
        self.inner.n_offsets()
    }
    #[getter]
    fn n_pairs(&self) -> usize {
        self.inner.n_pairs()
    }

    /// The convolution; with `gamma` and `beta`, then LayerNorm + `act` on every output row in the
    /// same pass (inference). With `then_weight` (`(C_out, C_then)`, and optionally `then_bias`,
    /// `then_gamma` / `then_beta` / `then_eps` / `then_act`), also that Linear (+ LayerNorm +
    /// activation) on each normalised row in the same pass, and the result is the pair `(h, then(h))`.
    #[pyo3(signature = (feats, weight, *, gamma = None, beta = None, eps = 1e-5, act = "identity", then_weight = None, then_bias = None,
                        then_gamma = None, then_beta = None, then_eps = 1e-5, then_act = "identity"))]
    #[allow(clippy::too_many_arguments)]
    fn forward<'py>(
        &self,
        py: Python<'py>,
        feats: &Bound<'py, PyAny>,
        weight: &Bound<'py, PyAny>,
        gamma: Option<&Bound<'py, PyAny>>,
        beta: Option<&Bound<'py, PyAny>>,
        eps: f32,
        act: &str,
        then_weight: Option<&Bound<'py, PyAny>>,
        then_bias: Option<&Bound<'py, PyAny>>,
        then_gamma: Option<&Bound<'py, PyAny>>,
        then_beta: Option<&Bound<'py, PyAny>>,
        then_eps: f32,
        then_act: &str,
    ) -> PyResult<Bound<'py, PyAny>> {
        let f = extract_2d::<f32>(feats, "feats", "float32 (N_in, C_in)")?;
        let w = extract_3d(weight, "weight", "float32 (K, C_in, C_out)")?;
        let (fs, [_, ci]) = matrix(&f, "feats")?;
        let (ws, [_, wi, co]) = weight_3d(&w, "weight")?;
        if wi != ci {
            return Err(shape_mismatch("weight", &[w_k(&w), wi, co], &format!("(K, {ci}, C_out)")));
        }
        let act = crate::dense::activation(act)?;
        let arrays = crate::dense::norm_arrays(gamma, beta, act)?;
        let norm = crate::dense::row_norm(&arrays, eps, act)?;
        let Some(tw) = then_weight else {
            if then_bias.is_some() || then_gamma.is_some() || then_beta.is_some() {
                return Err(PyValueError::new_err("then_bias / then_gamma / then_beta need then_weight"));
            }
            let out = match norm {
                None => core(py.detach(|| self.inner.forward(fs, ws, ci, co)))?,
                Some(norm) => core(py.detach(|| self.inner.forward_norm(fs, ws, ci, co, &norm)))?,
            };
            return Ok(vec_to_numpy_shaped(py, out, [self.inner.n_out(), co])?.into_any());
        };
        let Some(norm) = norm else {
            return Err(PyValueError::new_err("then_weight needs the convolution's own norm (gamma and beta)"));
        };
        let tw = extract_2d::<f32>(tw, "then_weight", "float32 (C_out, C_then)")?;
        let (tws, [tr, tc]) = matrix(&tw, "then_weight")?;
        if tr != co {
            return Err(shape_mismatch("then_weight", &[tr, tc], &format!("({co}, C_then)")));
        }
        let tb = then_bias.map(|b| extract_1d::<f32>(b, "then_bias", "float32 (C_then,)")).transpose()?;
        let tb = tb.as_ref().map(|b| slice(b, "then_bias")).transpose()?;
        let then_act = crate::dense::activation(then_act)?;
        let then_arrays = crate::dense::norm_arrays(then_gamma, then_beta, then_act)?;
        let then = tenext_core::ThenLinear { weight: tws, c: tc, bias: tb, norm: crate::dense::row_norm(&then_arrays, then_eps, then_act)? };
        let (h, y) = core(py.detach(|| self.inner.forward_norm_then(fs, ws, ci, co, &norm, &then)))?;
        let h = vec_to_numpy_shaped(py, h, [self.inner.n_out(), co])?;
        let y = vec_to_numpy_shaped(py, y, [self.inner.n_out(), tc])?;
        Ok((h, y).into_pyobject(py)?.into_any())
    }

    fn backward_features<'py>(&self, py: Python<'py>, grad_out: &Bound<'py, PyAny>, weight: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let g = extract_2d::<f32>(grad_out, "grad_out", "float32 (N_out, C_out)")?;
        let w = extract_3d(weight, "weight", "float32 (K, C_in, C_out)")?;
        let (gs, [_, co]) = matrix(&g, "grad_out")?;
        let (ws, [_, ci, wo]) = weight_3d(&w, "weight")?;
        if wo != co {
            return Err(shape_mismatch("weight", &[w_k(&w), ci, wo], &format!("(K, C_in, {co})")));
        }
        let out = core(py.detach(|| self.inner.backward_features(gs, ws, ci, co)))?;
        vec_to_numpy_shaped(py, out, [self.inner.n_in(), ci])
    }

    fn backward_weight<'py>(&self, py: Python<'py>, feats: &Bound<'py, PyAny>, grad_out: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let f = extract_2d::<f32>(feats, "feats", "float32 (N_in, C_in)")?;
        let g = extract_2d::<f32>(grad_out, "grad_out", "float32 (N_out, C_out)")?;
        let (fs, [_, ci]) = matrix(&f, "feats")?;
        let (gs, [_, co]) = matrix(&g, "grad_out")?;
        let out = core(py.detach(|| self.inner.backward_weight(fs, gs, ci, co)))?;
        vec_to_numpy_shaped(py, out, [self.inner.n_offsets(), ci, co])
    }

    fn __repr__(&self) -> String {
        format!("ConvPlan(n_in={}, n_out={}, n_offsets={}, n_pairs={})", self.inner.n_in(), self.inner.n_out(), self.inner.n_offsets(), self.inner.n_pairs())
    }
}

fn w_k(w: &numpy::PyReadonlyArray3<'_, f32>) -> usize {
    use numpy::PyUntypedArrayMethods;
    w.shape()[0]
}
