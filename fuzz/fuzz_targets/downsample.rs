//! downsample: any coordinates and strides give a valid fine-to-coarse map or an error.
#![no_main]
use libfuzzer_sys::fuzz_target;
use tenext_core::downsample;

include!("common.rs");

fuzz_target!(|data: &[u8]| {
    let mut b = Bytes(data);
    let stride = b.i32() % 64;
    let tensor_stride = b.i32() % 64;
    let mut coords = Vec::new();
    while !b.is_empty() && coords.len() < 2048 {
        coords.push([b.coord().rem_euclid(4), b.coord(), b.coord(), b.coord()]);
    }
    if let Ok(d) = downsample(&coords, stride, tensor_stride) {
        assert_eq!(d.inverse.len(), coords.len());
        assert!(d.inverse.iter().all(|&i| i >= 0 && (i as usize) < d.coords.len()));
    }
});
