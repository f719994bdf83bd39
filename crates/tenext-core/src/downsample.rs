//! Coordinates at a coarser tensor stride: the output sites of a strided convolution.

use crate::error::{Error, Result};
use crate::key::{check_scanned, RowScan, COORD_MAX};
use crate::sort::{unique_rows, FieldRange};

/// The result of [`downsample`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Downsampled {
    /// Unique coarse coordinates `[b, floor(x / s) * s, ...]` with `s = stride * tensor_stride`,
    /// ascending.
    pub coords: Vec<[i32; 4]>,
    /// For every input row, the row of its coarse coordinate.
    pub inverse: Vec<i64>,
}

/// Coarse coordinates at `stride * tensor_stride` and the fine-to-coarse map.
///
/// Coordinates are floored (towards minus infinity) to the coarse grid, so negative coordinates
/// fall into the right cell: `-1` at stride 2 goes to `-2`.
///
/// ```
/// use tenext_core::downsample;
/// let d = downsample(&[[0, -1, 0, 3], [0, 1, 1, 2], [0, -2, 0, 2]], 2, 1).unwrap();
/// assert_eq!(d.coords, vec![[0, -2, 0, 2], [0, 0, 0, 2]]);
/// assert_eq!(d.inverse, vec![0, 1, 0]);
/// ```
pub fn downsample(coords: &[[i32; 4]], stride: i32, tensor_stride: i32) -> Result<Downsampled> {
    if stride < 1 || tensor_stride < 1 {
        return Err(Error::invalid(format!("stride and tensor_stride must be >= 1, got {stride} and {tensor_stride}")));
    }
    let s = stride as i64 * tensor_stride as i64;
    if s > COORD_MAX as i64 {
        return Err(Error::invalid(format!("stride * tensor_stride = {s} exceeds {COORD_MAX}")));
    }
    let scan = RowScan::of(coords);
    check_scanned(coords, &scan, 0)?;
    let s = s as i32;
    // Flooring moves a coordinate down by less than s, so it can leave the range only below, and
    // only from the smallest value of an axis: one check of the scan's minima covers every row.
    let floor = |v: i32| v.div_euclid(s) * s;
    if let Some(a) = (1..4).find(|&a| floor(scan.lo[a]) < crate::COORD_MIN) {
        let i = coords.iter().position(|c| c[a] == scan.lo[a]).unwrap_or(0);
        return Err(Error::Overflow {
            what: format!("coarse coordinate of row {i} at stride {s}"),
            value: floor(scan.lo[a]) as i64,
            min: crate::COORD_MIN as i64,
            max: COORD_MAX as i64,
        });
    }
    if coords.is_empty() {
        return Ok(Downsampled { coords: Vec::new(), inverse: Vec::new() });
    }
    // The coarse rows span the floored extremes (flooring is monotone); they go straight into the
    // sort's words. A power-of-two stride (every U-Net level) floors by masking the low bits
    // (two's complement: `v & -s == floor(v / s) * s`) instead of an integer division per axis.
    // Two instantiations, not a test inside one closure: that one ran 1.16-1.18x slower.
    let coarse_of = |c: [i32; 4]| [c[0], floor(c[1]), floor(c[2]), floor(c[3])];
    let range = FieldRange::of_coords(coarse_of(scan.lo), coarse_of(scan.hi));
    let (coords, _, inverse) = if s & (s - 1) == 0 {
        let m = -s;
        unique_rows(coords.len(), &range, |i| {
            let c = coords[i];
            [c[0], c[1] & m, c[2] & m, c[3] & m]
        })
    } else {
        unique_rows(coords.len(), &range, |i| coarse_of(coords[i]))
    };
    Ok(Downsampled { coords, inverse })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_utils::Lcg;
    use std::collections::BTreeMap;

    #[test]
    fn matches_brute_force() {
        let mut rng = Lcg::new(3);
        // power-of-two strides (masking) and others (division); sizes below and above the radix
        // sort's minimum of 64 rows, and none
        for (s, n) in [(1, 3000), (2, 3000), (3, 3000), (4, 3000), (2, 0), (2, 1), (3, 63), (8, 64), (5, 65)] {
            for ts in [1, 2] {
                let coords: Vec<[i32; 4]> =
                    (0..n).map(|_| [(rng.next() % 2) as i32, (rng.next() % 41) as i32 - 20, (rng.next() % 41) as i32 - 20, (rng.next() % 9) as i32 - 4]).collect();
                let d = downsample(&coords, s, ts).unwrap();
                let m = s * ts;
                let mut map = BTreeMap::new();
                for c in &coords {
                    let q = [c[0], (c[1] as f64 / m as f64).floor() as i32 * m, (c[2] as f64 / m as f64).floor() as i32 * m, (c[3] as f64 / m as f64).floor() as i32 * m];
                    let n = map.len();
                    map.entry(q).or_insert(n);
                }
                let expect: Vec<[i32; 4]> = map.keys().copied().collect();
                assert_eq!(d.coords, expect);
                for (i, c) in coords.iter().enumerate() {
                    let q = d.coords[d.inverse[i] as usize];
                    assert!((0..4).all(|a| a == 0 || (q[a] <= c[a] && c[a] < q[a] + m)));
                }
            }
        }
    }

    #[test]
    fn bad_input() {
        assert!(matches!(downsample(&[[0, 0, 0, 0]], 0, 1), Err(Error::InvalidArgument(_))));
        assert!(matches!(downsample(&[[0, crate::COORD_MIN, 0, 0]], 3, 1), Err(Error::Overflow { .. })));
        assert!(matches!(downsample(&[[0, crate::COORD_MAX + 1, 0, 0]], 2, 1), Err(Error::Overflow { .. })));
        assert_eq!(downsample(&[], 2, 1).unwrap().coords.len(), 0);
    }
}
