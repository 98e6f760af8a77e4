//! The depth-sensor and camera models applied to the clean render: what a Kinect-class RGB-D
//! camera does to depth (noise growing with distance, holes at discontinuities and on grazing
//! surfaces, random dropouts) and mild RGB blur and noise.

use crate::data::rng::Rng;

/// Depth-noise parameters (metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthNoise {
    /// Standard deviation at 1 m; it grows with z² (structured-light and stereo sensors).
    pub sigma_at_1m: f64,
    /// Probability of losing a pixel on the far side of a depth discontinuity (the projector's
    /// shadow), and on the near side.
    pub edge_drop_far: f64,
    pub edge_drop_near: f64,
    /// Below this |cos(normal, ray)| every reading is lost; up to twice it, some are.
    pub grazing_cos: f64,
    /// Random holes per image (at most) and isolated lost pixels (probability).
    pub max_blobs: usize,
    pub salt: f64,
}

impl Default for DepthNoise {
    fn default() -> Self {
        Self { sigma_at_1m: 0.0015, edge_drop_far: 0.85, edge_drop_near: 0.25, grazing_cos: 0.12, max_blobs: 4, salt: 0.002 }
    }
}

/// Applies the sensor model to `clean` (metres, 0 = nothing). `cos` is |cos| between surface
/// normal and viewing ray per pixel.
pub fn noisy_depth(clean: &[f32], cos: &[f32], width: usize, height: usize, p: &DepthNoise, rng: &mut Rng) -> Vec<f32> {
    let mut out = clean.to_vec();
    let tau = |z: f32| 0.01 + 0.03 * z;
    for y in 0..height {
        for x in 0..width {
            let i = y * width + x;
            let z = clean[i];
            if z <= 0.0 {
                continue;
            }
            let (mut far_side, mut near_side) = (false, false);
            let mut check = |j: usize| {
                let n = clean[j];
                if n <= 0.0 || n < z - tau(z) {
                    far_side = true;
                } else if n > z + tau(z) {
                    near_side = true;
                }
            };
            if x > 0 {
                check(i - 1);
            }
            if x + 1 < width {
                check(i + 1);
            }
            if y > 0 {
                check(i - width);
            }
            if y + 1 < height {
                check(i + width);
            }
            let c = cos[i] as f64;
            let grazing = if c < p.grazing_cos {
                1.0
            } else if c < 2.0 * p.grazing_cos {
                (2.0 * p.grazing_cos - c) / p.grazing_cos
            } else {
                0.0
            };
            let drop = (far_side && rng.chance(p.edge_drop_far))
                || (near_side && rng.chance(p.edge_drop_near))
                || (grazing > 0.0 && rng.chance(grazing))
                || rng.chance(p.salt);
            out[i] = if drop { 0.0 } else { z + (p.sigma_at_1m * (z as f64).powi(2)) as f32 * rng.fast_normal() };
            if out[i] < 0.0 {
                out[i] = 0.0;
            }
        }
    }
    for _ in 0..rng.int(0, p.max_blobs) {
        let (cx, cy) = (rng.range(0.0, width as f64), rng.range(0.0, height as f64));
        let (rx, ry) = (rng.range(2.0, 14.0), rng.range(2.0, 14.0));
        let (x0, x1) = ((cx - rx).max(0.0) as usize, ((cx + rx) as usize).min(width - 1));
        let (y0, y1) = ((cy - ry).max(0.0) as usize, ((cy + ry) as usize).min(height - 1));
        for y in y0..=y1 {
            for x in x0..=x1 {
                if ((x as f64 - cx) / rx).powi(2) + ((y as f64 - cy) / ry).powi(2) <= 1.0 {
                    out[y * width + x] = 0.0;
                }
            }
        }
    }
    out
}

/// Optional camera effects on 8-bit RGB: a 3×3 binomial blur (defocus, motion) with
/// probability `blur_p`, then Gaussian noise of up to `max_sigma` grey levels.
pub fn augment_rgb(rgb: &mut [u8], width: usize, height: usize, blur_p: f64, max_sigma: f64, rng: &mut Rng) {
    if rng.chance(blur_p) {
        let src = rgb.to_vec();
        let at = |x: usize, y: usize, c: usize| src[(y * width + x) * 3 + c] as u32;
        for y in 0..height {
            for x in 0..width {
                let (xm, xp) = (x.saturating_sub(1), (x + 1).min(width - 1));
                let (ym, yp) = (y.saturating_sub(1), (y + 1).min(height - 1));
                for c in 0..3 {
                    let row = |yy| at(xm, yy, c) + 2 * at(x, yy, c) + at(xp, yy, c);
                    let s = row(ym) + 2 * row(y) + row(yp);
                    rgb[(y * width + x) * 3 + c] = ((s + 8) / 16) as u8;
                }
            }
        }
    }
    let sigma = rng.range(0.0, max_sigma) as f32;
    if sigma > 0.0 {
        for v in rgb.iter_mut() {
            *v = (*v as f32 + sigma * rng.fast_normal()).round().clamp(0.0, 255.0) as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_grows_with_distance_and_edges_lose_readings() {
        let (w, h) = (64, 64);
        let mut clean = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                clean[y * w + x] = if x < 32 { 0.5 } else { 2.0 };
            }
        }
        let cos = vec![1.0; w * h];
        let p = DepthNoise { max_blobs: 0, salt: 0.0, ..DepthNoise::default() };
        let d = noisy_depth(&clean, &cos, w, h, &p, &mut Rng::new(1));
        let stats = |x0: usize, x1: usize| {
            let v: Vec<f64> =
                (0..h).flat_map(|y| (x0..x1).map(move |x| (y, x))).map(|(y, x)| (d[y * w + x] - clean[y * w + x]) as f64).collect();
            (v.iter().map(|e| e * e).sum::<f64>() / v.len() as f64).sqrt()
        };
        let (near, far) = (stats(0, 28), stats(36, 64));
        assert!((near / (0.0015 * 0.25) - 1.0).abs() < 0.15, "{near}");
        assert!((far / (0.0015 * 4.0) - 1.0).abs() < 0.15, "{far}");
        // Column 32 is the far side of the step: mostly lost; column 31 the near side: some.
        let lost = |x: usize| (0..h).filter(|y| d[y * w + x] == 0.0).count();
        assert!(lost(32) > h / 2 && lost(31) < h / 2 && lost(10) == 0, "{} {}", lost(32), lost(31));
        // Grazing surfaces lose everything.
        let d = noisy_depth(&clean, &vec![0.05; w * h], w, h, &p, &mut Rng::new(2));
        assert!(d.iter().all(|&z| z == 0.0));
    }
}
