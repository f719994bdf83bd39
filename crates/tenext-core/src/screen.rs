//! Screening a scan before it is voxelized: which points can be classified, moved into the frame
//! the network expects, in one pass.
//!
//! A LiDAR driver marks missing returns with NaN or with exactly `(0, 0, 0)`; a user may crop by
//! horizontal range and give a sensor-to-frame transform; coordinates beyond the voxel-key range
//! cannot be voxelized at all. Done with numpy that is a dozen passes over the scan (2 ms for a
//! 120k-point scan, about a tenth of a whole prediction at 10 Hz); here it is one.

use crate::error::{Error, Result};
use crate::parallel;
use crate::voxelize::Scalar;

/// What [`screen_points`] keeps and how it moves the points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointFilter {
    /// Rows `[r0, r1, r2, t]` of a rigid (or any affine) transform applied to finite points
    /// first: `p' = R p + t`.
    pub transform: Option<[[f64; 4]; 3]>,
    /// Keep only points whose horizontal range `hypot(x, y)` (after the transform) is in
    /// `[min, max]`.
    pub crop: Option<(f64, f64)>,
    /// Kept points with a coordinate beyond `±bound` (after the transform) are counted in
    /// [`ScreenedPoints::n_far`]; the caller decides (`tenext.infer` refuses the scan).
    pub bound: f64,
}

/// The result of [`screen_points`] (and of each task's range of rows, merged in order).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ScreenedPoints {
    /// The kept points, transformed, as float32 `[x, y, z]` rows in input order.
    pub xyz: Vec<[f32; 3]>,
    /// One flag per input point: kept or not.
    pub keep: Vec<bool>,
    /// Points with a NaN or infinite coordinate.
    pub n_nonfinite: usize,
    /// Finite points at exactly `(0, 0, 0)` before the transform (a driver's "no return").
    pub n_zero: usize,
    /// Otherwise kept points outside the crop.
    pub n_cropped: usize,
    /// Kept points beyond the bound, and the first of them.
    pub n_far: usize,
    /// Row of the first far point.
    pub first_far: Option<usize>,
}

/// Rows per task: the work per point is a few operations, so tasks are long.
const CHUNK_ROWS: usize = 1 << 16;

/// Screens `points` (rows of `row_len >= 3` values, the first three x, y, z; extra columns such as
/// intensity are ignored), in that order: non-finite rows and rows at exactly the origin are
/// dropped, the transform is applied, rows outside the crop are dropped, and rows beyond the bound
/// are counted. Arithmetic is in float64, the output rounded once to float32.
///
/// Errors: `row_len < 3` or a length that is not a multiple of it, a bound that is not positive,
/// a crop outside `0 <= min < max < inf`.
///
/// ```
/// use tenext_core::{screen_points, PointFilter};
/// let pts = [1.0f32, 2.0, 0.5, 9.0, /* */ 0.0, 0.0, 0.0, 1.0, /* */ f32::NAN, 1.0, 1.0, 1.0, /* */ 30.0, 0.0, 0.0, 1.0];
/// let f = PointFilter { transform: None, crop: Some((1.0, 20.0)), bound: 1e4 };
/// let s = screen_points(&pts, 4, &f).unwrap();
/// assert_eq!(s.xyz, vec![[1.0, 2.0, 0.5]]);
/// assert_eq!(s.keep, vec![true, false, false, false]);
/// assert_eq!((s.n_nonfinite, s.n_zero, s.n_cropped, s.n_far), (1, 1, 1, 0));
/// ```
pub fn screen_points<T: Scalar>(points: &[T], row_len: usize, filter: &PointFilter) -> Result<ScreenedPoints> {
    if row_len < 3 || !points.len().is_multiple_of(row_len) {
        return Err(Error::invalid(format!("points need rows of at least 3 values; got {} values in rows of {row_len}", points.len())));
    }
    if filter.bound.is_nan() || filter.bound <= 0.0 {
        return Err(Error::invalid(format!("bound must be positive, got {}", filter.bound)));
    }
    if let Some((lo, hi)) = filter.crop {
        if !(lo >= 0.0 && hi.is_finite() && lo < hi) {
            return Err(Error::invalid(format!("crop must be 0 <= min < max < inf, got {lo} {hi}")));
        }
    }
    let n = points.len() / row_len;
    let pieces = parallel::map_tasks(n.div_ceil(CHUNK_ROWS), |t| {
        let rows = t * CHUNK_ROWS..((t + 1) * CHUNK_ROWS).min(n);
        let mut p = ScreenedPoints { keep: Vec::with_capacity(rows.len()), xyz: Vec::with_capacity(rows.len()), ..ScreenedPoints::default() };
        for i in rows {
            let row = &points[i * row_len..i * row_len + 3];
            let v = [row[0].to_f64(), row[1].to_f64(), row[2].to_f64()];
            let kept = screen_one(v, filter, i, &mut p);
            p.keep.push(kept);
        }
        p
    });
    let mut out = ScreenedPoints {
        xyz: Vec::with_capacity(pieces.iter().map(|p| p.xyz.len()).sum()),
        keep: Vec::with_capacity(n),
        ..ScreenedPoints::default()
    };
    for p in pieces {
        out.xyz.extend_from_slice(&p.xyz);
        out.keep.extend_from_slice(&p.keep);
        out.n_nonfinite += p.n_nonfinite;
        out.n_zero += p.n_zero;
        out.n_cropped += p.n_cropped;
        out.n_far += p.n_far;
        out.first_far = out.first_far.or(p.first_far);
    }
    Ok(out)
}

/// Screens one point, counting it in `p` and pushing it to `p.xyz` when kept.
#[inline]
fn screen_one(v: [f64; 3], filter: &PointFilter, row: usize, p: &mut ScreenedPoints) -> bool {
    if !v.iter().all(|c| c.is_finite()) {
        p.n_nonfinite += 1;
        return false;
    }
    if v == [0.0; 3] {
        p.n_zero += 1;
        return false;
    }
    let q = match &filter.transform {
        Some(m) => [0, 1, 2].map(|a| m[a][0] * v[0] + m[a][1] * v[1] + m[a][2] * v[2] + m[a][3]),
        None => v,
    };
    if let Some((lo, hi)) = filter.crop {
        let r = q[0].hypot(q[1]);
        if !(lo..=hi).contains(&r) {
            p.n_cropped += 1;
            return false;
        }
    }
    // NaN (an infinite coordinate times zero in the transform) counts as far too
    if q.iter().any(|c| c.is_nan() || c.abs() > filter.bound) {
        p.n_far += 1;
        p.first_far = p.first_far.or(Some(row));
    }
    p.xyz.push(q.map(|c| c as f32));
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_utils::Lcg;

    /// The same screen written row by row with no shortcuts: the reference.
    fn reference(pts: &[f64], row_len: usize, f: &PointFilter) -> (Vec<[f32; 3]>, Vec<bool>, [usize; 4], Option<usize>) {
        let (mut xyz, mut keep, mut counts, mut first_far) = (Vec::new(), Vec::new(), [0usize; 4], None);
        for (i, row) in pts.chunks(row_len).enumerate() {
            let v = [row[0], row[1], row[2]];
            let finite = v.iter().all(|c| c.is_finite());
            let zero = finite && v.iter().all(|&c| c == 0.0);
            let q = match (&f.transform, finite) {
                (Some(m), true) => [0, 1, 2].map(|a| m[a][0] * v[0] + m[a][1] * v[1] + m[a][2] * v[2] + m[a][3]),
                _ => v,
            };
            let inside = f.crop.is_none_or(|(lo, hi)| (lo..=hi).contains(&q[0].hypot(q[1])));
            let kept = finite && !zero && inside;
            counts[0] += !finite as usize;
            counts[1] += zero as usize;
            counts[2] += (finite && !zero && !inside) as usize;
            let far = kept && q.iter().any(|c| c.abs() > f.bound);
            counts[3] += far as usize;
            if far && first_far.is_none() {
                first_far = Some(i);
            }
            keep.push(kept);
            if kept {
                xyz.push(q.map(|c| c as f32));
            }
        }
        (xyz, keep, counts, first_far)
    }

    #[test]
    fn matches_a_row_by_row_reference_at_any_thread_count() {
        let mut rng = Lcg::new(5);
        let n = 3 * CHUNK_ROWS + 17;
        let mut pts: Vec<f64> = (0..n * 4).map(|_| rng.uniform(-40.0, 40.0) as f64).collect();
        for i in (0..n).step_by(97) {
            pts[i * 4 + (i % 3)] = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][i % 3];
        }
        for i in (5..n).step_by(131) {
            pts[i * 4..i * 4 + 3].copy_from_slice(&[0.0; 3]);
        }
        let (c, s) = (0.3f64.cos(), 0.3f64.sin());
        for f in [
            PointFilter { transform: None, crop: None, bound: 1e9 },
            PointFilter { transform: None, crop: Some((1.0, 30.0)), bound: 35.0 },
            PointFilter { transform: Some([[c, -s, 0.0, 4.0], [s, c, 0.0, -2.0], [0.0, 0.0, 1.0, 1.5]]), crop: Some((0.0, 45.0)), bound: 38.0 },
        ] {
            let (xyz, keep, counts, first_far) = reference(&pts, 4, &f);
            assert!(counts.iter().all(|&c| c > 0) || f.crop.is_none(), "the data exercise every count: {counts:?}");
            for threads in [1, 3] {
                crate::set_num_threads(threads);
                let got = screen_points(&pts, 4, &f).unwrap();
                assert_eq!((&got.xyz, &got.keep), (&xyz, &keep), "{f:?} at {threads} threads");
                assert_eq!([got.n_nonfinite, got.n_zero, got.n_cropped, got.n_far], counts);
                assert_eq!(got.first_far, first_far);
            }
            let as_f32: Vec<f32> = pts.iter().map(|&v| v as f32).collect();
            let narrow = screen_points(&as_f32, 4, &f).unwrap();
            assert_eq!(narrow.keep.len(), n);
        }
        crate::set_num_threads(2);
    }

    #[test]
    fn bad_arguments_are_errors() {
        let f = PointFilter { transform: None, crop: None, bound: 10.0 };
        assert!(matches!(screen_points(&[1.0f32; 4], 2, &f), Err(Error::InvalidArgument(_))));
        assert!(matches!(screen_points(&[1.0f32; 7], 4, &f), Err(Error::InvalidArgument(_))));
        assert!(matches!(screen_points(&[1.0f32; 3], 3, &PointFilter { bound: 0.0, ..f }), Err(Error::InvalidArgument(_))));
        assert!(matches!(screen_points(&[1.0f32; 3], 3, &PointFilter { bound: f64::NAN, ..f }), Err(Error::InvalidArgument(_))));
        for crop in [(2.0, 1.0), (-1.0, 5.0), (0.0, f64::INFINITY), (f64::NAN, 1.0)] {
            assert!(matches!(screen_points(&[1.0f32; 3], 3, &PointFilter { crop: Some(crop), ..f }), Err(Error::InvalidArgument(_))));
        }
        let empty = screen_points::<f32>(&[], 4, &f).unwrap();
        assert!(empty.xyz.is_empty() && empty.keep.is_empty());
    }
}
