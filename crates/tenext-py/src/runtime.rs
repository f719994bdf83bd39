//! Thread-pool control and build information.

use pyo3::prelude::*;
use pyo3::types::PyDict;

#[pyfunction]
pub fn set_num_threads(n: usize) {
    tenext_core::set_num_threads(n);
}

#[pyfunction]
pub fn get_num_threads() -> usize {
    tenext_core::num_threads()
}

/// The instruction set the runtime dispatch picks on this machine.
fn dispatched_isa() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return "avx512f";
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            return "avx2+fma";
        }
        "sse2"
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        "scalar"
    }
}

#[pyfunction]
pub fn build_info(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("version", env!("CARGO_PKG_VERSION"))?;
    d.set_item("profile", if cfg!(debug_assertions) { "debug" } else { "release" })?;
    d.set_item("target_arch", std::env::consts::ARCH)?;
    d.set_item("target_features_native", cfg!(target_feature = "avx2"))?;
    d.set_item("dispatched_isa", dispatched_isa())?;
    d.set_item("num_threads", tenext_core::num_threads())?;
    Ok(d)
}
