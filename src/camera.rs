//! Pinhole camera intrinsics in the OpenCV convention, and their conversion from the
//! WebGL/WebXR projection matrices that browsers hand out.
//!
//! Convention (the one used everywhere in this crate): x right, y down, z forward; pixel
//! (u = column, v = row) with pixel **centres at integer coordinates**, so pixel (u, v) sees the
//! ray through `((u − cx)/fx, (v − cy)/fy, 1)`. All quantities are in pixels.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// Focal lengths and principal point of a pinhole camera, in pixels (OpenCV convention).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along x (columns), pixels.
    pub fx: f64,
    /// Focal length along y (rows), pixels.
    pub fy: f64,
    /// Principal point column, pixels (pixel centres at integers).
    pub cx: f64,
    /// Principal point row, pixels (pixel centres at integers).
    pub cy: f64,
}

/// A GL viewport: origin at the **bottom-left** of the framebuffer, y up, in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Viewport {
    pub x: f64,
    pub y: f64,
    pub width: f64,
    pub height: f64,
}

impl Intrinsics {
    /// Validated intrinsics: focal lengths positive and finite, principal point finite.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64) -> Result<Self> {
        let k = Self { fx, fy, cx, cy };
        k.validate()?;
        Ok(k)
    }

    /// Checks the invariants of [`Intrinsics::new`] (useful after deserialising). The pipeline
    /// back-projects in f32 (the reference's precision), so the values must also be finite, and
    /// the focal lengths positive, in f32.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [("fx", self.fx), ("fy", self.fy), ("cx", self.cx), ("cy", self.cy)] {
            if !(v as f32).is_finite() {
                return Err(Error::InvalidIntrinsics(format!("{name} is not finite in single precision ({v})")));
            }
        }
        if self.fx as f32 <= 0.0 || self.fy as f32 <= 0.0 {
            return Err(Error::InvalidIntrinsics(format!(
                "focal lengths must be positive (fx = {}, fy = {})",
                self.fx, self.fy
            )));
        }
        Ok(())
    }

    /// From a row-major 3×3 camera matrix `K = [fx, s, cx; 0, fy, cy; 0, 0, 1]`.
    /// Skew and a non-canonical last row are rejected: the reference pipeline has no skew.
    pub fn from_k(k: &[f64]) -> Result<Self> {
        if k.len() != 9 {
            return Err(Error::InvalidIntrinsics(format!("K must have 9 entries, got {}", k.len())));
        }
        if k.iter().any(|v| !v.is_finite()) {
            return Err(Error::InvalidIntrinsics("K has non-finite entries".into()));
        }
        let scale = k[0].abs().max(k[4].abs()).max(1.0);
        if k[1].abs() > 1e-9 * scale || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
            return Err(Error::InvalidIntrinsics(
                "K must be [fx, 0, cx, 0, fy, cy, 0, 0, 1] (row-major, no skew)".into(),
            ));
        }
        Self::new(k[0], k[4], k[2], k[5])
    }

    /// The row-major 3×3 camera matrix.
    pub fn to_k(&self) -> [f64; 9] {
        [self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0]
    }

    /// From a WebGL/WebXR perspective projection matrix (column-major, 16 values, as
    /// `XRView.projectionMatrix`) and the viewport it renders into. The image these intrinsics
    /// describe is the viewport itself: `viewport.width × viewport.height` pixels, row 0 at the top.
    ///
    /// GL looks down −z with y up and samples pixel centres at half-integer window coordinates;
    /// this converts, once, to OpenCV (y down, +z forward, centres at integers):
    /// `fx = P00·w/2`, `fy = P11·h/2`, `cx = (1 − P20)·w/2 − ½`, `cy = (1 + P21)·h/2 − ½`
    /// (`Pcr` = column c, row r). The viewport offset does not enter: it only places the image in
    /// the framebuffer. Skewed or non-perspective matrices are rejected.
    pub fn from_gl_projection(projection: &[f32], viewport: Viewport) -> Result<Self> {
        if projection.len() != 16 {
            return Err(Error::InvalidIntrinsics(format!(
                "projection matrix must have 16 entries, got {}",
                projection.len()
            )));
        }
        let p: Vec<f64> = projection.iter().map(|&v| v as f64).collect();
        if p.iter().any(|v| !v.is_finite()) {
            return Err(Error::InvalidIntrinsics("projection matrix has non-finite entries".into()));
        }
        let (w, h) = (viewport.width, viewport.height);
        if !(w.is_finite() && h.is_finite() && w >= 1.0 && h >= 1.0) {
            return Err(Error::InvalidIntrinsics(format!("viewport size must be ≥ 1 (got {w}×{h})")));
        }
        // Perspective: w_clip = −z_eye, i.e. row 3 = (0, 0, −1, 0).
        let perspective = p[3] == 0.0 && p[7] == 0.0 && (p[11] + 1.0).abs() < 1e-6 && p[15] == 0.0;
        if !perspective {
            return Err(Error::InvalidIntrinsics(
                "not a perspective projection (expected last row 0, 0, −1, 0)".into(),
            ));
        }
        if p[4].abs() > 1e-6 || p[1].abs() > 1e-6 || p[12].abs() > 1e-6 || p[13].abs() > 1e-6 {
            return Err(Error::InvalidIntrinsics("skewed or shifted projection matrices are not supported".into()));
        }
        let fx = p[0] * w / 2.0;
        let fy = p[5] * h / 2.0;
        let cx = (1.0 - p[8]) * w / 2.0 - 0.5;
        let cy = (1.0 + p[9]) * h / 2.0 - 0.5;
        Self::new(fx, fy, cx, cy)
    }

    /// The inverse of [`Intrinsics::from_gl_projection`]: a column-major GL projection matrix for
    /// an image of `width × height` pixels, with depth range `near..far` (metres). Feed it to a
    /// three.js `PerspectiveCamera.projectionMatrix` to draw over the RGB frame.
    pub fn to_gl_projection(&self, width: f64, height: f64, near: f64, far: f64) -> Result<[f32; 16]> {
        if !(width >= 1.0 && height >= 1.0 && near > 0.0 && far > near && far.is_finite()) {
            return Err(Error::InvalidArgument(format!(
                "need width, height ≥ 1 and 0 < near < far (got {width}×{height}, {near}..{far})"
            )));
        }
        let mut p = [0f32; 16];
        p[0] = (2.0 * self.fx / width) as f32;
        p[5] = (2.0 * self.fy / height) as f32;
        p[8] = (1.0 - 2.0 * (self.cx + 0.5) / width) as f32;
        p[9] = (2.0 * (self.cy + 0.5) / height - 1.0) as f32;
        p[10] = (-(far + near) / (far - near)) as f32;
        p[11] = -1.0;
        p[14] = (-2.0 * far * near / (far - near)) as f32;
        Ok(p)
    }

    /// Intrinsics of the same camera after resizing its image by `sx` (columns) and `sy` (rows),
    /// e.g. to map a WebXR depth buffer onto the colour image. Pixel centres stay at integers:
    /// `u' + ½ = s·(u + ½)`.
    pub fn scaled(&self, sx: f64, sy: f64) -> Result<Self> {
        if !(sx.is_finite() && sy.is_finite() && sx > 0.0 && sy > 0.0) {
            return Err(Error::InvalidArgument(format!("scale factors must be positive (got {sx}, {sy})")));
        }
        Self::new(self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5)
    }

    /// Projects a camera-frame point (metres, z forward) to pixel coordinates (u, v).
    /// Returns `None` for points at or behind the camera.
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        if p[2] <= 0.0 || !p[2].is_finite() {
            return None;
        }
        Some([self.fx * p[0] / p[2] + self.cx, self.fy * p[1] / p[2] + self.cy])
    }

    /// Back-projects pixel (u, v) at depth z (metres) to a camera-frame point.
    pub fn unproject(&self, u: f64, v: f64, z: f64) -> [f64; 3] {
        [(u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lm() -> Intrinsics {
        Intrinsics::new(572.4114, 573.57043, 325.2611, 242.04899).unwrap()
    }

    #[test]
    fn gl_projection_round_trip() {
        let k = lm();
        let p = k.to_gl_projection(640.0, 480.0, 0.05, 10.0).unwrap();
        let vp = Viewport { x: 17.0, y: 3.0, width: 640.0, height: 480.0 };
        let back = Intrinsics::from_gl_projection(&p, vp).unwrap();
        for (a, b) in [(k.fx, back.fx), (k.fy, back.fy), (k.cx, back.cx), (k.cy, back.cy)] {
            assert!((a - b).abs() < 1e-3, "{a} vs {b}");
        }
    }

    /// A point projected through the GL matrix (eye space y up, −z forward) lands on the same
    /// pixel as through K in the OpenCV frame (y down, +z forward): the flip is diag(1, −1, −1).
    #[test]
    fn gl_and_opencv_project_to_the_same_pixel() {
        let k = lm();
        let (w, h) = (640.0, 480.0);
        let p = k.to_gl_projection(w, h, 0.05, 10.0).unwrap();
        let cv = [0.12, -0.07, 0.9];
        let eye = [cv[0], -cv[1], -cv[2], 1.0];
        let m = |r: usize| (0..4).map(|c| p[c * 4 + r] as f64 * eye[c]).sum::<f64>();
        let (xc, yc, wc) = (m(0), m(1), m(3));
        let (xn, yn) = (xc / wc, yc / wc);
        // GL window coords (y up, centres at half-integers) → OpenCV pixel (row 0 at top).
        let u = (xn + 1.0) * w / 2.0 - 0.5;
        let v = h - (yn + 1.0) * h / 2.0 - 0.5;
        let uv = k.project(cv).unwrap();
        assert!((u - uv[0]).abs() < 1e-3 && (v - uv[1]).abs() < 1e-3, "{u},{v} vs {uv:?}");
    }

    #[test]
    fn rejects_bad_intrinsics() {
        // Also values that f32 (the back-projection's precision) cannot hold.
        for (fx, fy, cx, cy) in [(0.0, 1.0, 0.0, 0.0), (-1.0, 1.0, 0.0, 0.0), (f64::NAN, 1.0, 0.0, 0.0), (1.0, 1.0, f64::INFINITY, 0.0), (1e-300, 1.0, 0.0, 0.0), (1.0, 1.0, 0.0, 1e39)] {
            assert_eq!(Intrinsics::new(fx, fy, cx, cy).unwrap_err().code(), "INVALID_INTRINSICS");
        }
        assert!(Intrinsics::from_k(&[1.0; 8]).is_err());
        assert!(Intrinsics::from_k(&[500.0, 3.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0]).is_err());
        let vp = Viewport { x: 0.0, y: 0.0, width: 640.0, height: 480.0 };
        assert!(Intrinsics::from_gl_projection(&[0.0; 16], vp).is_err());
        let mut ortho = [0f32; 16];
        ortho[0] = 1.0;
        ortho[5] = 1.0;
        ortho[10] = -1.0;
        ortho[15] = 1.0;
        assert!(Intrinsics::from_gl_projection(&ortho, vp).is_err());
        let p = lm().to_gl_projection(640.0, 480.0, 0.1, 5.0).unwrap();
        assert!(Intrinsics::from_gl_projection(&p, Viewport { width: 0.0, ..vp }).is_err());
        let mut nan = p;
        nan[0] = f32::NAN;
        assert!(Intrinsics::from_gl_projection(&nan, vp).is_err());
    }

    #[test]
    fn scaling_keeps_pixel_centres() {
        let k = lm();
        let half = k.scaled(0.5, 0.5).unwrap();
        // The ray through the centre of full-res pixel block (2u, 2v)..(2u+1, 2v+1) is the ray
        // through half-res pixel (u, v).
        let (u, v) = (100.0, 50.0);
        let full = k.unproject(2.0 * u + 0.5, 2.0 * v + 0.5, 1.0);
        let halfr = half.unproject(u, v, 1.0);
        assert!((full[0] - halfr[0]).abs() < 1e-12 && (full[1] - halfr[1]).abs() < 1e-12);
    }
}

/// Parses intrinsics from JSON in any of the shapes users have at hand:
/// `{"fx", "fy", "cx", "cy"}`, `{"K": [9 numbers, row-major]}`, `{"cam_K": [...]}` (BOP camera),
/// or a BOP `scene_camera.json` keyed by image id (the first entry, or `image_id` when given).
/// Also returns the BOP `depth_scale` (millimetres per depth unit) when present.
pub fn parse_intrinsics_json(text: &str, image_id: Option<&str>) -> Result<(Intrinsics, Option<f64>)> {
    let v: serde_json::Value =
        serde_json::from_str(text).map_err(|e| Error::InvalidIntrinsics(format!("not JSON: {e}")))?;
    fn one(v: &serde_json::Value) -> Option<Result<(Intrinsics, Option<f64>)>> {
        let obj = v.as_object()?;
        let scale = obj.get("depth_scale").and_then(|s| s.as_f64());
        let num = |k: &str| obj.get(k).and_then(|x| x.as_f64());
        if let (Some(fx), Some(fy), Some(cx), Some(cy)) = (num("fx"), num("fy"), num("cx"), num("cy")) {
            return Some(Intrinsics::new(fx, fy, cx, cy).map(|k| (k, scale)));
        }
        for key in ["K", "cam_K"] {
            if let Some(arr) = obj.get(key).and_then(|a| a.as_array()) {
                let k: Option<Vec<f64>> = arr.iter().map(|x| x.as_f64()).collect();
                return Some(match k {
                    Some(k) => Intrinsics::from_k(&k).map(|k| (k, scale)),
                    None => Err(Error::InvalidIntrinsics(format!("`{key}` must hold 9 numbers"))),
                });
            }
        }
        None
    }
    if let Some(r) = one(&v) {
        return r;
    }
    // A scene_camera.json: { "3": {cam_K, depth_scale}, ... }.
    if let Some(obj) = v.as_object() {
        let entry = match image_id {
            Some(id) => obj.get(id).or_else(|| obj.get(id.trim_start_matches('0'))),
            None => obj.values().next(),
        };
        if let Some(r) = entry.and_then(one) {
            return r;
        }
    }
    Err(Error::InvalidIntrinsics(
        "expected {fx, fy, cx, cy}, {K: [9]}, {cam_K: [9]} or a BOP scene_camera.json".into(),
    ))
}

#[cfg(test)]
mod json_tests {
    use super::*;

    #[test]
    fn parses_every_shape() {
        let (k, _) = parse_intrinsics_json(r#"{"fx": 500, "fy": 501, "cx": 320, "cy": 240}"#, None).unwrap();
        assert_eq!((k.fx, k.fy, k.cx, k.cy), (500.0, 501.0, 320.0, 240.0));
        let (k, _) = parse_intrinsics_json(r#"{"K": [500, 0, 320, 0, 501, 240, 0, 0, 1]}"#, None).unwrap();
        assert_eq!(k.fy, 501.0);
        let bop = r#"{"3": {"cam_K": [572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0], "depth_scale": 1.0},
                      "8": {"cam_K": [600, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0], "depth_scale": 0.1}}"#;
        let (k, s) = parse_intrinsics_json(bop, Some("000008")).unwrap();
        assert_eq!((k.fx, s), (600.0, Some(0.1)));
        let (k, s) = parse_intrinsics_json(bop, None).unwrap();
        assert_eq!((k.fx, s), (572.4114, Some(1.0)));
        for bad in [r#"{"fx": 0, "fy": 1, "cx": 0, "cy": 0}"#, "[1,2]", "nope", r#"{"K": [1, 2]}"#, r#"{"K": ["a"]}"#] {
            assert_eq!(parse_intrinsics_json(bad, None).unwrap_err().code(), "INVALID_INTRINSICS", "{bad}");
        }
    }
}
