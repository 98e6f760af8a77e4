//! Fuzz target `depth_image`: see `maskedfusion_fuzz::checks::depth_image`.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| maskedfusion_fuzz::checks::depth_image(data));
