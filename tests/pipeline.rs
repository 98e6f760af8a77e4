//! The pipeline end to end on the bundled LM-O sample frame, with the sample's own masks and
//! lite networks with random weights (accuracy is the shipped model's business; this checks the
//! plumbing): one pose per usable mask, valid rotations, the reference crop box, deterministic
//! results, bundles that round-trip, and typed errors for bad masks and options.
#![cfg(not(target_arch = "wasm32"))]

use burn::prelude::*;
use maskedfusion::bundle::{Bundle, BundleBuilder, ClassInfo, POSENET, REFINER, SEGNET};
use maskedfusion::frame::{DepthImage, RgbImage, RgbdFrame};
use maskedfusion::nn::{NetConfig, PoseNet, PoseRefineNet, SegNet};
use maskedfusion::pipeline::{EstimateOptions, Estimator, ObjectMask, ProvidedMasks, Segmenter, clean_segnet_mask};
use maskedfusion::preprocess::{self, Mask};
use maskedfusion::{camera::parse_intrinsics_json, weights};
use std::path::PathBuf;

fn sample_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("samples/lmo-000003")
}

fn sample_frame() -> (RgbdFrame, Vec<u8>) {
    let dir = sample_dir();
    let read = |f: &str| std::fs::read(dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
    let (k, scale) = parse_intrinsics_json(&String::from_utf8(read("camera.json")).unwrap(), None).unwrap();
    let rgb = RgbImage::decode(&read("rgb.png")).unwrap();
    let depth = DepthImage::decode_png(&read("depth.png"), scale.unwrap() as f32 / 1000.0).unwrap();
    let labels = image::load_from_memory(&read("label.png")).unwrap().to_luma8().into_raw();
    (RgbdFrame::new(rgb, depth, k).unwrap(), labels)
}

/// The 8 LM-O objects, as a lite model's class table (remaining PoseNet slots get filler ids).
fn classes(n: usize) -> Vec<ClassInfo> {
    let lm = [(1, "ape"), (5, "can"), (6, "cat"), (8, "driller"), (9, "duck"), (10, "eggbox"), (11, "glue"), (12, "holepuncher")];
    (0..n)
        .map(|i| {
            let (id, name) = lm.get(i).copied().unwrap_or((100 + i as u32, "unused"));
            ClassInfo { obj_id: id, name: name.into(), label: id, diameter: 0.15, symmetric: id == 10 || id == 11 }
        })
        .collect()
}

fn lite_bundle(device: &Device) -> Vec<u8> {
    let config = NetConfig::lite();
    let posenet = PoseNet::new(&config.posenet, device).unwrap();
    let refiner = PoseRefineNet::new(&config.refiner, device).unwrap();
    let segnet = SegNet::new(&config.segnet, device).unwrap();
    let n = config.posenet.num_objects;
    let points = config.posenet.num_points;
    BundleBuilder::new(config, classes(n), points, "random lite weights for tests")
        .section(POSENET, &weights::save_bytes(&posenet).unwrap())
        .unwrap()
        .section(REFINER, &weights::save_bytes(&refiner).unwrap())
        .unwrap()
        .section(SEGNET, &weights::save_bytes(&segnet).unwrap())
        .unwrap()
        .to_bytes()
        .unwrap()
}

fn masks_from_labels(labels: &[u8], w: usize, h: usize, est: &Estimator) -> Vec<ObjectMask> {
    est.classes()
        .iter()
        .enumerate()
        .filter_map(|(class, c)| {
            let m = Mask::from_labels(w, h, labels, c.label as u8).ok()?;
            (m.count() > 0).then_some(ObjectMask { class, mask: m })
        })
        .collect()
}

#[test]
fn poses_every_masked_object_of_the_sample() {
    let device = Device::flex();
    let bundle = Bundle::from_bytes(&lite_bundle(&device)).unwrap();
    let est = Estimator::from_bundle(&bundle, device).unwrap();
    let (frame, labels) = sample_frame();
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let masks = masks_from_labels(&labels, w, h, &est);
    assert_eq!(masks.len(), 8, "the sample frame shows the 8 LM-O objects");
    let options = EstimateOptions { refine_iterations: 2, ..Default::default() };
    let result = est.estimate_poses_blocking(&frame, &ProvidedMasks(masks.clone()), &options).unwrap();
    let expected = masks.iter().filter(|m| m.mask.count() >= options.min_pixels).count();
    assert_eq!(result.objects.len(), expected);
    for (obj, m) in result.objects.iter().zip(masks.iter().filter(|m| m.mask.count() >= options.min_pixels)) {
        assert_eq!(obj.class_index, m.class);
        // The crop box is the reference LineMOD box of the post-processed mask.
        let post = preprocess::postprocess(&m.mask);
        let want = preprocess::linemod_bbox(preprocess::linemod_mask_to_bbox(&post), h, w);
        assert_eq!(obj.bbox, want, "{}", obj.label);
        let r = obj.pose.mat3();
        let ortho = (r * r.transpose() - glam::DMat3::IDENTITY).to_cols_array().iter().fold(0.0f64, |a, v| a.max(v.abs()));
        assert!(ortho < 1e-9 && (r.determinant() - 1.0).abs() < 1e-9, "{}: not a rotation", obj.label);
        assert!(obj.quaternion[0] >= 0.0);
        assert!(obj.pose.translation.iter().all(|v| v.is_finite()));
        assert!((0.0..=1.0).contains(&obj.confidence));
        assert!(obj.timings.posenet_ms > 0.0 && obj.timings.refine_ms > 0.0);
    }
    // Deterministic for a seed.
    let again = est.estimate_poses_blocking(&frame, &ProvidedMasks(masks.clone()), &options).unwrap();
    for (a, b) in result.objects.iter().zip(&again.objects) {
        assert_eq!(a.pose, b.pose);
    }
    // Class filter and refinement off.
    let only = EstimateOptions { classes: Some(vec![8]), refine_iterations: 0, ..Default::default() };
    let r = est.estimate_poses_blocking(&frame, &ProvidedMasks(masks), &only).unwrap();
    assert_eq!(r.objects.len(), 1);
    assert_eq!(r.objects[0].label, "driller");
}

#[test]
fn segnet_stage_runs_and_bundle_round_trips() {
    let device = Device::flex();
    let bytes = lite_bundle(&device);
    let a = Estimator::from_bundle(&Bundle::from_bytes(&bytes).unwrap(), Device::flex()).unwrap();
    let b = Estimator::from_bundle(&Bundle::from_bytes(&bytes).unwrap(), Device::flex()).unwrap();
    let (frame, labels) = sample_frame();
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let masks = ProvidedMasks(masks_from_labels(&labels, w, h, &a));
    let o = EstimateOptions::default();
    let ra = a.estimate_poses_blocking(&frame, &masks, &o).unwrap();
    let rb = b.estimate_poses_blocking(&frame, &masks, &o).unwrap();
    assert_eq!(ra.objects.iter().map(|x| x.pose).collect::<Vec<_>>(), rb.objects.iter().map(|x| x.pose).collect::<Vec<_>>());
    // SegNet segments the whole frame (random weights: any labelling, but it must run and give masks of frame size).
    let seg = a.segmenter().unwrap();
    let r = a.estimate_poses_blocking(&frame, &seg, &o).unwrap();
    assert!(r.segmentation_ms > 0.0);
    // Whatever an untrained SegNet labels (random weights: possibly nothing), the default masks are
    // the raw ones cleaned, class by class.
    let raw = futures_lite::future::block_on(a.segmenter().unwrap().raw(true).segment(&frame)).unwrap();
    let clean = futures_lite::future::block_on(seg.segment(&frame)).unwrap();
    assert_eq!(raw.iter().map(|m| m.class).collect::<Vec<_>>(), clean.iter().map(|m| m.class).collect::<Vec<_>>());
    for (r, c) in raw.iter().zip(&clean) {
        assert!(clean_segnet_mask(&r.mask, &frame, a.classes()[r.class].diameter) == c.mask, "class {}", c.class);
    }
}

#[test]
fn segnet_mask_clean_up_keeps_the_object_and_drops_scattered_blobs() {
    let device = Device::flex();
    let est = Estimator::from_bundle(&Bundle::from_bytes(&lite_bundle(&device)).unwrap(), Device::flex()).unwrap();
    let (frame, labels) = sample_frame();
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let depth = &frame.depth().data;
    let k = *frame.intrinsics();
    let point = |i: usize| {
        let z = depth[i] as f64;
        [((i % w) as f64 - k.cx) * z / k.fx, ((i / w) as f64 - k.cy) * z / k.fy, z]
    };
    let mut checked = 0;
    for (class, info) in est.classes().iter().enumerate() {
        let object = Mask::from_labels(w, h, &labels, info.obj_id as u8).unwrap();
        if object.count() < 500 {
            continue;
        }
        // The annotated object plus 40 scattered 6×6 blocks (a weak SegNet's false positives).
        let mut data = object.data().to_vec();
        let mut seed = 0x2545_F491_4F6C_DD1Du64 ^ class as u64;
        for _ in 0..40 {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            let (r0, c0) = ((seed % (h as u64 - 6)) as usize, ((seed >> 32) % (w as u64 - 6)) as usize);
            for r in r0..r0 + 6 {
                for c in c0..c0 + 6 {
                    data[r * w + c] = 255;
                }
            }
        }
        let noisy = Mask::new(w, h, data).unwrap();
        let cleaned = clean_segnet_mask(&noisy, &frame, info.diameter);
        let (nd, cd, od) = (noisy.data(), cleaned.data(), object.data());
        // Inside the noisy mask, one 8-connected blob, most of the object kept, the blobs gone.
        assert!(cd.iter().zip(nd).all(|(&c, &n)| c == 0 || n != 0), "{}: leaves the mask", info.name);
        assert!(preprocess::largest_component(&cleaned) == cleaned, "{}: more than one blob", info.name);
        let kept = cd.iter().zip(od).filter(|(c, o)| **c != 0 && **o != 0).count();
        assert!(kept * 10 >= object.count() * 8, "{}: kept {kept} of {} object pixels", info.name, object.count());
        let foreign = cd.iter().zip(od).filter(|(c, o)| **c != 0 && **o == 0).count();
        let added = noisy.count() - object.count();
        assert!(foreign * 4 < added, "{}: {foreign} of {added} scattered pixels survive", info.name);
        // Depth gate: no pixel with a reading beyond a diameter of the noisy mask's median point.
        let valid: Vec<usize> = (0..w * h).filter(|&i| nd[i] != 0 && depth[i] > 0.0).collect();
        let mut centre = [0.0; 3];
        for (axis, m) in centre.iter_mut().enumerate() {
            let mut v: Vec<f64> = valid.iter().map(|&i| point(i)[axis]).collect();
            v.sort_by(|a, b| a.total_cmp(b));
            *m = v[v.len() / 2];
        }
        for i in (0..w * h).filter(|&i| cd[i] != 0 && depth[i] > 0.0) {
            let p = point(i);
            let d = ((p[0] - centre[0]).powi(2) + (p[1] - centre[1]).powi(2) + (p[2] - centre[2]).powi(2)).sqrt();
            assert!(d <= info.diameter * (1.0 + 1e-4), "{}: pixel {i} at {d} m (diameter {})", info.name, info.diameter);
        }
        checked += 1;
    }
    assert!(checked >= 2, "the sample frame should hold at least two posable objects, found {checked}");
}

#[test]
fn bad_masks_and_options_are_typed_errors() {
    let device = Device::flex();
    let est = Estimator::from_bundle(&Bundle::from_bytes(&lite_bundle(&device)).unwrap(), device).unwrap();
    let (frame, _) = sample_frame();
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let small = Mask::new(4, 4, vec![255; 16]).unwrap();
    let e = est.estimate_poses_blocking(&frame, &ProvidedMasks(vec![ObjectMask { class: 0, mask: small }]), &EstimateOptions { min_pixels: 1, ..Default::default() });
    assert_eq!(e.unwrap_err().code(), "SIZE_MISMATCH");
    let full = Mask::new(w, h, vec![255; w * h]).unwrap();
    let e = est.estimate_poses_blocking(&frame, &ProvidedMasks(vec![ObjectMask { class: 999, mask: full.clone() }]), &EstimateOptions::default());
    assert_eq!(e.unwrap_err().code(), "INVALID_MASK");
    let e = est.estimate_poses_blocking(&frame, &ProvidedMasks(vec![]), &EstimateOptions { refine_iterations: 1000, ..Default::default() });
    assert_eq!(e.unwrap_err().code(), "INVALID_ARGUMENT");
    // A full-frame mask is posable (box clamped to the frame); an all-zero-depth frame gives no object.
    let r = est.estimate_poses_blocking(&frame, &ProvidedMasks(vec![ObjectMask { class: 0, mask: full.clone() }]), &EstimateOptions::default()).unwrap();
    assert_eq!(r.objects.len(), 1);
    let empty_depth = DepthImage::from_metres(w as u32, h as u32, vec![0.0; w * h]).unwrap();
    let dark = RgbdFrame::new(frame.rgb().clone(), empty_depth, *frame.intrinsics()).unwrap();
    let r = est.estimate_poses_blocking(&dark, &ProvidedMasks(vec![ObjectMask { class: 0, mask: full }]), &EstimateOptions::default()).unwrap();
    assert!(r.objects.is_empty());
    // Bundles: foreign and truncated.
    assert_eq!(Bundle::from_bytes(b"{\"not\": \"a bundle\"}").unwrap_err().code(), "INVALID_WEIGHTS");
}

/// `poseVote` as the SDK spells it (the wasm side parses the options JSON with serde): the
/// paper's rule by default, `mean` on request, anything else refused.
#[test]
fn pose_vote_options_parse_as_the_sdk_spells_them() {
    use maskedfusion::pipeline::PoseVote;
    let default = serde_json::to_value(EstimateOptions::default()).unwrap();
    assert_eq!(default["poseVote"], "most-confident");
    assert_eq!(default["poseHypotheses"], 1);
    assert_eq!(default["poseFlips"], false);
    assert_eq!(default["poseTurns"], 0);
    let mean: EstimateOptions = serde_json::from_str(r#"{"poseVote": "mean", "icpIterations": 30, "poseHypotheses": 8, "poseFlips": true}"#).unwrap();
    assert_eq!((mean.pose_vote, mean.icp_iterations, mean.pose_hypotheses, mean.pose_flips), (PoseVote::Mean, 30, 8, true));
    // `poseFlips` (earlier versions) is the half-turns; `poseTurns` overrides it.
    assert_eq!(mean.turn_steps(), 2);
    let quarter: EstimateOptions = serde_json::from_str(r#"{"poseTurns": 4, "poseFlips": true}"#).unwrap();
    assert_eq!(quarter.turn_steps(), 4);
    assert_eq!(EstimateOptions::default().turn_steps(), 0);
    for bad in [r#"{"poseVote": "median"}"#, r#"{"poseVote": "Mean"}"#, r#"{"poseVote": 1}"#, r#"{"poseFlips": 1}"#, r#"{"poseTurns": -1}"#, r#"{"poseTurns": true}"#] {
        assert!(serde_json::from_str::<EstimateOptions>(bad).is_err(), "{bad}");
    }
    // In range for serde, refused before any work.
    for turns in [1, 13, 1000] {
        let err = EstimateOptions { pose_turns: turns, ..Default::default() }.validate().unwrap_err();
        assert!(matches!(err, maskedfusion::Error::InvalidArgument(_)) && err.to_string().contains("poseTurns"), "{err}");
    }
    for turns in [0, 2, 4, 12] {
        EstimateOptions { pose_turns: turns, ..Default::default() }.validate().unwrap();
    }
}

/// Depth ICP after the networks: a typed error without model points; on the real LM-O sample
/// frame (annotated masks) the shipped model's poses move closer to the ground truth, scored with
/// the sample's own model points (not the bundle's meshes that ICP fits).
#[test]
fn icp_needs_model_points_and_brings_the_default_models_poses_closer() {
    use maskedfusion::{Pose, metrics};
    let device = Device::flex();
    let (frame, labels) = sample_frame();
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let icp = EstimateOptions { refine_iterations: 0, icp_iterations: 30, ..Default::default() };

    // The random lite bundle has no meshes: ICP cannot run, and says why.
    let lite = Estimator::from_bundle(&Bundle::from_bytes(&lite_bundle(&device)).unwrap(), device.clone()).unwrap();
    let masks = masks_from_labels(&labels, w, h, &lite);
    let err = lite.estimate_poses_blocking(&frame, &ProvidedMasks(masks.clone()), &icp).unwrap_err();
    assert!(matches!(err, maskedfusion::Error::InvalidArgument(_)) && err.to_string().contains("mesh"), "{err}");
    let hypotheses = EstimateOptions { refine_iterations: 0, pose_hypotheses: 4, ..Default::default() };
    let err = lite.estimate_poses_blocking(&frame, &ProvidedMasks(masks.clone()), &hypotheses).unwrap_err();
    assert!(matches!(err, maskedfusion::Error::InvalidArgument(_)) && err.to_string().contains("mesh"), "{err}");
    let flips = EstimateOptions { refine_iterations: 0, pose_flips: true, ..Default::default() };
    let err = lite.estimate_poses_blocking(&frame, &ProvidedMasks(masks.clone()), &flips).unwrap_err();
    assert!(matches!(err, maskedfusion::Error::InvalidArgument(_)) && err.to_string().contains("poseFlips") && err.to_string().contains("mesh"), "{err}");
    let turns = EstimateOptions { refine_iterations: 0, pose_turns: 4, ..Default::default() };
    let err = lite.estimate_poses_blocking(&frame, &ProvidedMasks(masks.clone()), &turns).unwrap_err();
    assert!(matches!(err, maskedfusion::Error::InvalidArgument(_)) && err.to_string().contains("poseTurns") && err.to_string().contains("mesh"), "{err}");
    // So do SegNet's depth blobs, which pose each candidate class with ICP.
    let blobs = EstimateOptions { refine_iterations: 0, segnet_blobs: true, ..Default::default() };
    let err = lite.estimate_poses_blocking(&frame, &lite.segmenter_for(&blobs).unwrap(), &blobs).unwrap_err();
    assert!(matches!(err, maskedfusion::Error::InvalidArgument(_)) && err.to_string().contains("segnetBlobs") && err.to_string().contains("mesh"), "{err}");
    let err = EstimateOptions { icp_iterations: 101, ..Default::default() }.validate().unwrap_err();
    assert!(err.to_string().contains("icpIterations"), "{err}");

    let bytes = std::fs::read(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/default.mfb")).expect("models/default.mfb");
    let est = Estimator::from_bundle(&Bundle::from_bytes(&bytes).unwrap(), device).unwrap();
    let masks = masks_from_labels(&labels, w, h, &est);
    let plain = est.estimate_poses_blocking(&frame, &ProvidedMasks(masks.clone()), &EstimateOptions { icp_iterations: 0, ..icp.clone() }).unwrap();
    let polished = est.estimate_poses_blocking(&frame, &ProvidedMasks(masks), &icp).unwrap();
    assert_eq!(plain.objects.len(), polished.objects.len());
    let text = std::fs::read_to_string(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("samples/lm_model_points.json")).unwrap();
    let models: serde_json::Value = serde_json::from_str(&text).unwrap();
    let gt: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(sample_dir().join("scene_gt.json")).unwrap()).unwrap();
    let (mut before, mut after, mut pass_before, mut pass_after) = (0.0, 0.0, 0, 0);
    // ICP is a local fit: it is held to the objects that start within its reach (a quarter of the
    // diameter); the others may come out better or worse (only the fit to the depth must improve).
    let (mut near, mut near_before, mut near_after) = (0, 0.0, 0.0);
    for (a, b) in plain.objects.iter().zip(&polished.objects) {
        assert_eq!(a.obj_id, b.obj_id);
        assert!(a.timings.icp_ms == 0.0 && b.timings.icp_ms > 0.0);
        let g = gt.as_array().unwrap().iter().find(|g| g["obj_id"] == a.obj_id).unwrap();
        let r: Vec<f64> = serde_json::from_value(g["cam_R_m2c"].clone()).unwrap();
        let t: Vec<f64> = serde_json::from_value(g["cam_t_m2c"].clone()).unwrap();
        let truth = Pose::from_rotation([[r[0], r[1], r[2]], [r[3], r[4], r[5]], [r[6], r[7], r[8]]], [t[0] / 1e3, t[1] / 1e3, t[2] / 1e3]).unwrap();
        let m = &models[a.obj_id.to_string()];
        let pts: Vec<[f64; 3]> = serde_json::from_value(m["points"].clone()).unwrap();
        let d = m["diameter_m"].as_f64().unwrap();
        let score = |p: &Pose| if m["symmetric"] == true { metrics::adds_est2gt(&pts, &truth, p).unwrap().0 } else { metrics::add(&pts, &truth, p).unwrap() };
        let (e0, e1) = (score(&a.pose), score(&b.pose));
        println!("{}: ADD(-S) {:.1} -> {:.1} mm (0.1 d = {:.1})", a.label, e0 * 1e3, e1 * 1e3, d * 100.0);
        before += e0;
        after += e1;
        if e0 < 0.25 * d {
            near += 1;
            near_before += e0;
            near_after += e1;
        }
        pass_before += (e0 < 0.1 * d) as usize;
        pass_after += (e1 < 0.1 * d) as usize;
    }
    println!("mean {:.1} -> {:.1} mm, passes {pass_before} -> {pass_after} of {}", before * 1e3 / plain.objects.len() as f64, after * 1e3 / plain.objects.len() as f64, plain.objects.len());
    println!("{near} objects start within 0.25 d: {:.1} -> {:.1} mm", near_before * 1e3, near_after * 1e3);
    // Measured (session 17's model): all 8 53.9 -> 53.3 mm, the 3 near ones (cat, eggbox, glue)
    // 53.6 -> 27.3 mm in sum, 1 -> 3 of 8 within 0.1 d; gross rotation errors stay.
    assert!(near >= 2, "too few objects near enough to test ICP on: {near}");
    assert!(near_after < 0.8 * near_before, "ICP should bring the near poses closer: {near_before} -> {near_after}");
    assert!(pass_after >= pass_before + 2, "passes {pass_before} -> {pass_after}");
}

/// `segnet_flip` averages SegNet's logits over the frame and its mirror image, so its labels
/// are exactly mirror-equivariant (640×480: the padding to SegNet's stride is at the bottom
/// only), which the plain SegNet is not; and on a rendered sample it still finds every object.
#[test]
fn segnet_flip_masks_mirror_with_the_frame() {
    let device = Device::flex();
    let bytes = std::fs::read(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/default.mfb")).expect("models/default.mfb");
    let est = Estimator::from_bundle(&Bundle::from_bytes(&bytes).unwrap(), device).unwrap();
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("samples/synt-000000-000013");
    let read = |f: &str| std::fs::read(dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
    let (k, scale) = parse_intrinsics_json(&String::from_utf8(read("camera.json")).unwrap(), None).unwrap();
    let rgb = RgbImage::decode(&read("rgb.png")).unwrap();
    let depth = DepthImage::decode_png(&read("depth.png"), scale.unwrap() as f32 / 1000.0).unwrap();
    let (w, h) = (rgb.width as usize, rgb.height as usize);
    assert_eq!((w, h), (640, 480));
    let mirror_rgb: Vec<u8> = (0..w * h).flat_map(|i| {
        let (r, c) = (i / w, i % w);
        let j = r * w + (w - 1 - c);
        rgb.data[3 * j..3 * j + 3].to_vec()
    }).collect();
    let mirror_depth: Vec<f32> = (0..w * h).map(|i| depth.data[(i / w) * w + (w - 1 - i % w)]).collect();
    let frame = RgbdFrame::new(rgb, depth, k).unwrap();
    let mirrored = RgbdFrame::new(
        RgbImage::from_interleaved(w as u32, h as u32, 3, &mirror_rgb).unwrap(),
        DepthImage::from_metres(w as u32, h as u32, mirror_depth).unwrap(),
        k,
    )
    .unwrap();
    let labels = |f: &RgbdFrame, flip: bool| {
        let masks = futures_lite::future::block_on(est.segmenter().unwrap().raw(true).flip(flip).segment(f)).unwrap();
        let mut out = vec![usize::MAX; w * h];
        for m in &masks {
            for (i, &v) in m.mask.data().iter().enumerate() {
                if v > 0 {
                    out[i] = m.class;
                }
            }
        }
        out
    };
    let unmirror = |l: &[usize]| -> Vec<usize> { (0..w * h).map(|i| l[(i / w) * w + (w - 1 - i % w)]).collect() };
    let (a, b) = (labels(&frame, true), unmirror(&labels(&mirrored, true)));
    assert!(a == b, "flip-averaged labels differ from their mirror on {} pixels", a.iter().zip(&b).filter(|(x, y)| x != y).count());
    let (p, q) = (labels(&frame, false), unmirror(&labels(&mirrored, false)));
    let differ = p.iter().zip(&q).filter(|(x, y)| x != y).count();
    assert!(differ > 0, "the plain SegNet is mirror-equivariant here: the check above proves nothing");
    // The flip-averaged masks still pose every annotated object of this sample.
    let options = EstimateOptions { refine_iterations: 0, segnet_flip: true, ..Default::default() };
    let found = est.estimate_poses_blocking(&frame, &est.segmenter_for(&options).unwrap(), &options).unwrap();
    let gt: serde_json::Value = serde_json::from_str(&String::from_utf8(read("scene_gt.json")).unwrap()).unwrap();
    for g in gt.as_array().unwrap() {
        assert!(found.objects.iter().any(|o| serde_json::Value::from(o.obj_id) == g["obj_id"]), "object {} not found", g["obj_id"]);
    }
}
