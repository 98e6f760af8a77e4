//! Completing a segmentation mask through depth: the support plane, and the pixels that continue
//! a mask's surface off that plane.
//!
//! A small segmenter labels part of an object as background (a pale object on a light table), so
//! its mask, crop and cloud hold a fraction of the object. The object's own surface continues in
//! depth from the labelled part, while the table it stands on is one plane: the unlabelled pixels
//! off that plane that touch the mask in the image and in depth, near enough to it for the
//! object's size, are most likely the rest of it ([`grow_mask`]).

use super::blobs::{continuous, neighbours8};
use super::cloud::{coordinate_median, frame_points, pixel_point};
use super::crop::SplitMix64;
use crate::camera::Intrinsics;

/// A plane `n · p + d = 0` (unit normal `n`, metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    pub normal: [f32; 3],
    pub offset: f32,
}

impl Plane {
    /// Through three points; `None` when they are (nearly) collinear.
    fn through(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> Option<Self> {
        let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let n = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
        let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        if !(len > 1e-9) {
            return None;
        }
        let normal = n.map(|x| x / len);
        Some(Self { normal, offset: -(normal[0] * a[0] + normal[1] * a[1] + normal[2] * a[2]) })
    }

    /// Signed distance of `p` (metres).
    pub fn distance(&self, p: [f32; 3]) -> f32 {
        self.normal[0] * p[0] + self.normal[1] * p[1] + self.normal[2] * p[2] + self.offset
    }
}

/// Points within this distance (metres) of a plane support it.
pub const PLANE_INLIER_M: f32 = 0.006;
/// The dominant plane must hold at least this share of the frame's depth readings.
pub const PLANE_MIN_SHARE: f64 = 0.15;
/// Plane hypotheses tried.
const PLANE_TRIALS: usize = 150;
/// Readings used for the search (an even subsample of the frame's).
const PLANE_SAMPLE: usize = 4000;

/// The plane that most of the frame's depth readings lie on (RANSAC over an even subsample,
/// seeded: the same frame gives the same plane), if one holds [`PLANE_MIN_SHARE`] of them
/// within [`PLANE_INLIER_M`]. `depth` in metres, row-major, `width` wide; 0 = no reading.
pub fn support_plane(depth: &[f32], width: usize, k: &Intrinsics, seed: u64) -> Option<Plane> {
    let n = depth.len();
    let stride = (n / PLANE_SAMPLE.max(1)).max(1);
    let (_, points) = frame_points(depth, width, k, (0..n).step_by(stride));
    if points.len() < 3 {
        return None;
    }
    let mut rng = SplitMix64::new(seed ^ 0x51AB_u64.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let pick = |rng: &mut SplitMix64| points[(rng.next_u64() % points.len() as u64) as usize];
    let mut best: Option<(usize, Plane)> = None;
    for _ in 0..PLANE_TRIALS {
        let Some(plane) = Plane::through(pick(&mut rng), pick(&mut rng), pick(&mut rng)) else {
            continue;
        };
        let inliers = points.iter().filter(|&&p| plane.distance(p).abs() <= PLANE_INLIER_M).count();
        if best.is_none_or(|(b, _)| inliers > b) {
            best = Some((inliers, plane));
        }
    }
    let (inliers, plane) = best?;
    (inliers as f64 >= PLANE_MIN_SHARE * points.len() as f64).then_some(plane)
}

/// The pixels that continue `mask` (row-major `width × height`, nonzero = inside) through depth:
/// 8-connected from it over `free` pixels whose readings are continuous with their neighbour's
/// ([`super::blobs::DEPTH_STEP_M`]), whose 3-D points lie off `plane` by more than
/// [`PLANE_INLIER_M`] (on its camera side) and within `radius` (metres) of the mask's
/// coordinate-wise median point. Pixels without a reading are never added. Row-major indices,
/// ascending; nothing when the sizes disagree or the mask has no reading.
pub fn grow_mask(mask: &[u8], free: &[bool], depth: &[f32], width: usize, k: &Intrinsics, plane: Option<&Plane>, radius: f32) -> Vec<usize> {
    let n = mask.len();
    if width == 0 || n % width != 0 || free.len() != n || depth.len() != n || !(radius > 0.0) {
        return Vec::new();
    }
    let height = n / width;
    let (_, inside) = frame_points(depth, width, k, (0..n).filter(|&i| mask[i] != 0));
    let Some(centre) = coordinate_median(&inside) else {
        return Vec::new();
    };
    // The camera's side of the plane: objects stand between it and the camera.
    let camera_side = plane.map(|p| p.offset.signum());
    let admissible = |i: usize| -> bool {
        if !free[i] {
            return false;
        }
        let Some(p) = pixel_point(depth, width, k, i) else {
            return false;
        };
        if let (Some(plane), Some(side)) = (plane, camera_side) {
            let s = plane.distance(p);
            if s.abs() <= PLANE_INLIER_M || s.signum() != side {
                return false;
            }
        }
        (0..3).map(|a| (p[a] - centre[a]).powi(2)).sum::<f32>() <= radius * radius
    };
    let mut state = vec![0u8; n]; // 0 unseen, 1 rejected, 2 added
    let mut stack: Vec<usize> = (0..n).filter(|&i| mask[i] != 0).collect();
    let mut added = Vec::new();
    while let Some(i) = stack.pop() {
        // Continuity needs both readings here: the mask's own holes do not join.
        let di = depth[i];
        if !(di.is_finite() && di > 0.0) {
            continue;
        }
        for j in neighbours8(i, width, height) {
            if state[j] != 0 || mask[j] != 0 || !continuous(di, depth[j]) {
                continue;
            }
            if admissible(j) {
                state[j] = 2;
                added.push(j);
                stack.push(j);
            } else {
                state[j] = 1;
            }
        }
    }
    added.sort_unstable();
    added
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: usize = 40;
    const H: usize = 30;

    fn camera() -> Intrinsics {
        Intrinsics::new(100.0, 100.0, 20.0, 15.0).unwrap()
    }

    /// A table facing the camera at 1 m; on it a wedge (columns 10–29, rows 5–24) that rises
    /// 5 mm per column from the table (column 10 at 0.995 m) to a flat top at 0.95 m (columns
    /// 19–29), and a block (columns 33–37) standing 5 cm proud of the table, a depth step away.
    fn scene() -> Vec<f32> {
        let mut depth = vec![1.0f32; W * H];
        for r in 5..25 {
            for c in 10..30 {
                depth[r * W + c] = (1.0 - 0.005 * (c as f32 - 9.0)).max(0.95);
            }
            for c in 33..38 {
                depth[r * W + c] = 0.95;
            }
        }
        depth
    }

    fn pixels(rows: std::ops::Range<usize>, cols: std::ops::Range<usize>) -> Vec<usize> {
        let mut out: Vec<usize> = rows.flat_map(|r| cols.clone().map(move |c| r * W + c)).collect();
        out.sort_unstable();
        out
    }

    #[test]
    fn the_support_plane_is_the_table_and_noise_has_none() {
        let k = camera();
        let plane = support_plane(&scene(), W, &k, 1).expect("the table holds most readings");
        // z = 1: normal ±(0, 0, 1), the camera 1 m from it.
        assert!(plane.normal[2].abs() > 0.999, "{plane:?}");
        assert!((plane.distance([0.0, 0.0, 0.0]).abs() - 1.0).abs() < 1e-3, "{plane:?}");
        assert!(plane.distance([0.1, -0.05, 1.0]).abs() < 1e-3);
        // Readings scattered over 1.5 m of depth: no plane holds 15 % of them.
        let mut rng = SplitMix64::new(9);
        let noise: Vec<f32> = (0..W * H).map(|_| 0.5 + 1.5 * rng.next_f64() as f32).collect();
        assert_eq!(support_plane(&noise, W, &k, 1), None);
        assert_eq!(support_plane(&vec![0.0; W * H], W, &k, 1), None);
        // Deterministic for a seed.
        assert_eq!(support_plane(&scene(), W, &k, 1), Some(plane));
    }

    #[test]
    fn a_mask_grows_over_its_own_surface_down_to_the_table_and_no_further() {
        let k = camera();
        let depth = scene();
        let plane = support_plane(&depth, W, &k, 1).unwrap();
        // The mask holds the wedge's top, columns 22–29.
        let mut mask = vec![0u8; W * H];
        for i in pixels(5..25, 22..30) {
            mask[i] = 255;
        }
        let free = vec![true; W * H];
        let added = grow_mask(&mask, &free, &depth, W, &k, Some(&plane), 1.0);
        // The rest of the wedge off the table (column 10 lies within 6 mm of it): columns 11–21.
        assert_eq!(added, pixels(5..25, 11..22));
        // Without the plane the table continues the ramp, and the growth runs over it (but not
        // up the block's step).
        let spilled = grow_mask(&mask, &free, &depth, W, &k, None, 1.0);
        assert!(spilled.len() > added.len() + 400, "{}", spilled.len());
        assert!(spilled.iter().all(|&i| !(33..38).contains(&(i % W)) || depth[i] == 1.0));
        // Pixels claimed elsewhere stay out, and so does whatever lies behind them.
        let mut blocked = free.clone();
        for i in pixels(5..25, 18..19) {
            blocked[i] = false;
        }
        assert_eq!(grow_mask(&mask, &blocked, &depth, W, &k, Some(&plane), 1.0), pixels(5..25, 19..22));
        // The radius bounds the growth around the mask's median point (column 26 at 0.95 m:
        // 1 cm is 1.05 columns at this depth), so it adds less, all near the mask.
        let near = grow_mask(&mask, &free, &depth, W, &k, Some(&plane), 0.05);
        assert!(!near.is_empty() && near.len() < added.len() && near.iter().all(|i| added.contains(i)), "{near:?}");
        // Missing readings are never added; mismatched buffers give nothing.
        let mut holes = depth.clone();
        for i in pixels(5..25, 15..16) {
            holes[i] = 0.0;
        }
        assert_eq!(grow_mask(&mask, &free, &holes, W, &k, Some(&plane), 1.0), pixels(5..25, 16..22));
        assert!(grow_mask(&mask, &free[1..], &depth, W, &k, Some(&plane), 1.0).is_empty());
        assert!(grow_mask(&vec![0u8; W * H], &free, &depth, W, &k, Some(&plane), 1.0).is_empty());
    }
}
