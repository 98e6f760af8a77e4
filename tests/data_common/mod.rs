//! Shared helpers of the dataset and renderer tests: where `../shared` lives.
#![allow(dead_code)]

use std::path::PathBuf;

/// The shared folder: `MF_SHARED`, else `../shared` relative to the repository root. A missing
/// folder fails the test loudly: these tests must never pass by skipping.
pub fn shared_dir() -> PathBuf {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let dir = match std::env::var("MF_SHARED") {
        Ok(d) if !d.is_empty() => {
            let p = PathBuf::from(d);
            if p.is_absolute() { p } else { root.join(p) }
        }
        _ => root.join("../shared"),
    };
    assert!(dir.join("data/lmo-dev").is_dir(), "shared data not found at {} — set MF_SHARED", dir.display());
    dir
}

pub fn lmo_dev() -> PathBuf {
    shared_dir().join("data/lmo-dev")
}

pub fn lm_models() -> PathBuf {
    shared_dir().join("objects/lm")
}

/// A fresh, empty scratch folder under the target directory's tmp (removed first if present).
pub fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create scratch folder");
    dir
}
