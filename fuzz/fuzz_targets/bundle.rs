//! Fuzz target `bundle`: see `maskedfusion_fuzz::checks::bundle`.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| maskedfusion_fuzz::checks::bundle(data));
