//! `eval` on the 20 real LM-O frames: every annotated instance at least 10 % visible is
//! evaluated once (counts checked against `scene_gt_info.json` independently), the JSON report
//! has the fields scripts rely on, and the Markdown table has one row per object plus `all`.
#![cfg(not(target_arch = "wasm32"))]

use burn::prelude::*;
use maskedfusion::bundle::{Bundle, BundleBuilder, POSENET, REFINER};
use maskedfusion::eval::{Dataset, EvalOptions, MaskSource, evaluate};
use maskedfusion::nn::{NetConfig, PoseNet, PoseRefineNet};
use maskedfusion::pipeline::Estimator;
use maskedfusion::{cli, weights};
use std::collections::BTreeMap;

mod common;
mod data_common;

use common::shared_dir as shared;

fn lite_estimator() -> Estimator {
    let objects = shared().join("objects/lm");
    let classes = cli::bop_classes(&objects).unwrap();
    let mut config = NetConfig::lite();
    config.posenet.num_objects = classes.len();
    config.refiner.num_objects = classes.len();
    let d = Device::flex();
    let bytes = BundleBuilder::new(config.clone(), classes, config.posenet.num_points, "test")
        .section(POSENET, &weights::save_bytes(&PoseNet::new(&config.posenet, &d).unwrap()).unwrap())
        .unwrap()
        .section(REFINER, &weights::save_bytes(&PoseRefineNet::new(&config.refiner, &d).unwrap()).unwrap())
        .unwrap()
        .to_bytes()
        .unwrap();
    Estimator::from_bundle(&Bundle::from_bytes(&bytes).unwrap(), d).unwrap()
}

/// The DenseFusion LineMOD layout (one lmo-dev frame written in it): detected, only the test
/// split's listed frame of the sequence's own object evaluated, with the layout's `models/`.
#[test]
fn evaluates_the_linemod_layout_test_split() {
    let root = data_common::scratch("eval_linemod");
    data_common::write_linemod_layout(&root, "test");
    let dataset = Dataset::open(&root, None).unwrap();
    assert!(matches!(dataset, Dataset::Linemod(_)));
    let report = evaluate(&lite_estimator(), &dataset, "linemod", &EvalOptions { masks: MaskSource::Gt, ..Default::default() }).unwrap();
    assert_eq!(report.frames, 1);
    assert_eq!(report.objects.len(), 1, "the sequence's own object only: {:?}", report.objects);
    assert_eq!((report.objects[0].obj_id, report.objects[0].count, report.objects[0].missed), (Some(8), 1, 0));
    // The train split lists no frame: nothing to evaluate is a clear error.
    let empty = data_common::scratch("eval_linemod_train");
    data_common::write_linemod_layout(&empty, "train");
    let err = evaluate(&lite_estimator(), &Dataset::open(&empty, None).unwrap(), "linemod", &EvalOptions::default()).unwrap_err();
    assert!(err.to_string().contains("no frame"), "{err}");
}

/// The YCB-Video layout (lmo-dev frame 3 written as `data/0048/…-meta.mat` + `models/*/points.xyz`):
/// detected, and its report equals the BOP layout's for the same frame — the same instances,
/// the same estimates, the same metric values — so the `.mat` poses (metres, column-major 3×4×N),
/// `factor_depth`, `intrinsic_matrix`, the label masks and the points files are all read right.
#[test]
fn evaluates_the_ycb_layout_like_the_same_frame_in_bop() {
    let root = data_common::scratch("eval_ycb");
    data_common::write_ycb_layout(&root);
    let ycb = Dataset::open(&root, None).unwrap();
    assert!(matches!(ycb, Dataset::Ycb { .. }));
    let est = lite_estimator();
    let options = EvalOptions { masks: MaskSource::Gt, ..Default::default() };
    let got = evaluate(&est, &ycb, "ycb", &options).unwrap();
    let bop = Dataset::open(&shared().join("data/lmo-dev"), Some(&shared().join("objects/lm"))).unwrap();
    let want = evaluate(&est, &bop, "lmo-dev", &EvalOptions { max_frames: Some(1), ..options }).unwrap();
    assert_eq!((got.frames, want.frames), (1, 1));
    assert_eq!(got.objects.len(), 8, "the frame's 8 instances: {:?}", got.objects);
    assert_eq!(got.objects.len(), want.objects.len());
    for (g, w) in got.objects.iter().chain([&got.overall]).zip(want.objects.iter().chain([&want.overall])) {
        assert_eq!((g.obj_id, g.count, g.missed), (w.obj_id, w.count, w.missed), "{}", w.name);
        for (what, a, b) in [("add_01d", g.add_01d, w.add_01d), ("auc_adds", g.auc_adds, w.auc_adds), ("lt_2cm", g.lt_2cm, w.lt_2cm), ("mean_err_m", g.mean_err_m, w.mean_err_m)] {
            assert!((a - b).abs() <= 1e-9, "{} {what}: YCB layout {a}, BOP layout {b}", w.name);
        }
    }
    assert!(got.overall.mean_err_m > 0.0 && got.overall.mean_err_m.is_finite());
}

#[test]
fn evaluates_every_visible_instance_of_lmo_dev() {
    let objects = shared().join("objects/lm");
    let est = lite_estimator();
    let lmo = shared().join("data/lmo-dev");
    let dataset = Dataset::open(&lmo, Some(&objects)).unwrap();
    assert!(matches!(dataset, Dataset::Bop { .. }));
    let report = evaluate(&est, &dataset, "lmo-dev", &EvalOptions { masks: MaskSource::Gt, ..Default::default() }).unwrap();

    // Independent count: instances with visib_fract ≥ 0.1 per object id.
    let info: BTreeMap<String, Vec<serde_json::Value>> =
        serde_json::from_str(&std::fs::read_to_string(lmo.join("scene_gt_info.json")).unwrap()).unwrap();
    let gt: BTreeMap<String, Vec<serde_json::Value>> = serde_json::from_str(&std::fs::read_to_string(lmo.join("scene_gt.json")).unwrap()).unwrap();
    let mut want: BTreeMap<u64, usize> = BTreeMap::new();
    for (frame, list) in &gt {
        for (g, inst) in list.iter().enumerate() {
            if info[frame][g]["visib_fract"].as_f64().unwrap() >= 0.1 {
                *want.entry(inst["obj_id"].as_u64().unwrap()).or_default() += 1;
            }
        }
    }
    assert_eq!(report.frames, 20);
    for row in &report.objects {
        assert_eq!(row.count, want[&(row.obj_id.unwrap() as u64)], "{}", row.name);
        assert_eq!(row.missed, 0, "every masked instance gets a pose");
        assert!((0.0..=1.0).contains(&row.add_01d) && (0.0..=1.0).contains(&row.auc_adds));
    }
    assert_eq!(report.overall.count, want.values().sum::<usize>());
    assert_eq!(report.false_positives, 0, "annotated masks only pose the frame's own classes");
    assert!(report.false_detections.is_empty());
    // Each posed instance records its pose's confidence and its (annotated) mask's size.
    assert!(report.instances.iter().all(|i| i.confidence.is_some_and(|c| c > 0.0 && c <= 1.0) && i.mask_pixels.is_some_and(|n| n > 0)));
    // This bundle has no meshes, so no pose has a depth fit.
    assert!(report.instances.iter().all(|i| i.depth_fit.is_none()));
    let json = serde_json::to_value(&report).unwrap();
    for k in ["add_01d", "auc_adds", "lt_2cm", "mean_err_m", "count"] {
        assert!(json["overall"][k].is_number(), "{k}");
    }
    for k in ["preprocess", "posenet", "refine", "total"] {
        assert!(json["ms"][k].as_f64().unwrap() > 0.0, "{k} ms");
    }
    assert_eq!(report.curve_mm.len(), 101);
    // One instance record per evaluated instance; they add up to the rows.
    assert_eq!(report.instances.len(), report.overall.count);
    let passed = report.instances.iter().filter(|i| i.pass_01d).count();
    assert!((passed as f64 / report.instances.len() as f64 - report.overall.add_01d).abs() < 1e-12);
    assert!(report.instances.iter().all(|i| i.frame.ends_with(&format!("{:06}", i.frame[i.frame.len() - 6..].parse::<u32>().unwrap()))));
    let symmetric = |id: u32| est.classes().iter().any(|c| c.obj_id == id && c.symmetric);
    for i in &report.instances {
        let (err, adds) = (i.err_m.unwrap(), i.adds_m.unwrap());
        assert!(err.is_finite() && (symmetric(i.obj_id) || adds <= err + 1e-12), "{i:?}: ADD-S ≤ ADD");
        // Triangle inequality: every model point moves by at most ‖Δt‖ + 2·sin(θ/2)·‖m‖, and no
        // model point of these (roughly centred) models is a diameter away from the origin.
        let (t, deg) = (i.trans_err_m.unwrap(), i.rot_err_deg.unwrap());
        assert!(t >= 0.0 && (0.0..=180.0).contains(&deg), "{i:?}");
        let diameter = est.classes().iter().find(|c| c.obj_id == i.obj_id).unwrap().diameter;
        if !symmetric(i.obj_id) {
            assert!(err <= t + 2.0 * (deg.to_radians() / 2.0).sin() * diameter + 1e-9, "{i:?}: ADD within the bound of its t and R errors");
        }
    }
    let mut ts: Vec<f64> = report.instances.iter().map(|i| i.trans_err_m.unwrap()).collect();
    ts.sort_by(f64::total_cmp);
    let n = ts.len();
    let median = if n % 2 == 1 { ts[n / 2] } else { 0.5 * (ts[n / 2 - 1] + ts[n / 2]) };
    assert!((report.overall.median_trans_err_m.unwrap() - median).abs() < 1e-12, "the overall row's median translation error is its instances'");
    // The report survives a JSON round trip (medians included).
    let back: maskedfusion::eval::Report = serde_json::from_str(&serde_json::to_string(&report).unwrap()).unwrap();
    // (serde_json's default float parsing may move the last bit.)
    let close = |a: Option<f64>, b: Option<f64>| a.zip(b).is_some_and(|(a, b)| (a - b).abs() <= 1e-12 * b.abs());
    assert!(close(back.overall.median_trans_err_m, report.overall.median_trans_err_m));
    assert!(close(back.overall.median_rot_err_deg, report.overall.median_rot_err_deg));
    assert!(report.overall.median_rot_err_deg.is_some_and(|d| d.is_finite()));
    assert_eq!(report.markdown().lines().filter(|l| l.starts_with("| ")).count(), 2 + report.objects.len());
}
