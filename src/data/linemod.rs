//! LineMOD as preprocessed for DenseFusion / MaskedFusion (`Linemod_preprocessed/`):
//! `data/NN/{rgb, depth, mask}/NNNN.png`, `data/NN/gt.yml`, `data/NN/{train, test}.txt`,
//! `models/obj_NN.ply`, `models/models_info.yml` — all in millimetres, converted to metres here.
//!
//! Like the released dataset code, each frame of folder `NN` yields the annotation whose
//! `obj_id == NN` (folder 02 lists several objects) and the fixed LineMOD intrinsics; its mask is
//! `mask[:, :, 0] == 255`.

use super::bop::{BopBox, Sample, SampleObject, mask_box};
use super::models::{ModelInfo, ObjectModel, parse_models_info};
use super::{read_bytes, read_text, yaml};
use crate::camera::Intrinsics;
use crate::error::{Error, Result};
use crate::frame::{DepthImage, RgbImage};
use crate::mesh::Mesh;
use crate::pose::Pose;
use crate::preprocess::Mask;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The LineMOD camera (640×480), as in the released code.
pub const LINEMOD_INTRINSICS: Intrinsics = Intrinsics { fx: 572.4114, fy: 573.57043, cx: 325.2611, cy: 242.04899 };

/// The 13 objects of the LineMOD evaluation.
pub const LINEMOD_OBJECTS: [u32; 13] = [1, 2, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14, 15];

/// Which frame list of an object folder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Split {
    Train,
    Test,
}

/// One annotation of `gt.yml`.
#[derive(Debug, Clone, PartialEq)]
pub struct LinemodGt {
    pub obj_id: u32,
    /// Model → camera, metres.
    pub pose: Pose,
    /// `obj_bb` as written (`[x, y, w, h]`).
    pub obj_bb: BopBox,
}

/// The dataset root (`Linemod_preprocessed`).
#[derive(Debug, Clone)]
pub struct Linemod {
    root: PathBuf,
}

/// One object folder `data/NN` with its parsed `gt.yml`.
#[derive(Debug, Clone)]
pub struct LinemodSequence {
    dir: PathBuf,
    obj_id: u32,
    gt: BTreeMap<u32, Vec<LinemodGt>>,
}

fn num(v: &serde_json::Value, what: &str, path: &Path) -> Result<f64> {
    v.as_f64().ok_or_else(|| Error::InvalidArgument(format!("{}: `{what}` is not a number", path.display())))
}

fn nums(v: &serde_json::Value, what: &str, path: &Path) -> Result<Vec<f64>> {
    v.as_array()
        .ok_or_else(|| Error::InvalidArgument(format!("{}: `{what}` is not a list", path.display())))?
        .iter()
        .map(|x| num(x, what, path))
        .collect()
}

/// Parses the text of a `gt.yml` (frame id → list of annotations).
pub fn parse_gt_yml(text: &str, path: &Path) -> Result<BTreeMap<u32, Vec<LinemodGt>>> {
    let v = yaml::parse(text).map_err(|e| Error::InvalidArgument(format!("{}: {e}", path.display())))?;
    let map = v.as_object().ok_or_else(|| Error::InvalidArgument(format!("{}: not a mapping", path.display())))?;
    let mut out = BTreeMap::new();
    for (k, list) in map {
        let frame: u32 =
            k.parse().map_err(|_| Error::InvalidArgument(format!("{}: frame id `{k}` is not a number", path.display())))?;
        let list = list.as_array().ok_or_else(|| Error::InvalidArgument(format!("{}: frame {k} is not a list", path.display())))?;
        let mut entries = Vec::new();
        for e in list {
            let pose = super::pose_from_mm(&nums(&e["cam_R_m2c"], "cam_R_m2c", path)?, &nums(&e["cam_t_m2c"], "cam_t_m2c", path)?)?;
            let bb = nums(&e["obj_bb"], "obj_bb", path)?;
            if bb.len() != 4 {
                return Err(Error::InvalidArgument(format!("{}: obj_bb needs 4 numbers", path.display())));
            }
            let obj_bb = BopBox { x: bb[0] as i64, y: bb[1] as i64, w: bb[2] as i64, h: bb[3] as i64 };
            entries.push(LinemodGt { obj_id: num(&e["obj_id"], "obj_id", path)? as u32, pose, obj_bb });
        }
        out.insert(frame, entries);
    }
    Ok(out)
}

impl Linemod {
    /// Checks that `root` has `data/` and `models/`.
    pub fn open(root: &Path) -> Result<Self> {
        for sub in ["data", "models"] {
            if !root.join(sub).is_dir() {
                return Err(Error::Io(format!("{}: no `{sub}/` folder (expected Linemod_preprocessed)", root.display())));
            }
        }
        Ok(Self { root: root.to_path_buf() })
    }

    /// Object ids with a `data/NN` folder, ascending.
    pub fn objects(&self) -> Result<Vec<u32>> {
        let dir = self.root.join("data");
        let mut ids: Vec<u32> = std::fs::read_dir(&dir)
            .map_err(|e| Error::Io(format!("{}: {e}", dir.display())))?
            .filter_map(|e| e.ok()?.file_name().to_string_lossy().parse().ok())
            .collect();
        ids.sort_unstable();
        Ok(ids)
    }

    /// Parses `data/NN/gt.yml`.
    pub fn sequence(&self, obj_id: u32) -> Result<LinemodSequence> {
        let dir = self.root.join(format!("data/{obj_id:02}"));
        let path = dir.join("gt.yml");
        let gt = parse_gt_yml(&read_text(&path)?, &path)?;
        Ok(LinemodSequence { dir, obj_id, gt })
    }

    /// `models/models_info.yml`, in metres.
    pub fn models_info(&self) -> Result<BTreeMap<u32, ModelInfo>> {
        let path = self.root.join("models/models_info.yml");
        let v = yaml::parse(&read_text(&path)?).map_err(|e| Error::InvalidArgument(format!("{}: {e}", path.display())))?;
        parse_models_info(&v.to_string(), &path)
    }

    /// `models/obj_NN.ply` in metres, with its info.
    pub fn model(&self, obj_id: u32) -> Result<ObjectModel> {
        let path = self.root.join(format!("models/obj_{obj_id:02}.ply"));
        let mesh = Mesh::from_ply(&read_bytes(&path)?)
            .map_err(|e| Error::InvalidArgument(format!("{}: {e}", path.display())))?
            .scaled(0.001);
        let info = match self.models_info()?.remove(&obj_id) {
            Some(i) => i,
            None => ModelInfo::from_mesh(&mesh)?,
        };
        Ok(ObjectModel { obj_id, name: None, mesh, info })
    }
}

impl LinemodSequence {
    pub fn obj_id(&self) -> u32 {
        self.obj_id
    }

    /// Frame ids of `train.txt` / `test.txt`, in file order.
    pub fn frames(&self, split: Split) -> Result<Vec<u32>> {
        let path = self.dir.join(match split {
            Split::Train => "train.txt",
            Split::Test => "test.txt",
        });
        read_text(&path)?
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .map(|l| l.parse().map_err(|_| Error::InvalidArgument(format!("{}: bad frame id `{l}`", path.display()))))
            .collect()
    }

    /// The annotation of this folder's object in a frame.
    pub fn gt(&self, frame: u32) -> Result<&LinemodGt> {
        self.gt
            .get(&frame)
            .and_then(|l| l.iter().find(|g| g.obj_id == self.obj_id))
            .ok_or_else(|| Error::InvalidArgument(format!("{}: frame {frame} has no obj_id {}", self.dir.display(), self.obj_id)))
    }

    /// RGB, depth (mm → m), the fixed intrinsics and the one annotated object with its mask.
    pub fn sample(&self, frame: u32) -> Result<Sample> {
        let gt = self.gt(frame)?;
        let rgb = RgbImage::decode(&read_bytes(&self.dir.join(format!("rgb/{frame:04}.png")))?)?;
        let depth = DepthImage::decode_png(&read_bytes(&self.dir.join(format!("depth/{frame:04}.png")))?, 0.001)?;
        let mask_path = self.dir.join(format!("mask/{frame:04}.png"));
        let img = image::load_from_memory(&read_bytes(&mask_path)?)
            .map_err(|e| Error::InvalidImage(format!("{}: {e}", mask_path.display())))?;
        let (w, h) = (img.width(), img.height());
        if (w, h) != (rgb.width, rgb.height) || (w, h) != (depth.width, depth.height) {
            return Err(Error::SizeMismatch(format!("frame {frame}: rgb, depth and mask sizes differ")));
        }
        // The reference tests channel 0 against 255 (`ma.masked_equal(label, 255)[..., 0]`).
        let first: Vec<u8> = match img {
            image::DynamicImage::ImageLuma8(b) => b.into_raw(),
            other => other.to_rgb8().into_raw().chunks_exact(3).map(|p| p[0]).collect(),
        };
        let mask = Mask::new(w as usize, h as usize, first.iter().map(|&v| if v == 255 { 255 } else { 0 }).collect())?;
        let object = SampleObject {
            gt_index: 0,
            obj_id: self.obj_id,
            pose: gt.pose,
            bbox_visib: mask_box(&mask),
            mask,
            visib_fract: None,
            bbox_obj: Some(gt.obj_bb),
        };
        Ok(Sample { image_id: frame, rgb, depth, intrinsics: LINEMOD_INTRINSICS, objects: vec![object] })
    }
}
