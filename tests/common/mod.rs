//! Shared helpers of the native integration tests: where the reference fixtures live.
#![allow(dead_code)]

use std::path::PathBuf;

#[path = "../cases/mod.rs"]
pub mod cases;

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

/// The shared data folder (`MF_SHARED`, else `../shared`): it must hold `data/lmo-dev`; a missing
/// folder fails the test loudly.
pub fn shared_dir() -> PathBuf {
    let dir = std::env::var("MF_SHARED").map(PathBuf::from).unwrap_or_else(|_| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared"));
    assert!(dir.join("data/lmo-dev").is_dir(), "shared data not found at {} (set MF_SHARED)", dir.display());
    dir
}

/// An untrained lite bundle of the 8 LM-O objects, written by `maskedfusion init-bundle`
/// (`MF_OBJECTS`, else `../shared/objects/lm`; a missing folder fails loudly).
pub fn init_bundle() -> Vec<u8> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let objects = std::env::var("MF_OBJECTS").map(PathBuf::from).unwrap_or_else(|_| root.join("../shared/objects/lm"));
    assert!(objects.is_dir(), "shared object models not found at {}", objects.display());
    let out = std::env::temp_dir().join(format!("mf-init-bundle-{}-{:?}.mfb", std::process::id(), std::thread::current().id()));
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_maskedfusion"))
        .args(["init-bundle", "--objects"])
        .arg(&objects)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run maskedfusion init-bundle");
    assert!(run.status.success(), "init-bundle: {}", String::from_utf8_lossy(&run.stderr));
    let bytes = std::fs::read(&out).unwrap();
    let _ = std::fs::remove_file(&out);
    bytes
}
