//! Fuzz target `rgb_image`: see `maskedfusion_fuzz::checks::rgb_image`.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| maskedfusion_fuzz::checks::rgb_image(data));
