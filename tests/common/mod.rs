//! Shared helpers of the native integration tests: where the reference fixtures live.
#![allow(dead_code)]

use std::path::PathBuf;

/// The reference-fixture folder: `MF_REFERENCE_FIXTURES`, else `../shared/fixtures/reference`
/// relative to the repository root. A missing folder fails the test loudly: these tests are
/// the parity proof and must never pass by skipping.
pub fn fixtures_dir() -> PathBuf {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let dir = match std::env::var("MF_REFERENCE_FIXTURES") {
        Ok(d) if !d.is_empty() => {
            let p = PathBuf::from(d);
            if p.is_absolute() { p } else { root.join(p) }
        }
        _ => root.join("../shared/fixtures/reference"),
    };
    assert!(
        dir.is_dir(),
        "reference fixtures not found at {} — set MF_REFERENCE_FIXTURES to the fixture folder",
        dir.display()
    );
    dir
}

/// Bytes of one fixture file; fails loudly when it is missing.
pub fn read_fixture(name: &str) -> Vec<u8> {
    let path = fixtures_dir().join(name);
    std::fs::read(&path).unwrap_or_else(|e| panic!("cannot read fixture {}: {e}", path.display()))
}

/// Max absolute difference of two equally long slices.
pub fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "length mismatch");
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}
