//! Data-parallel training through burn's `MultiDevicesTrainStep` (`train::parallel`). For each
//! of the three networks: a batch split over two devices gives the gradient of the whole batch on
//! one (SegNet: the sum of its shares, since batch-statistics BatchNorm is per device), and over
//! two different devices (flex + ndarray, so gradients really cross devices) the sum of the shares
//! run alone on their devices. A whole run trains on flex + ndarray. On a GPU box the same code
//! runs on `cuda:0,cuda:1`.
#![cfg(not(target_arch = "wasm32"))]

use burn::optim::GradientsParams;
use burn::prelude::*;
use maskedfusion::bundle::{Bundle, POSENET, REFINER, SEGNET};
use maskedfusion::data::bop::BopScene;
use maskedfusion::nn::{PoseNet, PoseRefineNet, SegNet};
use maskedfusion::preprocess::crop::SplitMix64;
use maskedfusion::train::examples::{Augment, PoseExample, pose_example};
use maskedfusion::train::parallel::{DataParallel, split_shares};
use maskedfusion::train::pose::{PoseShare, PoseTrainConfig, train_posenet};
use maskedfusion::train::refine::{RefineShare, RefinerTraining};
use maskedfusion::train::seg::{SegImage, SegShare, class_balance_weights};
use maskedfusion::weights;

mod common;

use common::shared_dir as shared;

fn bundle() -> Bundle {
    Bundle::from_bytes(&common::init_bundle()).unwrap()
}

fn flex() -> Device {
    Device::flex().autodiff()
}

#[allow(deprecated)]
fn ndarray() -> Device {
    Device::ndarray().autodiff()
}

/// Four crops of the first LM-O frame.
fn examples(bundle: &Bundle) -> Vec<PoseExample> {
    let scene = BopScene::open(&shared().join("data/lmo-dev")).unwrap();
    let sample = scene.sample(scene.image_ids()[0]).unwrap();
    let objects = shared().join("objects/lm");
    let h = &bundle.header;
    sample
        .objects
        .iter()
        .take(4)
        .map(|object| {
            let c = h.classes.iter().position(|k| k.obj_id == object.obj_id).unwrap();
            let models = maskedfusion::data::models::load_models(&objects, Some(&[object.obj_id])).unwrap();
            pose_example(&sample, object, c, h.classes[c].symmetric, &models[0].mesh.subsample(200), h.num_points, &h.config.posenet, &Augment::NONE, &mut SplitMix64::new(9))
                .unwrap()
                .unwrap()
        })
        .collect()
}

/// Every gradient of `module`'s parameters, flattened in visiting order.
fn all_grads<M: burn::module::Module>(module: &M, grads: &GradientsParams) -> Vec<Vec<f32>> {
    struct Collect<'a> {
        grads: &'a GradientsParams,
        out: Vec<Vec<f32>>,
    }
    impl burn::module::ModuleVisitor for Collect<'_> {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
            let g = self.grads.get::<D>(param.id).map(|t| t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()).unwrap_or_default();
            self.out.push(g);
        }
    }
    let mut c = Collect { grads, out: Vec::new() };
    module.visit(&mut c);
    c.out
}

/// The two gradient sets agree parameter by parameter, relative to each parameter's largest
/// gradient, plus 1e-5 of the largest of all, and enough of them are non-zero to mean something.
/// The absolute part is f32 rounding: a weight's gradient sums thousands of terms, which the two
/// sides add in other orders (and a conv bias before BatchNorm has a gradient that is zero but
/// for rounding); on a loaded machine a PoseNet weight whose own gradients are 250× below the
/// largest differed by 4.2e-6 of it. A lost or doubled share moves gradients by their own size.
fn assert_same_grads(single: &[Vec<f32>], multi: &[Vec<f32>], what: &str) {
    assert_eq!(single.len(), multi.len());
    let global = single.iter().flatten().fold(0f32, |m, v| m.max(v.abs()));
    let mut compared = 0;
    for (i, (a, b)) in single.iter().zip(multi).enumerate() {
        assert_eq!(a.len(), b.len(), "{what}: parameter {i} has a gradient on one side only");
        let scale = a.iter().fold(0f32, |m, v| m.max(v.abs()));
        if scale == 0.0 {
            continue;
        }
        compared += 1;
        let worst = a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
        let tolerance = 2e-4 * scale + 1e-5 * global;
        assert!(worst <= tolerance, "{what}: parameter {i} differs by {worst} (largest gradient {scale}, of all {global})");
    }
    assert!(compared >= single.len() / 2, "{what}: only {compared} of {} parameters have gradients", single.len());
}


/// The gradients of `shares` run one at a time, each alone on the device it would get in a
/// data-parallel step over `devices`, summed on the first device.
fn sum_of_shares_alone<M>(model: &M, shares: Vec<<M as burn::train::TrainStep>::Input>, devices: &[Device]) -> (f32, GradientsParams)
where
    M: burn::train::LearnerModel + burn::train::TrainStep<Output = maskedfusion::train::parallel::ShareOutput>,
{
    let mut sum = burn::optim::GradientsAccumulator::<M>::new();
    let mut loss = 0.0f32;
    for (share, device) in shares.into_iter().zip(devices) {
        let (out, g) = DataParallel::<M>::new(vec![device.clone()]).unwrap().step(model, vec![share]).unwrap();
        loss += out.iter().flat_map(|o| o.losses.iter()).sum::<f32>();
        sum.accumulate(model, g.to_device(&devices[0], model));
    }
    (loss, sum.grads())
}

#[test]
fn posenet_batch_split_over_two_devices_has_the_single_device_gradient() {
    let bundle = bundle();
    let exs = examples(&bundle);
    let cfg = &bundle.header.config.posenet;
    let posenet = weights::load_bytes(PoseNet::new(cfg, &flex()).unwrap(), bundle.section(POSENET).unwrap()).unwrap();
    let shares = |parts: usize| -> Vec<PoseShare> {
        split_shares(exs.clone(), parts)
            .into_iter()
            .enumerate()
            .map(|(index, examples)| PoseShare { index, fraction: examples.len() as f32 / exs.len() as f32, examples, w: 0.015 })
            .collect()
    };
    // The split itself: two shares on two devices of one backend give the whole batch's gradient.
    let one = DataParallel::<PoseNet>::new(vec![flex()]).unwrap();
    let two = DataParallel::<PoseNet>::new(vec![flex(), flex()]).unwrap();
    let (out1, g1) = one.step(&posenet, shares(1)).unwrap();
    let (out2, g2) = two.step(&posenet, shares(2)).unwrap();
    assert_eq!(out1.len(), 1);
    assert_eq!(out2.iter().map(|o| o.metrics.len()).collect::<Vec<_>>(), vec![2, 2]);
    // The distances of the most confident points are per crop: the same on either split. With
    // random weights two points' confidences can be nearly tied, and the batch's other summation
    // order may then pick the other one (seen once in many runs): one crop of the four may differ.
    // The loss and gradients below are continuous and are compared for every crop.
    let d1: Vec<f32> = out1.iter().flat_map(|o| o.metrics.clone()).collect();
    let d2: Vec<f32> = out2.iter().flat_map(|o| o.metrics.clone()).collect();
    assert_eq!(d1.len(), d2.len());
    let differing = d1.iter().zip(&d2).filter(|(a, b)| (*a - *b).abs() >= 1e-5).count();
    assert!(differing <= 1, "distances {d1:?} vs {d2:?}");
    assert_same_grads(&all_grads(&posenet, &g1), &all_grads(&posenet, &g2), "PoseNet");
    // Across backends (flex + ndarray): the gradients come back from the second device and add up
    // to the shares' own. (Against the whole batch on flex they differ by the backends' rounding,
    // ~1e-3 of a gradient after 40 layers.)
    let devices = [flex(), ndarray()];
    let mixed = DataParallel::<PoseNet>::new(devices.to_vec()).unwrap();
    let (_, g3) = mixed.step(&posenet, shares(2)).unwrap();
    let (_, g4) = sum_of_shares_alone(&posenet, shares(2), &devices);
    assert_same_grads(&all_grads(&posenet, &g4), &all_grads(&posenet, &g3), "PoseNet on flex + ndarray");
    // The summed gradient lives on the main device and steps the model there.
    let mut optim = burn::optim::AdamConfig::new().init();
    let stepped = optim.step(1e-3, posenet, g3);
    assert_eq!(stepped.devices()[0], flex());
}

#[test]
fn segnet_batch_split_over_two_devices_is_the_sum_of_its_shares() {
    let bundle = bundle();
    let cfg = &bundle.header.config.segnet;
    let segnet = weights::load_bytes(SegNet::new(cfg, &flex()).unwrap(), bundle.section(SEGNET).unwrap()).unwrap();
    // Three 64×64 images of smooth random colour with blob labels; class balancing on.
    let mut rng = SplitMix64::new(4);
    let (w, h) = (64usize, 64usize);
    let mut images: Vec<SegImage> = (0..3)
        .map(|k| {
            let planes: Vec<f32> = (0..3 * w * h).map(|i| ((i as f32 * 0.01 + k as f32).sin() + (rng.next_u64() % 100) as f32 / 400.0) * 0.8).collect();
            let labels: Vec<i64> = (0..w * h).map(|p| if (p % w) / 16 == k && (p / w) > 20 { (k + 1) as i64 } else { 0 }).collect();
            SegImage { planes, labels, weights: Vec::new(), width: w, height: h }
        })
        .collect();
    let all: Vec<i64> = images.iter().flat_map(|i| i.labels.clone()).collect();
    let mut wts = class_balance_weights(&all, 0.5).into_iter();
    for i in &mut images {
        i.weights = wts.by_ref().take(i.labels.len()).collect();
    }
    let weight_total: f32 = images.iter().flat_map(|i| i.weights.iter()).sum();
    let shares = |parts: usize| -> Vec<SegShare> {
        split_shares(images.clone(), parts).into_iter().enumerate().map(|(index, images)| SegShare { index, images, weight_total }).collect()
    };
    // SegNet trains with batch-statistics BatchNorm, which is per device (as in PyTorch's DDP
    // without SyncBatchNorm): a split batch is the sum of its shares, each run alone on the
    // device that share gets.
    let devices = [flex(), ndarray()];
    let two = DataParallel::<SegNet>::new(devices.to_vec()).unwrap();
    let (out2, g2) = two.step(&segnet, shares(2)).unwrap();
    let (l1, g1) = sum_of_shares_alone(&segnet, shares(2), &devices);
    let one = DataParallel::<SegNet>::new(vec![flex()]).unwrap();
    let l2: f32 = out2.iter().flat_map(|o| o.losses.iter()).sum();
    assert!((l1 - l2).abs() < 1e-4 * l1.abs().max(1.0), "loss {l1} vs {l2}");
    assert_same_grads(&all_grads(&segnet, &g1), &all_grads(&segnet, &g2), "SegNet");
    // The whole batch on one device is close, not equal (other batch statistics).
    let (out1, _) = one.step(&segnet, shares(1)).unwrap();
    let whole: f32 = out1.iter().flat_map(|o| o.losses.iter()).sum();
    assert!((whole - l2).abs() < 0.05 * whole.abs(), "loss {whole} vs {l2}");
}

#[test]
fn refiner_batch_split_over_two_devices_has_the_single_device_gradient() {
    let bundle = bundle();
    let exs: Vec<PoseExample> = examples(&bundle).into_iter().take(2).collect();
    let c = &bundle.header.config;
    let model = RefinerTraining {
        refiner: weights::load_bytes(PoseRefineNet::new(&c.refiner, &flex()).unwrap(), bundle.section(REFINER).unwrap()).unwrap(),
        posenet: weights::load_bytes(PoseNet::new(&c.posenet, &flex()).unwrap(), bundle.section(POSENET).unwrap()).unwrap(),
    };
    let shares = |parts: usize| -> Vec<RefineShare> {
        split_shares(exs.clone(), parts).into_iter().enumerate().map(|(index, examples)| RefineShare { index, examples, iterations: 2 }).collect()
    };
    let one = DataParallel::<RefinerTraining>::new(vec![flex()]).unwrap();
    let two = DataParallel::<RefinerTraining>::new(vec![flex(), flex()]).unwrap();
    let (_, g1) = one.step(&model, shares(1)).unwrap();
    let (out2, g2) = two.step(&model, shares(2)).unwrap();
    assert!(out2.iter().all(|o| o.metrics == vec![2.0]), "two refiner passes per crop");
    assert_same_grads(&all_grads(&model.refiner, &g1), &all_grads(&model.refiner, &g2), "refiner");
    let devices = [flex(), ndarray()];
    let (_, g3) = DataParallel::<RefinerTraining>::new(devices.to_vec()).unwrap().step(&model, shares(2)).unwrap();
    let (_, g4) = sum_of_shares_alone(&model, shares(2), &devices);
    assert_same_grads(&all_grads(&model.refiner, &g4), &all_grads(&model.refiner, &g3), "refiner on flex + ndarray");
    // The frozen PoseNet gets no gradient.
    assert!(all_grads(&model.posenet, &g2).iter().all(|g| g.is_empty()), "PoseNet must stay frozen");
}

#[test]
fn a_failing_share_is_an_error_naming_it() {
    let bundle = bundle();
    let mut exs = examples(&bundle);
    exs.truncate(2);
    // A crop without its mask makes the MaskedFusion PoseNet fail on that share only.
    exs[1].mask.clear();
    let posenet = weights::load_bytes(PoseNet::new(&bundle.header.config.posenet, &flex()).unwrap(), bundle.section(POSENET).unwrap()).unwrap();
    let shares = split_shares(exs, 2).into_iter().enumerate().map(|(index, examples)| PoseShare { index, examples, w: 0.015, fraction: 0.5 }).collect();
    let two = DataParallel::<PoseNet>::new(vec![flex(), flex()]).unwrap();
    let err = two.step(&posenet, shares).unwrap_err().to_string();
    assert!(err.contains("share 1"), "{err}");
    assert!(DataParallel::<PoseNet>::new(Vec::new()).is_err());
    assert!(maskedfusion::train::training_devices("flex,tpu").unwrap_err().to_string().contains("tpu"));
    assert_eq!(maskedfusion::train::training_devices("flex, ndarray").unwrap().len(), 2);
}

#[test]
fn a_run_trains_on_two_devices() {
    use maskedfusion::data::models::load_models;
    use maskedfusion::data::render::{RenderConfig, render_dataset};
    let dir = std::env::temp_dir().join(format!("mf-train-parallel-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let objects = shared().join("objects/lm");
    let models = load_models(&objects, None).unwrap();
    let cfg = RenderConfig { scenes: 1, images_per_scene: 1, seed: 5, objects_per_image: (4, 4), ..RenderConfig::default() };
    render_dataset(&models, &[], Some(&objects), None, &dir.join("data"), &cfg, false).unwrap();
    let init = dir.join("init.mfb");
    let init_bytes = common::init_bundle();
    std::fs::write(&init, &init_bytes).unwrap();
    let config = PoseTrainConfig {
        data: vec![dir.join("data/train_synt")],
        objects,
        init,
        epochs: 2,
        lr: 1e-3,
        batch: 4,
        augment: Augment::NONE,
        device: "flex,ndarray".into(),
        ..Default::default()
    };
    let state = train_posenet(&config, &dir.join("run"), false).unwrap();
    assert_eq!(state.epoch, 2);
    assert!(state.steps >= 2, "one step of 4 crops per epoch");
    let log = std::fs::read_to_string(dir.join("run/log.csv")).unwrap();
    assert!(log.lines().count() >= 1 + 2 * 4, "a log line per crop:\n{log}");
    let trained = Bundle::from_bytes(&std::fs::read(dir.join("run/bundle.mfb")).unwrap()).unwrap();
    let untrained = Bundle::from_bytes(&init_bytes).unwrap();
    assert_ne!(trained.section(POSENET), untrained.section(POSENET), "the PoseNet was trained");
}
