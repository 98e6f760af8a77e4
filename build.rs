//! Resolves the reference-fixture folder once, at build time, for the browser tests
//! (which embed fixture files with `include_bytes!`, having no file system).
//! `MF_REFERENCE_FIXTURES` overrides the default `../shared/fixtures/reference`; the same for the
//! converted checkpoints (`MF_CONVERTED_FIXTURES`, see below).

use std::path::PathBuf;

fn main() {
    println!("cargo:rerun-if-env-changed=MF_REFERENCE_FIXTURES");
    println!("cargo:rerun-if-changed=build.rs");
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_default());
    let dir = match std::env::var("MF_REFERENCE_FIXTURES") {
        Ok(d) if !d.is_empty() => {
            let p = PathBuf::from(d);
            if p.is_absolute() { p } else { root.join(p) }
        }
        _ => root.join("../shared/fixtures/reference"),
    };
    let dir = dir.canonicalize().unwrap_or(dir);
    if dir.is_dir() {
        if let Ok(entries) = std::fs::read_dir(&dir) {
            for e in entries.flatten() {
                println!("cargo:rerun-if-changed={}", e.path().display());
            }
        }
    }
    println!("cargo:rustc-env=MF_FIXTURES_DIR={}", dir.display());

    // The reference checkpoints converted to burnpack (`maskedfusion convert`, gzipped), which
    // `scripts/test.sh` writes before the browser network tests (`tests/web_nn.rs`) embed them
    // with `include_bytes!`: a missing file fails that test's build, it never skips.
    // `MF_CONVERTED_FIXTURES` overrides the default `.work/fixtures-bpk` (git-ignored).
    println!("cargo:rerun-if-env-changed=MF_CONVERTED_FIXTURES");
    let converted = match std::env::var("MF_CONVERTED_FIXTURES") {
        Ok(d) if !d.is_empty() => {
            let p = PathBuf::from(d);
            if p.is_absolute() { p } else { root.join(p) }
        }
        _ => root.join(".work/fixtures-bpk"),
    };
    println!("cargo:rustc-env=MF_CONVERTED_FIXTURES_DIR={}", converted.display());

    // The wasm build embeds the shipped default model when `models/default.mfb` exists.
    println!("cargo::rustc-check-cfg=cfg(mf_default_model)");
    // The folder, not the file: a path that does not exist is always stale to cargo, which would
    // rebuild the crate on every command while no default model ships.
    println!("cargo:rerun-if-changed=models");
    if root.join("models/default.mfb").is_file() {
        println!("cargo:rustc-cfg=mf_default_model");
    }
}
