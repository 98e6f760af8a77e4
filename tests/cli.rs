//! The command line end to end: `init-bundle` → `estimate` (with the sample's own masks, an
//! overlay) → typed errors with exit status 2 on bad input.
#![cfg(not(target_arch = "wasm32"))]

use std::path::PathBuf;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_maskedfusion"))
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A fresh scratch folder for one test.
fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mf-cli-{tag}{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `init-bundle` for the shared LM objects into `out` (untrained lite networks).
fn init_bundle_at(out: &std::path::Path) {
    let objects = root().join("../shared/objects/lm");
    assert!(objects.is_dir(), "shared object models not found at {}", objects.display());
    let run = bin().args(["init-bundle", "--objects"]).arg(&objects).arg("--out").arg(out).output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
}

#[test]
fn estimate_on_the_sample_with_its_masks() {
    let dir = scratch("");
    let model = dir.join("lite.mfb");
    init_bundle_at(&model);
    let s = root().join("samples/lmo-000003");
    let overlay = dir.join("overlay.png");
    // `estimate` on the sample's RGB and intrinsics with the given depth, model and extra flags.
    let estimate = |depth: &str, model: &std::path::Path, extra: &[&std::ffi::OsStr]| {
        bin()
            .arg("estimate")
            .arg("--rgb")
            .arg(s.join("rgb.png"))
            .arg("--depth")
            .arg(s.join(depth))
            .arg("--intrinsics")
            .arg(s.join("camera.json"))
            .arg("--model")
            .arg(model)
            .args(extra)
            .output()
            .unwrap()
    };
    let masks = s.join("label.png");
    let out = estimate("depth.png", &model, &["--masks".as_ref(), masks.as_os_str(), "--overlay".as_ref(), overlay.as_os_str()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let objs = v["objects"].as_array().unwrap();
    assert_eq!(objs.len(), 8, "one pose per LM-O object of the sample");
    let names: Vec<&str> = objs.iter().map(|o| o["label"].as_str().unwrap()).collect();
    assert!(names.contains(&"driller") && names.contains(&"eggbox"));
    let img = image::open(&overlay).unwrap();
    assert_eq!((img.width(), img.height()), (640, 480));

    // Bad input: an 8-bit image given as depth is a typed error with exit status 2.
    let out = estimate("label.png", &model, &[]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("INVALID_IMAGE"));
    // A foreign model file.
    let out = estimate("depth.png", &s.join("camera.json"), &[]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("INVALID_WEIGHTS"));
}

#[test]
fn render_then_export_a_sample_that_preprocess_reads() {
    let objects = root().join("../shared/objects/lm");
    assert!(objects.is_dir(), "shared object models not found at {}", objects.display());
    let dir = std::env::temp_dir().join(format!("mf-cli-export-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = bin()
        .args(["render", "--objects"])
        .arg(&objects)
        .arg("--out")
        .arg(dir.join("data"))
        .args(["--scenes", "1", "--images-per-scene", "1", "--seed", "5"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let sample = dir.join("sample");
    let out = bin().arg("export-sample").arg("--scene").arg(dir.join("data/train_synt/000000")).args(["--image", "0", "--out"]).arg(&sample).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let gt: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(sample.join("scene_gt.json")).unwrap()).unwrap();
    let n = gt.as_array().unwrap().len();
    assert!(n >= 1);
    // The exported files are a frame the pre-processing reads, with the ground truth's objects.
    let out = bin()
        .arg("preprocess")
        .arg("--rgb")
        .arg(sample.join("rgb.png"))
        .arg("--depth")
        .arg(sample.join("depth.png"))
        .arg("--intrinsics")
        .arg(sample.join("camera.json"))
        .arg("--labels")
        .arg(sample.join("label.png"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let found = v["objects"].as_array().map_or(0, |a| a.len());
    assert!(found >= 1 && found <= n, "{found} objects pre-processed, {n} in the ground truth");
    // A missing image is a typed error.
    let out = bin().arg("export-sample").arg("--scene").arg(dir.join("data/train_synt/000000")).args(["--image", "7", "--out"]).arg(dir.join("x")).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn compose_bundle_takes_sections_from_runs_and_checks_they_fit() {
    use burn::prelude::Device;
    use maskedfusion::bundle::{Bundle, BundleBuilder, POSENET, REFINER, SEGNET};
    let dir = scratch("compose-");
    let (a, b) = (dir.join("a.mfb"), dir.join("b.mfb"));
    for p in [&a, &b] {
        init_bundle_at(p);
    }
    let out = dir.join("c.mfb");
    let run = bin()
        .arg("compose-bundle")
        .arg("--base")
        .arg(&a)
        .arg("--segnet")
        .arg(&b)
        .args(["--no-refiner", "--description", "composed"])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let (ba, bb) = (Bundle::from_bytes(&std::fs::read(&a).unwrap()).unwrap(), Bundle::from_bytes(&std::fs::read(&b).unwrap()).unwrap());
    let c = Bundle::from_bytes(&std::fs::read(&out).unwrap()).unwrap();
    // Freshly initialised networks differ between the two bundles, so the origin is visible.
    assert_ne!(ba.section(SEGNET), bb.section(SEGNET));
    assert_eq!(c.section(SEGNET), bb.section(SEGNET));
    assert_eq!(c.section(POSENET), ba.section(POSENET));
    assert!(c.section(REFINER).is_none());
    assert_eq!(c.header.description, "composed");
    assert_eq!(c.header.classes, ba.header.classes);
    assert!(c.mesh(ba.header.classes[0].obj_id).is_some(), "display meshes are kept");
    // A bundle with another class table does not fit.
    let h = &ba.header;
    let mut classes = h.classes.clone();
    classes[0].name = "not the same object".into();
    let other = BundleBuilder::new(h.config.clone(), classes, h.num_points, "renamed class")
        .section(SEGNET, ba.section(SEGNET).unwrap())
        .unwrap()
        .section(POSENET, ba.section(POSENET).unwrap())
        .unwrap()
        .to_bytes()
        .unwrap();
    let o = dir.join("other.mfb");
    std::fs::write(&o, other).unwrap();
    let err = maskedfusion::cli::compose_bundle(&a, Some(&o), None, false, false, None).unwrap_err();
    assert!(err.to_string().contains("classes differ"), "{err}");
    // --f16: the same networks with half-precision weights, a smaller file that still loads.
    let half = dir.join("half.mfb");
    let run = bin().arg("compose-bundle").arg("--base").arg(&out).arg("--f16").arg("--out").arg(&half).output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let h = Bundle::from_bytes(&std::fs::read(&half).unwrap()).unwrap();
    for name in [SEGNET, POSENET] {
        let want = maskedfusion::weights::to_half_bytes(c.section(name).unwrap()).unwrap();
        assert_eq!(h.section(name), Some(want.as_slice()), "{name} in f16");
        assert!(want.len() * 10 < c.section(name).unwrap().len() * 6, "{name}: {} bytes in f16", want.len());
    }
    assert!(maskedfusion::pipeline::Estimator::from_bundle(&h, Device::flex()).is_ok());
}

#[test]
fn sample_is_the_main_job() {
    let run = |args: &[&str]| -> serde_json::Value {
        let out = bin().arg("sample").args(args).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let v = run(&[]);
    if root().join("models/default.mfb").is_file() {
        // The shipped model on the bundled samples: every sample that samples/index.json marks
        // `verified` must have all its objects found and posed within 10 % of their diameter,
        // with the paper's pose rule and with the confidence-weighted vote.
        let index: Vec<serde_json::Value> = serde_json::from_str(&std::fs::read_to_string(root().join("samples/index.json")).unwrap()).unwrap();
        let verified: Vec<&serde_json::Value> = index.iter().filter(|e| e["verified"] == true).map(|e| &e["dir"]).collect();
        assert!(!verified.is_empty(), "samples/index.json marks no sample verified");
        let mean = run(&["--vote", "mean"]);
        for (rule, v) in [("most-confident", &v), ("mean", &mean)] {
            let samples = v["samples"].as_array().expect("per-sample results");
            assert_eq!(samples.len(), index.len());
            for s in samples.iter().filter(|s| verified.contains(&&s["sample"])) {
                for o in s["objects"].as_array().unwrap() {
                    assert_eq!(o["pass"], true, "{rule}: sample {}: {o}", s["sample"]);
                }
            }
        }
        // The vote reaches the estimator: other translations, the same objects.
        let translations = |v: &serde_json::Value| -> Vec<serde_json::Value> {
            v["samples"].as_array().unwrap().iter().flat_map(|s| s["objects"].as_array().unwrap().iter().map(|o| o["translation_m"].clone())).collect()
        };
        let (a, b) = (translations(&v), translations(&mean));
        assert_eq!(a.len(), b.len());
        assert!(a.iter().zip(&b).all(|(x, y)| x != y), "--vote mean left a pose unchanged");
        // `--segnet`: the model's own SegNet instead of the annotated masks, which is what the
        // `--segnet-*` options act on. With the options the demo page turns on (and its
        // depth-fit filter), every verified sample is still posed right from its RGB-D alone.
        let segnet = run(&["--segnet", "--vote", "mean", "--icp", "30", "--hypotheses", "8", "--turns", "4", "--segnet-blobs", "--segnet-grow", "--min-depth-fit", "-0.2"]);
        for s in segnet["samples"].as_array().unwrap() {
            assert_eq!(s["masks"], "SegNet", "{}", s["sample"]);
            if verified.contains(&&s["sample"]) {
                for o in s["objects"].as_array().unwrap() {
                    assert_eq!(o["pass"], true, "SegNet masks: sample {}: {o}", s["sample"]);
                    assert!(o["depth_fit"].as_f64().is_some_and(|f| f >= -0.2), "{o}");
                }
            }
        }
        let bad = bin().args(["sample", "--vote", "median"]).output().unwrap();
        assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("most-confident, mean"));
        let bad = bin().args(["sample", "--min-depth-fit", "2"]).output().unwrap();
        assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("minDepthFit"));
        let bad = bin().args(["sample", "--min-pixels", "0"]).output().unwrap();
        assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("minPixels"));
        // `--min-pixels` reaches the estimator: no object covers 100,000 of a frame's pixels.
        let none = run(&["--min-pixels", "100000"]);
        for s in none["samples"].as_array().unwrap() {
            assert!(s["objects"].as_array().unwrap().iter().all(|o| o["found"] == false), "{}", s["sample"]);
        }
    } else {
        // No default model in this build: pre-processing of the LM-O sample against its ground truth.
        assert!(v["note"].as_str().unwrap().contains("no default model"));
        let objects = v["objects"].as_array().unwrap();
        assert_eq!(objects.len(), 8);
        for o in objects {
            assert!(o["raw_mask_cloud_to_gt_model_mm"].as_f64().unwrap() < 10.0, "{o}");
        }
    }
}

#[test]
fn widen_segnet_keeps_the_logits_and_composes_onto_a_base() {
    use burn::prelude::*;
    use maskedfusion::bundle::{Bundle, POSENET, SEGNET};
    use maskedfusion::nn::SegNet;
    let dir = scratch("widen-");
    let (a, wide, composed) = (dir.join("a.mfb"), dir.join("wide.mfb"), dir.join("c.mfb"));
    init_bundle_at(&a);
    let run = bin().args(["widen-segnet", "--bundle"]).arg(&a).args(["--stages", "8,16,48,96,96", "--out"]).arg(&wide).output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let narrow = bin().args(["widen-segnet", "--bundle"]).arg(&a).args(["--stages", "4,16,48,96,96", "--out"]).arg(dir.join("x.mfb")).output().unwrap();
    assert!(!narrow.status.success() && String::from_utf8_lossy(&narrow.stderr).contains("narrower"));
    let (ba, bw) = (Bundle::from_bytes(&std::fs::read(&a).unwrap()).unwrap(), Bundle::from_bytes(&std::fs::read(&wide).unwrap()).unwrap());
    assert_eq!(bw.header.config.segnet.stages, [8, 16, 48, 96, 96]);
    assert_eq!(bw.header.segmentation_downscale, ba.header.segmentation_downscale, "the input scale stays without --downscale");
    assert_eq!(bw.section(POSENET), ba.section(POSENET), "only the SegNet changes");
    // --downscale changes only the input scale; out of range is refused.
    let rescaled = dir.join("half.mfb");
    let run = bin().args(["widen-segnet", "--bundle"]).arg(&a).args(["--stages", "8,16,32,64,64", "--downscale", "2", "--out"]).arg(&rescaled).output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let br = Bundle::from_bytes(&std::fs::read(&rescaled).unwrap()).unwrap();
    assert_eq!((br.header.segmentation_downscale, br.header.config.segnet.stages), (2, ba.header.config.segnet.stages));
    let bad = bin().args(["widen-segnet", "--bundle"]).arg(&a).args(["--stages", "8,16,32,64,64", "--downscale", "0", "--out"]).arg(dir.join("y.mfb")).output().unwrap();
    assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("--downscale"));
    let device = Device::flex();
    let load = |b: &Bundle| maskedfusion::weights::load_bytes(SegNet::new(&b.header.config.segnet, &device).unwrap(), b.section(SEGNET).unwrap()).unwrap();
    let x = Tensor::<4>::random([1, 3, 96, 128], burn::tensor::Distribution::Uniform(-2.0, 2.0), &device);
    let want = load(&ba).forward(x.clone()).unwrap().into_data().try_to_vec::<f32>().unwrap();
    let same = load(&br).forward(x.clone()).unwrap().into_data().try_to_vec::<f32>().unwrap();
    let got = load(&bw).forward(x).unwrap().into_data().try_to_vec::<f32>().unwrap();
    let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1.0);
    let worst = got.iter().zip(&want).map(|(p, q)| (p - q).abs()).fold(0.0f32, f32::max);
    assert!(worst < 1e-4 * scale, "widened SegNet logits differ by {worst}");
    assert_eq!(same, want, "the rescaled bundle's SegNet is the same network");
    // The wider SegNet (and its config) composes onto a base with the original widths.
    let run = bin().arg("compose-bundle").arg("--base").arg(&a).arg("--segnet").arg(&wide).arg("--out").arg(&composed).output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let c = Bundle::from_bytes(&std::fs::read(&composed).unwrap()).unwrap();
    assert_eq!(c.header.config.segnet.stages, [8, 16, 48, 96, 96]);
    assert_eq!(c.section(SEGNET), bw.section(SEGNET));
    maskedfusion::pipeline::Estimator::from_bundle(&c, device).expect("the composed bundle loads");
}

#[test]
fn calibrate_segnet_moves_only_the_class_priors_and_does_not_lower_the_iou() {
    use burn::prelude::*;
    use maskedfusion::bundle::{Bundle, POSENET, SEGNET};
    use maskedfusion::nn::SegNet;
    let objects = root().join("../shared/objects/lm");
    assert!(objects.is_dir(), "shared object models not found at {}", objects.display());
    let dir = scratch("calibrate-");
    let data = dir.join("data");
    let _ = std::fs::remove_dir_all(&data);
    let run = bin().args(["render", "--objects"]).arg(&objects).arg("--out").arg(&data).args(["--scenes", "1", "--images-per-scene", "3", "--seed", "8"]).output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let (base, out) = (root().join("models/default.mfb"), dir.join("cal.mfb"));
    let run = bin().args(["calibrate-segnet", "--bundle"]).arg(&base).arg("--data").arg(data.join("train_synt")).args(["--max-offset", "2", "--out"]).arg(&out).output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let v: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    let cal = &v["calibration"];
    assert_eq!(cal["frames"], 3);
    let offsets: Vec<f32> = cal["offsets"].as_array().unwrap().iter().map(|o| o.as_f64().unwrap() as f32).collect();
    let (b, c) = (Bundle::from_bytes(&std::fs::read(&base).unwrap()).unwrap(), Bundle::from_bytes(&std::fs::read(&out).unwrap()).unwrap());
    assert_eq!(offsets.len(), b.header.config.segnet.num_labels);
    assert_eq!(offsets[0], 0.0, "the background is the reference");
    assert!(offsets.iter().all(|o| o.abs() <= 2.0 && (o * 4.0).fract() == 0.0), "within ±2 on the 0.25 grid: {offsets:?}");
    let (before, after) = (cal["mean_object_iou_before"].as_f64().unwrap(), cal["mean_object_iou_after"].as_f64().unwrap());
    assert!(after >= before && before > 0.0, "mean object IoU {before} -> {after}");
    assert_eq!(c.section(POSENET), b.section(POSENET), "only the SegNet changes");
    // The calibrated SegNet's logits are the old ones plus one constant per label.
    let device = Device::flex();
    let load = |b: &Bundle| maskedfusion::weights::load_bytes(SegNet::new(&b.header.config.segnet, &device).unwrap(), b.section(SEGNET).unwrap()).unwrap();
    let x = Tensor::<4>::random([1, 3, 64, 96], burn::tensor::Distribution::Uniform(-2.0, 2.0), &device);
    let want = load(&b).forward(x.clone()).unwrap().into_data().try_to_vec::<f32>().unwrap();
    let got = load(&c).forward(x.clone()).unwrap().into_data().try_to_vec::<f32>().unwrap();
    // The largest gap between `logits` and the base's plus one offset per label plane.
    let gap = |logits: &[f32], offsets: &[f32]| logits.iter().zip(&want).enumerate().map(|(i, (g, w))| (g - w - offsets[i / (64 * 96)]).abs()).fold(0.0f32, f32::max);
    let worst = gap(&got, &offsets);
    assert!(worst < 1e-3, "logits differ from base + offset by {worst}");
    // Given offsets are folded the same way: logits = base + offset, whatever the data says.
    let mut given_offsets = offsets.clone();
    given_offsets[1] += 1.5;
    let list = given_offsets.iter().map(f32::to_string).collect::<Vec<_>>().join(",");
    let given = dir.join("given.mfb");
    let run = bin().args(["calibrate-segnet", "--bundle"]).arg(&base).args(["--offsets", &list, "--out"]).arg(&given).output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let g = Bundle::from_bytes(&std::fs::read(&given).unwrap()).unwrap();
    assert_eq!(g.section(POSENET), b.section(POSENET), "only the SegNet changes");
    let folded = load(&g).forward(x).unwrap().into_data().try_to_vec::<f32>().unwrap();
    let worst = gap(&folded, &given_offsets);
    assert!(worst < 1e-3, "logits differ from base + given offset by {worst}");
    let short = bin().args(["calibrate-segnet", "--bundle"]).arg(&base).args(["--offsets", "0,-1", "--out"]).arg(dir.join("s.mfb")).output().unwrap();
    let err = String::from_utf8_lossy(&short.stderr);
    assert!(short.status.code() == Some(2) && err.contains(&format!("2 logit offsets for {} labels", offsets.len())), "{err}");
    // The fitting's own settings mean nothing with given offsets: asking for both is an error.
    let both = bin().args(["calibrate-segnet", "--bundle"]).arg(&base).args(["--offsets", &list, "--max-offset", "2", "--out"]).arg(dir.join("b.mfb")).output().unwrap();
    assert!(!both.status.success() && String::from_utf8_lossy(&both.stderr).contains("cannot be used with"), "{}", String::from_utf8_lossy(&both.stderr));
    // Bad bounds and a bundle without frames are typed errors (exit status 2).
    let bad = bin().args(["calibrate-segnet", "--bundle"]).arg(&base).arg("--data").arg(data.join("train_synt")).args(["--max-offset", "20", "--out"]).arg(dir.join("x.mfb")).output().unwrap();
    assert!(bad.status.code() == Some(2) && String::from_utf8_lossy(&bad.stderr).contains("logit offset"), "{}", String::from_utf8_lossy(&bad.stderr));
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let none = bin().args(["calibrate-segnet", "--bundle"]).arg(&base).arg("--data").arg(&empty).args(["--out"]).arg(dir.join("y.mfb")).output().unwrap();
    assert_eq!(none.status.code(), Some(2), "{}", String::from_utf8_lossy(&none.stderr));
}
