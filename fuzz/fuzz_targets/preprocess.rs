//! Fuzz target `preprocess`: see `maskedfusion_fuzz::checks::preprocess`.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| maskedfusion_fuzz::checks::preprocess(data));
