//! Fuzz target `pth`: see `maskedfusion_fuzz::checks::pth`.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| maskedfusion_fuzz::checks::pth(data));
