//! Surface normals of a depth image at SegNet's resolution: the geometric input planes of an
//! RGB-D SegNet (a bundle whose SegNet takes [`RGBN_CHANNELS`] inputs: the three colour planes,
//! then `nx, ny, nz`).
//!
//! Each normal is the cross product of the horizontal and vertical tangents of the back-projected
//! depth, taken between a cell's neighbours one cell apart, in the camera frame (x right, y down,
//! z forward) and turned to face the camera (`n · p < 0`). Across a depth edge the tangent uses
//! the side whose depth is nearer the centre's (one-sided difference), so an object's rim keeps
//! its own normal instead of a blend of it and the background; a cell without a reading, or
//! without a usable neighbour on either side of an axis, gets the zero vector.

use crate::camera::Intrinsics;

/// SegNet input channels of an RGB bundle.
pub const RGB_CHANNELS: usize = 3;
/// SegNet input channels of an RGB + normals bundle.
pub const RGBN_CHANNELS: usize = 6;

/// Largest depth step (metres) between neighbouring cells that a tangent may span, plus
/// [`EDGE_RELATIVE`] of the centre's depth: larger steps are edges between surfaces.
pub const EDGE_ABSOLUTE_M: f32 = 0.01;
/// See [`EDGE_ABSOLUTE_M`].
pub const EDGE_RELATIVE: f32 = 0.02;

/// Normals of metric `depth` (`w × h`, 0 or non-finite = no reading) sampled at the centre pixel
/// of each `factor × factor` block, as three planes (`nx`, `ny`, `nz`) of `pw × ph` cells; cells
/// past the frame's `w / factor × h / factor` blocks (SegNet's padding) are zero. `None` when
/// `depth` is not `w × h` or the padded size is smaller than the blocks.
pub fn normal_planes(depth: &[f32], w: usize, h: usize, k: &Intrinsics, factor: usize, pw: usize, ph: usize) -> Option<Vec<f32>> {
    let f = factor.max(1);
    let (sw, sh) = (w / f, h / f);
    if depth.len() != w * h || pw < sw || ph < sh {
        return None;
    }
    let (fx, fy, cx, cy) = (k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32);
    // Each block's point (camera frame), `None` without a reading.
    let point = |r: usize, c: usize| -> Option<[f32; 3]> {
        let (v, u) = (r * f + f / 2, c * f + f / 2);
        let z = depth[v * w + u];
        (z.is_finite() && z > 0.0).then(|| [(u as f32 - cx) * z / fx, (v as f32 - cy) * z / fy, z])
    };
    let points: Vec<Option<[f32; 3]>> = (0..sh).flat_map(|r| (0..sw).map(move |c| (r, c))).map(|(r, c)| point(r, c)).collect();
    let at = |r: isize, c: isize| -> Option<[f32; 3]> {
        (r >= 0 && c >= 0 && (r as usize) < sh && (c as usize) < sw).then(|| points[r as usize * sw + c as usize]).flatten()
    };
    let plane = pw * ph;
    let mut out = vec![0.0f32; 3 * plane];
    for r in 0..sh {
        for c in 0..sw {
            let Some(p) = points[r * sw + c] else { continue };
            let reach = EDGE_ABSOLUTE_M + EDGE_RELATIVE * p[2];
            let (ri, ci) = (r as isize, c as isize);
            let (Some(tx), Some(ty)) = (tangent(p, at(ri, ci - 1), at(ri, ci + 1), reach), tangent(p, at(ri - 1, ci), at(ri + 1, ci), reach)) else {
                continue;
            };
            let mut n = [tx[1] * ty[2] - tx[2] * ty[1], tx[2] * ty[0] - tx[0] * ty[2], tx[0] * ty[1] - tx[1] * ty[0]];
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            if !(len > 0.0 && len.is_finite()) {
                continue;
            }
            let facing = n[0] * p[0] + n[1] * p[1] + n[2] * p[2];
            let s = if facing > 0.0 { -1.0 / len } else { 1.0 / len };
            n = n.map(|x| x * s);
            for a in 0..3 {
                out[a * plane + r * pw + c] = n[a];
            }
        }
    }
    Some(out)
}

/// The tangent at `p` along one axis from its neighbours before and after it: the central
/// difference when both are within `reach` in depth, else the one-sided difference to the one
/// that is, else `None`.
fn tangent(p: [f32; 3], before: Option<[f32; 3]>, after: Option<[f32; 3]>, reach: f32) -> Option<[f32; 3]> {
    let near = |q: Option<[f32; 3]>| q.filter(|q| (q[2] - p[2]).abs() <= reach);
    let sub = |a: [f32; 3], b: [f32; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    match (near(before), near(after)) {
        (Some(b), Some(a)) => Some(sub(a, b)),
        (None, Some(a)) => Some(sub(a, p)),
        (Some(b), None) => Some(sub(p, b)),
        (None, None) => None,
    }
}

/// Negates the `nx` plane of SegNet input `planes` (`channels` planes of `plane` values each) in
/// place: what mirroring the frame left to right does to its normals (x points the other way).
/// A no-op for RGB input.
pub fn mirror_normal_x(planes: &mut [f32], channels: usize, plane: usize) {
    if channels == RGBN_CHANNELS
        && let Some(nx) = planes.get_mut(RGB_CHANNELS * plane..(RGB_CHANNELS + 1) * plane)
    {
        nx.iter_mut().for_each(|x| *x = -*x);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn k() -> Intrinsics {
        Intrinsics { fx: 572.4, fy: 573.6, cx: 325.3, cy: 242.0 }
    }

    /// Depth of the plane `n · p = d` (camera frame) seen through `k`, 0 where the ray misses it.
    fn plane_depth(n: [f64; 3], d: f64, w: usize, h: usize, k: &Intrinsics) -> Vec<f32> {
        (0..h)
            .flat_map(|v| (0..w).map(move |u| (u, v)))
            .map(|(u, v)| {
                let ray = [(u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy, 1.0];
                let t = d / (n[0] * ray[0] + n[1] * ray[1] + n[2] * ray[2]);
                if t > 0.0 { t as f32 } else { 0.0 }
            })
            .collect()
    }

    fn cell(planes: &[f32], plane: usize, i: usize) -> [f32; 3] {
        [planes[i], planes[plane + i], planes[2 * plane + i]]
    }

    #[test]
    fn a_tilted_plane_gets_its_own_normal_everywhere_facing_the_camera() {
        let (w, h) = (64, 48);
        let n = {
            let v = [0.3f64, -0.2, -1.0];
            let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            v.map(|x| x / l)
        };
        // n · p = -0.8: the plane lies in front of the camera, its normal towards it.
        let depth = plane_depth(n, -0.8, w, h, &k());
        let (pw, ph) = (32, 32);
        let planes = normal_planes(&depth, w, h, &k(), 2, pw, ph).unwrap();
        for r in 0..24 {
            for c in 0..32 {
                let got = cell(&planes, pw * ph, r * pw + c);
                for a in 0..3 {
                    assert!((got[a] as f64 - n[a]).abs() < 1e-3, "cell ({r}, {c}): {got:?} vs {n:?}");
                }
            }
        }
        // The padding rows are zero.
        assert!((24 * pw..32 * pw).all(|i| cell(&planes, pw * ph, i) == [0.0; 3]));
    }

    #[test]
    fn a_box_on_a_far_wall_keeps_its_normal_up_to_its_rim_and_holes_are_zero() {
        let (w, h) = (40, 40);
        // A wall at 1.0 m facing the camera, a box face at 0.6 m in the middle, a hole (no reading).
        let mut depth = vec![1.0f32; w * h];
        for v in 10..30 {
            for u in 10..30 {
                depth[v * w + u] = 0.6;
            }
        }
        depth[2 * w + 2] = 0.0;
        let planes = normal_planes(&depth, w, h, &k(), 1, w, h).unwrap();
        let plane = w * h;
        // Every cell of the box, its rim included, and of the wall faces straight back.
        for v in 0..h {
            for u in 0..w {
                let got = cell(&planes, plane, v * w + u);
                if (v, u) == (2, 2) {
                    assert_eq!(got, [0.0; 3], "no reading, no normal");
                    continue;
                }
                assert!(got[0].abs() < 1e-4 && got[1].abs() < 1e-4 && (got[2] + 1.0).abs() < 1e-4, "({v}, {u}): {got:?}");
            }
        }
    }

    #[test]
    fn mirroring_the_depth_mirrors_the_normals_with_x_negated() {
        let (w, h) = (48, 32);
        let k0 = Intrinsics { fx: 500.0, fy: 500.0, cx: 23.5, cy: 15.5 };
        // A curved surface: a paraboloid bump.
        let depth: Vec<f32> = (0..h)
            .flat_map(|v| (0..w).map(move |u| (u, v)))
            .map(|(u, v)| 0.7 + 0.002 * ((u as f32 - 30.0).powi(2) + (v as f32 - 12.0).powi(2)).sqrt())
            .collect();
        let mirrored: Vec<f32> = depth.chunks(w).flat_map(|row| row.iter().rev().copied()).collect();
        let km = Intrinsics { cx: (w - 1) as f64 - k0.cx, ..k0 };
        let a = normal_planes(&depth, w, h, &k0, 1, w, h).unwrap();
        let plane = w * h;
        // As SegNet's input: three colour planes, then the normals.
        let mut input = vec![0.5f32; 3 * plane];
        input.extend(normal_planes(&mirrored, w, h, &km, 1, w, h).unwrap());
        mirror_normal_x(&mut input, RGBN_CHANNELS, plane);
        assert!(input[..3 * plane].iter().all(|&x| x == 0.5), "colour untouched");
        let b = &input[3 * plane..];
        for v in 0..h {
            for u in 0..w {
                let (p, q) = (cell(&a, plane, v * w + u), cell(b, plane, v * w + (w - 1 - u)));
                for ax in 0..3 {
                    assert!((p[ax] - q[ax]).abs() < 1e-4, "({v}, {u}) axis {ax}: {p:?} vs {q:?}");
                }
            }
        }
        // The bump really turns the normals (the test is not of a flat wall).
        assert!(a.iter().take(plane).any(|x| x.abs() > 0.3));
    }

    #[test]
    fn wrong_sizes_are_refused() {
        assert!(normal_planes(&[1.0; 10], 4, 4, &k(), 1, 4, 4).is_none());
        assert!(normal_planes(&[1.0; 64], 8, 8, &k(), 1, 4, 8).is_none());
        // RGB input has no normals to mirror.
        let mut rgb = vec![1.0f32; 12];
        mirror_normal_x(&mut rgb, RGB_CHANNELS, 4);
        assert!(rgb.iter().all(|&x| x == 1.0));
    }
}
