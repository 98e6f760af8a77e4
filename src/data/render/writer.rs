//! Writes rendered images in the BOP layout (bop_toolkit `docs/bop_datasets_format.md`), plus
//! lmo-dev's `label/` maps:
//!
//! ```text
//! OUT/camera.json                        width, height, fx, fy, cx, cy, depth_scale
//! OUT/models/models_info.json, obj_NNNNNN.ply (copied), names.json (when given)
//! OUT/SPLIT/SCENE/rgb/IMID.png           8-bit RGB
//! OUT/SPLIT/SCENE/depth/IMID.png         uint16 millimetres (depth_scale 1.0), 0 = no reading
//! OUT/SPLIT/SCENE/label/IMID.png         object id per pixel (8-bit, 16-bit when ids > 255)
//! OUT/SPLIT/SCENE/mask_visib/IMID_GTID.png   visible mask per instance, 0/255
//! OUT/SPLIT/SCENE/scene_camera.json      cam_K, depth_scale, cam_R_w2c, cam_t_w2c (mm)
//! OUT/SPLIT/SCENE/scene_gt.json          obj_id, cam_R_m2c, cam_t_m2c (mm)
//! OUT/SPLIT/SCENE/scene_gt_info.json     bbox_obj, bbox_visib, px_count_*, visib_fract
//! ```
//!
//! JSON is written by hand with keys in numeric image order and Rust's shortest round-trip
//! float formatting, so identical renders give identical bytes.

use super::view::RenderedView;
use crate::camera::Intrinsics;
use crate::data::bop::BopBox;
use crate::error::{Error, Result};
use crate::pose::Pose;
use image::ImageEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use std::path::Path;

fn io(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Io(format!("{}: {e}", path.display()))
}

/// Encodes a PNG (fast deflate; the encoder is deterministic).
fn write_png(path: &Path, width: usize, height: usize, data: &[u8], colour: image::ExtendedColorType) -> Result<()> {
    let mut bytes = Vec::with_capacity(data.len() / 2);
    PngEncoder::new_with_quality(&mut bytes, CompressionType::Fast, FilterType::Adaptive)
        .write_image(data, width as u32, height as u32, colour)
        .map_err(|e| io(path, e))?;
    std::fs::write(path, bytes).map_err(|e| io(path, e))
}

/// Depth in metres → uint16 millimetres, rounded (BOP with depth_scale 1.0); beyond 65.535 m → 0.
pub fn depth_to_mm(depth: &[f32]) -> Vec<u16> {
    depth.iter().map(|&z| if z > 0.0 && z < 65.5354 { (z as f64 * 1000.0).round() as u16 } else { 0 }).collect()
}

fn u16_bytes(v: &[u16]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_ne_bytes()).collect()
}

/// Writes the image files of one view; `dir` is the scene folder.
pub fn write_view_images(dir: &Path, image_id: u32, v: &RenderedView) -> Result<()> {
    let (w, h) = (v.width, v.height);
    write_png(&dir.join(format!("rgb/{image_id:06}.png")), w, h, &v.rgb, image::ExtendedColorType::Rgb8)?;
    write_png(&dir.join(format!("depth/{image_id:06}.png")), w, h, &u16_bytes(&depth_to_mm(&v.depth)), image::ExtendedColorType::L16)?;
    let label_path = dir.join(format!("label/{image_id:06}.png"));
    if v.labels.iter().all(|&l| l <= 255) {
        let l8: Vec<u8> = v.labels.iter().map(|&l| l as u8).collect();
        write_png(&label_path, w, h, &l8, image::ExtendedColorType::L8)?;
    } else {
        write_png(&label_path, w, h, &u16_bytes(&v.labels), image::ExtendedColorType::L16)?;
    }
    for (gt, _) in v.instances.iter().enumerate() {
        let id = (gt + 1) as u16;
        let mask: Vec<u8> = v.instance_map.iter().map(|&m| if m == id { 255 } else { 0 }).collect();
        write_png(&dir.join(format!("mask_visib/{image_id:06}_{gt:06}.png")), w, h, &mask, image::ExtendedColorType::L8)?;
    }
    Ok(())
}

/// Creates the scene's image folders.
pub fn create_scene_dirs(dir: &Path) -> Result<()> {
    for sub in ["rgb", "depth", "label", "mask_visib"] {
        let p = dir.join(sub);
        std::fs::create_dir_all(&p).map_err(|e| io(&p, e))?;
    }
    Ok(())
}

fn list(v: impl IntoIterator<Item = f64>) -> String {
    let items: Vec<String> = v.into_iter().map(|x| format!("{x:?}")).collect();
    format!("[{}]", items.join(", "))
}

fn k_list(k: &Intrinsics) -> String {
    list([k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0])
}

fn r_list(p: &Pose) -> String {
    list(p.rotation.iter().flatten().copied())
}

fn t_list_mm(p: &Pose) -> String {
    list(p.translation.map(|t| t * 1000.0))
}

/// The three scene JSON files for `views` (image ids `0..`).
pub fn write_scene_json(dir: &Path, k: &Intrinsics, views: &[(u32, ViewRecord)]) -> Result<()> {
    let mut cam = String::from("{\n");
    let mut gt = String::from("{\n");
    let mut info = String::from("{\n");
    for (n, (id, v)) in views.iter().enumerate() {
        let sep = if n + 1 < views.len() { "," } else { "" };
        cam += &format!(
            "  \"{id}\": {{\"cam_K\": {}, \"depth_scale\": 1.0, \"cam_R_w2c\": {}, \"cam_t_w2c\": {}}}{sep}\n",
            k_list(k),
            r_list(&v.world_to_camera),
            t_list_mm(&v.world_to_camera)
        );
        let g: Vec<String> = v
            .instances
            .iter()
            .map(|i| format!("    {{\"cam_R_m2c\": {}, \"cam_t_m2c\": {}, \"obj_id\": {}}}", r_list(&i.pose), t_list_mm(&i.pose), i.obj_id))
            .collect();
        gt += &format!("  \"{id}\": [\n{}\n  ]{sep}\n", g.join(",\n"));
        let e: Vec<String> = v
            .instances
            .iter()
            .map(|i| {
                let b = |x: Option<BopBox>| {
                    let a = BopBox::to_array(x);
                    format!("[{}, {}, {}, {}]", a[0], a[1], a[2], a[3])
                };
                format!(
                    "    {{\"bbox_obj\": {}, \"bbox_visib\": {}, \"px_count_all\": {}, \"px_count_valid\": {}, \"px_count_visib\": {}, \"visib_fract\": {:?}}}",
                    b(i.bbox_obj),
                    b(i.bbox_visib),
                    i.px_count_all,
                    i.px_count_valid,
                    i.px_count_visib,
                    i.visib_fract
                )
            })
            .collect();
        info += &format!("  \"{id}\": [\n{}\n  ]{sep}\n", e.join(",\n"));
    }
    for (name, text) in [("scene_camera.json", cam), ("scene_gt.json", gt), ("scene_gt_info.json", info)] {
        let p = dir.join(name);
        std::fs::write(&p, text + "}\n").map_err(|e| io(&p, e))?;
    }
    Ok(())
}

/// What the scene JSON needs of a view (the images are written as soon as they are rendered).
#[derive(Debug, Clone)]
pub struct ViewRecord {
    pub world_to_camera: Pose,
    pub instances: Vec<super::view::InstanceGt>,
}

/// BOP's dataset-level `camera.json`.
pub fn write_camera_json(path: &Path, k: &Intrinsics, width: u32, height: u32) -> Result<()> {
    let text = format!(
        "{{\"cx\": {:?}, \"cy\": {:?}, \"depth_scale\": 1.0, \"fx\": {:?}, \"fy\": {:?}, \"height\": {height}, \"width\": {width}}}\n",
        k.cx, k.cy, k.fx, k.fy
    );
    std::fs::write(path, text).map_err(|e| io(path, e))
}
