//! The synthetic renderer: exact geometry (against lmo-dev's independently rendered frame and
//! against the posed model surfaces), BOP output read back by the BOP reader, determinism, and
//! the sensor model.
#![cfg(not(target_arch = "wasm32"))]
mod data_common;

use maskedfusion::data::bop::BopScene;
use maskedfusion::data::models::{ObjectModel, load_models};
use maskedfusion::data::render::model::PreparedModel;
use maskedfusion::data::render::raster::NO_INSTANCE;
use maskedfusion::data::render::{RenderConfig, render_dataset, render_image, scene_layout, view};
use maskedfusion::data::surface::SurfaceIndex;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::OnceLock;

fn models() -> &'static Vec<ObjectModel> {
    static M: OnceLock<Vec<ObjectModel>> = OnceLock::new();
    M.get_or_init(|| load_models(&data_common::lm_models(), None).unwrap())
}

fn prepared() -> &'static Vec<PreparedModel> {
    static P: OnceLock<Vec<PreparedModel>> = OnceLock::new();
    P.get_or_init(|| models().iter().map(|m| PreparedModel::new(m).unwrap()).collect())
}

/// lmo-dev frame 3 was rendered by pyrender (OpenGL) from the GT poses; our rasteriser must
/// reproduce its labels and depth at the same pixel centres.
#[test]
fn reproduces_lmo_dev_frame_3() {
    let scene = BopScene::open(&data_common::lmo_dev()).unwrap();
    let sample = scene.sample(3).unwrap();
    let (_, _, labels) = scene.labels(3).unwrap().unwrap();
    let by_id: BTreeMap<u32, &PreparedModel> = prepared().iter().map(|m| (m.obj_id, m)).collect();
    let inst: Vec<(&PreparedModel, maskedfusion::Pose)> = sample.objects.iter().map(|o| (by_id[&o.obj_id], o.pose)).collect();
    let gb = view::rasterize_poses(&sample.intrinsics, 640, 480, 0.05, &inst);
    let (mut agree, mut fg, mut depth_off) = (0usize, 0usize, 0usize);
    let mut max_dz = 0i32;
    for i in 0..640 * 480 {
        let ours = if gb.instance[i] == NO_INSTANCE { 0 } else { sample.objects[gb.instance[i] as usize - 1].obj_id as u16 };
        if ours != 0 || labels[i] != 0 {
            fg += 1;
        }
        if ours == labels[i] {
            if ours != 0 {
                agree += 1;
                let mm = (gb.depth[i] as f64 * 1000.0).round() as i32;
                let theirs = (sample.depth.data[i] * 1000.0).round() as i32;
                max_dz = max_dz.max((mm - theirs).abs());
                if mm != theirs {
                    depth_off += 1;
                }
            }
        }
    }
    let frac = agree as f64 / fg as f64;
    println!("labels agree on {agree}/{fg} foreground pixels ({frac:.5}); {depth_off} mm-rounded depths differ, max {max_dz} mm");
    assert!(frac > 0.999, "{frac}");
    assert!(max_dz <= 1 && (depth_off as f64) < 0.01 * agree as f64);
}

fn backproject(k: &maskedfusion::Intrinsics, w: usize, depth: &[f32], keep: impl Fn(usize) -> bool) -> Vec<[f64; 3]> {
    (0..depth.len()).filter(|&i| depth[i] > 0.0 && keep(i)).map(|i| k.unproject((i % w) as f64, (i / w) as f64, depth[i] as f64)).collect()
}

fn clean_config(seed: u64) -> RenderConfig {
    RenderConfig { scenes: 1, images_per_scene: 3, seed, threads: 2, ..RenderConfig::default() }.clean()
}

/// Noise off: back-projected depth lies on the posed model surfaces, both the exact f32 depth
/// in memory and the uint16-mm PNGs read back through the BOP reader; masks, labels, depth and
/// `scene_gt_info.json` agree.
#[test]
fn clean_renders_lie_on_the_posed_surfaces() {
    let cfg = clean_config(11);
    let out = data_common::scratch("render_clean");
    let stats = render_dataset(models(), &[], Some(&data_common::lm_models()), None, &out, &cfg, false).unwrap();
    assert_eq!(stats.images, 3);
    let by_id: BTreeMap<u32, &ObjectModel> = models().iter().map(|m| (m.obj_id, m)).collect();
    let scene = BopScene::open(&out.join("train_synt/000000")).unwrap();
    assert_eq!(scene.image_ids(), vec![0, 1, 2]);
    let layout = scene_layout(prepared(), &cfg, &[], 0);
    let (mut worst_png, mut worst_exact, mut measured) = (0.0f64, 0.0f64, 0);
    for id in scene.image_ids() {
        let s = scene.sample(id).unwrap();
        let info = scene.gt_info(id).unwrap();
        let (_, _, labels) = scene.labels(id).unwrap().unwrap();
        let mem = render_image(prepared(), &layout, &[], &cfg, 0, id as usize);
        assert!((3..=8).contains(&s.objects.len()));
        assert_eq!(mem.labels, labels, "label PNG = in-memory labels");
        let w = s.depth.width as usize;
        for (i, &l) in labels.iter().enumerate() {
            if l > 0 {
                assert!(s.depth.data[i] > 0.0, "every object pixel has depth");
            }
        }
        for (n, (o, inf)) in s.objects.iter().zip(info).enumerate() {
            let expect: Vec<u8> = labels.iter().map(|&l| if l as u32 == o.obj_id { 255 } else { 0 }).collect();
            assert_eq!(o.mask.data(), &expect[..], "mask_visib = label == obj_id");
            assert_eq!(o.mask.count() as u64, inf.px_count_visib);
            assert_eq!(inf.px_count_valid, inf.px_count_visib, "no holes without noise");
            assert!(inf.px_count_visib <= inf.px_count_all);
            assert!((inf.visib_fract - inf.px_count_visib as f64 / inf.px_count_all.max(1) as f64).abs() < 1e-12);
            assert_eq!(o.bbox_visib, inf.bbox_visib);
            if let (Some(v), Some(a)) = (inf.bbox_visib, inf.bbox_obj) {
                assert!(v.x >= a.x && v.y >= a.y && v.x + v.w <= a.x + a.w && v.y + v.h <= a.y + a.h);
            }
            let gt_pose = mem.instances[n].pose;
            for a in 0..3 {
                assert!((o.pose.translation[a] - gt_pose.translation[a]).abs() < 1e-9, "scene_gt round-trips");
            }
            if o.mask.count() < 50 {
                continue;
            }
            let surface = SurfaceIndex::posed(&by_id[&o.obj_id].mesh, &o.pose).unwrap();
            let png = surface.mean_distance(&backproject(&s.intrinsics, w, &s.depth.data, |i| o.mask.data()[i] != 0)).unwrap();
            let exact_pts = backproject(&s.intrinsics, w, &mem.depth_clean, |i| mem.instance_map[i] == n as u16 + 1);
            let exact = SurfaceIndex::posed(&by_id[&o.obj_id].mesh, &gt_pose).unwrap().mean_distance(&exact_pts).unwrap();
            println!("image {id} obj {:2}: {:5} px, PNG depth {:.4} mm, exact depth {:.6} mm", o.obj_id, o.mask.count(), png * 1e3, exact * 1e3);
            worst_png = worst_png.max(png);
            worst_exact = worst_exact.max(exact);
            measured += 1;
        }
        // The table: plane pixels back-project onto world z = 0.
        let c2w = mem.world_to_camera.inverse();
        let plane = backproject(&s.intrinsics, w, &mem.depth_clean, |i| labels[i] == 0);
        assert!(plane.len() > 1000);
        let off = plane.iter().map(|p| c2w.transform_point(*p)[2].abs()).fold(0.0, f64::max);
        assert!(off < 1e-5, "plane off by {off} m");
    }
    assert!(measured >= 6);
    assert!(worst_png <= 0.0005, "{worst_png}");
    assert!(worst_exact <= 0.00001, "{worst_exact}");
    // The dataset files next to the split.
    assert!(out.join("models/models_info.json").is_file() && out.join("models/obj_000001.ply").is_file());
    assert!(out.join("camera.json").is_file());
    let info = maskedfusion::data::models::read_models_info(&out.join("models/models_info.json")).unwrap();
    assert!((info[&10].diameter - models()[5].info.diameter).abs() < 1e-12 && info[&10].is_symmetric());
}

fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.strip_prefix(dir).unwrap().to_string_lossy().into_owned(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

/// Same seed → identical bytes whatever the thread count; another seed → other images.
#[test]
fn rendering_is_deterministic() {
    let cfg = RenderConfig { scenes: 2, images_per_scene: 2, seed: 5, width: 320, height: 240, ..RenderConfig::default() };
    let cfg = RenderConfig { intrinsics: maskedfusion::Intrinsics::new(286.0, 286.0, 160.0, 120.0).unwrap(), ..cfg };
    let (a, b, c) = (data_common::scratch("render_det_a"), data_common::scratch("render_det_b"), data_common::scratch("render_det_c"));
    render_dataset(models(), &[], None, None, &a, &RenderConfig { threads: 1, ..cfg.clone() }, false).unwrap();
    render_dataset(models(), &[], None, None, &b, &RenderConfig { threads: 2, ..cfg.clone() }, false).unwrap();
    render_dataset(models(), &[], None, None, &c, &RenderConfig { seed: 6, threads: 2, ..cfg.clone() }, false).unwrap();
    let (fa, fb, fc) = (files(&a), files(&b), files(&c));
    assert!(fa.len() > 20);
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    for (k, v) in &fa {
        assert!(fb[k] == *v, "{k} differs between runs");
    }
    let rgb = "train_synt/000000/rgb/000000.png";
    assert_ne!(fa[rgb], fc[rgb]);
}

/// Objects rest on the plane (lowest point at z = 0) with disjoint footprints.
#[test]
fn layouts_are_physically_plausible() {
    for seed in 0..20 {
        let cfg = RenderConfig { seed, ..RenderConfig::default() };
        let layout = scene_layout(prepared(), &cfg, &[], 0);
        assert!((3..=8).contains(&layout.placements.len()));
        let mut ids: Vec<usize> = layout.placements.iter().map(|p| p.model).collect();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), layout.placements.len(), "distinct objects");
        for (i, p) in layout.placements.iter().enumerate() {
            let m = &prepared()[p.model];
            let zmin = m.vertices.iter().map(|v| p.world_pose.transform_point(*v)[2]).fold(f64::INFINITY, f64::min);
            assert!(zmin.abs() < 1e-9, "seed {seed}: object {} floats at {zmin}", m.obj_id);
            let upright = p.world_pose.rotation[2].iter().map(|v| v.abs()).fold(0.0, f64::max);
            assert!((upright - 1.0).abs() < 1e-9, "a model axis points straight up");
            for q in &layout.placements[i + 1..] {
                let d = (p.centre[0] - q.centre[0]).hypot(p.centre[1] - q.centre[1]);
                assert!(d > p.radius + q.radius);
            }
        }
    }
}

/// With the sensor model on: noise of the expected size, some holes, labels unchanged.
#[test]
fn sensor_model_adds_noise_and_holes() {
    let noisy = RenderConfig { seed: 3, ..RenderConfig::default() };
    let clean = noisy.clone().clean();
    let layout = scene_layout(prepared(), &noisy, &[], 0);
    let a = render_image(prepared(), &layout, &[], &noisy, 0, 0);
    let b = render_image(prepared(), &layout, &[], &clean, 0, 0);
    assert_eq!(a.labels, b.labels);
    assert_eq!(a.depth_clean, b.depth_clean);
    let valid: Vec<(f32, f32)> = a.depth.iter().zip(&b.depth).filter(|(n, c)| **n > 0.0 && **c > 0.0).map(|(n, c)| (*n, *c)).collect();
    let lost = a.depth.iter().zip(&b.depth).filter(|(n, c)| **n == 0.0 && **c > 0.0).count();
    let with_depth = b.depth.iter().filter(|z| **z > 0.0).count();
    // σ(z) / z² should be ≈ 1.5 mm.
    let ratio = (valid.iter().map(|(n, c)| ((n - c) / (c * c)).powi(2) as f64).sum::<f64>() / valid.len() as f64).sqrt();
    println!("σ at 1 m ≈ {:.3} mm, lost {lost} of {with_depth}", ratio * 1e3);
    assert!((ratio - 0.0015).abs() < 0.0003, "{ratio}");
    assert!(lost > 100 && (lost as f64) < 0.3 * with_depth as f64);
    assert_ne!(a.rgb, b.rgb, "RGB augmentation");
}

/// Photo backgrounds: the table or the background shows photo pixels, and the run is still
/// deterministic.
#[test]
fn photo_backgrounds() {
    // One photo in a subfolder: folders are searched recursively.
    let photos = data_common::scratch("render_photos");
    std::fs::create_dir_all(photos.join("sub")).unwrap();
    for (i, c) in [[200u8, 30, 30], [30, 200, 30]].iter().enumerate() {
        let img = image::RgbImage::from_fn(64, 48, |x, y| image::Rgb([c[0], c[1], ((x * 4 + y) % 256) as u8]));
        img.save(photos.join(if i == 0 { "p0.png" } else { "sub/p1.png" })).unwrap();
    }
    let cfg = RenderConfig { scenes: 2, images_per_scene: 3, seed: 9, width: 160, height: 120, ..RenderConfig::default() };
    let cfg = RenderConfig { intrinsics: maskedfusion::Intrinsics::new(143.0, 143.0, 80.0, 60.0).unwrap(), ..cfg.clean() };
    let (a, b) = (data_common::scratch("render_photos_a"), data_common::scratch("render_photos_b"));
    render_dataset(models(), &[], None, Some(&photos), &a, &cfg, false).unwrap();
    render_dataset(models(), &[], None, Some(&photos), &b, &cfg, false).unwrap();
    assert_eq!(files(&a), files(&b));
    let loaded = maskedfusion::data::render::load_backgrounds(&photos).unwrap();
    assert_eq!(loaded.len(), 2);
    // Some image shows large areas of the photos' saturated red or green.
    let photo_like = |p: &[u8]| (p[0] > 150 && p[1] < 60) || (p[1] > 150 && p[0] < 60);
    let mut best = 0.0f64;
    for s in 0..2 {
        for i in 0..3 {
            let v = render_image(prepared(), &scene_layout(prepared(), &cfg, &loaded, s), &loaded, &cfg, s, i);
            let n = v.rgb.chunks(3).zip(&v.labels).filter(|(p, l)| **l == 0 && photo_like(p)).count();
            best = best.max(n as f64 / v.labels.len() as f64);
        }
    }
    assert!(best > 0.2, "{best}");
    assert!(maskedfusion::data::render::load_backgrounds(&data_common::scratch("render_no_photos")).is_err());
}

/// Distractors (the HOPE scans) are placed among the objects and drawn, with depth, but carry
/// label 0 and no annotation. Checked against the geometry pass alone: every pixel whose first hit
/// is a distractor is background with depth, every other object pixel keeps its object's label and
/// instance; and the BOP files list the annotated objects only.
#[test]
fn distractors_are_drawn_but_not_annotated() {
    let hope = load_models(&data_common::hope_models(), None).unwrap();
    assert_eq!(hope.len(), 5);
    let mut all: Vec<PreparedModel> = prepared().clone();
    all.extend(hope.iter().map(|m| PreparedModel { obj_id: 0, ..PreparedModel::new(m).unwrap() }));
    let cfg = RenderConfig { objects_per_image: (2, 3), distractors_per_image: (3, 4), ground_plane: false, ..clean_config(21) };
    let (mut distractor_px, mut object_px) = (0usize, 0usize);
    for s in 0..2 {
        let layout = scene_layout(&all, &cfg, &[], s);
        let (d, t): (Vec<_>, Vec<_>) = layout.placements.iter().partition(|p| p.distractor);
        assert!((3..=4).contains(&d.len()) && (2..=3).contains(&t.len()), "{} distractors, {} objects", d.len(), t.len());
        assert!(d.iter().all(|p| all[p.model].obj_id == 0) && t.iter().all(|p| all[p.model].obj_id != 0));
        for i in 0..cfg.images_per_scene {
            let v = render_image(&all, &layout, &[], &cfg, s, i);
            assert_eq!(v.instances.len(), t.len());
            assert!(v.instances.iter().all(|g| g.obj_id != 0));
            let poses: Vec<(&PreparedModel, maskedfusion::Pose)> =
                layout.placements.iter().map(|p| (&all[p.model], v.world_to_camera.compose(&p.world_pose))).collect();
            let gb = view::rasterize_poses(&cfg.intrinsics, v.width, v.height, cfg.near, &poses);
            let mut visib = vec![0u64; v.instances.len()];
            for px in 0..v.labels.len() {
                let (label, inst) = (v.labels[px], v.instance_map[px]);
                assert_eq!(label == 0, inst == 0, "pixel {px}");
                if inst != 0 {
                    assert_eq!(v.instances[inst as usize - 1].obj_id as u16, label);
                    visib[inst as usize - 1] += 1;
                }
                if gb.instance[px] == NO_INSTANCE {
                    assert_eq!(v.depth_clean[px], 0.0);
                    continue;
                }
                let hit = &layout.placements[gb.instance[px] as usize - 1];
                assert!(v.depth_clean[px] > 0.0);
                if hit.distractor {
                    assert_eq!(label, 0, "pixel {px} shows a distractor");
                    distractor_px += 1;
                } else {
                    assert_eq!(label as u32, all[hit.model].obj_id);
                    object_px += 1;
                }
            }
            let counted: Vec<u64> = v.instances.iter().map(|g| g.px_count_visib).collect();
            assert_eq!(counted, visib);
        }
    }
    assert!(distractor_px > 1000 && object_px > 1000, "{distractor_px} distractor / {object_px} object pixels");

    let out = data_common::scratch("render_distractors");
    let cfg = RenderConfig { scenes: 1, images_per_scene: 2, ..cfg };
    render_dataset(models(), &hope, None, None, &out, &cfg, false).unwrap();
    let scene = BopScene::open(&out.join("train_synt/000000")).unwrap();
    for id in scene.image_ids() {
        let sample = scene.sample(id).unwrap();
        assert!(!sample.objects.is_empty() && sample.objects.iter().all(|o| o.obj_id != 0));
    }
}
