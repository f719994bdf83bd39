//! Thread-pool control and build information.

use pyo3::prelude::*;
use pyo3::types::PyDict;

#[pyfunction]
pub fn set_num_threads(n: usize) {
    tenext_core::set_num_threads(n);
}

#[pyfunction]
pub fn set_linger_us(us: u64) {
    tenext_core::set_linger_us(us);
}

#[pyfunction]
pub fn set_doze_ms(ms: u64) {
    tenext_core::set_doze_ms(ms);
}

#[pyfunction]
pub fn get_num_threads() -> usize {
    tenext_core::num_threads()
}

#[pyfunction]
pub fn build_info(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("version", env!("CARGO_PKG_VERSION"))?;
    d.set_item("profile", if cfg!(debug_assertions) { "debug" } else { "release" })?;
    d.set_item("target_arch", std::env::consts::ARCH)?;
    d.set_item("target_features_native", cfg!(target_feature = "avx2"))?;
    d.set_item("dispatched_isa", tenext_core::simd_isa())?;
    d.set_item("fused_conv", tenext_core::simd_isa() != "scalar")?;
    d.set_item("num_threads", tenext_core::num_threads())?;
    Ok(d)
}
