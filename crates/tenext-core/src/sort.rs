//! Stable argsort of 64-bit keys by least-significant-digit radix sort over only the bits in which
//! the keys differ. Voxel keys of one scan span a few thousand values per axis, so two to four
//! 11-bit passes replace a comparison sort.

const DIGIT_BITS: u32 = 11;
const BUCKETS: usize = 1 << DIGIT_BITS;

/// Keys in ascending order together with the permutation that sorts them
/// (`sorted[j] == keys[perm[j]]`, ties in input order).
pub(crate) struct Sorted {
    pub keys: Vec<u64>,
    pub perm: Vec<u32>,
}

/// Sorts coordinate keys (at most `u32::MAX` of them), stable.
///
/// Keys are first re-packed densely (`((b - b0) * nx + (x - x0)) * ny ...` over the ranges that
/// actually occur), which keeps their order but shrinks a LiDAR scan's 48 significant bits to
/// about 30, so that the key and the element index fit one word and three radix passes suffice.
pub(crate) fn argsort(keys: &[u64]) -> Sorted {
    let n = keys.len();
    debug_assert!(n <= u32::MAX as usize);
    if n < 64 {
        return comparison_argsort(keys);
    }
    let dense = DenseKeys::new(keys);
    let idx_bits = 64 - ((n - 1) as u64).leading_zeros();
    let key_bits = match dense.total_bits() {
        Some(b) if b + idx_bits <= 64 => b,
        _ => return comparison_argsort(keys),
    };
    // One word per element: the dense key above, the element index below. Sorting only the key
    // bits with a stable sort keeps equal keys in index order.
    let mut words: Vec<u64> = keys.iter().enumerate().map(|(i, &k)| (dense.apply(k) << idx_bits) | i as u64).collect();
    let mut scratch = vec![0u64; n];
    let mut shift = idx_bits;
    let end = idx_bits + key_bits;
    while shift < end {
        radix_pass(&words, &mut scratch, shift);
        std::mem::swap(&mut words, &mut scratch);
        shift += DIGIT_BITS;
    }
    let idx_mask = if idx_bits == 0 { 0 } else { (1u64 << idx_bits) - 1 };
    let perm: Vec<u32> = words.iter().map(|&w| (w & idx_mask) as u32).collect();
    let keys_sorted = perm.iter().map(|&i| keys[i as usize]).collect();
    Sorted { keys: keys_sorted, perm }
}

/// The order-preserving dense re-packing of coordinate keys (fields as in `key.rs`).
struct DenseKeys {
    shift: [u32; 4],
    mask: [u64; 4],
    min: [u64; 4],
    extent: [u64; 4],
}

impl DenseKeys {
    fn new(keys: &[u64]) -> Self {
        use crate::key::{AXIS_BITS, BATCH_BITS};
        let shift = [3 * AXIS_BITS, 2 * AXIS_BITS, AXIS_BITS, 0];
        let mask = [(1u64 << BATCH_BITS) - 1, (1 << AXIS_BITS) - 1, (1 << AXIS_BITS) - 1, (1 << AXIS_BITS) - 1];
        let mut min = [u64::MAX; 4];
        let mut max = [0u64; 4];
        for &k in keys {
            for f in 0..4 {
                let v = (k >> shift[f]) & mask[f];
                min[f] = min[f].min(v);
                max[f] = max[f].max(v);
            }
        }
        let extent = std::array::from_fn(|f| max[f] - min[f] + 1);
        DenseKeys { shift, mask, min, extent }
    }
    /// Bits of the largest dense key, or `None` if the product overflows.
    fn total_bits(&self) -> Option<u32> {
        let total = self.extent.iter().try_fold(1u64, |acc, &e| acc.checked_mul(e))?;
        Some(64 - (total - 1).leading_zeros())
    }
    #[inline]
    fn apply(&self, k: u64) -> u64 {
        let mut d = 0u64;
        for f in 0..4 {
            d = d * self.extent[f] + (((k >> self.shift[f]) & self.mask[f]) - self.min[f]);
        }
        d
    }
}

fn radix_pass(src: &[u64], dst: &mut [u64], shift: u32) {
    let mut counts = [0usize; BUCKETS];
    let mask = (BUCKETS - 1) as u64;
    for &w in src {
        counts[((w >> shift) & mask) as usize] += 1;
    }
    let mut sum = 0;
    for c in counts.iter_mut() {
        let here = *c;
        *c = sum;
        sum += here;
    }
    for &w in src {
        let b = ((w >> shift) & mask) as usize;
        dst[counts[b]] = w;
        counts[b] += 1;
    }
}

fn comparison_argsort(keys: &[u64]) -> Sorted {
    let mut pairs: Vec<(u64, u32)> = keys.iter().enumerate().map(|(i, &k)| (k, i as u32)).collect();
    pairs.sort_unstable();
    Sorted { keys: pairs.iter().map(|p| p.0).collect(), perm: pairs.iter().map(|p| p.1).collect() }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn check(keys: &[u64]) {
        let s = argsort(keys);
        let mut expect: Vec<(u64, u32)> = keys.iter().enumerate().map(|(i, &k)| (k, i as u32)).collect();
        expect.sort();
        assert_eq!(s.perm, expect.iter().map(|e| e.1).collect::<Vec<_>>());
        assert_eq!(s.keys, expect.iter().map(|e| e.0).collect::<Vec<_>>());
    }

    #[test]
    fn wide_keys_fall_back_to_comparison() {
        check(&[u64::MAX, 0, 5, u64::MAX, 1 << 63, 3]);
        let big: Vec<u64> = (0..5000u64).map(|i| i.wrapping_mul(0x9E37_79B9_7F4A_7C15)).collect();
        check(&big);
    }

    proptest! {
        #[test]
        fn argsort_is_a_stable_sort(keys in prop::collection::vec(0u64..5000, 0..3000), base in 0u64..(1 << 40)) {
            let keys: Vec<u64> = keys.iter().map(|k| k + base).collect();
            check(&keys);
        }
    }
}

/// Unique keys in ascending order, the row of each input key among them, and how often each
/// occurs.
pub(crate) struct Unique {
    pub keys: Vec<u64>,
    pub inverse: Vec<u32>,
    pub counts: Vec<u32>,
}

/// Sorts and de-duplicates `keys`.
pub(crate) fn unique(keys: &[u64]) -> Unique {
    let sorted = argsort(keys);
    let mut out = Unique { keys: Vec::new(), inverse: vec![0; keys.len()], counts: Vec::new() };
    for (&key, &j) in sorted.keys.iter().zip(&sorted.perm) {
        if out.keys.last() != Some(&key) {
            out.keys.push(key);
            out.counts.push(0);
        }
        *out.counts.last_mut().expect("pushed above") += 1;
        out.inverse[j as usize] = (out.keys.len() - 1) as u32;
    }
    out
}
