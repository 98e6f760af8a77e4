//! The two box helpers of the reference code, each with its snapping and clamping quirks.
//!
//! Both raise the box height and width to the next value of [`BORDER_LIST`] when they lie
//! strictly between two of its values (equal values are kept), re-centre with integer
//! truncation, and shift the box back inside the image. They differ in where min/max come from:
//! the YCB helper reads the rows/columns that contain any nonzero pixel (max exclusive), the
//! LineMOD helper takes an `[x, y, w, h]` rectangle and clamps it first, with the quirk that an
//! end at or past the last row/column becomes `height − 1` / `width − 1`, not `height` / `width`.

use super::mask::Mask;
use crate::error::{Error, Result};

/// The reference's snapping sizes: −1, 40, 80, …, 680.
pub const BORDER_LIST: [i64; 18] = [-1, 40, 80, 120, 160, 200, 240, 280, 320, 360, 400, 440, 480, 520, 560, 600, 640, 680];

/// A half-open box `[rmin, rmax) × [cmin, cmax)` (rows, columns), as the reference slices
/// `img[rmin:rmax, cmin:cmax]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct BBox {
    pub rmin: i64,
    pub rmax: i64,
    pub cmin: i64,
    pub cmax: i64,
}

impl BBox {
    pub fn height(&self) -> i64 {
        self.rmax - self.rmin
    }
    pub fn width(&self) -> i64 {
        self.cmax - self.cmin
    }
    /// `(rmin, rmax, cmin, cmax)`, the reference's tuple order.
    pub fn to_array(&self) -> [i64; 4] {
        [self.rmin, self.rmax, self.cmin, self.cmax]
    }
    /// True when the box is non-empty and lies inside an image of `height × width`.
    pub fn fits(&self, height: usize, width: usize) -> bool {
        self.rmin >= 0 && self.cmin >= 0 && self.rmax <= height as i64 && self.cmax <= width as i64 && self.rmin < self.rmax && self.cmin < self.cmax
    }
}

fn snap(b: i64) -> i64 {
    for w in BORDER_LIST.windows(2) {
        if b > w[0] && b < w[1] {
            return w[1];
        }
    }
    b
}

/// Snapping, re-centring and shifting shared by both helpers.
fn snap_and_shift(rmin: i64, rmax: i64, cmin: i64, cmax: i64, height: i64, width: i64) -> BBox {
    let r_b = snap(rmax - rmin);
    let c_b = snap(cmax - cmin);
    // int((a + b) / 2) and int(b / 2): truncation toward zero, as Rust's integer division.
    let (rc, cc) = ((rmin + rmax) / 2, (cmin + cmax) / 2);
    let (mut rmin, mut rmax) = (rc - r_b / 2, rc + r_b / 2);
    let (mut cmin, mut cmax) = (cc - c_b / 2, cc + c_b / 2);
    if rmin < 0 {
        rmax += -rmin;
        rmin = 0;
    }
    if cmin < 0 {
        cmax += -cmin;
        cmin = 0;
    }
    if rmax > height {
        rmin -= rmax - height;
        rmax = height;
    }
    if cmax > width {
        cmin -= cmax - width;
        cmax = width;
    }
    BBox { rmin, rmax, cmin, cmax }
}

/// YCB `get_bbox(label)`: the box of all nonzero pixels of `mask`, snapped. Errors on an empty mask.
pub fn ycb_bbox(mask: &Mask) -> Result<BBox> {
    let (w, h) = (mask.width(), mask.height());
    let (mut rmin, mut rmax, mut cmin, mut cmax) = (usize::MAX, 0, usize::MAX, 0);
    for r in 0..h {
        for c in 0..w {
            if mask.data()[r * w + c] != 0 {
                rmin = rmin.min(r);
                rmax = rmax.max(r);
                cmin = cmin.min(c);
                cmax = cmax.max(c);
            }
        }
    }
    if rmin == usize::MAX {
        return Err(Error::InvalidMask("mask is empty: no box".into()));
    }
    Ok(snap_and_shift(rmin as i64, rmax as i64 + 1, cmin as i64, cmax as i64 + 1, h as i64, w as i64))
}

/// LineMOD `get_bbox([x, y, w, h])` for an image of `height × width`: clamp (negative → 0,
/// `y + h ≥ height` → `height − 1`, `x + w ≥ width` → `width − 1`: the reference's quirk), then snap.
pub fn linemod_bbox(rect: [i64; 4], height: usize, width: usize) -> BBox {
    let (h, w) = (height as i64, width as i64);
    let [x, y, bw, bh] = rect;
    let mut rmin = y;
    let mut rmax = y + bh;
    let mut cmin = x;
    let mut cmax = x + bw;
    if rmin < 0 {
        rmin = 0;
    }
    if rmax >= h {
        rmax = h - 1;
    }
    if cmin < 0 {
        cmin = 0;
    }
    if cmax >= w {
        cmax = w - 1;
    }
    snap_and_shift(rmin, rmax, cmin, cmax, h, w)
}

/// LineMOD `mask_to_bbox(mask)`: `[x, y, w, h]` of the outer contour whose bounding rectangle has
/// the largest `w·h` (`cv2.findContours`, RETR_TREE; the first contour in OpenCV's order wins a
/// tie). Outer contours are 8-connected components (pixels on the image border included, as
/// OpenCV ≥ 3.2 pads the image instead of clearing its frame). OpenCV lists contours
/// in reverse order of discovery (raster scan of each component's first pixel), so among equal
/// areas the component found last wins. A hole's rectangle never exceeds its component's.
/// Returns `[0, 0, 0, 0]` when no contour exists, as the reference does.
pub fn linemod_mask_to_bbox(mask: &Mask) -> [i64; 4] {
    let (w, h) = (mask.width(), mask.height());
    let inside = |r: usize, c: usize| r < h && c < w && mask.data()[r * w + c] != 0;
    let mut label = vec![false; w * h];
    let mut best: Option<(i64, [i64; 4])> = None;
    let mut stack = Vec::new();
    for r in 0..h {
        for c in 0..w {
            if !inside(r, c) || label[r * w + c] {
                continue;
            }
            label[r * w + c] = true;
            stack.push((r, c));
            let (mut r0, mut r1, mut c0, mut c1) = (r, r, c, c);
            while let Some((pr, pc)) = stack.pop() {
                r0 = r0.min(pr);
                r1 = r1.max(pr);
                c0 = c0.min(pc);
                c1 = c1.max(pc);
                for dr in [-1i64, 0, 1] {
                    for dc in [-1i64, 0, 1] {
                        let (nr, nc) = (pr as i64 + dr, pc as i64 + dc);
                        if nr < 0 || nc < 0 {
                            continue;
                        }
                        let (nr, nc) = (nr as usize, nc as usize);
                        if inside(nr, nc) && !label[nr * w + nc] {
                            label[nr * w + nc] = true;
                            stack.push((nr, nc));
                        }
                    }
                }
            }
            let rect = [c0 as i64, r0 as i64, (c1 - c0 + 1) as i64, (r1 - r0 + 1) as i64];
            let area = rect[2] * rect[3];
            // Later components come first in OpenCV's list, so they win ties: `>=`.
            if best.is_none_or(|(a, _)| area >= a) {
                best = Some((area, rect));
            }
        }
    }
    best.map(|(_, r)| r).unwrap_or([0; 4])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mask_with(h: usize, w: usize, rects: &[(usize, usize, usize, usize)]) -> Mask {
        let mut d = vec![0u8; h * w];
        for &(r0, r1, c0, c1) in rects {
            for r in r0..r1 {
                for c in c0..c1 {
                    d[r * w + c] = 255;
                }
            }
        }
        Mask::new(w, h, d).unwrap()
    }

    /// Equal areas: OpenCV 5.1 lists these three 5×5 squares as (40,30), (2,20), (5,5), i.e. in
    /// reverse raster order, so the strict `>` of the reference keeps the bottom-most one.
    #[test]
    fn ties_go_to_the_last_component_found() {
        let m = mask_with(50, 60, &[(5, 10, 5, 10), (30, 35, 40, 45), (20, 25, 2, 7)]);
        assert_eq!(linemod_mask_to_bbox(&m), [40, 30, 5, 5]);
        // Diagonal neighbours join (8-connectivity); border pixels count.
        let m = mask_with(10, 10, &[(0, 2, 0, 2), (2, 3, 2, 3)]);
        assert_eq!(linemod_mask_to_bbox(&m), [0, 0, 3, 3]);
        assert_eq!(linemod_mask_to_bbox(&mask_with(4, 4, &[])), [0; 4]);
    }

    #[test]
    fn snapping_and_clamping() {
        // 50 rows snap to 80. The columns 600..650 are first clamped to 600..639 (the
        // reference's quirk), so the width is 39 and snaps to 40.
        let b = linemod_bbox([600, 100, 50, 50], 480, 640);
        assert_eq!((b.height(), b.width()), (80, 40));
        assert!(b.cmax <= 640 && b.cmin >= 0);
        assert_eq!(snap(40), 40);
        assert_eq!(snap(41), 80);
        assert_eq!(snap(0), 40);
        assert!(ycb_bbox(&mask_with(4, 4, &[])).is_err());
    }
}
