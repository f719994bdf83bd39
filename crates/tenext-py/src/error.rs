//! The one mapping from core errors to Python exceptions.

use pyo3::exceptions::{PyIndexError, PyMemoryError, PyOverflowError, PyValueError};
use pyo3::PyErr;
use tenext_core::Error;

pyo3::create_exception!(_core, TenextError, pyo3::exceptions::PyException, "Base class of tenext's own errors.");

/// Newtype over the core error (the orphan rule forbids `impl From<Error> for PyErr` directly).
pub struct PyTenextError(pub Error);

impl From<Error> for PyTenextError {
    fn from(e: Error) -> Self {
        PyTenextError(e)
    }
}

impl From<PyTenextError> for PyErr {
    fn from(e: PyTenextError) -> PyErr {
        let msg = e.0.to_string();
        match e.0 {
            Error::InvalidArgument(_) | Error::NonFinite { .. } => PyValueError::new_err(msg),
            Error::Overflow { .. } => PyOverflowError::new_err(msg),
            Error::IndexOutOfBounds { .. } => PyIndexError::new_err(msg),
            Error::TooLarge(_) => PyMemoryError::new_err(msg),
        }
    }
}

/// Result of a binding function.
pub type PyResult<T> = std::result::Result<T, PyErr>;

/// Runs a core call and converts its error.
pub fn core<T>(r: tenext_core::Result<T>) -> PyResult<T> {
    r.map_err(|e| PyTenextError(e).into())
}
