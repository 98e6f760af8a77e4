//! Fixture helpers shared by the native parity tests (`nn_common`) and the browser parity tests
//! and benchmarks (`web_common`), which re-export them: fixture arrays as tensors, and the
//! `full_estimate` case read once into its inputs and reference results.
#![allow(dead_code)]

use burn::prelude::*;
use maskedfusion::nn::{Estimate, EstimateInput};
use maskedfusion::tensorfile::{Array, TensorFile};

/// An f32 fixture array as a rank-`D` tensor.
pub fn tensor<const D: usize>(a: &Array<f32>, device: &Device) -> Tensor<D> {
    assert_eq!(a.shape.len(), D, "rank of {:?}", a.shape);
    Tensor::from_data(TensorData::new(a.data.clone(), a.shape.clone()), device)
}

/// An i64 fixture array reshaped to `shape` as an Int tensor.
pub fn int_tensor<const D: usize>(a: &Array<i64>, shape: [usize; D], device: &Device) -> Tensor<D, Int> {
    assert_eq!(a.len(), shape.iter().product::<usize>(), "{:?} vs {shape:?}", a.shape);
    Tensor::from_data(TensorData::new(a.data.clone(), shape), device)
}

/// Max absolute difference of two equally long slices.
pub fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "length mismatch");
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Row `i` of an array (its first axis dropped).
pub fn row(a: &Array<f32>, i: usize) -> Array<f32> {
    let width: usize = a.shape[1..].iter().product();
    Array { shape: a.shape[1..].to_vec(), data: a.data[i * width..(i + 1) * width].to_vec() }
}

/// A pose as the fixtures store it: `[qw, qx, qy, qz, tx, ty, tz]`.
pub fn pose_values(q: [f64; 4], t: [f64; 3]) -> Vec<f32> {
    q.iter().chain(&t).map(|&v| v as f32).collect()
}

/// The `full_estimate` case (the released LineMOD evaluation loop): its inputs, and the
/// reference's pose after PoseNet and after each refiner iteration.
pub struct FullEstimate {
    pub img: Array<f32>,
    pub mask: Array<f32>,
    pub points: Array<f32>,
    pub choose: Array<i64>,
    pub obj: usize,
    pub which_max: usize,
    pub pose_posenet: Array<f32>,
    /// Per refiner iteration (first axis): its input cloud, its correction and the composed pose.
    pub new_points: Array<f32>,
    pub refiner_r: Array<f32>,
    pub refiner_t: Array<f32>,
    pub poses_refined: Array<f32>,
    pub final_q: Array<f32>,
    pub final_t: Array<f32>,
}

impl FullEstimate {
    /// Reads the case from its fixture file (`name` for error messages); panics on a missing or
    /// malformed tensor, naming it.
    pub fn read(name: &str, file: &TensorFile<'_>) -> Self {
        let f32 = |t: &str| file.f32(t).unwrap_or_else(|e| panic!("{name}: {e}"));
        let i64 = |t: &str| file.i64(t).unwrap_or_else(|e| panic!("{name}: {e}"));
        Self {
            img: f32("img"),
            mask: f32("mask"),
            points: f32("points"),
            choose: i64("choose"),
            obj: i64("obj").data[0] as usize,
            which_max: i64("which_max").data[0] as usize,
            pose_posenet: f32("pose_posenet"),
            new_points: f32("new_points"),
            refiner_r: f32("refiner_r"),
            refiner_t: f32("refiner_t"),
            poses_refined: f32("poses_refined"),
            final_q: f32("final_q"),
            final_t: f32("final_t"),
        }
    }

    /// The number of refiner iterations the reference ran.
    pub fn iterations(&self) -> usize {
        self.poses_refined.shape[0]
    }

    /// The estimate's input on `device`.
    pub fn input(&self, device: &Device) -> EstimateInput<'_> {
        EstimateInput {
            image: tensor::<4>(&self.img, device),
            mask: Some(tensor::<4>(&self.mask, device)),
            points: &self.points.data,
            choose: &self.choose.data,
            obj: self.obj,
        }
    }

    /// Checks `est` against the reference: `which_max` and the iteration count exactly (panics,
    /// naming `backend`), every pose, refiner input and correction through `check(what, got,
    /// want)`, which compares within its tolerance.
    pub fn compare(&self, est: &Estimate, backend: &str, mut check: impl FnMut(&str, &[f32], &Array<f32>)) {
        assert_eq!(est.which_max, self.which_max, "which_max [{backend}]");
        let p = est.posenet_pose;
        check("pose_posenet", &pose_values(p.q, p.t), &self.pose_posenet);
        assert_eq!(est.iterations.len(), self.iterations(), "refiner iterations [{backend}]");
        for (i, step) in est.iterations.iter().enumerate() {
            check(&format!("new_points[{i}]"), &step.new_points, &row(&self.new_points, i));
            check(&format!("refiner_r[{i}]"), &step.correction_q, &row(&self.refiner_r, i));
            check(&format!("refiner_t[{i}]"), &step.correction_t, &row(&self.refiner_t, i));
            check(&format!("poses_refined[{i}]"), &pose_values(step.pose.q, step.pose.t), &row(&self.poses_refined, i));
        }
        let last = est.pose();
        check("final_q", &pose_values(last.q, [0.0; 3])[..4], &self.final_q);
        check("final_t", &last.t.map(|v| v as f32), &self.final_t);
    }
}
