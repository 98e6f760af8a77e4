//! Back-projection of the `choose`n crop pixels to a camera-frame point cloud (metres).
//!
//! Pixel `choose[i]` of a crop `bbox` is at absolute row `v = rmin + choose[i] / W` and column
//! `u = cmin + choose[i] % W` (W = crop width); `x = (u − cx)·z/fx`, `y = (v − cy)·z/fy`.
//! (The reference names the row map `xmap` and the column map `ymap`: x uses the *column*.)

use super::bbox::BBox;
use crate::camera::Intrinsics;
use crate::error::{Error, Result};

/// How raw depth values become metres, with the exact float path of each reference dataset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DepthConvention {
    /// Depth already in metres (the SDK's frames): `z = d`, all in f32.
    Metres,
    /// LineMOD (millimetres): `z' = d / 1.0`, `x' = (u − cx)·z'/fx`, `y' = (v − cy)·z'/fy` in mm,
    /// then the whole vector ÷ 1000. Every operation f32, left to right, as the reference dataset.
    LineModMillimetres,
    /// YCB-Video: `z = d / factor_depth` and the rest, all in **f32** arithmetic — the fixture's
    /// `ycb_cloud` (what NumPy 1.x computed, and what the released checkpoints were trained on).
    Ycb { factor_depth: f32 },
    /// YCB-Video under NumPy ≥ 2, where `factor_depth` is a float64 scalar: intermediates in f64,
    /// cast to f32 at the end — the fixture's `ycb_cloud_f64path` (≤ 1 ulp from [`Self::Ycb`]).
    YcbF64 { factor_depth: f64 },
}

/// Back-projects `choose` (indices into the row-major crop `bbox`) of a full-frame depth image
/// (`width` columns, raw units of `convention`) to points (metres, camera frame).
pub fn backproject(
    depth: &[f32],
    width: usize,
    intrinsics: &Intrinsics,
    bbox: &BBox,
    choose: &[usize],
    convention: DepthConvention,
) -> Result<Vec<[f32; 3]>> {
    let height = if width == 0 { 0 } else { depth.len() / width };
    if width == 0 || depth.len() != width * height || !bbox.fits(height, width) {
        return Err(Error::InvalidArgument(format!(
            "crop {bbox:?} does not fit a depth image of {} values and width {width}",
            depth.len()
        )));
    }
    let crop_w = bbox.width() as usize;
    let crop_n = crop_w * bbox.height() as usize;
    let (fx, fy, cx, cy) = (intrinsics.fx as f32, intrinsics.fy as f32, intrinsics.cx as f32, intrinsics.cy as f32);
    let mut cloud = Vec::with_capacity(choose.len());
    for &i in choose {
        if i >= crop_n {
            return Err(Error::InvalidArgument(format!("choose index {i} outside the {crop_n}-pixel crop")));
        }
        let v = bbox.rmin as usize + i / crop_w;
        let u = bbox.cmin as usize + i % crop_w;
        let d = depth[v * width + u];
        let (uf, vf) = (u as f32, v as f32);
        let p = match convention {
            DepthConvention::Metres => {
                let z = d;
                [(uf - cx) * z / fx, (vf - cy) * z / fy, z]
            }
            DepthConvention::LineModMillimetres => {
                let z = d / 1.0;
                [(uf - cx) * z / fx / 1000.0, (vf - cy) * z / fy / 1000.0, z / 1000.0]
            }
            DepthConvention::Ycb { factor_depth } => {
                let z = d / factor_depth;
                [(uf - cx) * z / fx, (vf - cy) * z / fy, z]
            }
            DepthConvention::YcbF64 { factor_depth } => {
                let z = d as f64 / factor_depth;
                let x = (uf - cx) as f64 * z / fx as f64;
                let y = (vf - cy) as f64 * z / fy as f64;
                [x as f32, y as f32, z as f32]
            }
        };
        cloud.push(p);
    }
    Ok(cloud)
}
