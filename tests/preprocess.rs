//! Pre-processing parity with the reference: masks, boxes and back-projection, exact.
#![cfg(not(target_arch = "wasm32"))]
mod checks;
mod common;

#[test]
fn mask_ops_match_reference() {
    checks::check_mask_ops(&common::read_fixture("mask_ops.safetensors"));
}

#[test]
fn backprojection_matches_reference() {
    checks::check_backproject(&common::read_fixture("backproject.safetensors"));
}
