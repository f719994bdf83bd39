//! Bindings of the per-voxel dense layers (inference): convert, release the GIL, call core.

use numpy::{PyArrayDyn, PyReadonlyArray1, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::convert::{extract_1d, extract_2d, matrix, slice, vec_to_numpy_shaped};
use crate::error::{core, PyResult};
use tenext_core::{Activation, RowNorm};

pub(crate) fn activation(name: &str) -> PyResult<Activation> {
    match name {
        "identity" => Ok(Activation::Identity),
        "relu" => Ok(Activation::Relu),
        "gelu" => Ok(Activation::Gelu),
        _ => Err(PyValueError::new_err(format!("act must be 'identity', 'relu' or 'gelu', got {name:?}"))),
    }
}

fn vector<'py>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<PyReadonlyArray1<'py, f32>> {
    extract_1d::<f32>(obj, name, "float32 (C,)")
}

/// The optional LayerNorm arguments of a fused call: both `gamma` and `beta`, or neither (and then
/// no activation). Returns the borrowed arrays; the caller builds the `RowNorm` from them.
pub(crate) type NormArrays<'py> = Option<(PyReadonlyArray1<'py, f32>, PyReadonlyArray1<'py, f32>)>;

pub(crate) fn norm_arrays<'py>(gamma: Option<&Bound<'py, PyAny>>, beta: Option<&Bound<'py, PyAny>>, act: Activation) -> PyResult<NormArrays<'py>> {
    match (gamma, beta) {
        (Some(g), Some(b)) => Ok(Some((vector(g, "gamma")?, vector(b, "beta")?))),
        (None, None) if act == Activation::Identity => Ok(None),
        (None, None) => Err(PyValueError::new_err("an activation needs the norm's gamma and beta (give both gamma and beta)")),
        _ => Err(PyValueError::new_err("give both gamma and beta, or neither")),
    }
}

/// The `RowNorm` over borrowed `norm_arrays`.
pub(crate) fn row_norm<'a>(arrays: &'a NormArrays<'_>, eps: f32, act: Activation) -> PyResult<Option<RowNorm<'a>>> {
    arrays.as_ref().map(|(g, b)| Ok(RowNorm { gamma: slice(g, "gamma")?, beta: slice(b, "beta")?, eps, act })).transpose()
}

/// An optional `(rows, cols)` float32 residual, checked against the output's shape.
fn residual_matrix<'py>(obj: Option<&Bound<'py, PyAny>>, rows: usize, cols: usize) -> PyResult<Option<numpy::PyReadonlyArray2<'py, f32>>> {
    let r = obj.map(|r| extract_2d::<f32>(r, "residual", "float32 (N, C)")).transpose()?;
    if let Some(r) = &r {
        if r.shape() != [rows, cols] {
            return Err(PyValueError::new_err(format!("residual has shape {:?}, expected ({rows}, {cols})", r.shape())));
        }
    }
    Ok(r)
}

/// `x @ weight (+ x2 @ weight2) (+ bias)`, then LayerNorm + activation when `gamma` and `beta` are
/// given, then `+ residual`, then `@ head_weight (+ head_bias)` when `head_weight` is given.
#[pyfunction]
#[pyo3(signature = (x, weight, *, bias = None, gamma = None, beta = None, eps = 1e-5, act = "identity", residual = None,
                    head_weight = None, head_bias = None, x2 = None, weight2 = None))]
#[allow(clippy::too_many_arguments)]
pub fn linear<'py>(
    py: Python<'py>,
    x: &Bound<'py, PyAny>,
    weight: &Bound<'py, PyAny>,
    bias: Option<&Bound<'py, PyAny>>,
    gamma: Option<&Bound<'py, PyAny>>,
    beta: Option<&Bound<'py, PyAny>>,
    eps: f32,
    act: &str,
    residual: Option<&Bound<'py, PyAny>>,
    head_weight: Option<&Bound<'py, PyAny>>,
    head_bias: Option<&Bound<'py, PyAny>>,
    x2: Option<&Bound<'py, PyAny>>,
    weight2: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let act = activation(act)?;
    let xa = extract_2d::<f32>(x, "x", "float32 (N, C_in)")?;
    let wa = extract_2d::<f32>(weight, "weight", "float32 (C_in, C_out)")?;
    let (xs, [n, ci]) = matrix(&xa, "x")?;
    let (ws, [wi, co]) = matrix(&wa, "weight")?;
    if wi != ci {
        return Err(PyValueError::new_err(format!("weight has shape ({wi}, {co}), expected ({ci}, C_out) for x with {ci} columns")));
    }
    let second = match (x2, weight2) {
        (Some(x2), Some(w2)) => Some((extract_2d::<f32>(x2, "x2", "float32 (N, C_in2)")?, extract_2d::<f32>(w2, "weight2", "float32 (C_in2, C_out)")?)),
        (None, None) => None,
        _ => return Err(PyValueError::new_err("give both x2 and weight2, or neither")),
    };
    let mut parts = vec![tenext_core::LinearPart { x: xs, c_in: ci, weight: ws }];
    if let Some((xa2, wa2)) = &second {
        let (x2s, [n2, ci2]) = matrix(xa2, "x2")?;
        let (w2s, [wi2, co2]) = matrix(wa2, "weight2")?;
        if n2 != n || wi2 != ci2 || co2 != co {
            return Err(PyValueError::new_err(format!(
                "x2 ({n2}, {ci2}) and weight2 ({wi2}, {co2}) must be ({n}, C_in2) and (C_in2, {co}) next to x ({n}, {ci}) and weight ({ci}, {co})")));
        }
        parts.push(tenext_core::LinearPart { x: x2s, c_in: ci2, weight: w2s });
    }
    let ba = bias.map(|b| vector(b, "bias")).transpose()?;
    let bs = ba.as_ref().map(|b| slice(b, "bias")).transpose()?;
    let arrays = norm_arrays(gamma, beta, act)?;
    let norm = row_norm(&arrays, eps, act)?;
    let ra = residual_matrix(residual, n, co)?;
    let rs = ra.as_ref().map(|r| matrix(r, "residual").map(|m| m.0)).transpose()?;
    if head_weight.is_none() && head_bias.is_some() {
        return Err(PyValueError::new_err("head_bias needs head_weight"));
    }
    let hwa = head_weight.map(|h| extract_2d::<f32>(h, "head_weight", "float32 (C_out, C_head)")).transpose()?;
    let hw = hwa.as_ref().map(|h| matrix(h, "head_weight")).transpose()?;
    if let Some((_, [hi, hc])) = hw {
        if hi != co {
            return Err(PyValueError::new_err(format!("head_weight has shape ({hi}, {hc}), expected ({co}, C_head) after weight ({ci}, {co})")));
        }
    }
    let hba = head_bias.map(|b| vector(b, "head_bias")).transpose()?;
    let hbs = hba.as_ref().map(|b| slice(b, "head_bias")).transpose()?;
    let head = hw.map(|(weight, [_, c])| tenext_core::Head { weight, c, bias: hbs });
    let cols = head.map_or(co, |h| h.c);
    let out = core(py.detach(|| tenext_core::linear_parts(&parts, n, co, bs, norm.as_ref(), rs, head.as_ref())))?;
    vec_to_numpy_shaped(py, out, [n, cols])
}

/// LayerNorm over each row of `x` (N, C), then the activation, then `+ residual`.
#[pyfunction]
#[pyo3(signature = (x, gamma, beta, *, eps = 1e-5, act = "identity", residual = None))]
pub fn layer_norm<'py>(
    py: Python<'py>,
    x: &Bound<'py, PyAny>,
    gamma: &Bound<'py, PyAny>,
    beta: &Bound<'py, PyAny>,
    eps: f32,
    act: &str,
    residual: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let act = activation(act)?;
    let xa = extract_2d::<f32>(x, "x", "float32 (N, C)")?;
    let (xs, [n, c]) = matrix(&xa, "x")?;
    let (ga, ba) = (vector(gamma, "gamma")?, vector(beta, "beta")?);
    let norm = RowNorm { gamma: slice(&ga, "gamma")?, beta: slice(&ba, "beta")?, eps, act };
    let ra = residual_matrix(residual, n, c)?;
    let rs = ra.as_ref().map(|r| matrix(r, "residual").map(|m| m.0)).transpose()?;
    let out = core(py.detach(|| tenext_core::layer_norm(xs, n, c, &norm, rs)))?;
    vec_to_numpy_shaped(py, out, [n, c])
}
