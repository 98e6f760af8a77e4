//! The pre-processing and metric parity checks again, inside wasm32 in headless Chromium (the
//! way the SDK's users run the code). Fixture files are embedded at build time from the folder
//! that `build.rs` resolved from `MF_REFERENCE_FIXTURES`; a missing folder fails the build.
#![cfg(target_arch = "wasm32")]

mod checks;

use wasm_bindgen_test::{wasm_bindgen_test, wasm_bindgen_test_configure};

wasm_bindgen_test_configure!(run_in_browser);

macro_rules! fixture {
    ($name:literal) => {
        include_bytes!(concat!(env!("MF_FIXTURES_DIR"), "/", $name))
    };
}

#[wasm_bindgen_test]
fn mask_ops_match_reference() {
    maskedfusion::web::init_runtime();
    checks::check_mask_ops(fixture!("mask_ops.safetensors"));
}

#[wasm_bindgen_test]
fn backprojection_matches_reference() {
    maskedfusion::web::init_runtime();
    checks::check_backproject(fixture!("backproject.safetensors"));
}

#[wasm_bindgen_test]
fn metrics_match_reference() {
    maskedfusion::web::init_runtime();
    checks::check_metrics(fixture!("metrics.safetensors"));
}
