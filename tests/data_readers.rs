//! Dataset readers on `../shared/data/lmo-dev` (BOP layout with `label/`), and the LineMOD
//! (DenseFusion layout) reader on a copy of one lmo-dev frame written in that layout.
#![cfg(not(target_arch = "wasm32"))]
mod data_common;

use maskedfusion::data::bop::{BopBox, BopScene};
use maskedfusion::data::linemod::{Linemod, Split};
use maskedfusion::data::models::load_models;
use maskedfusion::data::surface::SurfaceIndex;
use maskedfusion::metrics;
use std::collections::BTreeMap;

/// Camera-frame points (metres) of the mask pixels that have depth.
fn backproject(sample: &maskedfusion::data::Sample, mask: &maskedfusion::preprocess::Mask) -> Vec<[f64; 3]> {
    let w = sample.depth.width as usize;
    let mut pts = Vec::new();
    for (i, (&m, &z)) in mask.data().iter().zip(&sample.depth.data).enumerate() {
        if m != 0 && z > 0.0 {
            pts.push(sample.intrinsics.unproject((i % w) as f64, (i / w) as f64, z as f64));
        }
    }
    pts
}

#[test]
fn lmo_dev_frame_3_matches_its_models() {
    let scene = BopScene::open(&data_common::lmo_dev()).unwrap();
    assert_eq!(scene.image_ids().len(), 20);
    let sample = scene.sample(3).unwrap();
    assert_eq!(sample.objects.len(), 8);
    assert_eq!((sample.rgb.width, sample.rgb.height), (640, 480));
    assert!((sample.intrinsics.fx - 572.4114).abs() < 1e-9 && (sample.intrinsics.cy - 242.04899).abs() < 1e-9);
    let (_, _, labels) = scene.labels(3).unwrap().expect("lmo-dev has label/");
    for (l, z) in labels.iter().zip(&sample.depth.data) {
        assert_eq!(*l > 0, *z > 0.0, "depth > 0 exactly where label > 0");
    }
    let models: BTreeMap<u32, _> =
        load_models(&data_common::lm_models(), None).unwrap().into_iter().map(|m| (m.obj_id, m)).collect();
    let info = scene.gt_info(3).unwrap();
    for (o, inf) in sample.objects.iter().zip(info) {
        assert_eq!(o.mask.count() as u64, inf.px_count_visib);
        assert_eq!(o.bbox_visib, inf.bbox_visib);
        let pts = backproject(&sample, &o.mask);
        let model = &models[&o.obj_id];
        let posed = metrics::transform_points(&model.mesh.points_f64(), &o.pose);
        let nearest_vertex = metrics::mean_nearest_distance(&pts, &posed).unwrap();
        let surface = SurfaceIndex::posed(&model.mesh, &o.pose).unwrap().mean_distance(&pts).unwrap();
        println!("obj {:2}: {} px, nearest vertex {:.3} mm, surface {:.3} mm", o.obj_id, pts.len(), nearest_vertex * 1e3, surface * 1e3);
        assert!(nearest_vertex <= 0.002, "obj {}: {nearest_vertex}", o.obj_id);
        // The README measures 0.14–0.19 mm (mm rounding of the depth).
        assert!(surface <= 0.0003, "obj {}: {surface}", o.obj_id);
    }
}

#[test]
fn every_lmo_dev_frame_reads_consistently() {
    let scene = BopScene::open(&data_common::lmo_dev()).unwrap();
    let mut instances = 0;
    for id in scene.image_ids() {
        let s = scene.sample(id).unwrap();
        let info = scene.gt_info(id).unwrap();
        assert!((6..=8).contains(&s.objects.len()));
        for (o, inf) in s.objects.iter().zip(info) {
            assert_eq!(o.mask.count() as u64, inf.px_count_visib, "image {id} obj {}", o.obj_id);
            assert_eq!(o.bbox_visib, inf.bbox_visib, "image {id} obj {}", o.obj_id);
            assert_eq!(o.visib_fract, Some(inf.visib_fract));
            assert!(o.pose.translation[2] > 0.5 && o.pose.translation[2] < 1.5, "metres");
            instances += 1;
        }
    }
    assert_eq!(instances, 158);
    // The README's special case: frame 97's eggbox lies outside the image.
    let s = scene.sample(97).unwrap();
    let egg = s.objects.iter().find(|o| o.obj_id == 10).unwrap();
    assert_eq!((egg.mask.count(), egg.visib_fract, egg.bbox_visib), (0, Some(0.0), None));
    assert_eq!(egg.bbox_obj, Some(BopBox { x: 674, y: 173, w: 97, h: 92 }));
}

#[test]
fn models_info_is_in_metres() {
    let models = load_models(&data_common::lm_models(), Some(&[10, 1])).unwrap();
    assert_eq!(models[0].obj_id, 10);
    assert_eq!(models[0].name.as_deref(), Some("eggbox"));
    assert!((models[0].info.diameter - 0.164627588).abs() < 1e-9);
    assert!(models[0].info.is_symmetric() && !models[1].info.is_symmetric());
    assert!((models[0].info.symmetries_discrete[0].translation[0] - 0.000232611).abs() < 1e-12);
    let extent = models[1].mesh.vertices.iter().map(|v| v[2]).fold(f32::MIN, f32::max);
    assert!((extent as f64 - (models[1].info.min[2] + models[1].info.size[2])).abs() < 1e-5);
    assert!(load_models(&data_common::lm_models(), Some(&[3])).is_err());
}

/// Writes lmo-dev frame 3 as a DenseFusion `Linemod_preprocessed` folder for the driller (8)
/// and reads it back.
#[test]
fn linemod_layout_reads_back() {
    let lmo = data_common::lmo_dev();
    let bop = BopScene::open(&lmo).unwrap().sample(3).unwrap();
    let driller = bop.objects.iter().find(|o| o.obj_id == 8).unwrap();
    let root = data_common::scratch("linemod_layout");
    data_common::write_linemod_layout(&root, "train");

    let lm = Linemod::open(&root).unwrap();
    assert_eq!(lm.objects().unwrap(), vec![8]);
    let seq = lm.sequence(8).unwrap();
    assert_eq!(seq.frames(Split::Train).unwrap(), vec![3]);
    assert!(seq.frames(Split::Test).unwrap().is_empty());
    let s = seq.sample(3).unwrap();
    assert_eq!(s.objects.len(), 1);
    let o = &s.objects[0];
    assert_eq!(o.obj_id, 8);
    assert_eq!(o.mask, driller.mask);
    assert_eq!(s.depth, bop.depth);
    for a in 0..3 {
        assert!((o.pose.translation[a] - driller.pose.translation[a]).abs() < 1e-9);
        for b in 0..3 {
            assert!((o.pose.rotation[a][b] - driller.pose.rotation[a][b]).abs() < 1e-8);
        }
    }
    let model = lm.model(8).unwrap();
    assert!((model.info.diameter - 0.26147178102).abs() < 1e-12);
    let pts = backproject(&s, &o.mask);
    let d = SurfaceIndex::posed(&model.mesh, &o.pose).unwrap().mean_distance(&pts).unwrap();
    assert!(d < 0.0003, "{d}");
    assert!(seq.sample(4).is_err());
}
