//! Criterion benchmarks of tenext-core live in `benches/benches/`; this crate has no library code.
