//! The estimate loop of the released LineMOD evaluation (`tools/eval_linemod.py`) as library code:
//! PoseNet → most confident point → `k` refiner iterations.
//!
//! Numerics follow the reference exactly, including its mix of precisions:
//! * PoseNet stage (f32): each point's quaternion is divided by its norm; the point with the
//!   highest confidence wins (the **first** one on ties, as `torch.max`); `t = point + offset`
//!   at that point, in f32. The quaternion's sign is **not** canonicalised here. (With
//!   [`PoseVote::Mean`], not the reference's rule, every point votes instead.)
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

/// How PoseNet's per-point predictions become the pose of the PoseNet stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PoseVote {
    /// The paper's rule (and the reference's): the most confident point's rotation and
    /// translation.
    #[default]
    MostConfident,
    /// Every point votes with its confidence as weight: the translation is the weighted mean of
    /// the points' `point + offset`, the rotation the weighted quaternion mean
    /// ([`crate::pose::quaternion_mean`]). Not part of MaskedFusion: it averages out the per-point
    /// scatter of the predictions (with the default model, mostly of the translation).
    Mean,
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
    /// Pose after the PoseNet stage, by the [`PoseVote`] (the most confident point's: quaternion
    /// sign as predicted; the vote's: `w ≥ 0`).
    pub posenet_pose: QuatPose,
    /// One entry per refiner iteration.
    pub iterations: Vec<RefineStep>,
    /// The poses of the most confident points, most confident first, each rotated at least
    /// [`HYPOTHESIS_MIN_ANGLE_DEG`] from those before it (at most [`MAX_HYPOTHESES`]): the
    /// alternatives that `EstimateOptions::pose_hypotheses` checks against the depth.
    pub hypotheses: Vec<QuatPose>,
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

/// Most point poses [`Estimate::hypotheses`] keeps.
pub const MAX_HYPOTHESES: usize = 16;
/// Least rotation between two of [`Estimate::hypotheses`] (degrees).
pub const HYPOTHESIS_MIN_ANGLE_DEG: f64 = 10.0;

/// [`Estimate::hypotheses`] of PoseNet's per-point outputs (points with a non-finite or zero
/// rotation are passed over).
fn point_hypotheses(rotation: &[f32], translation: &[f32], confidence: &[f32], points: &[f32]) -> Vec<QuatPose> {
    let mut order: Vec<usize> = (0..confidence.len()).filter(|&i| confidence[i].is_finite()).collect();
    // Stable: equal confidences keep the point order.
    order.sort_by(|&a, &b| confidence[b].total_cmp(&confidence[a]));
    let min_cos = (HYPOTHESIS_MIN_ANGLE_DEG.to_radians() / 2.0).cos();
    let mut out: Vec<QuatPose> = Vec::new();
    for i in order {
        let (Some(r), Some(o), Some(p)) = (rotation.get(4 * i..4 * i + 4), translation.get(3 * i..3 * i + 3), points.get(3 * i..3 * i + 3)) else {
            continue;
        };
        let r: Vec<f64> = r.iter().map(|&v| f64::from(v)).collect();
        let norm = r.iter().map(|v| v * v).sum::<f64>().sqrt();
        if !(norm > 0.0) || !norm.is_finite() {
            continue;
        }
        let q = [r[0] / norm, r[1] / norm, r[2] / norm, r[3] / norm];
        let t = [0, 1, 2].map(|j| f64::from(p[j]) + f64::from(o[j]));
        if t.iter().any(|v| !v.is_finite()) {
            continue;
        }
        // |<q, q'>| = cos(angle / 2): keep only rotations far enough from every kept one.
        if out.iter().any(|h| (0..4).map(|j| h.q[j] * q[j]).sum::<f64>().abs() > min_cos) {
            continue;
        }
        out.push(QuatPose { q, t });
        if out.len() == MAX_HYPOTHESES {
            break;
        }
    }
    out
}

/// [`PoseVote::Mean`]: the confidence-weighted mean pose over all points (f64). Negative
/// confidences count as zero; if none is positive, every point weighs the same.
fn vote_mean(rotation: &[f32], translation: &[f32], confidence: &[f32], points: &[f32]) -> Result<QuatPose> {
    let n = confidence.len();
    if rotation.len() != 4 * n || translation.len() != 3 * n || points.len() != 3 * n {
        return Err(Error::Backend("PoseNet outputs disagree in length with the points".into()));
    }
    let mut weights: Vec<f64> = confidence.iter().map(|&c| f64::from(c).max(0.0)).collect();
    let mut total: f64 = weights.iter().sum();
    if !(total > 0.0) || !total.is_finite() {
        weights.fill(1.0);
        total = n as f64;
    }
    let quaternions: Vec<[f64; 4]> = rotation.chunks_exact(4).map(|r| [0, 1, 2, 3].map(|j| f64::from(r[j]))).collect();
    let q = crate::pose::quaternion_mean(&quaternions, &weights)
        .ok_or_else(|| Error::Backend("PoseNet produced a degenerate or non-finite rotation".into()))?;
    let mut t = [0.0f64; 3];
    for ((p, o), w) in points.chunks_exact(3).zip(translation.chunks_exact(3)).zip(&weights) {
        for j in 0..3 {
            t[j] += w * (f64::from(p[j]) + f64::from(o[j])) / total;
        }
    }
    if t.iter().any(|v| !v.is_finite()) {
        return Err(Error::Backend("PoseNet produced a non-finite translation".into()));
    }
    Ok(QuatPose { q, t })
}

/// The PoseNet stage's result by `vote`: the most confident point (index, confidence) and the pose.
fn stage_pose(
    vote: PoseVote,
    rotation: &[f32],
    translation: &[f32],
    confidence: &[f32],
    input: &EstimateInput<'_>,
) -> Result<(usize, f32, QuatPose)> {
    let (best, conf, pose) = select_best(rotation, translation, confidence, input.points, input.choose)?;
    match vote {
        PoseVote::MostConfident => Ok((best, conf, pose)),
        PoseVote::Mean => Ok((best, conf, vote_mean(rotation, translation, confidence, input.points)?)),
    }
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

/// Runs PoseNet and `refinement` on one crop (synchronous readback: CPU backends), the
/// reference's way ([`PoseVote::MostConfident`]).
pub fn estimate(posenet: &PoseNet, refinement: Option<Refinement<'_>>, input: &EstimateInput<'_>) -> Result<Estimate> {
    estimate_with(posenet, refinement, input, PoseVote::MostConfident)
}

/// [`estimate`] with the PoseNet stage's pose chosen by `vote` (the refiner starts from it).
pub fn estimate_with(
    posenet: &PoseNet,
    refinement: Option<Refinement<'_>>,
    input: &EstimateInput<'_>,
    vote: PoseVote,
) -> Result<Estimate> {
    let start = crate::clock::now_ms();
    let prepared = prepare(posenet, input)?;
    let out = run_posenet(posenet, input, &prepared)?;
    let device = input.image.device();
    let rotation = read("PoseNet rotation", out.rotation)?;
    let translation = read("PoseNet translation", out.translation)?;
    let confidence = read("PoseNet confidence", out.confidence)?;
    let (which_max, conf, mut pose) = stage_pose(vote, &rotation, &translation, &confidence, input)?;
    let hypotheses = point_hypotheses(&rotation, &translation, &confidence, input.points);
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
        hypotheses,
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
    estimate_async_with(posenet, refinement, input, PoseVote::MostConfident).await
}

/// [`estimate_with`] with asynchronous readback.
pub async fn estimate_async_with(
    posenet: &PoseNet,
    refinement: Option<Refinement<'_>>,
    input: &EstimateInput<'_>,
    vote: PoseVote,
) -> Result<Estimate> {
    let start = crate::clock::now_ms();
    let prepared = prepare(posenet, input)?;
    let out = run_posenet(posenet, input, &prepared)?;
    let device = input.image.device();
    let rotation = read_async("PoseNet rotation", out.rotation).await?;
    let translation = read_async("PoseNet translation", out.translation).await?;
    let confidence = read_async("PoseNet confidence", out.confidence).await?;
    let (which_max, conf, mut pose) = stage_pose(vote, &rotation, &translation, &confidence, input)?;
    let hypotheses = point_hypotheses(&rotation, &translation, &confidence, input.points);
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
        hypotheses,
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
    fn hypotheses_are_the_most_confident_distinct_rotations() {
        // Five points about the identity: 0°, 5°, 40°, 90° and 45° about z, confidences
        // 0.9, 0.8, 0.3, 0.6 and 0.5; point 4's rotation is zero (no rotation) and is passed over.
        let half = |deg: f32| (deg.to_radians() / 2.0).sin_cos();
        let mut rotation = Vec::new();
        for deg in [0.0f32, 5.0, 40.0, 90.0] {
            let (s, c) = half(deg);
            rotation.extend([c, 0.0, 0.0, s]);
        }
        rotation.extend([0.0; 4]);
        let points: Vec<f32> = (0..5).flat_map(|i| [i as f32, 0.0, 1.0]).collect();
        let translation: Vec<f32> = (0..5).flat_map(|i| [0.0, 0.01 * i as f32, 0.0]).collect();
        let confidence = [0.9f32, 0.8, 0.3, 0.6, 0.5];
        let h = point_hypotheses(&rotation, &translation, &confidence, &points);
        // 0.9 (0°), then 0.6 (90°), then 0.3 (40°); 5° is within 10° of 0° and dropped.
        assert_eq!(h.len(), 3);
        let angle = |q: [f64; 4]| 2.0 * q[3].atan2(q[0]).to_degrees();
        let angles: Vec<f64> = h.iter().map(|p| angle(p.q)).collect();
        for (got, want) in angles.iter().zip([0.0, 90.0, 40.0]) {
            assert!((got - want).abs() < 1e-4, "{angles:?}");
        }
        // Each keeps its own point's translation: point + offset.
        assert!((h[1].t[0] - 3.0).abs() < 1e-6 && (h[1].t[1] - 0.03).abs() < 1e-6 && (h[1].t[2] - 1.0).abs() < 1e-6);
        // A quaternion and its negation are the same rotation: not a second hypothesis.
        let (s40, c40) = half(40.0);
        let same = [c40, 0.0, 0.0, s40, -c40, 0.0, 0.0, -s40];
        assert_eq!(point_hypotheses(&same, &translation[..6], &[0.9, 0.8], &points[..6]).len(), 1);
    }

    #[test]
    fn mean_vote_averages_every_point_by_confidence() {
        // Three points whose predictions are t* ± 1 cm along x and t* + 3 cm along y, with
        // rotations of +10°, −10° and +30° about z around the identity; confidences 0.4, 0.4, 0.2.
        let t_star = [0.1f32, -0.05, 0.6];
        let points = [0.1f32, 0.0, 0.62, 0.09, -0.05, 0.58, 0.12, -0.04, 0.61];
        let targets = [[0.11f32, -0.05, 0.6], [0.09, -0.05, 0.6], [0.1, -0.02, 0.6]];
        let mut translation = Vec::new();
        for (p, t) in points.chunks_exact(3).zip(targets) {
            translation.extend((0..3).map(|j| t[j] - p[j]));
        }
        let half = |deg: f32| (deg.to_radians() / 2.0).sin_cos();
        let mut rotation = Vec::new();
        for (deg, scale) in [(10.0f32, 1.0f32), (-10.0, -2.0), (30.0, 0.5)] {
            // Unnormalised and one with a flipped sign: the vote is sign- and scale-free.
            let (s, c) = half(deg);
            rotation.extend([c, 0.0, 0.0, s].map(|v| v * scale));
        }
        let confidence = [0.4f32, 0.4, 0.2];
        let pose = vote_mean(&rotation, &translation, &confidence, &points).unwrap();
        let expect_t = [t_star[0], t_star[1] + 0.2 * 0.03, t_star[2]];
        for j in 0..3 {
            assert!((pose.t[j] - f64::from(expect_t[j])).abs() < 1e-6, "{:?}", pose.t);
        }
        // About z only, between 0 and the 30° outlier's pull (the ±10° pair cancels).
        let angle = 2.0 * pose.q[3].atan2(pose.q[0]);
        assert!(pose.q[1].abs() < 1e-9 && pose.q[2].abs() < 1e-9 && pose.q[0] > 0.0);
        assert!(angle > 0.0 && angle < 10f64.to_radians(), "{angle}");
        // The most confident rule picks point 0 and keeps its own pose.
        let input = EstimateInput {
            image: Tensor::zeros([1, 3, 1, 1], &Device::flex()),
            mask: None,
            points: &points,
            choose: &[0, 1, 2],
            obj: 0,
        };
        let (best, conf, first) = stage_pose(PoseVote::MostConfident, &rotation, &translation, &confidence, &input).unwrap();
        assert_eq!((best, conf), (0, 0.4));
        assert!((first.t[0] - 0.11).abs() < 1e-6);
        let (best, _, mean) = stage_pose(PoseVote::Mean, &rotation, &translation, &confidence, &input).unwrap();
        assert_eq!(best, 0);
        assert_eq!(mean, pose);
    }

    #[test]
    fn mean_vote_without_positive_confidence_weighs_points_alike() {
        let points = [0.0f32, 0.0, 1.0, 0.0, 0.0, 2.0];
        let translation = [0.0f32; 6];
        let rotation = [1.0f32, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0];
        for confidence in [[0.0f32, 0.0], [-1.0, -2.0]] {
            let pose = vote_mean(&rotation, &translation, &confidence, &points).unwrap();
            assert_eq!(pose.t, [0.0, 0.0, 1.5]);
        }
        // Negative confidences count as zero next to positive ones.
        let pose = vote_mean(&rotation, &translation, &[-5.0, 1.0], &points).unwrap();
        assert_eq!(pose.t, [0.0, 0.0, 2.0]);
        // Bad outputs are errors, not NaN poses.
        assert!(vote_mean(&[0.0; 8], &translation, &[1.0, 1.0], &points).is_err());
        assert!(vote_mean(&rotation[..4], &translation, &[1.0, 1.0], &points).is_err());
        let nan = [f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert!(vote_mean(&rotation, &nan, &[1.0, 1.0], &points).is_err());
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
