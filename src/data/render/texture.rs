//! Procedural and image textures for the backgrounds and the ground plane. Randomised per image
//! so that a network trained on the renders cannot key on one background.

use super::raster::floor_i64;
use crate::data::rng::Rng;
use crate::frame::RgbImage;
use std::sync::Arc;

/// Side of the random lattice behind the value noise (noise repeats every 256 cells).
const LATTICE: usize = 256;

/// A table of random lattice values in [0, 1): value noise from table lookups is several times
/// cheaper per pixel than hashing each lattice point.
#[derive(Debug, Clone)]
pub struct Lattice(Arc<[f32]>);

impl Lattice {
    pub fn new(rng: &mut Rng) -> Self {
        Self((0..LATTICE * LATTICE).map(|_| (rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32).collect())
    }

    #[inline(always)]
    fn at(&self, ix: i64, iy: i64) -> f32 {
        let m = LATTICE as i64 - 1;
        self.0[((iy & m) as usize) * LATTICE + (ix & m) as usize]
    }

    /// Smoothly interpolated value noise in [0, 1).
    fn value(&self, x: f64, y: f64) -> f32 {
        let (ix, iy) = (floor_i64(x), floor_i64(y));
        let (tx, ty) = ((x - ix as f64) as f32, (y - iy as f64) as f32);
        // Quintic fade: continuous second derivative, no grid artefacts.
        let fade = |t: f32| t * t * t * (t * (t * 6.0 - 15.0) + 10.0);
        let (sx, sy) = (fade(tx), fade(ty));
        let (a, b) = (self.at(ix, iy), self.at(ix + 1, iy));
        let (c, d) = (self.at(ix, iy + 1), self.at(ix + 1, iy + 1));
        let top = a + (b - a) * sx;
        let bottom = c + (d - c) * sx;
        top + (bottom - top) * sy
    }

    /// Fractal (fBm) value noise in [0, 1); octaves are offset so they do not align.
    fn fbm(&self, x: f64, y: f64, octaves: u32) -> f32 {
        let (mut sum, mut amp, mut norm, mut f) = (0.0, 1.0, 0.0, 1.0);
        for o in 0..octaves {
            let off = o as f64 * 37.3;
            sum += amp * self.value(x * f + off, y * f - off);
            norm += amp;
            amp *= 0.5;
            f *= 2.03;
        }
        sum / norm
    }
}

/// A smooth periodic wave in [0, 1] with period 1 (a smoothstepped triangle: cosine-like,
/// without a libm call per pixel).
fn wave(phase: f64) -> f32 {
    let f = (phase - floor_i64(phase) as f64) as f32;
    let tri = 1.0 - (2.0 * f - 1.0).abs();
    tri * tri * (3.0 - 2.0 * tri)
}

/// (sin, cos) of an angle, the form [`Texture`] stores rotations in.
pub fn rotation(angle: f64) -> [f64; 2] {
    let (s, c) = angle.sin_cos();
    [s, c]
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
    Noise { c0: [f32; 3], c1: [f32; 3], scale: f64, octaves: u32, lattice: Lattice },
    Gradient { c0: [f32; 3], c1: [f32; 3], dir: [f64; 2], length: f64 },
    Checker { c0: [f32; 3], c1: [f32; 3], size: f64, rot: [f64; 2], grain: f32, lattice: Lattice },
    /// Wood-like bands: stripes whose phase is warped by noise.
    Stripes { c0: [f32; 3], c1: [f32; 3], period: f64, rot: [f64; 2], warp: f64, lattice: Lattice },
    /// An image tiled with mirroring; `scale` = texture units per image pixel.
    /// (`rot` = (sin, cos) of the pattern's rotation, precomputed: `sample` runs per pixel.)
    Image { image: Arc<RgbImage>, scale: f64, offset: [f64; 2], rot: [f64; 2] },
}

impl Texture {
    /// A random procedural texture for coordinates whose natural unit is `unit` (pixels: ~1,
    /// metres: ~0.002): feature sizes are drawn relative to it.
    pub fn random_procedural(rng: &mut Rng, unit: f64) -> Texture {
        let c0 = random_colour(rng);
        let c1 = random_colour(rng);
        let kind = rng.int(0, 3);
        let lattice = Lattice::new(rng);
        match kind {
            0 => Texture::Noise { c0, c1, scale: unit * rng.range(8.0, 120.0), octaves: rng.int(2, 4) as u32, lattice },
            1 => {
                let a = rng.range(0.0, std::f64::consts::TAU);
                Texture::Gradient { c0, c1, dir: [a.cos(), a.sin()], length: unit * rng.range(200.0, 900.0) }
            }
            2 => Texture::Checker {
                c0,
                c1,
                size: unit * rng.range(10.0, 80.0),
                rot: rotation(rng.range(0.0, std::f64::consts::PI)),
                grain: rng.range(0.0, 0.15) as f32,
                lattice,
            },
            _ => Texture::Stripes {
                c0,
                c1,
                period: unit * rng.range(4.0, 40.0),
                rot: rotation(rng.range(0.0, std::f64::consts::PI)),
                warp: rng.range(0.0, 3.0),
                lattice,
            },
        }
    }

    /// Colour (linear RGB in [0, 1]) at (x, y).
    pub fn sample(&self, x: f64, y: f64) -> [f32; 3] {
        match self {
            Texture::Noise { c0, c1, scale, octaves, lattice } => mix3(*c0, *c1, lattice.fbm(x / scale, y / scale, *octaves)),
            Texture::Gradient { c0, c1, dir, length } => {
                let t = ((x * dir[0] + y * dir[1]) / length).rem_euclid(2.0);
                let t = if t > 1.0 { 2.0 - t } else { t };
                mix3(*c0, *c1, t as f32)
            }
            Texture::Checker { c0, c1, size, rot: [s, c], grain, lattice } => {
                let (u, v) = ((c * x + s * y) / size, (-s * x + c * y) / size);
                let odd = (floor_i64(u) + floor_i64(v)).rem_euclid(2) == 1;
                let base = if odd { *c1 } else { *c0 };
                let g = 1.0 + grain * (2.0 * lattice.value(u * 9.0, v * 9.0) - 1.0);
                base.map(|ch| (ch * g).clamp(0.0, 1.0))
            }
            Texture::Stripes { c0, c1, period, rot: [s, c], warp, lattice } => {
                let (u, v) = ((c * x + s * y) / period, (-s * x + c * y) / period);
                let phase = u + warp * lattice.fbm(u * 0.3, v * 0.05, 2) as f64;
                mix3(*c0, *c1, wave(phase))
            }
            Texture::Image { image, scale, offset, rot: [s, c] } => {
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
    Texture::Image { image, scale, offset: [rng.range(0.0, max_u + 1e-9), rng.range(0.0, max_v + 1e-9)], rot: [0.0, 1.0] }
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
