//! Bindings of the voxel and kernel-map operations: convert, release the GIL, call core, convert.

use numpy::{PyArray1, PyArray2};
use pyo3::prelude::*;

use crate::convert::{extract_1d, extract_2d, matrix, rows, rows_to_numpy, slice, vec_to_numpy};
use crate::conv::PyConvPlan;
use crate::error::{core, PyResult};
use tenext_core::{KernelMapParams, VoxelizeParams};

type VoxelizeOut<'py> = (Bound<'py, PyArray2<i32>>, Bound<'py, PyArray1<i64>>, Bound<'py, PyArray1<u32>>, usize);

#[pyfunction]
#[pyo3(signature = (points, voxel_size, *, batch = None, drop_non_finite = false))]
pub fn voxelize<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    voxel_size: [f64; 3],
    batch: Option<&Bound<'py, PyAny>>,
    drop_non_finite: bool,
) -> PyResult<VoxelizeOut<'py>> {
    let params = VoxelizeParams { drop_non_finite };
    let batch_arr = batch.map(|b| extract_1d::<i32>(b, "batch", "int32 (N,)")).transpose()?;
    let batch_slice = batch_arr.as_ref().map(|b| slice(b, "batch")).transpose()?;
    // Without batch ids the caller gets `[x, y, z]` rows: dropping the batch column here, with
    // the GIL released, is one pass, where slicing the numpy array is a strided copy after it.
    let xyz = batch_slice.is_none();
    let run = |v: tenext_core::Result<tenext_core::Voxels>| {
        v.map(|v| {
            let xyz_rows = xyz.then(|| v.coords.iter().map(|c| [c[1], c[2], c[3]]).collect::<Vec<[i32; 3]>>());
            (v, xyz_rows)
        })
    };
    let out = if let Ok(p32) = points.extract::<numpy::PyReadonlyArray2<'py, f32>>() {
        let pts = rows::<f32, 3>(&p32, "points", "float32")?;
        py.detach(|| run(tenext_core::voxelize_with_params(pts, voxel_size, batch_slice, params)))
    } else {
        let p64 = extract_2d::<f64>(points, "points", "float32 or float64 (N, 3)")?;
        let pts = rows::<f64, 3>(&p64, "points", "float64")?;
        py.detach(|| run(tenext_core::voxelize_with_params(pts, voxel_size, batch_slice, params)))
    };
    let (v, xyz_rows) = core(out)?;
    let coords = match xyz_rows {
        Some(r) => rows_to_numpy(py, r)?,
        None => rows_to_numpy(py, v.coords)?,
    };
    Ok((coords, vec_to_numpy(py, v.inverse), vec_to_numpy(py, v.counts), v.dropped))
}

type MapOut<'py> = (Bound<'py, PyArray2<i32>>, Bound<'py, PyArray1<i32>>, Bound<'py, PyArray1<i32>>, Bound<'py, PyArray1<i64>>);

/// Reads the two coordinate arrays (one that is passed twice only once) and runs `f` on them with
/// the GIL released.
fn on_coords<R: Send>(
    py: Python<'_>,
    in_coords: &Bound<'_, PyAny>,
    out_coords: &Bound<'_, PyAny>,
    f: impl FnOnce(&[[i32; 4]], &[[i32; 4]]) -> tenext_core::Result<R> + Send,
) -> PyResult<R> {
    let a = extract_2d::<i32>(in_coords, "in_coords", "int32 (N, 4)")?;
    let ia = rows::<i32, 4>(&a, "in_coords", "int32")?;
    if in_coords.is(out_coords) {
        return core(py.detach(|| f(ia, ia)));
    }
    let b = extract_2d::<i32>(out_coords, "out_coords", "int32 (N, 4)")?;
    let ob = rows::<i32, 4>(&b, "out_coords", "int32")?;
    core(py.detach(|| f(ia, ob)))
}

#[pyfunction]
#[pyo3(signature = (in_coords, out_coords, kernel_size, *, tensor_stride = 1, dilation = 1, transposed = false))]
pub fn kernel_map<'py>(
    py: Python<'py>,
    in_coords: &Bound<'py, PyAny>,
    out_coords: &Bound<'py, PyAny>,
    kernel_size: u32,
    tensor_stride: i32,
    dilation: i32,
    transposed: bool,
) -> PyResult<MapOut<'py>> {
    let params = KernelMapParams { kernel_size, tensor_stride, dilation, transposed };
    let m = on_coords(py, in_coords, out_coords, |a, b| tenext_core::kernel_map_with_params(a, b, params))?;
    Ok((rows_to_numpy(py, m.offsets)?, vec_to_numpy(py, m.in_idx), vec_to_numpy(py, m.out_idx), vec_to_numpy(py, m.offset_ptr)))
}

type MapPlanOut<'py> = (Bound<'py, PyArray1<i64>>, PyConvPlan);

/// `kernel_map` and the fused kernels' plan of it in one call: `(offset_ptr, plan)`. The map's
/// pair arrays become the plan's without a copy, and a dense map of unsorted rows stays in the
/// sets' sorted order (`ConvPlan.sorted_order`); `ConvPlan.pairs()` gives the caller-order map when
/// something needs it. The convolution layers use this when they run on the fused kernels.
#[pyfunction]
#[pyo3(signature = (in_coords, out_coords, kernel_size, *, tensor_stride = 1, dilation = 1, transposed = false))]
pub fn kernel_map_plan<'py>(
    py: Python<'py>,
    in_coords: &Bound<'py, PyAny>,
    out_coords: &Bound<'py, PyAny>,
    kernel_size: u32,
    tensor_stride: i32,
    dilation: i32,
    transposed: bool,
) -> PyResult<MapPlanOut<'py>> {
    let params = KernelMapParams { kernel_size, tensor_stride, dilation, transposed };
    let plan = on_coords(py, in_coords, out_coords, |a, b| {
        // a dense map in the sets' sorted order: no placement in caller order, blocks of neighbours
        tenext_core::kernel_map_plan(a, b, params)
    })?;
    let offset_ptr = plan.offset_ptr().iter().map(|&p| p as i64).collect();
    Ok((vec_to_numpy(py, offset_ptr), PyConvPlan::from(plan)))
}

/// The `kernel_size == stride` (even) strided map read off a downsample's fine-to-coarse map.
#[pyfunction]
#[pyo3(signature = (fine, coarse, inverse, kernel_size, *, tensor_stride = 1))]
pub fn strided_map_from_downsample<'py>(
    py: Python<'py>,
    fine: &Bound<'py, PyAny>,
    coarse: &Bound<'py, PyAny>,
    inverse: &Bound<'py, PyAny>,
    kernel_size: u32,
    tensor_stride: i32,
) -> PyResult<MapOut<'py>> {
    let a = extract_2d::<i32>(fine, "fine", "int32 (N, 4)")?;
    let b = extract_2d::<i32>(coarse, "coarse", "int32 (M, 4)")?;
    let inv = extract_1d::<i64>(inverse, "inverse", "int64 (N,)")?;
    let (fa, cb, iv) = (rows::<i32, 4>(&a, "fine", "int32")?, rows::<i32, 4>(&b, "coarse", "int32")?, slice(&inv, "inverse")?);
    let m = core(py.detach(|| tenext_core::strided_map_from_downsample(fa, cb, iv, kernel_size, tensor_stride)))?;
    Ok((rows_to_numpy(py, m.offsets)?, vec_to_numpy(py, m.in_idx), vec_to_numpy(py, m.out_idx), vec_to_numpy(py, m.offset_ptr)))
}

type DownsampleOut<'py> = (Bound<'py, PyArray2<i32>>, Bound<'py, PyArray1<i64>>);

#[pyfunction]
#[pyo3(signature = (coords, stride, *, tensor_stride = 1))]
pub fn downsample<'py>(
    py: Python<'py>,
    coords: &Bound<'py, PyAny>,
    stride: i32,
    tensor_stride: i32,
) -> PyResult<DownsampleOut<'py>> {
    let a = extract_2d::<i32>(coords, "coords", "int32 (N, 4)")?;
    let c = rows::<i32, 4>(&a, "coords", "int32")?;
    let d = core(py.detach(|| tenext_core::downsample(c, stride, tensor_stride)))?;
    Ok((rows_to_numpy(py, d.coords)?, vec_to_numpy(py, d.inverse)))
}

#[pyfunction]
pub fn kernel_offsets<'py>(py: Python<'py>, kernel_size: u32) -> PyResult<Bound<'py, PyArray2<i32>>> {
    if kernel_size == 0 || kernel_size > tenext_core::MAX_KERNEL_SIZE {
        return Err(pyo3::exceptions::PyValueError::new_err(format!(
            "kernel_size must be in 1..={}, got {kernel_size}",
            tenext_core::MAX_KERNEL_SIZE
        )));
    }
    rows_to_numpy(py, tenext_core::kernel_offsets(kernel_size))
}

type ScreenOut<'py> = (Bound<'py, PyArray2<f32>>, Bound<'py, PyArray1<bool>>, usize, usize, usize, usize, Option<usize>);

/// Which points of a scan can be classified, transformed (see `tenext_core::screen_points`):
/// `(xyz float32 (M, 3), keep bool (N,), n_nonfinite, n_zero, n_cropped, n_far, first_far)`.
#[pyfunction]
#[pyo3(signature = (points, *, bound, transform = None, crop = None))]
pub fn screen_points<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    bound: f64,
    transform: Option<[[f64; 4]; 4]>,
    crop: Option<(f64, f64)>,
) -> PyResult<ScreenOut<'py>> {
    let filter = tenext_core::PointFilter { transform: transform.map(|m| [m[0], m[1], m[2]]), crop, bound };
    let out = if let Ok(p32) = points.extract::<numpy::PyReadonlyArray2<'py, f32>>() {
        let (flat, [_, width]) = matrix(&p32, "points")?;
        py.detach(|| tenext_core::screen_points(flat, width, &filter))
    } else {
        let p64 = extract_2d::<f64>(points, "points", "float32 or float64 (N, 3+)")?;
        let (flat, [_, width]) = matrix(&p64, "points")?;
        py.detach(|| tenext_core::screen_points(flat, width, &filter))
    };
    let s = core(out)?;
    Ok((rows_to_numpy(py, s.xyz)?, vec_to_numpy(py, s.keep), s.n_nonfinite, s.n_zero, s.n_cropped, s.n_far, s.first_far))
}
