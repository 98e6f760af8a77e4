//! Back-projection of the `choose`n crop pixels to a camera-frame point cloud (metres).
//!
//! Pixel `choose[i]` of a crop `bbox` is at absolute row `v = rmin + choose[i] / W` and column
//! `u = cmin + choose[i] % W` (W = crop width); `x = (u − cx)·z/fx`, `y = (v − cy)·z/fy`.
//! (The reference names the row map `xmap` and the column map `ymap`: x uses the *column*.)

use super::bbox::BBox;
use super::mask::Mask;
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

/// `mask` without the pixels whose back-projected point (depth in metres, `depth` row-major at the
/// mask's size) lies farther than `radius` from the mask's robust centre, the coordinate-wise
/// median of its valid points (finite depth > 0). Pixels without a valid depth reading stay.
///
/// An object's visible surface points lie within its diameter of each other, so with `radius` =
/// the diameter a mask that is mostly the object loses only what a segmenter labelled elsewhere
/// in the scene (background blobs, another object's pixels a body away), which would otherwise
/// widen the crop and add foreign points to the cloud. With fewer than `min_kept` points left it
/// returns `mask` unchanged (too little to trust a centre).
pub fn depth_gate(mask: &Mask, depth: &[f32], intrinsics: &Intrinsics, radius: f32, min_kept: usize) -> Mask {
    let (w, h) = (mask.width(), mask.height());
    if depth.len() != w * h || !(radius > 0.0) {
        return mask.clone();
    }
    // Each valid pixel's point, computed once.
    let (pixels, points) = frame_points(depth, w, intrinsics, (0..w * h).filter(|&i| mask.data()[i] != 0));
    let min_kept = min_kept.max(1);
    if points.len() < min_kept {
        return mask.clone();
    }
    let Some(centre) = coordinate_median(&points) else {
        return mask.clone();
    };
    let far: Vec<usize> = pixels
        .iter()
        .zip(&points)
        .filter(|(_, p)| (0..3).map(|a| (p[a] - centre[a]) * (p[a] - centre[a])).sum::<f32>() > radius * radius)
        .map(|(&i, _)| i)
        .collect();
    if far.is_empty() || points.len() - far.len() < min_kept {
        return mask.clone();
    }
    let mut data = mask.data().to_vec();
    for i in far {
        data[i] = 0;
    }
    Mask::new(w, h, data).unwrap_or_else(|_| mask.clone())
}

/// The frame pixels of `pixels` (row-major indices into the metric `depth`, `width` wide) that
/// have a reading (finite depth > 0), and their camera-frame points (metres): [`backproject`]
/// over the whole frame. Nothing when the sizes disagree.
pub fn frame_points(depth: &[f32], width: usize, intrinsics: &Intrinsics, pixels: impl IntoIterator<Item = usize>) -> (Vec<usize>, Vec<[f32; 3]>) {
    let height = if width == 0 { 0 } else { depth.len() / width };
    let whole = BBox { rmin: 0, rmax: height as i64, cmin: 0, cmax: width as i64 };
    let valid: Vec<usize> = pixels.into_iter().filter(|&i| depth.get(i).is_some_and(|d| d.is_finite() && *d > 0.0)).collect();
    match backproject(depth, width, intrinsics, &whole, &valid, DepthConvention::Metres) {
        Ok(points) => (valid, points),
        Err(_) => (Vec::new(), Vec::new()),
    }
}

/// The camera-frame point (metres) of frame pixel `i` (row-major, `width` wide) of the metric
/// `depth`, as [`backproject`] computes it; `None` without a reading there.
pub fn pixel_point(depth: &[f32], width: usize, intrinsics: &Intrinsics, i: usize) -> Option<[f32; 3]> {
    let z = *depth.get(i)?;
    if !(z.is_finite() && z > 0.0) || width == 0 {
        return None;
    }
    let (u, v) = ((i % width) as f32, (i / width) as f32);
    let (fx, fy, cx, cy) = (intrinsics.fx as f32, intrinsics.fy as f32, intrinsics.cx as f32, intrinsics.cy as f32);
    Some([(u - cx) * z / fx, (v - cy) * z / fy, z])
}

/// The coordinate-wise median of `points` (the upper one of an even count); `None` for none.
pub fn coordinate_median(points: &[[f32; 3]]) -> Option<[f32; 3]> {
    if points.is_empty() {
        return None;
    }
    let mut centre = [0.0f32; 3];
    let mut values = vec![0.0f32; points.len()];
    for (axis, c) in centre.iter_mut().enumerate() {
        for (v, p) in values.iter_mut().zip(points) {
            *v = p[axis];
        }
        let mid = values.len() / 2;
        *c = *values.select_nth_unstable_by(mid, f32::total_cmp).1;
    }
    Some(centre)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_gate_drops_what_lies_beyond_the_radius() {
        // 10×10 frame, f = 100 px, centre (5, 5). A 4×4 "object" at 1 m (points within 3 cm of each
        // other), a 2×2 blob on a wall 1 m behind it, one pixel with no reading, one NaN.
        let k = Intrinsics::new(100.0, 100.0, 5.0, 5.0).unwrap();
        let (w, h) = (10, 10);
        let mut depth = vec![0.0f32; w * h];
        let mut data = vec![0u8; w * h];
        for r in 3..7 {
            for c in 3..7 {
                depth[r * w + c] = 1.0;
                data[r * w + c] = 255;
            }
        }
        for r in 0..2 {
            for c in 8..10 {
                depth[r * w + c] = 2.0;
                data[r * w + c] = 255;
            }
        }
        data[9 * w] = 255; // no reading: stays
        data[9 * w + 9] = 255;
        depth[9 * w + 9] = f32::NAN; // invalid: stays
        let mask = Mask::new(w, h, data.clone()).unwrap();
        let gated = depth_gate(&mask, &depth, &k, 0.1, 4);
        let mut want = data.clone();
        for r in 0..2 {
            for c in 8..10 {
                want[r * w + c] = 0;
            }
        }
        assert_eq!(gated.data(), &want[..]);
        // A radius that covers the wall keeps everything; too few points left keeps the mask as is.
        assert_eq!(depth_gate(&mask, &depth, &k, 2.0, 4), mask);
        assert_eq!(depth_gate(&mask, &depth, &k, 0.1, 17), mask);
        // Mismatched depth or a non-positive radius: unchanged.
        assert_eq!(depth_gate(&mask, &depth[..50], &k, 0.1, 4), mask);
        assert_eq!(depth_gate(&mask, &depth, &k, f32::NAN, 4), mask);
    }
}
