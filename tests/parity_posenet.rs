//! PoseNet parity with the reference PyTorch code (MaskedFusion and DenseFusion), on every CPU
//! backend: every output within 1e-4 absolute. Shapes come from the fixture files.
#![cfg(all(feature = "native", not(target_arch = "wasm32")))]

mod nn_common;

use burn::prelude::*;
use maskedfusion::nn::{MaskEncoder, NetConfig, PoseNet};
use maskedfusion::weights::posenet_from_state_dict;
use nn_common::*;

const TOL: f32 = 1e-4;

fn run_case(case_name: &str, checkpoint: &str, config_of: impl Fn(&NetConfig) -> NetConfig) {
    let case = Case::load(case_name);
    let dict = state_dict(checkpoint);
    let config = config_of(&reference_config(Some(&dict), None));
    let img = case.f32("img");
    let points = case.f32("points");
    let choose = case.i64("choose");
    let obj = case.i64("obj");
    let n = points.shape[1];
    for (backend, device) in devices() {
        let _conv = conv_path(backend);
        let net = posenet_from_state_dict(dict.clone(), &config.posenet, &device).expect("import");
        let mask = net.uses_mask().then(|| tensor::<4>(&case.f32("mask"), &device));
        let run = |net: &PoseNet| {
            net.forward(
                tensor::<4>(&img, &device),
                mask.clone(),
                tensor::<3>(&points, &device),
                int_tensor(&choose, [1, n], &device),
                int_tensor(&obj, [1], &device),
            )
            .expect("forward")
        };
        let start = std::time::Instant::now();
        let out = run(&net);
        let r = values(out.rotation);
        let t = values(out.translation);
        let c = values(out.confidence);
        let e = values(out.embedding);
        println!("{case_name} first forward [{backend}]: {:.0} ms", start.elapsed().as_secs_f64() * 1e3);
        check(&format!("{case_name}.pred_r"), backend, &r, &case.f32("pred_r"), TOL);
        check(&format!("{case_name}.pred_t"), backend, &t, &case.f32("pred_t"), TOL);
        check(&format!("{case_name}.pred_c"), backend, &c, &case.f32("pred_c"), TOL);
        check(&format!("{case_name}.emb"), backend, &e, &case.f32("emb"), TOL);
    }
}

#[test]
fn maskedfusion_posenet_matches_reference() {
    run_case("maskedfusion_posenet", "maskedfusion_posenet", |c| c.clone());
}

#[test]
fn densefusion_posenet_matches_reference() {
    run_case("densefusion_posenet", "densefusion_posenet", |c| {
        let mut c = c.clone();
        c.posenet.mask = MaskEncoder::None;
        c
    });
}

#[test]
fn posenet_rejects_bad_shapes_without_panicking() {
    let device = Device::flex();
    let config = NetConfig::lite();
    let net = PoseNet::new(&config.posenet, &device).unwrap();
    let n = 4;
    let points = Tensor::<3>::zeros([1, n, 3], &device);
    let choose = Tensor::<2, Int>::zeros([1, n], &device);
    let obj = Tensor::<1, Int>::zeros([1], &device);
    let mask = Tensor::<4>::zeros([1, 3, 16, 16], &device);
    // Side not a multiple of 8.
    let err = net
        .forward(
            Tensor::zeros([1, 3, 12, 16], &device),
            Some(mask.clone()),
            points.clone(),
            choose.clone(),
            obj.clone(),
        )
        .unwrap_err();
    assert_eq!(err.code(), "SIZE_MISMATCH", "{err}");
    // Missing mask for MaskedFusion.
    let err = net
        .forward(Tensor::zeros([1, 3, 16, 16], &device), None, points.clone(), choose.clone(), obj.clone())
        .unwrap_err();
    assert_eq!(err.code(), "INVALID_ARGUMENT", "{err}");
    // Points and choose disagree.
    let err = net
        .forward(Tensor::zeros([1, 3, 16, 16], &device), Some(mask), points, Tensor::zeros([1, n + 1], &device), obj)
        .unwrap_err();
    assert_eq!(err.code(), "SIZE_MISMATCH", "{err}");
}

#[test]
fn separate_mask_encoder_variant_runs() {
    // The paper's variant (no reference checkpoint): a 1-channel mask through its own CNN.
    let device = Device::flex();
    let mut config = NetConfig::lite();
    let mut mask_cnn = config.posenet.cnn.clone();
    mask_cnn.in_channels = 1;
    mask_cnn.embedding = 8;
    config.posenet.mask = MaskEncoder::Separate(mask_cnn);
    let net = PoseNet::new(&config.posenet, &device).unwrap();
    let (h, w, n) = (24, 32, 10);
    let choose: Vec<i64> = (0..n as i64).map(|i| i * 7).collect();
    let out = net
        .forward(
            Tensor::random([1, 3, h, w], burn::tensor::Distribution::Default, &device),
            Some(Tensor::ones([1, 1, h, w], &device).mul_scalar(255.0)),
            Tensor::random([1, n, 3], burn::tensor::Distribution::Default, &device),
            Tensor::from_data(TensorData::new(choose, [1, n]), &device),
            Tensor::from_data(TensorData::new(vec![2i64], [1]), &device),
        )
        .unwrap();
    assert_eq!(out.rotation.dims(), [1, n, 4]);
    assert_eq!(out.translation.dims(), [1, n, 3]);
    assert_eq!(out.confidence.dims(), [1, n, 1]);
    assert_eq!(out.embedding.dims(), [1, config.posenet.cnn.embedding, n]);
    assert!(values(out.confidence).iter().all(|c| (0.0..=1.0).contains(c)));
}
