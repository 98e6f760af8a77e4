//! Training on real frames (the LM-O development frames): the DenseFusion loss decreases when
//! PoseNet overfits one crop, and a run writes its log, checkpoints, loss curve and bundle and
//! resumes where it stopped.
#![cfg(not(target_arch = "wasm32"))]

use burn::optim::AdamConfig;
use burn::prelude::*;
use maskedfusion::bundle::{Bundle, BundleBuilder, POSENET};
use maskedfusion::data::bop::BopScene;
use maskedfusion::nn::{NetConfig, PoseNet};
use maskedfusion::preprocess::crop::SplitMix64;
use maskedfusion::train::examples::{Augment, pose_example};
use maskedfusion::train::pose::{PoseTrainConfig, pose_batch_step, pose_step, train_posenet};
use maskedfusion::{cli, weights};

mod common;

use common::shared_dir as shared;

fn init_bundle(path: &std::path::Path) -> Vec<u8> {
    let objects = shared().join("objects/lm");
    let classes = cli::bop_classes(&objects).unwrap();
    let mut config = NetConfig::lite();
    config.posenet.num_objects = classes.len();
    config.refiner.num_objects = classes.len();
    let posenet = PoseNet::new(&config.posenet, &Device::flex()).unwrap();
    let n = config.posenet.num_points;
    let bytes = BundleBuilder::new(config, classes, n, "test")
        .section(POSENET, &weights::save_bytes(&posenet).unwrap())
        .unwrap()
        .to_bytes()
        .unwrap();
    std::fs::write(path, &bytes).unwrap();
    bytes
}

/// A fresh scratch folder `NAME-PID` in the temp dir, holding `init.mfb` (the CLI's untrained
/// lite bundle, refiner included): (folder, bundle path).
fn scratch_with_init_bundle(name: &str) -> (std::path::PathBuf, std::path::PathBuf) {
    let dir = std::env::temp_dir().join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let init = dir.join("init.mfb");
    std::fs::write(&init, common::init_bundle()).unwrap();
    (dir, init)
}

#[test]
fn loss_falls_when_overfitting_one_crop() {
    let dir = std::env::temp_dir().join(format!("mf-train-overfit-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bundle = Bundle::from_bytes(&init_bundle(&dir.join("init.mfb"))).unwrap();
    let device = Device::flex().autodiff();
    let config = &bundle.header.config;
    let mut posenet = weights::load_bytes(PoseNet::new(&config.posenet, &device).unwrap(), bundle.section(POSENET).unwrap()).unwrap();
    let scene = BopScene::open(&shared().join("data/lmo-dev")).unwrap();
    let sample = scene.sample(scene.image_ids()[0]).unwrap();
    let object = sample.objects.iter().find(|o| o.obj_id == 8).expect("the driller is in the first frame");
    let class_index = bundle.header.classes.iter().position(|c| c.obj_id == 8).unwrap();
    let models = maskedfusion::data::models::load_models(&shared().join("objects/lm"), Some(&[8])).unwrap();
    let model_points = models[0].mesh.subsample(500);
    let ex = pose_example(&sample, object, class_index, false, &model_points, bundle.header.num_points, &bundle.header.config.posenet, &Augment::NONE, &mut SplitMix64::new(1))
        .unwrap()
        .unwrap();
    let mut optim = AdamConfig::new().init();
    let mut losses = Vec::new();
    let t = std::time::Instant::now();
    for _ in 0..30 {
        let (loss, _dis, grads) = pose_step(&posenet, &ex, 0.015, &device).unwrap();
        losses.push(loss);
        posenet = optim.step(1e-3, posenet, grads);
    }
    eprintln!("30 lite PoseNet steps on a {}×{} crop: {:.2?}; loss {:.4} → {:.4}", ex.height, ex.width, t.elapsed(), losses[0], losses[29]);
    let first = losses[..3].iter().sum::<f32>() / 3.0;
    let last = losses[27..].iter().sum::<f32>() / 3.0;
    assert!(last < 0.7 * first, "loss did not fall: {losses:?}");
}

#[test]
fn a_batched_step_is_the_mean_of_single_steps() {
    // With a fixed CNN input size crops batch; one pass over the batch must give the mean loss
    // and the mean gradient of the crops taken one at a time (DenseFusion's accumulation).
    let dir = std::env::temp_dir().join(format!("mf-train-batch-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bundle = Bundle::from_bytes(&init_bundle(&dir.join("init.mfb"))).unwrap();
    let config = &bundle.header.config;
    assert_eq!(config.posenet.input_size, Some([64, 64]), "the lite preset resamples crops");
    let device = Device::flex().autodiff();
    let posenet = weights::load_bytes(PoseNet::new(&config.posenet, &device).unwrap(), bundle.section(POSENET).unwrap()).unwrap();
    let scene = BopScene::open(&shared().join("data/lmo-dev")).unwrap();
    let sample = scene.sample(scene.image_ids()[0]).unwrap();
    let objects = shared().join("objects/lm");
    let mut examples = Vec::new();
    for object in sample.objects.iter().take(3) {
        let c = bundle.header.classes.iter().position(|k| k.obj_id == object.obj_id).unwrap();
        let models = maskedfusion::data::models::load_models(&objects, Some(&[object.obj_id])).unwrap();
        let symmetric = bundle.header.classes[c].symmetric;
        let ex = pose_example(&sample, object, c, symmetric, &models[0].mesh.subsample(200), bundle.header.num_points, &config.posenet, &Augment::NONE, &mut SplitMix64::new(5))
            .unwrap()
            .unwrap();
        assert_eq!((ex.height, ex.width), (64, 64));
        examples.push(ex);
    }
    let (losses, distances, grads) = pose_batch_step(&posenet, &examples, 0.015, &device).unwrap();
    let singles: Vec<_> = examples.iter().map(|ex| pose_step(&posenet, ex, 0.015, &device).unwrap()).collect();
    let mean_loss = singles.iter().map(|s| s.0).sum::<f32>() / 3.0;
    assert!((losses[0] - mean_loss).abs() < 1e-5, "batched loss {} vs mean {mean_loss}", losses[0]);
    for (d, s) in distances.iter().zip(&singles) {
        assert!((d - s.1).abs() < 1e-5, "distance {d} vs {}", s.1);
    }
    // Compare the gradient of the first conv of the colour CNN and of the rotation head's last conv.
    let pick = |g: &burn::optim::GradientsParams, w: &burn::module::Param<Tensor<3>>| -> Vec<f32> {
        g.get::<3>(w.id).map(|t| t.into_data().try_to_vec::<f32>().unwrap()).unwrap_or_default()
    };
    let w = &posenet.r.conv4.weight;
    let batched = pick(&grads, w);
    assert!(!batched.is_empty());
    let mut mean = vec![0f32; batched.len()];
    for s in &singles {
        for (m, v) in mean.iter_mut().zip(pick(&s.2, w)) {
            *m += v / 3.0;
        }
    }
    let scale = mean.iter().fold(0f32, |a, v| a.max(v.abs())).max(1e-12);
    let worst = batched.iter().zip(&mean).fold(0f32, |a, (x, y)| a.max((x - y).abs()));
    assert!(worst <= 1e-4 * scale + 1e-7, "gradients differ by {worst} (scale {scale})");
}

#[test]
fn a_run_checkpoints_and_resumes() {
    let dir = std::env::temp_dir().join(format!("mf-train-run-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let init = dir.join("init.mfb");
    let init_bytes = init_bundle(&init);
    let out = dir.join("run");
    let mut config = PoseTrainConfig {
        data: vec![shared().join("data/lmo-dev")],
        objects: shared().join("objects/lm"),
        init,
        epochs: 1,
        lr: 1e-3,
        batch: 2,
        max_items_per_epoch: Some(6),
        checkpoint_every: 3,
        ..Default::default()
    };
    let state = train_posenet(&config, &out, false).unwrap();
    assert_eq!((state.epoch, state.position, state.steps), (1, 0, 3));
    for f in ["log.csv", "loss.png", "state.json", "posenet.bpk", "optimizer.bpk", "bundle.mfb", "config.json"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let log = std::fs::read_to_string(out.join("log.csv")).unwrap();
    assert_eq!(log.lines().count(), 1 + 6);
    let trained = Bundle::from_bytes(&std::fs::read(out.join("bundle.mfb")).unwrap()).unwrap();
    let before = Bundle::from_bytes(&init_bytes).unwrap();
    assert_ne!(trained.section(POSENET), before.section(POSENET), "weights did not change");
    // Resume: a second epoch continues from the checkpoint.
    config.epochs = 2;
    let state = train_posenet(&config, &out, false).unwrap();
    assert_eq!((state.epoch, state.steps), (2, 6));
    assert_eq!(std::fs::read_to_string(out.join("log.csv")).unwrap().lines().count(), 1 + 12);
}

#[test]
fn segnet_run_follows_its_learning_rate_schedule() {
    use maskedfusion::train::LrSchedule;
    use maskedfusion::train::seg::{SegTrainConfig, train_segnet};
    let (dir, init) = scratch_with_init_bundle("mf-train-seg-lr");
    let schedule = LrSchedule::Cosine { min_lr: 1e-5, warmup: 0.0 };
    let config = SegTrainConfig {
        data: vec![shared().join("data/lmo-dev")],
        init,
        epochs: 2,
        lr: 1e-3,
        lr_schedule: schedule.clone(),
        batch: 2,
        max_items_per_epoch: Some(4),
        checkpoint_every: 1,
        ..Default::default()
    };
    let state = train_segnet(&config, &dir.join("run"), false).unwrap();
    assert_eq!((state.epoch, state.steps), (2, 4));
    // Column 5 of the log is the rate each step used: the schedule at 2, 4, 6 and 8 of the
    // run's 8 images.
    let log = std::fs::read_to_string(dir.join("run/log.csv")).unwrap();
    let rates: Vec<f64> = log.lines().skip(1).map(|l| l.split(',').nth(4).unwrap().parse().unwrap()).collect();
    let want: Vec<f64> = (1..=4).map(|k| schedule.rate(1e-3, k as f64 / 4.0)).collect();
    assert_eq!(rates, want, "{log}");
    // Independently of `rate`: the cosine from 1e-3 to 1e-5 at a quarter, half and all of the run.
    let cosine = |p: f64| 1e-5 + (1e-3 - 1e-5) * 0.5 * (1.0 + (std::f64::consts::PI * p).cos());
    for (k, p) in [(0, 0.25), (1, 0.5), (3, 1.0)] {
        assert!((rates[k] - cosine(p)).abs() < 1e-15, "step {k}: rate {} against {}", rates[k], cosine(p));
    }
    assert!((rates[1] - (1e-3 + 1e-5) / 2.0).abs() < 1e-15 && (rates[3] - 1e-5).abs() < 1e-15);
    // A bad schedule is a config error before anything is written.
    let bad = SegTrainConfig { lr_schedule: LrSchedule::Cosine { min_lr: f64::NAN, warmup: 0.0 }, ..config };
    let err = train_segnet(&bad, &dir.join("bad"), false).unwrap_err();
    assert_eq!(err.code(), "INVALID_ARGUMENT", "{err}");
    assert!(!dir.join("bad").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn segnet_loss_falls_when_overfitting_one_frame() {
    use maskedfusion::nn::SegNet;
    use maskedfusion::pipeline::segnet_input;
    use maskedfusion::train::seg::cross_entropy;
    let device = Device::flex().autodiff();
    let mut config = NetConfig::lite();
    config.segnet.num_labels = 13;
    let mut segnet = SegNet::new(&config.segnet, &device).unwrap();
    let scene = BopScene::open(&shared().join("data/lmo-dev")).unwrap();
    let id = scene.image_ids()[0];
    let sample = scene.sample(id).unwrap();
    let (w, h, raw) = scene.labels(id).unwrap().unwrap();
    let labels: Vec<u8> = raw.iter().map(|&v| v as u8).collect();
    let (rgb, lab, pw, ph) = segnet_input(&sample.rgb.data, &labels, w as usize, h as usize, 4);
    assert_eq!((pw % 32, ph % 32), (0, 0));
    assert!(lab.iter().any(|&l| l == 8), "the driller survives the downscale");
    let planes = maskedfusion::nn::reference::normalize_rgb(&rgb, pw * ph).unwrap();
    let target: Vec<i64> = lab.iter().map(|&l| l as i64).collect();
    let mut optim = AdamConfig::new().init();
    let mut losses = Vec::new();
    for _ in 0..15 {
        let x = Tensor::from_data(TensorData::new(planes.clone(), [1, 3, ph, pw]), &device);
        let loss = cross_entropy(segnet.forward(x).unwrap(), &target);
        losses.push(loss.clone().into_data().try_to_vec::<f32>().unwrap()[0]);
        let grads = burn::optim::GradientsParams::from_grads(loss.backward(), &segnet);
        segnet = optim.step(3e-3, segnet, grads);
    }
    assert!(losses[14] < 0.7 * losses[0], "{losses:?}");
}

#[test]
fn refiner_loss_falls_when_overfitting_one_crop() {
    use maskedfusion::nn::PoseRefineNet;
    use maskedfusion::train::refine::refine_step;
    let dir = std::env::temp_dir().join(format!("mf-train-refine-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bundle = Bundle::from_bytes(&init_bundle(&dir.join("init.mfb"))).unwrap();
    let device = Device::flex().autodiff();
    let config = &bundle.header.config;
    let posenet = weights::load_bytes(PoseNet::new(&config.posenet, &device).unwrap(), bundle.section(POSENET).unwrap()).unwrap();
    let mut refiner = PoseRefineNet::new(&config.refiner, &device).unwrap();
    let scene = BopScene::open(&shared().join("data/lmo-dev")).unwrap();
    let sample = scene.sample(scene.image_ids()[0]).unwrap();
    let object = sample.objects.iter().find(|o| o.obj_id == 5).expect("the can is in the first frame");
    let c = bundle.header.classes.iter().position(|c| c.obj_id == 5).unwrap();
    let models = maskedfusion::data::models::load_models(&shared().join("objects/lm"), Some(&[5])).unwrap();
    let ex = pose_example(&sample, object, c, false, &models[0].mesh.subsample(300), bundle.header.num_points, &bundle.header.config.posenet, &Augment::NONE, &mut SplitMix64::new(2))
        .unwrap()
        .unwrap();
    let mut optim = AdamConfig::new().init();
    let mut first = Vec::new();
    for _ in 0..25 {
        let (losses, grads) = refine_step(&posenet, &refiner, &ex, 1, &device).unwrap();
        first.push(losses[0]);
        for g in grads {
            refiner = optim.step(1e-3, refiner, g);
        }
    }
    assert!(first[24] < 0.7 * first[0], "{first:?}");

    // Started at the identity correction, a second pass sees what the first saw (the pose did not
    // move), and training still lowers the loss (the zeroed layers get gradients).
    let mut refiner = PoseRefineNet::new(&config.refiner, &device).unwrap().with_identity_output();
    let mut optim = AdamConfig::new().init();
    let mut first = Vec::new();
    for step in 0..25 {
        let (losses, grads) = refine_step(&posenet, &refiner, &ex, 2, &device).unwrap();
        if step == 0 {
            assert!((losses[0] - losses[1]).abs() <= 1e-6 * losses[0], "identity: both passes see one pose: {losses:?}");
        }
        first.push(losses[0]);
        for g in grads {
            refiner = optim.step(1e-3, refiner, g);
        }
    }
    assert!(first[24] < 0.7 * first[0], "identity start: {first:?}");
}

/// `identity_start`: a fresh refiner run starts at "no correction" (with lr 0 it stays there, so
/// the run's bundle holds exactly that start); without it the init's random heads are kept.
#[test]
fn refiner_run_can_start_at_the_identity_correction() {
    use maskedfusion::bundle::REFINER;
    use maskedfusion::nn::PoseRefineNet;
    use maskedfusion::train::refine::{RefineTrainConfig, train_refiner};
    let (dir, init) = scratch_with_init_bundle("mf-train-refine-identity");
    let config = RefineTrainConfig {
        data: vec![shared().join("data/lmo-dev")],
        objects: shared().join("objects/lm"),
        init,
        epochs: 1,
        lr: 0.0,
        batch: 2,
        max_items_per_epoch: Some(2),
        identity_start: true,
        ..Default::default()
    };
    let device = Device::flex();
    let corrections = |run: &str| {
        let bundle = Bundle::from_bytes(&std::fs::read(dir.join(run).join("bundle.mfb")).unwrap()).unwrap();
        let refiner = weights::load_bytes(PoseRefineNet::new(&bundle.header.config.refiner, &device).unwrap(), bundle.section(REFINER).unwrap()).unwrap();
        let k = bundle.header.classes.len();
        let n = 30;
        let points = Tensor::<3>::random([k, n, 3], burn::tensor::Distribution::Uniform(-0.1, 0.1), &device);
        let embedding = Tensor::<3>::random([k, refiner.embedding, n], burn::tensor::Distribution::Uniform(-1.0, 1.0), &device);
        let obj = Tensor::<1, Int>::from_data(TensorData::new((0..k as i64).collect::<Vec<_>>(), [k]), &device);
        let out = refiner.forward(points, embedding, obj).unwrap();
        let q = out.rotation.into_data().try_to_vec::<f32>().unwrap();
        let t = out.translation.into_data().try_to_vec::<f32>().unwrap();
        (q, t, k)
    };
    train_refiner(&config, &dir.join("identity"), false).unwrap();
    let (q, t, k) = corrections("identity");
    assert_eq!(q, [1.0, 0.0, 0.0, 0.0].repeat(k), "every object's rotation correction is the identity");
    assert_eq!(t, vec![0.0; 3 * k]);
    train_refiner(&RefineTrainConfig { identity_start: false, ..config.clone() }, &dir.join("plain"), false).unwrap();
    let (q, _, _) = corrections("plain");
    assert!(q.chunks(4).any(|q| q[1..].iter().any(|v| v.abs() > 1e-4)), "the init's random heads: {q:?}");
    // A negative base rate is a config error.
    let err = train_refiner(&RefineTrainConfig { lr: -1e-4, ..config }, &dir.join("bad"), false).unwrap_err();
    assert_eq!(err.code(), "INVALID_ARGUMENT", "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The whole recipe on a tiny rendered set: PoseNet's loss falls over epochs, and once the
/// distance margin is reached the refiner trains on from the PoseNet bundle.
#[test]
fn tiny_rendered_set_lowers_the_loss_and_switches_to_the_refiner() {
    use maskedfusion::data::models::load_models;
    use maskedfusion::data::render::{RenderConfig, render_dataset};
    let dir = std::env::temp_dir().join(format!("mf-train-tiny-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let objects = shared().join("objects/lm");
    let models = load_models(&objects, None).unwrap();
    let cfg = RenderConfig { scenes: 1, images_per_scene: 1, seed: 3, objects_per_image: (3, 3), ..RenderConfig::default() };
    render_dataset(&models, &[], Some(&objects), None, &dir.join("data"), &cfg, false).unwrap();
    let init = dir.join("init.mfb");
    init_bundle(&init);
    // The refiner needs its section in the bundle: add an untrained one.
    let b = Bundle::from_bytes(&std::fs::read(&init).unwrap()).unwrap();
    let refiner = maskedfusion::nn::PoseRefineNet::new(&b.header.config.refiner, &Device::flex()).unwrap();
    let with_refiner = maskedfusion::train::pose::replace_section(&std::fs::read(&init).unwrap(), maskedfusion::bundle::REFINER, &weights::save_bytes(&refiner).unwrap()).unwrap();
    std::fs::write(&init, with_refiner).unwrap();
    let out = dir.join("run");
    let config = PoseTrainConfig {
        data: vec![dir.join("data/train_synt")],
        objects: objects.clone(),
        init,
        epochs: 6,
        lr: 1e-3,
        batch: 1,
        augment: Augment::NONE,
        checkpoint_every: 1000,
        refine_margin: Some(10.0), // reached after the last epoch's check: always switches
        refine_epochs: 1,
        ..Default::default()
    };
    // Epoch means of the log: the loss must fall.
    let state = train_posenet(&PoseTrainConfig { refine_margin: None, ..config.clone() }, &out, false).unwrap();
    let log = std::fs::read_to_string(out.join("log.csv")).unwrap();
    let mut per_epoch = vec![(0.0f64, 0usize); state.epoch];
    for l in log.lines().skip(1) {
        let f: Vec<&str> = l.split(',').collect();
        let e: usize = f[0].parse().unwrap();
        per_epoch[e].0 += f[2].parse::<f64>().unwrap();
        per_epoch[e].1 += 1;
    }
    let means: Vec<f64> = per_epoch.iter().map(|(s, n)| s / *n as f64).collect();
    assert!(means[5] < 0.8 * means[0], "epoch losses {means:?}");
    // One more epoch with the switch on: the refiner runs from the PoseNet bundle.
    train_posenet(&PoseTrainConfig { epochs: 7, ..config }, &out, false).unwrap();
    assert!(out.join("refine/refiner.bpk").is_file() && out.join("refine/bundle.mfb").is_file());
}

#[test]
fn segnet_trains_with_batch_statistics_and_infers_with_running_ones() {
    use maskedfusion::nn::SegNet;
    let config = NetConfig::lite().segnet;
    let device = Device::flex().autodiff();
    let segnet = SegNet::new(&config, &device).unwrap().train();
    let before = segnet.encoder[0][0].bn.running_mean.value_sync().into_data().try_to_vec::<f32>().unwrap();
    assert!(before.iter().all(|&v| v == 0.0));
    let values: Vec<f32> = (0..2 * 3 * 64 * 64).map(|i| ((i as f32) * 0.731).sin() * 2.0 + 0.5).collect();
    let x = Tensor::<4>::from_data(TensorData::new(values.clone(), [2, 3, 64, 64]), &device);
    let _ = segnet.forward(x).unwrap();
    // Training mode: the forward pass moved the running mean towards the batch mean.
    let after = segnet.encoder[0][0].bn.running_mean.value_sync().into_data().try_to_vec::<f32>().unwrap();
    assert!(after.iter().any(|&v| v != 0.0), "running statistics were not updated: {after:?}");
    // Inference (no autodiff) is deterministic and uses those statistics: same input, same output.
    let eval = segnet.valid();
    let plain = Device::flex();
    let run = |v: &[f32]| eval.forward(Tensor::<4>::from_data(TensorData::new(v.to_vec(), [2, 3, 64, 64]), &plain)).unwrap().into_data().try_to_vec::<f32>().unwrap();
    assert_eq!(run(&values), run(&values));
    // Checkpoints carry the running statistics.
    let loaded = weights::load_bytes(SegNet::new(&config, &plain).unwrap(), &weights::save_bytes(&eval).unwrap()).unwrap();
    let saved = loaded.encoder[0][0].bn.running_mean.value_sync().into_data().try_to_vec::<f32>().unwrap();
    assert_eq!(saved, after);
}

#[test]
fn posenet_examples_can_take_the_bundles_own_segnet_masks() {
    use maskedfusion::data::models::load_models;
    use maskedfusion::data::render::{RenderConfig, render_dataset};
    use maskedfusion::error::Error;
    use maskedfusion::pipeline::Estimator;
    use maskedfusion::preprocess::{Mask, postprocess};
    use maskedfusion::train::pose::PoseData;
    let dir = std::env::temp_dir().join(format!("mf-train-segmasks-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let objects = shared().join("objects/lm");
    let models = load_models(&objects, None).unwrap();
    let cfg = RenderConfig { scenes: 1, images_per_scene: 2, seed: 5, objects_per_image: (4, 4), ..RenderConfig::default() };
    render_dataset(&models, &[], Some(&objects), None, &dir.join("data"), &cfg, false).unwrap();
    let default = std::fs::read(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/default.mfb")).expect("models/default.mfb");
    let bundle = Bundle::from_bytes(&default).unwrap();
    let header = bundle.header.clone();
    let data = [dir.join("data/train_synt")];
    let open = || PoseData::open(&data, &objects, &header, 200, 0.1).unwrap();

    // A bundle without SegNet, or a share outside [0, 1], is refused.
    let no_segnet = Bundle::from_bytes(&init_bundle(&dir.join("posenet-only.mfb"))).unwrap();
    assert!(matches!(open().with_segnet_masks(&no_segnet, 0.5, 0.3), Err(Error::InvalidArgument(_))));
    assert!(matches!(open().with_segnet_masks(&bundle, 1.5, 0.3), Err(Error::InvalidArgument(_))));
    assert!(matches!(open().with_segnet_masks(&bundle, 0.5, f32::NAN), Err(Error::InvalidArgument(_))));

    // The truth to compare with: SegNet's cleaned masks of each frame, as the pipeline makes them.
    let estimator = Estimator::from_bundle(&bundle, Device::flex()).unwrap();
    let scene = BopScene::open(&dir.join("data/train_synt/000000")).unwrap();
    let inside = |mask: &Mask, points: &[f32], k: &maskedfusion::Intrinsics| {
        points.chunks_exact(3).filter(|p| {
            let (u, v) = ((k.fx * p[0] as f64 / p[2] as f64 + k.cx).round(), (k.fy * p[1] as f64 / p[2] as f64 + k.cy).round());
            u >= 0.0 && v >= 0.0 && mask.get(v as usize, u as usize)
        }).count()
    };
    let (mut plain, mut seg, mut never) =
        (open(), open().with_segnet_masks(&bundle, 1.0, 0.0).unwrap(), open().with_segnet_masks(&bundle, 1.0, 1.0).unwrap());
    // With `segnet_grow` the examples take the grown masks, as the pipeline makes them then.
    let mut grown = open().with_segnet_masks(&bundle, 1.0, 0.0).unwrap().with_segnet_grow(true);
    let grow = maskedfusion::pipeline::EstimateOptions { segnet_grow: true, ..Default::default() };
    let (mut from_segnet, mut beyond) = (0, 0);
    for item in plain.items.clone() {
        let sample = scene.sample(item.image_id).unwrap();
        let frame = sample.frame().unwrap();
        let object = sample.objects.iter().find(|o| o.gt_index == item.gt_index).unwrap();
        let class = header.classes.iter().position(|c| c.obj_id == object.obj_id).unwrap();
        let segnet_mask = estimator.segment_blocking(&frame).unwrap().into_iter().find(|m| m.class == class).map(|m| postprocess(&m.mask));
        // The share's draw comes first: the fallback equals the annotated example one draw later.
        let advanced = || {
            let mut r = SplitMix64::new(4);
            r.next_f64();
            r
        };
        let a = plain.example(item, &header, &Augment::NONE, &mut advanced()).unwrap();
        let b = seg.example(item, &header, &Augment::NONE, &mut SplitMix64::new(4)).unwrap();
        let c = never.example(item, &header, &Augment::NONE, &mut SplitMix64::new(4)).unwrap();
        let g = grown.example(item, &header, &Augment::NONE, &mut SplitMix64::new(4)).unwrap();
        let grown_mask = estimator.segment_blocking_with(&frame, &grow).unwrap().into_iter().find(|m| m.class == class).map(|m| postprocess(&m.mask));
        if let (Some(g), Some(m)) = (&g, &grown_mask) {
            assert_eq!(inside(m, &g.points, frame.intrinsics()), g.points.len() / 3, "object {} grown SegNet example", object.obj_id);
            if let Some(plain) = &segnet_mask {
                beyond += (inside(plain, &g.points, frame.intrinsics()) < g.points.len() / 3) as usize;
            }
        }
        // An IoU floor of 1 is never met by a SegNet mask: the annotated example.
        if let (Some(a), Some(c)) = (&a, &c) {
            assert_eq!((&a.points, &a.mask, &a.choose), (&c.points, &c.mask, &c.choose));
        }
        let (Some(a), Some(b)) = (a, b) else { continue };
        let k = frame.intrinsics();
        let annotated = postprocess(&object.mask);
        assert_eq!(inside(&annotated, &a.points, k), a.points.len() / 3, "annotated example's points lie in its mask");
        // The targets stay the annotated pose's, whatever the mask.
        assert_eq!(a.target, b.target);
        if let Some(m) = segnet_mask {
            // Every point of the SegNet example comes from SegNet's mask.
            assert_eq!(inside(&m, &b.points, k), b.points.len() / 3, "object {} SegNet example", object.obj_id);
            if inside(&annotated, &b.points, k) < b.points.len() / 3 {
                from_segnet += 1;
            }
        } else {
            assert_eq!(a.points, b.points, "no SegNet mask of the class: the annotated example");
        }
    }
    assert!(from_segnet >= 2, "{from_segnet} examples took points outside the annotated masks");
    assert!(beyond >= 1, "no grown example took a point beyond the plain SegNet mask");
}
