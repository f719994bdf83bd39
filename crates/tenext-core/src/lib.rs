//! # tenext-core
//!
//! The pure-Rust engine under tenext: everything indexed per point or per voxel pair.
//!
//! - [`screen_points`]: which points of a scan can be classified (finite, not the origin, in the
//!   crop, in range), transformed, in one pass;
//! - [`voxelize`]: points to unique voxel coordinates, the point-to-voxel map and counts;
//! - [`pack_key`] / [`check_coords`]: the biased 64-bit keys and their documented bounds;
//! - [`downsample`]: coordinates at a coarser tensor stride and the fine-to-coarse map;
//! - [`kernel_map`]: (input, output) pairs per kernel offset for submanifold, strided and
//!   transposed sparse convolutions;
//! - [`ConvPlan`]: the fused sparse convolution (forward and both gradients) over a kernel map,
//!   with runtime-dispatched SIMD kernels ([`simd_isa`]);
//! - [`linear`] / [`layer_norm`]: per-voxel dense layers with a fused LayerNorm, activation and
//!   residual add, for inference;
//! - [`KdTree`]: a k-d tree over 2-D / 3-D points with batched k-nearest, radius, nearest-distance,
//!   disc and swept-disc collision queries, and [`Support`], the height of traversable ground;
//! - [`plan_rrt`]: seeded RRT / RRT* over (x, y) with disc collision and support checks;
//! - [`set_num_threads`]: the size of the crate's own thread pool (fork-safe).
//!
//! Coordinates are `[b, x, y, z]` rows in voxel units of the finest grid (MinkowskiEngine's
//! convention); outputs never depend on the thread count.
//!
//! ```
//! use tenext_core::{voxelize, kernel_map};
//! let v = voxelize(&[[0.05f32, 0.0, 0.0], [0.25, 0.0, 0.0], [0.3, 0.0, 0.0]], [0.2; 3]).unwrap();
//! assert_eq!(v.coords, vec![[0, 0, 0, 0], [0, 1, 0, 0]]);
//! let map = kernel_map(&v.coords, &v.coords, 3).unwrap();
//! assert_eq!(map.len(), 4); // two centre pairs and one pair each way along x
//! ```
#![deny(missing_docs)]
#![deny(unsafe_code)]

mod clearance;
mod conv;
mod dense;
mod downsample;
mod error;
mod kernel_map;
mod key;
mod parallel;
mod rrt;
mod screen;
// The exceptions to `deny(unsafe_code)`: calling `#[target_feature]` functions (AVX2 / AVX-512
// kernels) is `unsafe`, made sound by runtime feature detection there (see simd/mod.rs); and
// `parallel::zeroed_chunks` / `zeroed_chunks2` / `zeroed_pieces2` (one shared helper,
// `zero_fill`) hand each thread its chunk of a new output to zero itself, which saved a separate
// zeroing pass over every conv and linear output (about 2 ms of a 63 ms forward) and over a
// kernel map's index arrays; and `parallel::Team`, which lets pool workers call a step's task
// closure borrowed from the caller's stack while the caller waits for them (rayon's scopes do the
// same), so that the caller can work on the step itself; and `conv::reinterpret_rows`, which
// reads a kernel map's checked `i32` rows as the plan's `u32` without a copy; and
// `parallel::scattered_blocks2`, whose tasks copy their finished rows of a sorted-order conv plan
// into the rows a checked `Permutation` gives them (disjoint by construction), which is what lets
// such a plan skip placing its map in caller order (a 7^3 map of unsorted rows 1.1-1.4x faster).
#[allow(unsafe_code)]
mod simd;
mod sort;
mod spatial;
mod voxelize;

#[cfg(any(test, feature = "test-utils"))]
pub mod test_utils;

pub use conv::{kernel_map_plan, ConvPlan, ThenLinear};
pub use dense::{layer_norm, linear, linear_parts, Activation, Head, LinearPart, RowNorm};
pub use downsample::{downsample, Downsampled};
pub use error::{Error, Result};
pub use kernel_map::{
    kernel_map, kernel_map_ordered, kernel_map_with_params, kernel_offsets, kernel_reach, strided_map_from_downsample, KernelMap, KernelMapParams,
    OrderedMap, MAX_KERNEL_SIZE, MIN_PAIRS_PER_ROW_SORTED,
};
pub use key::{check_coords, pack_key, unpack_key, BATCH_MAX, COORD_MAX, COORD_MIN};
pub use parallel::{awake_workers, num_threads, set_doze_ms, set_linger_us, set_num_threads};
pub use rrt::{plan_rrt, RrtParams, RrtResult, MAX_PLANNING_EXTENT};
pub use screen::{screen_points, PointFilter, ScreenedPoints};
pub use simd::{simd_isa, Isa};
pub use spatial::{
    disc_free, disc_free_batch, segment_free, segment_free_batch, KdTree, Knn, Support, SupportParams, LEAF_SIZE, SPATIAL_COORD_LIMIT,
};
pub use voxelize::{voxelize, voxelize_with_params, Scalar, VoxelizeParams, Voxels};
