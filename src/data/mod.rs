//! Training and evaluation data (native only): readers for the dataset layouts the paper uses and
//! a synthetic scene renderer that writes the same layout.
//!
//! - [`bop`]: BOP scenes (`scene_camera.json`, `scene_gt.json`, `scene_gt_info.json`, `rgb/`,
//!   `depth/`, `mask_visib/`), including the `label/` variant of `../shared/data/lmo-dev`.
//! - [`models`]: object models (`obj_NNNNNN.ply` in mm) and `models_info.json`.
//! - [`linemod`]: LineMOD as preprocessed for DenseFusion / MaskedFusion (`data/NN/…`, `gt.yml`).
//! - [`ycb`]: YCB-Video frames (`-color/-depth/-label.png`, `-meta.mat`), via [`mat5`].
//! - [`render`]: the seeded CPU renderer of BOP-format training scenes.
//! - [`surface`]: exact point-to-mesh distances, the check that rendered or read depth lies on
//!   the posed model.
//!
//! Units: metres everywhere in these types; millimetres only in the files, converted on read and
//! on write.

pub mod bop;
pub mod linemod;
pub mod mat5;
pub mod models;
pub mod progress;
pub mod render;
pub mod rng;
pub mod surface;
pub mod ycb;
mod yaml;

pub use bop::{BopBox, BopScene, Sample, SampleObject};
pub use models::{ModelInfo, ObjectModel};

use crate::error::{Error, Result};
use std::path::Path;

/// File bytes, with the path in the error.
pub(crate) fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| Error::Io(format!("{}: {e}", path.display())))
}

/// File text, with the path in the error.
pub(crate) fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| Error::Io(format!("{}: {e}", path.display())))
}

/// Parses JSON, naming the file in the error.
pub(crate) fn parse_json<T: serde::de::DeserializeOwned>(text: &str, what: &Path) -> Result<T> {
    serde_json::from_str(text).map_err(|e| Error::InvalidArgument(format!("{}: {e}", what.display())))
}

/// A row-major 3×3 rotation and a translation in **millimetres** (the BOP/LineMOD file form)
/// as a [`Pose`](crate::Pose) in metres.
pub(crate) fn pose_from_mm(r: &[f64], t_mm: &[f64]) -> Result<crate::Pose> {
    if r.len() != 9 || t_mm.len() != 3 {
        return Err(Error::InvalidPose(format!("need 9 rotation and 3 translation values, got {} and {}", r.len(), t_mm.len())));
    }
    crate::Pose::from_rotation(
        [[r[0], r[1], r[2]], [r[3], r[4], r[5]], [r[6], r[7], r[8]]],
        [t_mm[0] / 1000.0, t_mm[1] / 1000.0, t_mm[2] / 1000.0],
    )
}
