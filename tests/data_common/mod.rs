//! Shared helpers of the dataset and renderer tests: where `../shared` lives.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// The shared folder: `MF_SHARED`, else `../shared` relative to the repository root. A missing
/// folder fails the test loudly: these tests must never pass by skipping.
pub fn shared_dir() -> PathBuf {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let dir = match std::env::var("MF_SHARED") {
        Ok(d) if !d.is_empty() => {
            let p = PathBuf::from(d);
            if p.is_absolute() { p } else { root.join(p) }
        }
        _ => root.join("../shared"),
    };
    assert!(dir.join("data/lmo-dev").is_dir(), "shared data not found at {} — set MF_SHARED", dir.display());
    dir
}

pub fn lmo_dev() -> PathBuf {
    shared_dir().join("data/lmo-dev")
}

pub fn lm_models() -> PathBuf {
    shared_dir().join("objects/lm")
}

/// A fresh, empty scratch folder under the target directory's tmp (removed first if present).
pub fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create scratch folder");
    dir
}

/// Writes lmo-dev frame 3 as a DenseFusion `Linemod_preprocessed` folder under `root` for the
/// driller (object 8): `data/08/{rgb,depth,mask}/0003.png`, `gt.yml` (every object of the frame,
/// poses in mm, as the release writes it), the frame listed in `split`.txt (`train` or `test`)
/// and the other list empty, `models/obj_08.ply` and `models/models_info.yml`.
pub fn write_linemod_layout(root: &Path, split: &str) {
    use maskedfusion::data::bop::{BopBox, BopScene};
    let lmo = lmo_dev();
    let bop = BopScene::open(&lmo).unwrap().sample(3).unwrap();
    let seq = root.join("data/08");
    for sub in ["rgb", "depth", "mask"] {
        std::fs::create_dir_all(seq.join(sub)).unwrap();
    }
    std::fs::create_dir_all(root.join("models")).unwrap();
    std::fs::copy(lmo.join("rgb/000003.png"), seq.join("rgb/0003.png")).unwrap();
    std::fs::copy(lmo.join("depth/000003.png"), seq.join("depth/0003.png")).unwrap();
    let driller = bop.objects.iter().find(|o| o.obj_id == 8).unwrap();
    let rgb_mask: Vec<u8> = driller.mask.data().iter().flat_map(|&m| [m, m, m]).collect();
    image::RgbImage::from_raw(640, 480, rgb_mask).unwrap().save(seq.join("mask/0003.png")).unwrap();
    let mut yml = String::from("3:\n");
    for o in &bop.objects {
        let r: Vec<String> = o.pose.rotation.iter().flatten().map(|v| format!("{v:.8}")).collect();
        let t: Vec<String> = o.pose.translation.iter().map(|v| format!("{:.8}", v * 1000.0)).collect();
        let bb = BopBox::to_array(o.bbox_visib.or(o.bbox_obj));
        yml += &format!(
            "- cam_R_m2c: [{}]\n  cam_t_m2c: [{}]\n  obj_bb: [{}, {}, {}, {}]\n  obj_id: {}\n",
            r.join(", "),
            t.join(", "),
            bb[0],
            bb[1],
            bb[2],
            bb[3],
            o.obj_id
        );
    }
    std::fs::write(seq.join("gt.yml"), yml).unwrap();
    let (train, test) = if split == "train" { ("0003\n", "") } else { ("", "0003\n") };
    std::fs::write(seq.join("train.txt"), train).unwrap();
    std::fs::write(seq.join("test.txt"), test).unwrap();
    // Every LM model (a LineMOD release has all 13; the networks know these 8), the driller's
    // info as the release writes it.
    let info: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(lm_models().join("models_info.json")).unwrap()).unwrap();
    let mut yml = String::new();
    for (id, v) in info.as_object().unwrap() {
        let n: u32 = id.parse().unwrap();
        std::fs::copy(lm_models().join(format!("obj_{n:06}.ply")), root.join(format!("models/obj_{n:02}.ply"))).unwrap();
        if n == 8 {
            yml += "8: {diameter: 261.47178102, min_x: -114.738, min_y: -37.7357, min_z: -104.001, size_x: 229.476, size_y: 75.4714, size_z: 208.002}\n";
        } else {
            yml += &format!("{n}: {{diameter: {}}}\n", v["diameter"]);
        }
    }
    std::fs::write(root.join("models/models_info.yml"), yml).unwrap();
}
