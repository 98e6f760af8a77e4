//! Binary masks and the morphological filters of the paper's post-processing, with OpenCV's
//! border semantics (`cv2.medianBlur` replicates the border; `cv2.dilate` ignores pixels
//! outside the image).

use crate::error::{Error, Result};

/// A single-channel 8-bit mask, row-major H×W. Nonzero = inside (the reference uses 255).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    width: usize,
    height: usize,
    data: Vec<u8>,
}

impl Mask {
    /// Checks that `data` holds `width × height` values.
    pub fn new(width: usize, height: usize, data: Vec<u8>) -> Result<Self> {
        if width == 0 || height == 0 {
            return Err(Error::InvalidMask(format!("mask size {width}×{height} is empty")));
        }
        if data.len() != width * height {
            return Err(Error::SizeMismatch(format!(
                "mask buffer has {} values, expected {width}×{height}",
                data.len()
            )));
        }
        Ok(Self { width, height, data })
    }

    /// The binary mask of one label value in a label map (255 where `labels == id`).
    pub fn from_labels(width: usize, height: usize, labels: &[u8], id: u8) -> Result<Self> {
        let data = labels.iter().map(|&l| if l == id { 255 } else { 0 }).collect();
        Self::new(width, height, data)
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    /// Row-major values (nonzero = inside).
    pub fn data(&self) -> &[u8] {
        &self.data
    }

    /// Number of nonzero pixels.
    pub fn count(&self) -> usize {
        self.data.iter().filter(|&&v| v != 0).count()
    }

    /// True when the pixel at (row, col) is inside; false outside the image.
    pub fn get(&self, row: usize, col: usize) -> bool {
        row < self.height && col < self.width && self.data[row * self.width + col] != 0
    }
}

/// Median of 9 values (a partial sort is plenty for 9 bytes).
fn median9(mut v: [u8; 9]) -> u8 {
    v.sort_unstable();
    v[4]
}

/// `cv2.medianBlur(mask, 3)`: 3×3 median with the border replicated. Works on any 8-bit image.
pub fn median_3x3(mask: &Mask) -> Mask {
    let (w, h) = (mask.width, mask.height);
    let src = &mask.data;
    let mut out = vec![0u8; w * h];
    for r in 0..h {
        let rows = [r.saturating_sub(1), r, (r + 1).min(h - 1)];
        for c in 0..w {
            let cols = [c.saturating_sub(1), c, (c + 1).min(w - 1)];
            let mut v = [0u8; 9];
            for (i, &rr) in rows.iter().enumerate() {
                for (j, &cc) in cols.iter().enumerate() {
                    v[i * 3 + j] = src[rr * w + cc];
                }
            }
            out[r * w + c] = median9(v);
        }
    }
    Mask { width: w, height: h, data: out }
}

/// Max over a window `[i - before, i + after]` along one axis, ignoring out-of-range samples.
fn max_filter_1d(src: &[u8], n: usize, stride: usize, count: usize, step: usize, before: usize, after: usize) -> Vec<u8> {
    let mut out = vec![0u8; src.len()];
    for line in 0..count {
        let base = line * step;
        for i in 0..n {
            let lo = i.saturating_sub(before);
            let hi = (i + after).min(n - 1);
            let m = (lo..=hi).map(|k| src[base + k * stride]).max().unwrap_or(0);
            out[base + i * stride] = m;
        }
    }
    out
}

/// `cv2.dilate(mask, np.ones((5, 5)))`: 5×5 max with the anchor at the centre; pixels outside the
/// image are ignored. This is the paper's post-processing dilation.
pub fn dilate_5x5(mask: &Mask) -> Mask {
    let (w, h) = (mask.width, mask.height);
    let horiz = max_filter_1d(&mask.data, w, 1, h, w, 2, 2);
    let data = max_filter_1d(&horiz, h, w, w, 1, 2, 2);
    Mask { width: w, height: h, data }
}

/// What the released `callSS.py` actually runs: `cv2.dilate(mask, kernel=(7, 7))`. OpenCV reads
/// the tuple as a **2×1 kernel**, so `out[r, c] = max(in[r − 1, c], in[r, c])` — a one-pixel
/// vertical dilation, not 7×7. Kept as a named variant for parity; the pipeline uses
/// [`dilate_5x5`] as the paper describes.
pub fn dilate_2x1_callss(mask: &Mask) -> Mask {
    let (w, h) = (mask.width, mask.height);
    let data = max_filter_1d(&mask.data, h, w, w, 1, 1, 0);
    Mask { width: w, height: h, data }
}

/// The paper's mask post-processing: 3×3 median, then 5×5 dilation.
pub fn postprocess(mask: &Mask) -> Mask {
    dilate_5x5(&median_3x3(mask))
}

/// The largest 8-connected component of `mask` (ties: the one met first in row-major order);
/// an empty mask stays empty.
///
/// SegNet's label map of a frame holds each object once (LineMOD, and every class of a bundle, is
/// one instance per class), but a weak SegNet also scatters small false blobs of that class over
/// the background. Every blob widens the crop box and adds foreign points to the cloud, so the
/// SegNet segmenter keeps the largest one (`SegNetSegmenter::all_components` turns that off).
pub fn largest_component(mask: &Mask) -> Mask {
    let (w, h) = (mask.width, mask.height);
    // Component id per pixel (0 = outside or not yet visited), with a flood fill per component.
    let mut id = vec![0u32; w * h];
    let mut stack = Vec::new();
    let (mut best, mut best_size, mut next) = (0u32, 0usize, 0u32);
    for start in 0..w * h {
        if mask.data[start] == 0 || id[start] != 0 {
            continue;
        }
        next += 1;
        id[start] = next;
        stack.push(start);
        let mut size = 0;
        while let Some(p) = stack.pop() {
            size += 1;
            let (r, c) = (p / w, p % w);
            for nr in r.saturating_sub(1)..(r + 2).min(h) {
                for nc in c.saturating_sub(1)..(c + 2).min(w) {
                    let q = nr * w + nc;
                    if mask.data[q] != 0 && id[q] == 0 {
                        id[q] = next;
                        stack.push(q);
                    }
                }
            }
        }
        if size > best_size {
            (best, best_size) = (next, size);
        }
    }
    let data = mask.data.iter().zip(&id).map(|(&v, &i)| if v != 0 && i == best { v } else { 0 }).collect();
    Mask { width: w, height: h, data }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn largest_component_keeps_the_biggest_8_connected_blob() {
        // A 3-pixel diagonal chain (one component under 8-connectivity), a 2×1 blob, a lone pixel.
        #[rustfmt::skip]
        let data = vec![
            9, 0, 0, 0, 0, 0,
            0, 9, 0, 0, 7, 7,
            0, 0, 9, 0, 0, 0,
            0, 0, 0, 0, 0, 5,
        ];
        let m = largest_component(&Mask::new(6, 4, data).unwrap());
        assert_eq!(m.data(), &[9, 0, 0, 0, 0, 0, 0, 9, 0, 0, 0, 0, 0, 0, 9, 0, 0, 0, 0, 0, 0, 0, 0, 0]);
        // Ties go to the first component in row-major order; values are kept as they were.
        let tie = largest_component(&Mask::new(5, 1, vec![3, 3, 0, 4, 4]).unwrap());
        assert_eq!(tie.data(), &[3, 3, 0, 0, 0]);
        let empty = largest_component(&Mask::new(3, 2, vec![0; 6]).unwrap());
        assert_eq!(empty.count(), 0);
        // A ring is one component; its hole stays out.
        let mut ring = vec![255u8; 25];
        ring[12] = 0;
        assert_eq!(largest_component(&Mask::new(5, 5, ring.clone()).unwrap()).data(), &ring[..]);
    }

    #[test]
    fn median_removes_salt_and_keeps_blocks() {
        let mut data = vec![0u8; 8 * 8];
        data[3 * 8 + 3] = 255; // isolated salt
        for r in 5..8 {
            for c in 5..8 {
                data[r * 8 + c] = 255; // corner block, touching the border
            }
        }
        let m = median_3x3(&Mask::new(8, 8, data).unwrap());
        assert!(!m.get(3, 3));
        // Border replication keeps the 3×3 corner block intact.
        assert!(m.get(7, 7) && m.get(5, 7) && m.get(7, 5));
    }

    #[test]
    fn dilations_grow_as_documented() {
        let mut data = vec![0u8; 9 * 9];
        data[4 * 9 + 4] = 255;
        let m = Mask::new(9, 9, data).unwrap();
        let d5 = dilate_5x5(&m);
        assert_eq!(d5.count(), 25);
        assert!(d5.get(2, 2) && d5.get(6, 6) && !d5.get(1, 4));
        let d2 = dilate_2x1_callss(&m);
        assert_eq!(d2.count(), 2);
        assert!(d2.get(4, 4) && d2.get(5, 4));
    }

    #[test]
    fn rejects_bad_masks() {
        assert_eq!(Mask::new(0, 3, vec![]).unwrap_err().code(), "INVALID_MASK");
        assert_eq!(Mask::new(2, 3, vec![0; 5]).unwrap_err().code(), "SIZE_MISMATCH");
    }
}
