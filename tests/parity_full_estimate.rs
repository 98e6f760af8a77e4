//! The released LineMOD evaluation loop (MaskedFusion PoseNet + refiner iterations) against the
//! reference on every CPU backend: `which_max` identical, every pose, refiner input and output
//! within 1e-4. The iteration count is read from the fixture.
#![cfg(all(feature = "native", not(target_arch = "wasm32")))]

mod nn_common;

use maskedfusion::nn::{EstimateInput, Refinement, estimate};
use maskedfusion::tensorfile::Array;
use maskedfusion::weights::{posenet_from_state_dict, refiner_from_state_dict};
use nn_common::*;

const TOL: f32 = 1e-4;

fn pose_values(q: [f64; 4], t: [f64; 3]) -> Vec<f32> {
    q.iter().chain(&t).map(|&v| v as f32).collect()
}

fn row(a: &Array<f32>, i: usize) -> Array<f32> {
    let width: usize = a.shape[1..].iter().product();
    Array { shape: a.shape[1..].to_vec(), data: a.data[i * width..(i + 1) * width].to_vec() }
}

#[test]
fn full_estimate_matches_reference() {
    let case = Case::load("full_estimate");
    let posenet_dict = state_dict("maskedfusion_posenet");
    let refiner_dict = state_dict("refiner");
    let config = reference_config(Some(&posenet_dict), None);
    let img = case.f32("img");
    let mask = case.f32("mask");
    let points = case.f32("points");
    let choose = case.i64("choose");
    let obj = case.i64("obj").data[0] as usize;
    let which_max = case.i64("which_max").data[0] as usize;
    let refined = case.f32("poses_refined");
    let iterations = refined.shape[0];
    for (backend, device) in devices() {
        let _conv = conv_path(backend);
        let posenet = posenet_from_state_dict(posenet_dict.clone(), &config.posenet, &device).expect("posenet");
        let refiner = refiner_from_state_dict(refiner_dict.clone(), &config.refiner, &device).expect("refiner");
        let input = EstimateInput {
            image: tensor::<4>(&img, &device),
            mask: Some(tensor::<4>(&mask, &device)),
            points: &points.data,
            choose: &choose.data,
            obj,
        };
        let start = std::time::Instant::now();
        let est = estimate(&posenet, Some(Refinement { refiner: &refiner, iterations }), &input).expect("estimate");
        println!("full estimate [{backend}]: {:.0} ms", start.elapsed().as_secs_f64() * 1e3);
        assert_eq!(est.which_max, which_max, "which_max [{backend}]");
        let p = est.posenet_pose;
        check("pose_posenet", backend, &pose_values(p.q, p.t), &case.f32("pose_posenet"), TOL);
        assert_eq!(est.iterations.len(), iterations);
        let new_points = case.f32("new_points");
        let refiner_r = case.f32("refiner_r");
        let refiner_t = case.f32("refiner_t");
        for (i, step) in est.iterations.iter().enumerate() {
            check(&format!("new_points[{i}]"), backend, &step.new_points, &row(&new_points, i), TOL);
            check(&format!("refiner_r[{i}]"), backend, &step.correction_q, &row(&refiner_r, i), TOL);
            check(&format!("refiner_t[{i}]"), backend, &step.correction_t, &row(&refiner_t, i), TOL);
            check(
                &format!("poses_refined[{i}]"),
                backend,
                &pose_values(step.pose.q, step.pose.t),
                &row(&refined, i),
                TOL,
            );
        }
        let last = est.pose();
        check("final_q", backend, &pose_values(last.q, [0.0; 3])[..4], &case.f32("final_q"), TOL);
        check("final_t", backend, &last.t.map(|v| v as f32), &case.f32("final_t"), TOL);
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
    let case = Case::load("full_estimate");
    let dict = state_dict("maskedfusion_posenet");
    let config = reference_config(Some(&dict), None);
    let (points, choose) = (case.f32("points"), case.i64("choose"));
    let n = choose.len();
    let unique = n * 3 / 5;
    let wrapped_choose: Vec<i64> = (0..n).map(|i| choose.data[i % unique]).collect();
    let wrapped_points: Vec<f32> = (0..n).flat_map(|i| points.data[3 * (i % unique)..3 * (i % unique) + 3].to_vec()).collect();
    for (backend, device) in devices() {
        let _conv = conv_path(backend);
        let posenet = posenet_from_state_dict(dict.clone(), &config.posenet, &device).expect("posenet");
        let input = EstimateInput {
            image: tensor::<4>(&case.f32("img"), &device),
            mask: Some(tensor::<4>(&case.f32("mask"), &device)),
            points: &wrapped_points,
            choose: &wrapped_choose,
            obj: case.i64("obj").data[0] as usize,
        };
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
