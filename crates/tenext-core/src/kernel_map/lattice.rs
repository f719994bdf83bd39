//! The map of a convolution whose even kernel tiles space, by one hash probe per fine site.
//!
//! When every site of the coarse set (the output of a convolution, the input of a transposed
//! one) is a multiple of `L = kernel_size * step` on each axis, the windows `c + step * [0, k)^3`
//! of distinct coarse sites do not overlap: a fine site pairs with at most one coarse site, the
//! multiple of `L` at or below it (its *parent*), and only if its distance to the parent is a
//! multiple of `step`. That is TE-NeXt's 2^3 stride-2 map on a downsampled set. Finding each
//! parent with one probe of a hash table of the coarse keys needs neither sort of the general
//! search ([`super::kernel_map_with_params`]), whose result this equals.

use super::{counts_to_ptr, kernel_offsets, KernelMap, KernelMapParams};
use crate::error::{Error, Result};
use crate::key::{pack_unchecked, unpack_key, COORD_MIN};
use crate::parallel;

/// No row (an empty hash slot, a fine site without a parent).
const NONE: u32 = u32::MAX;

/// Open-addressing hash table from coarse keys to their rows (linear probing, load <= 1/2).
struct CoarseTable {
    keys: Vec<u64>,
    rows: Vec<u32>,
    shift: u32,
}

impl CoarseTable {
    /// The table of `keys`, or `Err(row)` with the first row whose key repeats an earlier one.
    fn new(keys: &[u64]) -> std::result::Result<Self, usize> {
        let bits = (2 * keys.len()).max(16).next_power_of_two().trailing_zeros();
        let mut t = CoarseTable { keys: vec![0; 1 << bits], rows: vec![NONE; 1 << bits], shift: 64 - bits };
        let mask = t.keys.len() - 1;
        for (row, &key) in keys.iter().enumerate() {
            let mut slot = t.slot(key);
            while t.rows[slot] != NONE {
                if t.keys[slot] == key {
                    return Err(row);
                }
                slot = (slot + 1) & mask;
            }
            (t.keys[slot], t.rows[slot]) = (key, row as u32);
        }
        Ok(t)
    }

    #[inline]
    fn slot(&self, key: u64) -> usize {
        (key.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> self.shift) as usize
    }

    #[inline]
    fn get(&self, key: u64) -> u32 {
        let mask = self.keys.len() - 1;
        let mut slot = self.slot(key);
        loop {
            let row = self.rows[slot];
            if row == NONE || self.keys[slot] == key {
                return row;
            }
            slot = (slot + 1) & mask;
        }
    }
}

/// The lattice `L = k * step` and the step, with shifts and masks when both are powers of two
/// (TE-NeXt's: integer division took most of the time of the map).
#[derive(Clone, Copy)]
struct Grid {
    lattice: i32,
    step: i32,
    k: i32,
    pow2: bool,
}

impl Grid {
    fn new(lattice: i32, step: i32, k: i32) -> Self {
        let pow2 = (lattice as u32).is_power_of_two() && (step as u32).is_power_of_two();
        Grid { lattice, step, k, pow2 }
    }

    /// `v` modulo the lattice, in `0..L`.
    #[inline]
    fn rem(&self, v: i32) -> i32 {
        if self.pow2 {
            v & (self.lattice - 1)
        } else {
            v.rem_euclid(self.lattice)
        }
    }

    /// The parent of a fine site and the weight row of its offset, or `None` without a parent.
    #[inline]
    fn parent_of(&self, c: [i32; 4]) -> Option<([i32; 4], u32)> {
        let mut parent = c;
        let mut row = 0;
        for a in 1..4 {
            let rem = self.rem(c[a]);
            let d = if self.pow2 {
                if rem & (self.step - 1) != 0 {
                    return None;
                }
                rem >> self.step.trailing_zeros()
            } else {
                if rem % self.step != 0 {
                    return None;
                }
                rem / self.step
            };
            // below the key range: no coarse site can be there (coarse sites are in range)
            parent[a] = c[a].checked_sub(rem).filter(|&p| p >= COORD_MIN)?;
            row = row * self.k + d;
        }
        Some((parent, row as u32))
    }
}

/// The map of `p` between `input` and `output` when their coarse side lies on the lattice of
/// `kernel_size * tensor_stride * dilation` (even kernel); `Ok(None)` when it does not, or when a
/// convolution's output (the coarse side) repeats a site, for the general search to handle.
/// Coordinates must have passed the caller's range checks.
pub(super) fn lattice_map(input: &[[i32; 4]], output: &[[i32; 4]], p: KernelMapParams) -> Result<Option<KernelMap>> {
    let k = p.kernel_size as i32;
    let step = p.tensor_stride as i64 * p.dilation as i64;
    let lattice = k as i64 * step;
    if k % 2 == 1 || lattice > i32::MAX as i64 {
        return Ok(None);
    }
    let grid = Grid::new(lattice as i32, step as i32, k);
    let (fine, coarse) = if p.transposed { (output, input) } else { (input, output) };
    let on_lattice = parallel::map_tasks(coarse.len().div_ceil(1 << 15), |t| {
        coarse[t << 15..((t + 1) << 15).min(coarse.len())].iter().fold(0, |acc, c| acc | grid.rem(c[1]) | grid.rem(c[2]) | grid.rem(c[3])) == 0
    });
    if !on_lattice.iter().all(|&ok| ok) {
        return Ok(None);
    }
    let coarse_keys = parallel::map_chunks(coarse, |&c| pack_unchecked(c));
    let table = match CoarseTable::new(&coarse_keys) {
        Ok(t) => t,
        Err(_) if !p.transposed => return Ok(None),
        Err(row) => {
            return Err(Error::invalid(format!("in_coords has duplicate rows ({:?})", unpack_key(coarse_keys[row]))));
        }
    };
    // (coarse row, weight row) of every fine row
    let links: Vec<(u32, u32)> = parallel::map_chunks(fine, |&c| match grid.parent_of(c) {
        Some((parent, row)) => (table.get(pack_unchecked(parent)), row),
        None => (NONE, 0),
    });
    let n_offsets = (k * k * k) as usize;
    let offset_ptr = counts_to_ptr(links.iter().filter(|l| l.0 != NONE).map(|l| l.1 as usize), n_offsets);
    let total = offset_ptr[n_offsets] as usize;
    let mut cursor: Vec<usize> = offset_ptr[..n_offsets].iter().map(|&v| v as usize).collect();
    let (mut in_idx, mut out_idx) = (vec![0i32; total], vec![0i32; total]);
    if p.transposed {
        // outputs are the fine rows, visited in ascending order: each offset's pairs ascend
        for (o, &(i, row)) in links.iter().enumerate() {
            if i != NONE {
                let at = &mut cursor[row as usize];
                (in_idx[*at], out_idx[*at]) = (i as i32, o as i32);
                *at += 1;
            }
        }
        return Ok(Some(KernelMap { offsets: kernel_offsets(p.kernel_size), in_idx, out_idx, offset_ptr }));
    }
    // outputs are the coarse rows: list each one's fine rows (a counting sort by coarse row), then
    // visit the coarse rows in ascending order
    let first = counts_to_ptr(links.iter().filter(|l| l.0 != NONE).map(|l| l.0 as usize), coarse.len());
    let mut fill = first.clone();
    let mut children = vec![0u32; total];
    for (i, &(c, _)) in links.iter().enumerate() {
        if c != NONE {
            children[fill[c as usize] as usize] = i as u32;
            fill[c as usize] += 1;
        }
    }
    // Duplicate fine rows with a parent share its offset (found below); those without one pair
    // nothing but are still an error, as in the general search.
    let mut orphans: Vec<u64> = links.iter().zip(input).filter(|(l, _)| l.0 == NONE).map(|(_, &c)| pack_unchecked(c)).collect();
    orphans.sort_unstable();
    if let Some(w) = orphans.windows(2).find(|w| w[0] == w[1]) {
        return Err(Error::invalid(format!("in_coords has duplicate rows ({:?})", unpack_key(w[0]))));
    }
    let mut seen = vec![u32::MAX; n_offsets];
    for o in 0..coarse.len() {
        for &i in &children[first[o] as usize..first[o + 1] as usize] {
            let row = links[i as usize].1 as usize;
            if seen[row] == o as u32 {
                return Err(Error::invalid(format!("in_coords has duplicate rows ({:?})", input[i as usize])));
            }
            seen[row] = o as u32;
            let at = &mut cursor[row];
            (in_idx[*at], out_idx[*at]) = (i as i32, o as i32);
            *at += 1;
        }
    }
    Ok(Some(KernelMap { offsets: kernel_offsets(p.kernel_size), in_idx, out_idx, offset_ptr }))
}
