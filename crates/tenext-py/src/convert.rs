//! Every numpy <-> Rust conversion of the bindings: shape, dtype and contiguity checks in one place.

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods, IntoPyArray};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::error::PyResult;

fn shape_error(name: &str, expect: &str, shape: &[usize], dtype: &str) -> PyErr {
    PyValueError::new_err(format!("{name} must be a C-contiguous {expect} array, got shape {shape:?} dtype {dtype}"))
}

/// Borrows an (N, W) array as `&[[T; W]]` without copying; fails on a wrong width or a
/// non-contiguous array.
pub fn rows<'a, T: numpy::Element, const W: usize>(arr: &'a PyReadonlyArray2<'_, T>, name: &str, dtype: &str) -> PyResult<&'a [[T; W]]> {
    let shape = arr.shape().to_vec();
    if shape[1] != W {
        return Err(shape_error(name, &format!("(N, {W}) {dtype}"), &shape, dtype));
    }
    // `as_slice` also accepts Fortran order, whose buffer is not row-major: check C order first.
    let not_c = || PyValueError::new_err(format!("{name} must be C-contiguous (use numpy.ascontiguousarray), got strides {:?}", arr.strides()));
    if !arr.is_c_contiguous() {
        return Err(not_c());
    }
    let flat = arr.as_slice().map_err(|_| not_c())?;
    let (chunks, rest) = flat.as_chunks::<W>();
    debug_assert!(rest.is_empty());
    Ok(chunks)
}

/// Borrows a 1-D array as a slice; fails when it is not contiguous.
pub fn slice<'a, T: numpy::Element>(arr: &'a PyReadonlyArray1<'_, T>, name: &str) -> PyResult<&'a [T]> {
    arr.as_slice().map_err(|_| PyValueError::new_err(format!("{name} must be a C-contiguous 1-D array")))
}

/// Extracts an (N, W) array of dtype `T`, with an error naming the expected dtype.
pub fn extract_2d<'py, T: numpy::Element>(obj: &Bound<'py, PyAny>, name: &str, expect: &str) -> PyResult<PyReadonlyArray2<'py, T>> {
    obj.extract::<PyReadonlyArray2<'py, T>>().map_err(|_| describe(obj, name, expect))
}

/// Extracts a 1-D array of dtype `T`.
pub fn extract_1d<'py, T: numpy::Element>(obj: &Bound<'py, PyAny>, name: &str, expect: &str) -> PyResult<PyReadonlyArray1<'py, T>> {
    obj.extract::<PyReadonlyArray1<'py, T>>().map_err(|_| describe(obj, name, expect))
}

fn describe(obj: &Bound<'_, PyAny>, name: &str, expect: &str) -> PyErr {
    let shape = obj.getattr("shape").map(|s| s.to_string()).unwrap_or_else(|_| "?".into());
    let dtype = obj.getattr("dtype").map(|s| s.to_string()).unwrap_or_else(|_| obj.get_type().to_string());
    PyValueError::new_err(format!("{name} must be a numpy {expect} array, got shape {shape} dtype {dtype}"))
}

/// Moves `(M, W)` rows into a new numpy array.
pub fn rows_to_numpy<'py, T: numpy::Element + Copy, const W: usize>(py: Python<'py>, v: Vec<[T; W]>) -> PyResult<Bound<'py, PyArray2<T>>> {
    let m = v.len();
    let flat: Vec<T> = v.into_flattened();
    flat.into_pyarray(py).reshape([m, W])
}

/// Moves a vector into a new 1-D numpy array.
pub fn vec_to_numpy<T: numpy::Element>(py: Python<'_>, v: Vec<T>) -> Bound<'_, PyArray1<T>> {
    v.into_pyarray(py)
}

/// Borrows a C-contiguous `(K, A, B)` float32 array as a flat slice and its shape.
pub fn weight_3d<'a>(arr: &'a numpy::PyReadonlyArray3<'_, f32>, name: &str) -> PyResult<(&'a [f32], [usize; 3])> {
    let s = arr.shape();
    let shape = [s[0], s[1], s[2]];
    if !arr.is_c_contiguous() {
        return Err(PyValueError::new_err(format!("{name} must be C-contiguous (use numpy.ascontiguousarray)")));
    }
    let flat = arr.as_slice().map_err(|_| PyValueError::new_err(format!("{name} must be C-contiguous (use numpy.ascontiguousarray)")))?;
    Ok((flat, shape))
}

/// Borrows a C-contiguous `(N, C)` array as a flat slice and its shape.
pub fn matrix<'a, T: numpy::Element>(arr: &'a PyReadonlyArray2<'_, T>, name: &str) -> PyResult<(&'a [T], [usize; 2])> {
    let s = arr.shape();
    let shape = [s[0], s[1]];
    // `as_slice` also accepts F-contiguous arrays, which would be read in the wrong order.
    if !arr.is_c_contiguous() {
        return Err(PyValueError::new_err(format!("{name} must be C-contiguous (use numpy.ascontiguousarray)")));
    }
    let flat = arr.as_slice().map_err(|_| PyValueError::new_err(format!("{name} must be C-contiguous (use numpy.ascontiguousarray)")))?;
    Ok((flat, shape))
}

/// Extracts a 3-D float32 array with an error naming the expected dtype.
pub fn extract_3d<'py>(obj: &Bound<'py, PyAny>, name: &str, expect: &str) -> PyResult<numpy::PyReadonlyArray3<'py, f32>> {
    obj.extract::<numpy::PyReadonlyArray3<'py, f32>>().map_err(|_| describe(obj, name, expect))
}

/// Moves a flat vector into a new numpy array of the given shape.
pub fn vec_to_numpy_shaped<'py, const D: usize>(py: Python<'py>, v: Vec<f32>, shape: [usize; D]) -> PyResult<Bound<'py, numpy::PyArrayDyn<f32>>> {
    v.into_pyarray(py).reshape(shape.to_vec())
}
