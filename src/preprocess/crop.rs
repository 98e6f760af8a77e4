//! The masked crop fed to PoseNet: RGB ∧ mask and depth ∧ mask inside the reference box, and the
//! `choose` sampling of the pixels that become the point cloud.

use super::bbox::BBox;
use super::mask::Mask;
use crate::error::{Error, Result};
use crate::frame::RgbdFrame;

/// One object's crop. All images are row-major over the crop box.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectCrop {
    pub bbox: BBox,
    /// RGB ∧ mask: pixels outside the mask are 0 (the paper's bitwise AND). H×W×3.
    pub rgb: Vec<u8>,
    /// The mask inside the box (0 / 255). H×W.
    pub mask: Vec<u8>,
    /// Depth ∧ mask, metres (0 outside the mask or without reading). H×W.
    pub depth: Vec<f32>,
}

impl ObjectCrop {
    pub fn height(&self) -> usize {
        self.bbox.height() as usize
    }
    pub fn width(&self) -> usize {
        self.bbox.width() as usize
    }
    /// Row-major indices of the crop pixels that are in the mask and have depth (the reference's
    /// `mask_label * mask_depth`), ascending.
    pub fn valid_pixels(&self) -> Vec<usize> {
        (0..self.mask.len()).filter(|&i| self.mask[i] != 0 && self.depth[i] > 0.0).collect()
    }
}

/// Cuts `bbox` out of `frame`, keeping only pixels inside `mask` (same size as the frame).
pub fn crop_object(frame: &RgbdFrame, mask: &Mask, bbox: BBox) -> Result<ObjectCrop> {
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    if mask.width() != w || mask.height() != h {
        return Err(Error::SizeMismatch(format!(
            "mask is {}×{} but the frame is {w}×{h}",
            mask.width(), mask.height()
        )));
    }
    if !bbox.fits(h, w) {
        return Err(Error::InvalidArgument(format!("box {bbox:?} does not fit the {w}×{h} frame")));
    }
    let (ch, cw) = (bbox.height() as usize, bbox.width() as usize);
    let mut rgb = vec![0u8; ch * cw * 3];
    let mut mask_crop = vec![0u8; ch * cw];
    let mut depth = vec![0f32; ch * cw];
    for r in 0..ch {
        let fr = bbox.rmin as usize + r;
        for c in 0..cw {
            let fc = bbox.cmin as usize + c;
            let fi = fr * w + fc;
            if mask.data()[fi] != 0 {
                let ci = r * cw + c;
                mask_crop[ci] = 255;
                rgb[ci * 3..ci * 3 + 3].copy_from_slice(&frame.rgb().data[fi * 3..fi * 3 + 3]);
                depth[ci] = frame.depth().data[fi];
            }
        }
    }
    Ok(ObjectCrop { bbox, rgb, mask: mask_crop, depth })
}

/// `crop` (RGB and mask) resampled to `size = [h, w]` for a CNN with a fixed input size: each
/// output pixel averages the source pixels its footprint covers (area resampling; at least the
/// nearest one when upsampling); the mask pixel is on when at least half of them are.
/// Returns `(rgb h×w×3, mask h×w of 0/255)`.
pub fn resample_crop(crop: &ObjectCrop, size: [usize; 2]) -> Result<(Vec<u8>, Vec<u8>)> {
    let (ch, cw) = (crop.height(), crop.width());
    let [h, w] = size;
    if h == 0 || w == 0 || ch == 0 || cw == 0 || crop.rgb.len() != ch * cw * 3 || crop.mask.len() != ch * cw {
        return Err(Error::SizeMismatch(format!("cannot resample a {cw}×{ch} crop to {w}×{h}")));
    }
    let span = |i: usize, src: usize, dst: usize| {
        let lo = i * src / dst;
        let hi = ((i + 1) * src).div_ceil(dst).max(lo + 1).min(src);
        lo..hi
    };
    let mut rgb = vec![0u8; h * w * 3];
    let mut mask = vec![0u8; h * w];
    for i in 0..h {
        let rows = span(i, ch, h);
        for j in 0..w {
            let cols = span(j, cw, w);
            let (mut sum, mut on, mut count) = ([0u32; 3], 0u32, 0u32);
            for r in rows.clone() {
                for c in cols.clone() {
                    let k = r * cw + c;
                    for (s, v) in sum.iter_mut().zip(&crop.rgb[3 * k..3 * k + 3]) {
                        *s += *v as u32;
                    }
                    on += (crop.mask[k] != 0) as u32;
                    count += 1;
                }
            }
            let o = i * w + j;
            for (d, s) in rgb[3 * o..3 * o + 3].iter_mut().zip(sum) {
                *d = ((s + count / 2) / count) as u8;
            }
            mask[o] = if 2 * on >= count { 255 } else { 0 };
        }
    }
    Ok((rgb, mask))
}

/// Row-major crop pixel indices (`from = [h, w]`) → the indices of the pixels of the resampled
/// crop (`to`) whose footprint holds each pixel's centre.
pub fn map_choose(choose: &[usize], from: [usize; 2], to: [usize; 2]) -> Vec<usize> {
    let ([fh, fw], [th, tw]) = (from, to);
    choose
        .iter()
        .map(|&i| {
            let (r, c) = (i / fw.max(1), i % fw.max(1));
            let tr = ((2 * r + 1) * th / (2 * fh.max(1))).min(th.saturating_sub(1));
            let tc = ((2 * c + 1) * tw / (2 * fw.max(1))).min(tw.saturating_sub(1));
            tr * tw + tc
        })
        .collect()
}

/// A small, seedable, platform-independent generator (SplitMix64), so that sampling is the same
/// natively and in wasm.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// The reference's `choose`: exactly `n` of the `valid` pixel indices. With more than `n`, a
/// uniformly random subset, kept in ascending order; with fewer (or equal), the list repeated
/// cyclically (`np.pad(…, 'wrap')`), which repeats pixels. Errors when `valid` is empty.
pub fn choose_pixels(valid: &[usize], n: usize, rng: &mut SplitMix64) -> Result<Vec<usize>> {
    if n == 0 {
        return Err(Error::InvalidArgument("point count must be positive".into()));
    }
    if valid.is_empty() {
        return Err(Error::InvalidMask("no pixel of the mask has a depth reading".into()));
    }
    if valid.len() <= n {
        return Ok((0..n).map(|i| valid[i % valid.len()]).collect());
    }
    // Selection sampling (Knuth's algorithm S): each subset equally likely, output already sorted.
    let mut out = Vec::with_capacity(n);
    let total = valid.len();
    for (seen, &v) in valid.iter().enumerate() {
        let needed = n - out.len();
        if needed == 0 {
            break;
        }
        if ((total - seen) as f64) * rng.next_f64() < needed as f64 {
            out.push(v);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn crop_of(h: usize, w: usize, rgb: impl Fn(usize, usize) -> [u8; 3], mask: impl Fn(usize, usize) -> bool) -> ObjectCrop {
        let mut c = ObjectCrop {
            bbox: BBox { rmin: 0, rmax: h as i64, cmin: 0, cmax: w as i64 },
            rgb: vec![0; h * w * 3],
            mask: vec![0; h * w],
            depth: vec![0.0; h * w],
        };
        for r in 0..h {
            for col in 0..w {
                let k = r * w + col;
                c.rgb[3 * k..3 * k + 3].copy_from_slice(&rgb(r, col));
                c.mask[k] = if mask(r, col) { 255 } else { 0 };
            }
        }
        c
    }

    #[test]
    fn resampling_averages_blocks_and_votes_the_mask() {
        // 4×4 → 2×2: each output pixel is the mean of a 2×2 block.
        let crop = crop_of(4, 4, |r, c| [(10 * (r * 4 + c)) as u8, 100, 0], |r, c| r < 2 && (c < 1 || r == 0));
        let (rgb, mask) = resample_crop(&crop, [2, 2]).unwrap();
        // Block (0,0) holds values 0, 10, 40, 50 → 25.
        assert_eq!(&rgb[0..3], &[25, 100, 0]);
        // Block (1,1) holds 100, 110, 140, 150 → 125.
        assert_eq!(&rgb[9..12], &[125, 100, 0]);
        // Top-left block: 3 of 4 on; top-right: 2 of 4 (half counts); bottom: none.
        assert_eq!(mask, vec![255, 255, 0, 0]);
        // Same size is the identity.
        let (same, same_mask) = resample_crop(&crop, [4, 4]).unwrap();
        assert_eq!((same, same_mask), (crop.rgb.clone(), crop.mask.clone()));
        // Upsampling 2×2 → 4×4 repeats each pixel.
        let small = crop_of(2, 2, |r, c| [(r * 2 + c) as u8, 0, 0], |r, _| r == 0);
        let (up, up_mask) = resample_crop(&small, [4, 4]).unwrap();
        assert_eq!(up.chunks(3).map(|p| p[0]).collect::<Vec<_>>(), vec![0, 0, 1, 1, 0, 0, 1, 1, 2, 2, 3, 3, 2, 2, 3, 3]);
        assert_eq!(up_mask[..8], [255; 8]);
        assert!(resample_crop(&crop, [0, 2]).is_err());
    }

    #[test]
    fn choose_maps_each_pixel_centre_into_its_footprint() {
        // 120×160 → 64×64: pixel (r, c) lands in row ⌊(r + ½)·64/120⌋, column ⌊(c + ½)·64/160⌋.
        let from = [120, 160];
        let idx: Vec<usize> = vec![0, 159, 160 * 60 + 80, 120 * 160 - 1];
        let mapped = map_choose(&idx, from, [64, 64]);
        assert_eq!(mapped, vec![0, 63, 32 * 64 + 32, 64 * 64 - 1]);
        // Identity when the sizes agree.
        assert_eq!(map_choose(&idx, from, from), idx);
    }

    #[test]
    fn choose_wraps_and_samples_sorted() {
        let mut rng = SplitMix64::new(7);
        assert_eq!(choose_pixels(&[3, 5, 9], 7, &mut rng).unwrap(), vec![3, 5, 9, 3, 5, 9, 3]);
        let valid: Vec<usize> = (0..1000).map(|i| i * 2).collect();
        let c = choose_pixels(&valid, 100, &mut rng).unwrap();
        assert_eq!(c.len(), 100);
        assert!(c.windows(2).all(|w| w[0] < w[1]));
        assert!(c.iter().all(|v| v % 2 == 0));
        assert_eq!(choose_pixels(&[], 5, &mut rng).unwrap_err().code(), "INVALID_MASK");
        // Same seed, same subset.
        let a = choose_pixels(&valid, 50, &mut SplitMix64::new(1)).unwrap();
        let b = choose_pixels(&valid, 50, &mut SplitMix64::new(1)).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn sampling_is_uniform_enough() {
        // Each of 10 items chosen 5-of-10 ... use 4 of 10: expected frequency 0.4.
        let valid: Vec<usize> = (0..10).collect();
        let mut counts = [0usize; 10];
        let mut rng = SplitMix64::new(42);
        for _ in 0..20000 {
            for i in choose_pixels(&valid, 4, &mut rng).unwrap() {
                counts[i] += 1;
            }
        }
        for c in counts {
            let f = c as f64 / 20000.0;
            assert!((f - 0.4).abs() < 0.02, "{counts:?}");
        }
    }
}
