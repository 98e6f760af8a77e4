//! Depth-connected blobs of a segmentation: the pieces of the frame that can be one object.
//!
//! A small segmenter often splits one object between classes that look alike (a white egg box
//! labelled part egg box, part glue bottle, part can). Each class's mask then holds a fragment,
//! and the fragment's crop and cloud are a fraction of the object. The labelled pixels that touch
//! in the image *and* in depth are one surface; when that surface is no larger than an object it
//! is one object, and can be given one class ([`crate::pipeline::SegNetSegmenter::blobs`]).

use super::cloud::{coordinate_median, frame_points};
use crate::camera::Intrinsics;

/// Two neighbouring depth readings (metres) belong to one surface when they differ by at most
/// this much, or this share of the nearer one, whichever is more.
pub const DEPTH_STEP_M: f32 = 0.01;
pub const DEPTH_STEP_SHARE: f32 = 0.03;

fn valid(d: f32) -> bool {
    d.is_finite() && d > 0.0
}

/// Whether neighbouring readings `a` and `b` are one surface (a missing reading joins anything:
/// the labels alone decide there).
pub(crate) fn continuous(a: f32, b: f32) -> bool {
    if !valid(a) || !valid(b) {
        return true;
    }
    (a - b).abs() <= DEPTH_STEP_M.max(DEPTH_STEP_SHARE * a.min(b))
}

/// The 8-connected neighbours of pixel `i` of a row-major `width × height` image, in row-major
/// order.
pub(crate) fn neighbours8(i: usize, width: usize, height: usize) -> impl Iterator<Item = usize> {
    let (r, c) = ((i / width) as i64, (i % width) as i64);
    (-1..=1i64).flat_map(move |dr| (-1..=1i64).map(move |dc| (r + dr, c + dc))).filter_map(move |(rr, cc)| {
        let inside = rr >= 0 && cc >= 0 && rr < height as i64 && cc < width as i64 && (rr, cc) != (r, c);
        inside.then(|| rr as usize * width + cc as usize)
    })
}

/// The 8-connected components of the `foreground` pixels (row-major `width × height`), two
/// neighbours joined only where their `depth` (metres; 0 or non-finite = no reading) is
/// continuous ([`DEPTH_STEP_M`], [`DEPTH_STEP_SHARE`]). Each component lists its pixel indices
/// in row-major order; components come in the order of their first pixel. Buffers of the wrong
/// length give no component.
pub fn depth_blobs(foreground: &[bool], depth: &[f32], width: usize, height: usize) -> Vec<Vec<usize>> {
    let n = width * height;
    if foreground.len() != n || depth.len() != n {
        return Vec::new();
    }
    let mut seen = vec![false; n];
    let mut blobs = Vec::new();
    let mut stack = Vec::new();
    for start in 0..n {
        if !foreground[start] || seen[start] {
            continue;
        }
        seen[start] = true;
        stack.push(start);
        let mut blob = Vec::new();
        while let Some(i) = stack.pop() {
            blob.push(i);
            for j in neighbours8(i, width, height) {
                if foreground[j] && !seen[j] && continuous(depth[i], depth[j]) {
                    seen[j] = true;
                    stack.push(j);
                }
            }
        }
        blob.sort_unstable();
        blobs.push(blob);
    }
    blobs
}

/// The size of the surface that `pixels` (row-major indices into `depth`, `width` wide) see:
/// twice the 90th percentile of the distances of their 3-D points from the coordinate-wise
/// median (metres; a robust diameter). `None` with fewer than `min_points` valid readings.
pub fn blob_extent(pixels: &[usize], depth: &[f32], width: usize, k: &Intrinsics, min_points: usize) -> Option<f32> {
    let (_, points) = frame_points(depth, width, k, pixels.iter().copied());
    if points.len() < min_points.max(1) {
        return None;
    }
    let centre = coordinate_median(&points)?;
    let mut distances: Vec<f32> = points.iter().map(|p| (0..3).map(|a| (p[a] - centre[a]).powi(2)).sum::<f32>().sqrt()).collect();
    let k90 = (distances.len() * 9 / 10).min(distances.len() - 1);
    Some(2.0 * *distances.select_nth_unstable_by(k90, f32::total_cmp).1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blobs_join_touching_pixels_on_one_surface_only() {
        // 6×3: columns 0–1 at 1.00 m, columns 2–3 at 1.005 m (one surface), columns 4–5 at 1.20 m
        // (a step), the middle row's column 4 without a reading.
        let (w, h) = (6, 3);
        let mut depth = vec![0.0f32; w * h];
        for r in 0..h {
            for c in 0..w {
                depth[r * w + c] = [1.0, 1.0, 1.005, 1.005, 1.2, 1.2][c];
            }
        }
        let fg = vec![true; w * h];
        let blobs = depth_blobs(&fg, &depth, w, h);
        assert_eq!(blobs.len(), 2, "{blobs:?}");
        assert_eq!(blobs[0], vec![0, 1, 2, 3, 6, 7, 8, 9, 12, 13, 14, 15]);
        assert_eq!(blobs[1], vec![4, 5, 10, 11, 16, 17]);
        // A missing reading joins across the step.
        depth[w + 4] = 0.0;
        assert_eq!(depth_blobs(&fg, &depth, w, h).len(), 1);
        // Background pixels separate; a diagonal touch is a join (8-connectivity).
        let fg: Vec<bool> = (0..w * h).map(|i| [0, 7, 14, 5].contains(&i)).collect();
        let flat = vec![1.0f32; w * h];
        assert_eq!(depth_blobs(&fg, &flat, w, h), vec![vec![0, 7, 14], vec![5]]);
        assert!(depth_blobs(&fg, &flat[1..], w, h).is_empty(), "a short depth buffer gives nothing");
    }

    #[test]
    fn extent_is_the_robust_diameter_of_the_seen_points() {
        // A fronto-parallel 101×1 line at 1 m with f = 1000: the points span 0.1 m, symmetric
        // about the median; 90 % of them lie within 0.045 m of it.
        let k = Intrinsics::new(1000.0, 1000.0, 50.0, 0.0).unwrap();
        let w = 101;
        let depth = vec![1.0f32; w];
        let pixels: Vec<usize> = (0..w).collect();
        let e = blob_extent(&pixels, &depth, w, &k, 10).unwrap();
        assert!((e - 0.09).abs() < 0.0021, "{e}");
        // A far outlier among them barely moves it; too few valid readings give none.
        let mut with_outlier = depth.clone();
        with_outlier[0] = 5.0;
        assert!((blob_extent(&pixels, &with_outlier, w, &k, 10).unwrap() - e).abs() < 0.003);
        assert_eq!(blob_extent(&pixels[..5], &depth, w, &k, 10), None);
        let holes = vec![0.0f32; w];
        assert_eq!(blob_extent(&pixels, &holes, w, &k, 1), None);
    }
}
