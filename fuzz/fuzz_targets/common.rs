// Shared decoding of fuzzer bytes into numbers (included by each target with `include!`).

/// Little-endian reader over the fuzzer's bytes; runs out gracefully (zeros).
struct Bytes<'a>(&'a [u8]);

#[allow(dead_code)] // each target uses a different subset
impl Bytes<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        let n = N.min(self.0.len());
        out[..n].copy_from_slice(&self.0[..n]);
        self.0 = &self.0[n..];
        out
    }
    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    fn i32(&mut self) -> i32 {
        i32::from_le_bytes(self.take())
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take())
    }
    fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
    /// Small coordinates most of the time (so maps have pairs), anything now and then.
    fn coord(&mut self) -> i32 {
        let v = self.i32();
        if v & 3 == 0 { v } else { v % 16 }
    }
}
