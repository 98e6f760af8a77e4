//! The released LineMOD evaluation loop (MaskedFusion PoseNet + refiner iterations) against the
//! reference on every CPU backend: `which_max` identical, every pose, refiner input and output
//! within 1e-4. The iteration count is read from the fixture.
#![cfg(all(feature = "native", not(target_arch = "wasm32")))]

mod nn_common;

use maskedfusion::nn::{EstimateInput, Refinement, estimate};
use maskedfusion::weights::{posenet_from_state_dict, refiner_from_state_dict};
use nn_common::*;

const TOL: f32 = 1e-4;

#[test]
fn full_estimate_matches_reference() {
    let case = full_estimate_case();
    let posenet_dict = state_dict("maskedfusion_posenet");
    let refiner_dict = state_dict("refiner");
    let config = reference_config(Some(&posenet_dict), None);
    let iterations = case.iterations();
    for (backend, device) in devices() {
        let _conv = conv_path(backend);
        let posenet = posenet_from_state_dict(posenet_dict.clone(), &config.posenet, &device).expect("posenet");
        let refiner = refiner_from_state_dict(refiner_dict.clone(), &config.refiner, &device).expect("refiner");
        let input = case.input(&device);
        let start = std::time::Instant::now();
        let est = estimate(&posenet, Some(Refinement { refiner: &refiner, iterations }), &input).expect("estimate");
        println!("full estimate [{backend}]: {:.0} ms", start.elapsed().as_secs_f64() * 1e3);
        case.compare(&est, backend, |what, got, want| {
            check(what, backend, got, want, TOL);
        });
    }
}

#[test]
fn estimate_rejects_out_of_range_indices() {
    let device = burn::prelude::Device::flex();
    let config = maskedfusion::nn::NetConfig::lite();
    let posenet = maskedfusion::nn::PoseNet::new(&config.posenet, &device).unwrap();
    let image = burn::prelude::Tensor::zeros([1, 3, 16, 16], &device);
    let mask = Some(burn::prelude::Tensor::zeros([1, 3, 16, 16], &device));
    let points = [0.0f32; 6];
    let bad_choose =
        EstimateInput { image: image.clone(), mask: mask.clone(), points: &points, choose: &[0, 256], obj: 0 };
    assert_eq!(estimate(&posenet, None, &bad_choose).unwrap_err().code(), "INVALID_ARGUMENT");
    let bad_obj = EstimateInput { image, mask, points: &points, choose: &[0, 1], obj: 13 };
    assert_eq!(estimate(&posenet, None, &bad_obj).unwrap_err().code(), "INVALID_ARGUMENT");
}

#[test]
fn wrap_padded_duplicates_resolve_to_the_first_point() {
    // The held-back fixtures wrap-pad `choose` (the reference dataset repeats the list when the
    // mask has fewer valid pixels than points): duplicates must agree and the first must win.
    let case = full_estimate_case();
    let dict = state_dict("maskedfusion_posenet");
    let config = reference_config(Some(&dict), None);
    let (points, choose) = (&case.points, &case.choose);
    let n = choose.len();
    let unique = n * 3 / 5;
    let wrapped_choose: Vec<i64> = (0..n).map(|i| choose.data[i % unique]).collect();
    let wrapped_points: Vec<f32> = (0..n).flat_map(|i| points.data[3 * (i % unique)..3 * (i % unique) + 3].to_vec()).collect();
    for (backend, device) in devices() {
        let _conv = conv_path(backend);
        let posenet = posenet_from_state_dict(dict.clone(), &config.posenet, &device).expect("posenet");
        let input = EstimateInput { points: &wrapped_points, choose: &wrapped_choose, ..case.input(&device) };
        let est = estimate(&posenet, None, &input).expect("estimate");
        assert!(est.which_max < unique, "[{backend}] which_max {} is a duplicate", est.which_max);
        let out = posenet
            .forward(
                input.image.clone(),
                input.mask.clone(),
                burn::prelude::Tensor::from_data(burn::prelude::TensorData::new(wrapped_points.clone(), [1, n, 3]), &device),
                burn::prelude::Tensor::from_data(burn::prelude::TensorData::new(wrapped_choose.clone(), [1, n]), &device),
                burn::prelude::Tensor::from_data(burn::prelude::TensorData::new(vec![input.obj as i64], [1]), &device),
            )
            .expect("forward");
        let c = values(out.confidence);
        let dup = (unique..n).map(|i| (c[i] - c[i % unique]).abs()).fold(0.0f32, f32::max);
        println!("duplicate confidence spread [{backend}]: {dup:e}");
        assert!(dup <= 1e-6, "[{backend}] duplicates differ by {dup}");
    }
}
