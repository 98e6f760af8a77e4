//! BOP scene reader (bop_toolkit's `docs/bop_datasets_format.md`): `scene_camera.json`,
//! `scene_gt.json`, `scene_gt_info.json`, `rgb/`, `depth/` and per-instance
//! `mask_visib/IMID_GTID.png` — or, as in `../shared/data/lmo-dev`, one `label/IMID.png` holding
//! the object id per pixel.
//!
//! Units are converted here, once: poses and depth in metres (depth PNG × `depth_scale` = mm).
//! Boxes keep BOP's `[x, y, w, h]` with `w = x_max − x_min` (no +1), see [`BopBox`].

use super::{parse_json, read_bytes, read_text};
use crate::camera::Intrinsics;
use crate::error::{Error, Result};
use crate::frame::{DepthImage, RgbImage, RgbdFrame};
use crate::pose::Pose;
use crate::preprocess::{BBox, Mask};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A BOP box `[x, y, w, h]`: (x, y) the top-left pixel, `w = x_max − x_min`, `h = y_max − y_min`
/// (inclusive extremes, so **no +1**). `bbox_obj` may extend outside the image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BopBox {
    pub x: i64,
    pub y: i64,
    pub w: i64,
    pub h: i64,
}

impl BopBox {
    /// From the file form; BOP's `[-1, -1, -1, -1]` (empty mask) gives `None`.
    pub fn from_array(a: [i64; 4]) -> Option<Self> {
        if a == [-1, -1, -1, -1] || a[2] < 0 || a[3] < 0 {
            return None;
        }
        Some(Self { x: a[0], y: a[1], w: a[2], h: a[3] })
    }

    /// The file form; `None` gives `[-1, -1, -1, -1]`.
    pub fn to_array(b: Option<Self>) -> [i64; 4] {
        b.map(|b| [b.x, b.y, b.w, b.h]).unwrap_or([-1; 4])
    }

    /// The box of inclusive pixel extremes (columns `x_min..=x_max`, rows `y_min..=y_max`).
    pub fn from_extremes(x_min: i64, x_max: i64, y_min: i64, y_max: i64) -> Self {
        Self { x: x_min, y: y_min, w: x_max - x_min, h: y_max - y_min }
    }

    /// The crate's half-open box `(rmin, rmax, cmin, cmax)` covering the same pixels.
    pub fn to_bbox(&self) -> BBox {
        BBox { rmin: self.y, rmax: self.y + self.h + 1, cmin: self.x, cmax: self.x + self.w + 1 }
    }
}

/// The camera of one image.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneCamera {
    pub intrinsics: Intrinsics,
    /// Millimetres per depth-image unit (BOP `depth_scale`; 1.0 when absent).
    pub depth_scale: f64,
    /// World → camera (`cam_R_w2c`, `cam_t_w2c`), when given; metres.
    pub world_to_camera: Option<Pose>,
}

/// One annotated instance of `scene_gt.json`.
#[derive(Debug, Clone, PartialEq)]
pub struct GtInstance {
    pub obj_id: u32,
    /// Model → camera, metres.
    pub pose: Pose,
}

/// One entry of `scene_gt_info.json` (same order as `scene_gt.json`).
#[derive(Debug, Clone, PartialEq)]
pub struct GtInfo {
    pub bbox_obj: Option<BopBox>,
    pub bbox_visib: Option<BopBox>,
    pub px_count_all: u64,
    pub px_count_valid: u64,
    pub px_count_visib: u64,
    pub visib_fract: f64,
}

/// One visible-or-not annotated object of a [`Sample`].
#[derive(Debug, Clone, PartialEq)]
pub struct SampleObject {
    /// Index in the image's `scene_gt.json` list (the `GTID` of `mask_visib/IMID_GTID.png`).
    pub gt_index: usize,
    pub obj_id: u32,
    /// Model → camera, metres.
    pub pose: Pose,
    /// Visible pixels (255 inside).
    pub mask: Mask,
    /// `px_count_visib / px_count_all` from `scene_gt_info.json`, when the scene has one.
    pub visib_fract: Option<f64>,
    /// Box of the visible pixels, computed from `mask` (`None` when nothing is visible).
    pub bbox_visib: Option<BopBox>,
    /// Box of the full silhouette, from `scene_gt_info.json` (LineMOD: `obj_bb`).
    pub bbox_obj: Option<BopBox>,
}

/// One image with its annotations, in library units.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    pub image_id: u32,
    pub rgb: RgbImage,
    /// Metres, 0 = no reading.
    pub depth: DepthImage,
    pub intrinsics: Intrinsics,
    pub objects: Vec<SampleObject>,
}

impl Sample {
    /// The pipeline's input frame (validates sizes).
    pub fn frame(&self) -> Result<RgbdFrame> {
        RgbdFrame::new(self.rgb.clone(), self.depth.clone(), self.intrinsics)
    }
}

#[derive(Deserialize)]
struct RawCamera {
    #[serde(rename = "cam_K")]
    cam_k: Vec<f64>,
    #[serde(default)]
    depth_scale: Option<f64>,
    #[serde(default)]
    #[serde(rename = "cam_R_w2c")]
    cam_r_w2c: Option<Vec<f64>>,
    #[serde(default)]
    cam_t_w2c: Option<Vec<f64>>,
}

#[derive(Deserialize)]
struct RawGt {
    obj_id: u32,
    #[serde(rename = "cam_R_m2c")]
    cam_r_m2c: Vec<f64>,
    cam_t_m2c: Vec<f64>,
}

#[derive(Deserialize)]
struct RawGtInfo {
    bbox_obj: [i64; 4],
    bbox_visib: [i64; 4],
    #[serde(default)]
    px_count_all: u64,
    #[serde(default)]
    px_count_valid: u64,
    #[serde(default)]
    px_count_visib: u64,
    #[serde(default)]
    visib_fract: f64,
}

fn image_key(key: &str, file: &Path) -> Result<u32> {
    key.trim()
        .parse()
        .map_err(|_| Error::InvalidArgument(format!("{}: image id `{key}` is not a number", file.display())))
}

/// A BOP scene folder (`SPLIT/SCENE`): the JSON annotations, read on open; images on demand.
#[derive(Debug, Clone)]
pub struct BopScene {
    dir: PathBuf,
    cameras: BTreeMap<u32, SceneCamera>,
    gt: BTreeMap<u32, Vec<GtInstance>>,
    info: Option<BTreeMap<u32, Vec<GtInfo>>>,
}

impl BopScene {
    /// Reads `scene_camera.json` and `scene_gt.json` (required) and `scene_gt_info.json` (optional).
    pub fn open(dir: &Path) -> Result<Self> {
        let cam_path = dir.join("scene_camera.json");
        let raw: BTreeMap<String, RawCamera> = parse_json(&read_text(&cam_path)?, &cam_path)?;
        let mut cameras = BTreeMap::new();
        for (k, c) in raw {
            let id = image_key(&k, &cam_path)?;
            let intrinsics = Intrinsics::from_k(&c.cam_k)?;
            let depth_scale = c.depth_scale.unwrap_or(1.0);
            if !(depth_scale.is_finite() && depth_scale > 0.0) {
                return Err(Error::InvalidDepth(format!("{}: image {id}: depth_scale {depth_scale}", cam_path.display())));
            }
            let world_to_camera = match (c.cam_r_w2c, c.cam_t_w2c) {
                (Some(r), Some(t)) => Some(super::pose_from_mm(&r, &t)?),
                _ => None,
            };
            cameras.insert(id, SceneCamera { intrinsics, depth_scale, world_to_camera });
        }
        let gt_path = dir.join("scene_gt.json");
        let raw: BTreeMap<String, Vec<RawGt>> = parse_json(&read_text(&gt_path)?, &gt_path)?;
        let mut gt = BTreeMap::new();
        for (k, list) in raw {
            let id = image_key(&k, &gt_path)?;
            let inst = list
                .iter()
                .map(|g| {
                    let pose = super::pose_from_mm(&g.cam_r_m2c, &g.cam_t_m2c)
                        .map_err(|e| Error::InvalidPose(format!("{}: image {id}: {e}", gt_path.display())))?;
                    Ok(GtInstance { obj_id: g.obj_id, pose })
                })
                .collect::<Result<Vec<_>>>()?;
            gt.insert(id, inst);
        }
        let info_path = dir.join("scene_gt_info.json");
        let info = if info_path.is_file() {
            let raw: BTreeMap<String, Vec<RawGtInfo>> = parse_json(&read_text(&info_path)?, &info_path)?;
            let mut info = BTreeMap::new();
            for (k, list) in raw {
                let id = image_key(&k, &info_path)?;
                let n_gt = gt.get(&id).map(Vec::len).unwrap_or(0);
                if list.len() != n_gt {
                    return Err(Error::InvalidArgument(format!(
                        "{}: image {id} has {} entries, scene_gt.json {n_gt}",
                        info_path.display(),
                        list.len()
                    )));
                }
                let entries = list
                    .into_iter()
                    .map(|r| GtInfo {
                        bbox_obj: BopBox::from_array(r.bbox_obj),
                        bbox_visib: BopBox::from_array(r.bbox_visib),
                        px_count_all: r.px_count_all,
                        px_count_valid: r.px_count_valid,
                        px_count_visib: r.px_count_visib,
                        visib_fract: r.visib_fract,
                    })
                    .collect();
                info.insert(id, entries);
            }
            Some(info)
        } else {
            None
        };
        Ok(Self { dir: dir.to_path_buf(), cameras, gt, info })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Image ids of `scene_camera.json`, ascending (BOP ids need not be contiguous).
    pub fn image_ids(&self) -> Vec<u32> {
        self.cameras.keys().copied().collect()
    }

    pub fn camera(&self, image_id: u32) -> Result<&SceneCamera> {
        self.cameras
            .get(&image_id)
            .ok_or_else(|| Error::InvalidArgument(format!("{}: no camera for image {image_id}", self.dir.display())))
    }

    /// Annotated instances of an image (empty when it has none).
    pub fn gt(&self, image_id: u32) -> &[GtInstance] {
        self.gt.get(&image_id).map(Vec::as_slice).unwrap_or(&[])
    }

    /// `scene_gt_info.json` entries of an image, in `scene_gt.json` order.
    pub fn gt_info(&self, image_id: u32) -> Option<&[GtInfo]> {
        self.info.as_ref().and_then(|m| m.get(&image_id)).map(Vec::as_slice)
    }

    /// `rgb/IMID.png`, else `.jpg` (BOP's PBR renders use JPEG).
    pub fn rgb_path(&self, image_id: u32) -> PathBuf {
        let png = self.dir.join(format!("rgb/{image_id:06}.png"));
        if png.is_file() { png } else { self.dir.join(format!("rgb/{image_id:06}.jpg")) }
    }

    pub fn depth_path(&self, image_id: u32) -> PathBuf {
        self.dir.join(format!("depth/{image_id:06}.png"))
    }

    /// The lmo-dev style label map (`label/IMID.png`, 8- or 16-bit, value = obj_id), if present.
    pub fn labels(&self, image_id: u32) -> Result<Option<(u32, u32, Vec<u16>)>> {
        let path = self.dir.join(format!("label/{image_id:06}.png"));
        if !path.is_file() {
            return Ok(None);
        }
        read_label_png(&path).map(Some)
    }

    /// RGB, depth (metres), intrinsics and every annotated instance with its visible mask.
    pub fn sample(&self, image_id: u32) -> Result<Sample> {
        let cam = self.camera(image_id)?;
        let rgb = RgbImage::decode(&read_bytes(&self.rgb_path(image_id))?)?;
        let depth = DepthImage::decode_png(&read_bytes(&self.depth_path(image_id))?, (cam.depth_scale / 1000.0) as f32)?;
        if (rgb.width, rgb.height) != (depth.width, depth.height) {
            return Err(Error::SizeMismatch(format!(
                "image {image_id}: rgb {}×{}, depth {}×{}",
                rgb.width, rgb.height, depth.width, depth.height
            )));
        }
        let (w, h) = (rgb.width, rgb.height);
        let gt = self.gt(image_id);
        let info = self.gt_info(image_id);
        let labels = if self.dir.join("mask_visib").is_dir() { None } else { self.labels(image_id)? };
        if let Some((lw, lh, _)) = &labels {
            if (*lw, *lh) != (w, h) {
                return Err(Error::SizeMismatch(format!("image {image_id}: label {lw}×{lh}, rgb {w}×{h}")));
            }
        }
        let mut objects = Vec::with_capacity(gt.len());
        for (i, g) in gt.iter().enumerate() {
            let mask = match &labels {
                Some((_, _, l)) => {
                    if gt.iter().filter(|o| o.obj_id == g.obj_id).count() > 1 {
                        return Err(Error::InvalidMask(format!(
                            "image {image_id}: a label map cannot separate the instances of object {}",
                            g.obj_id
                        )));
                    }
                    let id = g.obj_id as u16;
                    let data = l.iter().map(|&v| if v == id && g.obj_id <= u16::MAX as u32 { 255 } else { 0 }).collect();
                    Mask::new(w as usize, h as usize, data)?
                }
                None => {
                    let path = self.dir.join(format!("mask_visib/{image_id:06}_{i:06}.png"));
                    let (mw, mh, data) = read_label_png(&path)?;
                    if (mw, mh) != (w, h) {
                        return Err(Error::SizeMismatch(format!("{}: {mw}×{mh}, rgb {w}×{h}", path.display())));
                    }
                    Mask::new(w as usize, h as usize, data.iter().map(|&v| if v > 0 { 255 } else { 0 }).collect())?
                }
            };
            let entry = info.and_then(|e| e.get(i));
            objects.push(SampleObject {
                gt_index: i,
                obj_id: g.obj_id,
                pose: g.pose,
                bbox_visib: mask_box(&mask),
                mask,
                visib_fract: entry.map(|e| e.visib_fract),
                bbox_obj: entry.and_then(|e| e.bbox_obj),
            });
        }
        Ok(Sample { image_id, rgb, depth, intrinsics: cam.intrinsics, objects })
    }
}

/// The BOP box of a mask's inside pixels (`None` when empty).
pub fn mask_box(mask: &Mask) -> Option<BopBox> {
    let w = mask.width();
    let (mut x0, mut x1, mut y0, mut y1) = (usize::MAX, 0, usize::MAX, 0);
    for (i, &v) in mask.data().iter().enumerate() {
        if v != 0 {
            let (x, y) = (i % w, i / w);
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    (x0 != usize::MAX).then(|| BopBox::from_extremes(x0 as i64, x1 as i64, y0 as i64, y1 as i64))
}

/// A single-channel 8- or 16-bit PNG as u16 values (label maps and masks).
pub fn read_label_png(path: &Path) -> Result<(u32, u32, Vec<u16>)> {
    let img = image::load_from_memory(&read_bytes(path)?)
        .map_err(|e| Error::InvalidImage(format!("{}: {e}", path.display())))?;
    let (w, h) = (img.width(), img.height());
    let data = match img {
        image::DynamicImage::ImageLuma8(b) => b.into_raw().into_iter().map(u16::from).collect(),
        image::DynamicImage::ImageLuma16(b) => b.into_raw(),
        // Some tools save masks as RGB; channel 0 carries the value.
        image::DynamicImage::ImageRgb8(b) => b.into_raw().chunks_exact(3).map(|p| p[0] as u16).collect(),
        other => {
            return Err(Error::InvalidImage(format!(
                "{}: expected a single-channel 8/16-bit PNG, got {:?}",
                path.display(),
                other.color()
            )));
        }
    };
    Ok((w, h, data))
}

/// The scene folders (numeric names) of a BOP split folder, ascending.
pub fn scene_dirs(split: &Path) -> Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(split).map_err(|e| Error::Io(format!("{}: {e}", split.display())))?;
    let mut dirs: Vec<(u64, PathBuf)> = Vec::new();
    for e in entries {
        let e = e.map_err(|e| Error::Io(e.to_string()))?;
        if let Ok(n) = e.file_name().to_string_lossy().parse::<u64>() {
            if e.path().join("scene_gt.json").is_file() {
                dirs.push((n, e.path()));
            }
        }
    }
    dirs.sort();
    Ok(dirs.into_iter().map(|(_, p)| p).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boxes_follow_bop_conventions() {
        assert_eq!(BopBox::from_array([-1, -1, -1, -1]), None);
        let b = BopBox::from_array([674, 173, 97, 92]).unwrap();
        assert_eq!(BopBox::to_array(Some(b)), [674, 173, 97, 92]);
        assert_eq!(BopBox::to_array(None), [-1; 4]);
        // One pixel: w = h = 0 and the half-open box covers exactly it.
        let one = BopBox::from_extremes(5, 5, 7, 7);
        assert_eq!((one.w, one.h), (0, 0));
        assert_eq!(one.to_bbox().to_array(), [7, 8, 5, 6]);
        let mut m = vec![0u8; 12];
        m[4 * 1 + 2] = 255;
        m[4 * 2 + 3] = 255;
        let mask = Mask::new(4, 3, m).unwrap();
        assert_eq!(mask_box(&mask), Some(BopBox { x: 2, y: 1, w: 1, h: 1 }));
        assert_eq!(mask_box(&Mask::new(2, 2, vec![0; 4]).unwrap()), None);
    }
}
