//! `tenext._core`: the private compiled module. Registration only; see the sibling modules.

mod conv;
mod convert;
mod dense;
mod error;
mod ops;
mod runtime;
mod spatial;

use pyo3::prelude::*;

#[pymodule]
mod _core {
    #[pymodule_export]
    use crate::ops::{downsample, kernel_map, kernel_map_plan, kernel_offsets, screen_points, strided_map_from_downsample, voxelize};
    #[pymodule_export]
    use crate::conv::PyConvPlan;
    #[pymodule_export]
    use crate::dense::{layer_norm, linear};
    #[pymodule_export]
    use crate::runtime::{build_info, get_num_threads, set_doze_ms, set_linger_us, set_num_threads};
    #[pymodule_export]
    use crate::spatial::{plan_rrt, PyKdTree, PySupport};
    #[pymodule_export]
    use crate::error::TenextError;

    use pyo3::prelude::*;

    #[pymodule_init]
    fn init(m: &Bound<'_, PyModule>) -> PyResult<()> {
        m.add("COORD_MIN", tenext_core::COORD_MIN)?;
        m.add("COORD_MAX", tenext_core::COORD_MAX)?;
        m.add("BATCH_MAX", tenext_core::BATCH_MAX)?;
        Ok(())
    }
}
