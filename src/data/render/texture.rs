//! Procedural and image textures for the backgrounds and the ground plane. Randomised per image
//! so that a network trained on the renders cannot key on one background.

use super::raster::floor_i64;
use crate::data::rng::Rng;
use crate::frame::RgbImage;
use std::sync::Arc;

/// Lattice hash in [0, 1): integer coordinates and a seed through SplitMix64's finaliser.
fn lattice(ix: i64, iy: i64, seed: u64) -> f32 {
    let mut z = (ix as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (iy as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F) ^ seed;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32
}

/// Smoothly interpolated value noise in [0, 1).
fn value_noise(x: f64, y: f64, seed: u64) -> f32 {
    let (ix, iy) = (floor_i64(x), floor_i64(y));
    let (tx, ty) = ((x - ix as f64) as f32, (y - iy as f64) as f32);
    // Quintic fade: continuous second derivative, no grid artefacts in shading.
    let fade = |t: f32| t * t * t * (t * (t * 6.0 - 15.0) + 10.0);
    let (sx, sy) = (fade(tx), fade(ty));
    let a = lattice(ix, iy, seed);
    let b = lattice(ix + 1, iy, seed);
    let c = lattice(ix, iy + 1, seed);
    let d = lattice(ix + 1, iy + 1, seed);
    let top = a + (b - a) * sx;
    let bottom = c + (d - c) * sx;
    top + (bottom - top) * sy
}

/// Fractal (fBm) value noise in [0, 1).
fn fbm(x: f64, y: f64, octaves: u32, seed: u64) -> f32 {
    let (mut sum, mut amp, mut norm, mut f) = (0.0, 1.0, 0.0, 1.0);
    for o in 0..octaves {
        sum += amp * value_noise(x * f, y * f, seed.wrapping_add(o as u64 * 0x632B_E59B_D9B4_E019));
        norm += amp;
        amp *= 0.5;
        f *= 2.03;
    }
    sum / norm
}

fn mix3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
}

/// A random colour, biased towards the muted tones of real rooms and tables.
pub fn random_colour(rng: &mut Rng) -> [f32; 3] {
    let base = rng.range(0.1, 0.9) as f32;
    let sat = rng.range(0.0, 0.6) as f32;
    [0, 1, 2].map(|_| (base * (1.0 - sat) + sat * rng.f64() as f32).clamp(0.0, 1.0))
}

/// What a texture shows at 2D coordinates (pixels for backgrounds, metres on the plane).
#[derive(Debug, Clone)]
pub enum Texture {
    Noise { c0: [f32; 3], c1: [f32; 3], scale: f64, octaves: u32, seed: u64 },
    Gradient { c0: [f32; 3], c1: [f32; 3], dir: [f64; 2], length: f64 },
    Checker { c0: [f32; 3], c1: [f32; 3], size: f64, angle: f64, grain: f32, seed: u64 },
    /// Wood-like bands: stripes whose phase is warped by noise.
    Stripes { c0: [f32; 3], c1: [f32; 3], period: f64, angle: f64, warp: f64, seed: u64 },
    /// An image tiled with mirroring; `scale` = texture units per image pixel.
    Image { image: Arc<RgbImage>, scale: f64, offset: [f64; 2], angle: f64 },
}

impl Texture {
    /// A random procedural texture for coordinates whose natural unit is `unit` (pixels: ~1,
    /// metres: ~0.002): feature sizes are drawn relative to it.
    pub fn random_procedural(rng: &mut Rng, unit: f64) -> Texture {
        let c0 = random_colour(rng);
        let c1 = random_colour(rng);
        let seed = rng.next_u64();
        match rng.int(0, 3) {
            0 => Texture::Noise { c0, c1, scale: unit * rng.range(8.0, 120.0), octaves: rng.int(2, 5) as u32, seed },
            1 => {
                let a = rng.range(0.0, std::f64::consts::TAU);
                Texture::Gradient { c0, c1, dir: [a.cos(), a.sin()], length: unit * rng.range(200.0, 900.0) }
            }
            2 => Texture::Checker {
                c0,
                c1,
                size: unit * rng.range(10.0, 80.0),
                angle: rng.range(0.0, std::f64::consts::PI),
                grain: rng.range(0.0, 0.15) as f32,
                seed,
            },
            _ => Texture::Stripes {
                c0,
                c1,
                period: unit * rng.range(4.0, 40.0),
                angle: rng.range(0.0, std::f64::consts::PI),
                warp: rng.range(0.0, 3.0),
                seed,
            },
        }
    }

    /// Colour (linear RGB in [0, 1]) at (x, y).
    pub fn sample(&self, x: f64, y: f64) -> [f32; 3] {
        match self {
            Texture::Noise { c0, c1, scale, octaves, seed } => mix3(*c0, *c1, fbm(x / scale, y / scale, *octaves, *seed)),
            Texture::Gradient { c0, c1, dir, length } => {
                let t = ((x * dir[0] + y * dir[1]) / length).rem_euclid(2.0);
                let t = if t > 1.0 { 2.0 - t } else { t };
                mix3(*c0, *c1, t as f32)
            }
            Texture::Checker { c0, c1, size, angle, grain, seed } => {
                let (s, c) = angle.sin_cos();
                let (u, v) = ((c * x + s * y) / size, (-s * x + c * y) / size);
                let odd = (floor_i64(u) + floor_i64(v)).rem_euclid(2) == 1;
                let base = if odd { *c1 } else { *c0 };
                let g = 1.0 + grain * (2.0 * value_noise(u * 9.0, v * 9.0, *seed) - 1.0);
                base.map(|ch| (ch * g).clamp(0.0, 1.0))
            }
            Texture::Stripes { c0, c1, period, angle, warp, seed } => {
                let (s, c) = angle.sin_cos();
                let (u, v) = ((c * x + s * y) / period, (-s * x + c * y) / period);
                let phase = u + warp * fbm(u * 0.3, v * 0.05, 3, *seed) as f64;
                let t = 0.5 + 0.5 * (phase * std::f64::consts::TAU).sin();
                mix3(*c0, *c1, t as f32)
            }
            Texture::Image { image, scale, offset, angle } => {
                let (s, c) = angle.sin_cos();
                let u = (c * x + s * y) / scale + offset[0];
                let v = (-s * x + c * y) / scale + offset[1];
                sample_mirrored(image, u, v)
            }
        }
    }
}

/// Bilinear sample with mirrored tiling (no seams), pixel centres at integers.
fn sample_mirrored(img: &RgbImage, u: f64, v: f64) -> [f32; 3] {
    let (w, h) = (img.width as i64, img.height as i64);
    let mirror = |i: i64, n: i64| {
        let p = i.rem_euclid(2 * n);
        if p < n { p } else { 2 * n - 1 - p }
    };
    let (x0, y0) = (floor_i64(u), floor_i64(v));
    let (tu, tv) = ((u - x0 as f64) as f32, (v - y0 as f64) as f32);
    let px = |x: i64, y: i64| {
        let i = (mirror(y, h) * w + mirror(x, w)) as usize * 3;
        [img.data[i] as f32, img.data[i + 1] as f32, img.data[i + 2] as f32]
    };
    let top = mix3(px(x0, y0), px(x0 + 1, y0), tu);
    let bottom = mix3(px(x0, y0 + 1), px(x0 + 1, y0 + 1), tu);
    mix3(top, bottom, tv).map(|c| c / 255.0)
}

/// A background that covers a `width × height` image from a photo: scaled to cover, random crop,
/// optional mirror.
pub fn image_background(rng: &mut Rng, image: Arc<RgbImage>, width: usize, height: usize) -> Texture {
    let cover = (image.width as f64 / width as f64).min(image.height as f64 / height as f64);
    let scale = 1.0 / (cover * rng.range(0.5, 1.0)).max(1e-6); // output pixels per image pixel
    let max_u = (image.width as f64 - width as f64 / scale).max(0.0);
    let max_v = (image.height as f64 - height as f64 / scale).max(0.0);
    Texture::Image { image, scale, offset: [rng.range(0.0, max_u + 1e-9), rng.range(0.0, max_v + 1e-9)], angle: 0.0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn textures_are_in_range_and_deterministic() {
        let mut rng = Rng::new(1);
        for _ in 0..40 {
            let t = Texture::random_procedural(&mut rng, 1.0);
            for i in 0..50 {
                let (x, y) = (i as f64 * 13.7 - 200.0, i as f64 * -7.1 + 40.0);
                let c = t.sample(x, y);
                assert!(c.iter().all(|v| (0.0..=1.0).contains(v)), "{t:?} {c:?}");
                assert_eq!(c, t.sample(x, y));
            }
        }
        let img = Arc::new(RgbImage::from_interleaved(2, 1, 3, &[0, 0, 0, 255, 255, 255]).unwrap());
        assert_eq!(sample_mirrored(&img, 0.5, 0.0), [0.5; 3]);
        assert_eq!(sample_mirrored(&img, 2.0, 0.0), [1.0; 3]); // mirrored: x = 2 → 1
        assert_eq!(sample_mirrored(&img, -1.0, 0.0), [0.0; 3]);
    }
}
