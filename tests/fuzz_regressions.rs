//! Replays, on the stable toolchain and in every test run, the inputs that once made a fuzz
//! target (`scripts/fuzz.sh`) fail: `tests/data/fuzz/<target>/*`, each through the same entry
//! point the fuzzer calls (`fuzz/checks.rs`). Each must now return without panicking.
#![cfg(not(target_arch = "wasm32"))]

#[path = "../fuzz/checks.rs"]
mod checks;

use std::path::PathBuf;

#[test]
fn fuzz_regressions_pass() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/fuzz");
    let mut replayed = 0;
    for (name, check) in checks::TARGETS {
        let dir = root.join(name);
        let Ok(entries) = std::fs::read_dir(&dir) else { continue };
        let mut files: Vec<PathBuf> = entries.flatten().map(|e| e.path()).filter(|p| p.is_file()).collect();
        files.sort();
        for f in files {
            let data = std::fs::read(&f).unwrap();
            let r = std::panic::catch_unwind(|| check(&data));
            assert!(r.is_ok(), "{name}: {} panics again", f.display());
            replayed += 1;
        }
    }
    // Every target also gets the degenerate inputs (empty, one byte, all-ones) here.
    for (name, check) in checks::TARGETS {
        for data in [&[][..], &[0u8][..], &[0xff; 64][..]] {
            assert!(std::panic::catch_unwind(|| check(data)).is_ok(), "{name}: degenerate input {data:?} panics");
        }
    }
    println!("{replayed} recorded fuzz inputs replayed");
}
