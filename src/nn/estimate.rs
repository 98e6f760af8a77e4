//! The estimate loop of the released LineMOD evaluation (`tools/eval_linemod.py`) as library code:
//! PoseNet → most confident point → `k` refiner iterations.
//!
//! Numerics follow the reference exactly, including its mix of precisions:
//! * PoseNet stage (f32): each point's quaternion is divided by its norm; the point with the
//!   highest confidence wins (the **first** one on ties, as `torch.max`); `t = point + offset`
//!   at that point, in f32. The quaternion's sign is **not** canonicalised here.
//! * each refiner iteration: `T = t` cast to f32, `R = quaternion_matrix(q)` (f64) cast to f32,
//!   `new_points = (points − T) · R` (f32, rows); the refiner's quaternion is divided by its norm;
//!   `M = [R|t] · [R₂|t₂]` in f64 (with the uncast `t`); `q = quaternion_from_matrix(M)` (trace
//!   branch, then `w ≥ 0`), `t = M`'s translation.
//!
//! Only the host-side algebra lives in plain functions; the sync ([`estimate`]) and async
//! ([`estimate_async`], for WebGPU, which can only read back asynchronously) entry points differ
//! only in how they read tensors back.

use super::posenet::{PoseNet, PoseNetOutput};
use super::refiner::PoseRefineNet;
use crate::error::{Error, Result};
use crate::pose::{quaternion_from_matrix, quaternion_matrix};
use burn::prelude::*;

/// A pose as the reference loop carries it: quaternion (w, x, y, z) and translation (m), f64.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuatPose {
    pub q: [f64; 4],
    pub t: [f64; 3],
}

/// One refiner iteration: its input, its (normalised) output and the composed pose.
#[derive(Debug, Clone, PartialEq)]
pub struct RefineStep {
    /// The points moved into the current estimate's object frame, `n×3` row-major (f32).
    pub new_points: Vec<f32>,
    /// The refiner's quaternion divided by its norm (sign not canonicalised).
    pub correction_q: [f32; 4],
    /// The refiner's translation (m, object frame of the current estimate).
    pub correction_t: [f32; 3],
    /// The pose after this iteration (`w ≥ 0`).
    pub pose: QuatPose,
}

/// Result of one crop's estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// Index of the most confident point (first on ties).
    pub which_max: usize,
    /// Its confidence.
    pub confidence: f32,
    /// Pose after the PoseNet stage (quaternion sign as predicted).
    pub posenet_pose: QuatPose,
    /// One entry per refiner iteration.
    pub iterations: Vec<RefineStep>,
    /// Milliseconds in PoseNet (forward and read-back) and in the refiner iterations.
    pub posenet_ms: f64,
    pub refine_ms: f64,
}

impl Estimate {
    /// The final pose: the last iteration's, or the PoseNet stage's without refinement.
    pub fn pose(&self) -> QuatPose {
        self.iterations.last().map(|s| s.pose).unwrap_or(self.posenet_pose)
    }
}

/// Host-side inputs of one crop (batch 1). `image`/`mask` are device tensors built with
/// [`image_tensor`] from the helpers in `nn::reference`.
#[derive(Debug, Clone)]
pub struct EstimateInput<'a> {
    /// Normalised crop `[1, 3, h, w]`.
    pub image: Tensor<4>,
    /// MaskedFusion mask `[1, c, h, w]` (0/255); `None` for DenseFusion.
    pub mask: Option<Tensor<4>>,
    /// Cloud, `n×3` row-major, metres, camera frame.
    pub points: &'a [f32],
    /// Row-major crop pixel index of each point (`n`).
    pub choose: &'a [i64],
    /// 0-based object index.
    pub obj: usize,
}

/// The refiner and how many times to run it.
#[derive(Debug, Clone, Copy)]
pub struct Refinement<'a> {
    pub refiner: &'a PoseRefineNet,
    pub iterations: usize,
}

/// A planar `c×h×w` float buffer as a `[1, c, h, w]` tensor on `device`.
pub fn image_tensor(
    planes: Vec<f32>,
    channels: usize,
    height: usize,
    width: usize,
    device: &Device,
) -> Result<Tensor<4>> {
    if planes.len() != channels * height * width {
        return Err(Error::SizeMismatch(format!(
            "image buffer has {} values, expected {channels}×{height}×{width}",
            planes.len()
        )));
    }
    Ok(Tensor::from_data(TensorData::new(planes, [1, channels, height, width]), device))
}

/// Validated device tensors of one crop.
struct Prepared {
    points: Tensor<3>,
    choose: Tensor<2, Int>,
    obj: Tensor<1, Int>,
    n: usize,
}

fn prepare(posenet: &PoseNet, input: &EstimateInput<'_>) -> Result<Prepared> {
    let [b, _, h, w] = input.image.dims();
    let n = input.choose.len();
    if b != 1 {
        return Err(Error::SizeMismatch(format!("estimate takes one crop (batch 1), got batch {b}")));
    }
    if n == 0 || input.points.len() != 3 * n {
        return Err(Error::SizeMismatch(format!(
            "estimate needs n > 0 points and n choose indices: {} point values, {n} indices",
            input.points.len()
        )));
    }
    if let Some(&bad) = input.choose.iter().find(|&&c| c < 0 || c as usize >= h * w) {
        return Err(Error::InvalidArgument(format!("choose index {bad} outside the {h}×{w} crop")));
    }
    if input.obj >= posenet.num_objects {
        return Err(Error::InvalidArgument(format!(
            "object index {} out of range (the network knows {})",
            input.obj, posenet.num_objects
        )));
    }
    if let Some(bad) = input.points.iter().find(|v| !v.is_finite()) {
        return Err(Error::InvalidArgument(format!("non-finite point coordinate {bad}")));
    }
    let device = input.image.device();
    Ok(Prepared {
        points: Tensor::from_data(TensorData::new(input.points.to_vec(), [1, n, 3]), &device),
        choose: Tensor::from_data(TensorData::new(input.choose.to_vec(), [1, n]), &device),
        obj: Tensor::from_data(TensorData::new(vec![input.obj as i64], [1]), &device),
        n,
    })
}

fn backend_error(what: &str, e: impl std::fmt::Debug) -> Error {
    Error::Backend(format!("reading back {what}: {e:?}"))
}

fn read<const D: usize>(what: &str, tensor: Tensor<D>) -> Result<Vec<f32>> {
    let data = tensor.try_into_data().map_err(|e| backend_error(what, e))?;
    data.try_into_vec_as::<f32>().map_err(|e| backend_error(what, e))
}

async fn read_async<const D: usize>(what: &str, tensor: Tensor<D>) -> Result<Vec<f32>> {
    let data = tensor.into_data_async().await.map_err(|e| backend_error(what, e))?;
    data.try_into_vec_as::<f32>().map_err(|e| backend_error(what, e))
}

/// The most confident point and its pose (f32 arithmetic, as the reference's torch tensors).
///
/// Ties go to the first index, as `torch.max` does. Duplicated points (the reference's "wrap"
/// padding repeats `choose`) have identical inputs and so, mathematically, identical outputs;
/// a backend may still round them an ulp apart, so the winner is mapped back to the **first**
/// point with the same pixel and coordinates.
fn select_best(
    rotation: &[f32],
    translation: &[f32],
    confidence: &[f32],
    points: &[f32],
    choose: &[i64],
) -> Result<(usize, f32, QuatPose)> {
    let mut best = 0;
    for (i, &c) in confidence.iter().enumerate() {
        // Strictly greater: the first maximum wins.
        if c > confidence[best] {
            best = i;
        }
    }
    let same_input = |i: usize| {
        choose.get(i) == choose.get(best) && points.get(3 * i..3 * i + 3) == points.get(3 * best..3 * best + 3)
    };
    best = (0..best).find(|&i| same_input(i)).unwrap_or(best);
    let conf = *confidence.get(best).ok_or_else(|| Error::Backend("PoseNet returned no confidence".into()))?;
    if !conf.is_finite() || confidence.iter().any(|c| c.is_nan()) {
        return Err(Error::Backend("PoseNet produced a non-finite confidence".into()));
    }
    let (Some(r), Some(offset), Some(point)) = (
        rotation.get(4 * best..4 * best + 4),
        translation.get(3 * best..3 * best + 3),
        points.get(3 * best..3 * best + 3),
    ) else {
        return Err(Error::Backend("PoseNet outputs disagree in length with the points".into()));
    };
    let norm = r.iter().map(|v| v * v).sum::<f32>().sqrt();
    let q = [r[0] / norm, r[1] / norm, r[2] / norm, r[3] / norm];
    let t = [point[0] + offset[0], point[1] + offset[1], point[2] + offset[2]];
    if q.iter().chain(&t).any(|v| !v.is_finite()) {
        return Err(Error::Backend("PoseNet produced a degenerate or non-finite pose".into()));
    }
    Ok((best, conf, QuatPose { q: q.map(f64::from), t: t.map(f64::from) }))
}

/// `(points − T) · R` with `T`, `R` the pose cast to f32 (the refiner's input).
fn to_object_frame(points: &[f32], pose: &QuatPose) -> Vec<f32> {
    let r = quaternion_matrix(pose.q).map(|row| row.map(|v| v as f32));
    let t = pose.t.map(|v| v as f32);
    let mut out = Vec::with_capacity(points.len());
    for p in points.chunks_exact(3) {
        let d = [p[0] - t[0], p[1] - t[1], p[2] - t[2]];
        for j in 0..3 {
            out.push(d[0] * r[0][j] + d[1] * r[1][j] + d[2] * r[2][j]);
        }
    }
    out
}

/// `[R|t] · [R₂|t₂]` in f64 with `(R₂, t₂)` the normalised refiner output.
fn compose(pose: &QuatPose, rq: &[f32], rt: &[f32]) -> Result<RefineStep> {
    if rq.len() != 4 || rt.len() != 3 {
        return Err(Error::Backend(format!("refiner returned {} + {} values, expected 4 + 3", rq.len(), rt.len())));
    }
    // A zero quaternion gives NaN here, caught below.
    let norm = rq.iter().map(|v| v * v).sum::<f32>().sqrt();
    let correction_q = [rq[0] / norm, rq[1] / norm, rq[2] / norm, rq[3] / norm];
    let correction_t = [rt[0], rt[1], rt[2]];
    if correction_q.iter().chain(&correction_t).any(|v| !v.is_finite()) {
        return Err(Error::Backend("the refiner produced a non-finite pose".into()));
    }
    let r1 = quaternion_matrix(pose.q);
    let r2 = quaternion_matrix(correction_q.map(f64::from));
    let t2 = correction_t.map(f64::from);
    let mut r = [[0.0f64; 3]; 3];
    let mut t = [0.0f64; 3];
    for i in 0..3 {
        for j in 0..3 {
            r[i][j] = r1[i][0] * r2[0][j] + r1[i][1] * r2[1][j] + r1[i][2] * r2[2][j];
        }
        t[i] = r1[i][0] * t2[0] + r1[i][1] * t2[1] + r1[i][2] * t2[2] + pose.t[i];
    }
    Ok(RefineStep {
        new_points: Vec::new(),
        correction_q,
        correction_t,
        pose: QuatPose { q: quaternion_from_matrix(r), t },
    })
}

fn run_posenet(posenet: &PoseNet, input: &EstimateInput<'_>, prepared: &Prepared) -> Result<PoseNetOutput> {
    posenet.forward(
        input.image.clone(),
        input.mask.clone(),
        prepared.points.clone(),
        prepared.choose.clone(),
        prepared.obj.clone(),
    )
}

fn points_tensor(values: &[f32], n: usize, device: &Device) -> Tensor<3> {
    Tensor::from_data(TensorData::new(values.to_vec(), [1, n, 3]), device)
}

/// Runs PoseNet and `refinement` on one crop (synchronous readback: CPU backends).
pub fn estimate(posenet: &PoseNet, refinement: Option<Refinement<'_>>, input: &EstimateInput<'_>) -> Result<Estimate> {
    let start = crate::clock::now_ms();
    let prepared = prepare(posenet, input)?;
    let out = run_posenet(posenet, input, &prepared)?;
    let device = input.image.device();
    let rotation = read("PoseNet rotation", out.rotation)?;
    let translation = read("PoseNet translation", out.translation)?;
    let confidence = read("PoseNet confidence", out.confidence)?;
    let (which_max, conf, mut pose) = select_best(&rotation, &translation, &confidence, input.points, input.choose)?;
    let posenet_done = crate::clock::now_ms();
    let posenet_pose = pose;
    let mut iterations = Vec::new();
    if let Some(Refinement { refiner, iterations: k }) = refinement {
        // The embedding's share of the refiner is the same at every iteration.
        let colour = if k > 0 { Some(refiner.colour(out.embedding.clone())?) } else { None };
        for colour in colour.iter().cycle().take(k) {
            let new_points = to_object_frame(input.points, &pose);
            let correction = refiner.forward_with(points_tensor(&new_points, prepared.n, &device), colour, prepared.obj.clone())?;
            let rq = read("refiner rotation", correction.rotation)?;
            let rt = read("refiner translation", correction.translation)?;
            let step = RefineStep { new_points, ..compose(&pose, &rq, &rt)? };
            pose = step.pose;
            iterations.push(step);
        }
    }
    Ok(Estimate {
        which_max,
        confidence: conf,
        posenet_pose,
        iterations,
        posenet_ms: posenet_done - start,
        refine_ms: crate::clock::now_ms() - posenet_done,
    })
}

/// [`estimate`] with asynchronous readback (required on WebGPU).
pub async fn estimate_async(
    posenet: &PoseNet,
    refinement: Option<Refinement<'_>>,
    input: &EstimateInput<'_>,
) -> Result<Estimate> {
    let start = crate::clock::now_ms();
    let prepared = prepare(posenet, input)?;
    let out = run_posenet(posenet, input, &prepared)?;
    let device = input.image.device();
    let rotation = read_async("PoseNet rotation", out.rotation).await?;
    let translation = read_async("PoseNet translation", out.translation).await?;
    let confidence = read_async("PoseNet confidence", out.confidence).await?;
    let (which_max, conf, mut pose) = select_best(&rotation, &translation, &confidence, input.points, input.choose)?;
    let posenet_done = crate::clock::now_ms();
    let posenet_pose = pose;
    let mut iterations = Vec::new();
    if let Some(Refinement { refiner, iterations: k }) = refinement {
        // The embedding's share of the refiner is the same at every iteration.
        let colour = if k > 0 { Some(refiner.colour(out.embedding.clone())?) } else { None };
        for colour in colour.iter().cycle().take(k) {
            let new_points = to_object_frame(input.points, &pose);
            let correction = refiner.forward_with(points_tensor(&new_points, prepared.n, &device), colour, prepared.obj.clone())?;
            let rq = read_async("refiner rotation", correction.rotation).await?;
            let rt = read_async("refiner translation", correction.translation).await?;
            let step = RefineStep { new_points, ..compose(&pose, &rq, &rt)? };
            pose = step.pose;
            iterations.push(step);
        }
    }
    Ok(Estimate {
        which_max,
        confidence: conf,
        posenet_pose,
        iterations,
        posenet_ms: posenet_done - start,
        refine_ms: crate::clock::now_ms() - posenet_done,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_maximum_wins() {
        let rotation = [1.0, 0.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 3.0, 0.0];
        let translation = [0.0; 9];
        let points = [0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let (best, conf, pose) = select_best(&rotation, &translation, &[0.1, 0.7, 0.7], &points, &[0, 1, 2]).unwrap();
        assert_eq!((best, conf), (1, 0.7));
        // A duplicate of point 0 (same pixel, same coordinates) rounded an ulp higher maps back to 0.
        let dup = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 1.0, 2.0, 3.0];
        let (best, _, _) = select_best(&rotation, &translation, &[0.5, 0.1, 0.5000001], &dup, &[7, 8, 7]).unwrap();
        assert_eq!(best, 0);
        assert_eq!(pose.q, [0.0, 1.0, 0.0, 0.0]);
        assert_eq!(pose.t, [1.0, 2.0, 3.0]);
    }

    #[test]
    fn identity_correction_keeps_the_pose_up_to_sign() {
        let pose = QuatPose { q: [-0.5, 0.5, 0.5, 0.5], t: [0.1, 0.2, 0.3] };
        let step = compose(&pose, &[2.0, 0.0, 0.0, 0.0], &[0.0, 0.0, 0.0]).unwrap();
        for (a, b) in step.pose.q.iter().zip([0.5, -0.5, -0.5, -0.5]) {
            assert!((a - b).abs() < 1e-12);
        }
        assert_eq!(step.pose.t, pose.t);
    }
}
