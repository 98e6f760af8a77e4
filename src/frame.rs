//! `RgbdFrame`: one validated RGB-D input (the pipeline's only entry point), and decoding of
//! the image files users hand us (8-bit RGB/RGBA PNG or JPEG, 16-bit depth PNG).

use crate::camera::Intrinsics;
use crate::error::{Error, Result};

/// Largest accepted image side: guards allocations against hostile headers.
pub const MAX_SIDE: u32 = 8192;

/// An 8-bit RGB image, row-major H×W×3.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

/// A depth image in metres, row-major H×W; 0 means "no reading".
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<f32>,
}

fn check_size(width: u32, height: u32, what: &str) -> Result<usize> {
    if width == 0 || height == 0 || width > MAX_SIDE || height > MAX_SIDE {
        return Err(Error::SizeMismatch(format!(
            "{what} size {width}×{height} is outside 1..={MAX_SIDE} pixels per side"
        )));
    }
    Ok(width as usize * height as usize)
}

impl RgbImage {
    /// From interleaved 8-bit pixels with 3 (RGB) or 4 (RGBA; alpha dropped) channels.
    pub fn from_interleaved(width: u32, height: u32, channels: u32, data: &[u8]) -> Result<Self> {
        let n = check_size(width, height, "RGB image")?;
        if channels != 3 && channels != 4 {
            return Err(Error::InvalidImage(format!("RGB data must have 3 or 4 channels, got {channels}")));
        }
        if data.len() != n * channels as usize {
            return Err(Error::SizeMismatch(format!(
                "RGB buffer has {} bytes, expected {width}×{height}×{channels} = {}",
                data.len(),
                n * channels as usize
            )));
        }
        let data = if channels == 3 {
            data.to_vec()
        } else {
            data.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect()
        };
        Ok(Self { width, height, data })
    }

    /// Decodes an 8-bit PNG or JPEG (gray, RGB or RGBA; alpha dropped).
    pub fn decode(bytes: &[u8]) -> Result<Self> {
        let img = decode_image(bytes)?;
        use image::DynamicImage as D;
        match &img {
            D::ImageLuma8(_) | D::ImageLumaA8(_) | D::ImageRgb8(_) | D::ImageRgba8(_) => {}
            other => {
                return Err(Error::InvalidImage(format!(
                    "RGB image must be 8-bit per channel, got {:?}",
                    other.color()
                )));
            }
        }
        let rgb = img.to_rgb8();
        let (width, height) = rgb.dimensions();
        check_size(width, height, "RGB image")?;
        Ok(Self { width, height, data: rgb.into_raw() })
    }
}

impl DepthImage {
    /// From raw sensor units: metres = raw × `scale` (0 stays "no reading").
    pub fn from_u16(width: u32, height: u32, data: &[u16], scale: f32) -> Result<Self> {
        let n = check_size(width, height, "depth image")?;
        if !(scale.is_finite() && scale > 0.0) {
            return Err(Error::InvalidDepth(format!("depth scale must be positive and finite, got {scale}")));
        }
        if data.len() != n {
            return Err(Error::SizeMismatch(format!(
                "depth buffer has {} values, expected {width}×{height} = {n}",
                data.len()
            )));
        }
        // A finite scale can still overflow f32 metres (65535 × 1e35); the largest value decides.
        let max = data.iter().copied().max().unwrap_or(0);
        if !(max as f32 * scale).is_finite() {
            return Err(Error::InvalidDepth(format!("raw depth {max} × scale {scale} is not a finite distance in metres")));
        }
        Ok(Self { width, height, data: data.iter().map(|&d| d as f32 * scale).collect() })
    }

    /// From metres. Values must be finite and ≥ 0 (0 = no reading).
    pub fn from_metres(width: u32, height: u32, data: Vec<f32>) -> Result<Self> {
        let n = check_size(width, height, "depth image")?;
        if data.len() != n {
            return Err(Error::SizeMismatch(format!(
                "depth buffer has {} values, expected {width}×{height} = {n}",
                data.len()
            )));
        }
        if let Some((i, v)) = data.iter().enumerate().find(|(_, v)| !v.is_finite() || **v < 0.0) {
            return Err(Error::InvalidDepth(format!(
                "depth must be finite and ≥ 0 (pixel {i} is {v}); use 0 for missing readings"
            )));
        }
        Ok(Self { width, height, data })
    }

    /// Decodes a **16-bit** single-channel PNG; metres = value × `scale` (BOP/LineMOD: 0.001).
    /// 8-bit images are rejected: they cannot hold depth at useful precision.
    pub fn decode_png(bytes: &[u8], scale: f32) -> Result<Self> {
        let img = decode_image(bytes)?;
        match img {
            image::DynamicImage::ImageLuma16(buf) => {
                let (w, h) = buf.dimensions();
                Self::from_u16(w, h, buf.as_raw(), scale)
            }
            other => Err(Error::InvalidImage(format!(
                "depth image must be a 16-bit single-channel PNG, got {:?}",
                other.color()
            ))),
        }
    }
}

/// Decodes with size limits checked before any large allocation.
fn decode_image(bytes: &[u8]) -> Result<image::DynamicImage> {
    let mut reader = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| Error::InvalidImage(e.to_string()))?;
    if reader.format().is_none() {
        return Err(Error::InvalidImage("not a PNG or JPEG image".into()));
    }
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_SIDE);
    limits.max_image_height = Some(MAX_SIDE);
    limits.max_alloc = Some(512 * 1024 * 1024);
    reader.limits(limits);
    reader.decode().map_err(|e| Error::InvalidImage(e.to_string()))
}

/// A validated RGB-D frame: RGB and depth of the same size, registered to one camera.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbdFrame {
    rgb: RgbImage,
    depth: DepthImage,
    intrinsics: Intrinsics,
}

impl RgbdFrame {
    /// Checks that sizes agree and intrinsics are valid.
    pub fn new(rgb: RgbImage, depth: DepthImage, intrinsics: Intrinsics) -> Result<Self> {
        intrinsics.validate()?;
        if rgb.width != depth.width || rgb.height != depth.height {
            return Err(Error::SizeMismatch(format!(
                "RGB is {}×{} but depth is {}×{}",
                rgb.width, rgb.height, depth.width, depth.height
            )));
        }
        if rgb.data.len() != rgb.width as usize * rgb.height as usize * 3 {
            return Err(Error::SizeMismatch("RGB buffer does not match its size".into()));
        }
        if depth.data.len() != depth.width as usize * depth.height as usize {
            return Err(Error::SizeMismatch("depth buffer does not match its size".into()));
        }
        Ok(Self { rgb, depth, intrinsics })
    }

    pub fn width(&self) -> u32 {
        self.rgb.width
    }

    pub fn rgb(&self) -> &RgbImage {
        &self.rgb
    }

    pub fn depth(&self) -> &DepthImage {
        &self.depth
    }

    pub fn intrinsics(&self) -> &Intrinsics {
        &self.intrinsics
    }

    pub fn height(&self) -> u32 {
        self.rgb.height
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png_bytes(img: image::DynamicImage) -> Vec<u8> {
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Png).unwrap();
        out.into_inner()
    }

    #[test]
    fn decodes_16_bit_depth_with_scale() {
        let buf = image::ImageBuffer::<image::Luma<u16>, _>::from_raw(3, 2, vec![0u16, 1000, 65535, 1, 2, 3]).unwrap();
        let d = DepthImage::decode_png(&png_bytes(image::DynamicImage::ImageLuma16(buf)), 0.001).unwrap();
        assert_eq!((d.width, d.height), (3, 2));
        assert_eq!(d.data[0], 0.0);
        assert!((d.data[1] - 1.0).abs() < 1e-6);
        assert!((d.data[2] - 65.535).abs() < 1e-4);
    }

    #[test]
    fn rejects_8_bit_depth_and_non_images() {
        let buf = image::GrayImage::from_raw(2, 2, vec![1, 2, 3, 4]).unwrap();
        let e = DepthImage::decode_png(&png_bytes(image::DynamicImage::ImageLuma8(buf)), 0.001).unwrap_err();
        assert_eq!(e.code(), "INVALID_IMAGE");
        assert_eq!(DepthImage::decode_png(b"not an image", 0.001).unwrap_err().code(), "INVALID_IMAGE");
        assert_eq!(RgbImage::decode(&[0x89, b'P', b'N', b'G', 0, 0]).unwrap_err().code(), "INVALID_IMAGE");
    }

    #[test]
    fn decodes_rgba_png_and_drops_alpha() {
        let buf = image::RgbaImage::from_raw(1, 2, vec![1, 2, 3, 4, 5, 6, 7, 8]).unwrap();
        let img = RgbImage::decode(&png_bytes(image::DynamicImage::ImageRgba8(buf))).unwrap();
        assert_eq!(img.data, vec![1, 2, 3, 5, 6, 7]);
        let jpeg = {
            let rgb = image::RgbImage::from_pixel(8, 8, image::Rgb([200, 100, 50]));
            let mut out = std::io::Cursor::new(Vec::new());
            image::DynamicImage::ImageRgb8(rgb).write_to(&mut out, image::ImageFormat::Jpeg).unwrap();
            out.into_inner()
        };
        let img = RgbImage::decode(&jpeg).unwrap();
        assert_eq!((img.width, img.height), (8, 8));
        assert!((img.data[0] as i32 - 200).abs() <= 3);
    }

    #[test]
    fn validates_frames() {
        let k = Intrinsics::new(500.0, 500.0, 2.0, 1.5).unwrap();
        let rgb = RgbImage::from_interleaved(4, 3, 3, &[0; 36]).unwrap();
        let depth = DepthImage::from_metres(4, 3, vec![0.5; 12]).unwrap();
        assert!(RgbdFrame::new(rgb.clone(), depth.clone(), k).is_ok());
        let small = DepthImage::from_metres(4, 2, vec![0.5; 8]).unwrap();
        assert_eq!(RgbdFrame::new(rgb.clone(), small, k).unwrap_err().code(), "SIZE_MISMATCH");
        let bad_k = Intrinsics { fx: 0.0, ..k };
        assert_eq!(RgbdFrame::new(rgb, depth, bad_k).unwrap_err().code(), "INVALID_INTRINSICS");
        for v in [f32::NAN, f32::INFINITY, -1.0] {
            let mut d = vec![0.5; 12];
            d[5] = v;
            assert_eq!(DepthImage::from_metres(4, 3, d).unwrap_err().code(), "INVALID_DEPTH");
        }
        assert_eq!(DepthImage::from_u16(4, 3, &[1; 12], 0.0).unwrap_err().code(), "INVALID_DEPTH");
        assert_eq!(DepthImage::from_u16(4, 3, &[1; 11], 0.001).unwrap_err().code(), "SIZE_MISMATCH");
        // A finite scale whose product overflows f32.
        assert_eq!(DepthImage::from_u16(4, 3, &[65535; 12], 1e35).unwrap_err().code(), "INVALID_DEPTH");
        assert_eq!(RgbImage::from_interleaved(0, 3, 3, &[]).unwrap_err().code(), "SIZE_MISMATCH");
        assert_eq!(RgbImage::from_interleaved(1, 1, 2, &[0, 0]).unwrap_err().code(), "INVALID_IMAGE");
        let rgba = RgbImage::from_interleaved(1, 1, 4, &[9, 8, 7, 6]).unwrap();
        assert_eq!(rgba.data, vec![9, 8, 7]);
    }
}
