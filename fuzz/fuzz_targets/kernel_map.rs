//! kernel_map: any coordinates, kernel size, stride and dilation give a consistent map or an error.
#![no_main]
use libfuzzer_sys::fuzz_target;
use tenext_core::{kernel_map_with_params, KernelMapParams};

include!("common.rs");

fuzz_target!(|data: &[u8]| {
    let mut b = Bytes(data);
    let mut p = KernelMapParams::new(u32::from(b.u8() % 12));
    p.tensor_stride = i32::from(b.u8() % 5);
    p.dilation = i32::from(b.u8() % 4);
    p.transposed = b.u8() & 1 == 1;
    let n_in = usize::from(b.u8());
    let mut a = Vec::new();
    let mut c = Vec::new();
    while !b.is_empty() && a.len() + c.len() < 1024 {
        let row = [b.coord().rem_euclid(3), b.coord(), b.coord(), b.coord()];
        if a.len() < n_in { a.push(row) } else { c.push(row) }
    }
    let out = if c.is_empty() { a.clone() } else { c };
    if let Ok(m) = kernel_map_with_params(&a, &out, p) {
        assert_eq!(m.in_idx.len(), m.out_idx.len());
        assert_eq!(*m.offset_ptr.last().unwrap_or(&0) as usize, m.in_idx.len());
        assert!(m.in_idx.iter().all(|&i| i >= 0 && (i as usize) < a.len()));
        assert!(m.out_idx.iter().all(|&o| o >= 0 && (o as usize) < out.len()));
    }
});
