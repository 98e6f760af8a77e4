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

/// The half-open rows `[r0, r1)` and columns `[c0, c1)` of the nonzero pixels' bounding box,
/// grown by `margin` and clamped to the image; `None` for an all-zero image. A window filter
/// whose output is 0 wherever its window holds only zeros needs to run inside it alone.
fn support(mask: &Mask, margin: usize) -> Option<[usize; 4]> {
    let (w, h) = (mask.width, mask.height);
    let (mut r0, mut r1, mut c0, mut c1) = (usize::MAX, 0, usize::MAX, 0);
    for (r, row) in mask.data.chunks_exact(w.max(1)).enumerate().take(h) {
        let Some(first) = row.iter().position(|&v| v != 0) else { continue };
        let last = row.iter().rposition(|&v| v != 0).unwrap_or(first);
        r0 = r0.min(r);
        r1 = r + 1;
        c0 = c0.min(first);
        c1 = c1.max(last + 1);
    }
    (r1 > 0).then(|| [r0.saturating_sub(margin), (r1 + margin).min(h), c0.saturating_sub(margin), (c1 + margin).min(w)])
}

/// `cv2.medianBlur(mask, 3)`: 3×3 median with the border replicated. Works on any 8-bit image.
/// Computed inside the nonzero pixels' box grown by one (elsewhere every window is all zeros).
pub fn median_3x3(mask: &Mask) -> Mask {
    let (w, h) = (mask.width, mask.height);
    let src = &mask.data;
    let mut out = vec![0u8; w * h];
    let Some([r0, r1, c0, c1]) = support(mask, 1) else { return Mask { width: w, height: h, data: out } };
    for r in r0..r1 {
        let rows = [r.saturating_sub(1), r, (r + 1).min(h - 1)];
        for c in c0..c1 {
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

/// Max over a window `[i - before, i + after]` along one axis, ignoring out-of-range samples, for
/// the samples `i in range` of each of `count` lines (`src[base + i·stride]`, `base = line·step`);
/// the rest of the output is 0.
#[allow(clippy::too_many_arguments)]
fn max_filter_1d(src: &[u8], n: usize, stride: usize, lines: std::ops::Range<usize>, step: usize, range: std::ops::Range<usize>, before: usize, after: usize) -> Vec<u8> {
    let mut out = vec![0u8; src.len()];
    for line in lines {
        let base = line * step;
        for i in range.clone() {
            let lo = i.saturating_sub(before);
            let hi = (i + after).min(n - 1);
            let m = (lo..=hi).map(|k| src[base + k * stride]).max().unwrap_or(0);
            out[base + i * stride] = m;
        }
    }
    out
}

/// `cv2.dilate(mask, np.ones((5, 5)))`: 5×5 max with the anchor at the centre; pixels outside the
/// image are ignored. This is the paper's post-processing dilation. Computed inside the nonzero
/// pixels' box grown by two.
pub fn dilate_5x5(mask: &Mask) -> Mask {
    let (w, h) = (mask.width, mask.height);
    let Some([r0, r1, c0, c1]) = support(mask, 2) else { return mask.clone() };
    let horiz = max_filter_1d(&mask.data, w, 1, r0..r1, w, c0..c1, 2, 2);
    let data = max_filter_1d(&horiz, h, w, c0..c1, 1, r0..r1, 2, 2);
    Mask { width: w, height: h, data }
}

/// What the released `callSS.py` actually runs: `cv2.dilate(mask, kernel=(7, 7))`. OpenCV reads
/// the tuple as a **2×1 kernel**, so `out[r, c] = max(in[r − 1, c], in[r, c])` — a one-pixel
/// vertical dilation, not 7×7. Kept as a named variant for parity; the pipeline uses
/// [`dilate_5x5`] as the paper describes.
pub fn dilate_2x1_callss(mask: &Mask) -> Mask {
    let (w, h) = (mask.width, mask.height);
    let data = max_filter_1d(&mask.data, h, w, 0..w, 1, 0..h, 1, 0);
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

    /// The filters run inside the nonzero pixels' box; they equal whole-image filters written
    /// out here (median with the border replicated, 5×5 max ignoring outside pixels) on 8-bit
    /// images whose blobs touch each border, on a single pixel and on an empty image.
    #[test]
    fn windowed_filters_equal_whole_image_filters() {
        fn whole_median(m: &Mask) -> Vec<u8> {
            let (w, h) = (m.width() as isize, m.height() as isize);
            let at = |r: isize, c: isize| m.data()[(r.clamp(0, h - 1) * w + c.clamp(0, w - 1)) as usize];
            (0..h * w)
                .map(|i| {
                    let (r, c) = (i / w, i % w);
                    let mut v: Vec<u8> = (-1..=1).flat_map(|dr| (-1..=1).map(move |dc| (dr, dc))).map(|(dr, dc)| at(r + dr, c + dc)).collect();
                    v.sort();
                    v[4]
                })
                .collect()
        }
        fn whole_dilate(m: &Mask) -> Vec<u8> {
            let (w, h) = (m.width() as isize, m.height() as isize);
            (0..h * w)
                .map(|i| {
                    let (r, c) = (i / w, i % w);
                    let mut best = 0;
                    for rr in (r - 2).max(0)..=(r + 2).min(h - 1) {
                        for cc in (c - 2).max(0)..=(c + 2).min(w - 1) {
                            best = best.max(m.data()[(rr * w + cc) as usize]);
                        }
                    }
                    best
                })
                .collect()
        }
        let mut state = 7u64;
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 33) as usize
        };
        let (w, h) = (23, 17);
        let mut images = vec![vec![0u8; w * h]];
        let mut single = vec![0u8; w * h];
        single[5 * w + 9] = 200;
        images.push(single);
        for blob in 0..6 {
            // A rectangle of noisy 8-bit values, each one touching another border.
            let mut data = vec![0u8; w * h];
            let (r0, c0) = match blob % 4 {
                0 => (0, next() % 10),
                1 => (next() % 8, 0),
                2 => (h - 6, next() % 10),
                _ => (next() % 8, w - 7),
            };
            for r in r0..(r0 + 6).min(h) {
                for c in c0..(c0 + 7).min(w) {
                    if next() % 4 != 0 {
                        data[r * w + c] = (next() % 256) as u8;
                    }
                }
            }
            images.push(data);
        }
        for data in images {
            let m = Mask::new(w, h, data).unwrap();
            assert_eq!(median_3x3(&m).data(), &whole_median(&m)[..]);
            assert_eq!(dilate_5x5(&m).data(), &whole_dilate(&m)[..]);
            let post = Mask::new(w, h, whole_median(&m)).unwrap();
            assert_eq!(postprocess(&m).data(), &whole_dilate(&post)[..]);
        }
    }

    #[test]
    fn rejects_bad_masks() {
        assert_eq!(Mask::new(0, 3, vec![]).unwrap_err().code(), "INVALID_MASK");
        assert_eq!(Mask::new(2, 3, vec![0; 5]).unwrap_err().code(), "SIZE_MISMATCH");
    }
}
