//! The fuzz targets' entry points (`fuzz/checks.rs`, also replayed by the main crate's tests).
#[path = "../checks.rs"]
pub mod checks;
