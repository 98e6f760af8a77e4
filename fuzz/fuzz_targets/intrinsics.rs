//! Fuzz target `intrinsics`: see `maskedfusion_fuzz::checks::intrinsics`.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| maskedfusion_fuzz::checks::intrinsics(data));
