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

pub fn hope_models() -> PathBuf {
    shared_dir().join("objects/hope")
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

/// A MATLAB 5 file (uncompressed) of real double matrices, `(name, dims, column-major data)`:
/// the format YCB-Video's `-meta.mat` files use (scipy's writer produces the same layout).
pub fn write_mat5(vars: &[(&str, Vec<usize>, Vec<f64>)]) -> Vec<u8> {
    fn element(out: &mut Vec<u8>, ty: u32, bytes: &[u8]) {
        out.extend(ty.to_le_bytes());
        out.extend((bytes.len() as u32).to_le_bytes());
        out.extend(bytes);
        out.resize(out.len().next_multiple_of(8), 0);
    }
    let mut out = b"MATLAB 5.0 MAT-file, written by the maskedfusion tests".to_vec();
    out.resize(116, b' ');
    out.extend([0u8; 8]); // no subsystem data
    out.extend(0x0100u16.to_le_bytes());
    out.extend(b"IM");
    for (name, dims, data) in vars {
        assert_eq!(dims.iter().product::<usize>(), data.len(), "{name}");
        let mut body = Vec::new();
        element(&mut body, 6, &[6u8, 0, 0, 0, 0, 0, 0, 0]); // miUINT32 array flags: mxDOUBLE_CLASS
        let dims_bytes: Vec<u8> = dims.iter().flat_map(|&d| (d as i32).to_le_bytes()).collect();
        element(&mut body, 5, &dims_bytes); // miINT32 dimensions
        element(&mut body, 1, name.as_bytes()); // miINT8 name
        let values: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        element(&mut body, 9, &values); // miDOUBLE real part
        element(&mut out, 14, &body); // miMATRIX
    }
    out
}

/// lmo-dev frame 3 written as a YCB-Video dataset: `data/0048/000003-{color,depth,label}.png`,
/// `-meta.mat` (`cls_indexes` = the LM object ids, `poses` 3×4×N in metres, `factor_depth` for
/// the frame's 1 mm units, `intrinsic_matrix`), and `models/NNN_obj/points.xyz` (class folders in
/// id order; the mesh vertices in metres, one dummy point for ids without an LM model).
pub fn write_ycb_layout(root: &Path) {
    use maskedfusion::data::bop::BopScene;
    let lmo = lmo_dev();
    let scene = BopScene::open(&lmo).unwrap();
    let frame = scene.sample(3).unwrap();
    let video = root.join("data/0048");
    std::fs::create_dir_all(&video).unwrap();
    std::fs::copy(lmo.join("rgb/000003.png"), video.join("000003-color.png")).unwrap();
    std::fs::copy(lmo.join("depth/000003.png"), video.join("000003-depth.png")).unwrap();
    std::fs::copy(lmo.join("label/000003.png"), video.join("000003-label.png")).unwrap();
    let n = frame.objects.len();
    let mut poses = vec![0.0; 12 * n];
    for (i, o) in frame.objects.iter().enumerate() {
        for r in 0..3 {
            for c in 0..4 {
                let v = if c < 3 { o.pose.rotation[r][c] } else { o.pose.translation[r] };
                poses[r + 3 * c + 12 * i] = v; // column-major 3×4×N
            }
        }
    }
    let cls: Vec<f64> = frame.objects.iter().map(|o| o.obj_id as f64).collect();
    let k = frame.intrinsics;
    let km = vec![k.fx, 0.0, 0.0, 0.0, k.fy, 0.0, k.cx, k.cy, 1.0]; // column-major K
    let depth_scale_mm = 1.0; // lmo-dev's scene_camera.json depth_scale
    let mat = write_mat5(&[
        ("cls_indexes", vec![n, 1], cls),
        ("poses", vec![3, 4, n], poses),
        ("factor_depth", vec![1, 1], vec![1000.0 / depth_scale_mm]),
        ("intrinsic_matrix", vec![3, 3], km),
    ]);
    std::fs::write(video.join("000003-meta.mat"), mat).unwrap();
    let max_id = frame.objects.iter().map(|o| o.obj_id).max().unwrap();
    for id in 1..=max_id {
        let dir = root.join(format!("models/{id:03}_obj"));
        std::fs::create_dir_all(&dir).unwrap();
        let ply = lm_models().join(format!("obj_{id:06}.ply"));
        let text = match std::fs::read(&ply) {
            Ok(bytes) => {
                let mesh = maskedfusion::mesh::Mesh::from_ply(&bytes).unwrap().scaled(0.001);
                mesh.points_f64().iter().map(|p| format!("{} {} {}\n", p[0], p[1], p[2])).collect::<String>()
            }
            Err(_) => "0 0 0\n".to_string(),
        };
        std::fs::write(dir.join("points.xyz"), text).unwrap();
    }
}
