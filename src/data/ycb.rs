//! YCB-Video frames: `data/NNNN/XXXXXX-{color, depth, label}.png` and `-meta.mat`
//! (`cls_indexes` 1-based = label values, `poses` 3×4×N `[R|t]` model → camera in metres,
//! `factor_depth` raw units per metre, `intrinsic_matrix`). Models: `models/<class>/points.xyz`
//! (metres). Read through the crate's own MAT-file reader ([`super::mat5`]).

use super::bop::{Sample, SampleObject, mask_box, read_label_png};
use super::mat5::{self, MatValue};
use super::read_bytes;
use crate::camera::Intrinsics;
use crate::error::{Error, Result};
use crate::frame::{DepthImage, RgbImage};
use crate::pose::Pose;
use crate::preprocess::Mask;
use std::path::{Path, PathBuf};

/// The camera of the videos below 0060, the test set and the synthetic data.
pub const YCB_CAMERA_1: Intrinsics = Intrinsics { fx: 1066.778, fy: 1067.487, cx: 312.9869, cy: 241.3109 };
/// The camera of videos 0060 and above.
pub const YCB_CAMERA_2: Intrinsics = Intrinsics { fx: 1077.836, fy: 1078.189, cx: 323.7872, cy: 279.6921 };

/// Classes evaluated with ADD-S (0-based: bowl, wood_block, large_clamp, extra_large_clamp,
/// foam_brick).
pub const YCB_SYMMETRIC: [u32; 5] = [12, 15, 18, 19, 20];

/// The parsed `-meta.mat` of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct YcbMeta {
    /// 1-based class ids, equal to the label image values.
    pub cls_indexes: Vec<u32>,
    /// Model → camera per listed class, metres.
    pub poses: Vec<Pose>,
    /// Raw depth units per metre (10000 in YCB-Video).
    pub factor_depth: f64,
    pub intrinsics: Intrinsics,
}

fn var<'a>(vars: &'a std::collections::BTreeMap<String, MatValue>, name: &str) -> Result<&'a MatValue> {
    vars.get(name).ok_or_else(|| Error::InvalidArgument(format!("meta.mat: no `{name}`")))
}

/// Parses a `-meta.mat`.
pub fn parse_meta(bytes: &[u8]) -> Result<YcbMeta> {
    let vars = mat5::parse(bytes)?;
    let bad = |m: &str| Error::InvalidArgument(format!("meta.mat: {m}"));
    let (_, cls) = var(&vars, "cls_indexes")?.numeric().ok_or_else(|| bad("cls_indexes is not numeric"))?;
    let cls_indexes: Vec<u32> = cls.iter().map(|&c| c as u32).collect();
    let poses_v = var(&vars, "poses")?;
    let (dims, _) = poses_v.numeric().ok_or_else(|| bad("poses is not numeric"))?;
    if dims.len() < 2 || dims[0] != 3 || dims[1] != 4 {
        return Err(bad(&format!("poses must be 3×4×N, got {dims:?}")));
    }
    let n = dims.get(2).copied().unwrap_or(1);
    if n != cls_indexes.len() {
        return Err(bad(&format!("{n} poses for {} classes", cls_indexes.len())));
    }
    let mut poses = Vec::with_capacity(n);
    for i in 0..n {
        let g = |r: usize, c: usize| poses_v.at(&[r, c, i]).unwrap_or(f64::NAN);
        let rotation = [[g(0, 0), g(0, 1), g(0, 2)], [g(1, 0), g(1, 1), g(1, 2)], [g(2, 0), g(2, 1), g(2, 2)]];
        poses.push(Pose::from_rotation(rotation, [g(0, 3), g(1, 3), g(2, 3)])?);
    }
    let factor_depth = var(&vars, "factor_depth")?.at(&[0, 0]).ok_or_else(|| bad("factor_depth is empty"))?;
    if !(factor_depth.is_finite() && factor_depth > 0.0) {
        return Err(Error::InvalidDepth(format!("meta.mat: factor_depth {factor_depth}")));
    }
    let k = var(&vars, "intrinsic_matrix")?;
    let km: Vec<f64> = (0..9).map(|i| k.at(&[i / 3, i % 3]).unwrap_or(f64::NAN)).collect();
    Ok(YcbMeta { cls_indexes, poses, factor_depth, intrinsics: Intrinsics::from_k(&km)? })
}

/// One video folder `data/NNNN` (or `data_syn`): frames by their 6-digit prefix.
#[derive(Debug, Clone)]
pub struct YcbVideo {
    dir: PathBuf,
}

impl YcbVideo {
    pub fn open(dir: &Path) -> Result<Self> {
        if !dir.is_dir() {
            return Err(Error::Io(format!("{}: not a folder", dir.display())));
        }
        Ok(Self { dir: dir.to_path_buf() })
    }

    /// The video folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn path(&self, frame: u32, suffix: &str) -> PathBuf {
        self.dir.join(format!("{frame:06}-{suffix}"))
    }

    /// Frame numbers with a `-meta.mat`, ascending.
    pub fn frames(&self) -> Result<Vec<u32>> {
        let mut ids: Vec<u32> = std::fs::read_dir(&self.dir)
            .map_err(|e| Error::Io(format!("{}: {e}", self.dir.display())))?
            .filter_map(|e| e.ok()?.file_name().to_string_lossy().strip_suffix("-meta.mat")?.parse().ok())
            .collect();
        ids.sort_unstable();
        Ok(ids)
    }

    pub fn meta(&self, frame: u32) -> Result<YcbMeta> {
        let p = self.path(frame, "meta.mat");
        parse_meta(&read_bytes(&p)?).map_err(|e| Error::InvalidArgument(format!("{}: {e}", p.display())))
    }

    /// RGB, depth (raw / factor_depth → metres), the file's intrinsics, and one object per
    /// listed class with its mask `label == cls_index`.
    pub fn sample(&self, frame: u32) -> Result<Sample> {
        let meta = self.meta(frame)?;
        let rgb = RgbImage::decode(&read_bytes(&self.path(frame, "color.png"))?)?;
        let depth = DepthImage::decode_png(&read_bytes(&self.path(frame, "depth.png"))?, (1.0 / meta.factor_depth) as f32)?;
        let (lw, lh, labels) = read_label_png(&self.path(frame, "label.png"))?;
        if (lw, lh) != (rgb.width, rgb.height) || (lw, lh) != (depth.width, depth.height) {
            return Err(Error::SizeMismatch(format!("frame {frame}: color, depth and label sizes differ")));
        }
        let mut objects = Vec::new();
        for (i, (&cls, pose)) in meta.cls_indexes.iter().zip(&meta.poses).enumerate() {
            let mask = Mask::new(lw as usize, lh as usize, labels.iter().map(|&l| if l as u32 == cls { 255 } else { 0 }).collect())?;
            objects.push(SampleObject {
                gt_index: i,
                obj_id: cls,
                pose: *pose,
                bbox_visib: mask_box(&mask),
                mask,
                visib_fract: None,
                bbox_obj: None,
            });
        }
        Ok(Sample { image_id: frame, rgb, depth, intrinsics: meta.intrinsics, objects })
    }
}

/// Reads `points.xyz` (one `x y z` per line, metres).
pub fn read_points_xyz(path: &Path) -> Result<Vec<[f64; 3]>> {
    let text = super::read_text(path)?;
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().filter_map(|t| t.parse().ok()).collect();
            if v.len() == 3 && v.iter().all(|x| x.is_finite()) {
                Ok([v[0], v[1], v[2]])
            } else {
                Err(Error::InvalidArgument(format!("{}: bad line `{l}`", path.display())))
            }
        })
        .collect()
}
