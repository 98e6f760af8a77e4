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
