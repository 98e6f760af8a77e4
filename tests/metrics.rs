//! Metric parity with the reference (ADD, ADD-S both ways, LineMOD pass, YCB AUC / < 2 cm).
#![cfg(not(target_arch = "wasm32"))]
mod checks;
mod common;

#[test]
fn metrics_match_reference() {
    checks::check_metrics(&common::read_fixture("metrics.safetensors"));
}
