//! Biased 64-bit keys for batched voxel coordinates.
//!
//! A coordinate `[b, x, y, z]` packs into one `u64` as
//! `b << 54 | (x + 2^17) << 36 | (y + 2^17) << 18 | (z + 2^17)`: 10 bits of batch and 18 bits per
//! axis. Because every field is biased to be non-negative and the fields are laid out from the
//! most to the least significant, **u64 order equals the signed lexicographic order of
//! `(b, x, y, z)`**, which is the voxel order of the whole library.
//!
//! Bounds: batch in `[0, BATCH_MAX]`, each of x, y, z in `[COORD_MIN, COORD_MAX]`
//! (`[-131072, 131071]`: ±6.5 km at 0.05 m voxels). A convolution additionally needs the kernel's
//! reach to fit: [`check_coords`] reports the first coordinate that does not, naming the bound.

use crate::error::{Error, Result};

/// Bits of the x, y and z fields.
pub const AXIS_BITS: u32 = 18;
/// Bits of the batch field.
pub const BATCH_BITS: u32 = 64 - 3 * AXIS_BITS;
/// Smallest representable x, y or z.
pub const COORD_MIN: i32 = -(1 << (AXIS_BITS - 1));
/// Largest representable x, y or z.
pub const COORD_MAX: i32 = (1 << (AXIS_BITS - 1)) - 1;
/// Largest representable batch index (batch indices start at 0).
pub const BATCH_MAX: i32 = (1 << BATCH_BITS) - 1;

const BIAS: i64 = 1 << (AXIS_BITS - 1);
const AXIS_MASK: u64 = (1 << AXIS_BITS) - 1;

/// Packs a coordinate that is already known to be inside the bounds.
#[inline]
pub(crate) fn pack_unchecked(c: [i32; 4]) -> u64 {
    ((c[0] as u64) << (3 * AXIS_BITS))
        | (((c[1] as i64 + BIAS) as u64) << (2 * AXIS_BITS))
        | (((c[2] as i64 + BIAS) as u64) << AXIS_BITS)
        | ((c[3] as i64 + BIAS) as u64)
}

/// Packs `[b, x, y, z]` into its key, or fails with [`Error::Overflow`] naming the bound.
///
/// ```
/// use tenext_core::{pack_key, unpack_key};
/// let k = pack_key([1, -5, 7, 0]).unwrap();
/// assert_eq!(unpack_key(k), [1, -5, 7, 0]);
/// assert!(pack_key([0, -1, 0, 0]).unwrap() < pack_key([0, 0, -9, -9]).unwrap());
/// assert!(pack_key([0, 1 << 17, 0, 0]).is_err());
/// ```
pub fn pack_key(c: [i32; 4]) -> Result<u64> {
    check_coord(c, 0)?;
    Ok(pack_unchecked(c))
}

/// Inverse of [`pack_key`].
///
/// ```
/// use tenext_core::{pack_key, unpack_key, COORD_MIN, COORD_MAX, BATCH_MAX};
/// for c in [[0, COORD_MIN, COORD_MAX, 0], [BATCH_MAX, 3, -3, COORD_MIN]] {
///     assert_eq!(unpack_key(pack_key(c).unwrap()), c);
/// }
/// ```
#[inline]
pub fn unpack_key(key: u64) -> [i32; 4] {
    [
        (key >> (3 * AXIS_BITS)) as i32,
        (((key >> (2 * AXIS_BITS)) & AXIS_MASK) as i64 - BIAS) as i32,
        (((key >> AXIS_BITS) & AXIS_MASK) as i64 - BIAS) as i32,
        ((key & AXIS_MASK) as i64 - BIAS) as i32,
    ]
}

#[inline]
fn check_coord(c: [i32; 4], reach: i64) -> Result<()> {
    if c[0] < 0 || c[0] > BATCH_MAX {
        return Err(Error::Overflow {
            what: "batch index".into(),
            value: c[0] as i64,
            min: 0,
            max: BATCH_MAX as i64,
        });
    }
    const AXES: [&str; 3] = ["x", "y", "z"];
    for (axis, &v) in AXES.iter().zip(&c[1..]) {
        let v = v as i64;
        let (lo, hi) = (v - reach, v + reach);
        if lo < COORD_MIN as i64 || hi > COORD_MAX as i64 {
            let (what, value) = if reach == 0 {
                (format!("{axis} coordinate"), v)
            } else if lo < COORD_MIN as i64 {
                (format!("{axis} coordinate {v} minus the kernel reach {reach}"), lo)
            } else {
                (format!("{axis} coordinate {v} plus the kernel reach {reach}"), hi)
            };
            return Err(Error::Overflow { what, value, min: COORD_MIN as i64, max: COORD_MAX as i64 });
        }
    }
    Ok(())
}

/// Checks that every coordinate, widened by `reach` voxels on each axis, fits the key range.
///
/// `reach` is how far a kernel looks from a site: `(k - 1) / 2 * stride * dilation` for odd `k`,
/// `(k - 1) * stride * dilation` for even `k`.
///
/// ```
/// use tenext_core::{check_coords, COORD_MAX};
/// assert!(check_coords(&[[0, 0, 0, 0]], 3).is_ok());
/// assert!(check_coords(&[[0, COORD_MAX - 2, 0, 0]], 3).is_err());
/// ```
pub fn check_coords(coords: &[[i32; 4]], reach: i64) -> Result<()> {
    check_scanned(coords, &RowScan::of(coords), reach)
}

/// One pass over coordinate rows: each field's minimum and maximum, and whether the rows ascend
/// (signed lexicographic order, which is key order).
#[derive(Debug, Clone, Copy)]
pub(crate) struct RowScan {
    pub lo: [i32; 4],
    pub hi: [i32; 4],
    pub ascending: bool,
}

/// Rows per piece of [`RowScan::of`]: 2^14, so that a scan's 16-32k voxels at 0.2 m take two
/// pieces (with 2^15, one): a 3^3 map of 25-32k shuffled rows in 0.96-0.98x the time at two
/// threads (0.98-1.00x after 20 ms pauses; paired in one process).
const SCAN_PIECE: usize = 1 << 14;

impl RowScan {
    /// The scan of `coords`, in parallel pieces (branch-free, so each piece vectorises: a
    /// per-row range check with an early exit took 5-10 ns a row, a large share of a small
    /// kernel map).
    pub fn of(coords: &[[i32; 4]]) -> RowScan {
        let pieces = crate::parallel::map_tasks(coords.len().div_ceil(SCAN_PIECE), |t| {
            let piece = &coords[t * SCAN_PIECE..((t + 1) * SCAN_PIECE).min(coords.len())];
            let ascending = piece.windows(2).fold(true, |ok, w| ok & (w[0] <= w[1])) && (t == 0 || coords[t * SCAN_PIECE - 1] <= piece[0]);
            piece.iter().fold(RowScan { lo: [i32::MAX; 4], hi: [i32::MIN; 4], ascending }, |s, c| s.join(&RowScan { lo: *c, hi: *c, ascending: true }))
        });
        pieces.iter().fold(RowScan { lo: [i32::MAX; 4], hi: [i32::MIN; 4], ascending: true }, |s, p| s.join(p))
    }
    /// The scan of two consecutive pieces' bounds (`ascending` only as both are; the caller checks
    /// the seam).
    fn join(&self, o: &RowScan) -> RowScan {
        RowScan {
            lo: std::array::from_fn(|f| self.lo[f].min(o.lo[f])),
            hi: std::array::from_fn(|f| self.hi[f].max(o.hi[f])),
            ascending: self.ascending & o.ascending,
        }
    }
}

/// [`check_coords`] given the rows' [`RowScan`]: their bounds decide, and only a set that fails
/// is walked row by row, to name the first row out of range.
pub(crate) fn check_scanned(coords: &[[i32; 4]], scan: &RowScan, reach: i64) -> Result<()> {
    if !(0..=(1 << AXIS_BITS)).contains(&reach) {
        return Err(Error::invalid(format!("kernel reach {reach} is not in [0, {}]", 1 << AXIS_BITS)));
    }
    let (lo, hi) = (COORD_MIN as i64 + reach, COORD_MAX as i64 - reach);
    let fits = coords.is_empty()
        || (scan.lo[0] >= 0 && scan.hi[0] <= BATCH_MAX && (1..4).all(|f| scan.lo[f] as i64 >= lo && scan.hi[f] as i64 <= hi));
    if fits {
        return Ok(());
    }
    coords.iter().try_for_each(|&c| check_coord(c, reach))
}

/// Packs every coordinate (after [`check_coords`]), in parallel.
pub(crate) fn pack_all(coords: &[[i32; 4]]) -> Vec<u64> {
    crate::parallel::map_chunks(coords, |c| pack_unchecked(*c))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lexicographic_brute(a: [i32; 4], b: [i32; 4]) -> std::cmp::Ordering {
        a.cmp(&b)
    }

    #[test]
    fn key_order_equals_signed_lexicographic_order() {
        let vals = [COORD_MIN, COORD_MIN + 1, -2, -1, 0, 1, 2, COORD_MAX - 1, COORD_MAX];
        let mut coords = Vec::new();
        for &b in &[0, 1, BATCH_MAX] {
            for &x in &vals {
                for &y in &[-1, 0, 1] {
                    for &z in &vals {
                        coords.push([b, x, y, z]);
                    }
                }
            }
        }
        for a in &coords {
            for b in coords.iter().step_by(7) {
                let ka = pack_key(*a).unwrap();
                let kb = pack_key(*b).unwrap();
                assert_eq!(ka.cmp(&kb), lexicographic_brute(*a, *b), "{a:?} vs {b:?}");
                assert_eq!(unpack_key(ka), *a);
            }
        }
    }

    #[test]
    fn out_of_range_is_an_overflow_naming_the_bound() {
        for c in [[0, COORD_MAX + 1, 0, 0], [0, 0, COORD_MIN - 1, 0], [BATCH_MAX + 1, 0, 0, 0], [-1, 0, 0, 0]] {
            let err = pack_key(c).unwrap_err();
            assert!(matches!(err, Error::Overflow { .. }), "{err}");
        }
        let err = check_coords(&[[0, 0, 0, COORD_MAX - 1]], 2).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("131071") && msg.contains("z coordinate"), "{msg}");
        assert!(check_coords(&[[0, 0, 0, COORD_MAX - 2]], 2).is_ok());
    }

    #[test]
    fn the_set_check_agrees_with_the_row_check_and_names_the_first_bad_row() {
        let vals = [COORD_MIN, COORD_MIN + 2, -1, 0, 5, COORD_MAX - 3, COORD_MAX];
        let mut rng = crate::test_utils::Lcg::new(11);
        for reach in [0i64, 1, 3] {
            for n in [1usize, 2, 7, 40] {
                for _ in 0..200 {
                    let pick = |rng: &mut crate::test_utils::Lcg| vals[rng.next() as usize % vals.len()];
                    let set: Vec<[i32; 4]> = (0..n)
                        .map(|_| [[0, 3, BATCH_MAX, BATCH_MAX + 1, -1][rng.next() as usize % 5], pick(&mut rng), pick(&mut rng), pick(&mut rng)])
                        .collect();
                    let first_bad = set.iter().find_map(|&c| check_coord(c, reach).err()).map(|e| e.to_string());
                    assert_eq!(check_coords(&set, reach).err().map(|e| e.to_string()), first_bad, "{set:?} reach {reach}");
                }
            }
        }
        assert!(check_coords(&[], 3).is_ok());
    }

    #[test]
    fn a_scan_in_pieces_sees_every_row_and_every_seam() {
        let n = 3 * SCAN_PIECE + 5;
        let rows: Vec<[i32; 4]> = (0..n as i32).map(|i| [i / 20_000, i % 97 - 40, i / 7 - 3000, -(i % 5)]).collect();
        let mut sorted = rows.clone();
        sorted.sort();
        for threads in [1, 2] {
            crate::parallel::set_num_threads(threads);
            let s = RowScan::of(&sorted);
            assert!(s.ascending);
            for f in 0..4 {
                assert_eq!(s.lo[f], rows.iter().map(|r| r[f]).min().unwrap());
                assert_eq!(s.hi[f], rows.iter().map(|r| r[f]).max().unwrap());
            }
            // one descent, at a seam between pieces or inside one
            for at in [SCAN_PIECE, 2 * SCAN_PIECE, SCAN_PIECE + 7, n - 1] {
                let mut one_off = sorted.clone();
                one_off.swap(at - 1, at);
                assert!(!RowScan::of(&one_off).ascending, "a descent before row {at}");
            }
        }
    }
}
